//! The controller: its state (spec §3) and one step (spec §4), which only calls the other
//! modules in the order the spec gives.
//!
//! [`Controller::step`] allocates nothing, never panics, and on an error returns before it
//! changes the state: it works on a copy of the (small, `Copy`) [`ControllerState`] and commits
//! the copy only when every output is finite.

use std::sync::Arc;

use std::cmp::Ordering;

use nalgebra::{Cholesky, Matrix3, Vector3};

use crate::admittance::Admittance;
use crate::books::{self, BookKeeping, Books, Ledger, NullspaceGain, Powers, Storages, TankShare};
use crate::cpu::{self, CodePath};
use crate::dynamics;
use crate::envelope::{self, EnvelopeLimits, EnvelopeTorque};
use crate::error::{all_finite, check_input, Error, InputErrorKind};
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
    /// `g(q)` of the last step: with [`Controller::set_torque_rate_without_gravity`] the rate
    /// limit acts on `τ − g` around `τ_prev − g_prev`.
    #[cfg_attr(feature = "serde", serde(default))]
    pub previous_gravity: VecN,
    /// The last good null-space basis `Z` (orients the next one; used while singular).
    pub last_z: RowN,
    /// `Σ (period − params.dt)` over the measured periods of this run's steps after the first
    /// (see [`Controller::step_with_period`]): the report's time is `step_index · dt` plus this,
    /// which stays exactly `0.0` while every period is `params.dt`.
    pub period_excess: f64,
    /// The sampled books' `q_{k−1}`, `U(q_{k−1})` and `H_c(k−1)` (kept only with
    /// `books = "sampled"`; with the paper's books it stays at the run's start).
    pub ledger: Ledger,
    /// `V_band(q)` of the last step, J: the safety envelope's position bands (spec §8.5; the
    /// paper's books charge its change to the tank). 0 with the envelope off.
    #[cfg_attr(feature = "serde", serde(default))]
    pub band_potential: f64,
    /// The configuration of the controller this state belongs to: [`Controller::restore`]
    /// takes only a state of its own configuration.
    pub configuration: Configuration,
}

/// What a [`ControllerState`]'s numbers mean something to (spec §7): a controller of the same
/// variant, books, tank share, parameters and robot. The ledger is kept only by the sampled
/// books, the budget means `w2` only to the bypass controller, and the storages are quadratic
/// forms of the gains: restored elsewhere, a state creates energy from nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Configuration {
    /// The controller's variant.
    pub variant: Variant,
    /// The parameter `books`.
    pub books: BookKeeping,
    /// The parameter `tank_share`.
    pub tank_share: TankShare,
    /// A hash (64-bit FNV-1a) of the exact text of every parameter (`Params`' `Debug`, which
    /// prints each `f64` so that it reads back to the same bits, and covers every field
    /// without a list to keep up to date), the variant and the robot model (`Model`'s `Debug`).
    pub fingerprint: u64,
}

impl Configuration {
    /// The configuration of a controller for `model` with `params` and `variant` (construction
    /// only: it formats the parameters and the model).
    fn of(model: &Model, params: &Params, variant: Variant) -> Self {
        use std::fmt::Write;
        let mut hash = Fnv1a(0xcbf2_9ce4_8422_2325);
        // Writing to `Fnv1a` cannot fail.
        let _ = write!(hash, "{variant:?}\u{1f}{params:?}\u{1f}{model:?}");
        Configuration { variant, books: params.books, tank_share: params.tank_share, fingerprint: hash.0 }
    }

    /// `Ok` if a state of configuration `self` may be restored into a controller of `own`; else
    /// the `Error::Input` naming `state` and the first of variant, books, tank share, or
    /// parameters and robot, that differs.
    fn check_matches(&self, own: &Configuration) -> Result<(), Error> {
        let differs = |field, state, controller| Error::Input {
            argument: "state",
            index: None,
            kind: InputErrorKind::OtherConfiguration { field, state, controller },
        };
        if self.variant != own.variant {
            return Err(differs("variant", self.variant.name(), own.variant.name()));
        }
        if self.books != own.books {
            return Err(differs("books", self.books.name(), own.books.name()));
        }
        if self.tank_share != own.tank_share {
            return Err(differs("tank_share", self.tank_share.name(), own.tank_share.name()));
        }
        if self.fingerprint != own.fingerprint {
            return Err(differs("parameters or robot model", "", ""));
        }
        Ok(())
    }
}

