//! MCAP logging off the control thread (feature `mcap`).
//!
//! Every control step, the control thread hands the logger the measured `q`, `dq` and the step's
//! [`Report`]; a writer thread turns them into three JSON messages on stable topics
//! ([`TOPIC_STATE`] `{q, dq}`, [`TOPIC_COMMAND`] `{tau}`, [`TOPIC_CONTROLLER`] the `Report`),
//! each channel with a JSON Schema (schema encoding `jsonschema`, message encoding `json`, as
//! Foxglove expects), and writes them to an MCAP file. Log and publish time are the control
//! time `report.time` in ns, plus [`LogOptions::start_time_ns`]. A metadata record `nsb`
//! carries the robot, TCP, variant, parameters (JSON) and the nsb version.
//!
//! ```no_run
//! # fn main() -> Result<(), nsb_core::Error> {
//! use nsb_core::log::{LogMetadata, Logger};
//! # let model = nsb_core::urdf::model_from_urdf_file("panda.urdf", nsb_core::urdf::PANDA_TCP)?;
//! let mut controller = nsb_core::Controller::new(model, Default::default(), Default::default())?;
//! let (mut producer, writer) = Logger::start("/tmp/run.mcap", LogMetadata::from_controller(&controller))?;
//! let (q, dq) = (nsb_core::model::VecN::zeros(), nsb_core::model::VecN::zeros());
//! // In the control loop (real-time safe):
//! let report = *controller.step(q.as_slice(), dq.as_slice())?;
//! producer.push(&q, &dq, &report);
//! // On shutdown:
//! let stats = writer.finish()?;
//! println!("{} steps written, {} dropped", stats.written, stats.dropped);
//! # Ok(()) }
//! ```
//!
//! # Real-time design
//!
//! * **SPSC ring.** There is exactly one producer (the control thread) and one consumer (the
//!   writer thread), so a single-producer single-consumer ring ([`rtrb`]) suffices: a push is
//!   a bounds check, a copy and one release store — wait-free, no lock, no CAS loop, no system
//!   call, so the control thread can never be delayed by the writer (no priority inversion).
//! * **Fixed-size records.** [`Report`] is `Copy`, so a push copies a fixed-size [`LogRecord`]
//!   (`q`, `dq`, `Report`: ~1 KB) into a slot preallocated at [`Logger::start`]; nothing is
//!   formatted or allocated on the control thread. All serialisation (serde_json), compression
//!   and I/O happen on the writer thread. The ring's pages are touched once at start, so the
//!   first pushes do not page-fault either.
//! * **Bounded, lossy.** When the ring is full, [`LogProducer::push`] returns `false` and counts
//!   the drop in an atomic counter ([`LogProducer::dropped`], [`LogWriterHandle::stats`]) —
//!   the control loop never waits for the disk.
//! * **The writer never wakes the control thread, nor the reverse**: it polls the ring every
//!   [`LogOptions::poll_interval`] (default 2 ms); [`LogWriterHandle::finish`] unparks it.
//!
//! # Crash safety
//!
//! The file is written in chunks that are buffered in memory and reach the file only whole
//! (the MCAP writer's non-seeking mode), each closed after [`LogOptions::chunk_size`] bytes of
//! messages or [`LogOptions::flush_interval`], whichever comes first, and flushed to the OS.
//! A process killed mid-run therefore leaves a file that ends after its last complete chunk
//! (and that chunk's message indexes) with no summary or footer; streaming readers read it up
//! to there (`mcap::MessageStream` yields every message and then an end-of-file error; Python's
//! `mcap.reader.make_reader(f)` + `iter_messages()` on a non-seekable stream likewise). At most
//! the last `flush_interval` of data, plus what sat in the ring, is lost.
//! [`LogWriterHandle::abort_without_finish`] (and dropping the handle) stops the writer the same
//! way a crash would, so tests can check it: the open chunk is discarded, no footer is written,
//! and [`LogStats::flushed`] says how many steps the file holds.

mod schema;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub use schema::{
    topic_schemas, CommandMessage, StateMessage, TopicSchema, MESSAGE_ENCODING, SCHEMA_COMMAND, SCHEMA_CONTROLLER,
    SCHEMA_ENCODING, SCHEMA_STATE, TOPIC_COMMAND, TOPIC_CONTROLLER, TOPIC_STATE,
};

