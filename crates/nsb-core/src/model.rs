//! The immutable robot [`Model`] and its preallocated workspace [`Data`] (spec §1).
//!
//! As in Pinocchio, a `Model` is built once (see [`crate::urdf`]) and never changes; every
//! algorithm writes into a `Data` created from it with [`Data::new`]. Nothing here allocates
//! after construction: all sizes are fixed at compile time by [`DOF`].
//!
//! Frames: joint `i`'s frame is the frame of the link it moves (after fixed joints were merged),
//! at `q_i = 0` placed by `Joint::placement` relative to joint `i-1`'s frame (joint 0's relative
//! to the model's base link, which is the world: the URDF root, or the link chosen as base with
//! [`crate::urdf::ModelBuilder::base`]). The joint rotates about `Joint::axis`, a unit vector in
//! its own frame.

use nalgebra::{Cholesky, Const, Isometry3, Matrix3, SMatrix, SVector, Unit, Vector3};

/// Number of joints the controller is written for: 7 (one-dimensional null space of the 6-D
/// task). A URDF whose chain has another count is rejected at load time.
pub const DOF: usize = 7;

/// A joint-space vector.
pub type VecN = SVector<f64, DOF>;
/// A joint-space matrix (`M`, `C`).
pub type MatN = SMatrix<f64, DOF, DOF>;
/// A 6×7 matrix (`J`, `dJ`): rows are `[v; ω]`, linear first.
pub type Mat6N = SMatrix<f64, 6, DOF>;
/// A task-space vector (twist or wrench, linear part first).
pub type Vec6 = SVector<f64, 6>;
/// A 6×6 task-space matrix.
pub type Mat6 = SMatrix<f64, 6, 6>;

/// Inertial parameters of one rigid body, expressed in its joint frame.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Inertia {
    /// Mass in kg, > 0.
    pub mass: f64,
    /// Centre of mass in the joint frame, m.
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in joint-frame axes, kg·m².
    pub rotational: Matrix3<f64>,
}

impl Inertia {
    /// A body with no mass (a pure frame).
    pub fn zero() -> Self {
        Inertia { mass: 0.0, com: Vector3::zeros(), rotational: Matrix3::zeros() }
    }

    /// This inertia seen from a frame in which its own frame sits at `placement`
    /// (i.e. `placement` maps points of this body's frame into the new frame).
    pub fn transformed(&self, placement: &Isometry3<f64>) -> Self {
        let rotation = placement.rotation.to_rotation_matrix();
        let r = rotation.matrix();
        Inertia {
            mass: self.mass,
            com: placement.transform_point(&self.com.into()).coords,
            rotational: r * self.rotational * r.transpose(),
        }
    }

    /// The sum of two inertias expressed in the same frame (parallel-axis theorem).
    pub fn combined(&self, other: &Inertia) -> Self {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return Inertia::zero();
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |body: &Inertia| {
            let d = body.com - com;
            body.rotational + body.mass * (Matrix3::identity() * d.dot(&d) - d * d.transpose())
        };
        Inertia { mass, com, rotational: shift(self) + shift(other) }
    }
}

/// One revolute joint of the chain, with its limits.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Joint {
    /// The URDF joint name.
    pub name: String,
    /// The URDF name of the link this joint moves.
    pub link: String,
    /// Placement of this joint's frame in the previous joint's frame (the world for joint 0),
    /// at zero joint angle; fixed joints before it are folded in.
    pub placement: Isometry3<f64>,
    /// Rotation axis, unit, in this joint's frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit, rad; `-inf` for a continuous joint.
    pub lower: f64,
    /// Upper position limit, rad (> `lower`); `+inf` for a continuous joint.
    pub upper: f64,
    /// Velocity limit, rad/s (> 0).
    pub velocity_limit: f64,
    /// Effort limit, N·m (> 0); the controller clips its torque to ±this.
    pub effort_limit: f64,
}

