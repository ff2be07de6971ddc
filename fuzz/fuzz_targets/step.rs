//! `Controller` under arbitrary parameters (valid and not), arbitrary restored states and
//! arbitrary step inputs. Asserts: nothing panics; construction with invalid parameters and
//! `restore` of a non-finite state return `Err`; every `Ok` torque is finite and within the
//! effort limits (and within the rate limit of a previous torque that was within them); every
//! `Ok` report has β ∈ [0, β_max] (bypass), α ∈ [0, 1], w2 ≥ 0, and E_t ≤ E_t,max when it started
//! there; every `Err` leaves `state()` unchanged. Both book modes (`books`), with and without
//! a measured period (any `f64`, valid or not). The safety envelope (spec §8) in each of its
//! modes with arbitrary parameters, on a model whose joint limits may be edited to 0, ∞ or any
//! number (limits of 0, limits at infinity), from poses at and past the position limits: its
//! report fields finite, its dissipation non-negative, its band potential non-negative.
#![no_main]

#[path = "common.rs"]
mod common;

use std::sync::OnceLock;

use arbitrary::Arbitrary;
use common::{Num, PANDA_URDF};
use libfuzzer_sys::fuzz_target;
use nalgebra::{Matrix3, Vector3};
use nsb_core::model::{Model, VecN, DOF};
use nsb_core::nullspace::RowN;
use nsb_core::params::{Gain, Params};
use nsb_core::{so3, Controller, ControllerState, Variant};

fn model() -> &'static Model {
    static MODEL: OnceLock<Model> = OnceLock::new();
    MODEL.get_or_init(|| nsb_core::urdf::model_from_urdf_str(PANDA_URDF, "panda_hand_tcp").expect("bundled Panda"))
}

#[derive(Arbitrary, Debug)]
enum FuzzGain {
    Default,
    Scalar(Num),
    Diagonal(Vec<Num>),
    Full(Vec<Vec<Num>>),
}

impl FuzzGain {
    fn apply(&self, gain: &mut Gain) {
        *gain = match self {
            FuzzGain::Default => return,
            FuzzGain::Scalar(k) => Gain::Scalar(k.get()),
            FuzzGain::Diagonal(d) => Gain::Diagonal(d.iter().take(9).map(|v| v.get()).collect()),
            FuzzGain::Full(rows) => {
                Gain::Full(rows.iter().take(9).map(|r| r.iter().take(9).map(|v| v.get()).collect()).collect())
            }
        }
    }
}

#[derive(Arbitrary, Debug)]
struct FuzzParams {
    gains: [FuzzGain; 7],
    scalars: [Option<Num>; 6],
    q_desired: Option<[Num; DOF]>,
    /// `envelope`: robot (the default), off, reduced.
    envelope: u8,
    /// `tcp_speed_limit`, `tcp_angular_speed_limit`, `envelope_onset`, `position_band`,
    /// `tank_empty_damping`.
    envelope_scalars: [Option<Num>; 5],
}

/// A joint limit of the model replaced (spec §8's edge cases: 0, ∞, any number).
#[derive(Arbitrary, Debug)]
enum FuzzLimit {
    Zero,
    Infinite,
    Value(Num),
}

impl FuzzLimit {
    fn get(&self) -> f64 {
        match self {
            FuzzLimit::Zero => 0.0,
            FuzzLimit::Infinite => f64::INFINITY,
            FuzzLimit::Value(v) => v.get(),
        }
    }
}

/// Edits of joint `joint % 7`'s limits: velocity, effort, lower, upper.
#[derive(Arbitrary, Debug)]
struct FuzzModelEdit {
    joint: u8,
    velocity: Option<FuzzLimit>,
    effort: Option<FuzzLimit>,
    lower: Option<FuzzLimit>,
    upper: Option<FuzzLimit>,
}