use crate::controller::{Controller, Report, Variant};
use crate::error::Error;
use crate::model::VecN;
use crate::params::Params;

/// Name of the MCAP metadata record the logger writes.
pub const METADATA_NAME: &str = "nsb";

/// The crate version written into the metadata (`nsb_version`).
pub const NSB_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Name of the metadata record written last, by [`LogWriterHandle::finish_with_status`]: how
/// the run ended (`status`: [`STATUS_COMPLETE`] or, e.g., `interrupted: KeyboardInterrupt`) and
/// the counters (`steps`, `dropped`, `refused`). A reader that finds a status other than
/// [`STATUS_COMPLETE`] knows the run was cut short, although the file is finished.
pub const END_METADATA_NAME: &str = "nsb_end";

/// The `status` of a run that ended normally ([`LogWriterHandle::finish`]).
pub const STATUS_COMPLETE: &str = "complete";

/// The kind of a run stopped on request before its end (a stop signal, Ctrl-C): its status is
/// `interrupted: <why>` ([`end_status`]).
pub const STATUS_INTERRUPTED: &str = "interrupted";

/// The kind of a run ended by an error (a refused step, a lost connection, a timeout): its
/// status is `fault: <why>` ([`end_status`]).
pub const STATUS_FAULT: &str = "fault";

/// The end status `kind: reason` (or `kind` alone for an empty reason), the form every writer
/// of [`END_METADATA_NAME`] uses and `nsb.read_log` parses: `kind` is [`STATUS_COMPLETE`],
/// [`STATUS_INTERRUPTED`] or [`STATUS_FAULT`].
pub fn end_status(kind: &str, reason: &str) -> String {
    if reason.is_empty() {
        kind.to_string()
    } else {
        format!("{kind}: {reason}")
    }
}

/// Largest [`LogOptions::queue_capacity`]: 2²⁰ steps (~17 min at 1 kHz, ~740 MB of ring).
/// Bounded so that a typo (`1e12`) is an error, not an allocation that aborts the process.
pub const MAX_QUEUE_CAPACITY: usize = 1 << 20;

/// Largest [`LogOptions::chunk_size`], bytes (a chunk is buffered in memory until closed).
pub const MAX_CHUNK_SIZE: u64 = 256 << 20;

/// What the run was: written once, as the MCAP metadata record [`METADATA_NAME`].
#[derive(Debug, Clone, PartialEq)]
pub struct LogMetadata {
    /// The robot's (URDF) name.
    pub robot: String,
    /// The TCP frame's name.
    pub tcp: String,
    /// Which controller ran.
    pub variant: Variant,
    /// Its parameters (written as JSON).
    pub params: Params,
    /// Further `key → value` entries (e.g. the backend); a key equal to a standard one
    /// (`robot`, `tcp`, `variant`, `params`, `nsb_version`, `dof`, `start_time_ns`) is ignored.
    pub extra: BTreeMap<String, String>,
}

impl LogMetadata {
    /// The metadata of `controller`'s robot, variant and parameters.
    pub fn from_controller(controller: &Controller) -> Self {
        LogMetadata {
            robot: controller.model().name.clone(),
            tcp: controller.model().tcp_name.clone(),
            variant: controller.variant(),
            params: controller.params().clone(),
            extra: BTreeMap::new(),
        }
    }

    fn to_map(&self, options: &LogOptions) -> Result<BTreeMap<String, String>, Error> {
        let json = |what: &str, value: &dyn erased::Json| {
            value.to_json().map_err(|e| Error::log_from(format_args!("cannot serialise {what}"), e))
        };
        let mut map = self.extra.clone();
        map.insert("robot".into(), self.robot.clone());
        map.insert("tcp".into(), self.tcp.clone());
        map.insert("variant".into(), self.variant.name().to_string());
        map.insert("params".into(), json("params", &self.params)?);
        map.insert("nsb_version".into(), NSB_VERSION.into());
        map.insert("dof".into(), crate::model::DOF.to_string());
        map.insert("start_time_ns".into(), options.start_time_ns.to_string());
        Ok(map)
    }
}

