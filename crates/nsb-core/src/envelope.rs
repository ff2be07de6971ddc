//! The safety envelope (spec §8): what keeps a pull from driving the arm past its limits.
//!
//! Four parts, each passive and booked (spec §8.5):
//!
//! 1. **Speed** ([`saturate_twist`]): the admittance model's twist `v_d` is scaled down, as a
//!    whole, so that its linear and angular speeds stay at `ρ ×` the TCP limits. Scaling the
//!    whole twist by `s ≤ 1` lowers `T_adm = ½ v_dᵀΛ̄v_d` for any SPD `Λ̄`; the books see it as
//!    the dissipation `D_sat` of the force the model actually integrated.
//! 2. **Joint velocity** and **TCP speed** ([`envelope_torque`]): a damping floor
//!    `τ_d = −(D_q + J_vᵀ d_v J_v + J_ωᵀ d_ω J_ω) dq` that is zero below `ρ ×` each limit and
//!    grows quadratically to its maximum at the limit (a barrier). Its power `−dqᵀB dq ≤ 0`.
//! 3. **Joint position**: in a band of width `b` inside each URDF position limit, a spring
//!    `τ_s = −∂V_band/∂q` whose potential `V_band` is part of `H_c`, and a velocity limit toward
//!    the limit that falls to zero at it (so the damping floor brakes the joint in the band).
//! 4. **Tank empty**: while `σ = 0` every joint keeps a damping of `tank_empty_damping ×` its
//!    floor's maximum.
//!
//! The damping is held over a sample (zero-order hold). [`envelope_torque`] scales the floor so
//! that `dt · tr(M⁻¹B) ≤ κ` ([`SAMPLED_DAMPING_BUDGET`]): then each mode of the damped motion
//! decays without changing sign within a sample, and the held torque's work is negative
//! (spec §8.4 has the derivation). Whatever the other forces do within the sample, the sampled
//! books (§5b) book the held torque's work exactly, and the paper's books charge the tank with
//! `dt · dqᵀτ_env + ΔV_band`, so that `H_c` changes by exactly the envelope's `−dt · dqᵀτ_env`.

use nalgebra::Vector3;

use crate::model::{Data, Mat6N, Model, Vec6, VecN, DOF};

/// Which envelope runs (the parameter `envelope`, spec §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Envelope {
    /// No envelope: the controller of spec §4 alone, bit for bit.
    Off,
    /// The robot's limits: the URDF's joint velocity and position limits, and the TCP speed
    /// limits `tcp_speed_limit`, `tcp_angular_speed_limit` (libfranka's 1.7 m/s, 2.5 rad/s).
    #[default]
    Robot,
    /// As `Robot`, with the TCP's linear speed limit lowered to ISO 10218-1's reduced speed
    /// ([`REDUCED_TCP_SPEED`]).
    Reduced,
}

impl Envelope {
    /// Every value, the default first.
    pub const ALL: [Envelope; 3] = [Envelope::Robot, Envelope::Off, Envelope::Reduced];

    /// The parameter's value names, as in TOML and Python (serde's `snake_case` of the cases).
    pub const NAMES: [&'static str; 3] = [Envelope::ALL[0].name(), Envelope::ALL[1].name(), Envelope::ALL[2].name()];

    /// The value named `name` ([`Envelope::NAMES`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Envelope::ALL.into_iter().find(|v| v.name() == name)
    }

    /// This value's name.
    pub const fn name(self) -> &'static str {
        match self {
            Envelope::Off => "off",
            Envelope::Robot => "robot",
            Envelope::Reduced => "reduced",
        }
    }
}

/// ISO 10218-1:2011 §5.6's reduced speed: the TCP at most 250 mm/s, m/s.
pub const REDUCED_TCP_SPEED: f64 = 0.25;

/// `κ`: the damping floor is scaled so that `dt · tr(M⁻¹B) ≤ κ` (spec §8.4). Below 1, every mode
/// of `dq⁺ = (I − dt M⁻¹B) dq` keeps its sign within a sample; ½ leaves the other half of the
/// sample's budget to the rest of the controller.
pub const SAMPLED_DAMPING_BUDGET: f64 = 0.5;

