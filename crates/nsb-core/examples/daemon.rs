//! A 1 kHz control daemon around a [`RobotInterface`]: a simulated Panda, or (cargo feature
//! `franka`) a Franka FR3/Panda over the Franka Control Interface through franka-rs.
//!
//! ```text
//! cargo run --release --example daemon -- --config crates/nsb-core/examples/daemon.toml \
//!     --duration 10 --log run.mcap
//! cargo run --release --features franka --example daemon -- \
//!     --config crates/nsb-core/examples/daemon_franka.toml --address 172.16.0.2 --log run.mcap
//! ```
//!
//! Each cycle reads the state (the FCI backend waits for the robot's next state; the simulation
//! sleeps to an absolute deadline with `clock_nanosleep`), steps the controller with the
//! measured period, pushes the step into the MCAP logger (a wait-free ring; the writer thread
//! does the I/O) and writes the torque. The loop allocates nothing: a counting global allocator
//! checks that and the count is printed on exit with the timing statistics.
//!
//! Every way out ends the same way: the torque without gravity is ramped down to zero at the
//! rate limit (gravity only), the motion is finished, a metadata record `nsb.stop` with the
//! reason goes into the log, and the log is finished. A step error (a rejected or non-finite
//! state included), a communication error or a backend error is a fault: stderr says why and
//! the exit code is 1. SIGINT, SIGTERM and SIGHUP stop it cleanly (exit code 0); a second one
//! exits at once (the log then keeps its completed chunks). See `docs/daemon.md`.

#[cfg(feature = "franka")]
#[path = "daemon/franka.rs"]
mod franka_backend;
#[path = "daemon/realtime.rs"]
mod realtime;
#[path = "daemon/robot.rs"]
mod robot;
#[path = "daemon/timing.rs"]
mod timing;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nsb_core::log::{LogMetadata, LogOptions, LogRecord, LogWriterHandle, Logger};
use nsb_core::model::{Vec6, VecN, DOF};
use nsb_core::{Controller, Params, Report, Variant};
use serde::Deserialize;

use realtime::{now_ns, sleep_until_ns, stop_signal, RealtimeOptions};
use robot::{Push, RobotInterface, SimulatedPanda};
use timing::LoopStats;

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
// Configuration: the TOML file's top-level keys are `nsb_core::Params`; `[daemon]`,
// `[simulation]`, `[realtime]` and `[franka]` are the daemon's own and are split off before the
// parameters are parsed.

/// Which robot the daemon drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Backend {
    /// The simulated Panda of `daemon/robot.rs`.
    Simulation,
    /// A Franka arm over FCI (feature `franka`).
    Franka,
}

/// The largest log ring, steps (~4.4 min at 1 kHz, ~270 MB of `LogRecord`s): a larger ring is
/// a configuration mistake, not a wish.
const MAX_LOG_QUEUE: usize = 1 << 18;

#[derive(Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct DaemonConfig {
    /// `simulation` or `franka`.
    backend: Backend,
    /// Control period, µs (the FCI's is 1000).
    period_us: u64,
    /// Spin (busy-wait) this long before each deadline instead of sleeping, µs.
    spin_us: u64,
    /// Run length, s; 0 = until a stop signal. `--duration` overrides.
    duration: f64,
    /// `bypass` or `constant_gain`.
    variant: Variant,
    /// The URDF, relative to the config file (default: the bundled Panda for the simulation,
    /// the URDF the robot serves for `franka`).
    urdf: Option<PathBuf>,
    /// The TCP frame.
    tcp: String,
    /// Start pose of the simulation, rad (default: the parameters' `q_desired`).
    q_start: Option<[f64; DOF]>,
    /// Log ring capacity, steps (1 ..= 262144).
    log_queue: usize,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            backend: Backend::Simulation,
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