mod erased {
    /// `serde_json::to_string` behind a trait object (keeps `to_map` monomorphisation-free).
    pub trait Json {
        fn to_json(&self) -> serde_json::Result<String>;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> serde_json::Result<String> {
            serde_json::to_string(self)
        }
    }
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogCompression {
    /// Uncompressed chunks (largest files, least writer CPU, readable by any MCAP reader).
    None,
    /// Zstandard, single-threaded, default level (JSON shrinks ~5–10×). The default.
    #[default]
    Zstd,
    /// LZ4.
    Lz4,
}

/// Tuning of the logger; [`LogOptions::default`] suits a 1 kHz loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LogOptions {
    /// Ring capacity in steps (default 4096: ~4 s at 1 kHz, ~4 MB). The ring is allocated
    /// and touched at start.
    pub queue_capacity: usize,
    /// A chunk is closed and flushed once it holds this many bytes of (uncompressed) messages
    /// (default 64 KiB: ~20 steps of the three topics). Smaller chunks lose less in a crash.
    pub chunk_size: u64,
    /// ... or once this long has passed since the last flush with messages pending (default
    /// 250 ms), whichever comes first.
    pub flush_interval: Duration,
    /// How often the writer thread looks at the ring (default 2 ms).
    pub poll_interval: Duration,
    /// Chunk compression (default zstd).
    pub compression: LogCompression,
    /// Added to every log/publish time, ns (e.g. the Unix time of the run's start; default 0,
    /// so times are the control time since the start of the run). `report.time` restarts at 0
    /// on [`Controller::reset`]: log each run with its own logger (or offset).
    pub start_time_ns: u64,
}

impl LogOptions {
    /// Checks every option against its bounds; the error names the option.
    pub fn validate(&self) -> Result<(), Error> {
        if !(1..=MAX_QUEUE_CAPACITY).contains(&self.queue_capacity) {
            return Err(Error::parameter(
                "queue_capacity",
                format!("must be within 1..={MAX_QUEUE_CAPACITY} steps, got {}", self.queue_capacity),
            ));
        }
        if !(1..=MAX_CHUNK_SIZE).contains(&self.chunk_size) {
            return Err(Error::parameter(
                "chunk_size",
                format!("must be within 1..={MAX_CHUNK_SIZE} bytes, got {}", self.chunk_size),
            ));
        }
        // The intervals bound no allocation (the chunk size does); zero would spin the writer.
        for (name, value) in [("flush_interval", self.flush_interval), ("poll_interval", self.poll_interval)] {
            if value.is_zero() {
                return Err(Error::parameter(name, "must be > 0"));
            }
        }
        Ok(())
    }
}

impl Default for LogOptions {
    fn default() -> Self {
        LogOptions {
            queue_capacity: 4096,
            chunk_size: 64 * 1024,
            flush_interval: Duration::from_millis(250),
            poll_interval: Duration::from_millis(2),
            compression: LogCompression::Zstd,
            start_time_ns: 0,
        }
    }
}

/// What one control step logs: a fixed-size, `Copy` record (no heap data), so that pushing
/// it into the ring is a plain copy.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LogRecord {
    /// Measured joint positions, rad.
    pub q: VecN,
    /// Measured joint velocities, rad/s.
    pub dq: VecN,
    /// The step's report (the command is `report.torque`).
    pub report: Report,
}

/// Counters of a logger.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LogStats {
    /// Steps pushed into the ring.
    pub pushed: u64,
    /// Steps refused because the ring was full.
    pub dropped: u64,
    /// Steps the writer has handed to the MCAP writer (3 messages each).
    pub written: u64,
    /// Steps in completed, flushed chunks: what a reader finds if the process dies now.
    pub flushed: u64,
    /// Completed chunks.
    pub chunks: u64,
    /// Pushes refused because their report was not a new step ([`PushRefused`]).
    pub refused: u64,
}

/// Why [`LogProducer::try_push`] did not queue a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PushRefused {
    /// The ring was full (a counted drop).
    QueueFull,
    /// The report is empty ([`Report::default`]): the controller has not stepped since it was
    /// created, reset or restored.
    NoStep,
    /// The report's step is not after the last one pushed: the same report again (a failed step
    /// leaves the last report in place), or a new run after a reset. A log holds one run with
    /// strictly increasing steps; log each run with its own logger.
    NotNewer {
        /// The step index last pushed.
        last: u64,
        /// The step index of the refused report.
        got: u64,
    },
}

// `Shared::stop`: 0 while running, then one of these.
const FINISH: u8 = 1;
const ABORT: u8 = 2;

