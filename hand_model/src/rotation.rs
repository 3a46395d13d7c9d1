//! Rotation utilities: axis-angle (rotation vector) r ↔ unit quaternion q = (w, x, y, z) ↔
//! rotation matrix R, and the Jacobians the fitting needs.
//!
//! - exp: R = I + sin θ/θ \[r\]× + (1 − cos θ)/θ² \[r\]×², θ = ‖r‖ (Rodrigues).
//! - ∂R/∂r_p = [J_l(r) e_p]× R, with the SO(3) left Jacobian
//!   J_l(r) = I + (1 − cos θ)/θ² \[r\]× + (θ − sin θ)/θ³ \[r\]×².
//! - log: the inverse of exp on θ ∈ [0, π], via the quaternion (stable near 0 and near π);
//!   its derivative is J_l⁻¹ ([`left_jacobian_inverse`]).
//!
//! Every coefficient switches to its Taylor series below `SMALL_ANGLE_RAD`, so all functions
//! are smooth and exact to rounding at θ = 0.

use nalgebra::{Matrix3, Matrix3x4, Matrix4x3, Vector3, Vector4};

/// Below this angle (rad) the trigonometric coefficients use their Taylor series
/// (truncation error < θ⁶/5040 ≈ 2e-22 relative, below f64 rounding).
const SMALL_ANGLE_RAD: f64 = 1e-4;

/// Skew-symmetric matrix \[v\]× with \[v\]× u = v × u.
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// (sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³) for θ = √θ², Taylor-expanded near 0.
#[inline]
fn coefficients(theta2: f64) -> (f64, f64, f64) {
    let theta = theta2.sqrt();
    if theta < SMALL_ANGLE_RAD {
        (
            1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0,
            0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
            1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0,
        )
    } else {
        let (s, c) = theta.sin_cos();
        (s / theta, (1.0 - c) / theta2, (theta - s) / (theta2 * theta))
    }
}

/// R = exp(\[r\]×) (Rodrigues' formula).
pub fn exp(r: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b, _) = coefficients(r.norm_squared());
    let k = skew(r);
    Matrix3::identity() + k * a + k * k * b
}

/// SO(3) left Jacobian J_l(r): exp([r + δ]×) ≈ exp([J_l δ]×) exp(\[r\]×) for small δ.
pub fn left_jacobian(r: &Vector3<f64>) -> Matrix3<f64> {
    let (_, b, c) = coefficients(r.norm_squared());
    let k = skew(r);
    Matrix3::identity() + k * b + k * k * c
}

/// Inverse of the left Jacobian, J_l⁻¹(r) = I − ½\[r\]× + (1/θ² − (1 + cos θ)/(2θ sin θ))\[r\]×²: the
/// derivative of log, r(exp(\[δ\]×) R) ≈ r + J_l⁻¹(r) δ. Taylor below `SMALL_ANGLE_RAD`
/// (coefficient 1/12 + θ²/720); it is singular at θ = π (where log itself is not smooth), so it
/// returns `None` within 1e-6 rad of π.
pub fn left_jacobian_inverse(r: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let theta2 = r.norm_squared();
    let theta = theta2.sqrt();
    if std::f64::consts::PI - theta < 1e-6 {
        return None;
    }
    let c = if theta < SMALL_ANGLE_RAD {
        1.0 / 12.0 + theta2 / 720.0
    } else {
        let (s, co) = theta.sin_cos();
        1.0 / theta2 - (1.0 + co) / (2.0 * theta * s)
    };
    let k = skew(r);
    Some(Matrix3::identity() - k * 0.5 + k * k * c)
}

/// R = exp(r) and its partial derivatives ∂R/∂r_p = [J_l(r) e_p]× R, p = 0, 1, 2.
pub fn exp_and_derivatives(r: &Vector3<f64>) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    let rot = exp(r);
    let jl = left_jacobian(r);
    let d = [0, 1, 2].map(|p| skew(&jl.column(p).into_owned()) * rot);
    (rot, d)
}