/// The 64-bit FNV-1a hash of what is written to it (a fixed function: the same fingerprint in
/// every process and build, unlike `std`'s randomly keyed hasher).
struct Fnv1a(u64);

impl std::fmt::Write for Fnv1a {
    fn write_str(&mut self, text: &str) -> std::fmt::Result {
        for byte in text.bytes() {
            self.0 = (self.0 ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
        Ok(())
    }
}

/// The bypass controller or its constant-gain baseline, for one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    /// Shared, immutable: the members of a [`crate::batch::ControllerBatch`] hold one model.
    model: Arc<Model>,
    /// The model's effort limits, read once here rather than rebuilt every step.
    effort_limits: VecN,
    /// `velocity_limit_factor ×` the model's velocity limits: the largest `|dq_i|` accepted.
    velocity_bound: VecN,
    /// [`Model::all_joints_about_z`], read once here: the step's kinematics loop is compiled for
    /// that case.
    z_axes: bool,
    /// The compiled copy of the step that runs ([`CodePath::fastest`] unless set): always one
    /// the CPU supports, which is what makes the dispatch in `step_impl` sound.
    code_path: CodePath,
    /// The safety envelope (spec §8), resolved from the model and the parameters.
    envelope: EnvelopeLimits,
    /// The model's joint position limits, for [`Report::beyond_joint_limits`].
    lower_limits: VecN,
    /// See `lower_limits`.
    upper_limits: VecN,
    data: Data,
    params: Params,
    gains: Gains,
    variant: Variant,
    /// What this controller's states carry, and what [`Controller::restore`] requires.
    configuration: Configuration,
    /// Rate-limit `τ − g` (libfranka's convention) instead of `τ`.
    torque_rate_without_gravity: bool,
    state: ControllerState,
    report: Report,
}

impl Controller {
    /// A controller for `model` with `params`; errors name the invalid parameter.
    pub fn new(model: Model, params: Params, variant: Variant) -> Result<Self, Error> {
        Self::with_shared_model(Arc::new(model), params, variant)
    }

    /// [`Controller::new`] over a model shared with other controllers (no copy of it).
    pub fn with_shared_model(model: Arc<Model>, params: Params, variant: Variant) -> Result<Self, Error> {
        let gains = params.resolve()?;
        let data = Data::new(&model);
        let configuration = Configuration::of(&model, &params, variant);
        let state = ControllerState::unstarted(&params, configuration);
        let effort_limits = model.effort_limits();
        let velocity_bound = model.velocity_limits() * params.velocity_limit_factor;
        let (lower_limits, upper_limits) = (model.lower_limits(), model.upper_limits());
        let z_axes = model.all_joints_about_z();
        let envelope = EnvelopeLimits::new(
            &model,
            params.envelope,
            (params.tcp_speed_limit, params.tcp_angular_speed_limit),
            params.envelope_onset,
            params.position_band,
            params.tank_empty_damping,
        );
        Ok(Controller {
            model,
            envelope,
            effort_limits,
            velocity_bound,
            z_axes,
            code_path: CodePath::fastest(),
            lower_limits,
            upper_limits,
            data,
            params,
            gains,
            variant,
            configuration,
            torque_rate_without_gravity: false,
            state,
            report: Report::default(),
        })
    }

    /// The robot model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The shared handle of the robot model.
    pub fn shared_model(&self) -> &Arc<Model> {
        &self.model
    }

