//! Torque limits (spec §4.9): first the rate limit around the previous torque, then the
//! effort limits of the URDF. In this order both hold after the step (the effort box is
//! convex and contains `τ_prev`, which satisfied it).

use crate::model::VecN;

/// Which limit changed the torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Clipped {
    /// The change per step was clipped to `±τ_rate_max · dt`.
    pub rate: bool,
    /// The torque was clipped to the effort limits.
    pub effort: bool,
}

/// Clips `torque` in place: each component to `previous ± max_step`, then to `±effort`.
pub fn clip_torque(torque: &mut VecN, previous: &VecN, max_step: f64, effort: &VecN) -> Clipped {
    let mut clipped = Clipped::default();
    for i in 0..torque.len() {
        // max/min rather than clamp: never panics, whatever the inputs.
        let limited = torque[i].max(previous[i] - max_step).min(previous[i] + max_step);
        clipped.rate |= limited != torque[i];
        let bounded = limited.max(-effort[i]).min(effort[i]);
        clipped.effort |= bounded != limited;
        torque[i] = bounded;
    }
    clipped
}
