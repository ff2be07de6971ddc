//! The daemon's real-time setup (each an option) and its clock: `SCHED_FIFO`, `mlockall`, CPU
//! affinity, absolute-deadline sleeps on `CLOCK_MONOTONIC`, and the stop signals.

use std::sync::atomic::{AtomicI32, Ordering};

use serde::Deserialize;

/// `[realtime]` of the configuration file; by default nothing is applied.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeOptions {
    /// `SCHED_FIFO` priority of the control thread, 1–99; 0 leaves the normal scheduler.
    pub fifo_priority: i32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` before the loop starts (and prefault the stack).
    pub mlockall: bool,
    /// Pin the control thread to this CPU.
    pub cpu: Option<usize>,
    /// A setting above that cannot be applied is an error (`true`) or a warning (`false`).
    pub required: bool,
}

impl RealtimeOptions {
    /// Checks each setting against its bounds; the error names the key and the bound.
    pub fn check(&self) -> Result<(), String> {
        if !(0..=99).contains(&self.fifo_priority) {
            return Err(format!("[realtime] fifo_priority must be 0 (off) or 1 ..= 99, not {}", self.fifo_priority));
        }
        let cpus = 8 * std::mem::size_of::<libc::cpu_set_t>();
        if let Some(cpu) = self.cpu.filter(|&cpu| cpu >= cpus) {
            return Err(format!("[realtime] cpu must be in 0 ..= {} (CPU_SETSIZE − 1), not {cpu}", cpus - 1));
        }
        Ok(())
    }
}

fn os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies `options` to the calling thread (the control thread: call it after the logger's and
/// the monitor's threads exist, so that they keep the normal scheduler). Returns what was
/// applied, one line each; a setting that fails is a warning on stderr, or the error if
/// `options.required`.
pub fn apply(options: &RealtimeOptions) -> Result<Vec<String>, String> {
    let mut applied = Vec::new();
    let refuse = |what: String| -> Result<(), String> {
        if options.required {
            Err(format!("{what} ([realtime] required = true)"))
        } else {
            eprintln!("daemon: warning: {what}; continuing without it");
            Ok(())
        }
    };
    if options.fifo_priority != 0 {
        let param = libc::sched_param { sched_priority: options.fifo_priority };
        // SAFETY: plain system call on the calling thread with a valid sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            applied.push(format!("SCHED_FIFO priority {}", options.fifo_priority));
        } else {
            refuse(format!(
                "cannot set SCHED_FIFO priority {} ({}): needs root, CAP_SYS_NICE or an rtprio limit \
                 (e.g. `@realtime - rtprio 99` in /etc/security/limits.conf)",
                options.fifo_priority,
                os_error()
            ))?;
        }
    }
    if let Some(cpu) = options.cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET bounds-checks against its size.
        // (`check` keeps `cpu` below CPU_SETSIZE.)
        let result = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if result == 0 {
            applied.push(format!("pinned to CPU {cpu}"));
        } else {
            refuse(format!("cannot pin the control thread to CPU {cpu} ({})", os_error()))?;
        }
    }
    if options.mlockall {
        // SAFETY: plain system call.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            prefault_stack();
            applied.push("mlockall(MCL_CURRENT | MCL_FUTURE)".into());
        } else {
            refuse(format!(
                "cannot mlockall ({}): needs root, CAP_IPC_LOCK or a memlock limit \
                 (e.g. `@realtime - memlock unlimited` in /etc/security/limits.conf)",
                os_error()
            ))?;
        }
    }
    Ok(applied)
}

/// Touches 256 KiB of stack so that the loop's stack is resident (and locked, after mlockall).
#[inline(never)]
fn prefault_stack() {
    let mut buffer = [0u8; 256 * 1024];
    for i in (0..buffer.len()).step_by(4096) {
        // SAFETY: in bounds; volatile so the writes are not optimised away.
        unsafe { std::ptr::write_volatile(&mut buffer[i], 1) };
    }
    std::hint::black_box(&buffer);
}

/// `CLOCK_MONOTONIC` now, ns.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns` (`clock_nanosleep` with
/// `TIMER_ABSTIME`, so a preemption before the call cannot make it oversleep), waking `spin_ns`
/// early and spinning the rest.
pub fn sleep_until_ns(deadline_ns: u64, spin_ns: u64) {
    let wake = deadline_ns.saturating_sub(spin_ns);
    if wake > now_ns() {
        let ts =
            libc::timespec { tv_sec: (wake / 1_000_000_000) as libc::time_t, tv_nsec: (wake % 1_000_000_000) as _ };
        // SAFETY: valid timespec; EINTR (a signal) just ends the sleep early, then we spin/loop.
        while unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) }
            == libc::EINTR
        {
            if stop_signal() != 0 {
                return;
            }
        }
    }
    while now_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

// ---------------------------------------------------------------------------------------------
// Stop signals: SIGINT, SIGTERM and SIGHUP ask the run to stop (the loop ramps the torque down
// and finishes the log; in a phase that may block, the watchdog ends the run); a second one
// while the run is stopping ends it at once (the watchdog still finishes the log); a third
// exits on the spot, without the log.

use std::sync::atomic::AtomicU32;

static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
static SIGNALS: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_stop_signal(signal: libc::c_int) {
    let count = SIGNALS.fetch_add(1, Ordering::SeqCst) + 1;
    if count == 1 {
        STOP_SIGNAL.store(signal, Ordering::SeqCst);
    } else if count >= 3 {
        let message = b"daemon: third stop signal, exiting without finishing the log\n";
        // SAFETY: write(2) and _exit(2) are async-signal-safe.
        unsafe {
            libc::write(2, message.as_ptr().cast(), message.len());
            libc::_exit(128 + signal);
        }
    }
}

/// How many stop signals arrived.
#[inline]
pub fn stop_signals() -> u32 {
    SIGNALS.load(Ordering::Relaxed)
}

/// Installs the stop handlers. `SA_RESTART` stays: a blocking call in franka-rs or std retries
/// on `EINTR` anyway, so no phase relies on a signal interrupting it; the watchdog
/// (`lifecycle.rs`) is what ends a run stuck in one.
pub fn install_stop_signals() -> Result<(), String> {
    for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction with a valid handler and an empty mask; the handler only
        // touches an atomic and async-signal-safe calls.
        let result = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if result != 0 {
            return Err(format!("cannot install the handler of {} ({})", signal_name(signal), os_error()));
        }
    }
    Ok(())
}

/// The stop signal received, or 0.
#[inline]
pub fn stop_signal() -> i32 {
    STOP_SIGNAL.load(Ordering::Relaxed)
}

pub fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "signal",
    }
}
