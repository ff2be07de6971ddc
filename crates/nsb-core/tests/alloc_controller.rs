//! Zero allocations across 10,000 controller steps, in both variants, including steps that
//! fire edge rules, hit the limits, pass a singular pose and reject bad input, steps with a
//! measured (jittering, late or rejected) period, and `dynamics::potential_energy`.

mod common;

use nsb_core::dynamics::potential_energy;
use nsb_core::model::{Data, VecN};
use nsb_core::{Controller, Params, Variant};

#[global_allocator]
static GLOBAL: common::Counting = common::Counting;

#[test]
fn ten_thousand_steps_allocate_nothing() {
    for variant in Variant::ALL {
        let params = Params { tank_initial: 0.5, tank_max: 1.0, beta_max: 1.5, ..Params::default() };
        let mut controller = Controller::new(common::panda(), params, variant).unwrap();
        let q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
        let mut q = q0;
        let mut dq = [0.0; 7];
        let mut wrench = [0.0; 6];
        let nan = [f64::NAN; 7];
        let model = common::panda();
        let mut data = Data::new(&model);
        let mut potential = 0.0;
        let before = common::allocations();
        for k in 0..10_000 {
            let t = k as f64 * 1e-3;
            for i in 0..7 {
                dq[i] = 0.3 * (t * (1.0 + 0.2 * i as f64)).sin();
                q[i] = q0[i] + 0.3 / (1.0 + 0.2 * i as f64) * (1.0 - (t * (1.0 + 0.2 * i as f64)).cos());
            }
            wrench[0] = 20.0 * (3.0 * t).sin();
            wrench[4] = 2.0 * (5.0 * t).cos();
            // A measured period between 0.5 and 3 ms, and now and then a 10 ms late cycle.
            let period = if k % 501 == 0 { 0.01 } else { 0.5e-3 + 2.5e-3 * (0.5 + 0.5 * (7.3 * t).sin()) };
            let result = match k % 6 {
                0 => controller.step(&q, &dq).map(|r| r.torque[0]),
                1 => controller.step_with_wrench(&q, &dq, &wrench).map(|r| r.torque[0]),
                2 if k % 1000 == 2 => controller.step(&[0.0; 7], &dq).map(|r| r.torque[0]), // singular
                3 => controller.step_with_period(&q, &dq, period).map(|r| r.torque[0]),
                4 => controller.step_with_wrench_and_period(&q, &dq, &wrench, period).map(|r| r.torque[0]),
                _ => controller.step(&q, &dq).map(|r| r.torque[0]),
            };
            assert!(result.is_ok());
            potential += potential_energy(&model, &mut data, &VecN::from_column_slice(&q));
            if k % 997 == 0 {
                assert!(controller.step(&nan, &dq).is_err());
                assert!(controller.step_with_period(&q, &dq, -1.0).is_err());
                assert!(controller.step_with_period(&q, &dq, f64::NAN).is_err());
                let state = controller.state();
                controller.restore(&state).unwrap();
            }
        }
        let after = common::allocations();
        assert!(potential.is_finite());
        assert_eq!(after - before, 0, "{variant:?}: {} allocations in 10,000 steps", after - before);
    }
}
