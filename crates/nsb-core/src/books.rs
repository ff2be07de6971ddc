//! The energy books (spec §5, paper eq. 11–24): the tank `E_t`, the null-space budget `w2`,
//! the adaptive gain β and the coefficients α, σ, ψ, with their edge rules.
//!
//! These are pure functions of a few scalars, so that they can be fuzzed and property-tested
//! alone; [`crate::controller`] calls them in the order of spec §4. Two ways to keep them
//! ([`BookKeeping`]): the paper's ([`Books::update`]) and the exact sampled-data books
//! ([`Books::update_sampled`], with the [`Ledger`] they carry between steps).

use crate::model::VecN;

pub use crate::variant::Variant;

use crate::admittance::TaskErrors;
use crate::model::Vec6;
use crate::params::Gains;
use crate::torque::{Forces, Torques};

/// How the energy books are kept (the parameter `books`, spec §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum BookKeeping {
    /// The paper's books (eq. 11–24): each power times the period (rectangle rule). Passive in
    /// continuous time; in the sampled loop they leak what the held torque does beyond the
    /// rectangle rule (spec §5b).
    Paper,
    /// Exact discrete-time books: `H_c` changes by exactly `−e_{k−1}`, the energy the held torque
    /// delivered over the last period, `e_{k−1} = τ_{k−1}ᵀ(q_k − q_{k−1}) − (U(q_k) − U(q_{k−1}))`,
    /// less what a full tank refuses; the tank is the closing entry `E_t = H_c − T_adm − V_pi − V_n`.
    /// The default.
    #[default]
    Sampled,
}

impl BookKeeping {
    /// Every value, the default first.
    pub const ALL: [BookKeeping; 2] = [BookKeeping::Sampled, BookKeeping::Paper];

    /// The parameter's value names, as in TOML and Python (serde's `snake_case` of the cases).
    pub const NAMES: [&'static str; 2] = [BookKeeping::ALL[0].name(), BookKeeping::ALL[1].name()];

    /// The value named `name` ([`BookKeeping::NAMES`]).
    pub fn from_name(name: &str) -> Option<Self> {
        BookKeeping::ALL.into_iter().find(|v| v.name() == name)
    }

    /// This value's name.
    pub const fn name(self) -> &'static str {
        match self {
            BookKeeping::Paper => "paper",
            BookKeeping::Sampled => "sampled",
        }
    }
}

/// How `α`, the tank's share of the dissipated power (eq. 15), is evaluated (the parameter
/// `tank_share`, spec §5c). Either way `ΔE_t + Δw2` does not depend on `α`, so the choice moves
/// energy between the tank and the budget and never changes what the books hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum TankShare {
    /// The paper's: eq. 15 at this step's β, `α = β_k / (β_k + E_t/E_t,max)` (explicit Euler of
    /// the budget). When the budget is small the recursion `w2 → β → α → w2` is stiff, and at
    /// 1 kHz it can overshoot into a two-step cycle (β alternating between 0 and ~0.2, ψ switching
    /// the damping off and on every other step; spec §5c).
    #[default]
    Paper,
    /// Eq. 15 at the β that this step's own budget update gives (backward Euler of the budget):
    /// the `α ∈ [0, 1]` with `α = share(β(w2 + dt(−B + (1 − α)D)))` ([`implicit_tank_share`]).
    /// The budget then settles where `Δw2 = 0` without overshooting.
    Implicit,
}

impl TankShare {
    /// Every value, the default first.
    pub const ALL: [TankShare; 2] = [TankShare::Paper, TankShare::Implicit];

    /// The parameter's value names, as in TOML and Python (serde's `snake_case` of the cases).
    pub const NAMES: [&'static str; 2] = [TankShare::ALL[0].name(), TankShare::ALL[1].name()];

    /// The value named `name` ([`TankShare::NAMES`]).
    pub fn from_name(name: &str) -> Option<Self> {
        TankShare::ALL.into_iter().find(|v| v.name() == name)
    }

    /// This value's name.
    pub const fn name(self) -> &'static str {
        match self {
            TankShare::Paper => "paper",
            TankShare::Implicit => "implicit",
        }
    }
}

/// What the sampled books carry from one step to the next: the last step's `q`, `U(q)` and
/// `H_c` (spec §5b).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Ledger {
    /// `q_{k−1}`, rad.
    pub previous_q: VecN,
    /// `U(q_{k−1})`, the gravitational potential there, J.
    pub previous_potential: f64,
    /// `H_c(k−1)`, the controller's energy after the last step (before any step: `E_t,init + w1`), J.
    pub controller_energy: f64,
}