/// The force the TCP speed barrier resists with at the linear speed limit, N: more than the
/// largest pull the arm can hold (spec §8.2). Its damping is this over the limit (100 N·s/m at
/// 1.7 m/s, 680 N·s/m at the reduced 0.25 m/s), before the sample's budget.
pub const TCP_BARRIER_FORCE: f64 = 170.0;

/// The moment the TCP speed barrier resists with at the angular speed limit, N·m (10 N·m·s/rad
/// at 2.5 rad/s).
pub const TCP_BARRIER_MOMENT: f64 = 25.0;

/// The band spring's torque at the position limit, in units of the joint's effort limit (spec
/// §8.3): at 1, a pull on the wrist pushed joint 5 3 mrad past its limit (80 N, 1 of 8 poses),
/// against the controller's own task force on the same joint.
pub const BAND_TORQUE_RATIO: f64 = 2.0;

/// The envelope of one controller, resolved once from the model and the parameters (load time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeLimits {
    /// `false` for [`Envelope::Off`]: nothing below runs.
    pub active: bool,
    /// `ρ`, the fraction of each limit where the barriers start (and the admittance saturates).
    pub onset: f64,
    /// The TCP's linear and angular speed limits, m/s and rad/s.
    pub tcp_speed: (f64, f64),
    /// `v̄`, the URDF joint velocity limits, rad/s.
    pub velocity: VecN,
    /// The joint damping floor's maximum `effort / v̄` (before the sample's budget), N·m·s/rad.
    pub damping_max: VecN,
    /// The damping kept while `σ = 0`, as a fraction of `damping_max`.
    pub empty_fraction: f64,
    /// The URDF position limits, rad.
    pub lower: VecN,
    /// See `lower`.
    pub upper: VecN,
    /// `b`, the position band's width per joint (0: no band), rad.
    pub band: VecN,
    /// The band spring's largest torque (the effort limit; 0 where that is not finite), N·m.
    pub band_torque: VecN,
}

impl EnvelopeLimits {
    /// The envelope of `model` with the parameters `envelope`, `tcp_speed_limit` and
    /// `tcp_angular_speed_limit` (`tcp_speed`), `envelope_onset`, `position_band` and
    /// `tank_empty_damping` (validated by [`crate::params::Params::resolve`]).
    pub fn new(
        model: &Model,
        envelope: Envelope,
        tcp_speed: (f64, f64),
        onset: f64,
        position_band: f64,
        tank_empty_damping: f64,
    ) -> Self {
        let velocity = model.velocity_limits();
        let effort = model.effort_limits();
        let (lower, upper) = (model.lower_limits(), model.upper_limits());
        let linear = match envelope {
            Envelope::Reduced => tcp_speed.0.min(REDUCED_TCP_SPEED),
            _ => tcp_speed.0,
        };
        EnvelopeLimits {
            active: envelope != Envelope::Off,
            onset,
            tcp_speed: (linear, tcp_speed.1),
            velocity,
            damping_max: VecN::from_fn(|i, _| joint_damping_max(effort[i], velocity[i])),
            empty_fraction: tank_empty_damping,
            lower,
            upper,
            // Both bands fit in the range; a range of 0 (or a NaN one) has none.
            band: VecN::from_fn(|i, _| {
                let range = upper[i] - lower[i];
                if range > 0.0 {
                    position_band.min(0.25 * range)
                } else {
                    0.0
                }
            }),
            band_torque: effort.map(|e| if e.is_finite() { e } else { 0.0 }),
        }
    }

    /// The linear and angular speeds at which the admittance model saturates: `ρ ×` the TCP
    /// limits, where the TCP barrier starts.
    pub fn admittance_speed(&self) -> (f64, f64) {
        (self.onset * self.tcp_speed.0, self.onset * self.tcp_speed.1)
    }
}

/// `effort / v̄`, the damping that resists with the effort limit at the velocity limit; `+∞`
/// where that is not a finite number (the sample's budget then decides), 0 for no effort.
fn joint_damping_max(effort: f64, velocity: f64) -> f64 {
    if effort == 0.0 {
        return 0.0;
    }
    let damping = effort / velocity;
    if damping.is_finite() && damping >= 0.0 {
        damping
    } else {
        f64::INFINITY
    }
}

