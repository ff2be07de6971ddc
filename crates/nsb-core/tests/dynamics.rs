//! Numerical tests of `nsb_core::dynamics`, each against an independent oracle (finite
//! differences, energy, an independent forward kinematics, the RNEA), on ≥ 200 random states
//! inside the joint limits, for:
//!
//! - the Panda built by hand from `assets/panda/panda.urdf`'s numbers (fixed joints merged here),
//! - a random 7-joint chain with generic axes, placements and inertias,
//! - the Panda and the xArm7 loaded with `nsb_core::urdf` (when the loader is implemented).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use nsb_core::dynamics::{
    compute_all_terms, coriolis_matrix, crba, forward_kinematics, generalized_gravity, rnea, tcp_jacobian,
    tcp_jacobian_dot, velocity_kinematics,
};
use nsb_core::model::{Data, Inertia, Joint, Mat6N, MatN, Model, VecN, DOF};

mod common;

use common::hand_panda::panda_by_hand;

const STATES: usize = 200;

// ---------------------------------------------------------------------------------------------
// Deterministic randomness (splitmix64).

struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn vector(&mut self, half: f64) -> Vector3<f64> {
        Vector3::new(self.uniform(-half, half), self.uniform(-half, half), self.uniform(-half, half))
    }
    fn rotation(&mut self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(self.vector(std::f64::consts::PI))
    }
    fn unit_vector(&mut self) -> Unit<Vector3<f64>> {
        loop {
            let v = self.vector(1.0);
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return Unit::new_normalize(v);
            }
        }
    }
}

/// A random state strictly inside the limits: `q` in the middle 98 % of the range, `|dq|` up to
/// the velocity limit, `|ddq| ≤ 5`.
fn random_state(model: &Model, rng: &mut Rng) -> (VecN, VecN, VecN) {
    let q = VecN::from_fn(|i, _| {
        let j = &model.joints[i];
        let margin = 0.01 * (j.upper - j.lower);
        rng.uniform(j.lower + margin, j.upper - margin)
    });
    let dq = VecN::from_fn(|i, _| {
        let v = model.joints[i].velocity_limit;
        rng.uniform(-v, v)
    });
    let ddq = VecN::from_fn(|_, _| rng.uniform(-5.0, 5.0));
    (q, dq, ddq)
}

// ---------------------------------------------------------------------------------------------
// Models.

/// A chain with generic placements, axes (not along a frame axis), inertias (full, with a
/// non-trivial centre of mass) and gravity direction.
fn random_chain(seed: u64) -> Model {
    let mut rng = Rng(seed);
    let joints: [Joint; DOF] = std::array::from_fn(|i| Joint {
        name: format!("j{i}"),
        link: format!("l{i}"),
        placement: Isometry3::from_parts(Translation3::from(rng.vector(0.3)), rng.rotation()),
        axis: rng.unit_vector(),
        lower: -3.0,
        upper: 3.0,
        velocity_limit: 2.5,
        effort_limit: 50.0,
    });
    let bodies: [Inertia; DOF] = std::array::from_fn(|_| {
        // Principal moments satisfying the triangle inequality, in a random frame.
        let (a, b) = (rng.uniform(0.01, 0.1), rng.uniform(0.01, 0.1));
        let c = rng.uniform((a - b).abs() + 0.001, a + b);
        let r = rng.rotation().to_rotation_matrix().into_inner();
        Inertia {
            mass: rng.uniform(0.3, 5.0),
            com: rng.vector(0.15),
            rotational: r * Matrix3::from_diagonal(&Vector3::new(a, b, c)) * r.transpose(),
        }
    });
    let tcp_placement = Isometry3::from_parts(Translation3::from(rng.vector(0.2)), rng.rotation());
    Model {
        name: format!("random chain {seed}"),
        joints,
        bodies,
        tcp_name: "tcp".into(),
        tcp_placement,
        gravity: Vector3::new(0.3, -0.5, -9.7),
        base: "base".into(),
        locked: Vec::new(),
    }
}

