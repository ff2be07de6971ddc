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
//! A run goes through phases (`daemon/lifecycle.rs`): setup, connecting (franka), starting,
//! running, stopping; each but running has a time limit, and a watchdog thread ends a run stuck
//! in one, or one that a stop signal reaches where the control thread cannot answer it. Every
//! way out ends the same way: after the loop, the torque without gravity is ramped down to zero
//! at the rate limit (gravity only) and the motion finished; then a metadata record `nsb.stop`
//! and the end status (`complete`, `interrupted: SIGTERM`, `fault: REASON`) go into the log and
//! the log is finished. A step error (a rejected or non-finite state included), a communication
//! error, a backend error or a time limit is a fault: stderr says why and the exit code is 1.
//! SIGINT, SIGTERM and SIGHUP stop it cleanly (exit code 0); a second one cuts the safe stop
//! short, a third exits at once without the log. A configuration error (every value has a
//! bound, `daemon/config.rs`) is exit code 2, before anything runs, and writes no log. See
//! `docs/daemon.md`.

#[path = "daemon/config.rs"]
mod config;
#[cfg(feature = "franka")]
#[path = "daemon/franka.rs"]
mod franka_backend;
#[path = "daemon/lifecycle.rs"]
mod lifecycle;
#[path = "daemon/realtime.rs"]
mod realtime;
#[path = "daemon/robot.rs"]
mod robot;
#[path = "daemon/timing.rs"]
mod timing;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use nsb_core::log::{LogMetadata, LogOptions, LogProducer};
use nsb_core::model::{Model, Vec6, VecN};
use nsb_core::{Controller, Report};

use config::{Backend, Config};
use lifecycle::{Ending, LogPlan, Phase, Stop};
use realtime::{now_ns, sleep_until_ns, stop_signal};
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

struct Cli {
    config: Option<PathBuf>,
    duration: Option<f64>,
    log: Option<PathBuf>,
    address: Option<String>,
    /// Test hook: the state of this step gets a NaN velocity (a corrupt state, as a fault).
    inject_nan_at: Option<u64>,
    /// Test hook: block at the start of this phase for this many s, deaf to signals.
    hold: Option<(Phase, f64)>,
}

const USAGE: &str = "usage: daemon [--config FILE.toml] [--duration SECONDS (0 = until a stop signal)] \
[--log FILE.mcap] [--address HOST[:PORT] (the franka backend's robot)] [--inject-nan-at STEP (test hook)] \
[--hold PHASE SECONDS (test hook: setup, connecting, starting, running or stopping)] [--version]";

