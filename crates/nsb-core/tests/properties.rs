//! Property tests (proptest) of the controller's invariants, spec §4, §5, §7, plant-free: the
//! joint trajectory is prescribed (`q_{k+1} = q_k + dt·dq_k`), the human wrench is measured
//! (`step_with_wrench`) or, in a quarter of the cases, estimated by the observer (`step`).
//! Both variants run on the same inputs in every case.
//!
//! | property | test |
//! |---|---|
//! | passivity `H_c(k) + Σ P_out dt ≤ H_c(0) + tol(k)`, equality (± tol) until an energy-removing rule fires | `invariants_hold_along_any_input_sequence` |
//! | `H_c ≥ −(one step's draw) − tol`, `σ = 0 ⇒ P_a = P_n = P_e = 0`, `E_t ≤ E_t,max`, `w2 ≥ 0`, `β ∈ [0, β_max]`, `α ∈ [0, 1]`, torques finite, within effort and rate limits | same |
//! | determinism, `state()`/`restore()` replay bit-identical | `replay_is_bit_identical` |
//!
//! Case count: 64 per property by default (the whole file takes a few seconds in release);
//! `PROPTEST_CASES=2000 cargo test --release -p nullspace-bypass --test properties` is the long profile.

mod common;

use std::sync::OnceLock;

use common::books_oracle::{
    formed_deltas, implicit_share_by_bisection, implicit_share_tolerance, EdgeRules, SpecPowers,
};
use common::{panda, Rng};
use nalgebra::SMatrix;
use nsb_core::books::{self, Books, TankShare, Variant};
use nsb_core::dynamics::compute_all_terms;
use nsb_core::model::{Data, Model, Vec6, VecN, DOF};
use nsb_core::params::{Gain, Params};
use nsb_core::{Controller, Report};
use proptest::prelude::*;
use proptest::test_runner::Config as ProptestConfig;

fn model() -> &'static Model {
    static MODEL: OnceLock<Model> = OnceLock::new();
    MODEL.get_or_init(panda)
}

/// 64 cases unless `PROPTEST_CASES` says otherwise (proptest's default config reads it).
fn config() -> ProptestConfig {
    let mut config = ProptestConfig::default();
    if std::env::var_os("PROPTEST_CASES").is_none() {
        config.cases = 64;
    }
    // Failures are reported with the shrunk input; found bugs become plain regression tests
    // below rather than files in the tree.
    config.failure_persistence = None;
    config
}

// ---------------------------------------------------------------------------------------------
// Strategies
// ---------------------------------------------------------------------------------------------

/// Log-uniform over the decades `[10^lo, 10^hi]`.
fn decades(lo: f64, hi: f64) -> impl Strategy<Value = f64> + Clone {
    (lo..=hi).prop_map(|e: f64| 10f64.powf(e))
}

fn diagonal(n: usize) -> impl Strategy<Value = Gain> {
    prop_oneof![
        decades(-1.0, 2.0).prop_map(Gain::Scalar),
        proptest::collection::vec(decades(-1.0, 2.0), n).prop_map(Gain::Diagonal),
    ]
}

/// `K_a,i` with an isotropic rotational block: the books are exact (to first order in dt) only
/// for that shape (see `Params::task_position_gain`), and the tolerance below is O(dt).
fn task_stiffness() -> impl Strategy<Value = Gain> {
    (proptest::collection::vec(decades(-1.0, 2.0), 3), decades(-1.0, 2.0))
        .prop_map(|(linear, angular)| Gain::Diagonal(vec![linear[0], linear[1], linear[2], angular, angular, angular]))
}

fn params() -> impl Strategy<Value = Params> {
    (
        (diagonal(6), diagonal(6), diagonal(DOF), diagonal(6), task_stiffness(), diagonal(DOF), diagonal(DOF)),
        // E_t,max from 0.01 J to 100 J, E_t,init a fraction (down to 1e-3) of it.
        (decades(-2.0, 2.0), decades(-3.0, 0.0)),
        (0.5f64..=10.0, decades(-3.60206, -2.39794), prop_oneof![3 => Just(1000.0), 1 => decades(2.0, 4.0)]),
        prop_oneof![Just(TankShare::Paper), Just(TankShare::Implicit)],
    )
        .prop_map(
            |(
                (mass, damping, observer, kap, kai, knp, knd),
                (tank_max, fraction),
                (beta_max, dt, rate),
                tank_share,
            )| {
                Params {
                    virtual_mass: mass,
                    virtual_damping: damping,
                    observer_gain: observer,
                    task_velocity_gain: kap,
                    task_position_gain: kai,
                    nullspace_stiffness: knp,
                    nullspace_damping: knd,
                    tank_max,
                    tank_initial: (tank_max * fraction).min(tank_max),
                    beta_max,
                    dt, // 0.25 ms … 4 ms
                    torque_rate_max: rate,
                    tank_share,
                    // The paper's books: these invariants are theirs (tests/sampled.rs has the
                    // sampled ones). The safety envelope stays on, as by default.
                    books: nsb_core::books::BookKeeping::Paper,
                    ..Params::default()
                }
            },
        )
        // The few draws whose admittance model or observer is unstable at this dt (an
        // eigenvalue of dt Λ̄⁻¹μ̄ or dt K_O ≥ 2, refused by `Params::resolve` since issue 12).
        .prop_filter("discretely stable parameters", |p| p.resolve().is_ok())
}

