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

use crate::model::{Data, Model, VecN};

pub use coriolis::coriolis_matrix;
pub use crba::crba;
pub use kinematics::{forward_kinematics, tcp_jacobian, tcp_jacobian_dot, velocity_kinematics};
pub(crate) use rnea::gravitational_potential;
pub use rnea::{generalized_gravity, potential_energy, rnea};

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