impl Ledger {
    /// The ledger of a run that starts at `q` with potential `potential` and energy `controller_energy`.
    pub fn start(q: &VecN, potential: f64, controller_energy: f64) -> Self {
        Ledger { previous_q: *q, previous_potential: potential, controller_energy }
    }

    /// `e_{k−1} = τ_{k−1}ᵀ(q_k − q_{k−1}) − (U(q_k) − U(q_{k−1}))`: the energy the torque
    /// `previous_torque`, held from the last step to this one, delivered to the robot. Exact for
    /// any robot and any motion, since a held generalised force does work `τᵀΔq`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn delivered(&self, previous_torque: &VecN, q: &VecN, potential: f64) -> f64 {
        previous_torque.dot(&(q - self.previous_q)) - (potential - self.previous_potential)
    }

    /// Whether every field is finite (a restored state must be).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn is_finite(&self) -> bool {
        self.previous_q.iter().all(|v| v.is_finite())
            && self.previous_potential.is_finite()
            && self.controller_energy.is_finite()
    }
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

/// The most Newton steps [`implicit_tank_share`] takes: a bound only, since from its start it
/// falls monotonically onto the root and stops when a step no longer falls (2–11 steps, 2–5 in
/// 95 % of 72,000 random cases over the property test's ranges).
const IMPLICIT_SHARE_MAX_STEPS: usize = 128;

