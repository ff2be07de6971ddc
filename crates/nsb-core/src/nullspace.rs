//! Null-space coordinates of a 7-DOF arm (spec §2, paper eq. 3–6).
//!
//! With one redundant degree of freedom the null space of `J` is a line, spanned by the
//! generalized cross product `z` of the six rows of `J`. Everything here is fixed-size and
//! allocation-free.

use nalgebra::{Cholesky, Matrix6, SMatrix};

use crate::model::{Data, Mat6, Mat6N, MatN, Vec6, VecN, DOF};
use crate::params::Gains;

/// A 1×7 row vector.
pub type RowN = SMatrix<f64, 1, DOF>;

/// The null-space quantities at one state. Produced by [`NullSpace::compute`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NullSpace {
    /// `‖z‖`, which equals Yoshikawa's manipulability `√det(J Jᵀ)` (Cauchy–Binet).
    pub manipulability: f64,
    /// `Z = z/‖z‖` (1×7), eq. 3; the last good one while [`NullSpace::singular`].
    pub z: RowN,
    /// `dZ`, exact time derivative of `Z`.
    pub z_dot: RowN,
    /// `N = (Z M Zᵀ)⁻¹ Z M`, the dynamically consistent null-space Jacobian (eq. 3).
    pub n: RowN,
    /// `dN`, its exact time derivative (with `dM = C + Cᵀ`).
    pub n_dot: RowN,
    /// `Λn = Z M Zᵀ`, the null-space inertia.
    pub lambda_n: f64,
    /// `Λx = (J M⁻¹ Jᵀ)⁻¹`, the task-space inertia (damped while singular, see below).
    pub lambda_x: Mat6,
    /// `M⁻¹ Jᵀ` (7×6).
    pub minv_jt: SMatrix<f64, DOF, 6>,
    /// `J^{M+} = M⁻¹ Jᵀ Λx`, the inertia-weighted pseudo-inverse (paper Fig. 2).
    pub j_pinv_m: SMatrix<f64, DOF, 6>,
    /// `μxn` (6×1) of `μe` (eq. 5).
    pub mu_xn: Vec6,
    /// `μnx` (1×6) of `μe` (eq. 5); exactly `−μxnᵀ`.
    pub mu_nx: SMatrix<f64, 1, 6>,
    /// The pose counts as singular (spec §7): `‖z‖` below the threshold, or `J M⁻¹ Jᵀ` not
    /// positive definite. Then `Z` is the last good one, `dZ = dN = 0`, `μ = 0`, and `Λx` is
    /// the damped inverse `(J M⁻¹ Jᵀ + δ I)⁻¹` with `δ = 0.01 · max(1, tr J M⁻¹ Jᵀ)`, so every
    /// output stays finite.
    pub singular: bool,
}

/// Relative damping of `Λx` at a singular pose: `δ = 0.01 · max(1, tr J M⁻¹ Jᵀ)`, one percent
/// of the task mobility's scale (so it means the same for any robot and mix of linear and
/// angular rows), and never less than 0.01 1/kg. It acts only while singular, where the exact
/// `Λx` blows up.
const SINGULAR_DAMPING: f64 = 1e-2;

/// `z_i = (−1)^i det(J with column i removed)` (spec §2). `J zᵀ = 0` because each `(J z)_r` is
/// the determinant of `J` with row `r` repeated.
pub fn generalized_cross_product(jacobian: &Mat6N) -> RowN {
    let mut z = RowN::zeros();
    for i in 0..DOF {
        let minor = Matrix6::from_fn(|r, c| jacobian[(r, if c < i { c } else { c + 1 })]);
        let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
        z[i] = sign * minor.determinant();
    }
    z
}

