//! The robot seen by the daemon, and a simulated Panda built on nsb-core's own dynamics.

use nalgebra::Cholesky;
use nsb_core::dynamics;
use nsb_core::model::{Data, Model, Vec6, VecN};

/// A backend error. It ends the run (the loop is left), so building its text may allocate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotError(pub std::borrow::Cow<'static, str>);

impl std::fmt::Display for RobotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// One measured state of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Joint positions, rad.
    pub q: VecN,
    /// Joint velocities, rad/s.
    pub dq: VecN,
    /// The control period that ended with this state, s, as the robot measured it (libfranka:
    /// the difference of the state's time stamps, a multiple of 1 ms); `None` for the first
    /// state of a run or a backend that does not measure it.
    pub period: Option<f64>,
}

/// What the control loop needs from a robot: the measured joint state and a way to command
/// joint torques. Both calls are made once per control period from the control thread and must
/// not allocate, lock or block longer than the robot's own cycle.
///
/// Torques are the controller's `τ`, which *includes* gravity compensation `g(q)`; a backend
/// whose robot compensates gravity itself (libfranka) sends `τ − g(q)` (see `docs/daemon.md`).
pub trait RobotInterface {
    /// A short name for logs (`simulation`, `franka`, ...).
    fn name(&self) -> &'static str;

    /// The latest measured state (for a backend that paces the loop: the next one).
    fn read_state(&mut self) -> Result<RobotState, RobotError>;

    /// Commands `tau` (N·m, gravity included) until the next call.
    fn write_torque(&mut self, tau: &VecN) -> Result<(), RobotError>;

    /// Commands `tau` one last time and ends the motion (libfranka: `motion_finished`).
    fn finish(&mut self, tau: &VecN) -> Result<(), RobotError> {
        self.write_torque(tau)
    }

    /// The safe torque: ramps the torque without gravity (`τ − g(q)`, libfranka's command) from
    /// its last value down to zero, by at most `max_step` N·m per cycle (the rate limit), then
    /// ends the motion with gravity compensation only. Returns the cycles it took; gives up
    /// after `max_cycles`, or at the first read or write that fails.
    fn safe_stop(&mut self, max_step: f64, max_cycles: u32) -> Result<u32, RobotError>;

    /// `true` if the robot adds gravity compensation itself (libfranka): it is sent `τ − g`, and
    /// the controller rate-limits that (`Controller::set_torque_rate_without_gravity`).
    fn compensates_gravity(&self) -> bool {
        false
    }

    /// `true` if [`RobotInterface::read_state`] itself blocks until the robot's next cycle
    /// (libfranka's 1 kHz packets): the daemon then does not sleep. `false` (default): the
    /// daemon keeps the period with absolute deadlines.
    fn paces_the_loop(&self) -> bool {
        false
    }
}

/// Moves each component of `command` towards zero by at most `max_step`; `true` once all are 0.
pub fn ramp_to_zero(command: &mut VecN, max_step: f64) -> bool {
    for c in command.iter_mut() {
        *c = if c.abs() <= max_step { 0.0 } else { *c - max_step * c.signum() };
    }
    command.iter().all(|&c| c == 0.0)
}

/// A force the simulated hand applies at the TCP during `[start, start + duration)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    /// Start, s of simulated time.
    pub start: f64,
    /// Duration, s.
    pub duration: f64,
    /// The wrench `[f; m]` at the TCP in world axes (N, N·m).
    pub wrench: Vec6,
}

/// A simulated Panda: `M(q) ddq = τ + τ_ext − C(q, dq) dq − g(q) − d·dq`, with the torque held
/// over the control period and integrated by semi-implicit Euler in `substeps` sub-steps.
/// `τ_ext = Jᵀ F` from the scheduled [`Push`]es (the controller does not see them: its
/// momentum observer has to estimate them).
pub struct SimulatedPanda {
    model: Model,
    data: Data,
    q: VecN,
    dq: VecN,
    time: f64,
    period: f64,
    substeps: u32,
    damping: f64,
    pushes: Vec<Push>,
    /// The last torque commanded.
    last_torque: VecN,
    /// Sub-steps whose mass matrix was not positive definite (the state was then held).
    pub failures: u64,
}

impl SimulatedPanda {
    /// A robot at rest at `q`; `period` is the control period the torque is held for.
    pub fn new(model: Model, q: VecN, period: f64, substeps: u32, damping: f64, pushes: Vec<Push>) -> Self {
        let data = Data::new(&model);
        SimulatedPanda {
            model,
            data,
            q,
            dq: VecN::zeros(),
            time: 0.0,
            period,
            substeps: substeps.max(1),
            damping,
            pushes,
            last_torque: VecN::zeros(),
            failures: 0,
        }
    }

    /// The external wrench at simulated time `t` (sum of the active pushes).
    fn wrench_at(&self, t: f64) -> Vec6 {
        let mut wrench = Vec6::zeros();
        for push in &self.pushes {
            if t >= push.start && t < push.start + push.duration {
                wrench += push.wrench;
            }
        }
        wrench
    }
}

impl RobotInterface for SimulatedPanda {
    fn name(&self) -> &'static str {
        "simulation"
    }

    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        // The physics advances exactly one period per write: that is the period it measures.
        Ok(RobotState { q: self.q, dq: self.dq, period: Some(self.period) })
    }

    fn write_torque(&mut self, tau: &VecN) -> Result<(), RobotError> {
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(RobotError("non-finite torque".into()));
        }
        self.last_torque = *tau;
        let h = self.period / f64::from(self.substeps);
        for _ in 0..self.substeps {
            dynamics::compute_all_terms(&self.model, &mut self.data, &self.q, &self.dq);
            let external = self.data.jacobian.transpose() * self.wrench_at(self.time);
            let rhs = tau + external - self.data.coriolis * self.dq - self.data.gravity_torque - self.dq * self.damping;
            match Cholesky::new(self.data.mass_matrix) {
                Some(chol) => {
                    let ddq = chol.solve(&rhs);
                    self.dq += ddq * h;
                    self.q += self.dq * h;
                }
                None => self.failures += 1,
            }
            self.time += h;
        }
        Ok(())
    }

    fn safe_stop(&mut self, max_step: f64, max_cycles: u32) -> Result<u32, RobotError> {
        if !self.q.iter().chain(self.dq.iter()).all(|v| v.is_finite()) {
            return Err(RobotError("the simulated state is not finite".into()));
        }
        let mut command = self.last_torque - *dynamics::generalized_gravity(&self.model, &mut self.data, &self.q);
        for cycle in 1..=max_cycles {
            let reached = ramp_to_zero(&mut command, max_step);
            let tau = command + *dynamics::generalized_gravity(&self.model, &mut self.data, &self.q);
            if reached {
                self.finish(&tau)?;
                return Ok(cycle);
            }
            self.write_torque(&tau)?;
        }
        Err(RobotError(format!("the torque was not down to gravity after {max_cycles} cycles").into()))
    }
}
