//! The controller: its state (spec §3) and one step (spec §4), which only calls the other
//! modules in the order the spec gives.
//!
//! [`Controller::step`] allocates nothing, never panics, and on an error returns before it
//! changes the state: it works on a copy of the (small, `Copy`) [`ControllerState`] and commits
//! the copy only when every output is finite.

use nalgebra::{Cholesky, Matrix3, Vector3};

use crate::admittance::Admittance;
pub use crate::books::Variant;
use crate::books::{self, Books, Powers};
use crate::dynamics;
use crate::error::{check_input, Error, InputErrorKind};
use crate::limits;
use crate::model::{Data, Model, Vec6, VecN, DOF};
use crate::nullspace::{NullSpace, RowN};
use crate::observer::MomentumObserver;
use crate::params::{Gains, Params};

/// Everything the controller remembers between steps; [`Controller::state`] /
/// [`Controller::restore`] read and replace it (for replay and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ControllerState {
    /// The run has been started (by [`Controller::reset`] or a first step).
    pub started: bool,
    /// The momentum observer has been started (at the first step of a run).
    pub observer_started: bool,
    /// Steps taken in this run.
    pub step_index: u64,
    /// The admittance model's `p_d, R_d, v_d`.
    pub admittance: Admittance,
    /// `E_t` and `w2`.
    pub books: Books,
    /// `β` of the last step (kept when `w1 = 0`).
    pub beta: f64,
    /// The momentum observer's `I` and `r`.
    pub observer: MomentumObserver,
    /// `τ_prev`, the last commanded torque.
    pub previous_torque: VecN,
    /// The last good null-space basis `Z` (orients the next one; used while singular).
    pub last_z: RowN,
}

/// Every quantity of one step that the spec names (§4, §5), for logging, plots and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct Report {
    /// Control time of this step, `step_index · dt`, s.
    pub time: f64,
    /// Step number in this run, from 0.
    pub step_index: u64,
    /// `τ`, the commanded joint torque (after the limits), N·m.
    pub torque: VecN,
    /// `E_t` after this step, J.
    pub tank_energy: f64,
    /// `w2` after this step (eq. 20b), J.
    pub budget: f64,
    /// `w1 = ½ q̄ᵀ K_np q̄` (eq. 20a), J.
    pub error_energy: f64,
    /// `β` (eq. 19).
    pub beta: f64,
    /// `α` (eq. 15); 1 for the constant-gain controller, whose tank takes all dissipation.
    pub alpha: f64,
    /// `σ` (eq. 16).
    pub sigma: f64,
    /// `ψ` (eq. 21).
    pub psi: f64,
    /// `P_a = dxᵀσF_a`, W.
    pub power_task: f64,
    /// `P_n = (N dq)(Z σF_n)`, W.
    pub power_nullspace: f64,
    /// `P_e = v_dᵀσF_e`, W.
    pub power_external: f64,
    /// `B = dx̃ᵀK_ai x̃ + D_pi`, W.
    pub power_bypass: f64,
    /// `D = D_adm + D_pi`, W.
    pub power_dissipation: f64,
    /// `dqᵀ(τ_clipped − τ)`, the power the limits added, W.
    pub power_clipping: f64,
    /// `P_out = dqᵀ(τ − g)`, the power into the robot (gravity compensation excluded), W.
    pub power_out: f64,
    /// `T_adm = ½ v_dᵀΛ̄v_d`, J.
    pub admittance_energy: f64,
    /// `V_pi = ½ x̃ᵀK_ai x̃`, J.
    pub task_potential: f64,
    /// `V_n`: `w2` for the bypass controller, `½ q̃ᵀK_np q̃` for the constant-gain one, J.
    pub nullspace_potential: f64,
    /// `H_c = T_adm + V_pi + V_n + E_t`, J.
    pub controller_energy: f64,
    /// `F_e`, the external wrench the admittance model sees (estimated or measured).
    pub external_wrench: Vec6,
    /// `τ̂_h = r`, the momentum observer's external joint torque.
    pub external_torque: VecN,
    /// `x̃ = [p_d − p; Log(R_d Rᵀ)]`.
    pub pose_error: Vec6,
    /// `dx̃ = v_d − J dq`.
    pub twist_error: Vec6,
    /// `q̄ = q_d − q`.
    pub joint_error: VecN,
    /// `p_d`.
    pub desired_position: Vector3<f64>,
    /// `v_d`.
    pub desired_twist: Vec6,
    /// `p`, the TCP position.
    pub tcp_position: Vector3<f64>,
    /// `‖z‖ = √det(J Jᵀ)`.
    pub manipulability: f64,
    /// The rate limit changed the torque.
    pub rate_limited: bool,
    /// The effort limits changed the torque.
    pub effort_limited: bool,
    /// A full tank refused (part of) a charge.
    pub tank_full: bool,
    /// `w2` ran out; the deficit came from the tank.
    pub budget_empty: bool,
    /// β was capped at `β_max`.
    pub beta_capped: bool,
    /// `w1 = 0`; β kept its last value.
    pub w1_zero: bool,
    /// Singular pose (spec §7): `Z` frozen, `τ_μ` and the null-space torque dropped.
    pub singular: bool,
    /// `σ = 0`: the tank was empty, no admittance input and no task or null-space force.
    pub tank_empty: bool,
    /// The step used a measured wrench instead of the observer's estimate.
    pub wrench_measured: bool,
    /// A measured `q_i` was outside the URDF joint limits (accepted, and flagged: a real arm
    /// reports a small overshoot at a limit, and a reading far beyond it is for the caller to
    /// judge).
    pub beyond_joint_limits: bool,
}

