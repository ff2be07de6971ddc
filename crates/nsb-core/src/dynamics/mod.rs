//! Rigid-body dynamics of the serial chain (spec §1), allocation-free.
//!
//! Every function takes the immutable [`Model`] and writes into the preallocated [`Data`]; none
//! allocates, locks or panics (non-finite inputs give non-finite outputs). Conventions (spec §1):
//! world frame = base; `J` is 6×7 with rows `[v; ω]`, `v` the linear velocity of the TCP point
//! and `ω` the angular velocity, both in world axes; `M q̈ + C q̇ + g = τ`.
//!
//! | function | file | source |
//! |---|---|---|
//! | [`forward_kinematics`], [`velocity_kinematics`], [`tcp_jacobian`], [`tcp_jacobian_dot`] | `kinematics.rs` | geometric Jacobian |
//! | [`crba`] | `crba.rs` | Featherstone 2008 §6.2, Pinocchio's world-frame form |
//! | [`coriolis_matrix`] | `coriolis.rs` | Echeandia & Wensing 2021 |
//! | [`rnea`], [`generalized_gravity`], [`potential_energy`] | `rnea.rs` | Luh, Walker & Paul 1980; Featherstone 2008 §5.3 |
//! | [`compute_all_terms`] | here | all of the above, one kinematics pass |

mod coriolis;
mod crba;
mod kinematics;
mod rnea;

use nalgebra::{Matrix3, Vector3};

use crate::model::{Data, Model, VecN, DOF};

pub use coriolis::coriolis_matrix;
pub use crba::crba;
pub use kinematics::{forward_kinematics, tcp_jacobian, tcp_jacobian_dot, velocity_kinematics};
pub(crate) use rnea::gravitational_potential;
pub use rnea::{generalized_gravity, potential_energy, rnea};

/// Scratch space for the algorithms (spatial axes and their derivatives,
/// composite inertias and momenta, RNEA forces). Its contents are meaningful only inside the
/// algorithms; it is part of [`Data`] so that nothing allocates.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    /// `s_i = o_i × a_i`: the linear part, at the world origin, of joint `i`'s spatial axis.
    pub(crate) spatial_axes: [Vector3<f64>; DOF],
    /// `ȧ_i = ω_i × a_i`.
    pub(crate) axis_dots: [Vector3<f64>; DOF],
    /// `ṡ_i = v_{o_i} × a_i + o_i × ȧ_i`.
    pub(crate) spatial_axis_dots: [Vector3<f64>; DOF],
    /// Centre-of-mass velocities, world.
    pub(crate) com_velocities: [Vector3<f64>; DOF],
    /// TCP point velocity, world.
    pub(crate) tcp_velocity: Vector3<f64>,
    /// Mass of the bodies `i..n`.
    pub(crate) composite_mass: [f64; DOF],
    /// `Σ_{b≥i} m_b c_b`.
    pub(crate) composite_first_moment: [Vector3<f64>; DOF],
    /// Rotational inertia of the bodies `i..n` about the world origin, world axes.
    pub(crate) composite_rotational: [Matrix3<f64>; DOF],
    /// Angular part of `F_i = Φ̄_i S_i` (moment about the world origin).
    pub(crate) momentum_angular: [Vector3<f64>; DOF],
    /// Linear part of `F_i = Φ̄_i S_i`.
    pub(crate) momentum_linear: [Vector3<f64>; DOF],
    /// Coriolis: angular part of `Ψ̄_iᵀ S_i`.
    pub(crate) coriolis_r: [Vector3<f64>; DOF],
    /// Coriolis: angular part of `w_i = Φ̄_i Ṡ_i + Ψ̄_i S_i`.
    pub(crate) coriolis_w_angular: [Vector3<f64>; DOF],
    /// Coriolis: linear part of `w_i`.
    pub(crate) coriolis_w_linear: [Vector3<f64>; DOF],
    /// RNEA: `m_i ä_{c_i}`.
    pub(crate) rnea_force: [Vector3<f64>; DOF],
    /// RNEA: the body's own moment about its joint origin.
    pub(crate) rnea_moment: [Vector3<f64>; DOF],
}

/// `M, C, g, J, dJ` and the TCP pose at `(q, dq)` with one kinematics pass (what the controller
/// calls every step).
///
/// Fills everything [`forward_kinematics`] and [`velocity_kinematics`] fill, and
/// `data.mass_matrix` ([`crba`]), `data.coriolis` ([`coriolis_matrix`]), `data.gravity`
/// ([`generalized_gravity`]), `data.jacobian` ([`tcp_jacobian`]) and `data.jacobian_dot`
/// ([`tcp_jacobian_dot`]); each with the same values as the individual function. Not
/// `data.tau`. Allocation-free.
pub fn compute_all_terms(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
    forward_kinematics(model, data, q);
    velocity_kinematics(model, data, dq);
    kinematics::fill_jacobian(data);
    kinematics::fill_jacobian_dot(data);
    crba::composite_inertias(model, data);
    crba::fill_mass_matrix(data);
    rnea::fill_gravity_from_composites(model, data);
    coriolis::fill_coriolis(model, data);
}
