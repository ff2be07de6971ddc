//! Inverse dynamics by the recursive Newton–Euler algorithm (RNEA), and the gravity torque.
//!
//! Source: J. Y. S. Luh, M. W. Walker and R. P. C. Paul, "On-Line Computational Scheme for
//! Mechanical Manipulators", *J. Dyn. Sys., Meas., Control* 102(2), 1980; R. Featherstone,
//! *Rigid Body Dynamics Algorithms*, Springer 2008, §5.3. Written here with 3-vectors in world
//! axes, per body about its centre of mass: an outward pass for the velocities and
//! accelerations, an inward pass for the forces. Gravity enters as an upward acceleration
//! `−gravity` of the base (Luh et al.'s trick), so `τ = M q̈ + C q̇ + g`.
//!
//! The RNEA shares only the positions of [`forward_kinematics`] with the other algorithms; its
//! velocities and accelerations are its own, so it is an independent check of the CRBA and of
//! the Coriolis matrix: `rnea(q, dq, 0) = C dq + g` and `rnea(q, 0, e_k) − g = M e_k`.

use nalgebra::Vector3;

use crate::model::{Data, Model, VecN, DOF};

use super::kinematics::forward_kinematics;

/// Fills `data.gravity_torque` from the current positions (after [`forward_kinematics`]).
pub(crate) fn fill_gravity(model: &Model, data: &mut Data) {
    // Suffix sums of the mass m̄_i and first moment Σ_{b≥i} m_b c_b of the bodies joint i moves
    // (the same sums, in the same order, as the CRBA's composites).
    let mut mass = 0.0;
    let mut first = Vector3::<f64>::zeros();
    for i in (0..DOF).rev() {
        let body = &model.bodies[i];
        mass += body.mass;
        first += data.coms[i] * body.mass;
        data.gravity_torque[i] = gravity_torque(model, data, i, mass, &first);
    }
}

/// Fills `data.gravity_torque` from the CRBA's composite masses and first moments (after
/// [`super::crba::composite_inertias`]), which are the suffix sums [`fill_gravity`] forms:
/// bit-identical to it, without summing again.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn fill_gravity_from_composites(model: &Model, data: &mut Data) {
    for i in 0..DOF {
        let (mass, first) = (data.scratch.composite_mass[i], data.scratch.composite_first_moment[i]);
        data.gravity_torque[i] = gravity_torque(model, data, i, mass, &first);
    }
}

/// `g_i = −a_i · ((Σ_{b≥i} m_b c_b − m̄_i o_i) × gravity)`: the weight m̄_i·gravity of the bodies
/// joint `i` moves acts at their joint centre of mass.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
fn gravity_torque(model: &Model, data: &Data, i: usize, mass: f64, first: &Vector3<f64>) -> f64 {
    let lever = first - data.origins[i] * mass;
    -data.axes[i].dot(&lever.cross(&model.gravity))
}

/// `g(q) = −Σ_b Jvc_bᵀ m_b gravity`, the torque that holds the arm still (`M q̈ + C q̇ + g = τ`):
/// `g_i = −a_i · (Σ_{b≥i} m_b (c_b − o_i) × gravity)`, the static case of the Newton–Euler
/// inward pass (Luh, Walker & Paul 1980).
///
/// Runs [`forward_kinematics`] (so fills what it fills) and fills `data.gravity_torque`.
/// Allocation-free.
pub fn generalized_gravity<'a>(model: &Model, data: &'a mut Data, q: &VecN) -> &'a VecN {
    forward_kinematics(model, data, q);
    fill_gravity(model, data);
    &data.gravity_torque
}

/// `U = −Σ_b m_b gravityᵀ c_b` from the current centres of mass (after [`forward_kinematics`]).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn gravitational_potential(model: &Model, data: &Data) -> f64 {
    let mut first = Vector3::<f64>::zeros();
    for (body, com) in model.bodies.iter().zip(data.coms.iter()) {
        first += com * body.mass;
    }
    -model.gravity.dot(&first)
}