/// The bypass controller or its constant-gain baseline, for one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    model: Model,
    /// The model's effort limits, read once here rather than rebuilt every step.
    effort_limits: VecN,
    /// `velocity_limit_factor ×` the model's velocity limits: the largest `|dq_i|` accepted.
    velocity_bound: VecN,
    /// The model's joint position limits, for [`Report::beyond_joint_limits`].
    lower_limits: VecN,
    /// See `lower_limits`.
    upper_limits: VecN,
    data: Data,
    params: Params,
    gains: Gains,
    variant: Variant,
    state: ControllerState,
    report: Report,
}

impl Controller {
    /// A controller for `model` with `params`; errors name the invalid parameter.
    pub fn new(model: Model, params: Params, variant: Variant) -> Result<Self, Error> {
        let gains = params.resolve()?;
        let data = Data::new(&model);
        let state = ControllerState::unstarted(&params);
        let effort_limits = model.effort_limits();
        let velocity_bound = model.velocity_limits() * params.velocity_limit_factor;
        let (lower_limits, upper_limits) = (model.lower_limits(), model.upper_limits());
        Ok(Controller {
            model,
            effort_limits,
            velocity_bound,
            lower_limits,
            upper_limits,
            data,
            params,
            gains,
            variant,
            state,
            report: Report::default(),
        })
    }

    /// The robot model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Which controller this is.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The report of the last successful step.
    pub fn report(&self) -> &Report {
        &self.report
    }

    /// A copy of the full state.
    pub fn state(&self) -> ControllerState {
        self.state
    }

    /// Replaces the state with `state` (e.g. one from [`Controller::state`], of this or another
    /// controller). The state is validated against this controller's parameters first, and an
    /// invalid one is an error naming `state` and the field, which leaves the controller
    /// unchanged: every field finite, `E_t ≤ E_t,max` (a fuller tank would hand out energy this
    /// controller never budgeted), `w2 ≥ 0`, `R_d` a rotation, `Z` of unit length (or zero,
    /// before the first good pose). β is not checked: the step clamps a kept β to `[0, β_max]`.
    pub fn restore(&mut self, state: &ControllerState) -> Result<(), Error> {
        state.check_against(&self.params)?;
        self.state = *state;
        Ok(())
    }

    /// Starts a new run at the pose `q` (spec §3): desired pose = the TCP pose at `q`, `v_d = 0`,
    /// `E_t = E_t,init`, `w2 = w1(q)` (so `β = 1`), `τ_prev = g(q)`; the observer starts at the
    /// next step, from that step's `dq`. Without a reset, the first step does the same.
    pub fn reset(&mut self, q: &[f64]) -> Result<(), Error> {
        check_input("q", q, DOF)?;
        let q = VecN::from_column_slice(q);
        dynamics::compute_all_terms(&self.model, &mut self.data, &q, &VecN::zeros());
        let state = ControllerState::started_at(&self.data, &self.gains, &self.params, &q);
        if !state.is_finite() {
            return Err(Error::Numerical { quantity: "initial state" });
        }
        self.state = state;
        self.report = Report::default();
        Ok(())
    }

