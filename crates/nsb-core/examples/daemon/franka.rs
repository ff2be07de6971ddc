//! The FCI backend: a Franka FR3 (FCI v10) or Panda (v5) in torque control through franka-rs
//! (cargo feature `franka`).
//!
//! The robot paces the loop: [`RobotInterface::read_state`] waits for its next 1 kHz state
//! (`ActiveTorqueControl::read_once`, libfranka's `ActiveControl::readOnce`) and the torque is
//! sent in answer to it, so the controller runs inside the robot's cycle with no mailbox in
//! between. libfranka's convention: the robot adds its own gravity compensation, so what is
//! sent is `τ − g(q)`, with `g` from the same nsb model the controller uses. The active-control
//! write applies no rate limiter and no low-pass filter of its own: the robot receives exactly
//! what the controller computed (rate-limited by nsb; see `docs/daemon.md`).

use std::borrow::Cow;

use franka::{ActiveTorqueControl, FrankaError, RealtimeConfig, Robot, Torques};
use nsb_core::dynamics;
use nsb_core::model::{Data, Model, VecN, DOF};
use serde::Deserialize;

use crate::robot::{ramp_to_zero, RobotError, RobotInterface, RobotState};

/// `[franka]` of the configuration file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrankaOptions {
    /// The robot's address, `host[:port]` (a real arm: its FCI address, e.g. `172.16.0.2`).
    pub address: String,
    /// `ignore` (no real-time privileges needed) or `enforce` (libfranka's default: refuse to
    /// run without a real-time kernel and SCHED_FIFO).
    pub realtime: String,
    /// Joint torque thresholds of the robot's collision reflex (lower, upper), N·m.
    pub collision_torque: [[f64; DOF]; 2],
    /// Cartesian force/moment thresholds of the collision reflex (lower, upper), N / N·m.
    pub collision_force: [[f64; 6]; 2],
    /// Connecting (the FCI handshake, the reflex thresholds, the URDF) must be done within this
    /// many s: franka-rs, like libfranka, waits for each TCP answer without a limit.
    pub connect_timeout: f64,
}

/// Bounds of `[franka] connect_timeout`, s.
pub const CONNECT_TIMEOUT_RANGE: (f64, f64) = (0.1, 300.0);
/// The largest collision threshold, N·m or N (the FR3's joint torque limits are ≤ 87 N·m).
const MAX_COLLISION_THRESHOLD: f64 = 1000.0;

impl FrankaOptions {
    /// Checks each setting against its bounds; the error names the key and the bound.
    pub fn check(&self) -> Result<(), String> {
        let (host, port) = match self.address.rsplit_once(':') {
            Some((host, port)) => (host, Some(port)),
            None => (self.address.as_str(), None),
        };
        if host.is_empty() || port.is_some_and(|p| !matches!(p.parse::<u16>(), Ok(1..))) {
            return Err(format!(
                "[franka] address must be HOST or HOST:PORT (port 1 ..= 65535), not `{}`",
                self.address
            ));
        }
        if !matches!(self.realtime.as_str(), "ignore" | "enforce") {
            return Err(format!("[franka] realtime must be `ignore` or `enforce`, not `{}`", self.realtime));
        }
        let torque = self.collision_torque.as_flattened();
        for (key, values) in [("collision_torque", torque), ("collision_force", self.collision_force.as_flattened())] {
            if let Some(value) = values.iter().find(|v| !(0.0..=MAX_COLLISION_THRESHOLD).contains(*v)) {
                return Err(format!("[franka] {key} values must be in 0 ..= {MAX_COLLISION_THRESHOLD}, not {value}"));
            }
        }
        crate::config::check_seconds("[franka] connect_timeout", self.connect_timeout, CONNECT_TIMEOUT_RANGE)
    }
}

impl Default for FrankaOptions {
    fn default() -> Self {
        FrankaOptions {
            address: "127.0.0.1".into(),
            realtime: "ignore".into(),
            // libfranka's examples' thresholds.
            collision_torque: [[20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]; 2],
            collision_force: [[20.0, 20.0, 20.0, 25.0, 25.0, 25.0]; 2],
            connect_timeout: 10.0,
        }
    }
}

fn franka_error(context: &'static str, error: FrankaError) -> RobotError {
    RobotError(Cow::Owned(format!("{context}: {error}")))
}

/// A connected robot, before and during torque control.
pub struct FrankaArm {
    /// Leaked: the active control borrows it for the rest of the process.
    robot: &'static Robot,
    control: Option<ActiveTorqueControl<'static>>,
    model: Model,
    data: Data,
    /// The last measured `q` (where `g` is evaluated for the command).
    q: VecN,
    /// The last command sent, `τ − g`.
    pub last_command: VecN,
    /// Cycles the robot's time stamps say were lost (a period of `k` ms loses `k − 1`).
    pub lost_cycles: u64,
    /// The lowest `control_command_success_rate` (the share of the last 100 commands the robot
    /// received) the robot reported, from the 100th cycle of the motion on.
    pub min_success_rate: f64,
    /// States read in the motion.
    reads: u64,
    /// The robot's time over the motion, s (the sum of its measured periods).
    pub robot_time: f64,
}

