//! Null-space coordinates of a 7-DOF arm (spec §2, paper eq. 3–6).
//!
//! With one redundant degree of freedom the null space of `J` is a line, spanned by the
//! generalized cross product `z` of the six rows of `J`. Everything here is fixed-size and
//! allocation-free.
//!
//! Cost (one step): one LU factorisation of `Jᵀ` gives `z` (instead of seven 6×6
//! determinants); one Cholesky factor of `J M⁻¹ Jᵀ` serves every product with
//! `Λx = (J M⁻¹ Jᵀ)⁻¹` as a solve (`Λx` and `J^{M+}` are never formed) and also gives `dZ`,
//! through the projected `J^{M+}` instead of a second factorisation of `J Jᵀ`.

use nalgebra::{Cholesky, Const, SMatrix};

use crate::dynamics;
use crate::model::{product, Data, Mat6, Mat6N, Vec6, VecN, DOF};
use crate::params::Gains;

/// A 1×7 row vector.
pub type RowN = SMatrix<f64, 1, DOF>;

/// The null-space quantities at one state. Produced by [`NullSpace::compute`].
#[derive(Debug, Clone, Copy)]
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
    /// `M⁻¹ Jᵀ` (7×6).
    pub minv_jt: SMatrix<f64, DOF, 6>,
    /// `μxn` (6×1) of `μe` (eq. 5).
    pub mu_xn: Vec6,
    /// `μnx` (1×6) of `μe` (eq. 5); exactly `−μxnᵀ`.
    pub mu_nx: SMatrix<f64, 1, 6>,
    /// The pose counts as singular (spec §7): `‖z‖` below the threshold, or `J M⁻¹ Jᵀ` not
    /// positive definite. Then `Z` is the last good one, `dZ = dN = 0`, `μ = 0`, and `Λx` is
    /// the damped inverse `(J M⁻¹ Jᵀ + δ I)⁻¹` with `δ = 0.01 · max(1, tr J M⁻¹ Jᵀ)`, so every
    /// output stays finite.
    pub singular: bool,
    /// Cholesky factor of `Λx⁻¹` (`J M⁻¹ Jᵀ`, or its damped form while singular); `None` when
    /// even the damped matrix is not positive definite (non-finite input), and then `Λx = 0`.
    task_factor: Option<Cholesky<f64, Const<6>>>,
}

/// Relative damping of `Λx` at a singular pose: `δ = 0.01 · max(1, tr J M⁻¹ Jᵀ)`, one percent
/// of the task mobility's scale (so it means the same for any robot and mix of linear and
/// angular rows), and never less than 0.01 1/kg. It acts only while singular, where the exact
/// `Λx` blows up.
const SINGULAR_DAMPING: f64 = 1e-2;

/// The smallest `‖z‖` at which `Z = z/‖z‖` is of unit length: below it the squares of `z`'s
/// entries are subnormal, `‖z‖` loses its precision, and `Z` came out 1.0015 long (a fuzzing
/// finding at `q` = 2.3e-159 rad, next to the stretched pose). Such a pose counts as singular
/// whatever `manipulability_min` (which may be 0), and a run started there starts with `Z = 0`.
pub const MANIPULABILITY_FLOOR: f64 = 1e-150;