    /// One control step from the measured `q`, `dq` (rad, rad/s), with the external wrench
    /// estimated by the momentum observer. Returns the report; the torque is `report.torque`.
    pub fn step(&mut self, q: &[f64], dq: &[f64]) -> Result<&Report, Error> {
        self.step_impl(q, dq, None)
    }

    /// One control step with a measured TCP wrench `[f; m]` (world axes, at the TCP), which
    /// replaces the observer's estimate as `F_e` (the observer still runs).
    pub fn step_with_wrench(&mut self, q: &[f64], dq: &[f64], wrench: &[f64]) -> Result<&Report, Error> {
        self.step_impl(q, dq, Some(wrench))
    }

    fn step_impl(&mut self, q: &[f64], dq: &[f64], wrench: Option<&[f64]>) -> Result<&Report, Error> {
        check_input("q", q, DOF)?;
        check_input("dq", dq, DOF)?;
        // The velocity policy (Params::velocity_limit_factor): a sample far above what the joint
        // can do is a glitch, not a motion; refused before anything changes.
        if let Some(i) = (0..DOF).find(|&i| !(dq[i].abs() <= self.velocity_bound[i])) {
            return Err(Error::Input {
                argument: "dq",
                index: Some(i),
                kind: InputErrorKind::AboveLimit {
                    value: dq[i],
                    limit: self.velocity_bound[i],
                    bound: "velocity_limit_factor × the URDF velocity limit, rad/s",
                },
            });
        }
        let measured_wrench = match wrench {
            Some(w) => {
                check_input("wrench", w, 6)?;
                Some(Vec6::from_column_slice(w))
            }
            None => None,
        };
        let q = VecN::from_column_slice(q);
        let dq = VecN::from_column_slice(dq);
        let gains = &self.gains;
        let params = &self.params;
        let dt = params.dt;

        // 1. Model terms.
        dynamics::compute_all_terms(&self.model, &mut self.data, &q, &dq);
        let data = &self.data;
        let mass_cholesky = Cholesky::new(data.mass_matrix).ok_or(Error::Numerical { quantity: "mass_matrix" })?;

        let mut state =
            if self.state.started { self.state } else { ControllerState::started_at(data, gains, params, &q) };

        // 2. Momentum observer (eq. 25) and the external wrench.
        let external_torque = if state.observer_started {
            state.observer.update(
                &gains.observer_gain,
                &data.mass_matrix,
                &data.coriolis,
                &data.gravity,
                &dq,
                &state.previous_torque,
                dt,
            )
        } else {
            state.observer = MomentumObserver::start(&data.mass_matrix, &dq);
            state.observer_started = true;
            state.observer.residual
        };
        let nullspace = NullSpace::compute(data, &mass_cholesky, &state.last_z, params.manipulability_min);
        if !nullspace.singular {
            state.last_z = nullspace.z;
        }
        // F_e = Λx J M⁻¹ τ̂_h: the dynamically consistent map, exact when τ_h = Jᵀ F.
        let external_wrench =
            measured_wrench.unwrap_or_else(|| nullspace.lambda_x * (nullspace.minv_jt.transpose() * external_torque));

        // 3. Tank valve (eq. 16).
        let tank_before = state.books.tank_energy;
        let sigma = books::tank_valve(tank_before);

        // 4. Admittance model (eq. 8).
        state.admittance.update(&gains.virtual_mass_inverse, &gains.virtual_damping, &(external_wrench * sigma), dt);

        // 5. Task errors.
        let pose_error = state.admittance.pose_error(&data.tcp_position, &data.tcp_rotation);
        let tcp_twist: Vec6 = data.jacobian * dq;
        let twist_error = state.admittance.twist - tcp_twist;

        // 6. Null-space gain (eq. 19–21).
        let joint_error = gains.q_desired - q;
        let error_energy = 0.5 * joint_error.dot(&(gains.nullspace_stiffness * joint_error));
        let beta_update =
            books::adaptive_gain(self.variant, error_energy, state.books.budget, state.beta, params.beta_max);
        state.beta = beta_update.beta;
        state.books.budget = beta_update.budget;
        let beta = beta_update.beta;
        let psi = books::flow_valve(beta);
        let modulated_error = joint_error * beta;
        let modulated_error_rate = dq * -beta;

        // 7. Forces (eq. 9, 10).
        let task_force = gains.task_position_gain * pose_error + gains.task_velocity_gain * twist_error * psi;
        let nullspace_force =
            gains.nullspace_stiffness * modulated_error + gains.nullspace_damping * modulated_error_rate * psi;

        // 8. Torque (eq. 7). At a singular pose the null-space torque and τμ are dropped (§7).
        let task_torque = data.jacobian.transpose() * (task_force * sigma);
        let (nullspace_torque, decoupling_torque) = if nullspace.singular {
            (VecN::zeros(), VecN::zeros())
        } else {
            let projected = (nullspace.z * nullspace_force)[0] * sigma; // Z σF_n
            (nullspace.n.transpose() * projected, nullspace.decoupling_torque(&data.jacobian, &dq))
        };
        let unclipped = data.gravity + task_torque + nullspace_torque + decoupling_torque;

        // 9. Limits.
        let mut torque = unclipped;
        let clipped =
            limits::clip_torque(&mut torque, &state.previous_torque, params.torque_rate_max * dt, &self.effort_limits);

        // 10. Energy books (§5). B = dx̃ᵀK_ai x̃ + D_pi, from its two parts.
        let pi_spring = twist_error.dot(&(gains.task_position_gain * pose_error));
        let pi_dissipation = psi * twist_error.dot(&(gains.task_velocity_gain * twist_error));
        let powers = Powers {
            task: tcp_twist.dot(&(task_force * sigma)),
            nullspace: dq.dot(&nullspace_torque),
            external: state.admittance.twist.dot(&(external_wrench * sigma)),
            bypass: pi_spring + pi_dissipation,
            admittance_dissipation: state.admittance.twist.dot(&(gains.virtual_damping * state.admittance.twist)),
            pi_dissipation,
            pi_spring,
            nullspace_spring: beta * dq.dot(&(gains.nullspace_stiffness * modulated_error)),
            clipping: dq.dot(&(torque - unclipped)),
        };
        let alpha = match self.variant {
            Variant::Bypass => books::tank_share(beta, tank_before, params.tank_max),
            Variant::ConstantGain => 1.0,
        };
        let rules = state.books.update(self.variant, &powers, alpha, params.tank_max, dt);
        state.previous_torque = torque;

        let admittance_energy = state.admittance.kinetic_energy(&gains.virtual_mass);
        let task_potential = 0.5 * pose_error.dot(&(gains.task_position_gain * pose_error));
        let nullspace_potential = match self.variant {
            Variant::Bypass => state.books.budget,
            Variant::ConstantGain => 0.5 * modulated_error.dot(&(gains.nullspace_stiffness * modulated_error)),
        };
        let report = Report {
            time: state.step_index as f64 * dt,
            step_index: state.step_index,
            torque,
            tank_energy: state.books.tank_energy,
            budget: state.books.budget,
            error_energy,
            beta,
            alpha,
            sigma,
            psi,
            power_task: powers.task,
            power_nullspace: powers.nullspace,
            power_external: powers.external,
            power_bypass: powers.bypass,
            power_dissipation: powers.dissipation(),
            power_clipping: powers.clipping,
            power_out: dq.dot(&(torque - data.gravity)),
            admittance_energy,
            task_potential,
            nullspace_potential,
            controller_energy: admittance_energy + task_potential + nullspace_potential + state.books.tank_energy,
            external_wrench,
            external_torque,
            pose_error,
            twist_error,
            joint_error,
            desired_position: state.admittance.position,
            desired_twist: state.admittance.twist,
            tcp_position: data.tcp_position,
            manipulability: nullspace.manipulability,
            rate_limited: clipped.rate,
            effort_limited: clipped.effort,
            tank_full: rules.tank_full,
            budget_empty: rules.budget_empty,
            beta_capped: beta_update.capped,
            w1_zero: beta_update.w1_zero,
            singular: nullspace.singular,
            tank_empty: sigma == 0.0,
            wrench_measured: measured_wrench.is_some(),
            beyond_joint_limits: (0..DOF).any(|i| !(q[i] >= self.lower_limits[i] && q[i] <= self.upper_limits[i])),
        };
        // Wrapping: a restored state may carry any index, and the step must not panic (overflow
        // checks in debug builds).
        state.step_index = state.step_index.wrapping_add(1);

        // Commit only a fully finite result (spec §7: never a NaN torque, state untouched on error).
        if !torque.iter().all(|v| v.is_finite()) {
            return Err(Error::Numerical { quantity: "torque" });
        }
        if !state.is_finite() || !report.is_finite() {
            return Err(Error::Numerical { quantity: "controller state" });
        }
        self.state = state;
        self.report = report;
        Ok(&self.report)
    }
}

