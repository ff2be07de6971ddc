//! The measured control period (`step_with_period`), the gravitational potential `U(q)` and
//! the sampled energy books (spec §5, "Sampled books"). Oracles: a direct sum for `U` (the test's
//! own forward kinematics) and central differences against `g(q)`; the plain step's bit
//! patterns for the nominal period; and the delivered energy
//! `e_k = τ_kᵀ(q_{k+1} − q_k) − (U(q_{k+1}) − U(q_k))` computed here from the inputs, the
//! returned torques and that independent `U`, never from the controller's own books.

mod common;

use common::{panda, Rng};
use nsb_core::dynamics::{generalized_gravity, potential_energy};
use nsb_core::model::{Data, Model, VecN};
use nsb_core::{Controller, Error, InputErrorKind, Params, Variant};

const Q0: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

/// `U(q)` from the model's joint placements and axes alone (Rodrigues' formula, the URDF
/// bodies' centres of mass), independent of `dynamics`.
fn potential_by_hand(model: &Model, q: &VecN) -> f64 {
    use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
    let mut pose = Isometry3::<f64>::identity();
    let mut energy = 0.0;
    for (i, joint) in model.joints.iter().enumerate() {
        let rotation = Rotation3::from_axis_angle(&joint.axis, q[i]);
        pose = pose * joint.placement * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from(rotation));
        let com = pose.transform_point(&model.bodies[i].com.into());
        energy -= model.bodies[i].mass * model.gravity.dot(&com.coords);
    }
    energy
}

#[test]
fn potential_energy_matches_a_direct_sum_and_its_gradient_is_gravity() {
    let model = panda();
    let mut data = Data::new(&model);
    let mut rng = Rng(11);
    let h = 1e-6;
    for _ in 0..100 {
        let q = rng.configuration(&model);
        let u = potential_energy(&model, &mut data, &q);
        let direct = potential_by_hand(&model, &q);
        assert!((u - direct).abs() <= 1e-12 * (1.0 + direct.abs()), "U = {u}, direct sum {direct}");
        let g = *generalized_gravity(&model, &mut data, &q);
        for i in 0..7 {
            let mut qp = q;
            let mut qm = q;
            qp[i] += h;
            qm[i] -= h;
            let fd = (potential_energy(&model, &mut data, &qp) - potential_energy(&model, &mut data, &qm)) / (2.0 * h);
            assert!((fd - g[i]).abs() <= 1e-6 * (1.0 + g[i].abs()), "∂U/∂q[{i}] = {fd}, g = {}", g[i]);
        }
    }
}

fn controller(variant: Variant, params: Params) -> Controller {
    Controller::new(panda(), params, variant).unwrap()
}

/// The bit patterns of everything a step reports.
fn report_bits(c: &Controller) -> String {
    format!("{:?}", c.report())
}

#[test]
fn the_nominal_period_is_bit_for_bit_the_plain_step() {
    for variant in [Variant::Bypass, Variant::ConstantGain] {
        let params = Params::default();
        let dt = params.dt;
        let mut a = controller(variant, params.clone());
        let mut b = controller(variant, params);
        let mut rng = Rng(3);
        for k in 0..500 {
            let q: Vec<f64> = Q0.iter().map(|v| v + 0.05 * rng.range(-1.0, 1.0)).collect();
            let dq: Vec<f64> = (0..7).map(|_| rng.range(-0.5, 0.5)).collect();
            let w = [rng.range(-20.0, 20.0), 3.0, -2.0, 0.1, 0.2, -0.3];
            if k % 2 == 0 {
                a.step(&q, &dq).unwrap();
                b.step_with_period(&q, &dq, dt).unwrap();
            } else {
                a.step_with_wrench(&q, &dq, &w).unwrap();
                b.step_with_wrench_and_period(&q, &dq, &w, dt).unwrap();
            }
            assert_eq!(report_bits(&a), report_bits(&b), "{variant:?} step {k}");
            assert_eq!(a.state(), b.state());
            assert_eq!(a.report().time.to_bits(), (k as f64 * dt).to_bits());
        }
    }
}