/// The speed saturation (spec §8.1): scales `twist` by `s = min(1, v_max/|v|, ω_max/|ω|)` and
/// returns the twist before, if it saturated. The saturating force `−Λ̄(v_pre − v_post)/dt` then
/// did the work `D_sat · dt = v_postᵀΛ̄(v_pre − v_post) = s(1 − s) v_preᵀΛ̄v_pre ≥ 0` at the
/// integrated twist, for any SPD `Λ̄` (the caller books it).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn saturate_twist(twist: &mut Vec6, limits: &EnvelopeLimits) -> Option<Vec6> {
    let (linear_max, angular_max) = limits.admittance_speed();
    let linear = twist.fixed_rows::<3>(0).norm();
    let angular = twist.fixed_rows::<3>(3).norm();
    let mut scale: f64 = 1.0;
    if linear > linear_max {
        scale = linear_max / linear;
    }
    if angular > angular_max {
        scale = scale.min(angular_max / angular);
    }
    if scale.partial_cmp(&1.0) != Some(std::cmp::Ordering::Less) {
        return None; // (a NaN twist is not saturated: the step refuses it)
    }
    let before = *twist;
    *twist = before * scale;
    Some(before)
}

/// Which part of the envelope acted in a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EnvelopeFlags {
    /// A joint's damping floor acted (its speed above `ρ ×` its allowed speed).
    pub joint_velocity: bool,
    /// The TCP speed barrier acted.
    pub tcp_speed: bool,
    /// A joint was inside a position band.
    pub position_band: bool,
    /// `σ = 0`, and the empty-tank damping acted.
    pub tank_empty: bool,
}

/// The envelope's torque of one step (spec §8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeTorque {
    /// `τ_d = −B dq`, the damping floor's torque, N·m.
    pub damping: VecN,
    /// `τ_s = −∂V_band/∂q`, the band springs' torque, N·m.
    pub spring: VecN,
    /// `τ_env = τ_d + τ_s`, N·m.
    pub total: VecN,
    /// `V_band(q)`, the band springs' potential, J.
    pub band_potential: f64,
    /// Which part acted.
    pub flags: EnvelopeFlags,
}

impl EnvelopeTorque {
    /// No envelope torque (the envelope off, or nothing near a limit).
    pub fn zero() -> Self {
        EnvelopeTorque {
            damping: VecN::zeros(),
            spring: VecN::zeros(),
            total: VecN::zeros(),
            band_potential: 0.0,
            flags: EnvelopeFlags::default(),
        }
    }
}

/// The position band of one joint at `q` (spec §8.3): `(V, τ_s, v_a)`, the spring's potential
/// and torque and the speed allowed toward the limit, `v̄ · √(d/b)` at a distance `d < b` from
/// the limit the joint moves toward (0 at and beyond it), `v̄` elsewhere.
///
/// The spring is `k = 2τ̄ / b` over the band's depth `p = b − d`: `V = ½kp²`, `τ_s = ∓kp`, twice
/// the effort limit at the limit (so that it outweighs whatever else the controller asks of the
/// joint; the effort clip keeps the sum within `τ̄`), and beyond the limit (`p > b`) the torque
/// stays at `2τ̄` (`V = 2τ̄ (p − b/2)`).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn position_band(limits: &EnvelopeLimits, i: usize, q: f64, dq: f64) -> (f64, f64, f64) {
    let (band, velocity) = (limits.band[i], limits.velocity[i]);
    if band.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return (0.0, 0.0, velocity);
    }
    let to_upper = limits.upper[i] - q;
    let to_lower = q - limits.lower[i];
    // (distance to the nearer limit, the direction away from it)
    let (distance, away) = if to_upper < to_lower { (to_upper, -1.0) } else { (to_lower, 1.0) };
    if distance.partial_cmp(&band) != Some(std::cmp::Ordering::Less) {
        return (0.0, 0.0, velocity);
    }
    let depth = band - distance;
    let torque_max = BAND_TORQUE_RATIO * limits.band_torque[i];
    let (potential, magnitude) = if depth <= band {
        (0.5 * torque_max / band * depth * depth, torque_max / band * depth)
    } else {
        (torque_max * (depth - 0.5 * band), torque_max)
    };
    let toward = dq * away < 0.0;
    let allowed = if toward { velocity * (distance.max(0.0) / band).sqrt() } else { velocity };
    (potential, away * magnitude, allowed)
}