/// `U(q) = −Σ_b m_b gravityᵀ c_b(q)`, the gravitational potential energy of the chain (J), zero
/// when every centre of mass is at the world origin's height; its gradient is
/// [`generalized_gravity`]: `∂U/∂q = g(q)`. The same quantity and constant as Pinocchio's
/// `computePotentialEnergy(model, data, q)` and MuJoCo's `energy[0]` (`mj_energyPos`, no springs).
///
/// Runs [`forward_kinematics`] (so fills what it fills) and returns `U`. Allocation-free.
pub fn potential_energy(model: &Model, data: &mut Data, q: &VecN) -> f64 {
    forward_kinematics(model, data, q);
    gravitational_potential(model, data)
}

/// `τ = M(q) ddq + C(q, dq) dq + g(q)` by the recursive Newton–Euler algorithm (Luh, Walker &
/// Paul 1980; Featherstone 2008, §5.3).
///
/// Outward, with `ω_{-1} = α_{-1} = 0`, base acceleration `−gravity` and `o_{-1} = 0`:
/// `ω_i = ω_{i-1} + a_i q̇_i`, `α_i = α_{i-1} + a_i q̈_i + ω_{i-1} × a_i q̇_i`,
/// `ä_{o_i} = ä_{o_{i-1}} + α_{i-1} × d + ω_{i-1} × (ω_{i-1} × d)` with `d = o_i − o_{i-1}`,
/// and for the centre of mass `ä_{c_i} = ä_{o_i} + α_i × r + ω_i × (ω_i × r)`, `r = c_i − o_i`.
/// Inward: `f_i = m_i ä_{c_i} + f_{i+1}`,
/// `n_i = I_i α_i + ω_i × I_i ω_i + r × m_i ä_{c_i} + n_{i+1} + (o_{i+1} − o_i) × f_{i+1}`
/// (moments about `o_i`), `τ_i = a_i · n_i`.
///
/// Runs [`forward_kinematics`] (so fills what it fills) and fills `data.tau`; the velocities
/// and accelerations stay in the scratch space (`data.angular_velocities` etc. are not
/// touched). Allocation-free.
pub fn rnea<'a>(model: &Model, data: &'a mut Data, q: &VecN, dq: &VecN, ddq: &VecN) -> &'a VecN {
    forward_kinematics(model, data, q);
    let s = &mut data.scratch;
    let mut omega_prev = Vector3::<f64>::zeros();
    let mut alpha_prev = Vector3::<f64>::zeros();
    let mut acc_prev = -model.gravity;
    let mut o_prev = Vector3::<f64>::zeros();
    for i in 0..DOF {
        let a = data.axes[i];
        let o = data.origins[i];
        let d = o - o_prev;
        let acc_o = acc_prev + alpha_prev.cross(&d) + omega_prev.cross(&omega_prev.cross(&d));
        let omega = omega_prev + a * dq[i];
        let alpha = alpha_prev + a * ddq[i] + omega_prev.cross(&a) * dq[i];
        let r = data.coms[i] - o;
        let acc_c = acc_o + alpha.cross(&r) + omega.cross(&omega.cross(&r));
        let inertia = &data.inertias[i];
        let force = acc_c * model.bodies[i].mass;
        s.rnea_force[i] = force;
        s.rnea_moment[i] = inertia * alpha + omega.cross(&(inertia * omega)) + r.cross(&force);
        omega_prev = omega;
        alpha_prev = alpha;
        acc_prev = acc_o;
        o_prev = o;
    }
    let mut f_next = Vector3::<f64>::zeros();
    let mut n_next = Vector3::<f64>::zeros();
    let mut o_next = Vector3::<f64>::zeros();
    for i in (0..DOF).rev() {
        let o = data.origins[i];
        let n = s.rnea_moment[i] + n_next + (o_next - o).cross(&f_next);
        let f = s.rnea_force[i] + f_next;
        data.tau[i] = data.axes[i].dot(&n);
        f_next = f;
        n_next = n;
        o_next = o;
    }
    &data.tau
}
