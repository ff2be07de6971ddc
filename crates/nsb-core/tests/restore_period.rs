//! Issue 27, items 1 and 2: a restored state must be of the controller's own configuration, and
//! a measured period longer than the updates' stable step is integrated without divergence.
//!
//! Oracles: for `restore`, the configuration each test builds (which pairs must be refused is
//! known from how the controllers were made, not asked of the code), and bit-identical
//! continuation against an uninterrupted run; for the period, the closed-form behaviour of an
//! explicit update `x ← x + h λ (x* − x)` with the input held: for `h λ ≤ 1` every step moves
//! `x` towards `x*` without passing it, and for `h λ < 2` it never leaves the bound
//! `max(|x₀|, c |x*|)` with `c = a/(2 − a)`, `a` the largest `h λ` (derivation in the notes of
//! the branch and spec §5b). The admittance model's `x*` is `σF/μ` (per axis, diagonal gains);
//! the observer's, for a robot held still (`dq = 0`), is `g(q) − τ_prev` (per joint).

mod common;

use common::panda;
use nsb_core::books::{BookKeeping, TankShare};
use nsb_core::dynamics::generalized_gravity;
use nsb_core::envelope::Envelope;
use nsb_core::model::{Data, Model, VecN, DOF};
use nsb_core::{Controller, ControllerState, Error, Gain, InputErrorKind, Params, Report, Variant};

const Q0: [f64; DOF] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

fn bit_identical(a: &Report, b: &Report) -> bool {
    // Debug prints every f64 so that it parses back to the same bits (and tells −0 from 0).
    format!("{a:?}") == format!("{b:?}")
}

/// A moving input `k` (so that every storage and the sampled ledger move).
fn input(k: usize) -> ([f64; DOF], [f64; DOF]) {
    let t = k as f64 * 1e-3;
    (
        std::array::from_fn(|i| Q0[i] + 0.05 * (3.0 * t + i as f64).sin()),
        std::array::from_fn(|i| 0.15 * (3.0 * t + i as f64).cos()),
    )
}

/// One configuration of the matrix: a name for the messages and what builds it.
struct Configuration {
    name: String,
    variant: Variant,
    params: Params,
    model: Model,
}

/// Variant × books × tank share × (the defaults, or one parameter or the model changed).
fn configurations() -> Vec<Configuration> {
    let panda = panda();
    let mut lighter_gravity = panda.clone();
    lighter_gravity.gravity.z = -9.80;
    let mut q_desired = Params::default().q_desired;
    q_desired[0] += 0.1;
    let changes: Vec<(&str, Params, &Model)> = vec![
        ("defaults", Params::default(), &panda),
        ("K_np", Params { nullspace_stiffness: Gain::Scalar(3.0), ..Params::default() }, &panda),
        ("K_ai", Params { task_position_gain: Gain::Scalar(12.0), ..Params::default() }, &panda),
        ("virtual_mass", Params { virtual_mass: Gain::Scalar(2.0), ..Params::default() }, &panda),
        ("q_desired", Params { q_desired, ..Params::default() }, &panda),
        ("tank_max", Params { tank_max: 25.0, ..Params::default() }, &panda),
        ("dt", Params { dt: 0.002, ..Params::default() }, &panda),
        ("model", Params::default(), &lighter_gravity),
    ];
    let mut all = Vec::new();
    for variant in Variant::ALL {
        for books in BookKeeping::ALL {
            for tank_share in TankShare::ALL {
                for (what, params, model) in &changes {
                    all.push(Configuration {
                        name: format!("{}/{}/{}/{what}", variant.name(), books.name(), tank_share.name()),
                        variant,
                        params: Params { books, tank_share, ..params.clone() },
                        model: (*model).clone(),
                    });
                }
            }
        }
    }
    all
}

fn controller(c: &Configuration) -> Controller {
    Controller::new(c.model.clone(), c.params.clone(), c.variant).unwrap()
}

/// The field the refusal of a state of `from` by a controller of `to` must name.
fn differing_field(from: &Configuration, to: &Configuration) -> &'static str {
    if from.variant != to.variant {
        "variant"
    } else if from.params.books != to.params.books {
        "books"
    } else if from.params.tank_share != to.params.tank_share {
        "tank_share"
    } else {
        "parameters or robot model"
    }
}