/// `z_i = (−1)^i det(J with column i removed)` (spec §2). `J zᵀ = 0` because each `(J z)_r` is
/// the determinant of `J` with row `r` repeated.
///
/// Computed from one LU factorisation with partial pivoting of the 7×6 `Jᵀ`, `P Jᵀ = L U`
/// (`L = [L₁; l₇ᵀ]` unit lower trapezoidal, `U` 6×6 upper triangular), instead of seven 6×6
/// determinants: the row `k` the pivoting leaves over is the column of `J` whose minor is
/// `det U` up to the sign of `P`, so `z_k = sign(P) ∏ U_ii`; and `z P⁻¹ = z_k [w, 1]` with
/// `L₁ᵀ w = −l₇` (unit triangular: `J zᵀ = 0` means `[w, 1] L U = 0`, and `U` is invertible). Equal to the
/// determinants in exact arithmetic. A rank-deficient `J` (every minor zero) gives `z = 0`
/// (for a full-rank `J` partial pivoting never meets a zero column), a non-finite `J` a
/// non-finite `z`.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn generalized_cross_product(jacobian: &Mat6N) -> RowN {
    // Jᵀ stored by columns: columns[c][i] = (Jᵀ)_ic = J_ci, so that each elimination update
    // runs down a contiguous column. Rows of Jᵀ are swapped in place (in every column, the
    // multipliers of L with them); `order[i]` is the original index of row `i`.
    let mut columns = [[0.0f64; DOF]; 6];
    for (c, column) in columns.iter_mut().enumerate() {
        for (i, value) in column.iter_mut().enumerate() {
            *value = jacobian[(c, i)];
        }
    }
    let mut order: [usize; DOF] = [0, 1, 2, 3, 4, 5, 6];
    let mut minor = 1.0; // sign(P) ∏ U_ii

    // The six elimination steps, each with its step number as a constant: every loop bound is
    // then fixed and the compiler unrolls them (the same operations in the same order as a
    // loop over the steps).
    let full_rank = eliminate::<0>(&mut columns, &mut order, &mut minor)
        && eliminate::<1>(&mut columns, &mut order, &mut minor)
        && eliminate::<2>(&mut columns, &mut order, &mut minor)
        && eliminate::<3>(&mut columns, &mut order, &mut minor)
        && eliminate::<4>(&mut columns, &mut order, &mut minor)
        && eliminate::<5>(&mut columns, &mut order, &mut minor);
    if !full_rank {
        // Rank < 6: every 6×6 minor is zero.
        let fill = if jacobian.iter().all(|v| v.is_finite()) { 0.0 } else { f64::NAN };
        return RowN::repeat(fill);
    }
    // [w, 1] L = 0: w_j = −l₇_j − Σ_{i>j} L_ij w_i.
    let mut w = [0.0f64; 6];
    for j in (0..6).rev() {
        let column = &columns[j];
        let mut sum = column[6];
        for i in j + 1..6 {
            sum += column[i] * w[i];
        }
        w[j] = -sum;
    }
    let mut z = RowN::zeros();
    z[order[6]] = minor;
    for j in 0..6 {
        z[order[j]] = minor * w[j];
    }
    z
}

/// Step `S` of [`generalized_cross_product`]'s LU factorisation of `Jᵀ` (stored by columns):
/// the pivot of column `S` by partial pivoting (the first largest `|·|`), its row swapped into
/// row `S` in every column (and in `order`, the sign of `P` in `minor`), `minor *= U_SS`, the
/// multipliers of `L` below it and the update of the later columns. `false` (nothing changed
/// but the pivot search) when the column has no nonzero candidate: `Jᵀ` has rank < 6.
#[inline(always)]
fn eliminate<const S: usize>(columns: &mut [[f64; DOF]; 6], order: &mut [usize; DOF], minor: &mut f64) -> bool {
    let mut pivot_index = S;
    let mut largest = columns[S][S].abs();
    for (i, value) in columns[S].iter().enumerate().skip(S + 1) {
        let candidate = value.abs();
        if candidate > largest {
            largest = candidate;
            pivot_index = i;
        }
    }
    if largest == 0.0 || largest.is_nan() {
        return false; // (NaN entries never win the search above.)
    }
    if pivot_index != S {
        for column in columns.iter_mut() {
            column.swap(pivot_index, S);
        }
        order.swap(pivot_index, S);
        *minor = -*minor;
    }
    let pivot = columns[S][S];
    *minor *= pivot;
    let (done, rest) = columns.split_at_mut(S + 1);
    let multipliers = &mut done[S];
    for value in &mut multipliers[S + 1..] {
        *value /= pivot; // L, below the diagonal
    }
    for column in rest.iter_mut() {
        let factor = column[S];
        for i in S + 1..DOF {
            column[i] -= multipliers[i] * factor;
        }
    }
    true
}

