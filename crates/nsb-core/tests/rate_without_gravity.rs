//! The torque-rate limit in libfranka's convention (`Controller::set_torque_rate_without_gravity`):
//! what a robot that adds gravity itself is sent, `τ − g(q)`, changes by at most
//! `τ_rate_max · dt` per step, and the books charge what the limit clipped.

mod common;

use nsb_core::dynamics::generalized_gravity;
use nsb_core::model::{Data, VecN, DOF};
use nsb_core::{Controller, Params, Variant};

/// A fast joint sweep (g changes quickly) with random velocity noise; the measured `(q, dq)`.
fn sweep(model: &nsb_core::model::Model, steps: usize) -> Vec<(VecN, VecN)> {
    let mut rng = common::Rng(7);
    let centre = rng.configuration(model);
    (0..steps)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let q = VecN::from_fn(|i, _| centre[i] + 0.4 * (3.0 * t + i as f64).sin());
            let dq = VecN::from_fn(|i, _| 1.2 * (3.0 * t + i as f64).cos()) + rng.vector(0.05);
            (q, dq)
        })
        .collect()
}

/// Largest per-step change of `τ` and of `τ − g(q)` over the run, in units of the limit's step,
/// and whether the books charged clipping.
fn run(without_gravity: bool) -> (f64, f64, bool) {
    let model = common::panda();
    let params = Params { task_position_gain: 400.0.into(), task_velocity_gain: 60.0.into(), ..Params::default() };
    let max_step = params.torque_rate_max * params.dt;
    let mut controller = Controller::new(model.clone(), params, Variant::Bypass).unwrap();
    controller.set_torque_rate_without_gravity(without_gravity);
    let states = sweep(&model, 3000);
    controller.reset(states[0].0.as_slice()).unwrap();
    let mut data = Data::new(&model);
    let mut previous: Option<(VecN, VecN)> = None;
    let (mut worst_total, mut worst_command, mut charged) = (0.0f64, 0.0f64, false);
    for (q, dq) in &states {
        let report = *controller.step(q.as_slice(), dq.as_slice()).unwrap();
        let gravity = *generalized_gravity(&model, &mut data, q);
        let command = report.torque - gravity;
        if let Some((previous_torque, previous_command)) = previous {
            for i in 0..DOF {
                worst_total = worst_total.max((report.torque[i] - previous_torque[i]).abs() / max_step);
                worst_command = worst_command.max((command[i] - previous_command[i]).abs() / max_step);
            }
        }
        charged |= report.rate_limited && report.power_clipping != 0.0;
        previous = Some((report.torque, command));
    }
    (worst_total, worst_command, charged)
}

#[test]
fn the_command_without_gravity_respects_the_rate_limit() {
    let (_, worst_command, charged) = run(true);
    assert!(worst_command <= 1.0 + 1e-9, "τ − g changed by {worst_command} × the limit's step");
    assert!(charged, "the limit clipped and the books charged it");
}

#[test]
fn by_default_the_total_torque_is_limited_and_the_command_is_not() {
    let (worst_total, worst_command, charged) = run(false);
    assert!(worst_total <= 1.0 + 1e-9, "τ changed by {worst_total} × the limit's step");
    // The same run shows why the option exists: the sent command breaks the limit here.
    assert!(worst_command > 1.0 + 1e-6, "τ − g stayed within the limit ({worst_command}): the test proves nothing");
    assert!(charged);
}