    /// Puts back a state and report taken from [`Controller::state`] and
    /// [`Controller::report`] of this controller (a batch's rollback; no checks needed).
    pub(crate) fn roll_back(&mut self, state: ControllerState, report: Report) {
        self.state = state;
        self.report = report;
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Which controller this is.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The compiled copy of the step that runs (see [`crate::cpu`]; bit-identical results on
    /// every path).
    pub fn code_path(&self) -> CodePath {
        self.code_path
    }

    /// Runs the steps on `code_path` from now on: e.g. [`CodePath::Portable`] to compare with
    /// the copy [`Controller::new`] chose. A path this CPU cannot run is `Error::Input` naming
    /// `code_path`, and the controller is unchanged.
    pub fn set_code_path(&mut self, code_path: CodePath) -> Result<(), Error> {
        if !code_path.is_supported() {
            return Err(Error::Input {
                argument: "code_path",
                index: None,
                kind: InputErrorKind::OutOfRange { bound: "must be a code path this CPU supports" },
            });
        }
        self.code_path = code_path;
        Ok(())
    }

    /// Applies the torque-rate limit (spec §4.9) to `τ − g(q)`, around `τ_prev − g(q_prev)`,
    /// instead of to `τ`: for a robot that adds gravity compensation itself and checks the rate
    /// of what it is sent (libfranka's torque command is `τ − g`). The books charge the clipping
    /// either way (`power_clipping`). Off by default.
    pub fn set_torque_rate_without_gravity(&mut self, on: bool) {
        self.torque_rate_without_gravity = on;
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
    /// Then the state must be of this controller's [`Configuration`] (variant, books, tank share,
    /// every parameter and the robot model): the error names the first that differs.
    pub fn restore(&mut self, state: &ControllerState) -> Result<(), Error> {
        state.check_against(&self.params, &self.configuration)?;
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
        let state = ControllerState::started_at(
            &self.model,
            &self.data,
            &self.gains,
            &self.params,
            &self.envelope,
            &q,
            self.configuration,
        );
        if !state.is_finite() {
            return Err(Error::Numerical { quantity: "initial state" });
        }
        self.state = state;
        self.report = Report::default();
        Ok(())
    }

    /// One control step from the measured `q`, `dq` (rad, rad/s), with the external wrench
    /// estimated by the momentum observer, a period `params.dt` after the previous step.
    /// Returns the report; the torque is `report.torque`.
    pub fn step(&mut self, q: &[f64], dq: &[f64]) -> Result<&Report, Error> {
        self.step_impl(q, dq, None, None)
    }

    /// One control step with a measured TCP wrench `[f; m]` (world axes, at the TCP), which
    /// replaces the observer's estimate as `F_e` (the observer still runs).
    pub fn step_with_wrench(&mut self, q: &[f64], dq: &[f64], wrench: &[f64]) -> Result<&Report, Error> {
        self.step_impl(q, dq, Some(wrench), None)
    }

    /// [`Controller::step`] `period` seconds after the previous step: the measured control
    /// period (libfranka and ros2_control hand one to every update). The momentum observer, the
    /// admittance model and the energy books integrate over `period` instead of `params.dt`, so
    /// a late cycle (the torque was held longer) is booked as it happened. The torque-rate limit
    /// stays per command, `τ_rate_max · params.dt` (the robot checks each command against the
    /// last one it received). The report's `time` is the sum of the periods after the run's
    /// first step (which is at time 0).
    ///
    /// A non-finite period, one ≤ 0 or one above [`MAX_PERIOD_RATIO`] `× params.dt` is
    /// `Error::Input` naming `period`, and the state is untouched. With `period == params.dt`
    /// this is bit for bit [`Controller::step`]. A period longer than `max(params.dt, 1/λ)` (`λ`
    /// the fastest rate of the observer, `K_O`, or of the admittance model, `Λ̄⁻¹μ̄`) is
    /// integrated by that update in equal substeps no longer than that, the step's inputs held:
    /// a single explicit update over it would overshoot (`period·λ > 1`) or diverge (`≥ 2`).
    pub fn step_with_period(&mut self, q: &[f64], dq: &[f64], period: f64) -> Result<&Report, Error> {
        self.step_impl(q, dq, None, Some(period))
    }

    /// [`Controller::step_with_wrench`] `period` seconds after the previous step (see
    /// [`Controller::step_with_period`]).
    pub fn step_with_wrench_and_period(
        &mut self,
        q: &[f64],
        dq: &[f64],
        wrench: &[f64],
        period: f64,
    ) -> Result<&Report, Error> {
        self.step_impl(q, dq, Some(wrench), Some(period))
    }

    /// Every step method's one entry: runs [`Controller::step_body`] compiled for
    /// `self.code_path`. Never inlined: bench/callgrind.sh counts the step as this symbol.
    #[inline(never)]
    fn step_impl(&mut self, q: &[f64], dq: &[f64], wrench: Option<&[f64]>, dt: Option<f64>) -> Result<&Report, Error> {
        #[cfg(target_arch = "x86_64")]
        if self.code_path == CodePath::X86_64V3 {
            // SAFETY: `code_path` is X86_64V3 only if the CPU supports it (`new`, `set_code_path`).
            return unsafe { self.step_x86_64_v3(q, dq, wrench, dt) };
        }
        self.step_body(q, dq, wrench, dt)
    }

    cpu::compiled_for_x86_64_v3! {
        /// [`Controller::step_body`] compiled for x86-64-v3.
        unsafe fn step_x86_64_v3(
            &mut self,
            q: &[f64],
            dq: &[f64],
            wrench: Option<&[f64]>,
            dt: Option<f64>,
        ) -> Result<&Report, Error> {
            self.step_body(q, dq, wrench, dt)
        }
    }

    /// One step of spec §4, as a sequence of calls (one per spec step, each in the file of its
    /// part: docs/architecture.md has the diagram and the table of equations). Always inlined,
    /// into each code path's copy.
    #[inline(always)]
    fn step_body(&mut self, q: &[f64], dq: &[f64], wrench: Option<&[f64]>, dt: Option<f64>) -> Result<&Report, Error> {
        let (q, dq, measured_wrench) = step_inputs(q, dq, wrench)?;
        self.check_velocity(&dq)?;
        let (gains, params, variant) = (&self.gains, &self.params, self.variant);
        let dt = dt.map_or(Ok(params.dt), |period| check_period(period, params.dt))?; // the measured period

        // 1. Model terms; the sampled books' e_{k−1} (spec §5b).
        dynamics::compute_step_terms(&self.model, &mut self.data, &q, &dq, self.z_axes);
        let data = &self.data;
        let Some(mass_cholesky) = crate::model::cholesky(data.mass_matrix) else {
            return Err(Error::Numerical { quantity: "mass_matrix" });
        };
        let start =
            || ControllerState::started_at(&self.model, data, gains, params, &self.envelope, &q, self.configuration);
        let mut state = if self.state.started { self.state } else { start() };
        let sampled = params.books == BookKeeping::Sampled;
        let (potential, delivered) = state.delivered(&self.model, data, &q, sampled);

        // 2. Momentum observer (eq. 25), null space (eq. 3–6), the external wrench.
        // (Three calls here rather than one returning a tuple: the null space is not copied out.)
        let external_torque = state.observe(data, gains, &dq, dt);
        let nullspace = state.null_space(data, &mass_cholesky, params.manipulability_min);
        // F_e = Λx J M⁻¹ τ̂_h: the dynamically consistent map, exact when τ_h = Jᵀ F.
        // (A match, not `unwrap_or_else`: LLVM keeps that closure out of line, in baseline code.)
        let external_wrench = match measured_wrench {
            Some(wrench) => wrench,
            None => nullspace.task_wrench(&external_torque),
        };

        // 3. Tank valve (eq. 16; the sampled books judge `E_t(k−1) − e_{k−1}`); 4. admittance model
        // (eq. 8); 5. task errors.
        let tank_before = if sampled { state.books.tank_energy - delivered } else { state.books.tank_energy };
        let sigma = books::tank_valve(tank_before);
        let valved_wrench = external_wrench * sigma;
        let saturation = state.integrate_admittance(gains, &valved_wrench, dt, &self.envelope);
        let errors = state.admittance.task_errors(data, &dq);

        // 6. Null-space gain (eq. 19–21).
        let gain = NullspaceGain::compute(variant, gains, &q, &dq, state.books.budget, state.beta, params.beta_max);
        state.beta = gain.update.beta;
        state.books.budget = gain.update.budget;

        // 7. Forces (eq. 9, 10); 8. torque (eq. 7); 9. limits.
        // (And the safety envelope's torque, spec §8, held for the nominal period.)
        let forces = Forces::compute(gains, &errors, &gain, sigma, valved_wrench);
        let envelope = self.envelope_torque(&mass_cholesky, &nullspace, &q, &dq, &errors.tcp_twist, sigma);
        let active = self.envelope.active.then_some(&envelope.total);
        let torques = Torques::assemble(data, &nullspace, &forces, sigma, &dq, &errors.tcp_twist, sampled, active);
        let mut torque = torques.unclipped;
        let rate_reference = self.rate_reference(&state, data);
        let clipped =
            limits::clip_torque(&mut torque, &rate_reference, params.torque_rate_max * params.dt, &self.effort_limits);

        // 10. Energy books (§5, or §5b sampled) and the storages.
        let mut powers = Powers::compute(gains, &dq, &state.admittance.twist, &errors, &forces, &gain, &torques, &torque);
        if self.envelope.active {
            self.book_envelope(&mut powers, &state, &envelope, saturation, &dq, dt);
        }
        let alpha =
            variant.tank_share(params.tank_share, &gain, &powers, tank_before, params.tank_max, params.beta_max, dt);
        let admittance_energy = state.admittance.kinetic_energy(&gains.virtual_mass);
        let mut storages = Storages::held(variant, admittance_energy, &errors, &forces, &gain, envelope.band_potential);
        let tank_and_budget = state.ledger.controller_energy - delivered - storages.outside_books(); // sampled only
        let rules = state.books.keep(params.books, variant, &powers, alpha, params.tank_max, dt, tank_and_budget);
        storages.close(variant, &state.books);
        state.end_step(&torque, data, &q, potential, storages.controller_energy, sampled, dt - params.dt);
        state.band_potential = envelope.band_potential;

        let report = Report::assemble(&StepParts {
            dt: params.dt,
            state: &state,
            data,
            dq: &dq,
            nullspace: &nullspace,
            external_wrench,
            wrench_measured: measured_wrench.is_some(),
            beyond_joint_limits: (0..DOF).any(|i| !(q[i] >= self.lower_limits[i] && q[i] <= self.upper_limits[i])),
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
            envelope: &envelope,
            saturated: saturation.is_some(),
        });
        self.commit(&mut state, &report)
    }

    /// The safety envelope's torque of this step (spec §8.2–8.4), held for `params.dt`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn envelope_torque(
        &self,
        mass_cholesky: &Cholesky<f64, nalgebra::Const<DOF>>,
        nullspace: &NullSpace,
        q: &VecN,
        dq: &VecN,
        tcp_twist: &Vec6,
        sigma: f64,
    ) -> EnvelopeTorque {
        if !self.envelope.active {
            return EnvelopeTorque::zero();
        }
        envelope::envelope_torque(
            &self.envelope,
            &self.data,
            mass_cholesky.l_dirty(),
            &nullspace.minv_jt,
            q,
            dq,
            tcp_twist,
            sigma,
            self.params.dt,
        )
    }

    /// The envelope's powers (spec §8.5): `dqᵀτ_env`, the speed saturation's `D_sat` (the work of
    /// the force the admittance model actually integrated, part of `D_adm`) and `ΔV_band`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn book_envelope(
        &self,
        powers: &mut Powers,
        state: &ControllerState,
        envelope: &EnvelopeTorque,
        saturation: Option<f64>,
        dq: &VecN,
        dt: f64,
    ) {
        powers.envelope = dq.dot(&envelope.total);
        // The saturation's work over the period (its substeps', [`ControllerState::integrate_admittance`]).
        if let Some(work) = saturation {
            powers.saturation = work / dt;
            powers.admittance_dissipation += powers.saturation;
        }
        powers.band_change = envelope.band_potential - state.band_potential;
    }

    /// The velocity policy ([`Params::velocity_limit_factor`]): a sample far above what the
    /// joint can do is a glitch, not a motion; refused before anything changes.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn check_velocity(&self, dq: &VecN) -> Result<(), Error> {
        // Above the bound, or not comparable with it (NaN), is refused.
        match (0..DOF).find(|&i| {
            !matches!(dq[i].abs().partial_cmp(&self.velocity_bound[i]), Some(Ordering::Less | Ordering::Equal))
        }) {
            Some(i) => Err(Error::Input {
                argument: "dq",
                index: Some(i),
                kind: InputErrorKind::AboveLimit {
                    value: dq[i],
                    limit: self.velocity_bound[i],
                    bound: "velocity_limit_factor × the URDF velocity limit, rad/s",
                },
            }),
            None => Ok(()),
        }
    }

