//! `Controller::restore` of arbitrary states against controllers of any configuration (variant,
//! books, tank share, a parameter set): the state is a real one of a source controller (of the
//! target's configuration or another) with any of its fields overwritten by arbitrary numbers,
//! its configuration kept, taken from the target, or made up. Asserts: nothing panics; an `Err` leaves `state()` and
//! `report()` unchanged; an `Ok` only for a state whose configuration is the target's; after an
//! `Ok`, every step's torque is finite, and with the sampled books `H_c` never rises above what
//! the restored state held less the energy delivered since (spec §5b:
//! `H_c(k) ≤ H_c(k−1) − e_{k−1}`, `e` computed here from the inputs and `U`, to rounding).
#![no_main]

#[path = "common.rs"]
mod common;

use std::sync::OnceLock;

use arbitrary::Arbitrary;
use common::{Num, PANDA_URDF};
use libfuzzer_sys::fuzz_target;
use nalgebra::{Matrix3, Vector3};
use nsb_core::books::{BookKeeping, TankShare};
use nsb_core::dynamics::potential_energy;
use nsb_core::model::{Data, Model, Vec6, VecN, DOF};
use nsb_core::nullspace::RowN;
use nsb_core::params::{Gain, Params};
use nsb_core::{so3, Configuration, Controller, ControllerState, Variant};

fn model() -> &'static Model {
    static MODEL: OnceLock<Model> = OnceLock::new();
    MODEL.get_or_init(|| nsb_core::urdf::model_from_urdf_str(PANDA_URDF, "panda_hand_tcp").expect("bundled Panda"))
}

/// The parameter sets a configuration draws from: the defaults and one parameter changed each
/// (few, so that source and target often match).
fn parameter_set(index: u8) -> Params {
    let defaults = Params::default();
    match index % 6 {
        0 => defaults,
        1 => Params { nullspace_stiffness: Gain::Scalar(3.0), ..defaults },
        2 => Params { dt: 0.002, ..defaults },
        3 => Params { tank_max: 25.0, ..defaults },
        4 => Params { virtual_damping: Gain::Scalar(1500.0), observer_gain: Gain::Scalar(1999.0), ..defaults },
        _ => Params { tank_initial: 0.01, ..defaults },
    }
}

#[derive(Arbitrary, Debug, Clone, Copy)]
struct FuzzConfiguration {
    constant_gain: bool,
    sampled: bool,
    implicit_share: bool,
    parameters: u8,
}

impl FuzzConfiguration {
    fn controller(self) -> Controller {
        let variant = if self.constant_gain { Variant::ConstantGain } else { Variant::Bypass };
        let mut params = parameter_set(self.parameters);
        params.books = if self.sampled { BookKeeping::Sampled } else { BookKeeping::Paper };
        params.tank_share = if self.implicit_share { TankShare::Implicit } else { TankShare::Paper };
        Controller::new(model().clone(), params, variant).expect("valid parameter sets")
    }
}

/// Which configuration the restored state claims.
#[derive(Arbitrary, Debug)]
enum Claim {
    /// The source's (a genuine state).
    Source,
    /// The target's, over the source's numbers (a forged state: accepted if its numbers pass).
    Target,
    /// Made up.
    Raw { constant_gain: bool, sampled: bool, implicit_share: bool, fingerprint: u64 },
}

/// A step after the restore: a pose near home, a velocity, maybe a period.
#[derive(Arbitrary, Debug)]
struct FuzzStep {
    offset: [i16; DOF],
    dq: [i16; DOF],
    period: Option<Num>,
}

#[derive(Arbitrary, Debug)]
struct Input {
    source: FuzzConfiguration,
    target: FuzzConfiguration,
    source_steps: u8,
    edits: Vec<Edit>,
    claim: Claim,
    steps: Vec<FuzzStep>,
}

/// One field of the state overwritten with arbitrary numbers (the others stay the source's).
#[derive(Arbitrary, Debug)]
enum Edit {
    Flags {
        started: bool,
        observer_started: bool,
    },
    StepIndex(u64),
    Position([Num; 3]),
    /// Any 3×3 matrix as `R_d`.
    Rotation([Num; 9]),
    /// A proper rotation `Exp(ω)` as `R_d`.
    RotationExp([Num; 3]),
    Twist([Num; 6]),
    /// `E_t`, `w2`.
    Books(Num, Num),
    Beta(Num),
    /// The observer's `I` and `r`.
    Observer([Num; DOF], [Num; DOF]),
    PreviousTorque([Num; DOF]),
    PreviousGravity([Num; DOF]),
    LastZ([Num; DOF]),
    PeriodExcess(Num),
    /// `q_{k−1}`, `U(q_{k−1})`, `H_c(k−1)`.
    Ledger([Num; DOF], Num, Num),
    BandPotential(Num),
}