/// The barrier's shape (spec §8.2): 0 below `ρ`, `((u − ρ)/(1 − ρ))²` up to 1 at `u = 1`, and 1
/// beyond, for the speed `u` in units of its limit.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn barrier(speed: f64, limit: f64, onset: f64) -> f64 {
    // `speed / limit` with its edge cases: no speed is never above a limit (even 0), any speed is
    // above a limit of 0, none is above ∞.
    let ratio = if speed == 0.0 { 0.0 } else { speed / limit };
    let rise = ((ratio - onset) / (1.0 - onset)).clamp(0.0, 1.0);
    rise * rise
}

/// `rise · force / limit`: the TCP barrier's damping (0 where it does not rise).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn barrier_damping(force: f64, limit: f64, rise: f64) -> f64 {
    if rise > 0.0 {
        rise * force / limit
    } else {
        0.0
    }
}

/// `(M⁻¹)_ii`, from the Cholesky factor `L` of `M`: `M⁻¹ = L⁻ᵀL⁻¹`, so `(M⁻¹)_ii` is the squared
/// norm of column `i` of `L⁻¹`, which is zero above row `i`: each column is a forward solve from
/// row `i` only (56 products and 7 divisions in all, against 196 for a solve of `L X = I`).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn inverse_mass_diagonal(mass_factor: &crate::model::MatN) -> VecN {
    let pivot_inverse = VecN::from_fn(|j, _| 1.0 / mass_factor[(j, j)]);
    let mut out = VecN::zeros();
    for i in 0..DOF {
        // x = L⁻¹ e_i, rows i.. (x_i = 1/L_ii; x_j = −Σ_{k=i}^{j−1} L_jk x_k / L_jj).
        let mut column = [0.0f64; DOF];
        column[i] = pivot_inverse[i];
        let mut norm = column[i] * column[i];
        for j in i + 1..DOF {
            let mut sum = 0.0;
            for k in i..j {
                sum += mass_factor[(j, k)] * column[k];
            }
            column[j] = -sum * pivot_inverse[j];
            norm += column[j] * column[j];
        }
        out[i] = norm;
    }
    out
}

/// `tr(J_v M⁻¹ J_vᵀ)` and `tr(J_ω M⁻¹ J_ωᵀ)` from `J` and `M⁻¹Jᵀ`.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn task_mobility_traces(jacobian: &Mat6N, minv_jt: &nalgebra::SMatrix<f64, DOF, 6>) -> (f64, f64) {
    let entry = |r: usize| jacobian.row(r).transpose().dot(&minv_jt.column(r));
    (entry(0) + entry(1) + entry(2), entry(3) + entry(4) + entry(5))
}