impl FuzzParams {
    fn build(&self) -> Params {
        let mut p = Params::default();
        let [a, b, c, d, e, f, g] = &self.gains;
        a.apply(&mut p.virtual_mass);
        b.apply(&mut p.virtual_damping);
        c.apply(&mut p.observer_gain);
        d.apply(&mut p.task_velocity_gain);
        e.apply(&mut p.task_position_gain);
        f.apply(&mut p.nullspace_stiffness);
        g.apply(&mut p.nullspace_damping);
        let fields: [&mut f64; 6] = [
            &mut p.tank_initial,
            &mut p.tank_max,
            &mut p.beta_max,
            &mut p.dt,
            &mut p.torque_rate_max,
            &mut p.manipulability_min,
        ];
        set_given(fields, &self.scalars);
        if let Some(q) = &self.q_desired {
            p.q_desired = q.map(Num::get);
        }
        let envelopes = nsb_core::envelope::Envelope::ALL;
        p.envelope = envelopes[self.envelope as usize % envelopes.len()];
        let fields: [&mut f64; 5] = [
            &mut p.tcp_speed_limit,
            &mut p.tcp_angular_speed_limit,
            &mut p.envelope_onset,
            &mut p.position_band,
            &mut p.tank_empty_damping,
        ];
        set_given(fields, &self.envelope_scalars);
        p
    }
}

/// Sets each field whose value is given (`Some`), in order; the others keep their defaults.
fn set_given<'a>(fields: impl IntoIterator<Item = &'a mut f64>, values: &[Option<Num>]) {
    for (field, value) in fields.into_iter().zip(values) {
        if let Some(v) = value {
            *field = v.get();
        }
    }
}

/// The bundled Panda with `edits` to its joint limits (the loader's own checks are not run: the
/// controller must cope with whatever limits a `Model` holds).
fn edited_model(edits: &[FuzzModelEdit]) -> Model {
    let mut model = model().clone();
    for edit in edits.iter().take(4) {
        let joint = &mut model.joints[edit.joint as usize % DOF];
        // Velocity and effort limits as a loaded URDF can hold them: ≥ 0, or ∞ (the loader refuses
        // a negative or NaN one; with a negative effort limit no torque is "within" it, a harness
        // finding). Position limits: any number, also a range that is empty or reversed.
        let magnitudes = [(&edit.velocity, &mut joint.velocity_limit), (&edit.effort, &mut joint.effort_limit)];
        for (value, field) in magnitudes {
            if let Some(v) = value.as_ref().map(FuzzLimit::get).map(f64::abs).filter(|v| !v.is_nan()) {
                *field = v;
            }
        }
        for (value, field) in [(&edit.lower, &mut joint.lower), (&edit.upper, &mut joint.upper)] {
            if let Some(v) = value {
                *field = v.get();
            }
        }
    }
    model
}

/// Changes to a state taken from a real first step.
#[derive(Arbitrary, Debug)]
struct FuzzState {
    started: Option<bool>,
    observer_started: Option<bool>,
    step_index: Option<u64>,
    position: Option<[Num; 3]>,
    /// A proper rotation `Exp(ω)`, or any 3×3 matrix.
    rotation: Option<Result<[Num; 3], [Num; 9]>>,
    twist: Option<[Num; 6]>,
    tank_energy: Option<Num>,
    budget: Option<Num>,
    beta: Option<Num>,
    integral: Option<[Num; DOF]>,
    residual: Option<[Num; DOF]>,
    previous_torque: Option<[Num; DOF]>,
    last_z: Option<[Num; DOF]>,
}

impl FuzzState {
    fn apply(&self, s: &mut ControllerState) {
        let vec_n = |v: &[Num; DOF]| VecN::from_fn(|i, _| v[i].get());
        if let Some(v) = self.started {
            s.started = v;
        }
        if let Some(v) = self.observer_started {
            s.observer_started = v;
        }
        if let Some(v) = self.step_index {
            s.step_index = v;
        }
        if let Some(p) = &self.position {
            s.admittance.position = Vector3::new(p[0].get(), p[1].get(), p[2].get());
        }
        match &self.rotation {
            Some(Ok(w)) => s.admittance.rotation = so3::exp(&Vector3::new(w[0].get(), w[1].get(), w[2].get())),
            Some(Err(m)) => s.admittance.rotation = Matrix3::from_fn(|r, c| m[3 * r + c].get()),
            None => {}
        }
        if let Some(t) = &self.twist {
            s.admittance.twist = nsb_core::model::Vec6::from_fn(|i, _| t[i].get());
        }
        if let Some(v) = self.tank_energy {
            s.books.tank_energy = v.get();
        }
        if let Some(v) = self.budget {
            s.books.budget = v.get();
        }
        if let Some(v) = self.beta {
            s.beta = v.get();
        }
        if let Some(v) = &self.integral {
            s.observer.integral = vec_n(v);
        }
        if let Some(v) = &self.residual {
            s.observer.residual = vec_n(v);
        }
        if let Some(v) = &self.previous_torque {
            s.previous_torque = vec_n(v);
        }
        if let Some(v) = &self.last_z {
            s.last_z = RowN::from_fn(|_, i| v[i].get());
        }
    }
}