/// Where a run starts: strictly inside the joint limits.
#[derive(Debug, Clone)]
enum Start {
    /// Uniform inside the limits, 5 % margin (seeded).
    Random(u64),
    /// Exactly at `q_d`, where `w1 = 0`.
    AtRest,
    /// The configuration of the other tests.
    Home,
}

fn start() -> impl Strategy<Value = Start> {
    prop_oneof![6 => any::<u64>().prop_map(Start::Random), 1 => Just(Start::AtRest), 1 => Just(Start::Home)]
}

/// How the joints move: `dq_k`; `q_{k+1} = q_k + dt·dq_k`.
#[derive(Debug, Clone)]
enum Motion {
    Still,
    /// `dq_i = a_i ω_i cos(ω_i t + φ_i)`.
    Smooth {
        amplitude: f64,
        seed: u64,
    },
    /// A new random `dq` every `hold` steps (jerky).
    Jerky {
        amplitude: f64,
        hold: usize,
        seed: u64,
    },
}

fn motion() -> impl Strategy<Value = Motion> {
    prop_oneof![
        1 => Just(Motion::Still),
        3 => (0.0f64..1.5, any::<u64>()).prop_map(|(amplitude, seed)| Motion::Smooth { amplitude, seed }),
        3 => (0.0f64..1.5, 1usize..20, any::<u64>()).prop_map(|(amplitude, hold, seed)| Motion::Jerky { amplitude, hold, seed }),
    ]
}

/// The human wrench `F_e`.
#[derive(Debug, Clone)]
enum Push {
    /// None measured: the momentum observer estimates it (`step`).
    Observed,
    /// Sines of amplitude `amplitude` N (N·m on the torques, scaled by 0.1).
    Smooth { amplitude: f64, seed: u64 },
    /// Piecewise constant, a new random level every `hold` steps.
    Steps { amplitude: f64, hold: usize, seed: u64 },
    /// Zero but for single-step impulses with probability `rate`.
    Impulses { amplitude: f64, rate: f64, seed: u64 },
    /// Alternating sign every `period` steps.
    Flips { amplitude: f64, period: usize, seed: u64 },
    /// Adversarial: along the sign of the current `v_d`, pumping energy into the admittance.
    Pump { amplitude: f64, seed: u64 },
}

fn push() -> impl Strategy<Value = Push> {
    let amplitude = decades(-2.0, 2.5);
    prop_oneof![
        2 => Just(Push::Observed),
        2 => (amplitude.clone(), any::<u64>()).prop_map(|(amplitude, seed)| Push::Smooth { amplitude, seed }),
        2 => (amplitude.clone(), 1usize..200, any::<u64>()).prop_map(|(amplitude, hold, seed)| Push::Steps { amplitude, hold, seed }),
        1 => (decades(0.0, 3.0), 0.0f64..0.2, any::<u64>()).prop_map(|(amplitude, rate, seed)| Push::Impulses { amplitude, rate, seed }),
        1 => (amplitude.clone(), 1usize..5, any::<u64>()).prop_map(|(amplitude, period, seed)| Push::Flips { amplitude, period, seed }),
        1 => (amplitude, any::<u64>()).prop_map(|(amplitude, seed)| Push::Pump { amplitude, seed }),
    ]
}

#[derive(Debug, Clone)]
struct Case {
    params: Params,
    start: Start,
    motion: Motion,
    push: Push,
    steps: usize,
}

fn case() -> impl Strategy<Value = Case> {
    (params(), start(), motion(), push(), 2usize..400).prop_map(|(params, start, motion, push, steps)| Case {
        params,
        start,
        motion,
        push,
        steps,
    })
}

// ---------------------------------------------------------------------------------------------
// Input generation (deterministic given the case)
// ---------------------------------------------------------------------------------------------

fn unit_vector6(rng: &mut Rng) -> Vec6 {
    Vec6::from_fn(|_, _| rng.range(-1.0, 1.0))
}

struct Inputs<'a> {
    case: &'a Case,
    q: VecN,
    dq_level: VecN,
    wrench_level: Vec6,
    motion_coefficients: [[f64; 3]; DOF],
    wrench_coefficients: [[f64; 2]; 6],
    rng: Rng,
}