impl Edit {
    fn apply(&self, s: &mut ControllerState) {
        let joints = |v: &[Num; DOF]| VecN::from_fn(|i, _| v[i].get());
        match self {
            Edit::Flags { started, observer_started } => {
                (s.started, s.observer_started) = (*started, *observer_started)
            }
            Edit::StepIndex(k) => s.step_index = *k,
            Edit::Position(p) => s.admittance.position = Vector3::from_fn(|i, _| p[i].get()),
            Edit::Rotation(m) => s.admittance.rotation = Matrix3::from_fn(|r, c| m[3 * r + c].get()),
            Edit::RotationExp(w) => s.admittance.rotation = so3::exp(&Vector3::from_fn(|i, _| w[i].get())),
            Edit::Twist(v) => s.admittance.twist = Vec6::from_fn(|i, _| v[i].get()),
            Edit::Books(tank, budget) => (s.books.tank_energy, s.books.budget) = (tank.get(), budget.get()),
            Edit::Beta(beta) => s.beta = beta.get(),
            Edit::Observer(integral, residual) => {
                (s.observer.integral, s.observer.residual) = (joints(integral), joints(residual))
            }
            Edit::PreviousTorque(t) => s.previous_torque = joints(t),
            Edit::PreviousGravity(g) => s.previous_gravity = joints(g),
            Edit::LastZ(z) => s.last_z = RowN::from_fn(|_, i| z[i].get()),
            Edit::PeriodExcess(v) => s.period_excess = v.get(),
            Edit::Ledger(q, potential, energy) => {
                s.ledger.previous_q = joints(q);
                s.ledger.previous_potential = potential.get();
                s.ledger.controller_energy = energy.get();
            }
            Edit::BandPotential(v) => s.band_potential = v.get(),
        }
    }
}

const HOME: [f64; DOF] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

fn step_input(s: &FuzzStep) -> ([f64; DOF], [f64; DOF]) {
    let unit = |v: i16| f64::from(v) / f64::from(i16::MAX);
    (std::array::from_fn(|i| HOME[i] + 0.3 * unit(s.offset[i])), std::array::from_fn(|i| 2.0 * unit(s.dq[i])))
}

fuzz_target!(|input: Input| {
    let model = model();
    let mut source = input.source.controller();
    for k in 0..input.source_steps % 40 {
        let q: [f64; DOF] = std::array::from_fn(|i| HOME[i] + 0.002 * f64::from(k) * (i as f64 - 3.0));
        let _ = source.step(&q, &[0.05; DOF]);
    }
    let mut target = input.target.controller();
    let _ = target.step(&HOME, &[0.0; DOF]);
    let own: Configuration = target.state().configuration;

    let mut state = source.state();
    for edit in input.edits.iter().take(8) {
        edit.apply(&mut state);
    }
    match input.claim {
        Claim::Source => {}
        Claim::Target => state.configuration = own,
        Claim::Raw { constant_gain, sampled, implicit_share, fingerprint } => {
            state.configuration = Configuration {
                variant: if constant_gain { Variant::ConstantGain } else { Variant::Bypass },
                books: if sampled { BookKeeping::Sampled } else { BookKeeping::Paper },
                tank_share: if implicit_share { TankShare::Implicit } else { TankShare::Paper },
                fingerprint,
            }
        }
    }

    let before = (target.state(), *target.report());
    match target.restore(&state) {
        Err(_) => {
            assert_eq!((target.state(), *target.report()), before, "a refused restore changed the controller");
            return;
        }
        Ok(()) => {
            assert_eq!(state.configuration, own, "restored a state of another configuration");
            assert_eq!(target.state(), state, "restore did not take the state");
        }
    }

    let sampled = target.params().books == BookKeeping::Sampled;
    let mut data = Data::new(model);
    for s in input.steps.iter().take(16) {
        let held = target.state();
        let (q, dq) = step_input(s);
        let result = match s.period {
            Some(p) => target.step_with_period(&q, &dq, p.get()),
            None => target.step(&q, &dq),
        };
        let Ok(report) = result.copied() else {
            assert_eq!(target.state(), held, "a failed step changed the state");
            continue;
        };
        assert!(report.torque.iter().all(|t| t.is_finite()), "non-finite torque {:?}", report.torque);
        if sampled && held.started && held.observer_started {
            // e = τ_prevᵀ(q − q_prev) − (U(q) − U(q_prev)), from this target's model.
            let q = VecN::from_column_slice(&q);
            let potential = potential_energy(model, &mut data, &q);
            let delivered =
                held.previous_torque.dot(&(q - held.ledger.previous_q)) - (potential - held.ledger.previous_potential);
            let limit = held.ledger.controller_energy - delivered;
            let storages = report.admittance_energy + report.task_potential + report.nullspace_potential;
            let scale =
                held.ledger.controller_energy.abs() + delivered.abs() + storages.abs() + report.tank_energy.abs();
            assert!(
                report.controller_energy <= limit + 1e-9 * (scale + 1.0),
                "H_c rose to {} above the {limit} the restored state held (less e = {delivered})",
                report.controller_energy
            );
        }
    }
});
