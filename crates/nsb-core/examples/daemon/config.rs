//! The daemon's configuration file: the top-level keys are `nsb_core::Params`; `[daemon]`,
//! `[simulation]`, `[realtime]` and `[franka]` are the daemon's own and are split off before
//! the parameters are parsed. Every value has a bound ([`Config::check`]): a value outside it
//! is a configuration error (exit code 2) that names the key and the bound, found before
//! anything runs.

use std::path::{Path, PathBuf};

use nsb_core::log::LogRecord;
use nsb_core::model::DOF;
use nsb_core::{Params, Variant};
use serde::Deserialize;

use crate::realtime::RealtimeOptions;

/// Which robot the daemon drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The simulated Panda of `daemon/robot.rs`.
    Simulation,
    /// A Franka arm over FCI (feature `franka`).
    Franka,
}

/// The largest log ring, steps (~4.4 min at 1 kHz, ~270 MB of `LogRecord`s): a larger ring is
/// a configuration mistake, not a wish.
pub const MAX_LOG_QUEUE: usize = 1 << 18;
/// The longest run, s (30 days): `duration` and `--duration`.
pub const MAX_DURATION: f64 = 30.0 * 86400.0;
/// Bounds of `start_timeout` and `stop_timeout`, s.
pub const PHASE_TIMEOUT_RANGE: (f64, f64) = (0.1, 300.0);
/// Bounds of `cycle_timeout`, s (its lower bound is also 10 periods).
pub const CYCLE_TIMEOUT_RANGE: (f64, f64) = (0.01, 60.0);
/// The most simulation sub-steps per period: each costs one `compute_all_terms` (a few µs), and
/// a period's sub-steps run inside one cycle, between two looks at the stop flag.
pub const MAX_SUBSTEPS: u32 = 1000;
/// The largest simulated joint damping, N·m·s/rad (a real Panda joint's is below 1).
pub const MAX_DAMPING: f64 = 10.0;
/// The most scheduled pushes, and the largest force (N) and moment (N·m) of one.
pub const MAX_PUSHES: usize = 1000;
pub const MAX_PUSH_FORCE: f64 = 1000.0;
pub const MAX_PUSH_MOMENT: f64 = 100.0;

#[derive(Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// `simulation` or `franka`.
    pub backend: Backend,
    /// Control period, µs (the FCI's is 1000).
    pub period_us: u64,
    /// Spin (busy-wait) this long before each deadline instead of sleeping, µs (≤ period_us).
    pub spin_us: u64,
    /// Run length, s; 0 = until a stop signal. `--duration` overrides.
    pub duration: f64,
    /// `bypass` or `constant_gain`.
    pub variant: Variant,
    /// The URDF, relative to the config file (default: the bundled Panda for the simulation,
    /// the URDF the robot serves for `franka`).
    pub urdf: Option<PathBuf>,
    /// The TCP frame.
    pub tcp: String,
    /// Start pose of the simulation, rad (default: the parameters' `q_desired`).
    pub q_start: Option<[f64; DOF]>,
    /// Log ring capacity, steps (1 ..= 262144).
    pub log_queue: usize,
    /// Starting (the first state, torque control on) must be done within this many s.
    pub start_timeout: f64,
    /// One control cycle must end within this many s, else the run is a fault.
    pub cycle_timeout: f64,
    /// The safe stop (the ramp to the safe torque) and the log must be done within this many s.
    pub stop_timeout: f64,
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
            start_timeout: 10.0,
            cycle_timeout: 2.0,
            stop_timeout: 10.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulationConfig {
    /// Semi-implicit Euler sub-steps per control period.
    pub substeps: u32,
    /// Viscous joint friction, N·m·s/rad.
    pub damping: f64,
    /// The simulated hand's pushes on the TCP.
    pub push: Vec<PushConfig>,
}

