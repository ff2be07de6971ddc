//! Forward kinematics, the velocity pass, and the TCP Jacobian `J` and its derivative `dJ`
//! (spec §1).
//!
//! All quantities are in the world (base) frame. Joint `i`'s frame pose is
//! `T_i = T_{i-1} · placement_i · Rot(axis_i, q_i)`; its world axis is `a_i`, its origin `o_i`.
//! Joint `i` moves every body `b ≥ i` about the line through `o_i` along `a_i`, so a point `x`
//! of body `b ≥ i` gets the velocity `a_i × (x − o_i) q̇_i` from it. This is the classical
//! geometric Jacobian of a serial chain (e.g. Siciliano et al., *Robotics: Modelling, Planning
//! and Control*, 2009, §3.1); its time derivative follows by differentiating each column
//! (`ȧ_i = ω_i × a_i`, `d(p − o_i)/dt = v_p − v_{o_i}`).

use nalgebra::{Isometry3, Matrix3, Quaternion, Unit, UnitQuaternion, Vector3};

use crate::model::{Data, Mat6N, Model, Vec6, VecN, DOF};

/// Placements, axes, origins, centres of mass, world inertias and the TCP pose at `q`.
///
/// Fills `data.joint_placements`, `data.axes`, `data.origins`, `data.coms`, `data.inertias`
/// (`R_i I_i R_iᵀ`, about the centre of mass), `data.tcp_position` and `data.tcp_rotation`
/// (and the spatial axes `o_i × a_i` in the scratch space, used by
/// the other algorithms). Allocation-free.
pub fn forward_kinematics(model: &Model, data: &mut Data, q: &VecN) {
    forward_kinematics_into::<true, false>(model, data, q);
}

/// [`forward_kinematics`], filling `data.joint_placements` only with `PLACEMENTS` (the
/// controller's step reads none of them; every other output is the same). `Z_AXES` says every
/// joint of `model` turns about its frame's z axis ([`Model::all_joints_about_z`], which the
/// caller has checked): the loop is then compiled without the per-joint test and the
/// general-axis path. The same values either way (the same branch is taken).
#[inline(always)]
pub(crate) fn forward_kinematics_into<const PLACEMENTS: bool, const Z_AXES: bool>(
    model: &Model,
    data: &mut Data,
    q: &VecN,
) {
    let mut parent = Isometry3::<f64>::identity();
    for i in 0..DOF {
        let joint = &model.joints[i];
        let body = &model.bodies[i];
        let fixed = parent * joint.placement;
        let along_z = Z_AXES || joint.turns_about_z();
        let pose =
            Isometry3::from_parts(fixed.translation, joint_rotation(&fixed.rotation, &joint.axis, along_z, q[i]));
        let r = pose.rotation.to_rotation_matrix().into_inner();
        let origin = pose.translation.vector;
        // R e_z is R's last column exactly (the product's other terms are zeros).
        let axis = if along_z { r.column(2).into_owned() } else { r * joint.axis.into_inner() };
        if PLACEMENTS {
            data.joint_placements[i] = pose;
        }
        data.axes[i] = axis;
        data.origins[i] = origin;
        data.coms[i] = origin + r * body.com;
        data.inertias[i] = rotated_inertia(&r, &body.rotational);
        data.scratch.spatial_axes[i] = origin.cross(&axis);
        parent = pose;
    }
    let tcp = parent * model.tcp_placement;
    data.tcp_position = tcp.translation.vector;
    data.tcp_rotation = tcp.rotation.to_rotation_matrix().into_inner();
}

/// `fixed · Rot(axis, q)`. A joint about its frame's z axis (the usual URDF case: every Panda
/// joint) skips the zero terms of the quaternion product with `(cos q/2, 0, 0, sin q/2)`, which
/// leaves each component's value unchanged.
#[inline(always)]
fn joint_rotation(
    fixed: &UnitQuaternion<f64>,
    axis: &Unit<Vector3<f64>>,
    along_z: bool,
    q: f64,
) -> UnitQuaternion<f64> {
    if !along_z {
        return fixed * UnitQuaternion::from_axis_angle(axis, q);
    }
    let (sin, cos) = (q * 0.5).sin_cos();
    let f = fixed.quaternion();
    UnitQuaternion::new_unchecked(Quaternion::new(
        f.w * cos - f.k * sin,
        f.i * cos + f.j * sin,
        f.j * cos - f.i * sin,
        f.w * sin + f.k * cos,
    ))
}

/// `R I Rᵀ` for a symmetric `I`: `T = R I`, then the upper triangle of `T Rᵀ`, mirrored (the
/// lower triangle is the same value by symmetry, so it is not computed twice).
#[inline(always)]
fn rotated_inertia(r: &Matrix3<f64>, inertia: &Matrix3<f64>) -> Matrix3<f64> {
    let t = r * inertia;
    let mut out = Matrix3::zeros();
    for c in 0..3 {
        for row in 0..=c {
            let value = t[(row, 0)] * r[(c, 0)] + t[(row, 1)] * r[(c, 1)] + t[(row, 2)] * r[(c, 2)];
            out[(row, c)] = value;
            out[(c, row)] = value;
        }
    }
    out
}