#[test]
fn a_bad_period_is_an_input_error_and_leaves_the_state_unchanged() {
    for variant in [Variant::Bypass, Variant::ConstantGain] {
        let mut c = controller(variant, Params::default());
        c.step(&Q0, &[0.0; 7]).unwrap();
        c.step(&Q0, &[0.01; 7]).unwrap();
        let before = c.state();
        let report_before = *c.report();
        let dt = c.params().dt;
        for period in [0.0, -1e-3, -0.0, 100.0 * dt * (1.0 + 1e-12), 1.0, 1e300] {
            let err = c.step_with_period(&Q0, &[0.0; 7], period).unwrap_err();
            assert!(
                matches!(
                    err,
                    Error::Input { argument: "period", index: None, kind: InputErrorKind::OutOfRange { .. } }
                ),
                "period {period}: {err:?}"
            );
            assert!(err.to_string().contains("`period`"), "{err}");
            let err = c.step_with_wrench_and_period(&Q0, &[0.0; 7], &[0.0; 6], period).unwrap_err();
            assert!(matches!(err, Error::Input { argument: "period", .. }), "{err:?}");
        }
        for period in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let err = c.step_with_period(&Q0, &[0.0; 7], period).unwrap_err();
            assert_eq!(err, Error::Input { argument: "period", index: None, kind: InputErrorKind::NonFinite });
        }
        assert_eq!(c.state(), before, "{variant:?}: a rejected period changed the state");
        assert_eq!(*c.report(), report_before);
        // The largest accepted period is 100 × dt, and the report's time adds it up: step 2
        // comes 100 dt after step 1 (at dt).
        let r = c.step_with_period(&Q0, &[0.0; 7], 100.0 * dt).unwrap();
        assert!((r.time - 101.0 * dt).abs() <= 1e-15, "time {}", r.time);
    }
}

// ---------------------------------------------------------------------------------------------
// Sampled books: exact along any input sequence
// ---------------------------------------------------------------------------------------------

use nsb_core::books::BookKeeping;
use nsb_core::params::Gain;
use proptest::prelude::*;
use std::sync::OnceLock;

fn model() -> &'static Model {
    static MODEL: OnceLock<Model> = OnceLock::new();
    MODEL.get_or_init(panda)
}

/// One plant-free run: the gains of Table I scaled by `gain_factors` (0.3×–30×), a tank, the
/// free joint sequence and the wrench from `seed`.
#[derive(Debug, Clone)]
struct Case {
    variant: Variant,
    gain_factors: [f64; 7],
    tank_max: f64,
    tank_fraction: f64,
    beta_max: f64,
    /// Largest joint step per period, rad (q_{k+1} is drawn freely, not q_k + dt·dq_k).
    step: f64,
    /// Largest |dq|, rad/s (drawn independently of the steps).
    speed: f64,
    /// 0: the observer estimates; 1: 8 Hz sines up to `force` N; 2: one-step shoves of `force` N.
    wrench_kind: u8,
    force: f64,
    seed: u64,
    steps: usize,
}

fn params_of(case: &Case, books: BookKeeping) -> Params {
    let d = Params::default();
    let scaled = |gain: &Gain, f: f64| match gain {
        Gain::Scalar(k) => Gain::Scalar(k * f),
        _ => unreachable!("Table I gains are scalars"),
    };
    let f = &case.gain_factors;
    Params {
        virtual_mass: scaled(&d.virtual_mass, f[0]),
        virtual_damping: scaled(&d.virtual_damping, f[1]),
        observer_gain: scaled(&d.observer_gain, f[2]),
        task_velocity_gain: scaled(&d.task_velocity_gain, f[3]),
        task_position_gain: scaled(&d.task_position_gain, f[4]),
        nullspace_stiffness: scaled(&d.nullspace_stiffness, f[5]),
        nullspace_damping: scaled(&d.nullspace_damping, f[6]),
        tank_max: case.tank_max,
        tank_initial: case.tank_max * case.tank_fraction,
        beta_max: case.beta_max,
        books,
        ..d
    }
}

fn case() -> impl Strategy<Value = Case> {
    let factor = (0.3f64.log10()..30f64.log10()).prop_map(|e| 10f64.powf(e));
    (
        prop_oneof![Just(Variant::Bypass), Just(Variant::ConstantGain)],
        proptest::array::uniform7(factor),
        (0.05f64.log10()..40f64.log10()).prop_map(|e| 10f64.powf(e)),
        0.01f64..1.0,
        0.5f64..10.0,
        (0.0f64..0.02, 0.0f64..3.0),
        (0u8..3, 0.0f64..40.0),
        any::<u64>(),
        2usize..300,
    )
        .prop_map(
            |(
                variant,
                gain_factors,
                tank_max,
                tank_fraction,
                beta_max,
                (step, speed),
                (wrench_kind, force),
                seed,
                steps,
            )| {
                Case {
                    variant,
                    gain_factors,
                    tank_max,
                    tank_fraction,
                    beta_max,
                    step,
                    speed,
                    wrench_kind,
                    force,
                    seed,
                    steps,
                }
            },
        )
}

/// What a run recorded: per step `q_k`, the torque `τ_k`, `H_c(k)` and `σ_k`.
struct Run {
    q: Vec<VecN>,
    torque: Vec<VecN>,
    energy: Vec<f64>,
    sigma: Vec<f64>,
}

