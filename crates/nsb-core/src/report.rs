//! The step's [`Report`] (spec §4, §5): every quantity the spec names, declared once.
//!
//! [`report_fields!`](crate::report_fields) holds the one list of the report's fields (name,
//! type, doc). It declares [`Report`] here and gives the binding (nsb-py) its getters,
//! `as_dict`, `COLUMNS` and the flat row; the MCAP schema is read off `Report`'s serde form
//! ([`crate::log`]). Adding a field: one line in the list, then set it in [`Report::assemble`]'s
//! caller (`controller.rs`) and document it in `python/nsb/_nsb.pyi` (checked by stubtest).

use nalgebra::Vector3;

use crate::model::{Vec6, VecN};

/// Calls `$callback! { scalars { name: "doc", … } flags { … } vectors { name: Type [len]: "doc", … } }`
/// with the report's fields (besides `step_index: u64`, which every user treats apart), in the
/// order of the flat row (`Report.COLUMNS`): scalars (`f64`), flags (`bool`), vectors.
#[macro_export]
macro_rules! report_fields {
    ($callback:ident) => {
        $callback! {
            scalars {
                time: "Control time of this step, `step_index · dt` plus the measured periods' excess over `dt`, s.",
                tank_energy: "`E_t` after this step, J.",
                budget: "`w2` after this step (eq. 20b), J.",
                error_energy: "`w1 = ½ q̄ᵀ K_np q̄` (eq. 20a), J.",
                beta: "`β` (eq. 19).",
                alpha: "`α` (eq. 15); 1 for the constant-gain controller, whose tank takes all dissipation.",
                sigma: "`σ` (eq. 16).",
                psi: "`ψ` (eq. 21).",
                power_task: "`P_a = dxᵀσF_a`, W.",
                power_nullspace: "`P_n = (N dq)(Z σF_n)`, W.",
                power_external: "`P_e = v_dᵀσF_e`, W.",
                power_bypass: "`B = dx̃ᵀK_ai x̃ + D_pi`, W.",
                power_dissipation: "`D = D_adm + D_pi`, W.",
                power_clipping: "`dqᵀ(τ_clipped − τ)`, the power the limits added, W.",
                power_out: "`P_out = dqᵀ(τ − g)`, the power into the robot (gravity compensation excluded), W.",
                admittance_energy: "`T_adm = ½ v_dᵀΛ̄v_d`, J.",
                task_potential: "`V_pi = ½ x̃ᵀK_ai x̃`, J.",
                nullspace_potential: "`V_n`: `w2` for the bypass controller, `½ q̃ᵀK_np q̃` for the constant-gain one, J.",
                controller_energy: "`H_c = T_adm + V_pi + V_n + V_band + E_t`, J.",
                manipulability: "`‖z‖ = √det(J Jᵀ)`.",
                power_envelope: "`dqᵀτ_env`, the safety envelope's torque's power into the robot (spec §8; ≤ 0 from its dampers), W.",
                envelope_dissipation: "`−dqᵀτ_d + D_sat`, the power the envelope's damping floor and speed saturation take out (spec §8.5), W.",
                band_potential: "`V_band`, the energy stored in the envelope's position bands (part of `H_c`, spec §8.3), J.",
            }
            flags {
                rate_limited: "The rate limit changed the torque.",
                effort_limited: "The effort limits changed the torque.",
                tank_full: "A full tank refused (part of) a charge.",
                budget_empty: "`w2` ran out; the deficit came from the tank.",
                beta_capped: "β was capped at `β_max`.",
                w1_zero: "`w1 = 0`; β kept its last value.",
                singular: "Singular pose (spec §7): `Z` frozen, `τ_μ` and the null-space torque dropped.",
                tank_empty: "`σ = 0`: the tank was empty, no admittance input and no task or null-space force.",
                wrench_measured: "The step used a measured wrench instead of the observer's estimate.",
                admittance_saturated: "The envelope saturated the admittance model's speed (spec §8.1).",
                joint_velocity_damped: "A joint's speed was above `ρ ×` its allowed speed: the envelope's damping floor acted (spec §8.2).",
                tcp_speed_damped: "The TCP's speed was above `ρ ×` its limit: the envelope's TCP barrier acted (spec §8.2).",
                in_position_band: "A joint was inside the envelope's position band near a URDF limit (spec §8.3).",
                empty_tank_damped: "`σ = 0` and the envelope damped the joints (spec §8.2).",
                beyond_joint_limits: "A measured `q_i` was outside the URDF joint limits (accepted, and flagged: a real arm reports a small overshoot at a limit, and a reading far beyond it is for the caller to judge; a continuous joint's limits are ±∞).",
            }
            vectors {
                torque: VecN [7]: "`τ`, the commanded joint torque (after the limits), N·m.",
                external_wrench: Vec6 [6]: "`F_e`, the external wrench the admittance model sees (estimated or measured).",
                external_torque: VecN [7]: "`τ̂_h = r`, the momentum observer's external joint torque.",
                pose_error: Vec6 [6]: "`x̃ = [p_d − p; Log(R_d Rᵀ)]`.",
                twist_error: Vec6 [6]: "`dx̃ = v_d − J dq`.",
                joint_error: VecN [7]: "`q̄ = q_d − q`.",
                desired_position: Vector3<f64> [3]: "`p_d`.",
                desired_twist: Vec6 [6]: "`v_d`.",
                tcp_position: Vector3<f64> [3]: "`p`, the TCP position.",
                envelope_torque: VecN [7]: "`τ_env = τ_d + τ_s`, the safety envelope's part of `τ` before the limits (spec §8), N·m.",
            }
        }
    };
}

