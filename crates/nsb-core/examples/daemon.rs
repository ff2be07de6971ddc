//! A 1 kHz control daemon around a [`RobotInterface`], with a simulated Panda backend.
//!
//! ```text
//! cargo run --release --example daemon -- --config crates/nsb-core/examples/daemon.toml \
//!     --duration 10 --log /tmp/run.mcap
//! ```
//!
//! The loop reads the state, steps the controller, pushes the step into the MCAP logger (a
//! wait-free ring; the writer thread does the I/O) and writes the torque, then sleeps until the
//! next absolute deadline (spinning the last few µs). It allocates nothing: a counting global
//! allocator checks that and the count is printed on exit with the timing statistics.
//! SIGINT stops it cleanly (the log is finished); a second SIGINT exits at once (the log then
//! keeps its completed chunks). See `docs/daemon.md`.

#[path = "daemon/robot.rs"]
mod robot;
#[path = "daemon/timing.rs"]
mod timing;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nsb_core::log::{LogMetadata, LogOptions, Logger};
use nsb_core::model::{Vec6, VecN, DOF};
use nsb_core::{Controller, Params, Variant};
use serde::Deserialize;

use robot::{Push, RobotInterface, SimulatedPanda};
use timing::{us, LoopStats};

// ---------------------------------------------------------------------------------------------
// Allocation check: counts allocations made on the control thread while it is inside a cycle.

struct CountingAllocator;

static ALLOCATIONS_IN_LOOP: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static IN_LOOP: Cell<bool> = const { Cell::new(false) };
}