impl Joint {
    /// The joint turns about its own frame's z axis exactly (the usual URDF case; every Panda
    /// joint): forward kinematics then skips the zero terms of `Rot(z, q)`.
    pub fn turns_about_z(&self) -> bool {
        self.axis.into_inner() == Vector3::z()
    }
}

/// The immutable robot model: a serial chain of [`DOF`] revolute joints from a fixed base to a
/// tool-centre-point (TCP) frame.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Model {
    /// The URDF robot name.
    pub name: String,
    /// The joints, base to tip.
    pub joints: [Joint; DOF],
    /// Body `i` is the link moved by joint `i` with every link fixed to it merged in,
    /// expressed in joint `i`'s frame.
    pub bodies: [Inertia; DOF],
    /// The TCP frame's name.
    pub tcp_name: String,
    /// Placement of the TCP frame in the last joint's frame.
    pub tcp_placement: Isometry3<f64>,
    /// Gravity acceleration in the world (base) frame, m/s² (default `[0, 0, -9.81]`).
    pub gravity: Vector3<f64>,
    /// The URDF link whose frame is the world frame of this model (the URDF root by default).
    pub base: String,
    /// The movable URDF joints below the base that are not chain joints, each locked at its value
    /// (rad or m) when the model was built, in document order (mimic joints at the value they take
    /// from their leader). Their links are merged into the bodies they hang from.
    pub locked: Vec<(String, f64)>,
}

/// Standard gravity used by default, m/s² (MuJoCo's default too).
pub const STANDARD_GRAVITY: f64 = 9.81;

impl Model {
    /// Lower joint limits.
    pub fn lower_limits(&self) -> VecN {
        VecN::from_fn(|i, _| self.joints[i].lower)
    }
    /// Upper joint limits.
    pub fn upper_limits(&self) -> VecN {
        VecN::from_fn(|i, _| self.joints[i].upper)
    }
    /// Effort (torque) limits.
    pub fn effort_limits(&self) -> VecN {
        VecN::from_fn(|i, _| self.joints[i].effort_limit)
    }
    /// Velocity limits.
    pub fn velocity_limits(&self) -> VecN {
        VecN::from_fn(|i, _| self.joints[i].velocity_limit)
    }
    /// Every joint turns about its own frame's z axis ([`Joint::turns_about_z`]): the
    /// controller's step then runs a kinematics loop compiled for that case (see `dynamics`).
    pub fn all_joints_about_z(&self) -> bool {
        self.joints.iter().all(Joint::turns_about_z)
    }
    /// Total mass of the moving bodies.
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass).sum()
    }
}

/// The preallocated workspace of every algorithm in [`crate::dynamics`], and their outputs.
///
/// Which fields are valid depends on the last algorithm called; each algorithm's doc says what
/// it fills. [`crate::dynamics::compute_all_terms`] fills them all with one kinematics pass.
#[derive(Debug, Clone)]
pub struct Data {
    /// World placement of each joint frame (after [`crate::dynamics::forward_kinematics`]).
    pub joint_placements: [Isometry3<f64>; DOF],
    /// Joint axes in world axes.
    pub axes: [Vector3<f64>; DOF],
    /// Joint frame origins in the world.
    pub origins: [Vector3<f64>; DOF],
    /// Body centres of mass in the world.
    pub coms: [Vector3<f64>; DOF],
    /// Body rotational inertias about their centres of mass, in world axes.
    pub inertias: [Matrix3<f64>; DOF],
    /// Angular velocity of each body, world axes (after a velocity pass).
    pub angular_velocities: [Vector3<f64>; DOF],
    /// Linear velocity of each joint origin, world (after a velocity pass).
    pub origin_velocities: [Vector3<f64>; DOF],
    /// TCP position `p`, world.
    pub tcp_position: Vector3<f64>,
    /// TCP orientation `R`, world.
    pub tcp_rotation: Matrix3<f64>,
    /// `M(q)`.
    pub mass_matrix: MatN,
    /// `C(q, dq)` (Christoffel-consistent).
    pub coriolis: MatN,
    /// `g(q)`, the gravity torque, N·m (not [`Model::gravity`], the acceleration).
    pub gravity_torque: VecN,
    /// `J(q)` at the TCP, `[v; ω]` in world axes.
    pub jacobian: Mat6N,
    /// `dJ(q, dq)`.
    pub jacobian_dot: Mat6N,
    /// RNEA output `τ = M ddq + C dq + g`.
    pub tau: VecN,
    /// Scratch space owned by the algorithms in [`crate::dynamics`].
    pub(crate) scratch: Scratch,
}

