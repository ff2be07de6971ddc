//! The SO(3) exponential and logarithm (rotation vectors), used by the admittance model
//! (spec §4.4, `R_d ← Exp(dt ω_d) R_d`) and the orientation error (§4.5, `Log(R_d Rᵀ)`).

use nalgebra::{Matrix3, Vector3};

/// The skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
// Always inlined: the Coriolis matrix calls it in its inner loop.
#[inline(always)]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `Exp(ω)`: the rotation by `‖ω‖` about `ω/‖ω‖` (Rodrigues' formula, with Taylor expansions
/// of its coefficients near zero so that tiny rotations stay exact to rounding).
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn exp(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta_sq = omega.norm_squared();
    let theta = theta_sq.sqrt();
    // a = sin θ / θ, b = (1 − cos θ) / θ²
    let (a, b) = if theta < 1e-4 {
        (1.0 - theta_sq / 6.0, 0.5 - theta_sq / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta_sq)
    };
    let k = skew(omega);
    Matrix3::identity() + k * a + k * k * b
}

/// `Log(R)`: the rotation vector `θ a` with `θ ∈ [0, π]`, such that `exp(log(R)) = R`.
///
/// `R` is assumed orthonormal; the result is finite for any finite input. Near `θ = π`, where
/// `sin θ → 0`, the axis is read from the symmetric part of `R` instead of the skew part.
#[inline(always)] // hot: compiled into each code path of the step (cpu.rs)
pub fn log(rotation: &Matrix3<f64>) -> Vector3<f64> {
    let r = rotation;
    let cos = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    // v = sin θ · a
    let v = Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5;
    let sin = v.norm();
    let theta = sin.atan2(cos);
    if cos > -0.9 {
        // θ/sin θ is well conditioned here (θ < ~2.69 rad).
        let ratio = if theta < 1e-4 { 1.0 + theta * theta / 6.0 } else { theta / sin };
        return v * ratio;
    }
    // Near π: (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ; take the column with the largest diagonal.
    let sym = (r + r.transpose()) * 0.5 - Matrix3::identity() * cos;
    let one_minus_cos = 1.0 - cos;
    let k = (0..3).fold(0, |best, i| if sym[(i, i)] > sym[(best, best)] { i } else { best });
    let column = sym.column(k).into_owned();
    let scale = (sym[(k, k)].max(0.0) * one_minus_cos).sqrt();
    if scale.is_nan() || scale <= 0.0 {
        return Vector3::zeros();
    }
    let mut axis = column / scale;
    if axis.dot(&v) < 0.0 {
        axis = -axis;
    }
    axis * theta
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64) -> bool {
        (a - b).norm() <= tol
    }

    #[test]
    fn exp_matches_axis_angle_closed_form() {
        // Rotation by θ about z: [[c, −s, 0], [s, c, 0], [0, 0, 1]].
        for &theta in &[0.0, 1e-9, 1e-5, 0.3, 1.5, 3.0, std::f64::consts::PI] {
            let (s, c) = f64::sin_cos(theta);
            let expected = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
            assert!(close(&exp(&Vector3::new(0.0, 0.0, theta)), &expected, 1e-14), "θ = {theta}");
        }
    }

    /// The admittance model's `R_d ← Exp(dt ω) R_d` (spec §4.4) 10⁶ times (17 min at 1 kHz),
    /// with `ω` switching each second between the Taylor branch (`‖dt ω‖ < 1e-4`) and Rodrigues'
    /// formula: `R_d` stays a rotation to 1e-12 without re-projection (the rounding walks at
    /// random; docs/daemon.md, *Long runs*, has the measured drift).
    #[test]
    fn repeated_exp_products_stay_orthonormal() {
        let dt = 1e-3;
        let mut rotation = Matrix3::identity();
        for k in 0..1_000_000u32 {
            let t = f64::from(k) * dt;
            let scale = if (k / 1000) % 2 == 0 { 0.05 } else { 2.0 }; // rad/s: Taylor, Rodrigues
            let omega = Vector3::new((1.3 * t).sin(), (0.7 * t).cos(), (0.11 * t).sin()) * scale;
            rotation = exp(&(omega * dt)) * rotation;
        }
        let orthonormality = (rotation.transpose() * rotation - Matrix3::identity()).norm();
        assert!(orthonormality <= 1e-12, "‖RᵀR − I‖ = {orthonormality:e}");
        assert!((rotation.determinant() - 1.0).abs() <= 1e-12, "det R = {}", rotation.determinant());
        eprintln!("so3: after 10⁶ products ‖RᵀR − I‖ = {orthonormality:.2e}");
    }

    #[test]
    fn log_inverts_exp_including_near_pi() {
        let axes = [Vector3::new(1.0, 2.0, -0.5), Vector3::new(-0.3, 0.1, 0.9), Vector3::x()];
        for axis in axes {
            let axis = axis.normalize();
            for &theta in &[
                0.0,
                1e-10,
                1e-6,
                0.1,
                1.0,
                2.5,
                3.0,
                std::f64::consts::PI - 1e-3,
                std::f64::consts::PI - 1e-6,
                std::f64::consts::PI - 1e-9,
            ] {
                let omega = axis * theta;
                let back = log(&exp(&omega));
                assert!((back - omega).norm() <= 1e-8 * (1.0 + theta), "θ = {theta}: {back} vs {omega}");
                assert!(close(&exp(&back), &exp(&omega), 1e-12));
            }
        }
    }
}