impl NullSpace {
    /// Computes the null-space quantities from `data`'s `M`, `C`, `J`, `dJ` (as filled by
    /// [`crate::dynamics::compute_all_terms`], or by the step's lean pass, which leaves
    /// `data.jacobian_dot` unfilled: `dJ` enters only as `dJ Zᵀ`, formed from the velocity pass)
    /// and the Cholesky factor of `M`.
    ///
    /// `previous_z` is the last good `Z`: it orients the new `Z` (the sign of the cofactor
    /// vector is kept continuous) and replaces it while the pose is singular.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(
        data: &Data,
        mass_cholesky: &Cholesky<f64, Const<DOF>>,
        previous_z: &RowN,
        manipulability_min: f64,
    ) -> NullSpace {
        let jacobian = &data.jacobian;
        let mass = &data.mass_matrix;
        // M = L Lᵀ: Y = L⁻¹ Jᵀ, J M⁻¹ Jᵀ = Yᵀ Y (its lower triangle, mirrored: symmetric by
        // construction) and M⁻¹ Jᵀ = L⁻ᵀ Y (the same operations as the factor's `solve`).
        // (Ordered so that independent chains of divisions and square roots sit close together
        // for the CPU to overlap: z's elimination with the triangular solves, the task factor
        // with the second solve.)
        let z_raw = generalized_cross_product(jacobian);
        let mass_factor = mass_cholesky.l_dirty();
        let mut minv_jt: SMatrix<f64, DOF, 6> = jacobian.transpose();
        crate::model::solve_lower_triangular(mass_factor, &mut minv_jt);
        let mut task_mobility = Mat6::zeros(); // J M⁻¹ Jᵀ
        for c in 0..6 {
            for r in c..6 {
                let value = minv_jt.column(r).dot(&minv_jt.column(c));
                task_mobility[(r, c)] = value;
                task_mobility[(c, r)] = value;
            }
        }
        let task_cholesky = crate::model::cholesky(task_mobility);
        crate::model::tr_solve_lower_triangular(mass_factor, &mut minv_jt);

        let manipulability = z_raw.norm();
        let singular = manipulability.is_nan()
            || manipulability <= manipulability_min.max(MANIPULABILITY_FLOOR)
            || task_cholesky.is_none();

        if singular {
            let z = *previous_z;
            let zm = product(&z, mass);
            let lambda_n = product(&zm, &z.transpose())[0];
            let n = if lambda_n > 0.0 { zm / lambda_n } else { RowN::zeros() };
            return NullSpace {
                manipulability,
                z,
                z_dot: RowN::zeros(),
                n,
                n_dot: RowN::zeros(),
                lambda_n,
                minv_jt,
                mu_xn: Vec6::zeros(),
                mu_nx: SMatrix::<f64, 1, 6>::zeros(),
                singular,
                task_factor: damped_factor(&task_mobility),
            };
        }
        let task_factor = task_cholesky;

        // Keep the orientation of Z continuous (z and −z span the same line).
        let mut z = z_raw / manipulability;
        if (z * previous_z.transpose())[0] < 0.0 {
            z = -z;
        }

        // dZ: differentiate J Zᵀ = 0 and Z Zᵀ = 1: J dZᵀ = −dJ Zᵀ, Z dZᵀ = 0. Any solution of
        // the first, here J^{M+} (−dJ Zᵀ) with J^{M+} = M⁻¹ Jᵀ Λx, plus a multiple of Zᵀ solves
        // it; the projection (1 − ZᵀZ) picks the one with Z dZᵀ = 0. Exact, and it reuses the
        // factor of J M⁻¹ Jᵀ (the same dZ as −Jᵀ (J Jᵀ)⁻¹ dJ Zᵀ, without factoring J Jᵀ).
        let z_col: VecN = z.transpose();
        let dj_zt: Vec6 = dynamics::jacobian_dot_times(data, &z_col);
        let particular: VecN = product(&minv_jt, &lambda_x_times(&task_factor, &-dj_zt));
        let z_dot = (particular - z.transpose() * z.dot(&particular.transpose())).transpose();

        // N = Z M / Λn and dN, with dM = C + Cᵀ: Z dM = Z C + (C Zᵀ)ᵀ and Z dM Zᵀ = 2 Z C Zᵀ.
        let zc: RowN = product(&z, &data.coriolis);
        let c_zt: VecN = product(&data.coriolis, &z_col);
        // Z M = (M Zᵀ)ᵀ and dZ M = (M dZᵀ)ᵀ (M symmetric: crba fills it mirrored).
        let zm: RowN = product(mass, &z_col).transpose();
        let z_dot_m: RowN = product(mass, &z_dot.transpose()).transpose();
        let lambda_n = zm.dot(&z);
        // Z dM Zᵀ; 2 dZ M Zᵀ = 2 (dZ M)·Z (M symmetric).
        let lambda_n_dot = 2.0 * z_dot_m.dot(&z) + 2.0 * zc.dot(&z);
        let n = zm / lambda_n;
        let n_dot = (z_dot_m + zc + c_zt.transpose()) / lambda_n - zm * (lambda_n_dot / (lambda_n * lambda_n));

        // Off-diagonal blocks of μe = Λe (Je M⁻¹ C − dJe) Je⁻¹ with Je⁻¹ = [J^{M+}, Zᵀ] (eq. 5):
        // μxn = Λx (J M⁻¹ C − dJ) Zᵀ,  μnx = Λn (N M⁻¹ C − dN) J^{M+} = (Z C − Λn dN) J^{M+},
        // each a solve with Λx⁻¹ (J^{M+}ᵀ = Λx J M⁻¹, Λx symmetric).
        let mu_xn: Vec6 = lambda_x_times(&task_factor, &(product(&minv_jt.transpose(), &c_zt) - dj_zt));
        let mu_nx = lambda_x_times(&task_factor, &product(&minv_jt.transpose(), &(zc - n_dot * lambda_n).transpose()))
            .transpose();

        NullSpace { manipulability, z, z_dot, n, n_dot, lambda_n, minv_jt, mu_xn, mu_nx, singular, task_factor }
    }

    /// `Λx v` with `Λx = (J M⁻¹ Jᵀ)⁻¹` the task-space inertia (damped while singular, see
    /// [`NullSpace::singular`]), by a solve with its Cholesky factor.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn task_inertia_times(&self, v: &Vec6) -> Vec6 {
        lambda_x_times(&self.task_factor, v)
    }

    /// `Λx` as a matrix (for tests and inspection; the step only uses
    /// [`NullSpace::task_inertia_times`]).
    pub fn lambda_x(&self) -> Mat6 {
        self.task_factor.as_ref().map_or(Mat6::zeros(), |chol| chol.inverse())
    }

    /// `J^{M+} = M⁻¹ Jᵀ Λx`, the inertia-weighted pseudo-inverse (paper Fig. 2), as a matrix
    /// (for tests and inspection).
    pub fn j_pinv_m(&self) -> SMatrix<f64, DOF, 6> {
        self.minv_jt * self.lambda_x()
    }

    /// `F = Λx J M⁻¹ τ`: the task wrench the joint torque `τ` stands for, through the
    /// dynamically consistent map (exact when `τ = Jᵀ F`).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn task_wrench(&self, joint_torque: &VecN) -> Vec6 {
        self.task_inertia_times(&(self.minv_jt.transpose() * joint_torque))
    }

    /// The decoupling torque `τμ = Jeᵀ [[0, μxn], [μnx, 0]] Je dq` (eq. 6), whose power
    /// `dqᵀ τμ` is zero since `μnx = −μxnᵀ`. Zero while singular. `task_velocity` is
    /// `J dq` (the step has it already, as the TCP twist).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn decoupling_torque(&self, jacobian: &Mat6N, task_velocity: &Vec6, dq: &VecN) -> VecN {
        let nullspace_velocity = (self.n * dq)[0];
        product(&jacobian.transpose(), &(self.mu_xn * nullspace_velocity))
            + self.n.transpose() * (self.mu_nx * task_velocity)[0]
    }
}