impl Data {
    /// A workspace sized for `model` (allocation happens here, not in the algorithms).
    pub fn new(_model: &Model) -> Self {
        Data {
            joint_placements: [Isometry3::identity(); DOF],
            axes: [Vector3::zeros(); DOF],
            origins: [Vector3::zeros(); DOF],
            coms: [Vector3::zeros(); DOF],
            inertias: [Matrix3::zeros(); DOF],
            angular_velocities: [Vector3::zeros(); DOF],
            origin_velocities: [Vector3::zeros(); DOF],
            tcp_position: Vector3::zeros(),
            tcp_rotation: Matrix3::identity(),
            mass_matrix: MatN::zeros(),
            coriolis: MatN::zeros(),
            gravity_torque: VecN::zeros(),
            jacobian: Mat6N::zeros(),
            jacobian_dot: Mat6N::zeros(),
            tau: VecN::zeros(),
            scratch: Scratch::default(),
        }
    }
}

/// Scratch space for the algorithms of [`crate::dynamics`] (spatial axes and their derivatives,
/// composite inertias and momenta, RNEA forces). Its contents are meaningful only inside the
/// algorithms; it is part of [`Data`] so that nothing allocates. Declared here, with [`Data`],
/// so that this module does not depend on the algorithms (they depend on it).
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    /// `s_i = o_i × a_i`: the linear part, at the world origin, of joint `i`'s spatial axis.
    pub(crate) spatial_axes: [Vector3<f64>; DOF],
    /// `ȧ_i = ω_i × a_i`.
    pub(crate) axis_dots: [Vector3<f64>; DOF],
    /// `ṡ_i = v_{o_i} × a_i + o_i × ȧ_i`.
    pub(crate) spatial_axis_dots: [Vector3<f64>; DOF],
    /// Centre-of-mass velocities, world.
    pub(crate) com_velocities: [Vector3<f64>; DOF],
    /// TCP point velocity, world.
    pub(crate) tcp_velocity: Vector3<f64>,
    /// Mass of the bodies `i..n`.
    pub(crate) composite_mass: [f64; DOF],
    /// `Σ_{b≥i} m_b c_b`.
    pub(crate) composite_first_moment: [Vector3<f64>; DOF],
    /// Rotational inertia of the bodies `i..n` about the world origin, world axes.
    pub(crate) composite_rotational: [Matrix3<f64>; DOF],
    /// Angular part of `F_i = Φ̄_i S_i` (moment about the world origin).
    pub(crate) momentum_angular: [Vector3<f64>; DOF],
    /// Linear part of `F_i = Φ̄_i S_i`.
    pub(crate) momentum_linear: [Vector3<f64>; DOF],
    /// Coriolis: angular part of `Ψ̄_iᵀ S_i`.
    pub(crate) coriolis_r: [Vector3<f64>; DOF],
    /// Coriolis: angular part of `w_i = Φ̄_i Ṡ_i + Ψ̄_i S_i`.
    pub(crate) coriolis_w_angular: [Vector3<f64>; DOF],
    /// Coriolis: linear part of `w_i`.
    pub(crate) coriolis_w_linear: [Vector3<f64>; DOF],
    /// RNEA: `m_i ä_{c_i}`.
    pub(crate) rnea_force: [Vector3<f64>; DOF],
    /// RNEA: the body's own moment about its joint origin.
    pub(crate) rnea_moment: [Vector3<f64>; DOF],
}