/// `[franka]`: parsed into `franka_backend::FrankaOptions` when the feature is on; kept as TOML
/// otherwise, so that a config file works with either build.
#[cfg(feature = "franka")]
type FrankaConfig = franka_backend::FrankaOptions;
#[cfg(not(feature = "franka"))]
type FrankaConfig = toml::Table;

struct Config {
    params: Params,
    daemon: DaemonConfig,
    simulation: SimulationConfig,
    realtime: RealtimeOptions,
    franka: FrankaConfig,
    base: PathBuf,
}

fn load_config(path: &Path) -> Result<Config, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    fn section<T: serde::de::DeserializeOwned>(table: &mut toml::Table, name: &str, path: &Path) -> Result<T, String> {
        table
            .remove(name)
            .unwrap_or(toml::Value::Table(Default::default()))
            .try_into()
            .map_err(|e| format!("{} [{name}]: {e}", path.display()))
    }
    let daemon: DaemonConfig = section(&mut table, "daemon", path)?;
    let simulation: SimulationConfig = section(&mut table, "simulation", path)?;
    let realtime: RealtimeOptions = section(&mut table, "realtime", path)?;
    let franka: FrankaConfig = section(&mut table, "franka", path)?;
    // What is left is exactly a `Params` document.
    let rest = toml::to_string(&table).map_err(|e| e.to_string())?;
    let params = Params::from_toml_str(&rest).map_err(|e| format!("{}: {e}", path.display()))?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok(Config { params, daemon, simulation, realtime, franka, base })
}

struct Cli {
    config: Option<PathBuf>,
    duration: Option<f64>,
    log: Option<PathBuf>,
    address: Option<String>,
    /// Test hook: the state of this step gets a NaN velocity (a corrupt state, as a fault).
    inject_nan_at: Option<u64>,
}

const USAGE: &str = "usage: daemon [--config FILE.toml] [--duration SECONDS (0 = until a stop signal)] \
[--log FILE.mcap] [--address HOST[:PORT] (the franka backend's robot)] [--inject-nan-at STEP (test hook)]";

