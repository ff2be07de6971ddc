//! The control thread's cost of logging: `Controller::step` + `LogProducer::push` against
//! `Controller::step` alone, with the real logger (writer thread serialising and writing MCAP
//! to a temporary file) running. Prints the ratio of the medians at the end (near 1 is the
//! goal).
//!
//! A paired A/B measurement follows (alternating blocks with and without logging), whose ratio
//! is the one to trust on a machine with drifting load.
//!
//! Every variant times blocks of `BLOCK` steps with `iter_custom`; between blocks every variant
//! pauses (untimed) and the logging variants wait until the writer has drained the ring, so
//! that every push is a real push and never the cheaper "full ring, count a drop" path — at
//! benchmark speed (~10⁵ steps/s, 100× the control rate) the writer could not keep up
//! otherwise.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::Criterion;
use nsb_core::log::{LogMetadata, LogOptions, Logger};
use nsb_core::model::VecN;
use nsb_core::{Controller, Params, Variant};

const BLOCK: u64 = 256;
const QUEUE: usize = 4096;

fn panda() -> nsb_core::Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    nsb_core::urdf::model_from_urdf_file(path, nsb_core::urdf::PANDA_TCP).expect("bundled Panda")
}

fn controller() -> Controller {
    let mut controller = Controller::new(panda(), Params::default(), Variant::Bypass).unwrap();
    controller.step(&Q, &DQ).unwrap();
    controller
}

const Q: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
const DQ: [f64; 7] = [0.1, -0.2, 0.15, 0.1, -0.05, 0.2, 0.1];

fn temp_log(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("nsb-bench-{}-{name}.mcap", std::process::id()))
}

fn logging(c: &mut Criterion) {
    let q = VecN::from_column_slice(&Q);
    let dq = VecN::from_column_slice(&DQ);
    let mut group = c.benchmark_group("logging");
    group.measurement_time(Duration::from_secs(8));

    // Off: the step alone.
    let mut off = controller();
    group.bench_function("step_log_off", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0;
            while done < iters {
                // The same untimed pause as the logging variants take (equal cache/frequency state).
                std::thread::sleep(Duration::from_micros(200));
                let n = BLOCK.min(iters - done);
                let start = Instant::now();
                for _ in 0..n {
                    let report = off.step(std::hint::black_box(&Q), std::hint::black_box(&DQ)).unwrap();
                    std::hint::black_box(report.torque[0]);
                }
                total += start.elapsed();
                done += n;
            }
            total
        })
    });

    // On: the step and a push of (q, dq, report) into the running logger.
    let mut on = controller();
    let path = temp_log("on");
    let options = LogOptions { queue_capacity: QUEUE, ..LogOptions::default() };
    let (mut producer, writer) = Logger::start_with_options(&path, LogMetadata::from_controller(&on), options).unwrap();
    group.bench_function("step_log_on", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0;
            while done < iters {
                std::thread::sleep(Duration::from_micros(200)); // untimed: let the writer drain
                while producer.free_slots() < QUEUE - 8 {
                    std::thread::sleep(Duration::from_micros(200));
                }
                let n = BLOCK.min(iters - done);
                let start = Instant::now();
                for _ in 0..n {
                    let report = *on.step(std::hint::black_box(&Q), std::hint::black_box(&DQ)).unwrap();
                    std::hint::black_box(producer.push(&q, &dq, &report));
                }
                total += start.elapsed();
                done += n;
            }
            total
        })
    });

    // The push alone (the same report every time).
    let report = *on.report();
    group.bench_function("push_only", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0;
            while done < iters {
                std::thread::sleep(Duration::from_micros(200));
                while producer.free_slots() < QUEUE - 8 {
                    std::thread::sleep(Duration::from_micros(200));
                }
                let n = BLOCK.min(iters - done);
                let start = Instant::now();
                for _ in 0..n {
                    std::hint::black_box(producer.push(std::hint::black_box(&q), &dq, &report));
                }
                total += start.elapsed();
                done += n;
            }
            total
        })
    });
    group.finish();
    let stats = writer.finish().unwrap();
    assert_eq!(stats.dropped, 0, "every timed push was a real push");
    let _ = std::fs::remove_file(&path);
}

/// The median of a benchmark from criterion's `estimates.json`, ns.
fn median_ns(name: &str) -> Option<f64> {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target")));
    let path = target.join("criterion").join("logging").join(name).join("new").join("estimates.json");
    let text = std::fs::read_to_string(path).ok()?;
    let value: serde_json::Value = serde_json::from_str(&text).ok()?;
    value["median"]["point_estimate"].as_f64()
}

/// A paired measurement, robust to a machine whose load drifts (criterion runs the variants one
/// after the other): blocks of `BLOCK` steps with and without the push alternate, each after
/// the same untimed pause (in which the writer drains the ring); returns the medians of the
/// per-step times of each, ns.
fn paired(pairs: usize) -> (f64, f64) {
    let q = VecN::from_column_slice(&Q);
    let dq = VecN::from_column_slice(&DQ);
    let mut off = controller();
    let mut on = controller();
    let path = temp_log("paired");
    let options = LogOptions { queue_capacity: QUEUE, ..LogOptions::default() };
    let (mut producer, writer) = Logger::start_with_options(&path, LogMetadata::from_controller(&on), options).unwrap();
    let mut times_off = Vec::with_capacity(pairs);
    let mut times_on = Vec::with_capacity(pairs);
    let pause = |producer: &nsb_core::log::LogProducer| {
        std::thread::sleep(Duration::from_micros(200));
        while producer.free_slots() < QUEUE - 8 {
            std::thread::sleep(Duration::from_micros(200));
        }
    };
    for i in 0..pairs {
        for variant in [i % 2, 1 - i % 2] {
            pause(&producer);
            let start = Instant::now();
            if variant == 0 {
                for _ in 0..BLOCK {
                    let report = off.step(std::hint::black_box(&Q), std::hint::black_box(&DQ)).unwrap();
                    std::hint::black_box(report.torque[0]);
                }
                times_off.push(start.elapsed().as_secs_f64() * 1e9 / BLOCK as f64);
            } else {
                for _ in 0..BLOCK {
                    let report = *on.step(std::hint::black_box(&Q), std::hint::black_box(&DQ)).unwrap();
                    std::hint::black_box(producer.push(&q, &dq, &report));
                }
                times_on.push(start.elapsed().as_secs_f64() * 1e9 / BLOCK as f64);
            }
        }
    }
    let stats = writer.finish().unwrap();
    assert_eq!(stats.dropped, 0);
    let _ = std::fs::remove_file(&path);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (median(&mut times_off), median(&mut times_on))
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    logging(&mut criterion);
    criterion.final_summary();
    if let (Some(off), Some(on)) = (median_ns("step_log_off"), median_ns("step_log_on")) {
        let push = median_ns("push_only").map(|p| format!(", push alone {p:.1} ns")).unwrap_or_default();
        println!(
            "logging (criterion medians): step {off:.1} ns off, {on:.1} ns on: ratio on/off {:.3}{push}",
            on / off
        );
    }
    // Skip the paired run when criterion was asked for a subset (e.g. `--bench logging push`)
    // or only to list / test the benchmarks.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    if args.iter().all(|a| a.starts_with("--") && a != "--list" && a != "--test") {
        let (off, on) = paired(2000);
        println!("logging (paired blocks, medians): step {off:.1} ns off, {on:.1} ns on: ratio on/off {:.3}", on / off);
    }
}