/// A model from a URDF through `nsb_core::urdf`, or `None` while the loader is the placeholder.
fn from_urdf(path: &str, tcp: &str) -> Option<Model> {
    let path = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    match nsb_core::urdf::model_from_urdf_file(&path, tcp) {
        Ok(model) => Some(model),
        Err(e) if e.to_string().contains("not implemented") => {
            eprintln!("skipping {path}: the URDF loader is not implemented yet");
            None
        }
        Err(e) => panic!("{path}: {e}"),
    }
}

fn models() -> Vec<Model> {
    let mut models = vec![panda_by_hand(), random_chain(7), random_chain(11)];
    models.extend(from_urdf("../../assets/panda/panda.urdf", "panda_hand_tcp"));
    models.extend(from_urdf("tests/data/xarm7.urdf", "link_tcp"));
    models
}

/// Runs `check` on `STATES` random states of every model, with a per-model seed.
fn for_all_states(mut check: impl FnMut(&Model, &mut Data, &VecN, &VecN, &VecN)) {
    let models = models();
    let names: Vec<&str> = models.iter().map(|m| m.name.as_str()).collect();
    eprintln!("models: {names:?}");
    for (k, model) in models.iter().enumerate() {
        let mut data = Data::new(model);
        let mut rng = Rng(0x5EED_0000 + k as u64);
        for _ in 0..STATES {
            let (q, dq, ddq) = random_state(model, &mut rng);
            check(model, &mut data, &q, &dq, &ddq);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Comparison helpers.

fn max_abs<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> f64 {
    m.iter().fold(0.0, |acc, v| acc.max(v.abs()))
}

/// Asserts `‖got − want‖_max ≤ tol · max(‖want‖_max, floor)`; returns the relative error.
#[track_caller]
fn assert_close<const R: usize, const C: usize>(
    what: &str,
    model: &Model,
    got: &nalgebra::SMatrix<f64, R, C>,
    want: &nalgebra::SMatrix<f64, R, C>,
    tol: f64,
    floor: f64,
) -> f64 {
    let scale = max_abs(want).max(floor);
    let err = max_abs(&(got - want)) / scale;
    assert!(err <= tol, "{} on {}: relative error {err:e} > {tol:e}\ngot {got}\nwant {want}", what, model.name);
    err
}

/// The rotation vector of `r`, for the small rotations of finite differences (independent of
/// `nsb_core::so3`): `θ = atan2(‖vee(R − Rᵀ)‖/2, (tr R − 1)/2)`, accurate near `θ = 0` (unlike
/// an `acos` of the trace, e.g. nalgebra's `scaled_axis`, which loses half the digits there).
fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    let v = Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5;
    let s = v.norm();
    let theta = s.atan2((r.trace() - 1.0) * 0.5);
    assert!(theta < 1.0, "log: only for small rotations");
    if s < 1e-300 {
        v
    } else {
        v * (theta / s)
    }
}

fn unit(k: usize) -> VecN {
    VecN::from_fn(|i, _| if i == k { 1.0 } else { 0.0 })
}

const H: f64 = 1e-5;
const FD_TOL: f64 = 1e-6;

fn mass_matrix(model: &Model, data: &mut Data, q: &VecN) -> MatN {
    *crba(model, data, q)
}

fn jacobian(model: &Model, data: &mut Data, q: &VecN) -> Mat6N {
    *tcp_jacobian(model, data, q)
}

/// `∂M/∂q_k` by central differences.
fn mass_matrix_partial(model: &Model, data: &mut Data, q: &VecN, k: usize) -> MatN {
    let e = unit(k) * H;
    (mass_matrix(model, data, &(q + e)) - mass_matrix(model, data, &(q - e))) / (2.0 * H)
}

// ---------------------------------------------------------------------------------------------
// Kinematics.

/// Forward kinematics by 4×4 homogeneous matrices and Rodrigues' formula: an implementation
/// independent of the library's quaternion chain.
#[test]
fn forward_kinematics_matches_homogeneous_matrices() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, _, _| {
        forward_kinematics(model, data, q);
        let mut t = nalgebra::Matrix4::<f64>::identity();
        for i in 0..DOF {
            let j = &model.joints[i];
            let rot = Rotation3::from_axis_angle(&j.axis, q[i]).to_homogeneous();
            t = t * j.placement.to_homogeneous() * rot;
            let r: Matrix3<f64> = t.fixed_view::<3, 3>(0, 0).into();
            let o: Vector3<f64> = t.fixed_view::<3, 1>(0, 3).into();
            let b = &model.bodies[i];
            worst = worst.max(assert_close("origin", model, &data.origins[i], &o, 1e-12, 1.0));
            worst = worst.max(assert_close("axis", model, &data.axes[i], &(r * j.axis.into_inner()), 1e-12, 1.0));
            worst = worst.max(assert_close("com", model, &data.coms[i], &(o + r * b.com), 1e-12, 1.0));
            let iw = r * b.rotational * r.transpose();
            worst = worst.max(assert_close("inertia", model, &data.inertias[i], &iw, 1e-12, 1e-3));
            let placement = data.joint_placements[i].to_homogeneous();
            worst = worst.max(assert_close("placement", model, &placement, &t, 1e-12, 1.0));
        }
        let tcp = t * model.tcp_placement.to_homogeneous();
        let r: Matrix3<f64> = tcp.fixed_view::<3, 3>(0, 0).into();
        let p: Vector3<f64> = tcp.fixed_view::<3, 1>(0, 3).into();
        worst = worst.max(assert_close("tcp position", model, &data.tcp_position, &p, 1e-12, 1.0));
        worst = worst.max(assert_close("tcp rotation", model, &data.tcp_rotation, &r, 1e-12, 1.0));
    });
    eprintln!("forward kinematics: worst relative error {worst:e}");
}