/// Runs `case` with `books`; periods jitter in 0.5–3 ms (params.dt = 1 ms).
fn run(case: &Case, books: BookKeeping) -> Run {
    let mut c = Controller::new(model().clone(), params_of(case, books), case.variant).unwrap();
    let mut rng = Rng(case.seed);
    let mut q = VecN::from_column_slice(&Q0);
    let mut out = Run { q: vec![], torque: vec![], energy: vec![], sigma: vec![] };
    let mut t = 0.0;
    for k in 0..case.steps {
        let period = rng.range(0.5e-3, 3e-3);
        if k > 0 {
            t += period;
            // A free jump: any direction, now and then ten times larger.
            let scale = if rng.uniform() < 0.05 { 10.0 } else { 1.0 };
            for i in 0..7 {
                q[i] += scale * case.step * rng.range(-1.0, 1.0);
            }
        }
        let dq: Vec<f64> = (0..7).map(|_| case.speed * rng.range(-1.0, 1.0)).collect();
        let wrench = match case.wrench_kind {
            1 => {
                let s = (2.0 * std::f64::consts::PI * 8.0 * t).sin();
                Some([case.force * s, -0.7 * case.force * s, 0.5 * case.force * s, 0.1 * s, -0.1 * s, 0.05 * s])
            }
            2 if rng.uniform() < 0.1 => Some([
                case.force * rng.range(-1.0, 1.0),
                case.force * rng.range(-1.0, 1.0),
                case.force * rng.range(-1.0, 1.0),
                0.0,
                0.0,
                0.0,
            ]),
            2 => Some([0.0; 6]),
            _ => None,
        };
        let report = match wrench {
            Some(w) => c.step_with_wrench_and_period(q.as_slice(), &dq, &w, period),
            None => c.step_with_period(q.as_slice(), &dq, period),
        }
        .expect("moderate finite inputs step");
        assert!(report.torque.iter().all(|v| v.is_finite()));
        out.q.push(q);
        out.torque.push(report.torque);
        out.energy.push(report.controller_energy);
        out.sigma.push(report.sigma);
    }
    out
}

/// `e_j = τ_jᵀ(q_{j+1} − q_j) − (U(q_{j+1}) − U(q_j))`, from the inputs, the torques and
/// [`potential_by_hand`].
fn delivered(r: &Run) -> Vec<f64> {
    let u: Vec<f64> = r.q.iter().map(|q| potential_by_hand(model(), q)).collect();
    (0..r.q.len() - 1).map(|j| r.torque[j].dot(&(r.q[j + 1] - r.q[j])) - (u[j + 1] - u[j])).collect()
}

/// `max_k [H_c(k) − H_c(0) + Σ_{j<k} e_j − 1e-9 (|H_c(0)| + Σ_{j<k}|e_j| + 1)]` and the leak
/// `max_k [H_c(k) − H_c(0) + Σ_{j<k} e_j]`.
fn balance(r: &Run, e: &[f64]) -> (f64, f64) {
    let (mut sum, mut magnitude) = (0.0, 0.0);
    let (mut excess, mut leak) = (f64::NEG_INFINITY, 0.0f64);
    for k in 1..r.q.len() {
        sum += e[k - 1];
        magnitude += e[k - 1].abs();
        let b = r.energy[k] - r.energy[0] + sum;
        leak = leak.max(b);
        excess = excess.max(b - 1e-9 * (r.energy[0].abs() + magnitude + 1.0));
    }
    (excess, leak)
}

/// The one-step bound of spec §5 (sampled books): `H_c(k) ≥ 0` while `σ_k = 1`; while `σ_k = 0`,
/// `H_c(k) ≥ −Σ_{j=m}^{k−1} e_j⁺` with `m` the last step before `k` with `σ_m = 1`.
fn check_floor(r: &Run, e: &[f64]) {
    let mut in_flight = 0.0;
    for k in 1..r.q.len() {
        if r.sigma[k - 1] == 1.0 {
            in_flight = 0.0;
        }
        in_flight += e[k - 1].max(0.0);
        let floor = if r.sigma[k] == 1.0 { 0.0 } else { -in_flight };
        let tol = 1e-9 * (1.0 + r.energy[0].abs() + in_flight);
        assert!(r.energy[k] >= floor - tol, "step {k}: H_c = {:e} < floor {floor:e} (σ = {})", r.energy[k], r.sigma[k]);
    }
}

