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
pub(crate) use kinematics::jacobian_dot_times;
pub use kinematics::{forward_kinematics, tcp_jacobian, tcp_jacobian_dot, velocity_kinematics};
pub(crate) use rnea::gravitational_potential;
pub use rnea::{generalized_gravity, potential_energy, rnea};

/// `M, C, g, J, dJ` and the TCP pose at `(q, dq)` with one kinematics pass (the controller's
/// step calls a crate-internal pass that is the same without `dJ` and the joint placements).
///
/// Fills everything [`forward_kinematics`] and [`velocity_kinematics`] fill, and
/// `data.mass_matrix` ([`crba`]), `data.coriolis` ([`coriolis_matrix`]), `data.gravity_torque`
/// ([`generalized_gravity`]), `data.jacobian` ([`tcp_jacobian`]) and `data.jacobian_dot`
/// ([`tcp_jacobian_dot`]); each with the same values as the individual function. Not
/// `data.tau`. Allocation-free.
///
/// Runs the fastest copy this CPU supports ([`crate::cpu::CodePath::fastest`]; bit-identical on
/// every copy).
pub fn compute_all_terms(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::x86_64_v3_supported() {
        // SAFETY: the CPU has every feature the copy is compiled for.
        return unsafe { compute_all_terms_x86_64_v3(model, data, q, dq) };
    }
    compute_all_terms_body(model, data, q, dq);
}

crate::cpu::compiled_for_x86_64_v3! {
    /// [`compute_all_terms`] compiled for x86-64-v3.
    unsafe fn compute_all_terms_x86_64_v3(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
        compute_all_terms_body(model, data, q, dq);
    }
}

/// [`compute_all_terms`]' portable copy, for the test that compares the copies (`cpu.rs`).
#[cfg(test)]
pub(crate) fn compute_all_terms_portable(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
    compute_all_terms_body(model, data, q, dq);
}

/// [`compute_all_terms`]' work, inlined into each code path.
#[inline(always)]
fn compute_all_terms_body(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
    fill_terms::<true, false>(model, data, q, dq);
    kinematics::fill_jacobian_dot(data); // reads the kinematics only, writes only `dJ`
}

/// What [`compute_all_terms`] fills except `data.jacobian_dot` and `data.joint_placements`: the
/// controller's step reads no placement, and uses `dJ` only in the product `dJ Zᵀ`, which it
/// forms with [`jacobian_dot_times`] (from the velocity pass this leaves in the scratch space)
/// without filling the 6×7 matrix. `z_axes` is [`Model::all_joints_about_z`] of `model` (the
/// controller reads it once, at construction). Allocation-free.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn compute_step_terms(model: &Model, data: &mut Data, q: &VecN, dq: &VecN, z_axes: bool) {
    if z_axes {
        fill_terms::<false, true>(model, data, q, dq);
    } else {
        fill_terms::<false, false>(model, data, q, dq);
    }
}

/// The passes both of the above run; `data.joint_placements` only with `PLACEMENTS`; `Z_AXES`
/// as in [`kinematics::forward_kinematics_into`].
#[inline(always)]
fn fill_terms<const PLACEMENTS: bool, const Z_AXES: bool>(model: &Model, data: &mut Data, q: &VecN, dq: &VecN) {
    kinematics::forward_kinematics_into::<PLACEMENTS, Z_AXES>(model, data, q);
    velocity_kinematics(model, data, dq);
    kinematics::fill_jacobian(data);
    crba::composite_inertias(model, data);
    crba::fill_mass_matrix(data);
    rnea::fill_gravity_from_composites(model, data);
    coriolis::fill_coriolis(model, data);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Vec6;

    fn panda() -> Model {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
        crate::urdf::model_from_urdf_file(path, crate::urdf::PANDA_TCP).expect("panda")
    }

    /// States spread over the Panda's range, with velocities of every sign.
    fn states() -> impl Iterator<Item = (VecN, VecN, VecN)> {
        (0..40).map(|k| {
            let f = |i: usize, a: f64| ((k * 7 + i) as f64 * a).sin();
            (
                VecN::from_fn(|i, _| 1.5 * f(i, 0.37)),
                VecN::from_fn(|i, _| 2.0 * f(i, 1.13)),
                VecN::from_fn(|i, _| f(i, 2.71)),
            )
        })
    }

    /// The step's lean pass fills what `compute_all_terms` fills (bit for bit; the same code),
    /// and its products equal the full pass's matrices times the vector (compute_all_terms' `dJ` is
    /// checked against finite differences, MuJoCo and Pinocchio elsewhere).
    #[test]
    fn step_terms_and_products_match_compute_all_terms() {
        let model = panda();
        let (mut full, mut lean) = (Data::new(&model), Data::new(&model));
        for (q, dq, x) in states() {
            compute_all_terms(&model, &mut full, &q, &dq);
            compute_step_terms(&model, &mut lean, &q, &dq, model.all_joints_about_z());
            assert_eq!(full.mass_matrix, lean.mass_matrix);
            assert_eq!(full.coriolis, lean.coriolis);
            assert_eq!(full.gravity_torque, lean.gravity_torque);
            assert_eq!(full.jacobian, lean.jacobian);
            assert_eq!((full.tcp_position, full.tcp_rotation), (lean.tcp_position, lean.tcp_rotation));
            let want: Vec6 = full.jacobian_dot * x;
            let got = jacobian_dot_times(&lean, &x);
            let scale = full.jacobian_dot.norm() * x.norm();
            assert!((got - want).norm() <= 1e-14 * scale, "dJ x: {got} vs {want}");
        }
    }
}