/// Unit quaternion (w, x, y, z) of the rotation vector r: (cos θ/2, sin(θ/2)/θ · r).
pub fn quat_from_rotvec(r: &Vector3<f64>) -> Vector4<f64> {
    let theta2 = r.norm_squared();
    let theta = theta2.sqrt();
    let (w, s) = if theta < SMALL_ANGLE_RAD {
        (1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0, 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0)
    } else {
        let (sh, ch) = (0.5 * theta).sin_cos();
        (ch, sh / theta)
    };
    Vector4::new(w, s * r.x, s * r.y, s * r.z)
}

/// ∂q/∂r (4×3) of [`quat_from_rotvec`].
pub fn quat_from_rotvec_jacobian(r: &Vector3<f64>) -> Matrix4x3<f64> {
    let theta2 = r.norm_squared();
    let theta = theta2.sqrt();
    // q = (cos θ/2, s(θ) r), s = sin(θ/2)/θ;  ∂w/∂r = −s/2 · rᵀ;  ∂(s r)/∂r = s I + (s'/θ) r rᵀ.
    let (s, ds_over_theta) = if theta < SMALL_ANGLE_RAD {
        (0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0, -1.0 / 24.0 + theta2 / 960.0)
    } else {
        let (sh, ch) = (0.5 * theta).sin_cos();
        let s = sh / theta;
        (s, (0.5 * ch / theta - s / theta) / theta)
    };
    let mut j = Matrix4x3::zeros();
    for c in 0..3 {
        j[(0, c)] = -0.5 * s * r[c];
        for row in 0..3 {
            j[(row + 1, c)] = ds_over_theta * r[row] * r[c] + if row == c { s } else { 0.0 };
        }
    }
    j
}

/// Rotation vector of a unit quaternion (w, x, y, z), angle in [0, π]:
/// r = 2·atan2(‖v‖, |w|)/‖v‖ · sign(w) v. Stable at θ → 0 and θ → π.
pub fn rotvec_from_quat(q: &Vector4<f64>) -> Vector3<f64> {
    let (w, v) = canonical(q);
    let n = v.norm();
    v * angle_over_sin_half(w, n)
}

/// ∂r/∂q (3×4) of [`rotvec_from_quat`] at a unit quaternion (derivative of the formula, which
/// is also defined off the unit sphere, so it may be chained with any q(·)).
pub fn rotvec_from_quat_jacobian(q: &Vector4<f64>) -> Matrix3x4<f64> {
    let flip = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let (w, v) = canonical(q);
    let n = v.norm();
    let f = angle_over_sin_half(w, n);
    // r = f(w, n) v with f = 2 atan2(n, w)/n.  ∂f/∂w = −2/(w² + n²);
    // ∂f/∂n = (2w/(w² + n²) − f)/n, Taylor for small n: f ≈ 2/w − (2/3) n²/w³ ⇒ ∂f/∂n / n ≈ −4/(3w³).
    let s2 = w * w + n * n;
    let df_dw = -2.0 / s2;
    let df_dn_over_n = if n < SMALL_ANGLE_RAD * w.abs().max(1e-300) { -4.0 / (3.0 * w * w * w) } else { (2.0 * w / s2 - f) / (n * n) };
    let mut j = Matrix3x4::zeros();
    for row in 0..3 {
        j[(row, 0)] = df_dw * v[row] * flip;
        for c in 0..3 {
            j[(row, c + 1)] = (df_dn_over_n * v[row] * v[c] + if row == c { f } else { 0.0 }) * flip;
        }
    }
    j
}

/// (w, v) with w ≥ 0 (q and −q are the same rotation).
#[inline]
fn canonical(q: &Vector4<f64>) -> (f64, Vector3<f64>) {
    let v = Vector3::new(q[1], q[2], q[3]);
    if q[0] < 0.0 {
        (-q[0], -v)
    } else {
        (q[0], v)
    }
}

/// 2·atan2(n, w)/n, with its Taylor series for small n/w.
#[inline]
fn angle_over_sin_half(w: f64, n: f64) -> f64 {
    if n < SMALL_ANGLE_RAD * w {
        let t = n / w;
        2.0 / w * (1.0 - t * t / 3.0)
    } else {
        2.0 * n.atan2(w) / n
    }
}

