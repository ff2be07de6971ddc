//! MCAP logging: a run read back value for value; schemas and metadata; a crash (abort, a dropped
//! handle, and a SIGKILLed child process) leaves every completed chunk readable; a full queue
//! counts drops and never blocks.
#![cfg(feature = "mcap")]

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use nsb_core::log::{
    seconds_to_ns, LogMetadata, LogOptions, LogStats, Logger, METADATA_NAME, TOPIC_COMMAND, TOPIC_CONTROLLER,
    TOPIC_STATE,
};
use nsb_core::model::VecN;
use nsb_core::{Controller, Params, Report, Variant};
use serde_json::Value;

fn panda() -> nsb_core::Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    nsb_core::urdf::model_from_urdf_file(path, nsb_core::urdf::PANDA_TCP).expect("bundled Panda")
}

fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("nsb-log-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A smooth joint trajectory (q, dq) at step `k` (deterministic, so a parent process can
/// regenerate what a child logged).
fn state(k: u64) -> (VecN, VecN) {
    let t = k as f64 * 0.001;
    let q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
    let q = VecN::from_fn(|i, _| q0[i] + 0.1 * (2.0 * t + i as f64).sin());
    let dq = VecN::from_fn(|i, _| 0.2 * (2.0 * t + i as f64).cos());
    (q, dq)
}

struct Run {
    controller: Controller,
    k: u64,
}

impl Run {
    fn new() -> Self {
        Run { controller: Controller::new(panda(), Params::default(), Variant::Bypass).unwrap(), k: 0 }
    }
    fn step(&mut self) -> (VecN, VecN, Report) {
        let (q, dq) = state(self.k);
        self.k += 1;
        let report = *self.controller.step(q.as_slice(), dq.as_slice()).unwrap();
        (q, dq, report)
    }
}

/// `report` as the `k`-th step after it: the logger refuses a report that is not a new step
/// (issue 12 item 6), so tests that flood the ring push copies with increasing step indices.
fn nth(report: &Report, k: u64) -> Report {
    Report { step_index: report.step_index + k, ..*report }
}

fn metadata(controller: &Controller) -> LogMetadata {
    let mut metadata = LogMetadata::from_controller(controller);
    metadata.extra.insert("backend".into(), "test".into());
    metadata
}

struct Logged {
    /// Per topic: (sequence, log_time, publish_time, JSON).
    topics: BTreeMap<String, Vec<(u32, u64, u64, Value)>>,
    /// The error that ended the stream, if it did not end cleanly.
    error: Option<String>,
    /// Messages in file order, by topic name.
    order: Vec<String>,
}

fn read_stream(bytes: &[u8]) -> Logged {
    let mut logged = Logged { topics: BTreeMap::new(), error: None, order: Vec::new() };
    for message in mcap::MessageStream::new(bytes).expect("starts with the MCAP magic") {
        match message {
            Ok(m) => {
                assert_eq!(m.channel.message_encoding, "json");
                let value: Value = serde_json::from_slice(&m.data).expect("message is JSON");
                logged.order.push(m.channel.topic.clone());
                logged.topics.entry(m.channel.topic.clone()).or_default().push((
                    m.sequence,
                    m.log_time,
                    m.publish_time,
                    value,
                ));
            }
            Err(e) => {
                logged.error = Some(e.to_string());
                break;
            }
        }
    }
    logged
}

fn assert_vector(value: &Value, expected: &VecN, what: &str) {
    let array = value.as_array().unwrap_or_else(|| panic!("{what} is an array: {value}"));
    assert_eq!(array.len(), expected.len(), "{what}");
    for (i, (got, want)) in array.iter().zip(expected.iter()).enumerate() {
        let got = got.as_f64().unwrap();
        assert_eq!(got.to_bits(), want.to_bits(), "{what}[{i}]: {got} != {want}");
    }
}

/// Every logged step `0..n` matches what was pushed, exactly, in order, on all three topics.
fn assert_steps(logged: &Logged, pushed: &[(VecN, VecN, Report)], n: usize) {
    for topic in [TOPIC_STATE, TOPIC_COMMAND, TOPIC_CONTROLLER] {
        let messages = logged.topics.get(topic).map(Vec::as_slice).unwrap_or_default();
        assert_eq!(messages.len(), n, "{topic}: message count");
        for (k, ((sequence, log_time, publish_time, value), (q, dq, report))) in messages.iter().zip(pushed).enumerate()
        {
            assert_eq!(*sequence as u64, report.step_index, "{topic} step {k}: sequence");
            assert_eq!(report.step_index, k as u64, "{topic}: steps in order");
            assert_eq!(*log_time, seconds_to_ns(report.time), "{topic} step {k}: log time");
            assert_eq!(*log_time, k as u64 * 1_000_000, "{topic} step {k}: 1 ms apart");
            assert_eq!(publish_time, log_time);
            match topic {
                TOPIC_STATE => {
                    assert_eq!(value.as_object().unwrap().len(), 2);
                    assert_vector(&value["q"], q, "q");
                    assert_vector(&value["dq"], dq, "dq");
                }
                TOPIC_COMMAND => {
                    assert_eq!(value.as_object().unwrap().len(), 1);
                    assert_vector(&value["tau"], &report.torque, "tau");
                }
                _ => {
                    // Exact: serde_json writes the shortest round-tripping decimal and (with
                    // `float_roundtrip`) parses it back to the same f64.
                    assert_eq!(*value, serde_json::to_value(report).unwrap(), "report {k}");
                    assert_eq!(value["time"].as_f64().unwrap().to_bits(), report.time.to_bits());
                    assert_eq!(value["tank_energy"].as_f64().unwrap().to_bits(), report.tank_energy.to_bits());
                    assert_vector(&value["torque"], &report.torque, "report.torque");
                    assert_vector(&value["external_torque"], &report.external_torque, "external_torque");
                }
            }
        }
    }
    // Interleaved step by step: state, command, controller.
    for (i, topic) in logged.order.iter().take(3 * n).enumerate() {
        assert_eq!(topic, [TOPIC_STATE, TOPIC_COMMAND, TOPIC_CONTROLLER][i % 3]);
    }
}

#[test]
fn a_run_reads_back_exactly() {
    const N: usize = 2000;
    let path = temp_path("run.mcap");
    let mut run = Run::new();
    let (mut producer, writer) = Logger::start(&path, metadata(&run.controller)).unwrap();
    let mut pushed = Vec::with_capacity(N);
    for _ in 0..N {
        let (q, dq, report) = run.step();
        assert!(producer.push(&q, &dq, &report), "no drops at this rate");
        pushed.push((q, dq, report));
    }
    let stats = writer.finish().unwrap();
    assert_eq!(stats.pushed, N as u64);
    assert_eq!(stats.dropped, 0);
    assert_eq!(stats.written, N as u64);
    assert_eq!(stats.flushed, N as u64);
    assert!(stats.chunks > 1, "{stats:?}: small chunks");
    assert_eq!(producer.dropped(), 0);

    let bytes = std::fs::read(&path).unwrap();
    let logged = read_stream(&bytes);
    assert_eq!(logged.error, None, "a finished file reads to its end");
    assert_eq!(logged.topics.len(), 3);
    assert_steps(&logged, &pushed, N);

    // The summary: footer, statistics, channels with their schemas.
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished file has a summary");
    let statistics = summary.stats.as_ref().unwrap();
    assert_eq!(statistics.message_count, 3 * N as u64);
    assert_eq!(statistics.message_end_time, (N as u64 - 1) * 1_000_000);
    assert_eq!(summary.channels.len(), 3);
    let example = |topic: &str| logged.topics[topic][0].3.clone();
    for channel in summary.channels.values() {
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema", "{}", channel.topic);
        let schema: Value = serde_json::from_slice(&schema.data).expect("schema is JSON");
        assert_eq!(schema["type"], "object", "{}", channel.topic);
        let properties = schema["properties"].as_object().expect("properties");
        let message = example(&channel.topic);
        let fields = message.as_object().unwrap();
        assert_eq!(properties.len(), fields.len(), "{}", channel.topic);
        for (name, value) in fields {
            let property = properties.get(name).unwrap_or_else(|| panic!("{}: no property {name}", channel.topic));
            let kind = property["type"].as_str().unwrap();
            let ok = match value {
                Value::Number(n) => kind == "number" || (kind == "integer" && n.is_u64()),
                Value::Bool(_) => kind == "boolean",
                Value::Array(items) => kind == "array" && property["maxItems"] == items.len(),
                _ => false,
            };
            assert!(ok, "{}.{name}: {value} is not a {kind}", channel.topic);
        }
        let required: Vec<&str> = schema["required"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        assert_eq!(required.len(), fields.len());
    }

    // The metadata records: the run's, and the end record (issue 12 item 12).
    assert_eq!(summary.metadata_indexes.len(), 2);
    let metadata = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(metadata.name, METADATA_NAME);
    let end = mcap::read::metadata(&bytes, &summary.metadata_indexes[1]).unwrap();
    assert_eq!(end.name, nsb_core::log::END_METADATA_NAME);
    assert_eq!(end.metadata["status"], nsb_core::log::STATUS_COMPLETE);
    assert_eq!(end.metadata["steps"], N.to_string());
    let entries = &metadata.metadata;
    assert_eq!(entries["robot"], run.controller.model().name);
    assert_eq!(entries["tcp"], nsb_core::urdf::PANDA_TCP);
    assert_eq!(entries["variant"], "bypass");
    assert_eq!(entries["nsb_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(entries["backend"], "test");
    let params: Params = serde_json::from_str(&entries["params"]).unwrap();
    assert_eq!(params, Params::default());
    let _ = std::fs::remove_file(&path);
}

/// Pushes `n` steps at a pace the writer keeps up with, and waits until it has written them.
fn push_and_wait(
    run: &mut Run,
    producer: &mut nsb_core::log::LogProducer,
    stats: impl Fn() -> LogStats,
    n: usize,
) -> Vec<(VecN, VecN, Report)> {
    let mut pushed = Vec::with_capacity(n);
    for i in 0..n {
        let (q, dq, report) = run.step();
        assert!(producer.push(&q, &dq, &report));
        pushed.push((q, dq, report));
        if i % 100 == 99 {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    while stats().written < n as u64 {
        assert!(Instant::now() < deadline, "writer never caught up: {:?}", stats());
        std::thread::sleep(Duration::from_millis(2));
    }
    pushed
}

fn crash_options() -> LogOptions {
    // ~2 steps per chunk; no time-based flush, so the open chunk is deterministic(ally lost).
    LogOptions { chunk_size: 8 * 1024, flush_interval: Duration::from_secs(3600), ..LogOptions::default() }
}

/// The file of a writer stopped without `finish` holds exactly the `flushed` steps.
fn assert_crashed_file(path: &PathBuf, pushed: &[(VecN, VecN, Report)], stats: LogStats) {
    assert!(stats.flushed <= stats.written && stats.written == pushed.len() as u64, "{stats:?}");
    assert!(stats.flushed as f64 >= 0.95 * pushed.len() as f64, "most steps flushed: {stats:?}");
    let bytes = std::fs::read(path).unwrap();
    assert!(mcap::read::footer(&bytes).is_err(), "no footer");
    assert!(mcap::Summary::read(&bytes).is_err() || mcap::Summary::read(&bytes).unwrap().is_none());
    let logged = read_stream(&bytes);
    assert!(logged.error.is_some(), "the stream ends at the missing footer");
    assert_steps(&logged, pushed, stats.flushed as usize);
}

#[test]
fn abort_without_finish_leaves_completed_chunks_readable() {
    let path = temp_path("abort.mcap");
    let mut run = Run::new();
    let (mut producer, writer) = Logger::start_with_options(&path, metadata(&run.controller), crash_options()).unwrap();
    let pushed = push_and_wait(&mut run, &mut producer, || writer.stats(), 1500);
    let stats = writer.abort_without_finish().unwrap();
    assert_crashed_file(&path, &pushed, stats);
    // The producer outlives the writer harmlessly: its pushes fill the ring, then drop.
    let (q, dq, report) = run.step();
    for k in 0..5000 {
        producer.push(&q, &dq, &nth(&report, k));
    }
    assert!(producer.dropped() > 0);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn dropping_the_handle_is_an_abort() {
    let path = temp_path("dropped.mcap");
    let mut run = Run::new();
    let (mut producer, writer) = Logger::start_with_options(&path, metadata(&run.controller), crash_options()).unwrap();
    let pushed = push_and_wait(&mut run, &mut producer, || writer.stats(), 700);
    drop(writer);
    // The drop joined the writer thread; the producer still sees its final counters.
    assert_crashed_file(&path, &pushed, producer.stats());
    let _ = std::fs::remove_file(&path);
}

/// The child half of `a_killed_process_leaves_a_readable_file`: logs forever (it is killed).
#[test]
fn crash_child() {
    let Ok(path) = std::env::var("NSB_LOG_CRASH_CHILD") else { return };
    let mut run = Run::new();
    let (mut producer, writer) = Logger::start_with_options(&path, metadata(&run.controller), crash_options()).unwrap();
    let mut announced = false;
    loop {
        let (q, dq, report) = run.step();
        producer.push(&q, &dq, &report);
        std::thread::sleep(Duration::from_micros(200));
        if !announced && writer.stats().flushed >= 300 {
            println!("NSB_FLUSHED {}", writer.stats().flushed);
            announced = true;
        }
    }
}

#[test]
fn a_killed_process_leaves_a_readable_file() {
    let path = temp_path("killed.mcap");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["crash_child", "--exact", "--nocapture", "--test-threads=1"])
        .env("NSB_LOG_CRASH_CHILD", &path)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (sender, receiver) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            // The harness prints `test crash_child ... ` before the child's own output.
            if let Some((_, n)) = line.split_once("NSB_FLUSHED ") {
                let _ = sender.send(n.trim().parse::<usize>().unwrap());
            }
        }
    });
    let flushed = receiver.recv_timeout(Duration::from_secs(120));
    child.kill().unwrap(); // SIGKILL: no destructor, no finish
    child.wait().unwrap();
    let flushed = flushed.expect("the child announced its flushed steps");

    let bytes = std::fs::read(&path).unwrap();
    assert!(mcap::read::footer(&bytes).is_err(), "no footer");
    let logged = read_stream(&bytes);
    assert!(logged.error.is_some());
    let n = logged.topics.get(TOPIC_CONTROLLER).map_or(0, Vec::len);
    assert!(n >= flushed, "{n} steps readable, {flushed} were flushed before the kill");
    // Regenerate what the child pushed: the same controller on the same trajectory.
    let mut run = Run::new();
    let pushed: Vec<_> = (0..n).map(|_| run.step()).collect();
    assert_steps(&logged, &pushed, n);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_full_queue_counts_drops_and_never_blocks() {
    let path = temp_path("full.mcap");
    let mut run = Run::new();
    // A writer that looks at its ring once a minute: stalled for the whole test.
    let options = LogOptions { queue_capacity: 8, poll_interval: Duration::from_secs(60), ..LogOptions::default() };
    let (mut producer, writer) = Logger::start_with_options(&path, metadata(&run.controller), options).unwrap();
    std::thread::sleep(Duration::from_millis(20)); // let the writer go to sleep
    let (q, dq, report) = run.step();
    let mut worst = Duration::ZERO;
    let mut accepted = 0;
    for k in 0..10_000 {
        let report = nth(&report, k);
        let start = Instant::now();
        accepted += producer.push(&q, &dq, &report) as u64;
        worst = worst.max(start.elapsed());
    }
    assert_eq!(accepted, 8);
    assert_eq!(producer.dropped(), 10_000 - 8);
    assert_eq!(producer.free_slots(), 0);
    assert!(worst < Duration::from_millis(2), "a push took {worst:?}");
    let stats = writer.stats();
    assert_eq!((stats.pushed, stats.dropped, stats.written), (8, 9992, 0));
    // finish wakes the writer at once, drains the ring and writes the footer.
    let start = Instant::now();
    let stats = writer.finish().unwrap();
    assert!(start.elapsed() < Duration::from_secs(10), "finish waited for the poll interval");
    assert_eq!((stats.pushed, stats.dropped, stats.written, stats.flushed), (8, 9992, 8, 8));
    let bytes = std::fs::read(&path).unwrap();
    let logged = read_stream(&bytes);
    assert_eq!(logged.error, None);
    assert_eq!(logged.topics[TOPIC_CONTROLLER].len(), 8);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_slow_writer_drops_instead_of_blocking() {
    let path = temp_path("slow.mcap");
    let mut run = Run::new();
    let options = LogOptions { queue_capacity: 4, ..LogOptions::default() };
    let (mut producer, writer) = Logger::start_with_options(&path, metadata(&run.controller), options).unwrap();
    let (q, dq, report) = run.step();
    let start = Instant::now();
    let mut accepted = 0u64;
    for k in 0..20_000 {
        accepted += producer.push(&q, &dq, &nth(&report, k)) as u64;
    }
    let elapsed = start.elapsed();
    let stats = writer.finish().unwrap();
    assert!(stats.dropped > 0, "{stats:?}");
    assert_eq!(stats.pushed, accepted);
    assert_eq!(stats.pushed + stats.dropped, 20_000);
    assert_eq!(stats.written, stats.pushed);
    assert!(elapsed < Duration::from_secs(2), "20,000 pushes took {elapsed:?}");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn start_errors_are_log_errors() {
    let run = Run::new();
    let missing = temp_path("no/such/dir/run.mcap");
    match Logger::start(&missing, metadata(&run.controller)) {
        Err(error @ nsb_core::Error::Log { .. }) => {
            let nsb_core::Error::Log { reason, source, .. } = &error else { unreachable!() };
            assert!(reason.contains("run.mcap"), "{reason}");
            // The I/O error is kept as the source, with its kind.
            let io = source.as_ref().and_then(|s| s.io_error()).expect("an I/O source");
            assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
            assert!(std::error::Error::source(&error).is_some());
        }
        other => panic!("expected Error::Log, got {other:?}"),
    }
    // Options out of their bounds are parameter errors naming the option, refused before the
    // ring is allocated (issue 12 item 2: `queue_capacity = 1e12` aborted the process).
    let bad = [
        ("queue_capacity", LogOptions { queue_capacity: 0, ..LogOptions::default() }),
        ("queue_capacity", LogOptions { queue_capacity: 1_000_000_000_000, ..LogOptions::default() }),
        ("queue_capacity", LogOptions { queue_capacity: usize::MAX, ..LogOptions::default() }),
        ("chunk_size", LogOptions { chunk_size: 0, ..LogOptions::default() }),
        ("chunk_size", LogOptions { chunk_size: u64::MAX, ..LogOptions::default() }),
        ("flush_interval", LogOptions { flush_interval: Duration::ZERO, ..LogOptions::default() }),
        ("poll_interval", LogOptions { poll_interval: Duration::ZERO, ..LogOptions::default() }),
    ];
    for (name, options) in bad {
        let path = temp_path("bounded.mcap");
        match Logger::start_with_options(&path, metadata(&run.controller), options) {
            Err(nsb_core::Error::Parameter { name: got, .. }) => assert_eq!(got, name),
            other => panic!("{name}: expected a parameter error, got {other:?}"),
        }
        assert!(!path.exists(), "{name}: no file is created for refused options");
    }
    let largest = LogOptions { queue_capacity: nsb_core::log::MAX_QUEUE_CAPACITY, ..LogOptions::default() };
    assert!(largest.validate().is_ok());
}

/// Issue 12 item 6: pushes the log could not hold in order are refused (and counted), so that
/// the file the logger writes is always readable: no step yet, the same report twice (a failed
/// step leaves the last report), a new run after a reset.
#[test]
fn pushes_that_are_not_new_steps_are_refused() {
    use nsb_core::log::PushRefused;
    let mut run = Run::new();
    let path = temp_path("refused.mcap");
    let (mut producer, writer) = Logger::start(&path, metadata(&run.controller)).unwrap();
    let (q, dq) = state(0);
    assert_eq!(producer.try_push(&q, &dq, run.controller.report()), Err(PushRefused::NoStep));
    let (q, dq, report) = run.step();
    assert_eq!(producer.try_push(&q, &dq, &report), Ok(()));
    assert_eq!(producer.try_push(&q, &dq, &report), Err(PushRefused::NotNewer { last: 0, got: 0 }));
    let (q, dq, report) = run.step();
    assert!(producer.push(&q, &dq, &report));
    run.controller.reset(q.as_slice()).unwrap();
    assert_eq!(producer.try_push(&q, &dq, run.controller.report()), Err(PushRefused::NoStep));
    run.k = 0;
    let (q, dq, report) = run.step();
    assert_eq!(producer.try_push(&q, &dq, &report), Err(PushRefused::NotNewer { last: 1, got: 0 }));
    let stats = writer.finish().unwrap();
    assert_eq!((stats.pushed, stats.refused, stats.written), (2, 4, 2));
}

#[test]
fn seconds_to_ns_is_exact_on_the_millisecond_grid() {
    for k in [0u64, 1, 3, 7, 999, 123_456, 86_400_000] {
        assert_eq!(seconds_to_ns(k as f64 * 0.001), k * 1_000_000);
    }
    assert_eq!(seconds_to_ns(f64::NAN), 0);
    assert_eq!(seconds_to_ns(-1.0), 0);
}

/// Issue 27 item 8: the end status is how the run ended, written with the run's own record
/// (the daemon's `nsb.stop`) before it; on main `finish_with_metadata` always wrote `complete`.
#[test]
fn finish_with_metadata_writes_the_status_given() {
    use nsb_core::log::{end_status, STATUS_COMPLETE, STATUS_FAULT, STATUS_INTERRUPTED};
    assert_eq!(end_status(STATUS_COMPLETE, ""), "complete");
    for status in [
        end_status(STATUS_COMPLETE, ""),
        end_status(STATUS_INTERRUPTED, "SIGTERM while connecting"),
        end_status(STATUS_FAULT, "controller step 3 refused the state"),
    ] {
        let path = temp_path("status.mcap");
        let mut run = Run::new();
        let (mut producer, writer) = Logger::start(&path, LogMetadata::from_controller(&run.controller)).unwrap();
        for _ in 0..3 {
            let (q, dq, report) = run.step();
            assert!(producer.push(&q, &dq, &report));
        }
        let stop = BTreeMap::from([("kind".to_string(), "test".to_string())]);
        writer.finish_with_metadata(&status, "nsb.stop", stop).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let records: Vec<_> =
            summary.metadata_indexes.iter().map(|index| mcap::read::metadata(&bytes, index).unwrap()).collect();
        let names: Vec<&str> = records.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, [METADATA_NAME, "nsb.stop", nsb_core::log::END_METADATA_NAME]);
        assert_eq!(records[2].metadata["status"], status);
        assert_eq!(records[2].metadata["steps"], "3");
        let _ = std::fs::remove_file(&path);
    }
}
