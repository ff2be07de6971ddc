//! The admittance model and the task errors (spec §4.4–4.5, paper eq. 8).

use nalgebra::{Matrix3, Vector3};

use crate::envelope::{saturate_twist, EnvelopeLimits};
use crate::model::{Data, Vec6, VecN};
use crate::params::{GainMatrix, Gains};
use crate::so3;

/// The virtual model's state: desired pose `p_d, R_d` and twist `v_d` (world axes).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Admittance {
    /// `p_d`, m.
    pub position: Vector3<f64>,
    /// `R_d`.
    pub rotation: Matrix3<f64>,
    /// `v_d = [linear; angular]`.
    pub twist: Vec6,
}

impl Admittance {
    /// At rest at the given pose (spec §3: the TCP pose at the first step).
    pub fn at_rest(position: Vector3<f64>, rotation: Matrix3<f64>) -> Self {
        Admittance { position, rotation, twist: Vec6::zeros() }
    }

    /// One semi-implicit Euler step of `Λ̄ dv_d + μ̄ v_d = F'_e` (eq. 8):
    /// `v_d ← v_d + dt Λ̄⁻¹(F'_e − μ̄ v_d)`, `p_d ← p_d + dt v_d[0:3]`, `R_d ← Exp(dt v_d[3:6]) R_d`,
    /// with the new `v_d` saturated by the safety envelope (spec §8.1) before it is integrated.
    /// Returns the twist before the saturation, if it saturated.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn update(
        &mut self,
        mass_inverse: &GainMatrix<6>,
        damping: &GainMatrix<6>,
        force: &Vec6,
        dt: f64,
        envelope: &EnvelopeLimits,
    ) -> Option<Vec6> {
        self.twist += mass_inverse.times(&(force - damping.times(&self.twist))) * dt;
        let saturated = if envelope.active { saturate_twist(&mut self.twist, envelope) } else { None };
        self.position += self.twist.fixed_rows::<3>(0) * dt;
        let rotation_step = so3::exp(&(self.twist.fixed_rows::<3>(3) * dt));
        self.rotation = rotation_step * self.rotation;
        saturated
    }

    /// The pose error `x̃ = [p_d − p; Log(R_d Rᵀ)]` (spec §4.5).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn pose_error(&self, position: &Vector3<f64>, rotation: &Matrix3<f64>) -> Vec6 {
        let linear = self.position - position;
        let angular = so3::log(&(self.rotation * rotation.transpose()));
        Vec6::new(linear.x, linear.y, linear.z, angular.x, angular.y, angular.z)
    }

    /// `T_adm = ½ v_dᵀ Λ̄ v_d`, the admittance model's kinetic energy.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn kinetic_energy(&self, mass: &GainMatrix<6>) -> f64 {
        0.5 * self.twist.dot(&mass.times(&self.twist))
    }

    /// The task errors of this step (spec §4.5) against the robot's TCP in `data`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn task_errors(&self, data: &Data, dq: &VecN) -> TaskErrors {
        let pose_error = self.pose_error(&data.tcp_position, &data.tcp_rotation);
        let tcp_twist: Vec6 = data.jacobian * dq;
        TaskErrors { pose_error, tcp_twist, twist_error: self.twist - tcp_twist }
    }
}

/// The task errors of one step (spec §4.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskErrors {
    /// `x̃ = [p_d − p; Log(R_d Rᵀ)]`.
    pub pose_error: Vec6,
    /// `dx = J dq`, the TCP twist.
    pub tcp_twist: Vec6,
    /// `dx̃ = v_d − dx`.
    pub twist_error: Vec6,
}

/// The velocity-PI's task force (eq. 9) with its two products, each formed once per step (the
/// books and the storages reuse them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskForce {
    /// `K_ai x̃`.
    pub stiffness: Vec6,
    /// `K_ap dx̃`.
    pub damping: Vec6,
    /// `F_a = K_ai x̃ + ψ K_ap dx̃` (eq. 9).
    pub force: Vec6,
}

impl TaskForce {
    /// `F_a` from the task errors and the flow valve `ψ` (eq. 9, 21).
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(gains: &Gains, errors: &TaskErrors, psi: f64) -> TaskForce {
        let stiffness = gains.task_position_gain.times(&errors.pose_error);
        let damping = gains.task_velocity_gain.times(&errors.twist_error);
        TaskForce { stiffness, damping, force: stiffness + damping * psi }
    }
}
