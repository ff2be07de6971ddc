//! The robot seen by the daemon, and a simulated Panda built on nsb-core's own dynamics.

use nalgebra::Cholesky;
use nsb_core::dynamics;
use nsb_core::model::{Data, Model, Vec6, VecN};

/// A backend error; `&'static str` so that reporting one never allocates in the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotError(pub &'static str);

impl std::fmt::Display for RobotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0)
    }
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

    /// The latest measured `(q, dq)`, rad and rad/s.
    fn read_state(&mut self) -> Result<(VecN, VecN), RobotError>;

    /// Commands `tau` (N·m, gravity included) until the next call.
    fn write_torque(&mut self, tau: &VecN) -> Result<(), RobotError>;

    /// `true` if [`RobotInterface::read_state`] itself blocks until the robot's next cycle
    /// (libfranka's 1 kHz packets): the daemon then does not sleep. `false` (default): the
    /// daemon keeps the period with absolute deadlines.
    fn paces_the_loop(&self) -> bool {
        false
    }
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

    /// The TCP position now.
    pub fn tcp_position(&mut self) -> nalgebra::Vector3<f64> {
        dynamics::forward_kinematics(&self.model, &mut self.data, &self.q);
        self.data.tcp_position
    }
}

impl RobotInterface for SimulatedPanda {
    fn name(&self) -> &'static str {
        "simulation"
    }

    fn read_state(&mut self) -> Result<(VecN, VecN), RobotError> {
        Ok((self.q, self.dq))
    }

    fn write_torque(&mut self, tau: &VecN) -> Result<(), RobotError> {
        if !tau.iter().all(|v| v.is_finite()) {
            return Err(RobotError("non-finite torque"));
        }
        let h = self.period / f64::from(self.substeps);
        for _ in 0..self.substeps {
            dynamics::compute_all_terms(&self.model, &mut self.data, &self.q, &self.dq);
            let external = self.data.jacobian.transpose() * self.wrench_at(self.time);
            let rhs = tau + external - self.data.coriolis * self.dq - self.data.gravity - self.dq * self.damping;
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
}