/// The Cholesky factor of a symmetric `matrix`, `None` if it is not positive definite: the
/// same factor and the same verdict as `Cholesky::new`, cheaper. The factorisation runs
/// `Cholesky::new_unchecked`'s operations in its order (so the same factor bit for bit; a test
/// compares) without its per-pivot checks, here rather than in nalgebra so that it is inlined
/// into each code path of the step (`cpu.rs`); `Cholesky::new` fails exactly when a pivot is
/// not positive (zero, negative or NaN), and then that pivot's square root, the factor's
/// diagonal entry, is not positive either (0, or NaN); otherwise the factors are the same.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn cholesky<const N: usize>(mut matrix: SMatrix<f64, N, N>) -> Option<Cholesky<f64, Const<N>>> {
    for j in 0..N {
        for k in 0..j {
            // nalgebra: column j (rows j..) axpy'd with −L_jk · column k; `a·x·1 + 1·y` there.
            let factor = -matrix[(j, k)];
            for i in j..N {
                matrix[(i, j)] += factor * matrix[(i, k)]; // (addition commutes bit for bit)
            }
        }
        let denom = matrix[(j, j)].sqrt();
        matrix[(j, j)] = denom;
        for i in j + 1..N {
            matrix[(i, j)] /= denom;
        }
    }
    let positive = (0..N).all(|i| matrix[(i, i)] > 0.0);
    positive.then(|| Cholesky::pack_dirty(matrix))
}

/// `a b`: nalgebra's fixed-size product (`gemm`, one `gemv` per column of `b`: each column of the
/// result is `a_0 b_0j`, then `+ a_k b_kj` for k = 1, 2, … in order), operation for operation (a
/// test compares), for the products LLVM kept out of line in nalgebra, i.e. in baseline code
/// (`cpu.rs`): this one is inlined into each code path.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn product<const R: usize, const K: usize, const C: usize>(
    a: &SMatrix<f64, R, K>,
    b: &SMatrix<f64, K, C>,
) -> SMatrix<f64, R, C> {
    const { assert!(K > 0) };
    let mut out = SMatrix::<f64, R, C>::zeros();
    for j in 0..C {
        // Column by column, as nalgebra: whole columns of `a` scaled and added (vectorises).
        let mut column: [f64; R] = std::array::from_fn(|i| a[(i, 0)] * b[(0, j)]);
        for k in 1..K {
            let factor = b[(k, j)];
            for (i, value) in column.iter_mut().enumerate() {
                *value += a[(i, k)] * factor;
            }
        }
        out.set_column(j, &SMatrix::<f64, R, 1>::from(column));
    }
    out
}

/// `b ← L⁻¹ b` for the lower triangle `L` of `factor` (its strict upper part is not read):
/// nalgebra's `solve_lower_triangular_unchecked_mut`, operation for operation, inlined into each
/// code path (see [`cholesky`]). Each element of `b` gets nalgebra's updates in nalgebra's order
/// (row `i`'s quotient, then the later rows' updates with it, for i = 0, 1, …); the rows are taken
/// one const-generic step at a time so that every inner loop has fixed bounds (unrolled), and
/// within a step all columns at once (the order of independent elements does not matter).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn solve_lower_triangular<const N: usize, const C: usize>(
    factor: &SMatrix<f64, N, N>,
    b: &mut SMatrix<f64, N, C>,
) {
    const { assert!(N <= 8, "the steps below cover up to 8 rows") };
    forward_step::<0, N, C>(factor, b);
    forward_step::<1, N, C>(factor, b);
    forward_step::<2, N, C>(factor, b);
    forward_step::<3, N, C>(factor, b);
    forward_step::<4, N, C>(factor, b);
    forward_step::<5, N, C>(factor, b);
    forward_step::<6, N, C>(factor, b);
    forward_step::<7, N, C>(factor, b);
}