fn parse_cli() -> Result<Cli, String> {
    let mut cli = Cli { config: None, duration: None, log: None, address: None, inject_nan_at: None };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--config" => cli.config = Some(value("--config")?.into()),
            "--duration" => {
                let text = value("--duration")?;
                cli.duration = Some(text.parse().map_err(|e| format!("--duration `{text}`: {e}"))?);
            }
            "--log" => cli.log = Some(value("--log")?.into()),
            "--address" => cli.address = Some(value("--address")?),
            "--inject-nan-at" => {
                let text = value("--inject-nan-at")?;
                cli.inject_nan_at = Some(text.parse().map_err(|e| format!("--inject-nan-at `{text}`: {e}"))?);
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    Ok(cli)
}

/// A run length in s: finite and ≥ 0 (0 = until a stop signal). `what` names the argument.
fn check_duration(duration: f64, what: &str) -> Result<f64, String> {
    if duration.is_finite() && duration >= 0.0 {
        Ok(duration)
    } else {
        Err(format!("{what} must be a finite number of seconds ≥ 0 (0 = until a stop signal), not {duration}"))
    }
}

/// Checks what the daemon's settings must agree on; errors name the setting.
fn check_daemon_config(daemon: &DaemonConfig, params: &Params) -> Result<(), String> {
    if daemon.period_us == 0 || daemon.period_us > 1_000_000 {
        return Err(format!("[daemon] period_us must be in 1 ..= 1000000, not {}", daemon.period_us));
    }
    if daemon.backend == Backend::Franka && daemon.period_us != 1000 {
        return Err(format!(
            "[daemon] period_us must be 1000 for the franka backend (FCI runs at 1 kHz), not {}",
            daemon.period_us
        ));
    }
    // dt is the nominal period: the controller is tuned and its limits scaled for it, and each
    // step uses the measured period around it. A dt that is not the loop's period is a mistake.
    let period = daemon.period_us as f64 * 1e-6;
    if (params.dt - period).abs() > 1e-9 * period {
        return Err(format!(
            "the parameter dt = {} s is not the loop period [daemon] period_us = {} µs: set dt = {period}",
            params.dt, daemon.period_us
        ));
    }
    if daemon.log_queue == 0 || daemon.log_queue > MAX_LOG_QUEUE {
        return Err(format!(
            "[daemon] log_queue must be in 1 ..= {MAX_LOG_QUEUE} steps (each ~{} bytes), not {}",
            std::mem::size_of::<LogRecord>(),
            daemon.log_queue
        ));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------

fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// The controller step with the period the robot measured (the nominal one for the first
/// state of a run).
fn step_with_period<'c>(
    controller: &'c mut Controller,
    q: &VecN,
    dq: &VecN,
    period: f64,
) -> Result<&'c Report, nsb_core::Error> {
    controller.step_with_period(q.as_slice(), dq.as_slice(), period)
}

/// Why the loop ended.
enum Stop {
    Duration,
    Signal(i32),
    Fault(String),
}

/// Prints, once a second, the deadline misses and log drops of that second (if any), from
/// counters only; owns the log writer until the loop is over.
struct Monitor {
    misses: Arc<AtomicU64>,
    done: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Option<LogWriterHandle>>,
}

impl Monitor {
    fn start(writer: Option<LogWriterHandle>) -> Result<Monitor, String> {
        let misses = Arc::new(AtomicU64::new(0));
        let done = Arc::new(AtomicBool::new(false));
        let (thread_misses, thread_done) = (Arc::clone(&misses), Arc::clone(&done));
        let thread = std::thread::Builder::new()
            .name("nsb-monitor".into())
            .spawn(move || {
                let (mut last_misses, mut last_dropped, mut seconds, mut failed_reported) = (0, 0, 0u64, false);
                while !thread_done.load(Ordering::Relaxed) {
                    std::thread::park_timeout(Duration::from_secs(1));
                    if thread_done.load(Ordering::Relaxed) {
                        break;
                    }
                    seconds += 1;
                    let misses = thread_misses.load(Ordering::Relaxed);
                    let dropped = writer.as_ref().map(|w| w.stats().dropped).unwrap_or(0);
                    if misses > last_misses || dropped > last_dropped {
                        eprintln!(
                            "daemon: [{seconds} s] {} deadline misses ({misses} in all), {} log steps dropped ({dropped} in all)",
                            misses - last_misses,
                            dropped - last_dropped
                        );
                    }
                    if !failed_reported && writer.as_ref().is_some_and(|w| w.failed()) {
                        eprintln!("daemon: [{seconds} s] the log writer failed; steps are being dropped");
                        failed_reported = true;
                    }
                    (last_misses, last_dropped) = (misses, dropped);
                }
                writer
            })
            .map_err(|e| format!("cannot start the monitor thread: {e}"))?;
        Ok(Monitor { misses, done, thread })
    }

    fn stop(self) -> Option<LogWriterHandle> {
        self.done.store(true, Ordering::Relaxed);
        self.thread.thread().unpark();
        self.thread.join().unwrap_or(None)
    }
}

fn main() {
    match run() {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("daemon: error: {e}");
            std::process::exit(2);
        }
    }
}