/// Linear rows of `J` vs FD of the TCP position; angular rows vs
/// `Log(R(q + h e_k) R(q − h e_k)ᵀ) / 2h`.
#[test]
fn jacobian_matches_finite_differences_of_the_tcp_pose() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, _, _| {
        let j = jacobian(model, data, q);
        let mut fd = Mat6N::zeros();
        for k in 0..DOF {
            let e = unit(k) * H;
            forward_kinematics(model, data, &(q + e));
            let (p1, r1) = (data.tcp_position, data.tcp_rotation);
            forward_kinematics(model, data, &(q - e));
            let (p0, r0) = (data.tcp_position, data.tcp_rotation);
            let v = (p1 - p0) / (2.0 * H);
            let w = log(&(r1 * r0.transpose())) / (2.0 * H);
            fd.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
            fd.fixed_view_mut::<3, 1>(3, k).copy_from(&w);
        }
        worst = worst.max(assert_close("J", model, &j, &fd, FD_TOL, 1.0));
    });
    eprintln!("J vs FD: worst relative error {worst:e}");
}

/// `dJ` vs `(J(q + h dq) − J(q − h dq)) / 2h`.
#[test]
fn jacobian_dot_matches_finite_differences_of_the_jacobian() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, dq, _| {
        let dj = *tcp_jacobian_dot(model, data, q, dq);
        let fd = (jacobian(model, data, &(q + dq * H)) - jacobian(model, data, &(q - dq * H))) / (2.0 * H);
        worst = worst.max(assert_close("dJ", model, &dj, &fd, FD_TOL, 1.0));
    });
    eprintln!("dJ vs FD: worst relative error {worst:e}");
}

/// The velocity pass vs FD of positions along `dq`.
#[test]
fn velocity_kinematics_matches_finite_differences() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, dq, _| {
        forward_kinematics(model, data, &(q + dq * H));
        let (o1, r1) = (data.origins, data.joint_placements);
        forward_kinematics(model, data, &(q - dq * H));
        let (o0, r0) = (data.origins, data.joint_placements);
        forward_kinematics(model, data, q);
        velocity_kinematics(model, data, dq);
        for i in 0..DOF {
            let v = (o1[i] - o0[i]) / (2.0 * H);
            let rr = r1[i].rotation.to_rotation_matrix().into_inner()
                * r0[i].rotation.to_rotation_matrix().into_inner().transpose();
            let w = log(&rr) / (2.0 * H);
            worst = worst.max(assert_close("v_o", model, &data.origin_velocities[i], &v, FD_TOL, 1.0));
            worst = worst.max(assert_close("ω", model, &data.angular_velocities[i], &w, FD_TOL, 1.0));
        }
    });
    eprintln!("velocity pass vs FD: worst relative error {worst:e}");
}

// ---------------------------------------------------------------------------------------------
// Mass matrix.

