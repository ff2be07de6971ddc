//! The phases of a run, the watchdog, and the one way a run ends.
//!
//! The control thread says which phase it enters ([`enter`]) and how long that may take. The
//! watchdog thread (which also reports the loop's deadline misses once a second) ends the run
//! itself when the control thread cannot: a stop signal in a phase that may block (setup,
//! connecting, starting: franka-rs, like libfranka, waits for each TCP answer without a limit,
//! and retries a read a signal interrupts), a phase past its deadline, a control cycle stuck
//! past `cycle_timeout`, or a second stop signal. Either way the run ends in [`finish`]: the log
//! gets the record `nsb.stop` and its end status (a log of no steps if the run ended before the
//! log was opened), once, and the exit code follows from why it ended.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use nsb_core::log::{self, LogMetadata, LogOptions, LogProducer, LogWriterHandle, Logger};

use crate::realtime::{self, now_ns};

/// Where a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Configuration read; loading the model, planning the log.
    Setup,
    /// The franka backend's handshake with the robot.
    Connecting,
    /// Opening the log, the first state, torque control on.
    Starting,
    /// The control loop.
    Running,
    /// The safe stop and the end of the log.
    Stopping,
}

const PHASES: [Phase; 5] = [Phase::Setup, Phase::Connecting, Phase::Starting, Phase::Running, Phase::Stopping];

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Setup => "setup",
            Phase::Connecting => "connecting",
            Phase::Starting => "starting",
            Phase::Running => "running",
            Phase::Stopping => "stopping",
        }
    }

    /// The phase in an end status: `interrupted: SIGTERM while connecting`.
    pub fn during(self) -> &'static str {
        match self {
            Phase::Setup => "while setting up",
            Phase::Connecting => "while connecting",
            Phase::Starting => "while starting",
            Phase::Running => "while running",
            Phase::Stopping => "while stopping",
        }
    }

    pub fn parse(name: &str) -> Option<Phase> {
        PHASES.into_iter().find(|p| p.name() == name)
    }

    /// The configuration key of the phase's time limit.
    fn timeout_key(self) -> &'static str {
        match self {
            Phase::Connecting => "[franka] connect_timeout",
            Phase::Running => "[daemon] cycle_timeout",
            Phase::Stopping => "[daemon] stop_timeout",
            Phase::Setup | Phase::Starting => "[daemon] start_timeout",
        }
    }
}

static PHASE: AtomicU8 = AtomicU8::new(0);
/// The phase's deadline on `CLOCK_MONOTONIC`, ns (0: none) and its length, ms (for messages).
static DEADLINE_NS: AtomicU64 = AtomicU64::new(0);
static TIMEOUT_MS: AtomicU64 = AtomicU64::new(0);
/// Control cycles completed: the loop stores it every cycle, the watchdog checks it moves.
pub static CYCLES: AtomicU64 = AtomicU64::new(0);
/// The loop's deadline misses so far (stored every cycle, reported once a second).
pub static DEADLINE_MISSES: AtomicU64 = AtomicU64::new(0);

/// Enters `phase`, which must end within `timeout` s (None: no limit of its own).
pub fn enter(phase: Phase, timeout: Option<f64>) {
    let (deadline, ms) = match timeout {
        Some(t) => (now_ns() + (t * 1e9) as u64, (t * 1e3).round() as u64),
        None => (0, 0),
    };
    DEADLINE_NS.store(deadline, Ordering::SeqCst);
    TIMEOUT_MS.store(ms, Ordering::SeqCst);
    PHASE.store(phase as u8, Ordering::SeqCst);
}

pub fn phase() -> Phase {
    PHASES[usize::from(PHASE.load(Ordering::SeqCst)).min(PHASES.len() - 1)]
}

/// Test hook (`--hold PHASE SECONDS`): blocks at the start of `phase` for `seconds`, deaf to
/// signals, as a call to a frozen robot would.
pub fn hold(phase: Phase, hook: Option<(Phase, f64)>) {
    if let Some((_, seconds)) = hook.filter(|(p, _)| *p == phase) {
        eprintln!("daemon: holding in {} for {seconds} s (test hook)", phase.name());
        std::thread::sleep(Duration::from_secs_f64(seconds));
    }
}

