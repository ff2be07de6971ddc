//! The energy books alone (spec §5): `adaptive_gain`, `tank_share`, `implicit_tank_share` (§5c), `tank_valve`, `flow_valve`
//! and `Books::update` on arbitrary scalars, with the invariants as assertions. Inputs outside
//! the domain the controller can produce (non-finite, β_max ≤ 0, E_t,max ≤ 0, dt ≤ 0, α ∉
//! [0, 1]) must not panic; the invariants are asserted on the domain.
#![no_main]

#[path = "common.rs"]
mod common;
// The spec's books (tests/common/books_oracle.rs of nsb-core), shared with the proptest.
#[path = "../../crates/nsb-core/tests/common/books_oracle.rs"]
mod books_oracle;

use arbitrary::Arbitrary;
use books_oracle::{formed_deltas, implicit_share_by_bisection, implicit_share_tolerance, EdgeRules, SpecPowers};
use common::Num;
use libfuzzer_sys::fuzz_target;
use nsb_core::books::{self, Books, Variant};

#[derive(Arbitrary, Debug)]
struct Input {
    constant_gain: bool,
    w1: Num,
    budget: Num,
    previous_beta: Num,
    beta_max: Num,
    tank: Num,
    tank_max: Num,
    dt: Num,
    powers: [Num; 9],
    /// Use this α instead of `tank_share`'s (still within [0, 1] for the identity).
    alpha: Option<u16>,
}