fn parse_cli() -> Result<Cli, String> {
    let mut cli = Cli { config: None, duration: None, log: None, address: None, inject_nan_at: None, hold: None };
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
            "--hold" => {
                let (name, text) = (value("--hold")?, value("--hold")?);
                let phase = Phase::parse(&name).ok_or_else(|| format!("--hold: no phase `{name}` (try --help)"))?;
                let seconds: f64 = text.parse().map_err(|e| format!("--hold `{text}`: {e}"))?;
                config::check_seconds("--hold", seconds, (0.0, 3600.0))?;
                cli.hold = Some((phase, seconds));
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            "-V" | "--version" => {
                println!("daemon {} {}", env!("CARGO_PKG_NAME"), env!("CARGO_PKG_VERSION"));
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    Ok(cli)
}

// ---------------------------------------------------------------------------------------------

fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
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

/// What every part of a run needs from the command line and the configuration.
struct Setup {
    config: Config,
    config_path: PathBuf,
    log: Option<PathBuf>,
    duration: f64,
    inject_nan_at: Option<u64>,
    hold: Option<(Phase, f64)>,
}

/// Reads and checks the configuration, then runs; `Ok(exit code)` once a run started (1 after
/// a fault), `Err` (exit code 2, no log) for a configuration error.
fn run() -> Result<i32, String> {
    let cli = parse_cli()?;
    let config_path = cli.config.unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/examples/daemon.toml").into());
    #[allow(unused_mut)]
    let mut config = config::load(&config_path)?;
    let duration = match cli.duration {
        Some(d) => config::check_duration(d, "--duration")?,
        None => config.daemon.duration,
    };
    if let Some(address) = cli.address {
        config.daemon.backend = Backend::Franka;
        #[cfg(feature = "franka")]
        {
            config.franka.address = address;
        }
        #[cfg(not(feature = "franka"))]
        let _ = address;
    }
    config.check()?;
    let setup = Setup { config, config_path, log: cli.log, duration, inject_nan_at: cli.inject_nan_at, hold: cli.hold };
    // Until the model is known, the log's metadata says what the configuration does.
    plan_log(&setup, "unknown (no model loaded yet)", "");
    realtime::install_stop_signals()?;
    let watchdog = lifecycle::Watchdog::start(setup.config.daemon.cycle_timeout)?;
    lifecycle::enter(Phase::Setup, Some(setup.config.daemon.start_timeout));
    lifecycle::hold(Phase::Setup, setup.hold);
    let code = match setup.config.daemon.backend {
        Backend::Simulation => run_simulation(&setup),
        Backend::Franka => run_franka(&setup),
    };
    watchdog.stop();
    code
}

/// Plans the log (`--log`) with what is known of the run.
fn plan_log(setup: &Setup, robot: &str, tcp: &str) {
    let Some(path) = &setup.log else { return };
    let daemon = &setup.config.daemon;
    let mut metadata = LogMetadata {
        robot: robot.to_string(),
        tcp: tcp.to_string(),
        variant: daemon.variant,
        params: setup.config.params.clone(),
        extra: Default::default(),
    };
    let backend = if daemon.backend == Backend::Franka { "franka" } else { "simulation" };
    metadata.extra.insert("backend".into(), backend.into());
    metadata.extra.insert("period_us".into(), daemon.period_us.to_string());
    metadata.extra.insert("config".into(), setup.config_path.display().to_string());
    let options = LogOptions { queue_capacity: daemon.log_queue, start_time_ns: unix_time_ns(), ..Default::default() };
    lifecycle::plan_log(LogPlan { path: path.clone(), metadata, options });
}

/// The URDF the configuration names (relative to its file), or `default`.
fn urdf_file(setup: &Setup, default: Option<PathBuf>) -> Option<PathBuf> {
    match &setup.config.daemon.urdf {
        Some(p) if p.is_absolute() => Some(p.clone()),
        Some(p) => Some(setup.config.base.join(p)),
        None => default,
    }
}

/// The controller on `model` (the configuration's TCP); plans the log with the model's names.
fn controller_for(setup: &Setup, model: &Model) -> Result<Controller, String> {
    let daemon = &setup.config.daemon;
    let controller =
        Controller::new(model.clone(), setup.config.params.clone(), daemon.variant).map_err(|e| e.to_string())?;
    plan_log(setup, &model.name, &model.tcp_name);
    Ok(controller)
}

fn run_simulation(setup: &Setup) -> Result<i32, String> {
    let (daemon, simulation) = (&setup.config.daemon, &setup.config.simulation);
    let bundled = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    let urdf = urdf_file(setup, Some(bundled.into())).unwrap_or_default();
    let model =
        nsb_core::urdf::model_from_urdf_file(&urdf, &daemon.tcp).map_err(|e| format!("[daemon] urdf, tcp: {e}"))?;
    let q_start = daemon.q_start.unwrap_or(setup.config.params.q_desired);
    config::check_q_start(&q_start, &model)?;
    let controller = controller_for(setup, &model)?;
    let pushes = simulation
        .push
        .iter()
        .map(|p| Push {
            start: p.start,
            duration: p.duration,
            wrench: Vec6::new(p.force[0], p.force[1], p.force[2], p.moment[0], p.moment[1], p.moment[2]),
        })
        .collect();
    let q_start = VecN::from_column_slice(&q_start);
    let period = daemon.period_us as f64 * 1e-6;
    let mut robot = SimulatedPanda::new(model, q_start, period, simulation.substeps, simulation.damping, pushes);
    lifecycle::enter(Phase::Starting, Some(daemon.start_timeout));
    lifecycle::hold(Phase::Starting, setup.hold);
    let producer = lifecycle::open_log()?;
    let code = run_loop(&mut robot, controller, setup, q_start, producer)?;
    println!("simulation: integration failures {}", robot.failures);
    Ok(code)
}

#[cfg(not(feature = "franka"))]
fn run_franka(_: &Setup) -> Result<i32, String> {
    Err("this daemon was built without the `franka` feature (cargo run --features franka ...)".into())
}

/// Connects (a fault, with a log of no steps, if that fails or times out), starts torque
/// control and runs.
#[cfg(feature = "franka")]
fn run_franka(setup: &Setup) -> Result<i32, String> {
    let (daemon, franka) = (&setup.config.daemon, &setup.config.franka);
    lifecycle::enter(Phase::Connecting, Some(franka.connect_timeout));
    lifecycle::hold(Phase::Connecting, setup.hold);
    let (robot, served_urdf) = match franka_backend::FrankaArm::connect(franka) {
        Ok(connected) => connected,
        Err(e) => return Ok(end_before_running(Stop::Fault(format!("connecting: {e}")))),
    };
    let model = match (urdf_file(setup, None), served_urdf) {
        (Some(file), _) => nsb_core::urdf::model_from_urdf_file(&file, &daemon.tcp),
        (None, Some(urdf)) => nsb_core::urdf::model_from_urdf_str(&urdf, &daemon.tcp),
        (None, None) => return Err("the robot serves no URDF (FCI v5): set [daemon] urdf to the arm's URDF".into()),
    }
    .map_err(|e| format!("[daemon] urdf, tcp: {e}"))?;
    let controller = controller_for(setup, &model)?;
    lifecycle::enter(Phase::Starting, Some(daemon.start_timeout));
    lifecycle::hold(Phase::Starting, setup.hold);
    let producer = lifecycle::open_log()?;
    let mut arm = franka_backend::FrankaArm::new(robot, model);
    let started = arm.current_q().and_then(|q0| arm.start().map(|()| q0));
    let q0 = match started {
        Ok(q0) => q0,
        Err(e) => return Ok(end_before_running(Stop::Fault(format!("starting: {e}")))),
    };
    let outcome = run_loop(&mut arm, controller, setup, q0, producer);
    println!(
        "franka: robot time {:.3} s, cycles lost {}, lowest control_command_success_rate {:.3}",
        arm.robot_time, arm.lost_cycles, arm.min_success_rate
    );
    outcome
}

/// Ends a run whose loop never started (its log has no steps); returns the exit code.
#[cfg(feature = "franka")]
fn end_before_running(stop: Stop) -> i32 {
    let ending = Ending::before_running(stop);
    println!("daemon: stopped {} ({}); {}", ending.phase.during(), ending.stop.why(), ending.safe_stop);
    lifecycle::finish(&ending)
}

/// The statistics of one run of the loop.
#[derive(Default)]
struct LoopOutcome {
    stats: LoopStats,
    steps: u64,
    max_displacement: f64,
    max_wrench: f64,
    min_tank: f64,
    /// Allocations of the completed cycles: the steady state, 0 by design.
    allocations: u64,
    /// Allocations of the cycle that ended in a fault (building its error message).
    fault_allocations: u64,
}

/// The control loop and its ending; returns the exit code.
fn run_loop<R: RobotInterface>(
    robot: &mut R,
    mut controller: Controller,
    setup: &Setup,
    q0: VecN,
    mut producer: Option<LogProducer>,
) -> Result<i32, String> {
    let daemon = &setup.config.daemon;
    // After the other threads exist, so that they keep the normal scheduler.
    let applied = realtime::apply(&setup.config.realtime)?;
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
        setup.log.as_ref().map(|p| format!(", logging to {}", p.display())).unwrap_or_default(),
        if applied.is_empty() { String::new() } else { format!(", real time: {}", applied.join(", ")) }
    );

    lifecycle::enter(Phase::Running, None);
    lifecycle::hold(Phase::Running, setup.hold);
    let start = now_ns();
    let mut outcome = LoopOutcome { min_tank: f64::INFINITY, ..Default::default() };
    let stop = control_loop(robot, &mut controller, setup, &q0, producer.as_mut(), &mut outcome);
    let elapsed = now_ns() - start;
    drop(producer);
    end_run(robot, &controller, setup, stop, &outcome, elapsed)
}

/// Cycles until the duration, a stop signal or a fault; fills `outcome`.
fn control_loop<R: RobotInterface>(
    robot: &mut R,
    controller: &mut Controller,
    setup: &Setup,
    q0: &VecN,
    mut producer: Option<&mut LogProducer>,
    outcome: &mut LoopOutcome,
) -> Stop {
    let daemon = &setup.config.daemon;
    let period_ns = daemon.period_us * 1000;
    let nominal_period = daemon.period_us as f64 * 1e-6;
    let spin_ns = daemon.spin_us * 1000;
    let tcp_start = {
        let mut data = nsb_core::model::Data::new(controller.model());
        nsb_core::dynamics::forward_kinematics(controller.model(), &mut data, q0);
        data.tcp_position
    };
    let self_paced = robot.paces_the_loop();
    let us = |ns: u64| ns as f64 * 1e-3;
    let (mut deadline, mut last_wake, mut control_time) = (now_ns(), None::<u64>, 0.0f64);
    loop {
        if setup.duration > 0.0 && control_time >= setup.duration - 0.5 * nominal_period {
            return Stop::Duration;
        }
        if stop_signal() != 0 {
            return Stop::Signal(stop_signal());
        }
        if !self_paced {
            sleep_until_ns(deadline, spin_ns);
        }

        // A cycle that ends in a fault allocates its error message: counted apart.
        let allocations_before = ALLOCATIONS_IN_LOOP.load(Ordering::Relaxed);
        let fault = |outcome_allocations: &mut u64, reason: String| {
            IN_LOOP.with(|f| f.set(false));
            *outcome_allocations = ALLOCATIONS_IN_LOOP.load(Ordering::Relaxed) - allocations_before;
            Stop::Fault(reason)
        };
        IN_LOOP.with(|f| f.set(true));
        let read = robot.read_state();
        let wake = now_ns();
        let state = match read {
            Ok(state) => state,
            Err(e) => return fault(&mut outcome.fault_allocations, format!("communication: {e}")),
        };
        let stats = &mut outcome.stats;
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
        if setup.inject_nan_at == Some(outcome.steps) {
            dq[0] = f64::NAN;
        }

        let t_step = now_ns();
        let report: Report = match controller.step_with_period(state.q.as_slice(), dq.as_slice(), period) {
            Ok(report) => *report,
            Err(e) => {
                let reason = format!("controller step {} refused the state: {e}", outcome.steps);
                return fault(&mut outcome.fault_allocations, reason);
            }
        };
        let t_push = now_ns();
        if let Some(producer) = producer.as_mut() {
            producer.push(&state.q, &dq, &report);
        }
        let t_write = now_ns();
        let written = robot.write_torque(&report.torque);
        let t_end = now_ns();
        if let Err(e) = written {
            return fault(&mut outcome.fault_allocations, format!("write_torque: {e}"));
        }
        IN_LOOP.with(|f| f.set(false));
        outcome.allocations = ALLOCATIONS_IN_LOOP.load(Ordering::Relaxed);
        outcome.book(&report, &tcp_start, [wake, t_step, t_push, t_write, t_end]);
        control_time += period;
        if !self_paced {
            deadline = next_deadline(&mut outcome.stats, deadline, period_ns);
        }
        lifecycle::CYCLES.store(outcome.steps, Ordering::Relaxed);
        lifecycle::DEADLINE_MISSES.store(outcome.stats.deadline_misses(), Ordering::Relaxed);
    }
}

impl LoopOutcome {
    /// Books a completed cycle: its times (wake, step, push, write, end; ns) and its report.
    fn book(&mut self, report: &Report, tcp_start: &nalgebra::Vector3<f64>, times: [u64; 5]) {
        let us = |ns: u64| ns as f64 * 1e-3;
        let [wake, t_step, t_push, t_write, t_end] = times;
        self.stats.step.add(us(t_push - t_step));
        self.stats.push.add(us(t_write - t_push));
        self.stats.backend.add(us(t_end - t_write));
        self.stats.cycle.add(us(t_end - wake));
        self.max_displacement = self.max_displacement.max((report.tcp_position - tcp_start).norm());
        self.max_wrench = self.max_wrench.max(report.external_wrench.fixed_rows::<3>(0).norm());
        self.min_tank = self.min_tank.min(report.tank_energy);
        self.steps += 1;
    }
}

/// The deadline after `deadline`; more than a whole period behind, the missed deadlines are
/// dropped (and counted) instead of running a burst of back-to-back cycles.
fn next_deadline(stats: &mut LoopStats, deadline: u64, period_ns: u64) -> u64 {
    let mut next = deadline + period_ns;
    let now = now_ns();
    if now > next {
        stats.overruns += 1;
        while next + period_ns <= now {
            next += period_ns;
            stats.skipped += 1;
        }
    }
    next
}

/// Every ending of a loop: ramp the torque without gravity down to zero, finish the motion,
/// print the statistics, finish the log; returns the exit code.
fn end_run<R: RobotInterface>(
    robot: &mut R,
    controller: &Controller,
    setup: &Setup,
    mut stop: Stop,
    outcome: &LoopOutcome,
    elapsed: u64,
) -> Result<i32, String> {
    let daemon = &setup.config.daemon;
    let nominal_period = daemon.period_us as f64 * 1e-6;
    let stats = &outcome.stats;
    let signals_at_stop = realtime::stop_signals();
    if let (Stop::Fault(reason), signal @ 1..) = (&mut stop, stop_signal()) {
        // A signal the loop could not answer before the fault (a read blocked until it failed).
        reason.push_str(&format!(" ({} had been received)", realtime::signal_name(signal)));
    }
    let mut ending = Ending {
        stop: stop.clone(),
        phase: Phase::Running,
        safe_stop: "safe stop not reached".into(),
        steps: outcome.steps,
        deadline_misses: stats.deadline_misses(),
        lost_cycles: stats.lost_cycles,
    };
    lifecycle::stopping_with(&ending);
    lifecycle::enter(Phase::Stopping, Some(daemon.stop_timeout));
    lifecycle::hold(Phase::Stopping, setup.hold);
    let max_step = controller.params().torque_rate_max * nominal_period;
    ending.safe_stop = match robot.safe_stop(max_step, 2000) {
        Ok(cycles) => format!("safe torque (gravity only) reached after {cycles} ramp cycles, motion finished"),
        Err(e) => {
            if !matches!(stop, Stop::Fault(_)) {
                stop = Stop::Fault(format!("the safe stop failed (after: {})", stop.why()));
            }
            format!("safe torque NOT commanded: {e}")
        }
    };
    ending.stop = stop;
    let late = realtime::stop_signals() > signals_at_stop;
    println!(
        "daemon: stopped after {} steps in {:.3} s ({}); {}{}",
        outcome.steps,
        elapsed as f64 * 1e-9,
        ending.stop.why(),
        ending.safe_stop,
        if late { " (a stop signal came while stopping: the safe stop went on)" } else { "" }
    );
    stats.print(daemon.period_us as f64);
    let faulting = if outcome.fault_allocations > 0 {
        format!(" (steady state; the faulting cycle allocated {} more, building its error)", outcome.fault_allocations)
    } else {
        String::new()
    };
    println!("  allocations in the control loop: {}{faulting}", outcome.allocations);
    let report = controller.report();
    println!(
        "controller: max TCP displacement {:.3} m, max |F_e| {:.2} N, tank {:.3} J (min {:.3} J), β {:.3}",
        outcome.max_displacement, outcome.max_wrench, report.tank_energy, outcome.min_tank, report.beta
    );
    Ok(lifecycle::finish(&ending))
}