/// Item 1: across every ordered pair of configurations a state is refused (an input error naming
/// `state` and what differs, the controller untouched), and within one it is accepted and the
/// run continues bit for bit as if it had not been interrupted.
#[test]
fn restore_refuses_every_other_configuration_and_continues_its_own_exactly() {
    let all = configurations();
    let cut = 30;
    let states: Vec<ControllerState> = all
        .iter()
        .map(|c| {
            let mut source = controller(c);
            for k in 0..cut {
                let (q, dq) = input(k);
                source.step(&q, &dq).unwrap();
            }
            source.state()
        })
        .collect();
    for (i, to) in all.iter().enumerate() {
        let mut target = controller(to);
        for k in 0..3 {
            let (q, dq) = input(100 + k);
            target.step(&q, &dq).unwrap();
        }
        for (j, from) in all.iter().enumerate() {
            let before = (target.state(), *target.report());
            let result = target.restore(&states[j]);
            if i != j {
                let Err(Error::Input { argument: "state", kind, .. }) = result else {
                    panic!("{} state into {}: {result:?}", from.name, to.name);
                };
                match kind {
                    InputErrorKind::OtherConfiguration { field, .. } => {
                        assert_eq!(field, differing_field(from, to), "{} into {}", from.name, to.name);
                    }
                    // A fuller tank than this one's capacity is refused before the configuration.
                    InputErrorKind::InvalidState { field: "tank_energy", .. } => {
                        assert!(states[j].books.tank_energy > to.params.tank_max)
                    }
                    other => panic!("{} into {}: {other:?}", from.name, to.name),
                }
                assert_eq!((target.state(), *target.report()), before, "refused, yet changed");
                continue;
            }
            result.unwrap();
            let mut uninterrupted = controller(to);
            for k in 0..cut {
                let (q, dq) = input(k);
                uninterrupted.step(&q, &dq).unwrap();
            }
            for k in cut..cut + 20 {
                let (q, dq) = input(k);
                let expected = *uninterrupted.step(&q, &dq).unwrap();
                let got = *target.step(&q, &dq).unwrap();
                assert!(bit_identical(&got, &expected), "{}: the restored run differs at step {k}", to.name);
            }
        }
    }
}

/// Item 1: the fingerprint covers every parameter, whatever the list of them (the loop reads the
/// names off `Params` itself): a controller with any one parameter changed refuses the
/// defaults' state.
#[test]
fn every_parameter_is_part_of_the_configuration() {
    let mut source = Controller::new(panda(), Params::default(), Variant::Bypass).unwrap();
    source.step(&Q0, &[0.0; DOF]).unwrap();
    let state = source.state();
    let defaults = Params::default().to_toml_table();
    for name in Params::names() {
        let changed = candidates(&defaults[*name]).into_iter().find_map(|value| {
            let mut table = defaults.clone();
            table.insert((*name).to_string(), value);
            Params::from_toml_table(table).ok().filter(|p| p.resolve().is_ok())
        });
        let changed = changed.unwrap_or_else(|| panic!("no valid change of `{name}`"));
        let mut target = Controller::new(panda(), changed, Variant::Bypass).unwrap();
        let before = target.state();
        let err = target.restore(&state).unwrap_err();
        assert!(
            matches!(err, Error::Input { argument: "state", kind: InputErrorKind::OtherConfiguration { .. }, .. }),
            "`{name}` changed: {err:?}"
        );
        assert_eq!(target.state(), before);
    }
}

/// Other values of a parameter whose value is `value`: a number scaled by 1.25 or 0.8 (or moved
/// off zero), an array with its first entry so changed, a flag flipped, or any other value name
/// nsb knows.
fn candidates(value: &toml::Value) -> Vec<toml::Value> {
    match value {
        toml::Value::Float(v) => {
            [1.25, 0.8].map(|f| toml::Value::Float(if *v == 0.0 { 0.5 * f } else { v * f })).to_vec()
        }
        toml::Value::Array(items) => candidates(&items[0])
            .into_iter()
            .map(|first| {
                let mut items = items.clone();
                items[0] = first;
                toml::Value::Array(items)
            })
            .collect(),
        toml::Value::String(name) => BookKeeping::NAMES
            .iter()
            .chain(&TankShare::NAMES)
            .chain(&Envelope::NAMES)
            .filter(|other| *other != name)
            .map(|other| toml::Value::String(other.to_string()))
            .collect(),
        toml::Value::Boolean(on) => vec![toml::Value::Boolean(!on)],
        _ => Vec::new(),
    }
}

