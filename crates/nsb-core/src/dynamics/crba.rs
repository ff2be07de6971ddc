//! The joint-space inertia `M(q)` by the composite-rigid-body algorithm (CRBA).
//!
//! Source: R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008, §6.2 (Table 6.2),
//! in the world-frame form used by Pinocchio (J. Carpentier et al., "The Pinocchio C++ library",
//! IEEE/SICE SII 2019; `pinocchio/algorithm/crba.hxx`): every spatial quantity is expressed in
//! world axes at the world origin, so composite inertias are plain sums and no frame
//! transformations are needed between bodies.
//!
//! Spatial vectors here are angular-first, at the world origin. Joint `i`'s motion subspace is
//! `S_i = [a_i; o_i × a_i]` (the velocity, at the world origin, of the rigid motion "rotate about
//! the line through `o_i` along `a_i` at unit speed"). Body `b`'s spatial inertia at the origin
//! is `Φ_b = [[I_b + m_b[c_b]ᵀ[c_b], m_b[c_b]], [m_b[c_b]ᵀ, m_b 1]]`, which maps a motion
//! `[ω; v₀]` to the momentum `[I_O ω + m c × v₀; m v₀ − m c × ω]`. With the composite
//! `Φ̄_i = Σ_{b≥i} Φ_b` (the bodies joint `i` moves) and the composite momentum `F_i = Φ̄_i S_i`,
//! `M_ji = S_jᵀ F_i` for `j ≤ i`.

use nalgebra::{Matrix3, Vector3};

use crate::model::{Data, MatN, Model, VecN, DOF};

use super::kinematics::forward_kinematics;

/// The composite spatial inertias `Φ̄_i` (stored as mass, first moment `Σ m_b c_b` and
/// rotational inertia about the world origin) and the composite momenta `F_i = Φ̄_i S_i`, in the
/// scratch space; [`forward_kinematics`] must have run.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn composite_inertias(model: &Model, data: &mut Data) {
    let s = &mut data.scratch;
    let mut mass = 0.0;
    let mut first = Vector3::<f64>::zeros();
    let mut rot = Matrix3::<f64>::zeros();
    for i in (0..DOF).rev() {
        let m = model.bodies[i].mass;
        let c = data.coms[i];
        let mc = c * m;
        // I_O = I_c + m (|c|² 1 − c cᵀ) (parallel-axis theorem to the world origin).
        rot += data.inertias[i] - mc * c.transpose();
        let cc = mc.dot(&c);
        rot[(0, 0)] += cc;
        rot[(1, 1)] += cc;
        rot[(2, 2)] += cc;
        mass += m;
        first += mc;
        s.composite_mass[i] = mass;
        s.composite_first_moment[i] = first;
        s.composite_rotational[i] = rot;
        // F_i = Φ̄_i S_i.
        let a = data.axes[i];
        let sa = s.spatial_axes[i];
        s.momentum_angular[i] = rot * a + first.cross(&sa);
        s.momentum_linear[i] = sa * mass - first.cross(&a);
    }
}

/// Fills `data.mass_matrix` from the composite momenta (after [`composite_inertias`]).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn fill_mass_matrix(data: &mut Data) {
    let s = &data.scratch;
    for i in 0..DOF {
        let n = s.momentum_angular[i];
        let h = s.momentum_linear[i];
        for j in 0..=i {
            let v = data.axes[j].dot(&n) + s.spatial_axes[j].dot(&h);
            data.mass_matrix[(j, i)] = v;
            data.mass_matrix[(i, j)] = v;
        }
    }
}

/// `M(q)`, symmetric positive definite, by the composite-rigid-body algorithm (Featherstone 2008,
/// §6.2, in Pinocchio's world-frame form, Carpentier et al. 2019): `M_ji = S_jᵀ Φ̄_i S_i` for
/// `j ≤ i`, `Φ̄_i` the composite spatial inertia of the bodies `i..n` at the world origin.
///
/// Runs [`forward_kinematics`] (so fills what it fills) and fills `data.mass_matrix`.
/// Allocation-free.
pub fn crba<'a>(model: &Model, data: &'a mut Data, q: &VecN) -> &'a MatN {
    forward_kinematics(model, data, q);
    composite_inertias(model, data);
    fill_mass_matrix(data);
    &data.mass_matrix
}