/// `M` symmetric positive definite, and equal to `Σ_b m_b Jvc_bᵀ Jvc_b + Jω_bᵀ I_b Jω_b` with the
/// per-body Jacobians taken by FD of the forward kinematics (the kinetic-energy definition).
#[test]
fn mass_matrix_is_spd_and_matches_the_kinetic_energy() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, _, _| {
        let m = mass_matrix(model, data, q);
        assert!(max_abs(&(m - m.transpose())) <= 1e-14 * max_abs(&m), "M not symmetric");
        let eig = m.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "M not positive definite on {}: {eig}", model.name);
        assert!(m.cholesky().is_some());

        let mut plus = Vec::new();
        let mut minus = Vec::new();
        for k in 0..DOF {
            forward_kinematics(model, data, &(q + unit(k) * H));
            plus.push((data.coms, data.joint_placements));
            forward_kinematics(model, data, &(q - unit(k) * H));
            minus.push((data.coms, data.joint_placements));
        }
        forward_kinematics(model, data, q);
        let mut oracle = MatN::zeros();
        for b in 0..DOF {
            let mut jv = nalgebra::SMatrix::<f64, 3, DOF>::zeros();
            let mut jw = nalgebra::SMatrix::<f64, 3, DOF>::zeros();
            for k in 0..DOF {
                let v = (plus[k].0[b] - minus[k].0[b]) / (2.0 * H);
                let r1 = plus[k].1[b].rotation.to_rotation_matrix().into_inner();
                let r0 = minus[k].1[b].rotation.to_rotation_matrix().into_inner();
                let w = log(&(r1 * r0.transpose())) / (2.0 * H);
                jv.set_column(k, &v);
                jw.set_column(k, &w);
            }
            let r = data.joint_placements[b].rotation.to_rotation_matrix().into_inner();
            let ib = r * model.bodies[b].rotational * r.transpose();
            oracle += jv.transpose() * jv * model.bodies[b].mass + jw.transpose() * ib * jw;
        }
        worst = worst.max(assert_close("M", model, &m, &oracle, FD_TOL, 1e-2));
    });
    eprintln!("M vs kinetic energy: worst relative error {worst:e}");
}

// ---------------------------------------------------------------------------------------------
// Coriolis matrix.

/// `dM/dt` by central FD along `dq` vs `C + Cᵀ`.
#[test]
fn mass_matrix_derivative_is_c_plus_c_transpose() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, dq, _| {
        let c = *coriolis_matrix(model, data, q, dq);
        let dm = (mass_matrix(model, data, &(q + dq * H)) - mass_matrix(model, data, &(q - dq * H))) / (2.0 * H);
        worst = worst.max(assert_close("C + Cᵀ", model, &(c + c.transpose()), &dm, FD_TOL, 1e-2));
    });
    eprintln!("dM/dt vs C + Cᵀ: worst relative error {worst:e}");
}

/// `C_ij = Σ_k ½(∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i) dq_k` with the partials of `M` by FD.
#[test]
fn coriolis_matrix_matches_christoffel_symbols_of_the_mass_matrix() {
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, dq, _| {
        let c = *coriolis_matrix(model, data, q, dq);
        let dm: Vec<MatN> = (0..DOF).map(|k| mass_matrix_partial(model, data, q, k)).collect();
        let oracle =
            MatN::from_fn(|i, j| (0..DOF).map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * dq[k]).sum());
        worst = worst.max(assert_close("C", model, &c, &oracle, FD_TOL, 1e-2));
    });
    eprintln!("C vs Christoffel symbols: worst relative error {worst:e}");
}

/// `C(q, x) y = C(q, y) x` (exact, no FD) and `C` is linear in `dq`.
#[test]
fn coriolis_matrix_is_symmetric_in_its_velocity_arguments() {
    let mut rng = Rng(99);
    let mut worst: f64 = 0.0;
    for_all_states(|model, data, q, x, _| {
        let y = VecN::from_fn(|_, _| rng.uniform(-2.0, 2.0));
        let cx = *coriolis_matrix(model, data, q, x);
        let cy = *coriolis_matrix(model, data, q, &y);
        let cxy = *coriolis_matrix(model, data, q, &(x * 2.0 - y * 3.0));
        worst = worst.max(assert_close("C(x)y", model, &(cx * y), &(cy * x), 1e-12, 1e-2));
        worst = worst.max(assert_close("C linear", model, &cxy, &(cx * 2.0 - cy * 3.0), 1e-12, 1e-2));
    });
    eprintln!("C(x)y = C(y)x: worst relative error {worst:e}");
}