/// The envelope's torque at `(q, dq)` (spec §8.2–8.4), with `σ` of this step, the TCP twist
/// `J dq`, the factor of `M` and `M⁻¹Jᵀ` of the null space, and the period `dt` the torque will
/// be held for (the sample's budget).
#[allow(clippy::too_many_arguments)] // the step's quantities the envelope reads
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn envelope_torque(
    limits: &EnvelopeLimits,
    data: &Data,
    mass_factor: &crate::model::MatN,
    minv_jt: &nalgebra::SMatrix<f64, DOF, 6>,
    q: &VecN,
    dq: &VecN,
    tcp_twist: &Vec6,
    sigma: f64,
    dt: f64,
) -> EnvelopeTorque {
    let mut out = EnvelopeTorque::zero();
    if !limits.active {
        return out;
    }
    let onset = limits.onset;
    let empty = sigma == 0.0 && limits.empty_fraction > 0.0;
    let mut joint_damping = VecN::zeros();
    for i in 0..DOF {
        let (potential, spring, allowed) = position_band(limits, i, q[i], dq[i]);
        out.band_potential += potential;
        out.spring[i] = spring;
        out.flags.position_band |= spring != 0.0;
        let rise = barrier(dq[i].abs(), allowed, onset);
        out.flags.joint_velocity |= rise > 0.0;
        let floor = if empty { limits.empty_fraction } else { 0.0 };
        let factor = rise.max(floor);
        // (`damping_max` may be ∞, and ∞ · 0 is NaN.)
        joint_damping[i] = if factor > 0.0 { limits.damping_max[i] * factor } else { 0.0 };
    }
    out.flags.tank_empty = empty;
    let linear: Vector3<f64> = tcp_twist.fixed_rows::<3>(0).into_owned();
    let angular: Vector3<f64> = tcp_twist.fixed_rows::<3>(3).into_owned();
    let linear_rise = barrier(linear.norm(), limits.tcp_speed.0, onset);
    let angular_rise = barrier(angular.norm(), limits.tcp_speed.1, onset);
    out.flags.tcp_speed = linear_rise > 0.0 || angular_rise > 0.0;
    out.total = out.spring;
    if !(out.flags.joint_velocity || out.flags.tcp_speed || empty) {
        return out;
    }
    // The sample's budget (spec §8.4): each part at most κ/dt of its own mobility, the sum
    // dt·tr(M⁻¹B) at most κ.
    let per_time = SAMPLED_DAMPING_BUDGET / dt;
    let mobility = inverse_mass_diagonal(mass_factor);
    let (linear_mobility, angular_mobility) = task_mobility_traces(&data.jacobian, minv_jt);
    let cap = |damping: f64, mobility: f64| if mobility > 0.0 { damping.min(per_time / mobility) } else { damping };
    // (A rise of 0 gives 0 also for a limit of ∞: `barrier_damping`.)
    let mut linear_damping = cap(barrier_damping(TCP_BARRIER_FORCE, limits.tcp_speed.0, linear_rise), linear_mobility);
    let mut angular_damping =
        cap(barrier_damping(TCP_BARRIER_MOMENT, limits.tcp_speed.1, angular_rise), angular_mobility);
    let mut trace = linear_damping * linear_mobility + angular_damping * angular_mobility;
    for i in 0..DOF {
        joint_damping[i] = cap(joint_damping[i], mobility[i]);
        trace += joint_damping[i] * mobility[i];
    }
    if trace > per_time {
        let scale = per_time / trace;
        joint_damping *= scale;
        linear_damping *= scale;
        angular_damping *= scale;
    }
    if !(trace.is_finite() && linear_damping.is_finite() && angular_damping.is_finite()) {
        // Only a non-finite mass factor gets here (the step refuses it as a numerical error).
        return out;
    }
    let jacobian = &data.jacobian;
    let cartesian = Vec6::new(
        linear.x * linear_damping,
        linear.y * linear_damping,
        linear.z * linear_damping,
        angular.x * angular_damping,
        angular.y * angular_damping,
        angular.z * angular_damping,
    );
    out.damping = -(joint_damping.component_mul(dq) + jacobian.transpose() * cartesian);
    out.total = out.damping + out.spring;
    out
}

/// `V_band(q)`, the position bands' potential at `q` (spec §8.3; 0 with the envelope off).
pub fn band_potential(limits: &EnvelopeLimits, q: &VecN) -> f64 {
    if !limits.active {
        return 0.0;
    }
    (0..DOF).map(|i| position_band(limits, i, q[i], 0.0).0).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `inverse_mass_diagonal` against the diagonal of the inverse formed by nalgebra, on an SPD
    /// matrix with all entries non-zero.
    #[test]
    fn inverse_mass_diagonal_is_the_inverse_s_diagonal() {
        let a = crate::model::MatN::from_fn(|r, c| ((r * 7 + c) as f64 * 0.37).sin());
        let mass = a * a.transpose() + crate::model::MatN::identity() * 0.5;
        let factor = nalgebra::Cholesky::new(mass).unwrap();
        let inverse = mass.try_inverse().unwrap();
        let diagonal = inverse_mass_diagonal(factor.l_dirty());
        for i in 0..DOF {
            assert!((diagonal[i] - inverse[(i, i)]).abs() <= 1e-12 * inverse[(i, i)], "{i}");
        }
    }
}
