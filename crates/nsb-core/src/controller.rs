//! The controller: its state (spec §3) and one step (spec §4), which only calls the other
//! modules in the order the spec gives.
//!
//! [`Controller::step`] allocates nothing, never panics, and on an error returns before it
//! changes the state: it works on a copy of the (small, `Copy`) [`ControllerState`] and commits
//! the copy only when every output is finite.

use nalgebra::{Cholesky, Matrix3, Vector3};

use crate::admittance::Admittance;
use crate::books::{self, Books, NullspaceGain, Powers, Storages};
use crate::dynamics;
use crate::error::{check_input, Error, InputErrorKind};
use crate::limits;
use crate::model::{Data, Model, Vec6, VecN, DOF};
use crate::nullspace::{NullSpace, RowN};
use crate::observer::MomentumObserver;
use crate::params::{Gains, Params};
pub use crate::report::Report;
use crate::report::StepParts;
use crate::torque::{Forces, Torques};
pub use crate::variant::Variant;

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

/// The bypass controller or its constant-gain baseline, for one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    model: Model,
    /// The model's effort limits, read once here rather than rebuilt every step.
    effort_limits: VecN,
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
        Ok(Controller { model, effort_limits, data, params, gains, variant, state, report: Report::default() })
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

    /// Replaces the state with `state` (e.g. one from [`Controller::state`]); a non-finite
    /// field is an error naming `state`, and leaves the controller unchanged.
    pub fn restore(&mut self, state: &ControllerState) -> Result<(), Error> {
        if !state.is_finite() {
            return Err(Error::Input { argument: "state", index: None, kind: InputErrorKind::NonFinite });
        }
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

    /// One step of spec §4, as a sequence of calls (one per spec step, each in the file of its
    /// part: docs/architecture.md has the diagram and the table of equations).
    fn step_impl(&mut self, q: &[f64], dq: &[f64], wrench: Option<&[f64]>) -> Result<&Report, Error> {
        let (q, dq, measured_wrench) = step_inputs(q, dq, wrench)?;
        let (gains, params, variant, dt) = (&self.gains, &self.params, self.variant, self.params.dt);

        // 1. Model terms.
        dynamics::compute_all_terms(&self.model, &mut self.data, &q, &dq);
        let data = &self.data;
        let mass_cholesky = Cholesky::new(data.mass_matrix).ok_or(Error::Numerical { quantity: "mass_matrix" })?;
        let mut state =
            if self.state.started { self.state } else { ControllerState::started_at(data, gains, params, &q) };

        // 2. Momentum observer (eq. 25), null space (eq. 3–6), the external wrench.
        let external_torque = state.observe(data, gains, &dq, dt);
        let nullspace = NullSpace::compute(data, &mass_cholesky, &state.last_z, params.manipulability_min);
        if !nullspace.singular {
            state.last_z = nullspace.z;
        }
        // F_e = Λx J M⁻¹ τ̂_h: the dynamically consistent map, exact when τ_h = Jᵀ F.
        let external_wrench =
            measured_wrench.unwrap_or_else(|| nullspace.lambda_x * (nullspace.minv_jt.transpose() * external_torque));

        // 3. Tank valve (eq. 16); 4. admittance model (eq. 8); 5. task errors.
        let tank_before = state.books.tank_energy;
        let sigma = books::tank_valve(tank_before);
        let valved_wrench = external_wrench * sigma;
        state.admittance.update(&gains.virtual_mass_inverse, &gains.virtual_damping, &valved_wrench, dt);
        let errors = state.admittance.task_errors(data, &dq);

        // 6. Null-space gain (eq. 19–21).
        let gain = NullspaceGain::compute(variant, gains, &q, &dq, state.books.budget, state.beta, params.beta_max);
        state.beta = gain.update.beta;
        state.books.budget = gain.update.budget;

        // 7. Forces (eq. 9, 10); 8. torque (eq. 7); 9. limits.
        let forces = Forces::compute(gains, &errors, &gain, sigma, valved_wrench);
        let torques = Torques::assemble(data, &nullspace, &forces, sigma, &dq);
        let mut torque = torques.unclipped;
        let clipped =
            limits::clip_torque(&mut torque, &state.previous_torque, params.torque_rate_max * dt, &self.effort_limits);

        // 10. Energy books (§5) and the storages.
        let powers = Powers::compute(gains, &dq, &state.admittance.twist, &errors, &forces, &gain, &torques, &torque);
        let alpha = variant.tank_share(gain.update.beta, tank_before, params.tank_max);
        let rules = state.books.update(variant, &powers, alpha, params.tank_max, dt);
        state.previous_torque = torque;
        let admittance_energy = state.admittance.kinetic_energy(&gains.virtual_mass);
        let storages = Storages::compute(variant, admittance_energy, &errors, &forces, &gain, &state.books);

        let report = Report::assemble(&StepParts {
            dt,
            state: &state,
            data,
            dq: &dq,
            nullspace: &nullspace,
            external_wrench,
            wrench_measured: measured_wrench.is_some(),
            external_torque,
            sigma,
            alpha,
            errors: &errors,
            gain: &gain,
            torque,
            clipped,
            powers: &powers,
            rules,
            storages: &storages,
        });
        self.commit(state, report)
    }

    /// Commits a step's new state and report, only if fully finite (spec §7: never a NaN
    /// torque, state untouched on error).
    fn commit(&mut self, mut state: ControllerState, report: Report) -> Result<&Report, Error> {
        // Wrapping: a restored state may carry any index, and the step must not panic (overflow
        // checks in debug builds).
        state.step_index = state.step_index.wrapping_add(1);
        if !report.torque.iter().all(|v| v.is_finite()) {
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

/// The step's inputs, checked (length, finite; errors name the argument): `q`, `dq` and the
/// measured wrench, if any.
fn step_inputs(q: &[f64], dq: &[f64], wrench: Option<&[f64]>) -> Result<(VecN, VecN, Option<Vec6>), Error> {
    check_input("q", q, DOF)?;
    check_input("dq", dq, DOF)?;
    let wrench = wrench.map(|w| check_input("wrench", w, 6).map(|()| Vec6::from_column_slice(w))).transpose()?;
    Ok((VecN::from_column_slice(q), VecN::from_column_slice(dq), wrench))
}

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
        let (_, w1) = books::joint_error_energy(gains, q);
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

    /// Step 2's momentum observer (eq. 25): `τ̂_h = r`; the observer starts at a run's first
    /// step, from that step's `dq`.
    fn observe(&mut self, data: &Data, gains: &Gains, dq: &VecN, dt: f64) -> VecN {
        if self.observer_started {
            self.observer.update(
                &gains.observer_gain,
                &data.mass_matrix,
                &data.coriolis,
                &data.gravity,
                dq,
                &self.previous_torque,
                dt,
            )
        } else {
            self.observer = MomentumObserver::start(&data.mass_matrix, dq);
            self.observer_started = true;
            self.observer.residual
        }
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