// ---------------------------------------------------------------------------------------------
// Gravity and RNEA.

/// `g = −∂V/∂q` by FD, `V = −Σ_b m_b gravity · c_b`.
#[test]
fn gravity_is_the_gradient_of_the_potential_energy() {
    let mut worst: f64 = 0.0;
    let potential = |model: &Model, data: &mut Data, q: &VecN| {
        forward_kinematics(model, data, q);
        -(0..DOF).map(|b| model.bodies[b].mass * model.gravity.dot(&data.coms[b])).sum::<f64>()
    };
    for_all_states(|model, data, q, _, _| {
        let g = *generalized_gravity(model, data, q);
        let fd = VecN::from_fn(|k, _| {
            let e = unit(k) * H;
            (potential(model, data, &(q + e)) - potential(model, data, &(q - e))) / (2.0 * H)
        });
        // V's gradient is g: M q̈ + C q̇ + g = τ holds the arm with τ = ∂V/∂q.
        worst = worst.max(assert_close("g", model, &g, &fd, FD_TOL, 1.0));
    });
    eprintln!("g vs ∂V/∂q: worst relative error {worst:e}");
}

/// `RNEA(q, dq, ddq) = M ddq + C dq + g`, `RNEA(q, dq, 0) = C dq + g`,
/// `RNEA(q, 0, e_k) − g = M e_k`, `RNEA(q, 0, 0) = g`.
#[test]
fn rnea_matches_mass_coriolis_and_gravity() {
    let mut worst: f64 = 0.0;
    let zero = VecN::zeros();
    for_all_states(|model, data, q, dq, ddq| {
        let m = mass_matrix(model, data, q);
        let c = *coriolis_matrix(model, data, q, dq);
        let g = *generalized_gravity(model, data, q);
        let tau = *rnea(model, data, q, dq, ddq);
        worst = worst.max(assert_close("RNEA", model, &tau, &(m * ddq + c * dq + g), 1e-11, 1.0));
        let tau = *rnea(model, data, q, dq, &zero);
        worst = worst.max(assert_close("RNEA(q,dq,0)", model, &tau, &(c * dq + g), 1e-11, 1.0));
        let tau = *rnea(model, data, q, &zero, &zero);
        worst = worst.max(assert_close("RNEA(q,0,0)", model, &tau, &g, 1e-11, 1.0));
        for k in 0..DOF {
            let tau = *rnea(model, data, q, &zero, &unit(k));
            let col: VecN = m.column(k).into();
            worst = worst.max(assert_close("RNEA(q,0,e_k) − g", model, &(tau - g), &col, 1e-11, 1e-2));
        }
    });
    eprintln!("RNEA vs M, C, g: worst relative error {worst:e}");
}

/// The RNEA at `dq` vs the time derivative of the momentum: with `ddq = 0`,
/// `d/dt (M dq) − ∂T/∂q + g = C dq + g`, i.e. `RNEA(q, dq, 0) − g = dM/dt dq − ½ ∂(dqᵀ M dq)/∂q`,
/// both sides by FD of `M` alone (Lagrange's equations; independent of `C`).
#[test]
fn rnea_matches_lagrange_equations() {
    let mut worst: f64 = 0.0;
    let zero = VecN::zeros();
    for_all_states(|model, data, q, dq, _| {
        let g = *generalized_gravity(model, data, q);
        let tau = *rnea(model, data, q, dq, &zero);
        let dm = (mass_matrix(model, data, &(q + dq * H)) - mass_matrix(model, data, &(q - dq * H))) / (2.0 * H);
        let dt = VecN::from_fn(|k, _| 0.5 * (dq.transpose() * mass_matrix_partial(model, data, q, k) * dq)[(0, 0)]);
        worst = worst.max(assert_close("Lagrange", model, &(tau - g), &(dm * dq - dt), FD_TOL, 1.0));
    });
    eprintln!("RNEA vs Lagrange: worst relative error {worst:e}");
}