/// A joint position: raw numbers, or placed relative to the limits.
#[derive(Arbitrary, Debug)]
enum FuzzQ {
    Raw([Num; DOF]),
    /// Fraction of each joint's range: 0 = lower, u16::MAX = upper.
    Inside([u16; DOF]),
    /// At a limit (0 lower, 1 upper) or beyond it by `Num`.
    AtLimit([(bool, Option<Num>); DOF]),
    /// The singular stretched pose.
    Zero,
    Desired,
}

#[derive(Arbitrary, Debug)]
struct FuzzStep {
    q: FuzzQ,
    dq: [Num; DOF],
    wrench: Option<[Num; 6]>,
    /// Cut the slices to this length (wrong-length inputs).
    truncate: Option<(u8, u8, u8)>,
    /// `reset(q)` before this step.
    reset: bool,
    /// A measured period (`step_with_period`), valid or not.
    period: Option<Num>,
}

#[derive(Arbitrary, Debug)]
struct Input {
    params: FuzzParams,
    constant_gain: bool,
    /// `books = "sampled"`.
    sampled: bool,
    /// `tank_share = "implicit"`.
    implicit_share: bool,
    warm_up: bool,
    state: Option<FuzzState>,
    steps: Vec<FuzzStep>,
    /// Edits of the model's joint limits.
    model_edits: Vec<FuzzModelEdit>,
}

fn q_of(q: &FuzzQ, model: &Model, params: &Params) -> [f64; DOF] {
    match q {
        FuzzQ::Raw(v) => v.map(Num::get),
        FuzzQ::Inside(f) => std::array::from_fn(|i| {
            let (lo, hi) = (model.joints[i].lower, model.joints[i].upper);
            lo + (hi - lo) * f[i] as f64 / u16::MAX as f64
        }),
        FuzzQ::AtLimit(l) => std::array::from_fn(|i| {
            let (upper, beyond) = l[i];
            let limit = if upper { model.joints[i].upper } else { model.joints[i].lower };
            let beyond = beyond.map(|b| b.get().abs()).unwrap_or(0.0);
            if upper {
                limit + beyond
            } else {
                limit - beyond
            }
        }),
        FuzzQ::Zero => [0.0; DOF],
        FuzzQ::Desired => params.q_desired,
    }
}

