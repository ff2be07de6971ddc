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
                matches!(err, Error::Input { argument: "period", index: None, kind: InputErrorKind::OutOfRange { .. } }),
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