/// `Λx v` from the factor of `Λx⁻¹` (`Λx = 0` without one): [`NullSpace::task_inertia_times`],
/// and the step's products while the null space is built. A function, not a closure: LLVM kept
/// the closure out of line, in baseline code (`cpu.rs`).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn lambda_x_times(task_factor: &Option<Cholesky<f64, Const<6>>>, v: &Vec6) -> Vec6 {
    match task_factor {
        Some(chol) => crate::model::cholesky_solve(chol, v),
        None => Vec6::zeros(),
    }
}

/// The Cholesky factor of `A + δ I` with `δ = SINGULAR_DAMPING · max(1, |tr A|)`, for a symmetric
/// positive semi-definite `A`; `None` only if `A` is not finite (then `Λx = 0`).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn damped_factor(a: &Mat6) -> Option<Cholesky<f64, Const<6>>> {
    let scale = a.trace().abs().max(1.0);
    crate::model::cholesky(a + Mat6::identity() * (SINGULAR_DAMPING * scale))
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
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(gains: &Gains, modulated_error: &VecN, modulated_error_rate: &VecN, psi: f64) -> NullspaceForce {
        let stiffness = gains.nullspace_stiffness.times(modulated_error);
        NullspaceForce { stiffness, force: stiffness + gains.nullspace_damping.times(modulated_error_rate) * psi }
    }
}