/// What the finishing writer writes after the last step ([`LogWriterHandle::finish_with`]).
#[derive(Debug, Default)]
struct Closing {
    /// The run's end status; empty means [`STATUS_COMPLETE`].
    status: String,
    /// A metadata record to write before the end status ([`LogWriterHandle::finish_with_metadata`]).
    metadata: Option<mcap::records::Metadata>,
}

/// State shared by the producer, the handle and the writer thread: atomics, and one mutex that
/// only the finishing calls and the finishing writer touch (never the control thread).
#[derive(Debug, Default)]
struct Shared {
    pushed: AtomicU64,
    dropped: AtomicU64,
    written: AtomicU64,
    flushed: AtomicU64,
    chunks: AtomicU64,
    refused: AtomicU64,
    stop: AtomicU8,
    failed: AtomicBool,
    /// How the run ended, for the finishing writer: the status record [`END_METADATA_NAME`]
    /// and an optional metadata record before it (set by [`LogWriterHandle::finish_with`]
    /// before the stop request; taken once by the writer thread, off the control path).
    closing: std::sync::Mutex<Closing>,
}

impl Shared {
    fn stats(&self) -> LogStats {
        LogStats {
            pushed: self.pushed.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            written: self.written.load(Ordering::Relaxed),
            flushed: self.flushed.load(Ordering::Relaxed),
            chunks: self.chunks.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
        }
    }
}

/// The logger's entry point.
#[derive(Debug)]
pub struct Logger;

impl Logger {
    /// Creates `path`, writes the header, the metadata and the three schemas and channels,
    /// and starts the writer thread, with [`LogOptions::default`].
    pub fn start(path: impl AsRef<Path>, metadata: LogMetadata) -> Result<(LogProducer, LogWriterHandle), Error> {
        Logger::start_with_options(path, metadata, LogOptions::default())
    }

    /// [`Logger::start`] with `options`. An option out of its bounds ([`LogOptions::validate`])
    /// is an [`Error::Parameter`] naming it; an I/O or MCAP error is an [`Error::Log`] naming the
    /// file (and saying so when the disk is full or the file too large).
    pub fn start_with_options(
        path: impl AsRef<Path>,
        metadata: LogMetadata,
        options: LogOptions,
    ) -> Result<(LogProducer, LogWriterHandle), Error> {
        let path = path.as_ref().to_path_buf();
        options.validate()?;
        let entries = metadata.to_map(&options)?;
        let io = |e: mcap::McapError| log_error(&path, e, None);
        let file = File::create(&path).map_err(|e| log_error(&path, e, None))?;
        let mut writer = open_writer(BufWriter::with_capacity(256 * 1024, file), &options).map_err(io)?;
        writer
            .write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: entries })
            .map_err(io)?;
        let mut channels = [0u16; 3];
        for (channel, topic) in channels.iter_mut().zip(topic_schemas()) {
            let schema = writer.add_schema(topic.name, SCHEMA_ENCODING, topic.schema.as_bytes()).map_err(io)?;
            *channel = writer.add_channel(schema, topic.topic, MESSAGE_ENCODING, &BTreeMap::new()).map_err(io)?;
        }
        writer.flush().map_err(io)?;

        let (mut producer, mut consumer) = rtrb::RingBuffer::<LogRecord>::new(options.queue_capacity);
        // Touch every slot once so that the control thread's first pushes do not page-fault.
        for _ in 0..options.queue_capacity {
            let _ = producer.push(LogRecord::default());
        }
        while consumer.pop().is_ok() {}

        let shared = Arc::new(Shared::default());
        let thread_shared = Arc::clone(&shared);
        let thread_path = path.clone();
        let thread = std::thread::Builder::new()
            .name("nsb-log".into())
            .spawn(move || {
                let result = write_loop(writer, consumer, channels, &options, &thread_shared);
                if result.is_err() {
                    thread_shared.failed.store(true, Ordering::Relaxed);
                }
                let flushed = thread_shared.flushed.load(Ordering::Acquire);
                result.map_err(|e| log_error(&thread_path, e, Some(flushed)))
            })
            .map_err(|e| log_error(&path, e, None))?;
        Ok((
            LogProducer { producer, shared: Arc::clone(&shared), last_step: None },
            LogWriterHandle { thread: Some(thread), shared, path },
        ))
    }
}