// ---------------------------------------------------------------------------------------------
// Why and how a run ended.

/// Why a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Stop {
    Duration,
    Signal(i32),
    Fault(String),
}

impl Stop {
    /// The `kind` of the `nsb.stop` record.
    fn kind(&self) -> &'static str {
        match self {
            Stop::Duration => "duration",
            Stop::Signal(_) => "signal",
            Stop::Fault(_) => "fault",
        }
    }

    /// Why, in words (the stop line and the `reason` of `nsb.stop`).
    pub fn why(&self) -> String {
        match self {
            Stop::Duration => "duration reached".to_string(),
            Stop::Signal(s) => format!("{} received", realtime::signal_name(*s)),
            Stop::Fault(reason) => format!("fault: {reason}"),
        }
    }

    /// The log's end status: `complete`, `interrupted: SIGTERM[ while PHASE]`, `fault: REASON`.
    fn status(&self, phase: Phase) -> String {
        match self {
            Stop::Duration => log::STATUS_COMPLETE.to_string(),
            Stop::Signal(s) => {
                let name = realtime::signal_name(*s);
                let reason =
                    if phase == Phase::Running { name.to_string() } else { format!("{name} {}", phase.during()) };
                log::end_status(log::STATUS_INTERRUPTED, &reason)
            }
            Stop::Fault(reason) => log::end_status(log::STATUS_FAULT, reason),
        }
    }
}

/// What the end of a run records.
#[derive(Debug, Clone)]
pub struct Ending {
    pub stop: Stop,
    /// The phase the run ended in.
    pub phase: Phase,
    /// What became of the safe stop, in words.
    pub safe_stop: String,
    pub steps: u64,
    pub deadline_misses: u64,
    pub lost_cycles: u64,
}

impl Ending {
    /// A run that ends before its loop ran: no motion, no step.
    pub fn before_running(stop: Stop) -> Ending {
        Ending {
            stop,
            phase: phase(),
            safe_stop: "no motion was started".into(),
            steps: 0,
            deadline_misses: 0,
            lost_cycles: 0,
        }
    }
}

/// The run's log: planned (nothing written yet), open, or finished.
enum Slot {
    Off,
    Planned(Box<LogPlan>),
    Open(LogWriterHandle),
    Finished,
}

/// What the log is opened with once the model is known.
pub struct LogPlan {
    pub path: PathBuf,
    pub metadata: LogMetadata,
    pub options: LogOptions,
}

static LOG: Mutex<Slot> = Mutex::new(Slot::Off);
/// Set by the first [`finish`] (the control thread's or the watchdog's); the other gives way.
static FINISHING: AtomicBool = AtomicBool::new(false);
/// The ending the control thread is stopping with (for the watchdog, should the stop hang).
static PENDING: Mutex<Option<Ending>> = Mutex::new(None);

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Plans the log (or re-plans it with better metadata); a no-op once it is open.
pub fn plan_log(plan: LogPlan) {
    let mut slot = lock(&LOG);
    if matches!(*slot, Slot::Off | Slot::Planned(_)) {
        *slot = Slot::Planned(Box::new(plan));
    }
}

/// Opens the planned log; `None` without `--log`. An error (the file cannot be created) is a
/// configuration error.
pub fn open_log() -> Result<Option<LogProducer>, String> {
    let mut slot = lock(&LOG);
    let Slot::Planned(plan) = std::mem::replace(&mut *slot, Slot::Off) else {
        return Ok(None);
    };
    let (producer, writer) =
        Logger::start_with_options(&plan.path, plan.metadata, plan.options).map_err(|e| e.to_string())?;
    *slot = Slot::Open(writer);
    Ok(Some(producer))
}

/// The log's counters, if it is open.
fn log_stats() -> Option<(log::LogStats, bool)> {
    match &*lock(&LOG) {
        Slot::Open(writer) => Some((writer.stats(), writer.failed())),
        _ => None,
    }
}