/// The two cases, each a class member of the matrix above, named for the record: a
/// `books = "paper"` state into a sampled controller (its ledger still holds the run's start:
/// +5.85 J one step later), and a constant-gain state into a bypass controller (its budget is the
/// run's start: β jumped to its cap, H_c rose by 8.19 J).
#[test]
fn regression_states_of_another_book_keeping_or_variant_are_refused() {
    let cases = [
        (Variant::Bypass, BookKeeping::Paper, Variant::Bypass, BookKeeping::Sampled, "books"),
        (Variant::ConstantGain, BookKeeping::Paper, Variant::Bypass, BookKeeping::Paper, "variant"),
    ];
    for (from_variant, from_books, to_variant, to_books, what) in cases {
        let mut source =
            Controller::new(panda(), Params { books: from_books, ..Params::default() }, from_variant).unwrap();
        let mut target = Controller::new(panda(), Params { books: to_books, ..Params::default() }, to_variant).unwrap();
        for k in 0..200 {
            let (q, dq) = input(k);
            source.step(&q, &dq).unwrap();
            target.step(&q, &dq).unwrap();
        }
        let before = target.state();
        let err = target.restore(&source.state()).unwrap_err();
        assert!(
            matches!(err, Error::Input { argument: "state", kind: InputErrorKind::OtherConfiguration { field, .. }, .. } if field == what),
            "{err:?}"
        );
        assert!(err.to_string().contains("`state`") && err.to_string().contains(what), "{err}");
        assert_eq!(target.state(), before);
    }
}

/// The bound `c` of the module docs for the largest `h λ` a period's substeps can have:
/// `max(dt, 1/λ) λ`.
fn overshoot_factor(rate: f64, dt: f64) -> f64 {
    let a = (dt * rate).max(1.0);
    a / (2.0 - a)
}

/// One of item 2's cases: still at `Q0` (`dq = 0`), with `wrench` (or the observer's estimate),
/// stepped with `periods`; every step must be accepted and both updates stay within their bounds.
fn check_held_still(params: &Params, wrench: Option<[f64; 6]>, periods: impl Fn(usize) -> f64, steps: usize) {
    let model = panda();
    let mut data = Data::new(&model);
    let gravity = *generalized_gravity(&model, &mut data, &VecN::from_column_slice(&Q0));
    let (Gain::Scalar(mass), Gain::Scalar(damping), Gain::Scalar(observer)) =
        (&params.virtual_mass, &params.virtual_damping, &params.observer_gain)
    else {
        panic!("scalar gains only here")
    };
    let admittance_c = overshoot_factor(damping / mass, params.dt);
    let observer_c = overshoot_factor(*observer, params.dt);
    let mut controller = Controller::new(model, params.clone(), Variant::Bypass).unwrap();
    let mut pulled = 0.0f64; // the largest |g − τ_prev| so far, per joint below
    let mut pull = VecN::zeros();
    for k in 0..steps {
        let previous_torque = if k == 0 { gravity } else { controller.state().previous_torque };
        pull = pull.zip_map(&(gravity - previous_torque), |a, b| a.max(b.abs()));
        pulled = pulled.max(pull.max());
        let period = periods(k);
        let report = match wrench {
            Some(w) => *controller
                .step_with_wrench_and_period(&Q0, &[0.0; DOF], &w, period)
                .unwrap_or_else(|e| panic!("step {k}: {e}")),
            None => *controller.step_with_period(&Q0, &[0.0; DOF], period).unwrap_or_else(|e| panic!("step {k}: {e}")),
        };
        let residual = controller.state().observer.residual;
        for i in 0..DOF {
            let bound = observer_c.max(1.0) * pull[i] * (1.0 + 1e-9) + 1e-9;
            assert!(residual[i].abs() <= bound, "step {k}: r[{i}] = {} beyond {bound}", residual[i]);
        }
        if let Some(w) = wrench {
            for (i, force) in w.iter().enumerate() {
                let bound = admittance_c.max(1.0) * (force / damping).abs() * (1.0 + 1e-9) + 1e-12;
                let v = report.desired_twist[i];
                assert!(v.abs() <= bound, "step {k}: v_d[{i}] = {v} beyond {bound}");
            }
        }
        assert!(report.torque.iter().all(|t| t.is_finite()));
    }
    assert!(pulled.is_finite());
}