/// `α` of [`TankShare::Implicit`] (spec §5c): the `α ∈ [0, 1]` for which eq. 15 holds at the β
/// (eq. 19, with `w1 = error_energy` and the cap `beta_max`) of the budget this step's update
/// leaves, `w2' = budget + dt(−B + (1 − α)D)`, with `B = bypass` and `D = dissipation`.
///
/// `h(α) = α − share(β(w2'(α)))` increases with α (a larger α leaves less budget, hence a smaller
/// β and share), so the root is unique. With `L = E_t/E_t,max > 0` (`tank_energy`, clamped at
/// 0 like eq. 15) and `c = w2'(0) > 0`, `a = dt D`, it is the positive root of
/// `p(β) = w1 β³ + w1 L β² + (a − c) β − c L` (from `β² w1 = c − aβ/(β + L)`), which is convex
/// for β ≥ 0 with `p(0) < 0 ≤ p(√(c/w1))`: Newton from the right end falls monotonically onto
/// it (a step that rounding carries past it comes back from the left). It is solved in units of
/// `√(c/w1)`, where no term underflows for a budget near the subnormal range; where `a/c`
/// overflows, α is `c/a`. The other cases in
/// closed form: `c ≤ 0` (the budget empties even with `α = 0`) gives 0; a capped β gives
/// `β_max / (β_max + L)`; an empty tank (`L = 0`), where share is 1 for every
/// β > 0 and ½ at β = 0, gives 1 while `c > 0` and ½ otherwise (`h` jumps where the budget runs
/// out, at `α = c/a`, and has no root there; this takes eq. 15's value on either side). With
/// `w1 = 0` β does not depend on the budget (eq. 19's edge rule keeps the last β), nor does
/// this α: it is eq. 15 at `beta`. A non-finite or negative input gives eq. 15's α as well.
/// At a tank level near the subnormal range (`L` below ~1e-300) the root is there too, and α,
/// their ratio, keeps only a few bits (still in `[0, 1]`, and either way the books' total).
#[allow(clippy::too_many_arguments)] // the scalars of eq. 15, 19 and 20b
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn implicit_tank_share(
    beta: f64,
    error_energy: f64,
    budget: f64,
    bypass: f64,
    dissipation: f64,
    dt: f64,
    tank_energy: f64,
    tank_max: f64,
    beta_max: f64,
) -> f64 {
    let paper = || tank_share(beta, tank_energy, tank_max); // the fallback, eq. 15 at `beta`
    let level = (tank_energy / tank_max).max(0.0);
    let with_no_share = budget + dt * (dissipation - bypass); // c = w2'(0)
    let span = dt * dissipation; // a: what α = 1 takes from the budget
    let w1 = error_energy;
    let finite = [with_no_share, span, level, w1, beta_max].iter().all(|v| v.is_finite());
    if !finite || w1 <= 0.0 || span < 0.0 {
        return paper();
    }
    if level == 0.0 {
        // share(β) is 1 for every β > 0 and ½ at β = 0: `h` has no root where the budget would
        // run out exactly (α = c/a), and landing there leaves w2 at ± rounding, whose sign
        // switches ψ (eq. 21). So: 1 while there is budget to split, else ½.
        return if with_no_share > 0.0 { 1.0 } else { 0.5 };
    }
    if with_no_share <= 0.0 {
        return 0.0;
    }
    let capped_share = beta_max / (beta_max + level);
    if with_no_share - span * capped_share >= beta_max * (beta_max * w1) {
        return capped_share;
    }
    // The cubic in units of `s = √(c/w1)` (β = s x): `x³ + λx² + μx − λ`, root in [0, 1], with
    // `λ = L/s` and `μ = (a − c)/c`, `a − c = dt B − w2` formed as such (not `a` less `c`).
    // Unscaled, a budget near the subnormal range underflows every term to 0 (`w2` 4e-314,
    // `L` 2e-149: terms of ~1e-456), and Newton stopped at its start. `s` from the two roots,
    // since `c/w1` underflows first.
    let scale = with_no_share.sqrt() / w1.sqrt();
    let lambda = level / scale;
    let mu = (dt * bypass - budget) / with_no_share;
    if !(scale > 0.0 && lambda.is_finite()) {
        return paper();
    }
    if !mu.is_finite() {
        // `a/c` overflows: the root is `x = λ/(μ + O(λ))`, so α = 1/(1 + μ) = c/a to far below an ulp.
        return (with_no_share / span).clamp(0.0, 1.0);
    }
    let cubic = |x: f64| ((x + lambda) * x + mu) * x - lambda;
    let slope = |x: f64| (3.0 * x + 2.0 * lambda) * x + mu;
    let mut root = (beta_max / scale).min(1.0);
    for _ in 0..IMPLICIT_SHARE_MAX_STEPS {
        let value = cubic(root);
        let next = (root - value / slope(root)).max(0.0);
        // From the right (p ≥ 0) each step falls towards the root, and one that does not fall
        // (rounding at the root) ends it. Rounding can carry a step past the root (to 0 when
        // the root is below the iterate's ulp: `λ` vanishes beside `μx`); from there (p < 0)
        // the next step comes back, to the right of it.
        // (`next` is never NaN: `max` drops one.)
        if next == root || (value >= 0.0 && next >= root) {
            break;
        }
        root = next;
    }
    let alpha = root / (root + lambda);
    if alpha.is_finite() {
        alpha.clamp(0.0, 1.0)
    } else {
        paper()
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
/// and the previous β kept when `w1 = 0`. The bypass controller's rule; [`Variant::beta_rule`]
/// says which variant uses it.
#[inline]
pub fn adaptive_gain(w1: f64, budget: f64, previous_beta: f64, beta_max: f64) -> BetaUpdate {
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
    /// `D_adm = v_dᵀ μ̄ v_d` (plus `D_sat` while the envelope saturates `v_d`): admittance damping.
    pub admittance_dissipation: f64,
    /// `D_pi = ψ dx̃ᵀ K_ap dx̃`: velocity-PI damping.
    pub pi_dissipation: f64,
    /// `dx̃ᵀ K_ai x̃`, the part of `B` the constant-gain controller charges to the tank.
    pub pi_spring: f64,
    /// `β dqᵀ K_np q̃`, the null-space spring power of the constant-gain controller (eq. 24).
    pub nullspace_spring: f64,
    /// `dqᵀ(τ_clipped − τ)`: the power the limits added (charged to the tank).
    pub clipping: f64,
    /// `dqᵀτ_env`, the safety envelope's torque's power into the robot (spec §8.5), W.
    pub envelope: f64,
    /// `D_sat`, the admittance speed saturation's dissipation (spec §8.1; part of
    /// `admittance_dissipation`), W.
    pub saturation: f64,
    /// `V_band(q_k) − V_band(q_{k−1})`, the change of the position bands' potential over the
    /// period (spec §8.5), J.
    pub band_change: f64,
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
    /// The deltas are the variant's ([`Variant::book_deltas`], eq. 13, 20b, 24); then, for both,
    /// `ΔE_t −= dt dqᵀ(τ_clipped − τ)`, and the envelope's `dt dqᵀτ_env + ΔV_band` (spec §8.5: `H_c`,
    /// which holds `V_band`, then changes by exactly the envelope's `−dt dqᵀτ_env`).
    ///
    /// Edge rules: if `w2 + Δw2 < 0`, that deficit is taken from `E_t` and `w2 = 0`; a full
    /// tank refuses charge but never a draw — a choice where the spec is terse: a charge is
    /// refused in the part that would leave `E_t` above `E_t,max` at the end of the step, the
    /// deficit included (so `E_t ≤ E_t,max` always, and a charge that only covers this step's
    /// deficit is never lost; the spec's rule "refuse when `E_t ≥ E_t,max`" is the case of no
    /// room at all). Judging the room before the deficit, as a literal reading of the spec's
    /// order would, dropped energy from a tank that was not full (even from a negative one).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn update(&mut self, variant: Variant, powers: &Powers, alpha: f64, tank_max: f64, dt: f64) -> BookRules {
        let mut rules = BookRules::default();
        let (mut tank_delta, budget_delta) = variant.book_deltas(powers, alpha, dt);
        tank_delta -= dt * powers.clipping;
        tank_delta -= dt * powers.envelope + powers.band_change; // both 0.0 without the envelope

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

    /// One update of the books kept as `mode`: [`Books::update`] (the paper's) or
    /// [`Books::update_sampled`] (with `tank_and_budget`, what is left for `E_t + w2`).
    #[allow(clippy::too_many_arguments)] // the union of the two updates' inputs
    #[inline]
    pub fn keep(
        &mut self,
        mode: BookKeeping,
        variant: Variant,
        powers: &Powers,
        alpha: f64,
        tank_max: f64,
        dt: f64,
        tank_and_budget: f64,
    ) -> BookRules {
        match mode {
            BookKeeping::Paper => self.update(variant, powers, alpha, tank_max, dt),
            BookKeeping::Sampled => {
                self.update_sampled(variant, variant.book_deltas(powers, alpha, dt).1, tank_max, tank_and_budget)
            }
        }
    }

    /// One update of the sampled books (spec §5b), after this step's storages are known:
    /// `tank_and_budget = H_c(k−1) − e_{k−1} − T_adm − V_pi` (and `− V_n`, `V_n = ½q̃ᵀK_np q̃`, for
    /// the constant-gain controller) is what the controller holds, once the energy delivered over
    /// the last period is booked, in its tank and budget together.
    ///
    /// `w2` follows the paper's rule (bypass: `Δw2 = dt(−B + (1 − α)D)`, at least 0: an empty
    /// budget's deficit is taken by the tank below); the tank is the closing entry,
    /// `E_t = tank_and_budget − w2`, so `H_c` changes by exactly `−e_{k−1}`, and the β cap's
    /// excess (already taken off `w2`) returns to the tank rather than being lost. A full tank
    /// refuses the part of a charge that would leave `E_t` above `max(E_t,max, E_t(k−1))` (the
    /// only energy these books remove); a draw is never refused.
    /// `budget_delta` is the variant's `Δw2` ([`Variant::book_deltas`]).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn update_sampled(
        &mut self,
        variant: Variant,
        budget_delta: f64,
        tank_max: f64,
        tank_and_budget: f64,
    ) -> BookRules {
        let mut rules = BookRules::default();
        // `w2` by the variant's rule; it is in `H_c` where it is V_n.
        let budget = self.budget + budget_delta;
        if budget < 0.0 {
            rules.budget_empty = true;
            self.budget = 0.0;
        } else {
            self.budget = budget;
        }
        let tank = tank_and_budget - variant.nullspace_potential(self.budget, || 0.0);
        let limit = tank_max.max(self.tank_energy);
        if tank > limit {
            rules.tank_full = true;
            self.tank_energy = limit;
        } else {
            self.tank_energy = tank;
        }
        rules
    }
}

/// `q̄ = q_d − q` and `w1 = ½ q̄ᵀ K_np q̄` (eq. 20a) at `q`.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn joint_error_energy(gains: &Gains, q: &VecN) -> (VecN, f64) {
    let joint_error = gains.q_desired - q;
    (joint_error, 0.5 * joint_error.dot(&gains.nullspace_stiffness.times(&joint_error)))
}