    /// The torque the rate limit is measured from: `τ_prev`, or with the rate limit on `τ − g`
    /// ([`Controller::set_torque_rate_without_gravity`]) `τ_prev − g_prev + g`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn rate_reference(&self, state: &ControllerState, data: &Data) -> VecN {
        if self.torque_rate_without_gravity {
            state.previous_torque - state.previous_gravity + data.gravity_torque
        } else {
            state.previous_torque
        }
    }

    /// Commits a step's new state and report, only if fully finite (spec §7: never a NaN
    /// torque, state untouched on error).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn commit(&mut self, state: &mut ControllerState, report: &Report) -> Result<&Report, Error> {
        // Wrapping: a restored state may carry any index, and the step must not panic (overflow
        // checks in debug builds).
        state.step_index = state.step_index.wrapping_add(1);
        if !report.torque.iter().all(|v| v.is_finite()) {
            return Err(Error::Numerical { quantity: "torque" });
        }
        if !state.is_finite() || !report.is_finite() {
            return Err(Error::Numerical { quantity: "controller state" });
        }
        self.state = *state;
        self.report = *report;
        Ok(&self.report)
    }
}

/// How far from orthonormal a restored `R_d` (and from unit length a restored `Z`) may be: the
/// step's own updates drift by rounding only (~1e-16 per step).
const ROTATION_TOLERANCE: f64 = 1e-6;