/// Rotation matrix of a unit quaternion (w, x, y, z).
pub fn matrix_from_quat(q: &Vector4<f64>) -> Matrix3<f64> {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// ∂R/∂q_p (p = w, x, y, z) of [`matrix_from_quat`] (the formula's derivative; for a unit q).
pub fn matrix_from_quat_jacobian(q: &Vector4<f64>) -> [Matrix3<f64>; 4] {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    let m = |a: [f64; 9]| Matrix3::from_row_slice(&a).scale(2.0);
    [
        m([0.0, -z, y, z, 0.0, -x, -y, x, 0.0]),
        m([0.0, y, z, y, -2.0 * x, -w, z, w, -2.0 * x]),
        m([-2.0 * y, x, w, x, 0.0, z, -w, z, -2.0 * y]),
        m([-2.0 * z, -w, x, w, -2.0 * z, y, x, y, 0.0]),
    ]
}

/// Unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method: the largest of the four
/// diagonal combinations is the pivot, so it is stable for every angle, π included).
pub fn quat_from_matrix(m: &Matrix3<f64>) -> Vector4<f64> {
    let tr = m.trace();
    let q = if tr > m[(0, 0)].max(m[(1, 1)]).max(m[(2, 2)]) {
        let s = 2.0 * (1.0 + tr).sqrt();
        Vector4::new(0.25 * s, (m[(2, 1)] - m[(1, 2)]) / s, (m[(0, 2)] - m[(2, 0)]) / s, (m[(1, 0)] - m[(0, 1)]) / s)
    } else if m[(0, 0)] >= m[(1, 1)] && m[(0, 0)] >= m[(2, 2)] {
        let s = 2.0 * (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).sqrt();
        Vector4::new((m[(2, 1)] - m[(1, 2)]) / s, 0.25 * s, (m[(0, 1)] + m[(1, 0)]) / s, (m[(0, 2)] + m[(2, 0)]) / s)
    } else if m[(1, 1)] >= m[(2, 2)] {
        let s = 2.0 * (1.0 - m[(0, 0)] + m[(1, 1)] - m[(2, 2)]).sqrt();
        Vector4::new((m[(0, 2)] - m[(2, 0)]) / s, (m[(0, 1)] + m[(1, 0)]) / s, 0.25 * s, (m[(1, 2)] + m[(2, 1)]) / s)
    } else {
        let s = 2.0 * (1.0 - m[(0, 0)] - m[(1, 1)] + m[(2, 2)]).sqrt();
        Vector4::new((m[(1, 0)] - m[(0, 1)]) / s, (m[(0, 2)] + m[(2, 0)]) / s, (m[(1, 2)] + m[(2, 1)]) / s, 0.25 * s)
    };
    let q = q.normalize();
    if q[0] < 0.0 {
        -q
    } else {
        q
    }
}

/// r = log(R), angle in [0, π].
pub fn log(m: &Matrix3<f64>) -> Vector3<f64> {
    rotvec_from_quat(&quat_from_matrix(m))
}

/// Hamilton product q₁ ⊗ q₂ (w, x, y, z): the rotation q₂ followed by q₁.
pub fn quat_mul(a: &Vector4<f64>, b: &Vector4<f64>) -> Vector4<f64> {
    Vector4::new(
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::central;

    /// Deterministic pseudo-random rotation vectors: small, generic, and near π.
    fn samples() -> Vec<Vector3<f64>> {
        let mut g = crate::testing::XorShift::new(0x9e37_79b9_7f4a_7c15);
        let mut rnd = move || g.symmetric();
        let mut out = vec![Vector3::zeros(), Vector3::new(1e-9, -2e-9, 0.0), Vector3::new(3e-5, 1e-5, -2e-5)];
        for _ in 0..40 {
            let axis = Vector3::new(rnd(), rnd(), rnd()).normalize();
            out.push(axis * (rnd() * 3.0));
            out.push(axis * (std::f64::consts::PI - 1e-3 * rnd().abs() - 1e-7));
        }
        out
    }

    #[test]
    fn exp_is_a_rotation_and_log_inverts_it() {
        for r in samples() {
            let m = exp(&r);
            assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-14);
            assert!((m.determinant() - 1.0).abs() < 1e-14);
            let back = log(&m);
            // Near π the vector and its antipode are the same rotation; compare matrices then.
            assert!((exp(&back) - m).norm() < 1e-12, "r {r:?} back {back:?}");
            if r.norm() < 3.0 {
                assert!((back - r).norm() < 1e-10 * (1.0 + r.norm()), "r {r:?} back {back:?}");
            }
        }
    }

    #[test]
    fn left_jacobian_inverse_inverts_and_is_the_derivative_of_log() {
        for r in samples().into_iter().filter(|r| r.norm() < 3.0) {
            let inv = left_jacobian_inverse(&r).unwrap();
            assert!((inv * left_jacobian(&r) - Matrix3::identity()).norm() < 1e-12, "{r:?}");
            // log(exp([δ]×) exp(r)) ≈ r + J_l⁻¹ δ, by central differences (h = 1e-6).
            for p in 0..3 {
                let mut d = Vector3::zeros();
                d[p] = 1.0;
                let fd = central(|s| log(&(exp(&(s * d)) * exp(&r))), 1e-6);
                assert!((fd - inv.column(p)).norm() < 1e-7, "{r:?} column {p}");
            }
        }
        assert!(left_jacobian_inverse(&Vector3::new(std::f64::consts::PI, 0.0, 0.0)).is_none());
    }

    #[test]
    fn quaternion_round_trips() {
        for r in samples() {
            let q = quat_from_rotvec(&r);
            assert!((q.norm() - 1.0).abs() < 1e-15);
            assert!((matrix_from_quat(&q) - exp(&r)).norm() < 1e-14);
            let q2 = quat_from_matrix(&exp(&r));
            assert!((q2 - q).norm() < 1e-12 || (q2 + q).norm() < 1e-12);
            assert!((exp(&rotvec_from_quat(&q)) - exp(&r)).norm() < 1e-12);
        }
        let a = quat_from_rotvec(&Vector3::new(0.3, -0.2, 0.9));
        let b = quat_from_rotvec(&Vector3::new(-1.1, 0.4, 0.2));
        let ab = matrix_from_quat(&quat_mul(&a, &b));
        assert!((ab - matrix_from_quat(&a) * matrix_from_quat(&b)).norm() < 1e-14);
    }

    /// Central differences with h = 1e-6: truncation error O(h²‖∂³‖) ≈ 1e-12 and rounding
    /// O(ε/h) ≈ 1e-10 for these O(1) functions, so 1e-7 absolute is a safe bound.
    const H: f64 = 1e-6;
    const TOL: f64 = 1e-7;

    #[test]
    fn exp_derivatives_match_central_differences() {
        let mut worst = 0.0_f64;
        for r in samples() {
            let (_, d) = exp_and_derivatives(&r);
            for p in 0..3 {
                let mut e = Vector3::zeros();
                e[p] = 1.0;
                let fd = central(|s| exp(&(r + s * e)), H);
                worst = worst.max((fd - d[p]).norm());
            }
        }
        assert!(worst < TOL, "max abs error {worst:e}");
    }

    #[test]
    fn quaternion_jacobians_match_central_differences() {
        let mut worst = 0.0_f64;
        for r in samples() {
            let j = quat_from_rotvec_jacobian(&r);
            for p in 0..3 {
                let mut e = Vector3::zeros();
                e[p] = 1.0;
                let fd = central(|s| quat_from_rotvec(&(r + s * e)), H);
                worst = worst.max((fd - j.column(p)).norm());
            }
            let jm = matrix_from_quat_jacobian(&quat_from_rotvec(&r));
            for p in 0..4 {
                let mut e = Vector4::zeros();
                e[p] = 1.0;
                let q = quat_from_rotvec(&r);
                let fd = central(|s| matrix_from_quat(&(q + s * e)), H);
                worst = worst.max((fd - jm[p]).norm());
            }
            // rotvec_from_quat: away from θ = π where the canonical branch switches.
            if r.norm() > 3.1 {
                continue;
            }
            let q = quat_from_rotvec(&r);
            let jq = rotvec_from_quat_jacobian(&q);
            for p in 0..4 {
                let mut e = Vector4::zeros();
                e[p] = 1.0;
                let fd = central(|s| rotvec_from_quat(&(q + s * e)), H);
                worst = worst.max((fd - jq.column(p)).norm());
            }
        }
        assert!(worst < TOL, "max abs error {worst:e}");
    }
}