macro_rules! declare_report {
    (
        scalars { $($s:ident : $sdoc:literal),* $(,)? }
        flags { $($f:ident : $fdoc:literal),* $(,)? }
        vectors { $($v:ident : $vty:ty [$n:literal] : $vdoc:literal),* $(,)? }
    ) => {
        /// Every quantity of one step that the spec names (§4, §5), for logging, plots and tests.
        #[derive(Debug, Clone, Copy, PartialEq, Default)]
        #[cfg_attr(feature = "serde", derive(serde::Serialize))]
        pub struct Report {
            /// Step number in this run, from 0.
            pub step_index: u64,
            $( #[doc = $sdoc] pub $s: f64, )*
            $( #[doc = $fdoc] pub $f: bool, )*
            $( #[doc = $vdoc] pub $v: $vty, )*
        }

        impl Report {
            /// Every number of the report is finite (spec §7: a step commits only then).
            #[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
            pub(crate) fn is_finite(&self) -> bool {
                true $( && self.$s.is_finite() )* $( && self.$v.iter().all(|x| x.is_finite()) )*
            }
        }
    };
}

report_fields!(declare_report);

/// The length of a vector type, for the check below.
trait Length {
    const LENGTH: usize;
}

impl<const R: usize> Length for nalgebra::SVector<f64, R> {
    const LENGTH: usize = R;
}

macro_rules! check_lengths {
    (
        scalars { $($s:tt)* }
        flags { $($f:tt)* }
        vectors { $($v:ident : $vty:ty [$n:literal] : $vdoc:literal),* $(,)? }
    ) => {
        // The lengths in the list (what the binding's flat row uses) are the types' lengths.
        const _: () = { $( assert!(<$vty as Length>::LENGTH == $n); )* };
    };
}

report_fields!(check_lengths);

/// What one step computed, by part, for [`Report::assemble`].
#[derive(Debug, Clone, Copy)]
pub struct StepParts<'a> {
    /// The parameter `dt` (the nominal period), s; the report's time adds the state's
    /// `period_excess`.
    pub dt: f64,
    /// The state after the step (books, admittance), before its index advances.
    pub state: &'a crate::controller::ControllerState,
    /// The robot terms of the step (TCP position, `g`).
    pub data: &'a crate::model::Data,
    /// `dq`.
    pub dq: &'a VecN,
    /// The null space (manipulability, singular).
    pub nullspace: &'a crate::nullspace::NullSpace,
    /// `F_e`, the wrench the admittance model saw (before σ).
    pub external_wrench: Vec6,
    /// `true` when `F_e` was measured.
    pub wrench_measured: bool,
    /// `true` when a measured `q_i` was outside the URDF joint limits.
    pub beyond_joint_limits: bool,
    /// `τ̂_h`.
    pub external_torque: VecN,
    /// `σ`.
    pub sigma: f64,
    /// `α`.
    pub alpha: f64,
    /// `x̃`, `dx̃`.
    pub errors: &'a crate::admittance::TaskErrors,
    /// `q̄`, `w1`, β and its flags, `ψ`.
    pub gain: &'a crate::books::NullspaceGain,
    /// `τ` after the limits.
    pub torque: VecN,
    /// Which limit changed the torque.
    pub clipped: crate::limits::Clipped,
    /// The powers of the books.
    pub powers: &'a crate::books::Powers,
    /// Which edge rule of the books fired.
    pub rules: crate::books::BookRules,
    /// The storages after the step.
    pub storages: &'a crate::books::Storages,
    /// The safety envelope's torque and flags.
    pub envelope: &'a crate::envelope::EnvelopeTorque,
    /// The envelope saturated the admittance model's speed.
    pub saturated: bool,
}

impl Report {
    /// The report of one step from its parts.
    #[inline]
    pub fn assemble(parts: &StepParts<'_>) -> Report {
        let StepParts { state, powers, storages, gain, errors, .. } = *parts;
        Report {
            step_index: state.step_index,
            time: state.step_index as f64 * parts.dt + state.period_excess,
            tank_energy: state.books.tank_energy,
            budget: state.books.budget,
            error_energy: gain.error_energy,
            beta: gain.update.beta,
            alpha: parts.alpha,
            sigma: parts.sigma,
            psi: gain.psi,
            power_task: powers.task,
            power_nullspace: powers.nullspace,
            power_external: powers.external,
            power_bypass: powers.bypass,
            power_dissipation: powers.dissipation(),
            power_clipping: powers.clipping,
            power_out: parts.dq.dot(&(parts.torque - parts.data.gravity_torque)),
            admittance_energy: storages.admittance_energy,
            task_potential: storages.task_potential,
            nullspace_potential: storages.nullspace_potential,
            controller_energy: storages.controller_energy,
            manipulability: parts.nullspace.manipulability,
            rate_limited: parts.clipped.rate,
            effort_limited: parts.clipped.effort,
            tank_full: parts.rules.tank_full,
            budget_empty: parts.rules.budget_empty,
            beta_capped: gain.update.capped,
            w1_zero: gain.update.w1_zero,
            singular: parts.nullspace.singular,
            tank_empty: parts.sigma == 0.0,
            wrench_measured: parts.wrench_measured,
            beyond_joint_limits: parts.beyond_joint_limits,
            torque: parts.torque,
            external_wrench: parts.external_wrench,
            external_torque: parts.external_torque,
            pose_error: errors.pose_error,
            twist_error: errors.twist_error,
            joint_error: gain.joint_error,
            desired_position: state.admittance.position,
            desired_twist: state.admittance.twist,
            tcp_position: parts.data.tcp_position,
            power_envelope: powers.envelope,
            envelope_dissipation: powers.saturation - parts.dq.dot(&parts.envelope.damping),
            band_potential: storages.band_potential,
            admittance_saturated: parts.saturated,
            joint_velocity_damped: parts.envelope.flags.joint_velocity,
            tcp_speed_damped: parts.envelope.flags.tcp_speed,
            in_position_band: parts.envelope.flags.position_band,
            empty_tank_damped: parts.envelope.flags.tank_empty,
            envelope_torque: parts.envelope.total,
        }
    }
}