/// The [`Error::Log`] for an error writing `path` (its source kept); a full disk (ENOSPC) and a
/// file over the size limit (EFBIG: the file system's, or `RLIMIT_FSIZE`) are said in words,
/// with what the file still holds (`flushed` steps, when known).
fn log_error(path: &Path, error: impl std::error::Error + Send + Sync + 'static, flushed: Option<u64>) -> Error {
    let source = crate::error::Source(Arc::new(error));
    let cause = match source.io_error().map(|e| e.kind()) {
        Some(std::io::ErrorKind::StorageFull) => Some("the disk is full (ENOSPC)"),
        Some(std::io::ErrorKind::FileTooLarge) => {
            Some("the file is too large (EFBIG: over the file system's or RLIMIT_FSIZE's size limit)")
        }
        _ => None,
    };
    let text = source.0.to_string();
    let holds = flushed.map(|n| format!("; the file holds the {n} steps of its completed chunks")).unwrap_or_default();
    let reason = match cause {
        Some(cause) => format!("{}: {cause}: {text}{holds}", path.display()),
        None => format!("{}: {text}{holds}", path.display()),
    };
    Error::Log { reason, source: Some(source) }
}

fn open_writer(file: BufWriter<File>, options: &LogOptions) -> Result<mcap::Writer<BufWriter<File>>, mcap::McapError> {
    let compression = match options.compression {
        LogCompression::None => None,
        LogCompression::Zstd => Some(mcap::Compression::Zstd),
        LogCompression::Lz4 => Some(mcap::Compression::Lz4),
    };
    mcap::WriteOptions::new()
        .profile("")
        .library(format!("{} {NSB_VERSION}", env!("CARGO_PKG_NAME")))
        .compression(compression)
        // Chunks are closed by `write_loop` (so it knows what is on disk), never by the writer.
        .chunk_size(None)
        // Buffer each chunk in memory and write it whole: a crash never leaves half a chunk.
        .disable_seeking(true)
        // No zstd worker threads competing with the control thread.
        .compression_threads(0)
        .create(file)
}

/// The writer thread: pop, serialise, write; close a chunk by size or time; stop on request.
fn write_loop(
    mut writer: mcap::Writer<BufWriter<File>>,
    mut consumer: rtrb::Consumer<LogRecord>,
    channels: [u16; 3],
    options: &LogOptions,
    shared: &Shared,
) -> Result<(), mcap::McapError> {
    let mut buffer = Vec::with_capacity(16 * 1024);
    let mut written = 0u64;
    let mut pending_bytes = 0u64;
    let mut last_flush = Instant::now();
    let flush = |writer: &mut mcap::Writer<BufWriter<File>>, written: u64, pending: &mut u64| {
        writer.flush()?;
        *pending = 0;
        shared.flushed.store(written, Ordering::Release);
        shared.chunks.fetch_add(1, Ordering::Relaxed);
        Ok::<_, mcap::McapError>(())
    };
    loop {
        let stop = shared.stop.load(Ordering::Acquire);
        if stop == ABORT {
            // As a crash would: the open chunk (still in memory) is lost, no footer.
            let mut file = writer.into_inner();
            file.flush()?;
            return Ok(());
        }
        let mut popped = false;
        while let Ok(record) = consumer.pop() {
            popped = true;
            pending_bytes += write_record(&mut writer, &mut buffer, &channels, &record, options.start_time_ns)?;
            written += 1;
            shared.written.store(written, Ordering::Release);
            if pending_bytes >= options.chunk_size {
                flush(&mut writer, written, &mut pending_bytes)?;
                last_flush = Instant::now();
            }
            if shared.stop.load(Ordering::Relaxed) == ABORT {
                break;
            }
        }
        if pending_bytes > 0 && last_flush.elapsed() >= options.flush_interval {
            flush(&mut writer, written, &mut pending_bytes)?;
            last_flush = Instant::now();
        }
        if stop == FINISH && !popped {
            // The ring was empty after the stop request: everything pushed before it is in.
            let closing = match shared.closing.lock() {
                Ok(mut c) => std::mem::take(&mut *c),
                Err(poisoned) => std::mem::take(&mut *poisoned.into_inner()),
            };
            if let Some(metadata) = closing.metadata {
                writer.write_metadata(&metadata)?;
            }
            let status = if closing.status.is_empty() { STATUS_COMPLETE.to_string() } else { closing.status };
            let stats = shared.stats();
            let end = BTreeMap::from([
                ("status".to_string(), status),
                ("steps".to_string(), written.to_string()),
                ("dropped".to_string(), stats.dropped.to_string()),
                ("refused".to_string(), stats.refused.to_string()),
            ]);
            writer.write_metadata(&mcap::records::Metadata { name: END_METADATA_NAME.into(), metadata: end })?;
            writer.finish()?;
            shared.flushed.store(written, Ordering::Release);
            let mut file = writer.into_inner();
            file.flush()?;
            file.get_ref().sync_all()?;
            return Ok(());
        }
        if !popped {
            std::thread::park_timeout(options.poll_interval);
        }
    }
}