/// The largest accepted measured period, in units of `params.dt`
/// ([`Controller::step_with_period`]): a longer gap is a stalled loop, not a late cycle, and
/// integrating the observer or the admittance model over it would be meaningless.
pub const MAX_PERIOD_RATIO: f64 = 100.0;

/// The measured period, if it is finite, positive and at most [`MAX_PERIOD_RATIO`] `× dt`; else
/// the `Error::Input` naming `period`.
pub(crate) fn check_period(period: f64, dt: f64) -> Result<f64, Error> {
    if !period.is_finite() {
        return Err(Error::Input { argument: "period", index: None, kind: InputErrorKind::NonFinite });
    }
    if !(period > 0.0 && period <= MAX_PERIOD_RATIO * dt) {
        let bound = "must be > 0 and at most 100 × params.dt";
        return Err(Error::Input { argument: "period", index: None, kind: InputErrorKind::OutOfRange { bound } });
    }
    Ok(period)
}

/// The most substeps a period is integrated in ([`substeps`]): a bound only, since a period is at
/// most [`MAX_PERIOD_RATIO`] `× dt` and a substep may always be `dt` long.
const MAX_SUBSTEPS: f64 = 2.0 * MAX_PERIOD_RATIO;

/// `(n, period / n)`: the fewest equal substeps, none longer than `longest`, that a measured
/// `period` is integrated in (spec §5b). An explicit update `x ← x − h K x` overshoots for
/// `h λ > 1` and diverges for `h λ ≥ 2`; a late cycle (or a period jittering up to 100 × dt)
/// must not make the observer or the admittance model diverge where the nominal `dt` does not.
/// `(1, period)` for `period ≤ longest`: with `period == dt` bit for bit the plain step.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn substeps(period: f64, longest: f64) -> (u32, f64) {
    if period <= longest {
        return (1, period);
    }
    // `period ≤ 100 dt` and `longest ≥ dt` (checked by `check_period` and `Params::resolve`).
    let count = (period / longest).ceil().clamp(1.0, MAX_SUBSTEPS);
    (count as u32, period / count)
}

