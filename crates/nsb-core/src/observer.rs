//! The generalized-momentum observer (spec §4.2, paper eq. 25; De Luca et al. 2006).
//!
//! With `p = M dq` and `dp = τ + τ_h + Cᵀdq − g` (from eq. 1 and `dM = C + Cᵀ`), the residual
//! `r = K_O (p − ∫(τ + Cᵀdq − g + r) dt)` follows `τ_h` through the first-order filter
//! `r(s)/τ_h(s) = K_O/(s + K_O)` of eq. 25.

use crate::model::{product, MatN, VecN, DOF};
use crate::params::GainMatrix;

/// The observer's state: the integral `I` and residual `r`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct MomentumObserver {
    /// `I`, the integral of `τ_prev + Cᵀdq − g + r`.
    pub integral: VecN,
    /// `r = τ̂_h`, the estimated external joint torque.
    pub residual: VecN,
}

impl Default for MomentumObserver {
    fn default() -> Self {
        MomentumObserver { integral: VecN::zeros(), residual: VecN::zeros() }
    }
}

impl MomentumObserver {
    /// Starts the observer at the generalized momentum `M dq` with `r = 0` (spec §3).
    pub fn start(mass: &MatN, dq: &VecN) -> Self {
        MomentumObserver { integral: mass * dq, residual: VecN::zeros() }
    }

    /// One observer update (spec §4.2): `I ← I + dt (τ_prev + Cᵀdq − g + r)`, then
    /// `r = K_O (M dq − I)`. Returns the new `r = τ̂_h`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn update(
        &mut self,
        gain: &GainMatrix<DOF>,
        mass: &MatN,
        coriolis: &MatN,
        gravity: &VecN,
        dq: &VecN,
        previous_torque: &VecN,
        dt: f64,
    ) -> VecN {
        self.integral += (previous_torque + product(&coriolis.transpose(), dq) - gravity + self.residual) * dt;
        self.residual = gain.times(&(product(mass, dq) - self.integral));
        self.residual
    }
}