impl FrankaArm {
    /// Connects to `options.address`, sets the collision reflex thresholds and returns the
    /// robot with the URDF it serves (`GetRobotModel`; FCI v10).
    pub fn connect(options: &FrankaOptions) -> Result<(&'static Robot, Option<String>), String> {
        // (`FrankaOptions::check` allows these two.)
        let realtime = if options.realtime == "enforce" { RealtimeConfig::Enforce } else { RealtimeConfig::Ignore };
        let robot = Robot::new(&options.address, realtime)
            .map_err(|e| format!("cannot connect to the robot at {}: {e}", options.address))?;
        let robot: &'static Robot = Box::leak(Box::new(robot));
        let [lower_torque, upper_torque] = options.collision_torque;
        let [lower_force, upper_force] = options.collision_force;
        robot
            .set_collision_behavior_simple(lower_torque, upper_torque, lower_force, upper_force)
            .map_err(|e| format!("set_collision_behavior: {e}"))?;
        let urdf = robot.robot_model().ok();
        Ok((robot, urdf))
    }

    /// The arm, not yet controlling; `model` is the controller's (for `g(q)`).
    pub fn new(robot: &'static Robot, model: Model) -> Self {
        let data = Data::new(&model);
        FrankaArm {
            robot,
            control: None,
            model,
            data,
            q: VecN::zeros(),
            last_command: VecN::zeros(),
            lost_cycles: 0,
            min_success_rate: 1.0,
            reads: 0,
            robot_time: 0.0,
        }
    }

    /// The current `q` (one state read outside any motion).
    pub fn current_q(&self) -> Result<VecN, String> {
        let state = self.robot.read_once().map_err(|e| format!("read_once: {e}"))?;
        Ok(VecN::from_column_slice(&state.q))
    }

    /// Starts torque control (`Robot::start_torque_control`).
    pub fn start(&mut self) -> Result<(), String> {
        let control = self.robot.start_torque_control().map_err(|e| format!("start_torque_control: {e}"))?;
        self.control = Some(control);
        Ok(())
    }

    fn command(&mut self, tau: &VecN) -> Result<Torques, RobotError> {
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(RobotError("non-finite torque".into()));
        }
        dynamics::generalized_gravity(&self.model, &mut self.data, &self.q);
        let command = tau - self.data.gravity_torque;
        let mut tau_j = [0.0; DOF];
        tau_j.copy_from_slice(command.as_slice());
        self.last_command = command;
        Ok(Torques::new(tau_j))
    }
}

impl RobotInterface for FrankaArm {
    fn name(&self) -> &'static str {
        "franka"
    }

    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        let control = self.control.as_mut().ok_or(RobotError("torque control not started".into()))?;
        let (state, period) = control.read_once().map_err(|e| franka_error("read_once", e))?;
        let period = period.as_secs_f64();
        self.q = VecN::from_column_slice(&state.q);
        self.reads += 1;
        if self.reads > 100 {
            self.min_success_rate = self.min_success_rate.min(state.control_command_success_rate);
        }
        let period = if period > 0.0 {
            self.robot_time += period;
            let cycles = (period * 1e3).round() as u64;
            self.lost_cycles += cycles.saturating_sub(1);
            Some(period)
        } else {
            None
        };
        Ok(RobotState { q: self.q, dq: VecN::from_column_slice(&state.dq), period })
    }

    fn write_torque(&mut self, tau: &VecN) -> Result<(), RobotError> {
        let command = self.command(tau)?;
        let control = self.control.as_mut().ok_or(RobotError("torque control not started".into()))?;
        control.write_once(&command).map_err(|e| franka_error("write_once", e))
    }

    fn finish(&mut self, tau: &VecN) -> Result<(), RobotError> {
        let command = franka::motion_finished(self.command(tau)?);
        let control = self.control.as_mut().ok_or(RobotError("torque control not started".into()))?;
        let result = control.write_once(&command).map_err(|e| franka_error("finish (motion_finished)", e));
        self.control = None;
        result
    }

    fn safe_stop(&mut self, max_step: f64, max_cycles: u32) -> Result<u32, RobotError> {
        // In the robot's convention the safe command is zero: no model (and no finite state)
        // is needed to reach it.
        let mut command = self.last_command;
        if !command.iter().all(|v| v.is_finite()) {
            command = VecN::zeros();
        }
        let control = self.control.as_mut().ok_or(RobotError("torque control not running".into()))?;
        for cycle in 1..=max_cycles {
            control.read_once().map_err(|e| franka_error("read_once", e))?;
            let reached = ramp_to_zero(&mut command, max_step);
            let mut tau_j = [0.0; DOF];
            tau_j.copy_from_slice(command.as_slice());
            self.last_command = command;
            if reached {
                let result = control
                    .write_once(&franka::motion_finished(Torques::new(tau_j)))
                    .map_err(|e| franka_error("finish (motion_finished)", e));
                self.control = None;
                return result.map(|()| cycle);
            }
            control.write_once(&Torques::new(tau_j)).map_err(|e| franka_error("write_once", e))?;
        }
        Err(RobotError(format!("the command was not down to zero after {max_cycles} cycles").into()))
    }

    fn compensates_gravity(&self) -> bool {
        true
    }

    fn paces_the_loop(&self) -> bool {
        true
    }
}