/// Notes the ending the control thread is about to stop with.
pub fn stopping_with(ending: &Ending) {
    *lock(&PENDING) = Some(ending.clone());
}

/// Ends the run: writes the log once (with `nsb.stop` and the end status), says why on stderr
/// for a fault, returns the exit code (0 after the duration or a stop signal, 1 after a fault
/// or when the log could not be finished). If the watchdog is already ending the run, waits for
/// it to exit the process.
pub fn finish(ending: &Ending) -> i32 {
    if FINISHING.swap(true, Ordering::SeqCst) {
        loop {
            std::thread::park();
        }
    }
    let status = ending.stop.status(ending.phase);
    let entries = BTreeMap::from([
        ("kind".to_string(), ending.stop.kind().to_string()),
        ("reason".to_string(), ending.stop.why()),
        ("phase".to_string(), ending.phase.name().to_string()),
        ("safe_stop".to_string(), ending.safe_stop.clone()),
        ("steps".to_string(), ending.steps.to_string()),
        ("deadline_misses".to_string(), ending.deadline_misses.to_string()),
        ("lost_cycles".to_string(), ending.lost_cycles.to_string()),
    ]);
    let mut code = if matches!(ending.stop, Stop::Fault(_)) { 1 } else { 0 };
    if let Stop::Fault(reason) = &ending.stop {
        eprintln!("daemon: FAULT: {reason}; {}", ending.safe_stop);
    }
    if let Err(e) = write_log(&status, entries) {
        eprintln!("daemon: error: the log could not be finished: {e}");
        code = 1;
    }
    code
}