impl NullSpace {
    /// Computes the null-space quantities from `data`'s `M`, `C`, `J`, `dJ` (as filled by
    /// [`crate::dynamics::compute_all_terms`]) and the Cholesky factor of `M`.
    ///
    /// `previous_z` is the last good `Z`: it orients the new `Z` (the sign of the cofactor
    /// vector is kept continuous) and replaces it while the pose is singular.
    pub fn compute(
        data: &Data,
        mass_cholesky: &Cholesky<f64, nalgebra::Const<DOF>>,
        previous_z: &RowN,
        manipulability_min: f64,
    ) -> NullSpace {
        let jacobian = &data.jacobian;
        let mass = &data.mass_matrix;
        let minv_jt: SMatrix<f64, DOF, 6> = mass_cholesky.solve(&jacobian.transpose());
        let task_mobility: Mat6 = jacobian * minv_jt; // J M⁻¹ Jᵀ

        let z_raw = generalized_cross_product(jacobian);
        let manipulability = z_raw.norm();
        let task_cholesky = Cholesky::new(task_mobility);
        let singular = manipulability.is_nan() || manipulability <= manipulability_min || task_cholesky.is_none();

        let lambda_x = match (&task_cholesky, singular) {
            (Some(chol), false) => chol.inverse(),
            _ => damped_inverse(&task_mobility),
        };
        let j_pinv_m = minv_jt * lambda_x;

        if singular {
            let z = *previous_z;
            let lambda_n = (z * mass * z.transpose())[0];
            let n = if lambda_n > 0.0 { z * mass / lambda_n } else { RowN::zeros() };
            return NullSpace {
                manipulability,
                z,
                z_dot: RowN::zeros(),
                n,
                n_dot: RowN::zeros(),
                lambda_n,
                lambda_x,
                minv_jt,
                j_pinv_m,
                mu_xn: Vec6::zeros(),
                mu_nx: SMatrix::<f64, 1, 6>::zeros(),
                singular,
            };
        }

        // Keep the orientation of Z continuous (z and −z span the same line).
        let mut z = z_raw / manipulability;
        if (z * previous_z.transpose())[0] < 0.0 {
            z = -z;
        }

        // dZ: differentiate J Zᵀ = 0 and Z Zᵀ = 1: J dZᵀ = −dJ Zᵀ, Z dZᵀ = 0, whose solution is
        // dZᵀ = −J⁺ dJ Zᵀ with J⁺ = Jᵀ (J Jᵀ)⁻¹ (J⁺'s range is orthogonal to Z). Exact.
        let jjt: Mat6 = jacobian * jacobian.transpose();
        let dj_zt: Vec6 = data.jacobian_dot * z.transpose();
        let z_dot = match Cholesky::new(jjt) {
            Some(chol) => -(jacobian.transpose() * chol.solve(&dj_zt)).transpose(),
            None => RowN::zeros(),
        };

        // N = Z M / Λn and dN, with dM = C + Cᵀ.
        let mass_dot: MatN = data.coriolis + data.coriolis.transpose();
        let zm: RowN = z * mass;
        let lambda_n = (zm * z.transpose())[0];
        let lambda_n_dot = 2.0 * (z_dot * mass * z.transpose())[0] + (z * mass_dot * z.transpose())[0];
        let n = zm / lambda_n;
        let n_dot = (z_dot * mass + z * mass_dot) / lambda_n - zm * (lambda_n_dot / (lambda_n * lambda_n));

        // Off-diagonal blocks of μe = Λe (Je M⁻¹ C − dJe) Je⁻¹ with Je⁻¹ = [J^{M+}, Zᵀ] (eq. 5):
        // μxn = Λx (J M⁻¹ C − dJ) Zᵀ,  μnx = Λn (N M⁻¹ C − dN) J^{M+} = (Z C − Λn dN) J^{M+}.
        let c_zt: VecN = data.coriolis * z.transpose();
        let mu_xn: Vec6 = lambda_x * (minv_jt.transpose() * c_zt - dj_zt);
        let mu_nx = (z * data.coriolis - n_dot * lambda_n) * j_pinv_m;

        NullSpace { manipulability, z, z_dot, n, n_dot, lambda_n, lambda_x, minv_jt, j_pinv_m, mu_xn, mu_nx, singular }
    }

    /// The decoupling torque `τμ = Jeᵀ [[0, μxn], [μnx, 0]] Je dq` (eq. 6), whose power
    /// `dqᵀ τμ` is zero since `μnx = −μxnᵀ`. Zero while singular.
    pub fn decoupling_torque(&self, jacobian: &Mat6N, dq: &VecN) -> VecN {
        let task_velocity: Vec6 = jacobian * dq;
        let nullspace_velocity = (self.n * dq)[0];
        jacobian.transpose() * (self.mu_xn * nullspace_velocity) + self.n.transpose() * (self.mu_nx * task_velocity)[0]
    }
}

/// `(A + δ I)⁻¹` with `δ = SINGULAR_DAMPING · max(1, |tr A|)`, for a symmetric positive
/// semi-definite `A`; finite for any finite `A` (zero if `A` is not finite).
fn damped_inverse(a: &Mat6) -> Mat6 {
    let scale = a.trace().abs().max(1.0);
    let damped = a + Mat6::identity() * (SINGULAR_DAMPING * scale);
    match Cholesky::new(damped) {
        Some(chol) => chol.inverse(),
        None => Mat6::zeros(),
    }
}

/// The null-space force (eq. 10) with its stiffness product, formed once per step (the books
/// and the constant-gain controller's storage reuse it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NullspaceForce {
    /// `K_np q̃`.
    pub stiffness: VecN,
    /// `F_n = K_np q̃ + ψ K_nd dq̃` (eq. 10).
    pub force: VecN,
}

impl NullspaceForce {
    /// `F_n` from the modulated errors `q̃ = β q̄`, `dq̃ = −β dq` and the flow valve `ψ` (eq. 10, 21).
    pub fn compute(gains: &Gains, modulated_error: &VecN, modulated_error_rate: &VecN, psi: f64) -> NullspaceForce {
        let stiffness = gains.nullspace_stiffness * modulated_error;
        NullspaceForce { stiffness, force: stiffness + gains.nullspace_damping * modulated_error_rate * psi }
    }
}