/// The null-space gain of one step (spec §4.6, eq. 19–21).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NullspaceGain {
    /// `q̄ = q_d − q`.
    pub joint_error: VecN,
    /// `w1 = ½ q̄ᵀ K_np q̄` (eq. 20a).
    pub error_energy: f64,
    /// The β rule's outcome: β, the (possibly capped) budget `w2`, its flags.
    pub update: BetaUpdate,
    /// `ψ` (eq. 21).
    pub psi: f64,
    /// `q̃ = β q̄`.
    pub modulated_error: VecN,
    /// `dq̃ = −β dq`.
    pub modulated_error_rate: VecN,
}

impl NullspaceGain {
    /// β by the variant's rule ([`Variant::beta_rule`]) from the budget `w2` and the last β.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(
        variant: Variant,
        gains: &Gains,
        q: &VecN,
        dq: &VecN,
        budget: f64,
        previous_beta: f64,
        beta_max: f64,
    ) -> NullspaceGain {
        let (joint_error, error_energy) = joint_error_energy(gains, q);
        let update = variant.beta_rule(error_energy, budget, previous_beta, beta_max);
        let beta = update.beta;
        NullspaceGain {
            joint_error,
            error_energy,
            update,
            psi: flow_valve(beta),
            modulated_error: joint_error * beta,
            modulated_error_rate: dq * -beta,
        }
    }
}