/// Row `I` of [`solve_lower_triangular`] (nothing if `I ≥ N`).
#[inline(always)]
fn forward_step<const I: usize, const N: usize, const C: usize>(
    factor: &SMatrix<f64, N, N>,
    b: &mut SMatrix<f64, N, C>,
) {
    if I >= N {
        return;
    }
    for c in 0..C {
        let coeff = b[(I, c)] / factor[(I, I)];
        b[(I, c)] = coeff;
        for r in I + 1..N {
            b[(r, c)] += -coeff * factor[(r, I)];
        }
    }
}

/// `b ← L⁻ᵀ b` for the lower triangle `L` of `factor`: nalgebra's
/// `tr_solve_lower_triangular_unchecked_mut`, operation for operation (its dot product of the
/// sub-column starts from +0 and adds in order for these lengths), inlined into each code path;
/// rows last to first, one const-generic step each, as [`solve_lower_triangular`].
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn tr_solve_lower_triangular<const N: usize, const C: usize>(
    factor: &SMatrix<f64, N, N>,
    b: &mut SMatrix<f64, N, C>,
) {
    const { assert!(N <= 8, "the steps below cover up to 8 rows") };
    backward_step::<7, N, C>(factor, b);
    backward_step::<6, N, C>(factor, b);
    backward_step::<5, N, C>(factor, b);
    backward_step::<4, N, C>(factor, b);
    backward_step::<3, N, C>(factor, b);
    backward_step::<2, N, C>(factor, b);
    backward_step::<1, N, C>(factor, b);
    backward_step::<0, N, C>(factor, b);
}

/// Row `I` of [`tr_solve_lower_triangular`] (nothing if `I ≥ N`).
#[inline(always)]
fn backward_step<const I: usize, const N: usize, const C: usize>(
    factor: &SMatrix<f64, N, N>,
    b: &mut SMatrix<f64, N, C>,
) {
    if I >= N {
        return;
    }
    for c in 0..C {
        let mut dot = 0.0;
        for k in I + 1..N {
            dot += factor[(k, I)] * b[(k, c)];
        }
        b[(I, c)] = (b[(I, c)] - dot) / factor[(I, I)];
    }
}

