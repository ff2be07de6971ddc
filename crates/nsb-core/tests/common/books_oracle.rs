//! An oracle for `Books::update`, written from spec §5 (docs/spec/controller.md) and not from
//! books.rs: the deltas are read off the spec's text as a table of coefficients (how much of
//! each named power goes into `E_t` and into `w2`), and the edge rules as the spec (with the
//! tank-full reading books.rs documents) states them. Shared by the proptest
//! (`tests/properties.rs`) and the fuzz target (`fuzz/fuzz_targets/books.rs`), which include this
//! file by path.
#![allow(dead_code)]

use nsb_core::books::{Powers, Variant};

/// The powers of one step, named as in spec §5's table, W.
#[derive(Debug, Clone, Copy)]
pub struct SpecPowers {
    /// `P_a = dxᵀ σF_a`.
    pub p_a: f64,
    /// `P_n = (N dq)(Z σF_n)`.
    pub p_n: f64,
    /// `P_e = v_dᵀ σF_e`.
    pub p_e: f64,
    /// `B = dx̃ᵀ K_ai x̃ + D_pi`.
    pub b: f64,
    /// `D_adm = v_dᵀ μ̄ v_d ≥ 0`.
    pub d_adm: f64,
    /// `D_pi = ψ dx̃ᵀ K_ap dx̃ ≥ 0`.
    pub d_pi: f64,
    /// `dx̃ᵀ K_ai x̃` (eq. 24).
    pub task_spring: f64,
    /// `β dqᵀ K_np q̃` (eq. 24).
    pub nullspace_spring: f64,
    /// `dqᵀ(τ_clipped − τ_unclipped)` (step 9).
    pub clipping: f64,
}

impl SpecPowers {
    /// Nine arbitrary numbers as the spec's powers (the two dissipations made non-negative).
    pub fn from_numbers(p: &[f64]) -> SpecPowers {
        SpecPowers {
            p_a: p[0],
            p_n: p[1],
            p_e: p[2],
            b: p[3],
            d_adm: p[4].abs(),
            d_pi: p[5].abs(),
            task_spring: p[6],
            nullspace_spring: p[7],
            clipping: p[8],
        }
    }

    /// The same powers as the code under test takes them.
    pub fn to_powers(self) -> Powers {
        Powers {
            task: self.p_a,
            nullspace: self.p_n,
            external: self.p_e,
            bypass: self.b,
            admittance_dissipation: self.d_adm,
            pi_dissipation: self.d_pi,
            pi_spring: self.task_spring,
            nullspace_spring: self.nullspace_spring,
            clipping: self.clipping,
            ..Powers::default()
        }
    }

    fn in_order(&self) -> [f64; 9] {
        [
            self.p_a,
            self.p_n,
            self.p_e,
            self.b,
            self.d_adm,
            self.d_pi,
            self.task_spring,
            self.nullspace_spring,
            self.clipping,
        ]
    }
}

/// Spec §5's coefficients of `[P_a, P_n, P_e, B, D_adm, D_pi, dx̃ᵀK_ai x̃, β dqᵀK_np q̃, clipping]`
/// in `ΔE_t / dt` and `Δw2 / dt`, before the edge rules.
pub fn coefficients(variant: Variant, alpha: f64) -> ([f64; 9], [f64; 9]) {
    match variant {
        // ΔE_t = dt(−(P_a + P_n + P_e) + αD) − dt·clip,  Δw2 = dt(−B + (1 − α)D),  D = D_adm + D_pi.
        Variant::Bypass => (
            [-1.0, -1.0, -1.0, 0.0, alpha, alpha, 0.0, 0.0, -1.0],
            [0.0, 0.0, 0.0, -1.0, 1.0 - alpha, 1.0 - alpha, 0.0, 0.0, 0.0],
        ),
        // ΔE_t = dt(−(P_a + P_n + P_e) + D_adm − dx̃ᵀK_ai x̃ + β dqᵀK_np q̃) − dt·clip; w2 unused.
        Variant::ConstantGain => ([-1.0, -1.0, -1.0, 0.0, 1.0, 0.0, -1.0, 1.0, -1.0], [0.0; 9]),
    }
}

/// `(ΔE_t, Δw2)` formed from the spec's coefficients, before the edge rules, and the rounding
/// scale of forming them (`dt Σ |c_i p_i|`: the implementation may add the same terms in another
/// order, so the two agree to a few ulps of that, not of the result).
pub fn formed_deltas(variant: Variant, powers: &SpecPowers, alpha: f64, dt: f64) -> (f64, f64, f64) {
    let (tank, budget) = coefficients(variant, alpha);
    let p = powers.in_order();
    let dot = |c: &[f64; 9]| c.iter().zip(&p).map(|(c, p)| c * p).sum::<f64>();
    let magnitude = |c: &[f64; 9]| c.iter().zip(&p).map(|(c, p)| (c * p).abs()).sum::<f64>();
    (dt * dot(&tank), dt * dot(&budget), dt * (magnitude(&tank) + magnitude(&budget)))
}