impl Powers {
    /// This step's powers (spec §5) from the quantities of steps 2–9, each product formed once
    /// (`σF_a` and `σF_e` are the valved forces the step applied).
    #[allow(clippy::too_many_arguments)] // the spec's table names this many inputs
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(
        gains: &Gains,
        dq: &VecN,
        desired_twist: &Vec6,
        errors: &TaskErrors,
        forces: &Forces,
        gain: &NullspaceGain,
        torques: &Torques,
        torque: &VecN,
    ) -> Powers {
        let task_force = &forces.task;
        // B = dx̃ᵀK_ai x̃ + D_pi, from its two parts.
        let pi_spring = errors.twist_error.dot(&task_force.stiffness);
        let pi_dissipation = gain.psi * errors.twist_error.dot(&task_force.damping);
        Powers {
            task: errors.tcp_twist.dot(&forces.valved_task),
            nullspace: dq.dot(&torques.nullspace),
            external: desired_twist.dot(&forces.valved_wrench),
            bypass: pi_spring + pi_dissipation,
            admittance_dissipation: desired_twist.dot(&gains.virtual_damping.times(desired_twist)),
            pi_dissipation,
            pi_spring,
            nullspace_spring: gain.update.beta * dq.dot(&forces.nullspace.stiffness),
            clipping: dq.dot(&(torque - torques.unclipped)),
            envelope: 0.0,
            saturation: 0.0,
            band_change: 0.0,
        }
    }
}

/// The storages of `H_c` after one step (spec §5), J.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Storages {
    /// `T_adm = ½ v_dᵀΛ̄v_d`.
    pub admittance_energy: f64,
    /// `V_pi = ½ x̃ᵀK_ai x̃`.
    pub task_potential: f64,
    /// `V_n`, the variant's ([`Variant::nullspace_potential`]).
    pub nullspace_potential: f64,
    /// `V_band`, the safety envelope's position bands (spec §8.3).
    pub band_potential: f64,
    /// `H_c = T_adm + V_pi + V_n + V_band + E_t`.
    pub controller_energy: f64,
}

impl Storages {
    /// The storages outside the books, before this step's update of the books: `T_adm`, `V_pi`
    /// and the part of `V_n` that is not a book (the baseline's spring; the bypass
    /// controller's `V_n = w2` is one). [`Storages::close`] completes them.
    #[inline]
    pub fn held(
        variant: Variant,
        admittance_energy: f64,
        errors: &TaskErrors,
        forces: &Forces,
        gain: &NullspaceGain,
        band_potential: f64,
    ) -> Storages {
        let task_potential = 0.5 * errors.pose_error.dot(&forces.task.stiffness);
        let spring = || 0.5 * gain.modulated_error.dot(&forces.nullspace.stiffness);
        Storages {
            admittance_energy,
            task_potential,
            nullspace_potential: variant.nullspace_potential(0.0, spring),
            band_potential,
            controller_energy: f64::NAN,
        }
    }

    /// `T_adm + V_pi`, the `V_n` outside the books and `V_band` (what the sampled books' closing
    /// entry subtracts from `H_c`).
    #[inline]
    pub fn outside_books(&self) -> f64 {
        self.admittance_energy + self.task_potential + self.nullspace_potential + self.band_potential
    }

    /// `V_n` and `H_c = T_adm + V_pi + V_n + V_band + E_t` after this step's update of `books`.
    #[inline]
    pub fn close(&mut self, variant: Variant, books: &Books) {
        let outside = self.nullspace_potential;
        self.nullspace_potential = variant.nullspace_potential(books.budget, || outside);
        self.controller_energy = self.admittance_energy
            + self.task_potential
            + self.nullspace_potential
            + self.band_potential
            + books.tank_energy;
    }
}