/// The velocity pass at `dq`; [`forward_kinematics`] must have run at the same `q`.
///
/// Fills `data.angular_velocities` (`ω_i = Σ_{j≤i} a_j q̇_j`) and `data.origin_velocities`
/// (`v_{o_i} = v_{o_{i-1}} + ω_{i-1} × (o_i − o_{i-1})`, `o_{-1} = 0`, `v_{o_{-1}} = 0`: the
/// base is fixed), and in the scratch space the centre-of-mass velocities
/// `v_{c_i} = v_{o_i} + ω_i × (c_i − o_i)`, the TCP velocity, the axis derivatives
/// `ȧ_i = ω_i × a_i` and the derivatives of the spatial axes `d/dt (o_i × a_i)`.
/// Allocation-free.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn velocity_kinematics(_model: &Model, data: &mut Data, dq: &VecN) {
    let mut omega_prev = Vector3::<f64>::zeros();
    let mut v_prev = Vector3::<f64>::zeros();
    let mut o_prev = Vector3::<f64>::zeros();
    for i in 0..DOF {
        let axis = data.axes[i];
        let origin = data.origins[i];
        let v_origin = v_prev + omega_prev.cross(&(origin - o_prev));
        // ω_{i-1} × a_i = ω_i × a_i since a_i × a_i = 0.
        let axis_dot = omega_prev.cross(&axis);
        let omega = omega_prev + axis * dq[i];
        data.angular_velocities[i] = omega;
        data.origin_velocities[i] = v_origin;
        data.scratch.com_velocities[i] = v_origin + omega.cross(&(data.coms[i] - origin));
        data.scratch.axis_dots[i] = axis_dot;
        data.scratch.spatial_axis_dots[i] = v_origin.cross(&axis) + origin.cross(&axis_dot);
        omega_prev = omega;
        v_prev = v_origin;
        o_prev = origin;
    }
    data.scratch.tcp_velocity = v_prev + omega_prev.cross(&(data.tcp_position - o_prev));
}

/// Fills `data.jacobian` from the current kinematics (after [`forward_kinematics`]).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn fill_jacobian(data: &mut Data) {
    let p = data.tcp_position;
    for i in 0..DOF {
        let a = data.axes[i];
        let v = a.cross(&(p - data.origins[i]));
        let mut col = data.jacobian.column_mut(i);
        col[0] = v.x;
        col[1] = v.y;
        col[2] = v.z;
        col[3] = a.x;
        col[4] = a.y;
        col[5] = a.z;
    }
}

/// Fills `data.jacobian_dot` from the current kinematics (after [`forward_kinematics`] and
/// [`velocity_kinematics`]).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn fill_jacobian_dot(data: &mut Data) {
    let p = data.tcp_position;
    let vp = data.scratch.tcp_velocity;
    for i in 0..DOF {
        let a = data.axes[i];
        let da = data.scratch.axis_dots[i];
        let v = da.cross(&(p - data.origins[i])) + a.cross(&(vp - data.origin_velocities[i]));
        let mut col = data.jacobian_dot.column_mut(i);
        col[0] = v.x;
        col[1] = v.y;
        col[2] = v.z;
        col[3] = da.x;
        col[4] = da.y;
        col[5] = da.z;
    }
}

/// `dJ x` without forming `dJ` (the step needs only `dJ Zᵀ`), after [`forward_kinematics`]
/// and [`velocity_kinematics`]. Summing the columns of [`fill_jacobian_dot`] with weights
/// `x_i` and collecting terms (`ṡ_i = v_{o_i} × a_i + o_i × ȧ_i`, from the velocity pass):
/// `dJ x = [α × p + β × v_p + Σ x_i ṡ_i; α]` with `α = Σ x_i ȧ_i`, `β = Σ x_i a_i`; two cross
/// products in all instead of two per joint. Equal to `data.jacobian_dot * x` up to rounding.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn jacobian_dot_times(data: &Data, x: &VecN) -> Vec6 {
    let s = &data.scratch;
    let (mut alpha, mut beta, mut spatial) =
        (Vector3::<f64>::zeros(), Vector3::<f64>::zeros(), Vector3::<f64>::zeros());
    for i in 0..DOF {
        alpha += s.axis_dots[i] * x[i];
        beta += data.axes[i] * x[i];
        spatial += s.spatial_axis_dots[i] * x[i];
    }
    let linear = alpha.cross(&data.tcp_position) + beta.cross(&s.tcp_velocity) + spatial;
    Vec6::new(linear.x, linear.y, linear.z, alpha.x, alpha.y, alpha.z)
}

/// `J(q)` at the TCP: `[v; ω] = J q̇`, `v` the linear velocity of the TCP point and `ω` the
/// angular velocity, both in world axes (spec §1). Column `i` is `[a_i × (p − o_i); a_i]`
/// (the geometric Jacobian, Siciliano et al. 2009, §3.1.3).
///
/// Runs [`forward_kinematics`] (so fills what it fills) and fills `data.jacobian`.
/// Allocation-free.
pub fn tcp_jacobian<'a>(model: &Model, data: &'a mut Data, q: &VecN) -> &'a Mat6N {
    forward_kinematics(model, data, q);
    fill_jacobian(data);
    &data.jacobian
}

/// `dJ(q, dq) = d/dt J` along `dq`. Column `i` is
/// `[ȧ_i × (p − o_i) + a_i × (v_p − v_{o_i}); ȧ_i]` with `ȧ_i = ω_i × a_i` (the column of
/// [`tcp_jacobian`] differentiated in time).
///
/// Runs [`forward_kinematics`] and [`velocity_kinematics`] (so fills what they fill) and fills
/// `data.jacobian_dot`. Allocation-free.
pub fn tcp_jacobian_dot<'a>(model: &Model, data: &'a mut Data, q: &VecN, dq: &VecN) -> &'a Mat6N {
    forward_kinematics(model, data, q);
    velocity_kinematics(model, data, dq);
    fill_jacobian_dot(data);
    &data.jacobian_dot
}
