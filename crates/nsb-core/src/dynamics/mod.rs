//! Rigid-body dynamics of the serial chain (spec §1), allocation-free.
//!
//! PLACEHOLDER: the signatures below are the contract; the dynamics helper implements them in
//! `kinematics.rs`, `crba.rs`, `coriolis.rs`, `rnea.rs`.

use crate::model::{Data, Mat6N, MatN, Model, VecN};

/// Scratch space for the algorithms (composite inertias, per-body Jacobians, ...).
#[derive(Debug, Clone, Default)]
pub struct Scratch {}

/// Placements, axes, origins, centres of mass, world inertias and the TCP pose at `q`.
pub fn forward_kinematics(_model: &Model, _data: &mut Data, _q: &VecN) {
    unimplemented!()
}

/// `J(q)` at the TCP (spec §1 convention). Runs forward kinematics.
pub fn tcp_jacobian<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN) -> &'a Mat6N {
    unimplemented!()
}

/// `dJ(q, dq)`. Runs forward and velocity kinematics.
pub fn tcp_jacobian_dot<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN, _dq: &VecN) -> &'a Mat6N {
    unimplemented!()
}

/// `M(q)` by the composite-rigid-body algorithm.
pub fn crba<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN) -> &'a MatN {
    unimplemented!()
}

/// Christoffel-consistent `C(q, dq)`.
pub fn coriolis_matrix<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN, _dq: &VecN) -> &'a MatN {
    unimplemented!()
}

/// `g(q)`.
pub fn generalized_gravity<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN) -> &'a VecN {
    unimplemented!()
}

/// `τ = M ddq + C dq + g` by the recursive Newton–Euler algorithm.
pub fn rnea<'a>(_model: &Model, _data: &'a mut Data, _q: &VecN, _dq: &VecN, _ddq: &VecN) -> &'a VecN {
    unimplemented!()
}

/// `M, C, g, J, dJ` and the TCP pose at `(q, dq)` with one kinematics pass.
pub fn compute_all_terms(_model: &Model, _data: &mut Data, _q: &VecN, _dq: &VecN) {
    unimplemented!()
}