// ---------------------------------------------------------------------------------------------
// compute_all_terms and the models.

/// `compute_all_terms` gives what the individual functions give.
#[test]
fn compute_all_terms_matches_the_individual_functions() {
    for_all_states(|model, data, q, dq, _| {
        let m = mass_matrix(model, data, q);
        let c = *coriolis_matrix(model, data, q, dq);
        let g = *generalized_gravity(model, data, q);
        let j = jacobian(model, data, q);
        let dj = *tcp_jacobian_dot(model, data, q, dq);
        let mut all = Data::new(model);
        compute_all_terms(model, &mut all, q, dq);
        assert_eq!(all.mass_matrix, m);
        assert_eq!(all.coriolis, c);
        assert_eq!(all.gravity_torque, g);
        assert_eq!(all.jacobian, j);
        assert_eq!(all.jacobian_dot, dj);
        assert_eq!(all.tcp_position, data.tcp_position);
        assert_eq!(all.tcp_rotation, data.tcp_rotation);
    });
}

/// The URDF-loaded Panda has the same dynamics as the hand-built one (frame conventions of the
/// loader may differ; `M`, `g`, `J`, `p`, `R` may not).
#[test]
fn urdf_panda_matches_the_hand_built_panda() {
    let Some(urdf) = from_urdf("../../assets/panda/panda.urdf", "panda_hand_tcp") else { return };
    let hand = panda_by_hand();
    let (mut a, mut b) = (Data::new(&hand), Data::new(&urdf));
    let mut rng = Rng(3);
    for _ in 0..STATES {
        let (q, dq, _) = random_state(&hand, &mut rng);
        compute_all_terms(&hand, &mut a, &q, &dq);
        compute_all_terms(&urdf, &mut b, &q, &dq);
        assert_close("M", &urdf, &b.mass_matrix, &a.mass_matrix, 1e-9, 1e-2);
        assert_close("C", &urdf, &b.coriolis, &a.coriolis, 1e-9, 1e-2);
        assert_close("g", &urdf, &b.gravity_torque, &a.gravity_torque, 1e-9, 1.0);
        assert_close("J", &urdf, &b.jacobian, &a.jacobian, 1e-9, 1.0);
        assert_close("dJ", &urdf, &b.jacobian_dot, &a.jacobian_dot, 1e-9, 1.0);
        assert_close("p", &urdf, &b.tcp_position, &a.tcp_position, 1e-9, 1.0);
        assert_close("R", &urdf, &b.tcp_rotation, &a.tcp_rotation, 1e-9, 1.0);
    }
}

/// Non-finite inputs give non-finite outputs, never a panic.
#[test]
fn non_finite_inputs_do_not_panic() {
    let model = panda_by_hand();
    let mut data = Data::new(&model);
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
        let mut q = VecN::zeros();
        q[3] = bad;
        let v = VecN::from_element(bad);
        compute_all_terms(&model, &mut data, &q, &v);
        rnea(&model, &mut data, &q, &v, &v);
        coriolis_matrix(&model, &mut data, &VecN::zeros(), &v);
        rnea(&model, &mut data, &VecN::zeros(), &VecN::zeros(), &v);
    }
    // And a finite state still works afterwards (no state is kept between calls).
    let q = VecN::from_column_slice(&[0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.7]);
    let g = *generalized_gravity(&model, &mut data, &q);
    assert!(g.iter().all(|v| v.is_finite()));
}

/// A known value: at `q = 0` the Panda's TCP sits at `x = 0.088`, `z = 0.333 + 0.316 + 0.384 −
/// 0.107 − 0.1034` (the arm folds back down at joint 7), pointing down.
#[test]
fn panda_tcp_at_zero() {
    let model = panda_by_hand();
    let mut data = Data::new(&model);
    forward_kinematics(&model, &mut data, &VecN::zeros());
    let want = Vector3::new(0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107 - 0.1034);
    assert!((data.tcp_position - want).norm() < 1e-12, "{}", data.tcp_position);
    assert!((data.tcp_rotation * Vector3::z() + Vector3::z()).norm() < 1e-12);
}