/// The step's inputs, checked (length, finite; errors name the argument): `q`, `dq` and the
/// measured wrench, if any.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn step_inputs(q: &[f64], dq: &[f64], wrench: Option<&[f64]>) -> Result<(VecN, VecN, Option<Vec6>), Error> {
    check_input("q", q, DOF)?;
    check_input("dq", dq, DOF)?;
    let wrench = wrench.map(|w| check_input("wrench", w, 6).map(|()| Vec6::from_column_slice(w))).transpose()?;
    Ok((VecN::from_column_slice(q), VecN::from_column_slice(dq), wrench))
}

impl ControllerState {
    /// A state whose next step starts a run.
    fn unstarted(params: &Params, configuration: Configuration) -> Self {
        ControllerState {
            started: false,
            observer_started: false,
            step_index: 0,
            admittance: Admittance::at_rest(Vector3::zeros(), Matrix3::identity()),
            books: Books { tank_energy: params.tank_initial, budget: 0.0 },
            beta: 1.0,
            observer: MomentumObserver::default(),
            previous_torque: VecN::zeros(),
            previous_gravity: VecN::zeros(),
            last_z: RowN::zeros(),
            period_excess: 0.0,
            ledger: Ledger::start(&VecN::zeros(), 0.0, params.tank_initial),
            band_potential: 0.0,
            configuration,
        }
    }