/// Sets up and runs; `Ok(exit code)` once a run happened (1 after a fault), `Err` before.
fn run() -> Result<i32, String> {
    let cli = parse_cli()?;
    let config_path = cli.config.unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/examples/daemon.toml").into());
    #[allow(unused_mut)]
    let Config { params, mut daemon, simulation, realtime, mut franka, base } = load_config(&config_path)?;
    daemon.duration = check_duration(daemon.duration, "[daemon] duration")?;
    let duration = match cli.duration {
        Some(d) => check_duration(d, "--duration")?,
        None => daemon.duration,
    };
    if let Some(address) = cli.address {
        daemon.backend = Backend::Franka;
        #[cfg(feature = "franka")]
        {
            franka.address = address;
        }
        #[cfg(not(feature = "franka"))]
        let _ = address;
    }
    check_daemon_config(&daemon, &params)?;
    realtime::install_stop_signals()?;
    let urdf_file = |default: Option<PathBuf>| match &daemon.urdf {
        Some(p) if p.is_absolute() => Some(p.clone()),
        Some(p) => Some(base.join(p)),
        None => default,
    };
    let setup = Setup {
        config_path: &config_path,
        daemon: &daemon,
        realtime: &realtime,
        log: cli.log.as_deref(),
        duration,
        inject_nan_at: cli.inject_nan_at,
    };

    match daemon.backend {
        Backend::Simulation => {
            let _ = &franka;
            let urdf = urdf_file(Some(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf").into()))
                .unwrap_or_default();
            let model = nsb_core::urdf::model_from_urdf_file(&urdf, &daemon.tcp).map_err(|e| e.to_string())?;
            let q_start = VecN::from_column_slice(&daemon.q_start.unwrap_or(params.q_desired));
            let controller = Controller::new(model.clone(), params, daemon.variant).map_err(|e| e.to_string())?;
            let pushes = simulation
                .push
                .iter()
                .map(|p| Push {
                    start: p.start,
                    duration: p.duration,
                    wrench: Vec6::new(p.force[0], p.force[1], p.force[2], p.moment[0], p.moment[1], p.moment[2]),
                })
                .collect();
            let period = daemon.period_us as f64 * 1e-6;
            let mut robot =
                SimulatedPanda::new(model, q_start, period, simulation.substeps, simulation.damping, pushes);
            let outcome = run_loop(&mut robot, controller, &setup, q_start)?;
            println!("simulation: integration failures {}", robot.failures);
            Ok(outcome)
        }
        #[cfg(feature = "franka")]
        Backend::Franka => {
            let (robot, served_urdf) = franka_backend::FrankaArm::connect(&franka)?;
            let model = match (urdf_file(None), served_urdf) {
                (Some(file), _) => nsb_core::urdf::model_from_urdf_file(&file, &daemon.tcp),
                (None, Some(urdf)) => nsb_core::urdf::model_from_urdf_str(&urdf, &daemon.tcp),
                (None, None) => {
                    return Err("the robot serves no URDF (FCI v5): set [daemon] urdf to the arm's URDF".into())
                }
            }
            .map_err(|e| e.to_string())?;
            let controller = Controller::new(model.clone(), params, daemon.variant).map_err(|e| e.to_string())?;
            let mut arm = franka_backend::FrankaArm::new(robot, model);
            let q0 = arm.current_q()?;
            arm.start()?;
            let outcome = run_loop(&mut arm, controller, &setup, q0);
            println!(
                "franka: robot time {:.3} s, cycles lost {}, lowest control_command_success_rate {:.3}",
                arm.robot_time, arm.lost_cycles, arm.min_success_rate
            );
            outcome
        }
        #[cfg(not(feature = "franka"))]
        Backend::Franka => {
            Err("this daemon was built without the `franka` feature (cargo run --features franka ...)".into())
        }
    }
}

struct Setup<'a> {
    config_path: &'a Path,
    daemon: &'a DaemonConfig,
    realtime: &'a RealtimeOptions,
    log: Option<&'a Path>,
    duration: f64,
    inject_nan_at: Option<u64>,
}

/// The control loop and its ending; returns the exit code.
fn run_loop<R: RobotInterface>(
    robot: &mut R,
    mut controller: Controller,
    setup: &Setup,
    q0: VecN,
) -> Result<i32, String> {
    let daemon = setup.daemon;
    let period_ns = daemon.period_us * 1000;
    let nominal_period = daemon.period_us as f64 * 1e-6;

    // Logging: the writer thread starts here; the loop only pushes.
    let (mut producer, writer) = match setup.log {
        Some(path) => {
            let mut metadata = LogMetadata::from_controller(&controller);
            metadata.extra.insert("backend".into(), robot.name().into());
            metadata.extra.insert("period_us".into(), daemon.period_us.to_string());
            metadata.extra.insert("config".into(), setup.config_path.display().to_string());
            let options =
                LogOptions { queue_capacity: daemon.log_queue, start_time_ns: unix_time_ns(), ..Default::default() };
            let (producer, writer) = Logger::start_with_options(path, metadata, options).map_err(|e| e.to_string())?;
            (Some(producer), Some(writer))
        }
        None => (None, None),
    };
    let monitor = Monitor::start(writer)?;
    // After the other threads exist, so that they keep the normal scheduler.
    let applied = realtime::apply(setup.realtime)?;

    // A robot that adds gravity itself checks the rate of τ − g: limit that (and book it).
    controller.set_torque_rate_without_gravity(robot.compensates_gravity());
    // The controller starts its run at the robot's current pose (as on a real robot).
    controller.reset(q0.as_slice()).map_err(|e| e.to_string())?;
    println!(
        "daemon: {} ({}), {:?}, step code {}, period {} µs, {}{}{}",
        controller.model().name,
        robot.name(),
        daemon.variant,
        controller.code_path().name(), // which compiled copy of the step this CPU runs (nsb_core::cpu)
        daemon.period_us,
        if setup.duration > 0.0 { format!("{} s", setup.duration) } else { "until a stop signal".into() },
        setup.log.map(|p| format!(", logging to {}", p.display())).unwrap_or_default(),
        if applied.is_empty() { String::new() } else { format!(", real time: {}", applied.join(", ")) }
    );

    let spin_ns = daemon.spin_us * 1000;
    let mut stats = LoopStats::default();
    let mut steps = 0u64;
    let mut control_time = 0.0f64;
    let tcp_start = {
        let mut data = nsb_core::model::Data::new(controller.model());
        nsb_core::dynamics::forward_kinematics(controller.model(), &mut data, &q0);
        data.tcp_position
    };
    let mut max_displacement = 0.0f64;
    let mut max_wrench = 0.0f64;
    let mut min_tank = f64::INFINITY;
    let self_paced = robot.paces_the_loop();
    let us = |ns: u64| ns as f64 * 1e-3;

    let start = now_ns();
    let mut deadline = start;
    let mut last_wake: Option<u64> = None;
    let stop = loop {
        if setup.duration > 0.0 && control_time >= setup.duration - 0.5 * nominal_period {
            break Stop::Duration;
        }
        if stop_signal() != 0 {
            break Stop::Signal(stop_signal());
        }
        if !self_paced {
            sleep_until_ns(deadline, spin_ns);
        }

        IN_LOOP.with(|f| f.set(true));
        let read = robot.read_state();
        let wake = now_ns();
        let state = match read {
            Ok(state) => state,
            Err(e) => {
                IN_LOOP.with(|f| f.set(false));
                break Stop::Fault(format!("communication: {e}"));
            }
        };
        if !self_paced {
            stats.wake_latency.add(us(wake.saturating_sub(deadline)));
        }
        if let Some(previous) = last_wake {
            stats.period_error.add(us(wake - previous) - us(period_ns));
        }
        last_wake = Some(wake);
        let period = state.period.unwrap_or(nominal_period);
        let cycles = (period / nominal_period).round();
        if cycles > 1.0 {
            stats.lost_cycles += cycles as u64 - 1;
        }
        let mut dq = state.dq;
        if setup.inject_nan_at == Some(steps) {
            dq[0] = f64::NAN;
        }

        let t_step = now_ns();
        let report = match step_with_period(&mut controller, &state.q, &dq, period) {
            Ok(report) => *report,
            Err(e) => {
                IN_LOOP.with(|f| f.set(false));
                break Stop::Fault(format!("controller step {steps} refused the state: {e}"));
            }
        };
        let t_push = now_ns();
        if let Some(producer) = producer.as_mut() {
            producer.push(&state.q, &dq, &report);
        }
        let t_write = now_ns();
        let written = robot.write_torque(&report.torque);
        let t_end = now_ns();
        IN_LOOP.with(|f| f.set(false));
        if let Err(e) = written {
            break Stop::Fault(format!("write_torque: {e}"));
        }

        stats.step.add(us(t_push - t_step));
        stats.push.add(us(t_write - t_push));
        stats.backend.add(us(t_end - t_write));
        stats.cycle.add(us(t_end - wake));
        max_displacement = max_displacement.max((report.tcp_position - tcp_start).norm());
        max_wrench = max_wrench.max(report.external_wrench.fixed_rows::<3>(0).norm());
        min_tank = min_tank.min(report.tank_energy);
        steps += 1;
        control_time += period;

        if !self_paced {
            deadline += period_ns;
            let now = now_ns();
            if now > deadline {
                stats.overruns += 1;
                // More than a whole period behind: drop the missed deadlines instead of
                // running a burst of back-to-back cycles.
                while deadline + period_ns <= now {
                    deadline += period_ns;
                    stats.skipped += 1;
                }
            }
        }
        monitor.misses.store(stats.deadline_misses(), Ordering::Relaxed);
    };
    let elapsed = now_ns() - start;
    let allocations = ALLOCATIONS_IN_LOOP.load(Ordering::Relaxed);

    // Every ending: ramp the torque without gravity down to zero, then finish the motion.
    let max_step = controller.params().torque_rate_max * nominal_period;
    let safe = robot.safe_stop(max_step, 2000);
    let why = match &stop {
        Stop::Duration => "duration reached".to_string(),
        Stop::Signal(s) => format!("{} received", realtime::signal_name(*s)),
        Stop::Fault(reason) => format!("fault: {reason}"),
    };
    let safe_text = match &safe {
        Ok(cycles) => format!("safe torque (gravity only) reached after {cycles} ramp cycles, motion finished"),
        Err(e) => format!("safe torque NOT commanded: {e}"),
    };
    println!("daemon: stopped after {steps} steps in {:.3} s ({why}); {safe_text}", elapsed as f64 * 1e-9);
    stats.print(us(period_ns));
    println!("  allocations in the control loop: {allocations}");
    let report = controller.report();
    println!(
        "controller: max TCP displacement {:.3} m, max |F_e| {:.2} N, tank {:.3} J (min {:.3} J), β {:.3}",
        max_displacement, max_wrench, report.tank_energy, min_tank, report.beta
    );

    let writer = monitor.stop();
    drop(producer);
    let mut log_error = None;
    if let Some(writer) = writer {
        let path = writer.path().to_path_buf();
        let mut entries = BTreeMap::new();
        entries.insert(
            "kind".to_string(),
            match &stop {
                Stop::Duration => "duration",
                Stop::Signal(_) => "signal",
                Stop::Fault(_) => "fault",
            }
            .to_string(),
        );
        entries.insert("reason".into(), why.clone());
        entries.insert("safe_stop".into(), safe_text.clone());
        entries.insert("steps".into(), steps.to_string());
        entries.insert("deadline_misses".into(), stats.deadline_misses().to_string());
        entries.insert("lost_cycles".into(), stats.lost_cycles.to_string());
        match writer.finish_with_metadata("nsb.stop", entries) {
            Ok(log) => {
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
            Err(e) => log_error = Some(e.to_string()),
        }
    }
    let mut code = 0;
    if let Stop::Fault(reason) = &stop {
        eprintln!("daemon: FAULT: {reason}; {safe_text}");
        code = 1;
    } else if let Err(e) = &safe {
        eprintln!("daemon: error: {e}");
        code = 1;
    }
    if let Some(e) = log_error {
        eprintln!("daemon: error: the log could not be finished: {e}");
        code = 1;
    }
    Ok(code)
}