impl Default for SimulationConfig {
    fn default() -> Self {
        SimulationConfig { substeps: 4, damping: 0.0, push: Vec::new() }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushConfig {
    pub start: f64,
    pub duration: f64,
    #[serde(default)]
    pub force: [f64; 3],
    #[serde(default)]
    pub moment: [f64; 3],
}

/// `[franka]`: parsed into `franka_backend::FrankaOptions` when the feature is on; kept as TOML
/// otherwise, so that a config file works with either build.
#[cfg(feature = "franka")]
pub type FrankaConfig = crate::franka_backend::FrankaOptions;
#[cfg(not(feature = "franka"))]
pub type FrankaConfig = toml::Table;

pub struct Config {
    pub params: Params,
    pub daemon: DaemonConfig,
    pub simulation: SimulationConfig,
    pub realtime: RealtimeOptions,
    /// Parsed (and so checked for its syntax) by either build; only the `franka` one uses it.
    #[cfg_attr(not(feature = "franka"), allow(dead_code))]
    pub franka: FrankaConfig,
    pub base: PathBuf,
}

pub fn load(path: &Path) -> Result<Config, String> {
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

/// A run length in s: finite, in 0 ..= [`MAX_DURATION`] (0 = until a stop signal). `what`
/// names the argument.
pub fn check_duration(duration: f64, what: &str) -> Result<f64, String> {
    if duration.is_finite() && (0.0..=MAX_DURATION).contains(&duration) {
        Ok(duration)
    } else {
        Err(format!(
            "{what} must be a finite number of seconds in 0 ..= {MAX_DURATION} (0 = until a stop signal), not {duration}"
        ))
    }
}

/// A time in s within `range` (inclusive); the error names `key` and the bounds.
pub fn check_seconds(key: &str, value: f64, (low, high): (f64, f64)) -> Result<(), String> {
    if (low..=high).contains(&value) {
        Ok(())
    } else {
        Err(format!("{key} must be in {low} ..= {high} s, not {value}"))
    }
}

/// `value`s finite with |v| ≤ `max`; the error names `key` and the bound.
fn check_magnitudes(key: &str, values: &[f64], max: f64) -> Result<(), String> {
    match values.iter().find(|v| !(-max..=max).contains(*v)) {
        Some(v) => Err(format!("{key} components must be finite with |v| ≤ {max}, not {v}")),
        None => Ok(()),
    }
}

impl Config {
    /// Checks every daemon key against its bound and what the settings must agree on (the
    /// parameters are checked by `Params` itself); errors name the key and the bound.
    pub fn check(&self) -> Result<(), String> {
        check_daemon(&self.daemon, &self.params)?;
        check_simulation(&self.simulation)?;
        self.realtime.check()?;
        #[cfg(feature = "franka")]
        self.franka.check()?;
        Ok(())
    }
}

fn check_daemon(daemon: &DaemonConfig, params: &Params) -> Result<(), String> {
    if daemon.period_us == 0 || daemon.period_us > 1_000_000 {
        return Err(format!("[daemon] period_us must be in 1 ..= 1000000, not {}", daemon.period_us));
    }
    if daemon.backend == Backend::Franka && daemon.period_us != 1000 {
        return Err(format!(
            "[daemon] period_us must be 1000 for the franka backend (FCI runs at 1 kHz), not {}",
            daemon.period_us
        ));
    }
    if daemon.spin_us > daemon.period_us {
        return Err(format!(
            "[daemon] spin_us must be in 0 ..= period_us ({}), not {}",
            daemon.period_us, daemon.spin_us
        ));
    }
    check_duration(daemon.duration, "[daemon] duration")?;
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
    if let Some(q) = &daemon.q_start {
        // The joint limits are the model's: checked when the robot is built (`check_q_start`).
        check_magnitudes("[daemon] q_start", q, 4.0 * std::f64::consts::PI)?;
    }
    check_seconds("[daemon] start_timeout", daemon.start_timeout, PHASE_TIMEOUT_RANGE)?;
    check_seconds("[daemon] stop_timeout", daemon.stop_timeout, PHASE_TIMEOUT_RANGE)?;
    let (low, high) = CYCLE_TIMEOUT_RANGE;
    check_seconds("[daemon] cycle_timeout", daemon.cycle_timeout, (low.max(10.0 * period), high))
}

fn check_simulation(simulation: &SimulationConfig) -> Result<(), String> {
    if !(1..=MAX_SUBSTEPS).contains(&simulation.substeps) {
        return Err(format!("[simulation] substeps must be in 1 ..= {MAX_SUBSTEPS}, not {}", simulation.substeps));
    }
    if !(0.0..=MAX_DAMPING).contains(&simulation.damping) {
        return Err(format!(
            "[simulation] damping must be in 0 ..= {MAX_DAMPING} N·m·s/rad, not {}",
            simulation.damping
        ));
    }
    if simulation.push.len() > MAX_PUSHES {
        return Err(format!("[simulation] push: at most {MAX_PUSHES} pushes, not {}", simulation.push.len()));
    }
    for (i, push) in simulation.push.iter().enumerate() {
        let key = |name: &str| format!("[simulation] push[{i}].{name}");
        check_seconds(&key("start"), push.start, (0.0, MAX_DURATION))?;
        if !(push.duration > 0.0 && push.duration <= MAX_DURATION) {
            return Err(format!("{} must be in (0, {MAX_DURATION}] s, not {}", key("duration"), push.duration));
        }
        check_magnitudes(&key("force"), &push.force, MAX_PUSH_FORCE)?;
        check_magnitudes(&key("moment"), &push.moment, MAX_PUSH_MOMENT)?;
    }
    Ok(())
}

/// `q_start` within the model's joint limits; the error names the key, the joint and its limits.
pub fn check_q_start(q: &[f64; DOF], model: &nsb_core::model::Model) -> Result<(), String> {
    for (i, (value, joint)) in q.iter().zip(&model.joints).enumerate() {
        if !(joint.lower..=joint.upper).contains(value) {
            return Err(format!(
                "[daemon] q_start[{i}] must be within joint {}'s limits {} ..= {} rad, not {value}",
                joint.name, joint.lower, joint.upper
            ));
        }
    }
    Ok(())
}