    /// The initial state of spec §3 at `q`, from `data` filled at `q`.
    fn started_at(
        model: &Model,
        data: &Data,
        gains: &Gains,
        params: &Params,
        envelope: &EnvelopeLimits,
        q: &VecN,
        configuration: Configuration,
    ) -> Self {
        let (_, w1) = books::joint_error_energy(gains, q);
        let band_potential = envelope::band_potential(envelope, q);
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
            previous_torque: data.gravity_torque,
            previous_gravity: data.gravity_torque,
            last_z: if norm > crate::nullspace::MANIPULABILITY_FLOOR { z / norm } else { RowN::zeros() },
            period_excess: 0.0,
            // H_c before the first step: E_t,init + V_n + V_band, V_n = w2 = w1 (bypass) or
            // ½q̄ᵀK_np q̄ = w1 (constant gain, β = 1); T_adm = V_pi = 0.
            ledger: Ledger::start(
                q,
                dynamics::gravitational_potential(model, data),
                params.tank_initial + w1 + band_potential,
            ),
            band_potential,
            configuration,
        }
    }

    /// The sampled books' `(U(q), e_{k−1})` (spec §5b): the potential at `q` and the energy
    /// `τ_{k−1}` delivered while it was held from the last step to this one (none before a
    /// run's first step); `(0, 0)` with the paper's books.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn delivered(&self, model: &Model, data: &Data, q: &VecN, sampled: bool) -> (f64, f64) {
        if !sampled {
            return (0.0, 0.0);
        }
        let potential = dynamics::gravitational_potential(model, data);
        let first = !self.observer_started;
        (potential, if first { 0.0 } else { self.ledger.delivered(&self.previous_torque, q, potential) })
    }

    /// Step 2's null space (eq. 3–6), the last good `Z` kept (and updated when the pose is not
    /// singular). With the observer's `τ̂_h` ([`ControllerState::observe`]) it gives
    /// `F_e = Λx J M⁻¹ τ̂_h` (the dynamically consistent map, exact when `τ_h = Jᵀ F`), unless a
    /// measured wrench replaces it.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn null_space(
        &mut self,
        data: &Data,
        mass_cholesky: &Cholesky<f64, nalgebra::Const<DOF>>,
        manipulability_min: f64,
    ) -> NullSpace {
        let nullspace = NullSpace::compute(data, mass_cholesky, &self.last_z, manipulability_min);
        if !nullspace.singular {
            self.last_z = nullspace.z;
        }
        nullspace
    }

    /// Step 2's momentum observer (eq. 25): `τ̂_h = r`; the observer starts at a run's first
    /// step, from that step's `dq`. A period `dt` longer than `gains.observer_substep_max` is
    /// integrated in equal substeps ([`substeps`]), the step's inputs held.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn observe(&mut self, data: &Data, gains: &Gains, dq: &VecN, dt: f64) -> VecN {
        if self.observer_started {
            let (count, substep) = substeps(dt, gains.observer_substep_max);
            for _ in 0..count {
                self.observer.update(
                    &gains.observer_gain,
                    &data.mass_matrix,
                    &data.coriolis,
                    &data.gravity_torque,
                    dq,
                    &self.previous_torque,
                    substep,
                );
            }
            self.observer.residual
        } else {
            self.observer = MomentumObserver::start(&data.mass_matrix, dq);
            self.observer_started = true;
            self.observer.residual
        }
    }

    /// Step 4's admittance model (eq. 8) over the period `dt`, in equal substeps ([`substeps`])
    /// where it is longer than `gains.admittance_substep_max`, the force held. Returns the work
    /// of the envelope's speed saturation over the period, `Σ v_dᵀΛ̄(v_d,before − v_d)` over the
    /// substeps that saturated (J), if any did.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn integrate_admittance(&mut self, gains: &Gains, force: &Vec6, dt: f64, envelope: &EnvelopeLimits) -> Option<f64> {
        let (count, substep) = substeps(dt, gains.admittance_substep_max);
        let (mass_inverse, damping) = (&gains.virtual_mass_inverse, &gains.virtual_damping);
        let mut saturation: Option<f64> = None;
        for _ in 0..count {
            if let Some(before) = self.admittance.update(mass_inverse, damping, force, substep, envelope) {
                let after = self.admittance.twist;
                let work = after.dot(&gains.virtual_mass.times(&(before - after)));
                saturation = Some(saturation.map_or(work, |sum| sum + work));
            }
        }
        saturation
    }

    /// What the next step needs of this one: `τ_prev`, `g_prev`, the sampled books' ledger
    /// (`q`, `U(q)`, `H_c`), and the measured period's excess over `dt` (from the second step on).
    #[allow(clippy::too_many_arguments)] // the state's fields the step leaves behind
    fn end_step(
        &mut self,
        torque: &VecN,
        data: &Data,
        q: &VecN,
        potential: f64,
        controller_energy: f64,
        sampled: bool,
        period_excess: f64,
    ) {
        self.previous_torque = *torque;
        self.previous_gravity = data.gravity_torque;
        if sampled {
            self.ledger = Ledger::start(q, potential, controller_energy);
        }
        if self.step_index > 0 {
            self.period_excess += period_excess;
        }
    }

    /// Checks a state to be restored against `params` and `configuration` (see
    /// [`Controller::restore`]).
    fn check_against(&self, params: &Params, configuration: &Configuration) -> Result<(), Error> {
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
        self.configuration.check_matches(configuration)
    }

    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    fn is_finite(&self) -> bool {
        // One `all_finite` per array (chained iterators stayed out of line, in baseline code).
        let a = &self.admittance;
        all_finite(a.position.as_slice())
            && all_finite(a.rotation.as_slice())
            && all_finite(a.twist.as_slice())
            && all_finite(&[self.books.tank_energy, self.books.budget, self.beta, self.period_excess, self.band_potential])
            && all_finite(self.observer.integral.as_slice())
            && all_finite(self.observer.residual.as_slice())
            && all_finite(self.previous_torque.as_slice())
            && all_finite(self.previous_gravity.as_slice())
            && all_finite(self.last_z.as_slice())
            && self.ledger.is_finite()
    }
}