/// The edge rules of spec §5 on formed deltas, with the tank-full reading books.rs documents.
#[derive(Debug, Clone, Copy)]
pub struct EdgeRules {
    /// A negative `w2 + Δw2`: taken from the tank, and `w2 = 0` (else 0).
    pub deficit: f64,
    /// Of a charge (`ΔE_t > 0`), how far `E_t + ΔE_t + deficit` would end above `E_t,max`
    /// (`E_t,max` counted from `max(E_t, ...)`: room is never negative); negative when it fits,
    /// `-inf` for a draw.
    pub excess: f64,
}

impl EdgeRules {
    /// The rules for a step from `tank`, `budget` with the formed deltas.
    pub fn new(tank: f64, tank_max: f64, budget: f64, d_tank: f64, d_budget: f64) -> EdgeRules {
        let deficit = (budget + d_budget).min(0.0);
        let excess = if d_tank > 0.0 { d_tank + deficit - (tank_max - tank).max(0.0) } else { f64::NEG_INFINITY };
        EdgeRules { deficit, excess }
    }

    /// The energy the tank-full rule refuses.
    pub fn refused(&self) -> f64 {
        self.excess.max(0.0)
    }
}

/// Spec §5c's implicit `α`, from its definition and by another method than books.rs (which
/// solves a cubic by Newton's method): bisection of `h(α) = α − share(β(w2'(α)))` over `[0, 1]`,
/// with `w2'(α) = budget + dt(−B + (1 − α)D)`, `β(w) = min(√(max(w, 0)/w1), β_max)` (eq. 19) and
/// `share(β) = β/(β + L)`, `L = max(E_t, 0)/E_t,max`, ½ when both are 0 (eq. 15). `h` rises with
/// α, so the bisection ends at its one sign change. With `w1 ≤ 0` β is the kept `beta`. With
/// `L = 0` (no bisection: share is 1 for every β > 0) α is 1 if the budget before the split,
/// `w2'(0)`, is positive, else ½.
#[allow(clippy::too_many_arguments)]
pub fn implicit_share_by_bisection(
    beta: f64,
    w1: f64,
    budget: f64,
    bypass: f64,
    dissipation: f64,
    dt: f64,
    tank: f64,
    tank_max: f64,
    beta_max: f64,
) -> f64 {
    let level = tank.max(0.0) / tank_max;
    let share = |b: f64| if b == 0.0 && level == 0.0 { 0.5 } else { b / (b + level) };
    if w1 <= 0.0 {
        return share(beta);
    }
    if level == 0.0 {
        return if budget + dt * (dissipation - bypass) > 0.0 { 1.0 } else { 0.5 };
    }
    let beta_at = |w: f64| (w.max(0.0) / w1).sqrt().min(beta_max);
    let h = |alpha: f64| alpha - share(beta_at(budget + dt * (-bypass + (1.0 - alpha) * dissipation)));
    if h(0.0) >= 0.0 {
        return 0.0;
    }
    // Halved until no float lies between the ends (at most ~1,100 halvings: down to the
    // subnormals, where α may lie when the budget is near them).
    let (mut low, mut high) = (0.0f64, 1.0f64);
    for _ in 0..1100 {
        let middle = 0.5 * (low + high);
        if middle <= low || middle >= high {
            break;
        }
        if h(middle) < 0.0 {
            low = middle;
        } else {
            high = middle;
        }
    }
    0.5 * (low + high)
}

/// How far two correct evaluations of §5c's α may differ: 1e-9, plus what rounding of the budget
/// `w2' = budget + dt(−B + (1 − α)D)` (a few ulps of its largest term, `S = |w2| + dt(|B| + |D|)`,
/// under cancellation) moves α by, `8 ε S |dα/dw2'|` with `dα/dw2' = L/(β + L)² · 1/(2 β w1)`
/// at the oracle's α (`β = αL/(1 − α)`). Unbounded (any α in [0, 1]) where that β is 0 or the
/// slope overflows (a subnormal β).
#[allow(clippy::too_many_arguments)]
pub fn implicit_share_tolerance(
    alpha: f64,
    w1: f64,
    budget: f64,
    bypass: f64,
    dissipation: f64,
    dt: f64,
    tank: f64,
    tank_max: f64,
) -> f64 {
    let level = tank.max(0.0) / tank_max;
    if w1 <= 0.0 || level == 0.0 || alpha >= 1.0 {
        return 1e-9;
    }
    let beta = alpha * level / (1.0 - alpha);
    if beta <= 0.0 {
        return 1.0;
    }
    let scale = budget.abs() + dt * (bypass.abs() + dissipation.abs());
    let slope = level / ((beta + level) * (beta + level)) / (2.0 * beta * w1);
    if !slope.is_finite() {
        return 1.0;
    }
    1e-9 + 8.0 * f64::EPSILON * scale * slope
}