impl<'a> Inputs<'a> {
    fn new(case: &'a Case) -> Self {
        let model = model();
        let q = match case.start {
            Start::Random(seed) => Rng(seed).configuration(model),
            Start::AtRest => VecN::from_column_slice(&case.params.q_desired),
            Start::Home => VecN::from_column_slice(&[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
        };
        let seed = match case.motion {
            Motion::Smooth { seed, .. } | Motion::Jerky { seed, .. } => seed,
            Motion::Still => 0,
        };
        let mut motion_rng = Rng(seed);
        let motion_coefficients = std::array::from_fn(|_| {
            [motion_rng.range(0.2, 1.0), motion_rng.range(0.5, 30.0), motion_rng.range(0.0, 6.3)]
        });
        let push_seed = match case.push {
            Push::Observed => 1,
            Push::Smooth { seed, .. }
            | Push::Steps { seed, .. }
            | Push::Impulses { seed, .. }
            | Push::Flips { seed, .. }
            | Push::Pump { seed, .. } => seed,
        };
        let mut wrench_rng = Rng(push_seed);
        let wrench_coefficients = std::array::from_fn(|_| [wrench_rng.range(0.1, 20.0), wrench_rng.range(0.0, 6.3)]);
        Inputs {
            case,
            q,
            dq_level: VecN::zeros(),
            wrench_level: Vec6::zeros(),
            motion_coefficients,
            wrench_coefficients,
            rng: Rng(seed ^ push_seed.rotate_left(17)),
        }
    }

    /// `(q_k, dq_k, F_e,k)` for step `k`; `v_d` is the admittance twist of the last report
    /// (for the adversarial push).
    fn next(&mut self, k: usize, v_d: &Vec6) -> (VecN, VecN, Option<Vec6>) {
        let dt = self.case.params.dt;
        let t = k as f64 * dt;
        let dq = match self.case.motion {
            Motion::Still => VecN::zeros(),
            Motion::Smooth { amplitude, .. } => VecN::from_fn(|i, _| {
                let [a, omega, phase] = self.motion_coefficients[i];
                amplitude * a * (omega * t + phase).cos()
            }),
            Motion::Jerky { amplitude, hold, .. } => {
                if k % hold == 0 {
                    self.dq_level = self.rng.vector(amplitude);
                }
                self.dq_level
            }
        };
        let wrench_scale = Vec6::new(1.0, 1.0, 1.0, 0.1, 0.1, 0.1);
        let wrench = match self.case.push {
            Push::Observed => None,
            Push::Smooth { amplitude, .. } => Some(Vec6::from_fn(|i, _| {
                let [omega, phase] = self.wrench_coefficients[i];
                amplitude * wrench_scale[i] * (omega * t + phase).sin()
            })),
            Push::Steps { amplitude, hold, .. } => {
                if k % hold == 0 {
                    self.wrench_level = unit_vector6(&mut self.rng).component_mul(&wrench_scale) * amplitude;
                }
                Some(self.wrench_level)
            }
            Push::Impulses { amplitude, rate, .. } => Some(if self.rng.uniform() < rate {
                unit_vector6(&mut self.rng).component_mul(&wrench_scale) * amplitude
            } else {
                Vec6::zeros()
            }),
            Push::Flips { amplitude, period, .. } => {
                if k == 0 {
                    self.wrench_level = unit_vector6(&mut self.rng).component_mul(&wrench_scale) * amplitude;
                }
                let sign = if (k / period) % 2 == 0 { 1.0 } else { -1.0 };
                Some(self.wrench_level * sign)
            }
            Push::Pump { amplitude, .. } => Some(Vec6::from_fn(|i, _| {
                let s = if v_d[i] > 0.0 {
                    1.0
                } else if v_d[i] < 0.0 {
                    -1.0
                } else {
                    self.rng.range(-1.0, 1.0).signum()
                };
                s * amplitude * wrench_scale[i]
            })),
        };
        let q = self.q;
        self.q += dq * dt;
        (q, dq, wrench)
    }
}

/// The inputs of one run, in order (so that runs can be replayed exactly).
type Step = (VecN, VecN, Option<Vec6>);

fn step(controller: &mut Controller, input: &Step) -> Report {
    let (q, dq, wrench) = input;
    let result = match wrench {
        Some(w) => controller.step_with_wrench(q.as_slice(), dq.as_slice(), w.as_slice()),
        None => controller.step(q.as_slice(), dq.as_slice()),
    };
    *result.unwrap_or_else(|e| panic!("finite, moderate inputs must step: {e}"))
}

/// Runs `case` for `variant`, generating the (feedback-dependent) inputs as it goes.
fn run(case: &Case, variant: Variant) -> (Vec<Step>, Vec<Report>) {
    let mut controller = Controller::new(model().clone(), case.params.clone(), variant).expect("valid parameters");
    let mut inputs = Inputs::new(case);
    let (mut steps, mut reports) = (Vec::with_capacity(case.steps), Vec::with_capacity(case.steps));
    let mut v_d = Vec6::zeros();
    for k in 0..case.steps {
        let input = inputs.next(k, &v_d);
        let report = step(&mut controller, &input);
        v_d = report.desired_twist;
        steps.push(input);
        reports.push(report);
    }
    (steps, reports)
}

// ---------------------------------------------------------------------------------------------
// The invariants
// ---------------------------------------------------------------------------------------------

type Mat6 = SMatrix<f64, 6, 6>;

fn quad6(m: &Mat6, a: &Vec6, b: &Vec6) -> f64 {
    a.dot(&(m * b))
}

/// Checks every invariant of spec §4, §5, §7 along one run; returns a description of the first
/// violation.
fn check_invariants(case: &Case, variant: Variant, steps: &[Step], reports: &[Report]) -> Result<(), String> {
    let model = model();
    let params = &case.params;
    let gains = params.resolve().unwrap();
    let dt = params.dt;
    let effort = model.effort_limits();
    let max_step = params.torque_rate_max * dt;

    // τ_prev of the first step is g(q_0) (spec §3).
    let mut data = Data::new(model);
    compute_all_terms(model, &mut data, &steps[0].0, &VecN::zeros());
    let mut previous_torque = data.gravity_torque;

    let h0 = reports[0].controller_energy;
    let mut work = 0.0; // Σ_{j=1..k} P_out(j) dt
    let mut tolerance = 0.0; // Σ_{j=1..k} ε_j, see below
    let mut rounding_scale = 1.0 + h0.abs();
    let mut largest_draw = 0.0f64;
    let mut removed = false; // an energy-removing edge rule (tank full, β cap) has fired
    let mut ramp_draw = 0.0f64; // power the rate limit let out while σ = 0 (see below)

    for (k, (report, (_, dq, _))) in reports.iter().zip(steps).enumerate() {
        let at = |what: String| format!("{variant:?}, step {k}: {what}");

        // Torques: finite, within the effort limits (exactly: the effort clip is the last
        // operation), within the rate limit of the previous torque (1e-9 relative slack for the
        // rounding of τ_prev ± max_step).
        for i in 0..DOF {
            let tau = report.torque[i];
            if !tau.is_finite() || tau.abs() > effort[i] {
                return Err(at(format!("τ[{i}] = {tau} outside ±{}", effort[i])));
            }
            let change = (tau - previous_torque[i]).abs();
            if change > max_step * (1.0 + 1e-9) + 1e-9 * previous_torque[i].abs() {
                return Err(at(format!("τ[{i}] changed by {change} > {max_step}")));
            }
        }
        previous_torque = report.torque;

        // Coefficients.
        if !(0.0..=1.0).contains(&report.alpha) {
            return Err(at(format!("α = {}", report.alpha)));
        }
        match variant {
            Variant::Bypass if !(0.0..=params.beta_max).contains(&report.beta) => {
                return Err(at(format!("β = {} outside [0, {}]", report.beta, params.beta_max)));
            }
            // The baseline has β = 1 by definition (spec §4.6); β_max does not apply to it.
            Variant::ConstantGain if report.beta != 1.0 => return Err(at(format!("β = {}", report.beta))),
            _ => {}
        }
        // Books.
        if report.tank_energy > params.tank_max {
            return Err(at(format!("E_t = {} > E_t,max = {}", report.tank_energy, params.tank_max)));
        }
        if report.budget.is_nan() || report.budget < 0.0 {
            return Err(at(format!("w2 = {}", report.budget)));
        }
        // σ = 0 ⇒ no task, null-space or external power.
        if report.tank_empty
            && (report.sigma != 0.0
                || report.power_task != 0.0
                || report.power_nullspace != 0.0
                || report.power_external != 0.0)
        {
            return Err(at(format!(
                "tank empty but σ = {}, P_a = {}, P_n = {}, P_e = {}",
                report.sigma, report.power_task, report.power_nullspace, report.power_external
            )));
        }

        // One step's draw on the tank: dt (P_a + P_n + P_e + P_clip).
        let draw =
            dt * (report.power_task + report.power_nullspace + report.power_external + report.power_clipping).max(0.0);
        largest_draw = largest_draw.max(draw);
        removed |= report.tank_full || report.beta_capped;
        rounding_scale += dt * (report.power_out.abs() + dq.norm() * report.torque.norm());
        rounding_scale = rounding_scale.max(report.controller_energy.abs());

        if k > 0 {
            let previous = &reports[k - 1];
            work += report.power_out * dt;

            // tol(k) = Σ ε_j, ε_j the magnitudes of the books' rectangle-rule residuals over step
            // j (admittance, task spring, the baseline's null-space spring), each O(dt²) on smooth
            // motion: derived once, in docs/testing.md ("The tolerance tol(k)"); the Python suite
            // (tests/test_properties.py::epsilons) uses the same derivation.
            let dv = report.desired_twist - previous.desired_twist;
            let mut epsilon = 0.5 * quad6(gains.virtual_mass.matrix(), &dv, &dv)
                + dt * quad6(gains.virtual_damping.matrix(), &dv, &report.desired_twist).abs();
            let dx = report.pose_error - previous.pose_error;
            epsilon += quad6(gains.task_position_gain.matrix(), &report.pose_error, &(dx - report.twist_error * dt))
                .abs()
                + 0.5 * quad6(gains.task_position_gain.matrix(), &dx, &dx);
            if variant == Variant::ConstantGain {
                let kn = gains.nullspace_stiffness.matrix();
                let dqbar = report.joint_error - previous.joint_error;
                epsilon += report.joint_error.dot(&(kn * (dqbar + dq * dt))).abs() + 0.5 * dqbar.dot(&(kn * dqbar));
            }
            tolerance += epsilon;

            // While σ = 0 the rate limit may still let the torque ramp down from its last value
            // to g + τμ; that power is charged to the tank (it is in P_out), but it is not "one
            // step's draw". Tracked separately, see the H_c lower bound below.
            if previous.tank_energy <= 0.0 {
                ramp_draw += dt * report.power_clipping.max(0.0);
            }
        }
        let rounding = 1e-9 * (rounding_scale + tolerance);
        let balance = report.controller_energy + work - h0;

        // 1. Passivity: edge rules only remove energy.
        if balance > tolerance + rounding {
            return Err(at(format!(
                "passivity: H_c(k) + ΣP_out dt − H_c(0) = {balance:e} > tol {tolerance:e} (+{rounding:e})"
            )));
        }
        // And the books are lossless until a rule that removes energy fires.
        if !removed && balance < -(tolerance + rounding) {
            return Err(at(format!(
                "books lost {:e} J with no edge rule removing energy (tol {tolerance:e})",
                -balance
            )));
        }
        // 2. H_c ≥ −(one step's draw).
        if report.controller_energy < -(largest_draw + ramp_draw + tolerance + rounding) {
            return Err(at(format!(
                "H_c = {} < −(one step's draw {largest_draw:e} + ramp-down {ramp_draw:e})",
                report.controller_energy
            )));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    /// Spec §5's passivity and §4/§5/§7's bounds, for both variants, along arbitrary inputs.
    #[test]
    fn invariants_hold_along_any_input_sequence(case in case()) {
        for variant in Variant::ALL {
            let (steps, reports) = run(&case, variant);
            if let Err(message) = check_invariants(&case, variant, &steps, &reports) {
                return Err(TestCaseError::fail(message));
            }
        }
    }

    /// The same inputs give bit-identical torques and reports; a state taken mid-run and
    /// restored into a fresh controller replays the rest bit-identically.
    #[test]
    fn replay_is_bit_identical(case in case(), split in 0.0f64..1.0) {
        for variant in Variant::ALL {
            let (steps, reports) = run(&case, variant);
            let fresh = || Controller::new(model().clone(), case.params.clone(), variant).unwrap();

            let mut again = fresh();
            for (k, input) in steps.iter().enumerate() {
                let report = step(&mut again, input);
                prop_assert!(bit_identical(&report, &reports[k]), "{variant:?}: rerun differs at step {k}");
            }

            let cut = ((steps.len() as f64 * split) as usize).min(steps.len() - 1);
            let mut first = fresh();
            for input in &steps[..cut] {
                step(&mut first, input);
            }
            let state = first.state();
            let mut second = fresh();
            second.restore(&state).unwrap();
            prop_assert_eq!(second.state(), state);
            for (k, input) in steps.iter().enumerate().skip(cut) {
                let report = step(&mut second, input);
                prop_assert!(bit_identical(&report, &reports[k]), "{variant:?}: replay from {cut} differs at step {k}");
            }
        }
    }

    /// The books alone (spec §5): for any powers and any starting books with E_t ≤ E_t,max,
    /// E_t stays ≤ E_t,max, w2 ≥ 0 after the update, a full tank never rises, and
    /// Δ(E_t + w2) equals the formed deltas minus what the tank-full rule refused.
    #[test]
    fn books_update_keeps_its_invariants(
        tank_max in decades(-2.0, 2.0),
        fill in -0.5f64..=1.0,
        budget in prop_oneof![Just(0.0), decades(-3.0, 2.0)],
        powers in proptest::collection::vec(-1e3f64..1e3, 9),
        beta in 0.0f64..10.0,
        dt in decades(-3.60206, -2.39794),
        constant_gain in any::<bool>(),
    ) {
        let variant = if constant_gain { Variant::ConstantGain } else { Variant::Bypass };
        let tank = fill * tank_max;
        let spec = SpecPowers::from_numbers(&powers);
        let alpha = match variant {
            Variant::Bypass => books::tank_share(beta, tank, tank_max),
            Variant::ConstantGain => 1.0,
        };
        prop_assert!((0.0..=1.0).contains(&alpha));
        let mut b = Books { tank_energy: tank, budget };
        let rules = b.update(variant, &spec.to_powers(), alpha, tank_max, dt);
        prop_assert!(b.tank_energy <= tank_max, "E_t = {} > {}", b.tank_energy, tank_max);
        prop_assert!(b.budget >= 0.0);
        if tank >= tank_max {
            prop_assert!(b.tank_energy <= tank, "a full tank rose: {} → {}", tank, b.tank_energy);
        }
        // A charge is refused only by a tank that ends the step full.
        if rules.tank_full {
            prop_assert!(b.tank_energy >= tank_max * (1.0 - 1e-12) || tank > tank_max, "refused with E_t = {}", b.tank_energy);
        }
        // Formed deltas and edge rules from the spec (tests/common/books_oracle.rs).
        let (d_tank, d_budget, formed_scale) = formed_deltas(variant, &spec, alpha, dt);
        let edge = EdgeRules::new(tank, tank_max, budget, d_tank, d_budget);
        let refused = edge.refused();
        let scale = 1e-12 * (1.0 + tank.abs() + budget.abs() + tank_max + d_tank.abs() + d_budget.abs() + formed_scale);
        // (The oracle forms the deltas in another order: at the boundary, within rounding.)
        prop_assert!(rules.tank_full == (refused > 0.0) || edge.excess.abs() <= scale, "tank_full {} vs excess {}", rules.tank_full, edge.excess);
        let change = (b.tank_energy + b.budget) - (tank + budget);
        let expected = d_tank + d_budget - refused;
        prop_assert!((change - expected).abs() <= scale, "Δ(E_t + w2) = {change}, expected {expected}");
    }

    /// Spec §5c: the implicit α is in [0, 1] and is the root of its defining equation, against
    /// a bisection written from the definition (tests/common/books_oracle.rs), to 1e-9 plus what
    /// the budget's rounding can move α by (`implicit_share_tolerance`).
    #[test]
    fn implicit_tank_share_solves_its_equation(
        tank_max in decades(-2.0, 2.0),
        fill in -0.5f64..=1.0,
        budget in prop_oneof![Just(0.0), decades(-6.0, 2.0)],
        w1 in prop_oneof![1 => Just(0.0), 6 => decades(-4.0, 2.0)],
        bypass in -1e3f64..1e3,
        dissipation in prop_oneof![1 => Just(0.0), 6 => decades(-3.0, 3.0)],
        beta in 0.0f64..10.0,
        beta_max in 0.5f64..10.0,
        dt in decades(-3.60206, -2.39794),
    ) {
        let tank = fill * tank_max;
        let beta = beta.min(beta_max);
        let alpha = books::implicit_tank_share(beta, w1, budget, bypass, dissipation, dt, tank, tank_max, beta_max);
        let oracle = implicit_share_by_bisection(beta, w1, budget, bypass, dissipation, dt, tank, tank_max, beta_max);
        prop_assert!((0.0..=1.0).contains(&alpha), "α = {alpha}");
        let tolerance = implicit_share_tolerance(oracle, w1, budget, bypass, dissipation, dt, tank, tank_max);
        prop_assert!((alpha - oracle).abs() <= tolerance, "α = {alpha}, bisection {oracle} (tolerance {tolerance:e})");
    }
}

fn bit_identical(a: &Report, b: &Report) -> bool {
    // Debug prints every f64 so that it parses back to the same bits (and tells −0 from 0).
    format!("{a:?}") == format!("{b:?}")
}

// ---------------------------------------------------------------------------------------------
// Regression tests for what the properties found
// ---------------------------------------------------------------------------------------------

/// Found by `invariants_hold_along_any_input_sequence`: a run that starts exactly at `q_d`
/// (`w1 = 0`, so β keeps its value) with `β_max < 1` reported the initial β = 1 > β_max.
#[test]
fn regression_beta_kept_at_w1_zero_is_capped() {
    let params = Params { beta_max: 0.5, ..Params::default() };
    let q_d = params.q_desired;
    let mut controller = Controller::new(model().clone(), params, Variant::Bypass).unwrap();
    for _ in 0..3 {
        let report = controller.step(&q_d, &[0.0; DOF]).unwrap();
        assert!(report.w1_zero);
        assert!((0.0..=0.5).contains(&report.beta), "β = {}", report.beta);
    }
    // The rule alone, for a kept β of any size.
    assert_eq!(books::adaptive_gain(0.0, 1.0, 7.0, 4.0).beta, 4.0);
    assert_eq!(books::adaptive_gain(0.0, 1.0, -1.0, 4.0).beta, 0.0);
}

/// Found by `books_update_keeps_its_invariants`: a charge cut to the room left,
/// `E_t + (E_t,max − E_t)`, rounded one ulp above `E_t,max`.
#[test]
fn regression_tank_charge_never_rounds_above_capacity() {
    let tank_max = 0.05583014487902651;
    let mut b = Books { tank_energy: -0.48555323085777863 * tank_max, budget: 0.0 };
    let powers = books::Powers { clipping: -149.86998339381134, ..books::Powers::default() };
    let rules = b.update(Variant::Bypass, &powers, 0.0, tank_max, 0.004000000079872417);
    assert!(rules.tank_full);
    assert!(b.tank_energy <= tank_max, "E_t = {:e} > {:e}", b.tank_energy, tank_max);
}

/// Found by `invariants_hold_along_any_input_sequence` (the `H_c ≥ −(one step's draw)` bound,
/// bypass, tank already negative, σ = 0, β flickering): a step whose charge `αD` exceeded the
/// room `E_t,max − E_t` while its budget deficit took the same amount back had the charge cut
/// to the room *before* the deficit was taken, so ~3.5 mJ per step vanished from a tank that
/// was never full (H_c sank to −6 mJ with no draw). Now the room is judged after the deficit.
#[test]
fn regression_charge_that_covers_a_deficit_is_not_refused() {
    let (tank_max, dt) = (0.0359, 1.1644e-3);
    let mut b = Books { tank_energy: -7.8e-3, budget: 6.9e-5 };
    // αD charges 47.2 mJ > room 43.7 mJ; −B takes 47.2 mJ from w2, i.e. ~47.1 mJ from the tank.
    let powers = books::Powers { pi_dissipation: 40.5, bypass: 40.51, ..books::Powers::default() };
    let (tank, budget) = (b.tank_energy, b.budget);
    let rules = b.update(Variant::Bypass, &powers, 1.0, tank_max, dt);
    assert!(rules.budget_empty);
    assert!(!rules.tank_full, "a tank at {:e} J was treated as full", b.tank_energy);
    let change = (b.tank_energy + b.budget) - (tank + budget);
    let formed = dt * (40.5 - 40.51);
    assert!((change - formed).abs() < 1e-15, "Δ(E_t + w2) = {change:e}, formed {formed:e}");
    // And a charge beyond the room that remains after the deficit is still refused.
    let mut b = Books { tank_energy: 0.03, budget: 0.0 };
    let powers = books::Powers { pi_dissipation: 40.5, bypass: 1.0, ..books::Powers::default() };
    let rules = b.update(Variant::Bypass, &powers, 1.0, tank_max, dt);
    assert!(rules.tank_full && rules.budget_empty);
    assert_eq!(b.tank_energy, tank_max);
}

/// Found by the `books` fuzz target: with a (valid) huge β_max and a subnormal w1, the cap
/// `w2 = β_max² w1` overflowed to inf (β_max² > f64::MAX), so the step failed as non-finite;
/// it is now `β_max (β_max w1)`, never above the w2 it caps.
#[test]
fn regression_beta_cap_does_not_overflow() {
    let (w1, budget, beta_max) = (5e-324, 0.49177526169621877, 1e200);
    let update = books::adaptive_gain(w1, budget, 1.0, beta_max);
    assert!(update.capped);
    assert_eq!(update.beta, beta_max);
    assert!(update.budget.is_finite() && update.budget <= budget, "w2 = {}", update.budget);
    // An ordinary cap is unchanged: 0.25 · 0.5.
    assert_eq!(books::adaptive_gain(0.5, 50.0, 1.0, 0.5).budget, 0.125);
}

/// Found while writing the `step` fuzz target (its restored states carry any `step_index`): a
/// restored `step_index = u64::MAX` made the next step panic on overflow in debug builds.
#[test]
fn regression_restored_step_index_does_not_overflow() {
    let mut controller = Controller::new(model().clone(), Params::default(), Variant::Bypass).unwrap();
    let q = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
    controller.step(&q, &[0.0; DOF]).unwrap();
    let mut state = controller.state();
    state.step_index = u64::MAX;
    controller.restore(&state).unwrap();
    let report = *controller.step(&q, &[0.0; DOF]).unwrap();
    assert_eq!(report.step_index, u64::MAX);
    assert_eq!(controller.state().step_index, 0);
}

/// Spec §5c's example: with the powers of bench/replay_compare.py's "wrench ×6" bypass run near
/// step 680 held fixed (`B` = 191.8 W, `D` = 242.6 W, `w1` = 1.366 J, `E_t` = 4.9 J of 20), the
/// budget's equilibrium `Δw2 = 0` is at `α* = 1 − B/D`, `β* = α* L / (1 − α*)` (eq. 15 solved
/// for β), where the paper's explicit share has the multiplier `1 − dt D α'(β) β'(w2) ≈ −2.5`:
/// its recursion leaves the equilibrium for a two-step cycle with β = 0 every other step. The
/// implicit share settles on it.
#[test]
fn implicit_tank_share_settles_where_the_paper_share_cycles() {
    let (w1, bypass, dissipation, dt, tank, tank_max, beta_max) = (1.366, 191.8, 242.6, 1e-3, 4.9, 20.0, 4.0);
    let level = tank / tank_max;
    let equilibrium_alpha = 1.0 - bypass / dissipation;
    let equilibrium_beta = equilibrium_alpha * level / (1.0 - equilibrium_alpha);
    for rule in [TankShare::Paper, TankShare::Implicit] {
        let (mut budget, mut beta) = (0.0142, 0.1); // β ≈ 0.1, where the replay's cycle began
        let mut betas = Vec::new();
        for _ in 0..300 {
            let update = books::adaptive_gain(w1, budget, beta, beta_max);
            beta = update.beta;
            betas.push(beta);
            let alpha = match rule {
                TankShare::Paper => books::tank_share(beta, tank, tank_max),
                TankShare::Implicit => books::implicit_tank_share(
                    beta,
                    w1,
                    update.budget,
                    bypass,
                    dissipation,
                    dt,
                    tank,
                    tank_max,
                    beta_max,
                ),
            };
            budget = (update.budget + dt * (-bypass + (1.0 - alpha) * dissipation)).max(0.0);
        }
        let tail = &betas[200..];
        match rule {
            TankShare::Paper => {
                let zeros = tail.iter().filter(|&&b| b == 0.0).count();
                assert!(zeros >= 45 && tail.windows(2).all(|w| (w[0] == 0.0) != (w[1] == 0.0)), "no cycle: {tail:?}");
            }
            TankShare::Implicit => {
                assert!(betas.iter().all(|&b| b > 0.0), "β reached 0: {betas:?}");
                for b in tail {
                    assert!((b - equilibrium_beta).abs() <= 1e-12, "β = {b}, equilibrium {equilibrium_beta}");
                }
                // Monotone: from above the equilibrium, never below it.
                assert!(
                    betas.windows(2).all(|w| w[1] <= w[0] + 1e-15 && w[1] >= equilibrium_beta - 1e-12),
                    "{betas:?}"
                );
            }
        }
    }
}

/// Found by fuzzing the batch (fuzz/regressions/batch-subnormal-z-norm): a run started at `q` =
/// 2.3e-159 rad on every joint (next to the stretched pose) normalised `z` (entries ~1e-160,
/// their squares subnormal) by an inexact `‖z‖`, so the state's `Z` was 1.0015 long and
/// `restore` refused the controller's own state. Such a pose is singular now
/// (`nullspace::MANIPULABILITY_FLOOR`), and the run starts with `Z = 0`, as at the stretched pose
/// itself.
#[test]
fn regression_state_next_to_the_stretched_pose_restores() {
    let q = [2.2761049764310223e-159; DOF];
    for variant in [Variant::ConstantGain, Variant::Bypass] {
        for params in [Params::default(), Params { manipulability_min: 0.0, ..Params::default() }] {
            let mut controller = Controller::new(model().clone(), params, variant).unwrap();
            controller.reset(&q).unwrap();
            let steps = 3;
            for k in 0..=steps {
                let state = controller.state();
                let length = state.last_z.norm();
                assert!(length == 0.0 || (length - 1.0).abs() <= 1e-12, "{variant:?} step {k}: ‖Z‖ = {length}");
                controller.restore(&state).unwrap();
                if k < steps {
                    let report = *controller.step(&q, &[0.0; DOF]).unwrap();
                    assert!(report.singular, "{variant:?} step {k}");
                }
            }
        }
    }
}

/// Found by fuzzing in CI (and kept as fuzz/regressions/books-implicit-underflowing-cubic): with
/// the budget near the subnormal range, every term of the cubic in β underflowed to 0 (~1e-456),
/// and Newton stopped at its start `√(c/w1)`, which ignores `aα`: α = 0.9906 for 0.6639. The
/// cubic is now solved in units of `√(c/w1)`.
#[test]
fn regression_implicit_tank_share_underflowing_cubic() {
    let (beta, w1, budget) = (6.641675841821067e3, 1.1481024965370953e-5, 8.479e-320);
    let (bypass, dissipation, dt) = (1.9719363546558664e-300, 5.8718786566116265e-300, 4.739769016550766e-5);
    let (tank, tank_max, beta_max) = (1.9178317838014322e-152, 5.018982184022761e-1, 2.0396581180195793e4);
    let alpha = books::implicit_tank_share(beta, w1, budget, bypass, dissipation, dt, tank, tank_max, beta_max);
    let oracle = implicit_share_by_bisection(beta, w1, budget, bypass, dissipation, dt, tank, tank_max, beta_max);
    assert!((alpha - oracle).abs() <= 1e-12, "α = {alpha}, bisection {oracle}");
    // Closed form, to second order in λ = L/√(c/w1) ≈ 0.0095: eliminating β = αL/(1 − α) from
    // `w1 β² = c − aα` gives `(1 − (a/c)α)(1 − α)² = λ²α²`, so α = α0 − λ²α0³/(1 − α0)² + O(λ⁴)
    // with α0 = c/a.
    let (c, a) = (budget + dt * (dissipation - bypass), dt * dissipation);
    let level = tank / tank_max;
    let lambda = level / (c / w1).sqrt();
    let alpha0 = c / a;
    let second_order = alpha0 - lambda * lambda * alpha0.powi(3) / ((1.0 - alpha0) * (1.0 - alpha0));
    assert!((alpha - second_order).abs() <= 1e-6, "α = {alpha}, second order {second_order}");
}

/// Found by fuzzing (fuzz/regressions/books-implicit-root-below-ulp): a tank level of 2.9e-144
/// puts the cubic's root at 9.2e-144, below the ulp of the Newton iterate 7.3e-20, whose step
/// then rounded to 0 (`cL` vanished beside `(a − c)β`) and the iteration stopped there: α = 0
/// instead of 0.7597. The step from the left now comes back onto the root.
#[test]
fn regression_implicit_tank_share_root_below_the_iterates_ulp() {
    let (beta, w1, budget, bypass, dissipation, dt) = (1.0, 1.0, 2.9043548937657485e-144, 1.0, 4.16227766016838, 1.0);
    let (tank, tank_max, beta_max) = (2.904355208843353e-144, 1.0, 1.0);
    let alpha = books::implicit_tank_share(beta, w1, budget, bypass, dissipation, dt, tank, tank_max, beta_max);
    // Closed form for this case: the cubic is β³ + Lβ² + (a − c)β − cL with a − c = 1 (to
    // rounding), so β* = cL/(a − c) + O(β*²) and α = β*/(β* + L) = c/(c + a − c) = c/a.
    let (c, a) = (budget + dt * (dissipation - bypass), dt * dissipation);
    assert!((alpha - c / a).abs() <= 1e-12, "α = {alpha}, closed form {}", c / a);
}
