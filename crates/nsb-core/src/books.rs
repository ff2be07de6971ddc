//! The energy books (spec §5, paper eq. 11–24): the tank `E_t`, the null-space budget `w2`,
//! the adaptive gain β and the coefficients α, σ, ψ, with their edge rules.
//!
//! These are pure functions of a few scalars, so that they can be fuzzed and property-tested
//! alone; [`crate::controller`] calls them in the order of spec §4.

/// Which controller the books are kept for; its list and names are in [`crate::variant`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Variant {
    /// The paper's controller: β adapts so the null space absorbs the flow-determined power.
    #[default]
    Bypass,
    /// The paper's baseline: β = 1, the tank pays for everything (eq. 24).
    #[cfg_attr(feature = "serde", serde(rename = "constant", alias = "constant_gain"))]
    ConstantGain,
}

/// `σ`, eq. 16: the tank valve, 1 while `E_t > 0`.
#[inline]
pub fn tank_valve(tank_energy: f64) -> f64 {
    if tank_energy > 0.0 {
        1.0
    } else {
        0.0
    }
}

/// `ψ`, eq. 21: 1 while `β > 0`.
#[inline]
pub fn flow_valve(beta: f64) -> f64 {
    if beta > 0.0 {
        1.0
    } else {
        0.0
    }
}

/// `α = β / (β + E_t/E_t,max)`, eq. 15: the share of the dissipated power that charges the
/// tank (the rest refills `w2`). `α = ½` when both terms are zero. A negative tank level
/// (possible by one step's draw, spec §5) counts as empty here, which keeps `α ∈ [0, 1]` and
/// sends all dissipation to the tank.
#[inline]
pub fn tank_share(beta: f64, tank_energy: f64, tank_max: f64) -> f64 {
    let level = (tank_energy / tank_max).max(0.0);
    let denominator = beta + level;
    if denominator > 0.0 {
        beta / denominator
    } else {
        0.5
    }
}

/// The outcome of the β rule (eq. 19).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BetaUpdate {
    /// `β ∈ [0, β_max]`.
    pub beta: f64,
    /// `w2`, lowered to `β_max² w1` when β was capped.
    pub budget: f64,
    /// β hit `β_max` (the excess of `w2` was dropped, which only removes energy).
    pub capped: bool,
    /// `w1 = 0`: β kept its previous value.
    pub w1_zero: bool,
}

/// `β = √(w2/w1)` (eq. 19) with the spec's edge rules: capped at `β_max` (then `w2 = β_max² w1`),
/// and the previous β kept when `w1 = 0`. The constant-gain controller always has `β = 1`.
#[inline]
pub fn adaptive_gain(variant: Variant, w1: f64, budget: f64, previous_beta: f64, beta_max: f64) -> BetaUpdate {
    if variant == Variant::ConstantGain {
        return BetaUpdate { beta: 1.0, budget, capped: false, w1_zero: false };
    }
    // `w1 <= 0` or NaN: nothing to divide by.
    if w1.is_nan() || w1 <= 0.0 {
        // The kept β is clamped to [0, β_max]: the initial β = 1 (spec §3) exceeds a β_max < 1
        // when the run starts at q_d, and a restored state may carry any β.
        return BetaUpdate { beta: previous_beta.max(0.0).min(beta_max), budget, capped: false, w1_zero: true };
    }
    let beta = (budget.max(0.0) / w1).sqrt();
    if beta > beta_max {
        // β_max (β_max w1), not β_max² w1: β_max² overflows for β_max > 1.3e154 while the
        // product does not; and the cap never raises w2 (rounding).
        let budget = (beta_max * (beta_max * w1)).min(budget);
        BetaUpdate { beta: beta_max, budget, capped: true, w1_zero: false }
    } else {
        BetaUpdate { beta, budget, capped: false, w1_zero: false }
    }
}