/// Writes one step's three messages; returns the bytes they add to the open chunk.
fn write_record(
    writer: &mut mcap::Writer<BufWriter<File>>,
    buffer: &mut Vec<u8>,
    channels: &[u16; 3],
    record: &LogRecord,
    start_time_ns: u64,
) -> Result<u64, mcap::McapError> {
    let time = start_time_ns.saturating_add(seconds_to_ns(record.report.time));
    let sequence = record.report.step_index as u32;
    let mut total = 0usize;
    let mut put = |writer: &mut mcap::Writer<BufWriter<File>>,
                   buffer: &mut Vec<u8>,
                   channel_id: u16,
                   message: &dyn erased_ser::Ser|
     -> Result<(), mcap::McapError> {
        buffer.clear();
        message.write_json(buffer).map_err(|e| mcap::McapError::Io(std::io::Error::other(e)))?;
        total += buffer.len() + MESSAGE_OVERHEAD;
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time: time, publish_time: time };
        writer.write_to_known_channel(&header, buffer)
    };
    put(writer, buffer, channels[0], &StateMessage { q: &record.q, dq: &record.dq })?;
    put(writer, buffer, channels[1], &CommandMessage { tau: &record.report.torque })?;
    put(writer, buffer, channels[2], &record.report)?;
    Ok(total as u64)
}

/// Opcode, length, channel, sequence, two times: what a message record adds to its data.
const MESSAGE_OVERHEAD: usize = 1 + 8 + 2 + 4 + 8 + 8;

mod erased_ser {
    /// `serde_json::to_writer` behind a trait object.
    pub trait Ser {
        fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()>;
    }
    impl<T: serde::Serialize> Ser for T {
        fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
            serde_json::to_writer(out, self)
        }
    }
}