fuzz_target!(|input: Input| {
    let edited = edited_model(&input.model_edits);
    let model = &edited;
    let mut params = input.params.build();
    if input.sampled {
        params.books = nsb_core::books::BookKeeping::Sampled;
    }
    if input.implicit_share {
        params.tank_share = nsb_core::books::TankShare::Implicit;
    }
    let variant = if input.constant_gain { Variant::ConstantGain } else { Variant::Bypass };
    let valid = params.resolve().is_ok();
    let mut controller = match Controller::new(model.clone(), params.clone(), variant) {
        Ok(c) => {
            assert!(valid, "Controller::new accepted parameters that resolve() rejects");
            c
        }
        Err(_) => {
            assert!(!valid, "Controller::new rejected parameters that resolve() accepts");
            return;
        }
    };
    let effort = model.effort_limits();
    let home = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

    if input.warm_up || input.state.is_some() {
        let _ = controller.step(&home, &[0.0; DOF]);
    }
    if let Some(changes) = &input.state {
        let before = controller.state();
        let mut state = before;
        changes.apply(&mut state);
        match controller.restore(&state) {
            Ok(()) => {
                assert_eq!(controller.state(), state, "restore did not take the state");
                // Issue 12: an accepted state fits this controller's parameters.
                assert!(state.books.tank_energy <= params.tank_max, "restored a tank above tank_max");
                assert!(state.books.budget >= 0.0, "restored a negative w2");
            }
            Err(_) => assert_eq!(controller.state(), before, "a rejected restore changed the state"),
        }
    }

    for s in input.steps.iter().take(32) {
        // One element more than needed, so that truncation can also make a slice too long.
        let mut q = q_of(&s.q, model, &params).to_vec();
        q.push(0.0);
        let mut dq: Vec<f64> = s.dq.iter().map(|n| n.get()).collect();
        dq.push(0.0);
        let wrench = s.wrench.map(|w| {
            let mut w: Vec<f64> = w.iter().map(|n| n.get()).collect();
            w.push(0.0);
            w
        });
        let (lq, ldq, lw) = match s.truncate {
            Some((a, b, c)) => (a as usize % (DOF + 2), b as usize % (DOF + 2), c as usize % 8),
            None => (DOF, DOF, 6),
        };
        if s.reset {
            let before = controller.state();
            if controller.reset(&q[..lq]).is_err() {
                assert_eq!(controller.state(), before, "a failed reset changed the state");
            }
        }
        let before = controller.state();
        let result = match (&wrench, s.period) {
            (Some(w), Some(p)) => controller.step_with_wrench_and_period(&q[..lq], &dq[..ldq], &w[..lw], p.get()),
            (Some(w), None) => controller.step_with_wrench(&q[..lq], &dq[..ldq], &w[..lw]),
            (None, Some(p)) => controller.step_with_period(&q[..lq], &dq[..ldq], p.get()),
            (None, None) => controller.step(&q[..lq], &dq[..ldq]),
        };
        match result {
            Ok(report) => {
                let report = *report;
                for i in 0..DOF {
                    let tau = report.torque[i];
                    assert!(tau.is_finite() && tau.abs() <= effort[i], "τ[{i}] = {tau}");
                    let prev = before.previous_torque[i];
                    let max_step = params.torque_rate_max * params.dt;
                    if before.started && prev.abs() <= effort[i] {
                        assert!(
                            (tau - prev).abs() <= max_step * (1.0 + 1e-9) + 1e-9 * prev.abs(),
                            "τ[{i}] jumped {prev} → {tau} (limit {max_step})"
                        );
                    }
                }
                assert!((0.0..=1.0).contains(&report.alpha), "α = {}", report.alpha);
                if variant == Variant::Bypass {
                    assert!((0.0..=params.beta_max).contains(&report.beta), "β = {}", report.beta);
                }
                assert!(report.budget >= 0.0, "w2 = {}", report.budget);
                let started_below = !before.started || before.books.tank_energy <= params.tank_max;
                if started_below {
                    assert!(
                        report.tank_energy <= params.tank_max,
                        "E_t = {} > {}",
                        report.tank_energy,
                        params.tank_max
                    );
                }
                assert!(report.envelope_torque.iter().all(|t| t.is_finite()), "τ_env = {:?}", report.envelope_torque);
                assert!(report.band_potential >= 0.0, "V_band = {}", report.band_potential);
                // −dqᵀτ_d = dqᵀB dq ≥ 0 and D_sat ≥ 0, up to rounding.
                let scale: f64 = report.envelope_torque.iter().zip(&dq).map(|(t, v)| (t * v).abs()).sum();
                assert!(
                    report.envelope_dissipation >= -1e-9 * (scale + report.power_dissipation.abs()),
                    "envelope dissipation {}",
                    report.envelope_dissipation
                );
                if params.envelope == nsb_core::envelope::Envelope::Off {
                    assert!(
                        report.envelope_torque.iter().all(|t| *t == 0.0),
                        "envelope off, τ_env = {:?}",
                        report.envelope_torque
                    );
                }
                if report.tank_empty {
                    assert!(report.power_task == 0.0 && report.power_nullspace == 0.0 && report.power_external == 0.0);
                }
                assert_eq!(controller.state().step_index, report.step_index.wrapping_add(1));
            }
            Err(_) => assert_eq!(controller.state(), before, "a failed step changed the state"),
        }
    }
});