proptest! {
    #![proptest_config({
        let mut config = ProptestConfig::default();
        if std::env::var_os("PROPTEST_CASES").is_none() {
            config.cases = 48;
        }
        config.failure_persistence = None;
        config
    })]

    /// `H_c(k) − H_c(0) + Σ_{j<k} e_j ≤ 1e-9 (|H_c(0)| + Σ|e_j| + 1)` over free (jerky) joint
    /// sequences with jittering periods, and the one-step floor.
    #[test]
    fn sampled_books_are_exact_along_any_sequence(case in case()) {
        let r = run(&case, BookKeeping::Sampled);
        let e = delivered(&r);
        let (excess, _) = balance(&r, &e);
        prop_assert!(excess <= 0.0, "balance exceeds the rounding bound by {excess:e} J");
        check_floor(&r, &e);
    }
}

/// The paper's books on the same kind of sequence leak: measured on a fixed case (recorded in
/// docs/spec/controller.md), the balance goes well above zero.
#[test]
fn the_paper_books_leak_on_a_jerky_sequence() {
    let case = Case {
        variant: Variant::Bypass,
        gain_factors: [1.0; 7],
        tank_max: 20.0,
        tank_fraction: 0.5,
        beta_max: 4.0,
        step: 0.004,
        speed: 1.0,
        wrench_kind: 2,
        force: 40.0,
        seed: 7,
        steps: 300,
    };
    for variant in [Variant::Bypass, Variant::ConstantGain] {
        let case = Case { variant, ..case.clone() };
        let sampled = run(&case, BookKeeping::Sampled);
        let (excess, leak_sampled) = balance(&sampled, &delivered(&sampled));
        assert!(excess <= 0.0);
        let paper = run(&case, BookKeeping::Paper);
        let (_, leak) = balance(&paper, &delivered(&paper));
        println!("{variant:?}: paper books leak {leak:.4e} J, sampled {leak_sampled:.1e} J");
        assert!(leak > 1e-3, "{variant:?}: the paper's books leaked only {leak:e} J");
    }
}

/// A small tank under 40 N shoves empties (σ = 0 on many steps): the books stay exact and the
/// floor holds where it matters.
#[test]
fn an_emptied_tank_keeps_the_floor() {
    for variant in [Variant::Bypass, Variant::ConstantGain] {
        let case = Case {
            variant,
            gain_factors: [1.0, 1.0, 1.0, 3.0, 3.0, 1.0, 1.0],
            tank_max: 0.05,
            tank_fraction: 0.2,
            beta_max: 4.0,
            step: 0.003,
            speed: 1.0,
            wrench_kind: 2,
            force: 40.0,
            seed: 11,
            steps: 300,
        };
        let r = run(&case, BookKeeping::Sampled);
        let e = delivered(&r);
        let empty = r.sigma.iter().filter(|s| **s == 0.0).count();
        assert!(empty > 20, "{variant:?}: only {empty} steps with σ = 0");
        assert!(balance(&r, &e).0 <= 0.0);
        check_floor(&r, &e);
        let lowest = r.energy.iter().cloned().fold(f64::INFINITY, f64::min);
        println!("{variant:?}: {empty} steps with σ = 0, lowest H_c {lowest:.3e} J");
    }
}

#[test]
fn the_books_parameter_from_toml_and_by_name() {
    assert_eq!(Params::default().books, BookKeeping::Sampled);
    assert_eq!(Params::from_toml_str("books = \"paper\"").unwrap().books, BookKeeping::Paper);
    assert!(matches!(Params::from_toml_str("books = \"exact\""), Err(Error::Parameter { .. })));
    // By name, as a binding passes keyword arguments (Params::from_toml_table, through serde).
    let one =
        |name: &str, value: toml::Value| Params::from_toml_table(toml::Table::from_iter([(name.to_string(), value)]));
    assert_eq!(one("books", toml::Value::String("sampled".into())).unwrap().books, BookKeeping::Sampled);
    let err = one("books", toml::Value::Float(1.0)).unwrap_err();
    assert!(matches!(err, Error::Parameter { ref name, .. } if name == "books"), "{err:?}");
    let err = one("dt", toml::Value::String("1 ms".into())).unwrap_err();
    assert!(matches!(err, Error::Parameter { ref name, .. } if name == "dt"), "{err:?}");
}

#[test]
fn the_tank_share_parameter_from_toml_and_by_name() {
    use nsb_core::books::TankShare;
    assert_eq!(Params::default().tank_share, TankShare::Paper);
    assert_eq!(Params::from_toml_str("tank_share = \"implicit\"").unwrap().tank_share, TankShare::Implicit);
    let err = Params::from_toml_str("tank_share = \"explicit\"").unwrap_err();
    assert!(matches!(err, Error::Parameter { ref name, .. } if name == "tank_share"), "{err:?}");
    for name in TankShare::NAMES {
        assert_eq!(TankShare::from_name(name).map(TankShare::name), Some(name));
    }
}