/// Control time in s → ns, rounded (so `k · 0.001` s is exactly `k · 10⁶` ns).
pub fn seconds_to_ns(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

/// The control thread's end of the logger. `Send`, so it can be moved into the control thread.
#[derive(Debug)]
pub struct LogProducer {
    producer: rtrb::Producer<LogRecord>,
    shared: Arc<Shared>,
    /// The step index of the last step queued (or dropped for a full ring).
    last_step: Option<u64>,
}

impl LogProducer {
    /// Queues one step. Real-time safe: no allocation, no lock, no system call, never blocks
    /// (a copy of ~1 KB and a few atomic operations). Returns `false` when the step was not
    /// queued ([`LogProducer::try_push`] says why): the ring was full (the writer is behind,
    /// stalled or has failed; a counted drop), or the report is not a new step (counted as
    /// refused).
    #[inline]
    pub fn push(&mut self, q: &VecN, dq: &VecN, report: &Report) -> bool {
        self.try_push(q, dq, report).is_ok()
    }

    /// [`LogProducer::push`], with the reason of a refusal. The log stays readable whatever is
    /// pushed: a report that is not after the last one pushed (the same report after a failed
    /// step, a new run after a reset or a restore) or an empty report (no step yet) is refused
    /// rather than written, since a reader rejects steps out of order.
    #[inline]
    pub fn try_push(&mut self, q: &VecN, dq: &VecN, report: &Report) -> Result<(), PushRefused> {
        let refused = if *report == Report::default() {
            Some(PushRefused::NoStep)
        } else {
            match self.last_step {
                Some(last) if report.step_index <= last => Some(PushRefused::NotNewer { last, got: report.step_index }),
                _ => None,
            }
        };
        if let Some(reason) = refused {
            self.shared.refused.fetch_add(1, Ordering::Relaxed);
            return Err(reason);
        }
        // A dropped step still counts as taken: the next one must come after it.
        self.last_step = Some(report.step_index);
        match self.producer.push(LogRecord { q: *q, dq: *dq, report: *report }) {
            Ok(()) => {
                self.shared.pushed.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(_) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                Err(PushRefused::QueueFull)
            }
        }
    }

    /// Steps refused so far because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// All counters now (as [`LogWriterHandle::stats`]; they stay readable after the handle is
    /// gone). Atomic loads only.
    pub fn stats(&self) -> LogStats {
        self.shared.stats()
    }

    /// Free slots in the ring now.
    pub fn free_slots(&self) -> usize {
        self.producer.slots()
    }
}

/// The owner's end of the logger: counters, and the way to stop the writer thread.
///
/// Dropping it without [`LogWriterHandle::finish`] behaves like
/// [`LogWriterHandle::abort_without_finish`] (the file keeps its completed chunks and has no
/// footer); it deliberately does not finish, so that a forgotten `finish` is visible in the
/// file (a reader reports the missing footer) rather than hidden.
#[derive(Debug)]
pub struct LogWriterHandle {
    thread: Option<JoinHandle<Result<(), Error>>>,
    shared: Arc<Shared>,
    path: PathBuf,
}

impl LogWriterHandle {
    /// The counters now.
    pub fn stats(&self) -> LogStats {
        self.shared.stats()
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The writer thread has stopped on an I/O or MCAP error (pushes will start to drop;
    /// [`LogWriterHandle::finish`] returns the error).
    pub fn failed(&self) -> bool {
        self.shared.failed.load(Ordering::Relaxed)
    }

    /// Drains the ring, closes the last chunk, writes the summary and footer, syncs the file
    /// and joins the writer thread. Call it after the last push (steps pushed concurrently with
    /// `finish` may or may not be written). Not real-time: it waits for the disk.
    pub fn finish(self) -> Result<LogStats, Error> {
        self.finish_with_status(STATUS_COMPLETE)
    }

    /// [`LogWriterHandle::finish`], recording `status` as how the run ended (the metadata
    /// record [`END_METADATA_NAME`]): e.g. `interrupted: SIGTERM` for a run cut short that
    /// still gets a finished file, so that a reader can tell it from a complete run.
    pub fn finish_with_status(self, status: &str) -> Result<LogStats, Error> {
        self.finish_with(status, None)
    }

    /// [`LogWriterHandle::finish_with_status`], writing one more metadata record `name` (after
    /// the last step, before the summary and the [`END_METADATA_NAME`] record with `status`):
    /// the details of how a run ended, say (the daemon's `nsb.stop`).
    pub fn finish_with_metadata(
        self,
        status: &str,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<LogStats, Error> {
        self.finish_with(status, Some(mcap::records::Metadata { name: name.into(), metadata: entries }))
    }

    /// The one finishing path: hands `status` and `metadata` to the writer thread, then stops it.
    fn finish_with(mut self, status: &str, metadata: Option<mcap::records::Metadata>) -> Result<LogStats, Error> {
        let closing = Closing { status: status.to_string(), metadata };
        match self.shared.closing.lock() {
            Ok(mut slot) => *slot = closing,
            Err(poisoned) => *poisoned.into_inner() = closing,
        }
        self.stop(FINISH)
    }

    /// Stops the writer thread as a crash would: steps in completed chunks stay in the file,
    /// the open chunk and the ring's contents are discarded, no summary or footer is written.
    /// For crash-recovery tests; [`LogStats::flushed`] is the number of steps the file holds.
    pub fn abort_without_finish(mut self) -> Result<LogStats, Error> {
        self.stop(ABORT)
    }

    fn stop(&mut self, how: u8) -> Result<LogStats, Error> {
        let Some(thread) = self.thread.take() else {
            return Ok(self.stats());
        };
        self.shared.stop.store(how, Ordering::Release);
        thread.thread().unpark();
        let result = thread.join().unwrap_or_else(|_| Err(Error::log("writer thread panicked")));
        result.map(|()| self.stats())
    }
}

impl Drop for LogWriterHandle {
    fn drop(&mut self) {
        let _ = self.stop(ABORT);
    }
}