/// `A⁻¹ b` from the factor of `A`: `Cholesky::solve`'s operations (the two triangular solves
/// above), inlined into each code path.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub(crate) fn cholesky_solve<const N: usize, const C: usize>(
    factor: &Cholesky<f64, Const<N>>,
    b: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    let mut x = *b;
    solve_lower_triangular(factor.l_dirty(), &mut x);
    tr_solve_lower_triangular(factor.l_dirty(), &mut x);
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cholesky` against `Cholesky::new` (the oracle it replaces): the same verdict and, when
    /// positive definite, the same factor bit for bit; on SPD matrices, indefinite ones, a zero
    /// pivot, a negative zero, NaN and infinite entries.
    #[test]
    fn cholesky_is_nalgebras_with_its_verdict() {
        let mut cases: Vec<SMatrix<f64, 7, 7>> = Vec::new();
        for k in 0..50 {
            let a = SMatrix::<f64, 7, 7>::from_fn(|i, j| ((k * 49 + i * 7 + j) as f64 * 0.731).sin());
            let spd = a * a.transpose() + SMatrix::<f64, 7, 7>::identity() * (1e-3 * k as f64);
            cases.push(spd);
            cases.push(spd - SMatrix::<f64, 7, 7>::identity() * (0.5 * k as f64));
            // indefinite for larger k
        }
        let mut zero_pivot = SMatrix::<f64, 7, 7>::identity();
        zero_pivot[(3, 3)] = 0.0;
        cases.push(zero_pivot);
        zero_pivot[(3, 3)] = -0.0;
        cases.push(zero_pivot);
        let mut nan = SMatrix::<f64, 7, 7>::identity();
        nan[(5, 2)] = f64::NAN;
        cases.push(nan);
        let mut inf = SMatrix::<f64, 7, 7>::identity();
        inf[(6, 6)] = f64::INFINITY;
        cases.push(inf);
        inf[(4, 1)] = f64::INFINITY;
        cases.push(inf);
        let (mut accepted, mut refused) = (0, 0);
        for m in cases {
            let (ours, theirs) = (cholesky(m), Cholesky::new(m));
            assert_eq!(ours.is_some(), theirs.is_some(), "verdict on {m}");
            if let (Some(ours), Some(theirs)) = (ours, theirs) {
                let same = ours.l_dirty().iter().zip(theirs.l_dirty().iter()).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "factor of {m}");
                accepted += 1;
            } else {
                refused += 1;
            }
        }
        assert!(accepted > 10 && refused > 10, "{accepted} accepted, {refused} refused");
    }

    /// The triangular solves and `cholesky_solve` against nalgebra's (their oracle, whose
    /// operations they copy): bit for bit, for the shapes the step uses (7×7 with 6 columns, 6×6
    /// with one), on factors of SPD matrices and right-hand sides with signed zeros.
    #[test]
    fn solves_are_nalgebras() {
        fn same<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, b: &SMatrix<f64, R, C>) -> bool {
            a.iter().zip(b.iter()).all(|(x, y)| x.to_bits() == y.to_bits())
        }
        for k in 0..50 {
            let a = SMatrix::<f64, 7, 7>::from_fn(|i, j| ((k * 49 + i * 7 + j) as f64 * 0.613).sin());
            let spd7 = a * a.transpose() + SMatrix::<f64, 7, 7>::identity() * 1e-2;
            let spd6 = spd7.fixed_view::<6, 6>(1, 1).into_owned();
            let mut b7 = SMatrix::<f64, 7, 6>::from_fn(|i, j| ((k * 42 + i * 6 + j) as f64 * 1.7).cos());
            b7[(k % 7, k % 6)] = if k % 2 == 0 { 0.0 } else { -0.0 };
            let b6 = SMatrix::<f64, 6, 1>::from_fn(|i, _| ((k * 6 + i) as f64 * 2.3).sin());

            let factor7 = cholesky(spd7).expect("SPD");
            let (mut ours, mut theirs) = (b7, b7);
            solve_lower_triangular(factor7.l_dirty(), &mut ours);
            factor7.l_dirty().solve_lower_triangular_unchecked_mut(&mut theirs);
            assert!(same(&ours, &theirs), "L⁻¹ b, case {k}");
            tr_solve_lower_triangular(factor7.l_dirty(), &mut ours);
            factor7.l_dirty().tr_solve_lower_triangular_unchecked_mut(&mut theirs);
            assert!(same(&ours, &theirs), "L⁻ᵀ b, case {k}");
            assert!(same(&cholesky_solve(&factor7, &b7), &factor7.solve(&b7)), "A⁻¹ b (7), case {k}");

            let factor6 = cholesky(spd6).expect("SPD");
            assert!(same(&cholesky_solve(&factor6, &b6), &factor6.solve(&b6)), "A⁻¹ b (6), case {k}");
        }
    }

    /// `product` against nalgebra's `*` (its oracle, whose operations it copies), bit for bit,
    /// for the step's shapes.
    #[test]
    fn product_is_nalgebras() {
        fn check<const R: usize, const K: usize, const C: usize>(seed: usize) {
            let a = SMatrix::<f64, R, K>::from_fn(|i, j| ((seed * 97 + i * 13 + j) as f64 * 0.77).sin() * 1e3);
            let mut b = SMatrix::<f64, K, C>::from_fn(|i, j| ((seed * 89 + i * 7 + j) as f64 * 1.31).cos());
            b[(seed % K, seed % C)] = -0.0;
            let (ours, theirs) = (product(&a, &b), a * b);
            assert!(ours.iter().zip(theirs.iter()).all(|(x, y)| x.to_bits() == y.to_bits()), "{R}x{K} · {K}x{C}");
        }
        for seed in 0..40 {
            check::<7, 7, 1>(seed);
            check::<1, 7, 7>(seed);
            check::<1, 7, 1>(seed);
            check::<7, 6, 1>(seed);
            check::<6, 7, 1>(seed);
            check::<6, 6, 1>(seed);
            check::<7, 6, 6>(seed);
        }
    }
}
