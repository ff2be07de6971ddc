//! The torque of one step (spec §4.8, paper eq. 7): `τ = g + Jᵀ(σF_a) + Nᵀ Z(σF_n) + τμ`,
//! before the limits ([`crate::limits`]).

use crate::admittance::{TaskErrors, TaskForce};
use crate::books::NullspaceGain;
use crate::model::{Data, Vec6, VecN};
use crate::nullspace::{NullSpace, NullspaceForce};
use crate::params::Gains;

/// The forces of eq. 7: the task force (eq. 9, [`TaskForce`]), the null-space force (eq. 10,
/// [`NullspaceForce`]) and the valved forces the step applies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forces {
    /// `F_a` and its products.
    pub task: TaskForce,
    /// `F_n` and its stiffness product.
    pub nullspace: NullspaceForce,
    /// `σF_a`.
    pub valved_task: Vec6,
    /// `σF_e`, the wrench the admittance model was driven with.
    pub valved_wrench: Vec6,
}

impl Forces {
    /// Eq. 9 and 10 with the flow valve `ψ` of `gain`, valved by `σ`.
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn compute(
        gains: &Gains,
        errors: &TaskErrors,
        gain: &NullspaceGain,
        sigma: f64,
        valved_wrench: Vec6,
    ) -> Forces {
        let task = TaskForce::compute(gains, errors, gain.psi);
        let nullspace = NullspaceForce::compute(gains, &gain.modulated_error, &gain.modulated_error_rate, gain.psi);
        Forces { task, nullspace, valved_task: task.force * sigma, valved_wrench }
    }
}

/// The parts of eq. 7 (the books need the null-space torque alone) and their sum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Torques {
    /// `Nᵀ Z(σF_n)`; zero at a singular pose (spec §7).
    pub nullspace: VecN,
    /// `τ = g + Jᵀ(σF_a) + Nᵀ Z(σF_n) + τμ + τ_env`, before the limits.
    pub unclipped: VecN,
}

impl Torques {
    /// Eq. 7 from the valved task force `σF_a`, the null-space force `F_n` and `σ`. At a
    /// singular pose the null-space torque and `τμ` are dropped (spec §7); with the `sampled`
    /// books so is `τμ` while `σ = 0`: held over a period it does work `τμᵀΔq ≠ 0` (its power
    /// `dqᵀτμ` is zero only in continuous time), which an empty tank cannot pay for.
    /// `tcp_twist` is `J dq` ([`TaskErrors::tcp_twist`]). The safety envelope's torque
    /// `envelope` (spec §8), if it runs, is added last.
    #[allow(clippy::too_many_arguments)] // eq. 7's parts and the envelope's
    #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
    pub fn assemble(
        data: &Data,
        nullspace: &NullSpace,
        forces: &Forces,
        sigma: f64,
        dq: &VecN,
        tcp_twist: &Vec6,
        sampled: bool,
        envelope: Option<&VecN>,
    ) -> Torques {
        let task_torque = data.jacobian.transpose() * forces.valved_task;
        let (nullspace_torque, decoupling_torque) = if nullspace.singular {
            (VecN::zeros(), VecN::zeros())
        } else {
            let projected = (nullspace.z * forces.nullspace.force)[0] * sigma; // Z σF_n
            let decoupling = if sampled && sigma == 0.0 {
                VecN::zeros()
            } else {
                nullspace.decoupling_torque(&data.jacobian, tcp_twist, dq)
            };
            (nullspace.n.transpose() * projected, decoupling)
        };
        let unclipped = data.gravity_torque + task_torque + nullspace_torque + decoupling_torque;
        Torques { nullspace: nullspace_torque, unclipped: envelope.map_or(unclipped, |envelope| unclipped + envelope) }
    }
}