fuzz_target!(|input: Input| {
    let variant = if input.constant_gain { Variant::ConstantGain } else { Variant::Bypass };
    let (w1, budget, previous_beta, beta_max) =
        (input.w1.get(), input.budget.get(), input.previous_beta.get(), input.beta_max.get());
    let (tank, tank_max, dt) = (input.tank.get(), input.tank_max.get(), input.dt.get());
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());

    // σ and ψ are 0 or 1, 1 exactly when the argument is > 0.
    assert_eq!(books::tank_valve(tank), if tank > 0.0 { 1.0 } else { 0.0 });
    assert_eq!(books::flow_valve(previous_beta), if previous_beta > 0.0 { 1.0 } else { 0.0 });

    // β rule (eq. 19).
    let update = variant.beta_rule(w1, budget, previous_beta, beta_max);
    let in_domain = finite(&[w1, budget, previous_beta, beta_max]) && beta_max > 0.0 && w1 >= 0.0;
    if in_domain {
        match variant {
            Variant::ConstantGain => {
                assert_eq!(update.beta, 1.0);
                assert_eq!(update.budget.to_bits(), budget.to_bits(), "the baseline's β rule touched w2");
            }
            Variant::Bypass => {
                assert!((0.0..=beta_max).contains(&update.beta), "β = {} ∉ [0, {beta_max}]", update.beta);
                // The cap only removes energy; otherwise w2 is untouched.
                if update.capped {
                    assert!(update.budget <= budget * (1.0 + 1e-12), "cap raised w2 {budget} → {}", update.budget);
                    assert_eq!(update.beta, beta_max);
                } else {
                    assert_eq!(update.budget.to_bits(), budget.to_bits());
                }
                assert_eq!(update.w1_zero, w1 == 0.0);
                if w1 > 0.0 && !update.capped && budget >= 0.0 {
                    let expected = (budget / w1).sqrt();
                    assert!(
                        (update.beta - expected).abs() <= 1e-12 * expected.max(1e-300),
                        "β = {} vs {expected}",
                        update.beta
                    );
                }
            }
        }
    }

    // α (eq. 15) ∈ [0, 1] for β ≥ 0 and a positive capacity, whatever the tank holds.
    let beta = if update.beta.is_finite() && update.beta >= 0.0 { update.beta } else { 0.0 };
    let alpha_rule = books::tank_share(beta, tank, tank_max);
    if finite(&[tank, tank_max]) && tank_max > 0.0 {
        assert!((0.0..=1.0).contains(&alpha_rule), "α({beta}, {tank}, {tank_max}) = {alpha_rule}");
    }
    let alpha = match (variant, input.alpha) {
        (Variant::ConstantGain, _) => 1.0,
        (_, Some(a)) => a as f64 / u16::MAX as f64,
        (_, None) => alpha_rule,
    };

    // Books::update.
    let p: Vec<f64> = input.powers.iter().map(|n| n.get()).collect();
    let spec = SpecPowers::from_numbers(&p);

    // The implicit α (spec §5c): never panics; on the controller's domain in [0, 1] and the root
    // of its equation (the bisection oracle), within magnitudes where a bisection of rounded
    // values can tell.
    let (bypass, dissipation) = (spec.b, spec.d_adm + spec.d_pi);
    let implicit =
        books::implicit_tank_share(beta, w1, update.budget, bypass, dissipation, dt, tank, tank_max, beta_max);
    let moderate = |v: f64| v.abs() <= 1e6;
    let implicit_domain = finite(&[w1, update.budget, bypass, dissipation, dt, tank, tank_max, beta_max])
        && tank_max > 0.0
        && dt > 0.0
        && beta_max > 0.0
        && beta <= beta_max
        && w1 >= 0.0
        && dissipation >= 0.0;
    if implicit_domain {
        assert!((0.0..=1.0).contains(&implicit), "implicit α = {implicit}");
        let scales = [w1, update.budget, bypass, dissipation, tank, tank_max, beta_max].iter().all(|&v| moderate(v));
        // A tank level near the subnormal range puts β* there too, and α = β*/(β* + L) is then
        // only as precise as a ratio of subnormals (findings: L = 5e-324 gave 2/3 for 0.718).
        let level = tank.max(0.0) / tank_max;
        // β_max as `Params::resolve` accepts it (a finding: β_max = 5.3e-319 put the capped α at
        // 2.9e-154, below what the bisection then resolved).
        let resolvable = (w1 == 0.0 || w1 >= 1e-6)
            && (nsb_core::params::PARAM_MIN..=nsb_core::params::PARAM_MAX).contains(&beta_max)
            && tank_max >= 1e-6
            && (1e-6..=1.0).contains(&dt)
            && (level == 0.0 || level >= 1e-250);
        if scales && resolvable {
            let oracle =
                implicit_share_by_bisection(beta, w1, update.budget, bypass, dissipation, dt, tank, tank_max, beta_max);
            let tolerance =
                implicit_share_tolerance(oracle, w1, update.budget, bypass, dissipation, dt, tank, tank_max);
            assert!(
                (implicit - oracle).abs() <= tolerance,
                "implicit α = {implicit}, bisection {oracle} at β {beta:e}, w1 {w1:e}, w2 {:e}, B {bypass:e}, D {dissipation:e}, dt {dt:e}, E_t {tank:e} of {tank_max:e}, β_max {beta_max:e}",
                update.budget
            );
        }
    }

    let start_budget = if budget.is_finite() { budget.max(0.0) } else { budget };
    let mut b = Books { tank_energy: tank, budget: start_budget };
    let rules = b.update(variant, &spec.to_powers(), alpha, tank_max, dt);
    // The step's period is at most MAX_PERIOD_RATIO × DT_MAX = 10 s (a finding: dt = f64::MAX times
    // subnormal powers formed the deltas' signs differently in the two orders).
    let period_max = nsb_core::MAX_PERIOD_RATIO * nsb_core::params::DT_MAX;
    let domain = finite(&p)
        && finite(&[tank, tank_max, dt, start_budget, alpha])
        && tank_max > 0.0
        && dt > 0.0
        && dt <= period_max;
    if !domain {
        return;
    }
    // The deltas of spec §5, from the spec's coefficients (books_oracle), not from books.rs.
    let (d_tank, d_budget, formed_scale) = formed_deltas(variant, &spec, alpha, dt);
    if !finite(&[d_tank, d_budget, formed_scale, b.tank_energy, b.budget]) {
        return; // overflowed: the controller rejects such a step (state unchanged)
    }
    assert!(b.budget >= 0.0, "w2 = {} after update", b.budget);
    if tank <= tank_max {
        assert!(b.tank_energy <= tank_max, "E_t {tank} → {} > E_t,max {tank_max}", b.tank_energy);
    }
    if tank >= tank_max {
        assert!(b.tank_energy <= tank, "a full tank rose: {tank} → {}", b.tank_energy);
    }
    // Edge rules: a deficit of w2 comes from the tank; of a charge, the part that would leave the
    // tank above capacity at the end of the step is refused (spec §5 with books.rs's reading).
    let edge = EdgeRules::new(tank, tank_max, start_budget, d_tank, d_budget);
    let refused = edge.refused();
    // Bookkeeping identity: Δ(E_t + w2) = ΔE_t + Δw2 − refused (the deficit only moves energy).
    let change = (b.tank_energy + b.budget) - (tank + start_budget);
    let expected = d_tank + d_budget - refused;
    if !finite(&[change, expected]) {
        return; // the sum of the storages overflowed
    }
    // Plus one attojoule absolute: with every storage below ~1e-11 J the relative scale drops
    // below the rounding of the deltas' intermediate products (findings of 4.9e-24 and 9.9e-24 J,
    // a few ulps of 1e-8 J terms; inputs in fuzz/regressions/), far below any energy that matters.
    let scale = 1e-12
        * (tank.abs() + start_budget + tank_max + d_tank.abs() + d_budget.abs() + b.tank_energy.abs() + formed_scale)
        + 1e-18;
    // The oracle forms the deltas in another order: its signs agree except within rounding.
    assert!(
        rules.budget_empty == (start_budget + d_budget < 0.0) || (start_budget + d_budget).abs() <= scale,
        "budget_empty {} vs w2 + Δw2 = {:e} (w2 {start_budget:e}, Δw2 {d_budget:e}, scale {scale:e}, powers {p:?}, α {alpha}, dt {dt:e})",
        rules.budget_empty,
        start_budget + d_budget
    );
    assert!(
        (change - expected).abs() <= scale,
        "Δ(E_t + w2) = {change:e}, formed {d_tank:e} + {d_budget:e} − refused {refused:e} = {expected:e}"
    );
    // Tank full only on a charge that does not fit. A charge within rounding of zero may have
    // either sign in the two formations (regressions/books-infinite-excess: the oracle's ΔE_t
    // is exactly 0, books.rs's a subnormal charge into a tank above its 5e-324 J capacity,
    // refused): the oracle then has no excess (−inf), and the refusal is below `scale`.
    if rules.tank_full {
        assert!(
            edge.excess >= -scale || (tank_max - tank).abs() <= scale || d_tank.abs() <= scale,
            "tank full, excess {:e}",
            edge.excess
        );
    }
});
