//! The controller variants (the paper's bypass controller and its constant-gain baseline) and
//! everything that differs between them, behind one type: each method of [`Variant`] is one
//! piece of the policy, and nothing else in the crate matches on a variant.
//!
//! | piece | method | spec |
//! |---|---|---|
//! | the name (Python, CLI, TOML, logs), a label | [`Variant::name`], [`Variant::label`] | |
//! | the β rule | [`Variant::beta_rule`] | §4.6, eq. 19 |
//! | the tank's share α of the dissipated power | [`Variant::tank_share`] | §5, eq. 15; §5c |
//! | the book deltas `ΔE_t`, `Δw2` | [`Variant::book_deltas`] | §5, eq. 13, 20b, 24 |
//! | which storage `V_n` is | [`Variant::nullspace_potential`] | §5 |
//!
//! The equations themselves are in [`crate::books`]. Every layer takes the list of variants and
//! their names from here ([`Variant::ALL`]): the binding's `nsb.VARIANTS`, the CLI, the plots,
//! the experiment, the logs' metadata. Adding a variant: a new enum case and its arm in each
//! method below, plus its tests (docs/architecture.md has the checklist).

use crate::books::{self, BetaUpdate, NullspaceGain, Powers, TankShare};

/// Which controller: the variant's policy (see the module's table).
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

impl Variant {
    /// Every variant, the baseline first (the order the experiment runs them in).
    pub const ALL: [Variant; 2] = [Variant::ConstantGain, Variant::Bypass];

    /// The variant's name: what Python's `variant=`, the CLI, TOML files and the logs' metadata
    /// call it (serde uses the same name).
    pub const fn name(self) -> &'static str {
        match self {
            Variant::Bypass => "bypass",
            Variant::ConstantGain => "constant",
        }
    }

    /// A label for legends and tables.
    pub const fn label(self) -> &'static str {
        match self {
            Variant::Bypass => "null-space bypass",
            Variant::ConstantGain => "constant gain (no bypass)",
        }
    }

    /// The variant named `name` ([`Variant::name`]; `"constant_gain"`, the name of earlier
    /// versions, is accepted too).
    pub fn from_name(name: &str) -> Option<Variant> {
        match name {
            "constant_gain" => Some(Variant::ConstantGain),
            _ => Variant::ALL.into_iter().find(|v| v.name() == name),
        }
    }

    /// The null-space gain β of this step (spec §4.6) from `w1 = ½ q̄ᵀK_np q̄`, the budget `w2`
    /// and the last β: eq. 19 with its edge rules ([`books::adaptive_gain`]) for the bypass
    /// controller; `β = 1` for the baseline, which leaves `w2` alone.
    #[inline]
    pub fn beta_rule(self, w1: f64, budget: f64, previous_beta: f64, beta_max: f64) -> BetaUpdate {
        match self {
            Variant::Bypass => books::adaptive_gain(w1, budget, previous_beta, beta_max),
            Variant::ConstantGain => BetaUpdate { beta: 1.0, budget, capped: false, w1_zero: false },
        }
    }

    /// `α`, the share of the dissipated power that charges the tank: for the bypass controller
    /// eq. 15 with `E_t` before this step's update (`tank_energy`), at this step's β
    /// ([`books::tank_share`]) or, with [`TankShare::Implicit`], at the β of the budget the step
    /// leaves ([`books::implicit_tank_share`], from `gain` and `powers`); 1 for the baseline,
    /// whose tank takes all dissipation.
    #[allow(clippy::too_many_arguments)] // eq. 15's inputs and the implicit rule's
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn tank_share(
        self,
        rule: TankShare,
        gain: &NullspaceGain,
        powers: &Powers,
        tank_energy: f64,
        tank_max: f64,
        beta_max: f64,
        dt: f64,
    ) -> f64 {
        let beta = gain.update.beta;
        match (self, rule) {
            (Variant::Bypass, TankShare::Paper) => books::tank_share(beta, tank_energy, tank_max),
            (Variant::Bypass, TankShare::Implicit) => books::implicit_tank_share(
                beta,
                gain.error_energy,
                gain.update.budget,
                powers.bypass,
                powers.dissipation(),
                dt,
                tank_energy,
                tank_max,
                beta_max,
            ),
            (Variant::ConstantGain, _) => 1.0,
        }
    }

    /// `(ΔE_t, Δw2)` of this step before the limits' clipping power and the edge rules
    /// ([`crate::books::Books::update`] applies those).
    ///
    /// Bypass (eq. 13, 15, 20b): `ΔE_t = dt(−(P_a + P_n + P_e) + αD)`, `Δw2 = dt(−B + (1 − α)D)`.
    /// Constant gain (eq. 24): `ΔE_t = dt(−(P_a + P_n + P_e) + D_adm − dx̃ᵀK_ai x̃ + β dqᵀK_np q̃)`,
    /// `Δw2 = 0`.
    #[inline]
    pub fn book_deltas(self, powers: &Powers, alpha: f64, dt: f64) -> (f64, f64) {
        let exchange = powers.task + powers.nullspace + powers.external;
        match self {
            Variant::Bypass => (
                dt * (-exchange + alpha * powers.dissipation()),
                dt * (-powers.bypass + (1.0 - alpha) * powers.dissipation()),
            ),
            Variant::ConstantGain => {
                (dt * (-exchange + powers.admittance_dissipation - powers.pi_spring + powers.nullspace_spring), 0.0)
            }
        }
    }

    /// `V_n`, the null-space storage of `H_c` (spec §5): the budget `w2` for the bypass
    /// controller, the spring `½ q̃ᵀK_np q̃` for the baseline (`spring` is called only then).
    #[inline]
    pub fn nullspace_potential(self, budget: f64, spring: impl FnOnce() -> f64) -> f64 {
        match self {
            Variant::Bypass => budget,
            Variant::ConstantGain => spring(),
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