/// The powers of one step (spec §5), W.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Powers {
    /// `P_a = dxᵀ σF_a`: task wrench into the robot.
    pub task: f64,
    /// `P_n = (N dq)(Z σF_n)`: null-space force into the robot.
    pub nullspace: f64,
    /// `P_e = v_dᵀ σF_e`: measured force into the virtual model.
    pub external: f64,
    /// `B = dx̃ᵀ K_ai x̃ + D_pi`: flow-determined power of the velocity-PI (`Ė_b`).
    pub bypass: f64,
    /// `D_adm = v_dᵀ μ̄ v_d`: admittance damping.
    pub admittance_dissipation: f64,
    /// `D_pi = ψ dx̃ᵀ K_ap dx̃`: velocity-PI damping.
    pub pi_dissipation: f64,
    /// `dx̃ᵀ K_ai x̃`, the part of `B` the constant-gain controller charges to the tank.
    pub pi_spring: f64,
    /// `β dqᵀ K_np q̃`, the null-space spring power of the constant-gain controller (eq. 24).
    pub nullspace_spring: f64,
    /// `dqᵀ(τ_clipped − τ)`: the power the limits added (charged to the tank).
    pub clipping: f64,
}

impl Powers {
    /// `D = D_adm + D_pi` (`−Ė_c`).
    #[inline]
    pub fn dissipation(&self) -> f64 {
        self.admittance_dissipation + self.pi_dissipation
    }
}

/// The stored energies the books keep.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Books {
    /// `E_t`, J.
    pub tank_energy: f64,
    /// `w2` (eq. 20b), J.
    pub budget: f64,
}

/// Which edge rule of spec §5 fired in [`Books::update`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BookRules {
    /// The tank was full and refused (part of) a charge.
    pub tank_full: bool,
    /// `w2` would have gone negative; the deficit was taken from the tank.
    pub budget_empty: bool,
}

impl Books {
    /// One update of the books (spec §5), from this step's powers; `alpha` and the σ behind
    /// `powers` use `E_t` before this update.
    ///
    /// Bypass (eq. 13, 15, 20b): `ΔE_t = dt(−(P_a + P_n + P_e) + αD)`, `Δw2 = dt(−B + (1 − α)D)`.
    /// Constant gain (eq. 24): `ΔE_t = dt(−(P_a + P_n + P_e) + D_adm − dx̃ᵀK_ai x̃ + β dqᵀK_np q̃)`.
    /// Both: `ΔE_t −= dt dqᵀ(τ_clipped − τ)`.
    ///
    /// Edge rules: if `w2 + Δw2 < 0`, that deficit is taken from `E_t` and `w2 = 0`; a full
    /// tank refuses charge but never a draw — a choice where the spec is terse: a charge is
    /// refused in the part that would leave `E_t` above `E_t,max` at the end of the step, the
    /// deficit included (so `E_t ≤ E_t,max` always, and a charge that only covers this step's
    /// deficit is never lost; the spec's rule "refuse when `E_t ≥ E_t,max`" is the case of no
    /// room at all). Judging the room before the deficit, as a literal reading of the spec's
    /// order would, dropped energy from a tank that was not full (even from a negative one).
    pub fn update(&mut self, variant: Variant, powers: &Powers, alpha: f64, tank_max: f64, dt: f64) -> BookRules {
        let mut rules = BookRules::default();
        let exchange = powers.task + powers.nullspace + powers.external;
        let (mut tank_delta, budget_delta) = match variant {
            Variant::Bypass => (
                dt * (-exchange + alpha * powers.dissipation()),
                dt * (-powers.bypass + (1.0 - alpha) * powers.dissipation()),
            ),
            Variant::ConstantGain => {
                (dt * (-exchange + powers.admittance_dissipation - powers.pi_spring + powers.nullspace_spring), 0.0)
            }
        };
        tank_delta -= dt * powers.clipping;

        // Budget empty: a negative `w2 + Δw2` is taken from the tank and `w2 = 0`.
        let budget = self.budget + budget_delta;
        let deficit = if budget < 0.0 {
            rules.budget_empty = true;
            self.budget = 0.0;
            budget
        } else {
            self.budget = budget;
            0.0
        };

        // Tank full: a charge is refused in the part that would leave `E_t` above `E_t,max` at
        // the end of this step, i.e. after the deficit has been taken; a draw never is.
        if tank_delta > 0.0 {
            let room = (tank_max - self.tank_energy).max(0.0);
            let excess = tank_delta + deficit - room;
            if excess > 0.0 {
                tank_delta -= excess; // = room − deficit ≥ 0
                rules.tank_full = true;
            }
        }
        let before = self.tank_energy;
        self.tank_energy += tank_delta + deficit;
        // `E_t + (E_t,max − E_t)` can round one ulp above `E_t,max`; a charge never lifts E_t
        // above the capacity (nor above where it already was).
        if tank_delta + deficit > 0.0 && self.tank_energy > tank_max {
            self.tank_energy = tank_max.max(before);
        }
        rules
    }
}