/// Item 2's three cases (each failed before: `|v_d|` 1.4e153 and then `NumericalError`; a tank of
/// −7.1e5 J; `NumericalError` from step 268), and the class around them: periods up to 100 × dt,
/// alternating with the nominal one, with a measured wrench and with the observer's estimate.
#[test]
fn regression_long_periods_do_not_make_the_updates_diverge() {
    let wrench = Some([5.0, -3.0, 2.0, 0.2, -0.1, 0.3]);
    let damped = Params { virtual_damping: Gain::Scalar(30.0), ..Params::default() };
    check_held_still(&damped, wrench, |_| 0.1, 400);
    check_held_still(&damped, None, |_| 0.1, 400);
    let observer = Params { observer_gain: Gain::Scalar(100.0), ..Params::default() };
    check_held_still(&observer, None, |_| 0.05, 400);
    check_held_still(&observer, wrench, |_| 0.05, 400);
    let fast = Params { observer_gain: Gain::Scalar(1999.0), ..Params::default() };
    let alternating = |k: usize| if k % 2 == 0 { 0.1 } else { 0.001 };
    check_held_still(&fast, None, alternating, 600);
    check_held_still(&fast, wrench, alternating, 600);
    // Rates at and beyond 1/dt, the nominal update itself overshooting (dt λ in (1, 2)).
    for rate in [400.0, 999.0, 1000.0, 1500.0, 1990.0] {
        let params =
            Params { virtual_damping: Gain::Scalar(rate), observer_gain: Gain::Scalar(rate), ..Params::default() };
        for period in [0.0013, 0.01, 0.0999, 0.1] {
            check_held_still(&params, wrench, |k| if k % 3 == 0 { period } else { 0.001 }, 300);
        }
    }
}

/// Item 2 with `h λ ≤ 1` (the nominal dt no longer than `1/λ`): with the wrench held, each step
/// moves `v_d` towards `F/μ` per axis without passing it, whatever the period (the continuous
/// model's monotone approach); likewise the observer's `r` towards `g − τ_prev`.
#[test]
fn long_periods_never_overshoot() {
    let model = panda();
    let mut data = Data::new(&model);
    let gravity = *generalized_gravity(&model, &mut data, &VecN::from_column_slice(&Q0));
    let wrench = [4.0, -2.0, 1.0, 0.3, -0.2, 0.1];
    for (damping, observer) in [(10.0, 10.0), (300.0, 500.0), (999.0, 1000.0)] {
        let params = Params {
            virtual_damping: Gain::Scalar(damping),
            observer_gain: Gain::Scalar(observer),
            tank_initial: 1e6,
            tank_max: 1e6,
            ..Params::default()
        };
        let mut controller = Controller::new(model.clone(), params, Variant::Bypass).unwrap();
        controller.step_with_wrench(&Q0, &[0.0; DOF], &wrench).unwrap();
        for k in 0..200 {
            let before = controller.state();
            let period = [0.001, 0.1, 0.0371, 0.0025, 0.05][k % 5];
            let report = *controller.step_with_wrench_and_period(&Q0, &[0.0; DOF], &wrench, period).unwrap();
            assert_eq!(report.sigma, 1.0);
            for (i, force) in wrench.iter().enumerate() {
                let target = force / damping;
                let (was, now) = (before.admittance.twist[i] - target, report.desired_twist[i] - target);
                let slack = 1e-12 * target.abs();
                assert!(approaches(was, now, slack), "μ {damping}, step {k}, axis {i}: {was} → {now}");
            }
            let after = controller.state().observer.residual;
            for i in 0..DOF {
                let target = gravity[i] - before.previous_torque[i];
                let (was, now) = (before.observer.residual[i] - target, after[i] - target);
                let slack = 1e-9 * (target.abs() + 1.0);
                assert!(approaches(was, now, slack), "K_O {observer}, step {k}, joint {i}: {was} → {now}");
            }
        }
    }
}

/// Whether a distance to the target went from `was` to `now` without passing the target or
/// growing (to `slack`, the rounding).
fn approaches(was: f64, now: f64, slack: f64) -> bool {
    now.abs() <= slack || (was * now >= 0.0 && now.abs() <= was.abs() + slack)
}

/// Item 2: a measured period equal to `dt` is bit for bit the plain step, also where the nominal
/// update itself overshoots (`dt λ` in (1, 2), where a period's substeps are `dt` long).
#[test]
fn the_nominal_period_is_the_plain_step_at_any_stable_gain() {
    for rate in [10.0, 999.0, 1000.0, 1001.0, 1999.0] {
        for books in BookKeeping::ALL {
            let params = Params {
                virtual_damping: Gain::Scalar(rate),
                observer_gain: Gain::Scalar(rate),
                books,
                ..Params::default()
            };
            let mut plain = Controller::new(panda(), params.clone(), Variant::Bypass).unwrap();
            let mut timed = Controller::new(panda(), params.clone(), Variant::Bypass).unwrap();
            for k in 0..100 {
                let (q, dq) = input(k);
                let a = *plain.step(&q, &dq).unwrap();
                let b = *timed.step_with_period(&q, &dq, params.dt).unwrap();
                assert!(bit_identical(&a, &b), "rate {rate}, step {k}");
            }
        }
    }
}