/// How far from orthonormal a restored `R_d` (and from unit length a restored `Z`) may be: the
/// step's own updates drift by rounding only (~1e-16 per step).
const ROTATION_TOLERANCE: f64 = 1e-6;

impl ControllerState {
    /// A state whose next step starts a run.
    fn unstarted(params: &Params) -> Self {
        ControllerState {
            started: false,
            observer_started: false,
            step_index: 0,
            admittance: Admittance::at_rest(Vector3::zeros(), Matrix3::identity()),
            books: Books { tank_energy: params.tank_initial, budget: 0.0 },
            beta: 1.0,
            observer: MomentumObserver::default(),
            previous_torque: VecN::zeros(),
            last_z: RowN::zeros(),
        }
    }

    /// The initial state of spec §3 at `q`, from `data` filled at `q`.
    fn started_at(data: &Data, gains: &Gains, params: &Params, q: &VecN) -> Self {
        let joint_error = gains.q_desired - q;
        let w1 = 0.5 * joint_error.dot(&(gains.nullspace_stiffness * joint_error));
        let z = crate::nullspace::generalized_cross_product(&data.jacobian);
        let norm = z.norm();
        ControllerState {
            started: true,
            observer_started: false,
            step_index: 0,
            admittance: Admittance::at_rest(data.tcp_position, data.tcp_rotation),
            books: Books { tank_energy: params.tank_initial, budget: w1 },
            beta: 1.0,
            observer: MomentumObserver::default(),
            previous_torque: data.gravity,
            last_z: if norm > 0.0 { z / norm } else { RowN::zeros() },
        }
    }