fn write_log(status: &str, entries: BTreeMap<String, String>) -> Result<(), String> {
    let slot = std::mem::replace(&mut *lock(&LOG), Slot::Finished);
    let writer = match slot {
        Slot::Off | Slot::Finished => return Ok(()),
        Slot::Open(writer) => writer,
        Slot::Planned(plan) => {
            // The run ended before the log was opened: a log of no steps says how.
            Logger::start_with_options(&plan.path, plan.metadata, plan.options).map_err(|e| e.to_string())?.1
        }
    };
    let path = writer.path().to_path_buf();
    let log = writer.finish_with_metadata(status, "nsb.stop", entries).map_err(|e| e.to_string())?;
    let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    println!(
        "log: {} steps written ({} messages), {} dropped, {} chunks, {:.2} MB, end status `{status}` → {}",
        log.written,
        3 * log.written,
        log.dropped,
        log.chunks,
        size as f64 / 1e6,
        path.display()
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The watchdog.

/// The watchdog thread (see the module doc); stopped by [`Watchdog::stop`].
pub struct Watchdog {
    done: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

/// How often the watchdog looks.
const TICK: Duration = Duration::from_millis(10);

impl Watchdog {
    pub fn start(cycle_timeout: f64) -> Result<Watchdog, String> {
        let done = Arc::new(AtomicBool::new(false));
        let thread_done = Arc::clone(&done);
        let cycle_timeout_ns = (cycle_timeout * 1e9) as u64;
        let thread = std::thread::Builder::new()
            .name("nsb-watchdog".into())
            .spawn(move || watch(&thread_done, cycle_timeout_ns))
            .map_err(|e| format!("cannot start the watchdog thread: {e}"))?;
        Ok(Watchdog { done, thread })
    }

    pub fn stop(self) {
        self.done.store(true, Ordering::SeqCst);
        self.thread.thread().unpark();
        let _ = self.thread.join();
    }
}

fn watch(done: &AtomicBool, cycle_timeout_ns: u64) {
    let (mut seconds, mut last_misses, mut last_dropped, mut failed_reported) = (0u64, 0, 0, false);
    let started = now_ns();
    let (mut last_cycles, mut cycle_started) = (CYCLES.load(Ordering::Relaxed), now_ns());
    while !done.load(Ordering::SeqCst) {
        std::thread::park_timeout(TICK);
        if done.load(Ordering::SeqCst) {
            break;
        }
        let phase = phase();
        let cycles = CYCLES.load(Ordering::Relaxed);
        if cycles != last_cycles || phase != Phase::Running {
            (last_cycles, cycle_started) = (cycles, now_ns());
        }
        let cause = due(phase, now_ns().saturating_sub(cycle_started), cycle_timeout_ns, cycles);
        if let Some(stop) = cause {
            end_now(stop, phase);
        }
        // Once a second of the clock (the ticks themselves may run late on a loaded machine).
        if now_ns().saturating_sub(started) < (seconds + 1) * 1_000_000_000 {
            continue;
        }
        seconds += 1;
        let misses = DEADLINE_MISSES.load(Ordering::Relaxed);
        let (dropped, failed) = log_stats().map(|(s, failed)| (s.dropped, failed)).unwrap_or((0, false));
        if misses > last_misses || dropped > last_dropped {
            eprintln!(
                "daemon: [{seconds} s] {} deadline misses ({misses} in all), {} log steps dropped ({dropped} in all)",
                misses - last_misses,
                dropped - last_dropped
            );
        }
        if failed && !failed_reported {
            eprintln!("daemon: [{seconds} s] the log writer failed; steps are being dropped");
            failed_reported = true;
        }
        (last_misses, last_dropped) = (misses, dropped);
    }
}

/// Why the watchdog must end the run now, if it must.
fn due(phase: Phase, cycle_age_ns: u64, cycle_timeout_ns: u64, cycles: u64) -> Option<Stop> {
    let signals = realtime::stop_signals();
    // The loop answers a first signal itself (within a cycle); the other phases may not.
    let deaf = !matches!(phase, Phase::Running | Phase::Stopping);
    if signals >= 2 || (signals == 1 && deaf) {
        return Some(Stop::Signal(realtime::stop_signal()));
    }
    let deadline = DEADLINE_NS.load(Ordering::SeqCst);
    if deadline != 0 && now_ns() > deadline {
        let seconds = TIMEOUT_MS.load(Ordering::SeqCst) as f64 * 1e-3;
        return Some(Stop::Fault(format!("{} did not end within {seconds} s ({})", phase.name(), phase.timeout_key())));
    }
    if phase == Phase::Running && cycle_age_ns > cycle_timeout_ns {
        return Some(Stop::Fault(format!(
            "control cycle {cycles} did not end within {} s ({})",
            cycle_timeout_ns as f64 * 1e-9,
            phase.timeout_key()
        )));
    }
    None
}

/// The watchdog's ending: the control thread is stuck (or deaf), so the run ends from here and
/// the process exits (the control thread with it; a robot whose connection ends stops itself).
fn end_now(cause: Stop, phase: Phase) -> ! {
    let pending = lock(&PENDING).take();
    let mut ending = match pending {
        // Stopping: the run had ended; the safe stop is what hung or was cut short.
        Some(mut ending) => {
            ending.stop = match (ending.stop, cause) {
                (Stop::Fault(reason), cause) => Stop::Fault(format!("{reason}; then the safe stop: {}", cause.why())),
                (original, Stop::Fault(reason)) => {
                    Stop::Fault(format!("{reason} (the run had stopped: {})", original.why()))
                }
                (_, signal) => signal,
            };
            ending
        }
        None => {
            let mut ending = Ending::before_running(cause);
            ending.steps = CYCLES.load(Ordering::Relaxed);
            ending.deadline_misses = DEADLINE_MISSES.load(Ordering::Relaxed);
            ending
        }
    };
    ending.phase = phase;
    if matches!(phase, Phase::Running | Phase::Stopping) {
        ending.safe_stop = "safe stop cut short: the process exits (the robot's reflex stops the arm)".into();
    }
    println!(
        "daemon: stopped after {} steps {} ({}); {}",
        ending.steps,
        phase.during(),
        ending.stop.why(),
        ending.safe_stop
    );
    let code = finish(&ending);
    std::process::exit(code)
}
