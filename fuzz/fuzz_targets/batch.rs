//! `ControllerBatch` (1–12 members, 1–3 threads, members with their own parameters) against the
//! same members stepped alone, on arbitrary inputs and periods. Asserts: nothing panics; a batch
//! is refused at construction exactly when a member's parameters are, naming a refused member;
//! an `Ok` step is bit-identical to every member's own step (reports and torques); an `Err`
//! names a member whose own step fails, with that member's error (or, for a bad period, one of
//! its input errors), and leaves every member's
//! state and report, and the torque buffer, as they were (the batch's all-or-nothing rule).
#![no_main]

#[path = "common.rs"]
mod common;

use std::sync::{Arc, OnceLock};

use arbitrary::Arbitrary;
use common::{Num, PANDA_URDF};
use libfuzzer_sys::fuzz_target;
use nsb_core::books::TankShare;
use nsb_core::model::{Model, DOF};
use nsb_core::params::Params;
use nsb_core::{Controller, ControllerBatch, Error, Variant};

fn model() -> &'static Arc<Model> {
    static MODEL: OnceLock<Arc<Model>> = OnceLock::new();
    MODEL.get_or_init(|| {
        Arc::new(nsb_core::urdf::model_from_urdf_str(PANDA_URDF, "panda_hand_tcp").expect("bundled Panda"))
    })
}

#[derive(Arbitrary, Debug)]
struct FuzzMember {
    tank_initial: Option<Num>,
    beta_max: Option<Num>,
    nullspace_stiffness: Option<Num>,
    implicit_share: bool,
}

/// A joint value: a fraction of its range, or any number.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum FuzzJoint {
    Inside(u16),
    Raw(Num),
}

#[derive(Arbitrary, Debug)]
struct FuzzStep {
    /// Per member and joint (cycled over when shorter than the batch).
    q: Vec<FuzzJoint>,
    dq: Vec<Num>,
    period: Option<Num>,
}

#[derive(Arbitrary, Debug)]
struct Input {
    members: Vec<FuzzMember>,
    threads: u8,
    constant_gain: bool,
    steps: Vec<FuzzStep>,
}

fn params_of(member: &FuzzMember) -> Params {
    let mut p = Params::default();
    if let Some(v) = member.tank_initial {
        p.tank_initial = v.get();
    }
    if let Some(v) = member.beta_max {
        p.beta_max = v.get();
    }
    if let Some(v) = member.nullspace_stiffness {
        p.nullspace_stiffness = nsb_core::Gain::Scalar(v.get());
    }
    if member.implicit_share {
        p.tank_share = TankShare::Implicit;
    }
    p
}

fuzz_target!(|input: Input| {
    let model = model();
    let n = input.members.len().clamp(0, 12);
    if n == 0 {
        return;
    }
    let threads = 1 + input.threads as usize % 3;
    let variant = if input.constant_gain { Variant::ConstantGain } else { Variant::Bypass };
    let params: Vec<Params> = input.members[..n].iter().map(params_of).collect();
    // The members alone, each with its own model copy (not the batch's shared one).
    let alone: Vec<_> = params.iter().map(|p| Controller::new((**model).clone(), p.clone(), variant)).collect();
    let batch = ControllerBatch::new(Arc::clone(model), params, variant, threads);
    let (mut batch, mut alone) = match batch {
        Ok(batch) => {
            assert!(alone.iter().all(Result::is_ok), "the batch took parameters a controller refuses");
            (batch, alone.into_iter().map(Result::unwrap).collect::<Vec<_>>())
        }
        Err(error) => {
            let i = error.member.expect("a parameter error names its member");
            assert_eq!(alone[i].as_ref().err(), Some(&error.error), "member {i}");
            return;
        }
    };

    let mut torque = vec![0.0; n * DOF];
    for step in input.steps.iter().take(8) {
        let joint = |k: usize| -> f64 {
            let j = k % DOF;
            match step.q.get(k % step.q.len().max(1)).copied().unwrap_or(FuzzJoint::Inside(u16::MAX / 2)) {
                FuzzJoint::Inside(f) => {
                    let (lo, hi) = (model.joints[j].lower, model.joints[j].upper);
                    lo + (hi - lo) * f as f64 / u16::MAX as f64
                }
                FuzzJoint::Raw(v) => v.get(),
            }
        };
        let q: Vec<f64> = (0..n * DOF).map(joint).collect();
        let dq: Vec<f64> =
            (0..n * DOF).map(|k| step.dq.get(k % step.dq.len().max(1)).map_or(0.0, |v| v.get())).collect();
        let period = step.period.map(Num::get);

        let before: Vec<_> = batch.members().iter().map(|c| (c.state(), *c.report())).collect();
        let torque_before = torque.clone();
        let result = batch.step(&q, &dq, period, &mut torque);
        let own: Vec<_> = alone
            .iter_mut()
            .enumerate()
            .map(|(i, c)| {
                let (q, dq) = (&q[i * DOF..][..DOF], &dq[i * DOF..][..DOF]);
                match period {
                    Some(p) => c.step_with_period(q, dq, p).copied(),
                    None => c.step(q, dq).copied(),
                }
            })
            .collect();
        match result {
            Ok(()) => {
                for (i, report) in own.iter().enumerate() {
                    let report = report.as_ref().unwrap_or_else(|e| panic!("batch Ok, member {i} alone: {e}"));
                    // Debug prints every f64 so that it parses back to the same bits.
                    assert_eq!(format!("{report:?}"), format!("{:?}", batch.members()[i].report()), "member {i}");
                    assert_eq!(report.torque.as_slice(), &torque[i * DOF..][..DOF], "member {i}");
                }
            }
            Err(error) => {
                let i = error.member.expect("a step error of a well-formed batch names its member");
                // The member alone fails too, in the same way (bad input, or a numerical
                // failure); where several of its inputs are bad the two may name different ones
                // (the batch checks every member's period before any member's velocity limits).
                let alone_error = own[i].as_ref().expect_err("the batch named a member whose own step succeeds");
                assert_eq!(
                    matches!(alone_error, Error::Input { .. }),
                    matches!(error.error, Error::Input { .. }),
                    "member {i}: batch {:?}, alone {alone_error:?}",
                    error.error
                );
                if !matches!(error.error, Error::Input { argument: "period", .. }) {
                    assert_eq!(alone_error, &error.error, "member {i}");
                }
                let after: Vec<_> = batch.members().iter().map(|c| (c.state(), *c.report())).collect();
                assert_eq!(format!("{before:?}"), format!("{after:?}"), "a failed batch step changed a member");
                assert_eq!(
                    torque_before.iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                    torque.iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                    "a failed batch step wrote torques"
                );
                // The members alone that did step are put back too, to go on in step.
                for (c, (state, _)) in alone.iter_mut().zip(&before) {
                    c.restore(state).expect("a state the controller had");
                }
            }
        }
    }
});