fn note_allocation() {
    if IN_LOOP.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS_IN_LOOP.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

// ---------------------------------------------------------------------------------------------
// Configuration: the TOML file's top-level keys are `nsb_core::Params`; `[daemon]` and
// `[simulation]` are the daemon's own and are split off before the parameters are parsed.

#[derive(Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct DaemonConfig {
    /// Control period, µs.
    period_us: u64,
    /// Spin (busy-wait) this long before each deadline instead of sleeping, µs.
    spin_us: u64,
    /// Run length, s; 0 = until SIGINT. `--duration` overrides.
    duration: f64,
    /// `bypass` or `constant_gain`.
    variant: Variant,
    /// The URDF, relative to the config file (default: the bundled Panda).
    urdf: Option<PathBuf>,
    /// The TCP frame.
    tcp: String,
    /// Start pose, rad (default: the parameters' `q_desired`).
    q_start: Option<[f64; DOF]>,
    /// Log ring capacity, steps.
    log_queue: usize,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            period_us: 1000,
            spin_us: 50,
            duration: 10.0,
            variant: Variant::Bypass,
            urdf: None,
            tcp: nsb_core::urdf::PANDA_TCP.to_string(),
            q_start: None,
            log_queue: 4096,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct SimulationConfig {
    /// Semi-implicit Euler sub-steps per control period.
    substeps: u32,
    /// Viscous joint friction, N·m·s/rad.
    damping: f64,
    /// The simulated hand's pushes on the TCP.
    push: Vec<PushConfig>,
}

impl Default for SimulationConfig {
    fn default() -> Self {
        SimulationConfig { substeps: 4, damping: 0.0, push: Vec::new() }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PushConfig {
    start: f64,
    duration: f64,
    #[serde(default)]
    force: [f64; 3],
    #[serde(default)]
    moment: [f64; 3],
}

struct Config {
    params: Params,
    daemon: DaemonConfig,
    simulation: SimulationConfig,
    base: PathBuf,
}

fn load_config(path: &Path) -> Result<Config, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let section =
        |table: &mut toml::Table, name: &str| table.remove(name).unwrap_or(toml::Value::Table(Default::default()));
    let daemon: DaemonConfig =
        section(&mut table, "daemon").try_into().map_err(|e| format!("{} [daemon]: {e}", path.display()))?;
    let simulation: SimulationConfig =
        section(&mut table, "simulation").try_into().map_err(|e| format!("{} [simulation]: {e}", path.display()))?;
    // What is left is exactly a `Params` document.
    let rest = toml::to_string(&table).map_err(|e| e.to_string())?;
    let params = Params::from_toml_str(&rest).map_err(|e| format!("{}: {e}", path.display()))?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok(Config { params, daemon, simulation, base })
}

struct Cli {
    config: Option<PathBuf>,
    duration: Option<f64>,
    log: Option<PathBuf>,
}

fn parse_cli() -> Result<Cli, String> {
    let mut cli = Cli { config: None, duration: None, log: None };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--config" => cli.config = Some(value("--config")?.into()),
            "--duration" => cli.duration = Some(value("--duration")?.parse().map_err(|e| format!("--duration: {e}"))?),
            "--log" => cli.log = Some(value("--log")?.into()),
            "-h" | "--help" => {
                println!(
                    "usage: daemon [--config FILE.toml] [--duration SECONDS (0 = until Ctrl-C)] [--log FILE.mcap]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    Ok(cli)
}

// ---------------------------------------------------------------------------------------------

/// Sleeps until `deadline`, spinning for its last `spin`.
fn sleep_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        std::thread::sleep(deadline - now - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

fn main() {
    if let Err(e) = run() {
        eprintln!("daemon: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let cli = parse_cli()?;
    let config_path = cli.config.unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/examples/daemon.toml").into());
    let Config { params, daemon, simulation, base } = load_config(&config_path)?;
    let duration = cli.duration.unwrap_or(daemon.duration);
    let period = Duration::from_micros(daemon.period_us);
    if daemon.period_us == 0 {
        return Err("[daemon] period_us must be > 0".into());
    }
    if (params.dt - period.as_secs_f64()).abs() > 1e-12 {
        eprintln!("daemon: warning: params dt = {} s but the loop period is {} µs", params.dt, daemon.period_us);
    }

    let urdf = match &daemon.urdf {
        Some(p) if p.is_absolute() => p.clone(),
        Some(p) => base.join(p),
        None => concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf").into(),
    };
    let model = nsb_core::urdf::model_from_urdf_file(&urdf, &daemon.tcp).map_err(|e| e.to_string())?;
    let q_start = VecN::from_column_slice(&daemon.q_start.unwrap_or(params.q_desired));
    let mut controller = Controller::new(model.clone(), params, daemon.variant).map_err(|e| e.to_string())?;

    let pushes = simulation
        .push
        .iter()
        .map(|p| Push {
            start: p.start,
            duration: p.duration,
            wrench: Vec6::new(p.force[0], p.force[1], p.force[2], p.moment[0], p.moment[1], p.moment[2]),
        })
        .collect();
    let mut robot =
        SimulatedPanda::new(model, q_start, period.as_secs_f64(), simulation.substeps, simulation.damping, pushes);

    // Logging: the writer thread starts here; the loop only pushes.
    let mut logger = match &cli.log {
        Some(path) => {
            let mut metadata = LogMetadata::from_controller(&controller);
            metadata.extra.insert("backend".into(), robot.name().into());
            metadata.extra.insert("period_us".into(), daemon.period_us.to_string());
            metadata.extra.insert("config".into(), config_path.display().to_string());
            let options =
                LogOptions { queue_capacity: daemon.log_queue, start_time_ns: unix_time_ns(), ..Default::default() };
            Some(Logger::start_with_options(path, metadata, options).map_err(|e| e.to_string())?)
        }
        None => None,
    };

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                eprintln!("daemon: second SIGINT, exiting without finishing the log");
                std::process::exit(130);
            }
        })
        .map_err(|e| format!("cannot install the SIGINT handler: {e}"))?;
    }

    // The controller starts its run at the robot's current pose (as on a real robot).
    let (q0, _) = robot.read_state().map_err(|e| e.to_string())?;
    controller.reset(q0.as_slice()).map_err(|e| e.to_string())?;

    let total_steps = if duration > 0.0 { (duration / period.as_secs_f64()).round() as u64 } else { u64::MAX };
    println!(
        "daemon: {} ({}), {:?}, period {} µs, {} s{}",
        controller.model().name,
        robot.name(),
        daemon.variant,
        daemon.period_us,
        if duration > 0.0 { duration.to_string() } else { "until Ctrl-C".into() },
        cli.log.as_ref().map(|p| format!(", logging to {}", p.display())).unwrap_or_default()
    );

    let spin = Duration::from_micros(daemon.spin_us);
    let period_us = us(period);
    let mut stats = LoopStats::default();
    let mut steps = 0u64;
    let mut loop_error: Option<String> = None;
    let tcp_start = robot.tcp_position();
    let mut max_displacement = 0.0f64;
    let mut max_wrench = 0.0f64;
    let mut min_tank = f64::INFINITY;
    let self_paced = robot.paces_the_loop();
    let producer = logger.as_mut().map(|(producer, _)| producer);
    let mut producer = producer;

    let start = Instant::now();
    let mut deadline = start;
    let mut last_wake: Option<Instant> = None;
    while steps < total_steps && !stop.load(Ordering::Relaxed) {
        if !self_paced {
            sleep_until(deadline, spin);
        }
        let wake = Instant::now();
        if !self_paced {
            stats.wake_latency.add(us(wake.saturating_duration_since(deadline)));
        }
        if let Some(previous) = last_wake {
            stats.period_error.add(us(wake - previous) - period_us);
        }
        last_wake = Some(wake);

        IN_LOOP.with(|f| f.set(true));
        let (q, dq) = match robot.read_state() {
            Ok(state) => state,
            Err(e) => {
                IN_LOOP.with(|f| f.set(false));
                loop_error = Some(format!("read_state: {e}"));
                break;
            }
        };
        let t_step = Instant::now();
        let report = match controller.step(q.as_slice(), dq.as_slice()) {
            Ok(report) => *report,
            Err(e) => {
                // A real backend would hold the brakes here; the error text may allocate.
                IN_LOOP.with(|f| f.set(false));
                loop_error = Some(format!("controller step {steps}: {e}"));
                break;
            }
        };
        let t_push = Instant::now();
        if let Some(producer) = producer.as_deref_mut() {
            producer.push(&q, &dq, &report);
        }
        let t_write = Instant::now();
        let written = robot.write_torque(&report.torque);
        let t_end = Instant::now();
        IN_LOOP.with(|f| f.set(false));
        if let Err(e) = written {
            loop_error = Some(format!("write_torque: {e}"));
            break;
        }

        stats.step.add(us(t_push - t_step));
        stats.push.add(us(t_write - t_push));
        stats.backend.add(us(t_end - t_write));
        stats.cycle.add(us(t_end - wake));
        max_displacement = max_displacement.max((report.tcp_position - tcp_start).norm());
        max_wrench = max_wrench.max(report.external_wrench.fixed_rows::<3>(0).norm());
        min_tank = min_tank.min(report.tank_energy);
        steps += 1;

        deadline += period;
        if !self_paced {
            let now = Instant::now();
            if now > deadline {
                stats.overruns += 1;
                // More than a whole period behind: drop the missed deadlines instead of
                // running a burst of back-to-back cycles.
                while deadline + period <= now {
                    deadline += period;
                    stats.skipped += 1;
                }
            }
        }
    }
    let elapsed = start.elapsed();
    let allocations = ALLOCATIONS_IN_LOOP.load(Ordering::Relaxed);

    println!(
        "daemon: stopped after {steps} steps in {:.3} s ({}){}",
        elapsed.as_secs_f64(),
        if stop.load(Ordering::Relaxed) { "SIGINT" } else { "duration reached" },
        loop_error.as_ref().map(|e| format!(" — error: {e}")).unwrap_or_default()
    );
    stats.print(period_us);
    println!("  allocations in the control loop: {allocations}");
    let report = controller.report();
    println!(
        "controller: max TCP displacement {:.3} m, max |F_e| {:.2} N, tank {:.3} J (min {:.3} J), β {:.3}, simulation failures {}",
        max_displacement, max_wrench, report.tank_energy, min_tank, report.beta, robot.failures
    );
    if let Some((producer, writer)) = logger {
        drop(producer);
        let path = writer.path().to_path_buf();
        let log = writer.finish().map_err(|e| e.to_string())?;
        let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        println!(
            "log: {} steps written ({} messages), {} dropped, {} chunks, {:.2} MB → {}",
            log.written,
            3 * log.written,
            log.dropped,
            log.chunks,
            size as f64 / 1e6,
            path.display()
        );
    }
    match loop_error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}
