//! The Christoffel-consistent Coriolis/centrifugal matrix `C(q, q̇)`.
//!
//! Source: S. Echeandia and P. M. Wensing, "Numerical Methods to Compute the Coriolis Matrix and
//! Christoffel Symbols for Rigid-Body Systems", *J. Comput. Nonlinear Dynam.* 16(9), 2021. Their
//! per-body factorisation, written with the Jacobians at each body's centre of mass, is
//!
//! ```text
//! C = Σ_b [ m_b Jvc_bᵀ dJvc_b + Jω_bᵀ ( I_b dJω_b + B_b Jω_b ) ],
//! B_b = ½ ( [ω_b]× I_b − I_b [ω_b]× − [I_b ω_b]× ),
//! ```
//!
//! `I_b` the body's rotational inertia about its centre of mass in world axes. It is the unique
//! `C` with `C(q, x) y = C(q, y) x` and `dM/dt = C + Cᵀ`, i.e. `C_ij = Σ_k Γ_ijk q̇_k` with the
//! Christoffel symbols of the first kind of `M`.
//!
//! # Evaluation in O(n²)
//!
//! Body `b`'s Jacobians have nonzero columns `j ≤ b` only, and in world axes those columns are
//! per-joint, not per-body, once the linear velocity is taken at the world origin instead of at
//! the centre of mass: with `S_j = [a_j; s_j]`, `s_j = o_j × a_j` (angular first) and
//! `Ṡ_j = [ȧ_j; ṡ_j]`, `Jvc_b = [−[c_b]×, 1] S` and `dJvc_b = [−[c_b]×, 1] Ṡ − [ċ_b]× Jω_b`.
//! Substituting gives, exactly,
//!
//! ```text
//! C_ij = S_iᵀ ( Φ̄_k Ṡ_j + Ψ̄_k S_j ),   k = max(i, j),
//! Φ̄_k = Σ_{b≥k} Φ_b            (the composite spatial inertia of the CRBA),
//! Ψ̄_k = Σ_{b≥k} [[B_b − m_b [c_b]×[ċ_b]×, 0], [−m_b [ċ_b]×, 0]],
//! ```
//!
//! so `C` needs the suffix sums of two 3×3 matrices per body on top of the CRBA's composites.
//! For `i > j`, `C_ij = F_i · Ṡ_j + (Ψ̄_iᵀ S_i) · S_j` reuses the CRBA momenta `F_i = Φ̄_i S_i`.

use nalgebra::{Matrix3, Vector3};

use crate::model::{Data, MatN, Model, VecN, DOF};
use crate::so3::skew;

use super::crba::composite_inertias;
use super::kinematics::{forward_kinematics, velocity_kinematics};

/// Fills `data.coriolis`; needs [`forward_kinematics`], [`velocity_kinematics`] and
/// [`composite_inertias`] at the same state.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn fill_coriolis(model: &Model, data: &mut Data) {
    let s = &mut data.scratch;
    // Suffix sums Ψ̄_k (angular-row block `pa`; the linear-row block is −Σ m_b [ċ_b]× =
    // −[u]× with u = Σ_{b≥k} m_b ċ_b, kept as the vector `u`), then r_k = Ψ̄_kᵀ S_k (angular
    // part; the linear part is 0) and w_k = Φ̄_k Ṡ_k + Ψ̄_k S_k. The products with [·]× are
    // written as cross products: the matrix products' other terms are zeros, so the values
    // are the same.
    let mut pa = Matrix3::<f64>::zeros();
    let mut u = Vector3::<f64>::zeros();
    for b in (0..DOF).rev() {
        let m = model.bodies[b].mass;
        let inertia = &data.inertias[b];
        let omega = &data.angular_velocities[b];
        let c = &data.coms[b];
        let cd = &s.com_velocities[b];
        // [ω]× I − I [ω]× = X + Xᵀ with X = [ω]× I (I symmetric), column by column ω × I_:j.
        let x = Matrix3::from_columns(&[
            omega.cross(&inertia.column(0).into_owned()),
            omega.cross(&inertia.column(1).into_owned()),
            omega.cross(&inertia.column(2).into_owned()),
        ]);
        let iw = inertia * omega;
        let bb = (x + x.transpose() - skew(&iw)) * 0.5;
        // [c]×[ċ]× = ċ cᵀ − (c·ċ) 1.
        let mcd = cd * m;
        pa += bb - mcd * c.transpose();
        let cdot = mcd.dot(c);
        pa[(0, 0)] += cdot;
        pa[(1, 1)] += cdot;
        pa[(2, 2)] += cdot;
        u += mcd;

        let a = data.axes[b];
        let sa = s.spatial_axes[b];
        let da = s.axis_dots[b];
        let ds = s.spatial_axis_dots[b];
        // (−[u]×)ᵀ s = u × s, (−[u]×) a = a × u.
        s.coriolis_r[b] = pa.tr_mul(&a) + u.cross(&sa);
        let mass = s.composite_mass[b];
        let first = s.composite_first_moment[b];
        let rot = s.composite_rotational[b];
        s.coriolis_w_angular[b] = rot * da + first.cross(&ds) + pa * a;
        s.coriolis_w_linear[b] = ds * mass - first.cross(&da) + a.cross(&u);
    }
    for j in 0..DOF {
        let wa = s.coriolis_w_angular[j];
        let wl = s.coriolis_w_linear[j];
        let a_j = data.axes[j];
        let da_j = s.axis_dots[j];
        let ds_j = s.spatial_axis_dots[j];
        for i in 0..DOF {
            let v = if i <= j {
                data.axes[i].dot(&wa) + s.spatial_axes[i].dot(&wl)
            } else {
                s.momentum_angular[i].dot(&da_j) + s.momentum_linear[i].dot(&ds_j) + s.coriolis_r[i].dot(&a_j)
            };
            data.coriolis[(i, j)] = v;
        }
    }
}

/// Christoffel-consistent `C(q, dq)`: `C(q, x) y = C(q, y) x`, `dM/dt = C + Cᵀ`, computed from
/// the per-body factorisation of Echeandia & Wensing (J. Comput. Nonlinear Dynam. 2021) in
/// O(n²) with composite sums (see the module documentation).
///
/// Runs [`forward_kinematics`], [`velocity_kinematics`] and the CRBA's composite pass (so fills
/// what they fill, but not `data.mass_matrix`) and fills `data.coriolis`. Allocation-free.
pub fn coriolis_matrix<'a>(model: &Model, data: &'a mut Data, q: &VecN, dq: &VecN) -> &'a MatN {
    forward_kinematics(model, data, q);
    velocity_kinematics(model, data, dq);
    composite_inertias(model, data);
    fill_coriolis(model, data);
    &data.coriolis
}