    /// Checks a state to be restored against `params` (see [`Controller::restore`]).
    fn check_against(&self, params: &Params) -> Result<(), Error> {
        let invalid = |field, value, requirement| Error::Input {
            argument: "state",
            index: None,
            kind: InputErrorKind::InvalidState { field, value, requirement },
        };
        if !self.is_finite() {
            return Err(Error::Input { argument: "state", index: None, kind: InputErrorKind::NonFinite });
        }
        if self.books.tank_energy > params.tank_max {
            return Err(invalid("tank_energy", self.books.tank_energy, "must not exceed this controller's tank_max"));
        }
        if self.books.budget < 0.0 {
            return Err(invalid("budget", self.books.budget, "w2 must be ≥ 0"));
        }
        let rotation = &self.admittance.rotation;
        let orthogonality = (rotation.transpose() * rotation - Matrix3::identity()).abs().max();
        if orthogonality > ROTATION_TOLERANCE || rotation.determinant() <= 0.0 {
            return Err(invalid("admittance.rotation", orthogonality, "R_d must be a rotation (RᵀR = I, det R = 1)"));
        }
        let z_norm = self.last_z.norm();
        if z_norm != 0.0 && (z_norm - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(invalid("last_z", z_norm, "Z must have unit length (or be zero)"));
        }
        Ok(())
    }

    fn is_finite(&self) -> bool {
        let a = &self.admittance;
        a.position.iter().chain(a.rotation.iter()).chain(a.twist.iter()).all(|v| v.is_finite())
            && self.books.tank_energy.is_finite()
            && self.books.budget.is_finite()
            && self.beta.is_finite()
            && self.observer.integral.iter().chain(self.observer.residual.iter()).all(|v| v.is_finite())
            && self.previous_torque.iter().all(|v| v.is_finite())
            && self.last_z.iter().all(|v| v.is_finite())
    }
}

impl Report {
    fn is_finite(&self) -> bool {
        let scalars = [
            self.tank_energy,
            self.budget,
            self.error_energy,
            self.beta,
            self.alpha,
            self.power_task,
            self.power_nullspace,
            self.power_external,
            self.power_bypass,
            self.power_dissipation,
            self.power_clipping,
            self.power_out,
            self.admittance_energy,
            self.task_potential,
            self.nullspace_potential,
            self.controller_energy,
            self.manipulability,
        ];
        scalars.iter().all(|v| v.is_finite())
            && self
                .external_wrench
                .iter()
                .chain(self.pose_error.iter())
                .chain(self.twist_error.iter())
                .all(|v| v.is_finite())
            && self.external_torque.iter().chain(self.joint_error.iter()).all(|v| v.is_finite())
    }
}
