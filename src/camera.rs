//! Pinhole camera with OpenCV distortion: projection, its Jacobian, and point undistortion.
//!
//! Camera frame OpenCV (x right, y down, z forward), metres; pixels with integer centres.
//! Normalised point x' = X/Z, y' = Y/Z, r² = x'² + y'²;
//! radial = (1 + k1 r² + k2 r⁴ + k3 r⁶)/(1 + k4 r² + k5 r⁴ + k6 r⁶);
//! x'' = x' radial + 2 p1 x'y' + p2 (r² + 2x'²); y'' = y' radial + p1 (r² + 2y'²) + 2 p2 x'y';
//! u = fx x'' + cx, v = fy y'' + cy (OpenCV's `projectPoints`, rational model, no thin prism).

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Points closer than this to the camera plane (m) are "behind the camera".
pub const MIN_DEPTH_M: f64 = 1e-6;
/// Undistortion stops when the distortion residual is below this (normalised units ≈ 1e-12 px
/// at f = 500 px).
const UNDISTORT_TOL: f64 = 1e-14;
/// Newton iterations allowed for undistortion.
const UNDISTORT_MAX_ITERS: usize = 50;

/// Camera errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// Focal lengths must be finite and positive, principal point finite, size non-zero.
    #[error("degenerate intrinsics: fx {fx}, fy {fy}, cx {cx}, cy {cy}, size {width}×{height}")]
    DegenerateIntrinsics {
        /// Focal length x (px).
        fx: f64,
        /// Focal length y (px).
        fy: f64,
        /// Principal point x (px).
        cx: f64,
        /// Principal point y (px).
        cy: f64,
        /// Width (px).
        width: u32,
        /// Height (px).
        height: u32,
    },
    /// A distortion coefficient is NaN or infinite.
    #[error("distortion coefficient {name} is not finite ({value})")]
    BadDistortion {
        /// Coefficient name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A point lies on or behind the camera plane.
    #[error("point at depth z = {z} m is behind the camera")]
    BehindCamera {
        /// Depth (m).
        z: f64,
    },
    /// Undistortion did not converge (the distortion is not invertible there).
    #[error("undistortion of ({u}, {v}) px did not converge (residual {residual:e})")]
    UndistortDidNotConverge {
        /// Pixel x.
        u: f64,
        /// Pixel y.
        v: f64,
        /// Final residual in normalised units.
        residual: f64,
    },
}

/// OpenCV distortion coefficients, in the order of OpenCV's arrays: k1 k2 p1 p2 [k3 [k4 k5 k6
/// [s1 s2 s3 s4 [τx τy]]]]. The model (OpenCV's `projectPoints`): with r² = x² + y²,
///
///   x' = x·(1 + k1r² + k2r⁴ + k3r⁶)/(1 + k4r² + k5r⁴ + k6r⁶) + 2p1xy + p2(r² + 2x²) + s1r² + s2r⁴
///   y' = y·(…)/(…) + p1(r² + 2y²) + 2p2xy + s3r² + s4r⁴
///
/// then the tilted-sensor homography of τx, τy ([`tilt_matrix`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial numerator r².
    pub k1: f64,
    /// Radial numerator r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial numerator r⁶.
    pub k3: f64,
    /// Radial denominator r².
    pub k4: f64,
    /// Radial denominator r⁴.
    pub k5: f64,
    /// Radial denominator r⁶.
    pub k6: f64,
    /// Thin prism x, r².
    #[serde(default)]
    pub s1: f64,
    /// Thin prism x, r⁴.
    #[serde(default)]
    pub s2: f64,
    /// Thin prism y, r².
    #[serde(default)]
    pub s3: f64,
    /// Thin prism y, r⁴.
    #[serde(default)]
    pub s4: f64,
    /// Sensor tilt about x (rad).
    #[serde(default)]
    pub tau_x: f64,
    /// Sensor tilt about y (rad).
    #[serde(default)]
    pub tau_y: f64,
}

/// OpenCV's tilted-sensor matrices (`computeTiltProjectionMatrix`): with R = R_y(τy)·R_x(τx) and
/// P_z = [[R₂₂, 0, −R₀₂], [0, R₂₂, −R₁₂], [0, 0, 1]], the tilt T = P_z·R and its inverse Rᵀ·P_z⁻¹.
pub fn tilt_matrix(tau_x: f64, tau_y: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (sx, cx) = tau_x.sin_cos();
    let (sy, cy) = tau_y.sin_cos();
    let rot_x = Matrix3::new(1.0, 0.0, 0.0, 0.0, cx, sx, 0.0, -sx, cx);
    let rot_y = Matrix3::new(cy, 0.0, -sy, 0.0, 1.0, 0.0, sy, 0.0, cy);
    let r = rot_y * rot_x;
    let pz = Matrix3::new(r[(2, 2)], 0.0, -r[(0, 2)], 0.0, r[(2, 2)], -r[(1, 2)], 0.0, 0.0, 1.0);
    let inv_pz = pz.try_inverse().unwrap_or_else(Matrix3::identity);
    (pz * r, r.transpose() * inv_pz)
}

impl Distortion {
    /// From an OpenCV coefficient array of length 4, 5, 8, 12 or 14 (k1 k2 p1 p2 [k3 [k4 k5 k6
    /// [s1 s2 s3 s4 [τx τy]]]]).
    pub fn from_opencv(c: &[f64]) -> Option<Self> {
        let g = |i: usize| c.get(i).copied().unwrap_or(0.0);
        matches!(c.len(), 4 | 5 | 8 | 12 | 14).then(|| Self {
            k1: g(0),
            k2: g(1),
            p1: g(2),
            p2: g(3),
            k3: g(4),
            k4: g(5),
            k5: g(6),
            k6: g(7),
            s1: g(8),
            s2: g(9),
            s3: g(10),
            s4: g(11),
            tau_x: g(12),
            tau_y: g(13),
        })
    }

    /// The 14 coefficients in OpenCV's order.
    pub fn to_opencv(&self) -> [f64; 14] {
        [self.k1, self.k2, self.p1, self.p2, self.k3, self.k4, self.k5, self.k6, self.s1, self.s2, self.s3, self.s4, self.tau_x, self.tau_y]
    }

    fn check(&self) -> Result<(), CameraError> {
        let named = [
            ("k1", self.k1),
            ("k2", self.k2),
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
            ("k4", self.k4),
            ("k5", self.k5),
            ("k6", self.k6),
            ("s1", self.s1),
            ("s2", self.s2),
            ("s3", self.s3),
            ("s4", self.s4),
            ("tau_x", self.tau_x),
            ("tau_y", self.tau_y),
        ];
        match named.iter().find(|(_, v)| !v.is_finite()) {
            Some(&(name, value)) => Err(CameraError::BadDistortion { name, value }),
            None => Ok(()),
        }
    }

    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    /// Distorted normalised point and its 2×2 Jacobian w.r.t. the undistorted one.
    pub fn apply(&self, x: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let (xn, yn) = (x.x, x.y);
        let r2 = xn * xn + yn * yn;
        let num = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let den = 1.0 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6));
        let radial = num / den;
        let dnum = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dden = self.k4 + r2 * (2.0 * self.k5 + 3.0 * r2 * self.k6);
        let dradial_dr2 = (dnum * den - num * dden) / (den * den);
        let xd = xn * radial + 2.0 * self.p1 * xn * yn + self.p2 * (r2 + 2.0 * xn * xn) + r2 * (self.s1 + self.s2 * r2);
        let yd = yn * radial + self.p1 * (r2 + 2.0 * yn * yn) + 2.0 * self.p2 * xn * yn + r2 * (self.s3 + self.s4 * r2);
        // ∂r²/∂x = 2x, ∂r²/∂y = 2y; the thin prism's ∂/∂r² is s1 + 2s2r² (x) and s3 + 2s4r² (y).
        let (px, py) = (self.s1 + 2.0 * self.s2 * r2, self.s3 + 2.0 * self.s4 * r2);
        let j = Matrix2::new(
            radial + xn * dradial_dr2 * 2.0 * xn + 2.0 * self.p1 * yn + self.p2 * 6.0 * xn + px * 2.0 * xn,
            xn * dradial_dr2 * 2.0 * yn + 2.0 * self.p1 * xn + self.p2 * 2.0 * yn + px * 2.0 * yn,
            yn * dradial_dr2 * 2.0 * xn + self.p1 * 2.0 * xn + 2.0 * self.p2 * yn + py * 2.0 * xn,
            radial + yn * dradial_dr2 * 2.0 * yn + self.p1 * 6.0 * yn + 2.0 * self.p2 * xn + py * 2.0 * yn,
        );
        if self.tau_x == 0.0 && self.tau_y == 0.0 {
            return (Vector2::new(xd, yd), j);
        }
        // The tilt: (a, b, w) = T·(x', y', 1), out = (a/w, b/w).
        let (t, _) = tilt_matrix(self.tau_x, self.tau_y);
        let v = t * Vector3::new(xd, yd, 1.0);
        let out = Vector2::new(v.x / v.z, v.y / v.z);
        let jt = Matrix2::new(
            t[(0, 0)] - out.x * t[(2, 0)],
            t[(0, 1)] - out.x * t[(2, 1)],
            t[(1, 0)] - out.y * t[(2, 0)],
            t[(1, 1)] - out.y * t[(2, 1)],
        ) / v.z;
        (out, jt * j)
    }

    /// OpenCV's `undistortPoints` on a normalised distorted point, as it runs by default
    /// (`TermCriteria(MAX_ITER, 5, 0.01)`): untilt, then five fixed-point steps
    /// x ← (x_d − Δ(x))·(1 + k4r² + k5r⁴ + k6r⁶)/(1 + k1r² + k2r⁴ + k3r⁶), Δ the tangential and
    /// thin-prism terms; stops where that ratio turns negative and returns x_d there, as OpenCV
    /// does. Not converged where the distortion is strong: it is what the reference code uses.
    pub fn undistort_opencv(&self, xd: Vector2<f64>) -> Vector2<f64> {
        let mut x0 = xd;
        if self.tau_x != 0.0 || self.tau_y != 0.0 {
            let (_, inv) = tilt_matrix(self.tau_x, self.tau_y);
            let v = inv * Vector3::new(xd.x, xd.y, 1.0);
            let ip = if v.z != 0.0 { 1.0 / v.z } else { 1.0 };
            x0 = Vector2::new(v.x * ip, v.y * ip);
        }
        let (mut x, mut y) = (x0.x, x0.y);
        for _ in 0..5 {
            let r2 = x * x + y * y;
            let icdist = (1.0 + ((self.k6 * r2 + self.k5) * r2 + self.k4) * r2) / (1.0 + ((self.k3 * r2 + self.k2) * r2 + self.k1) * r2);
            if icdist < 0.0 {
                return xd;
            }
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x) + self.s1 * r2 + self.s2 * r2 * r2;
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y + self.s3 * r2 + self.s4 * r2 * r2;
            x = (x0.x - dx) * icdist;
            y = (x0.y - dy) * icdist;
        }
        Vector2::new(x, y)
    }
}

/// Pinhole intrinsics, image size and distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Distortion (zero for an undistorted pinhole).
    #[serde(default)]
    pub distortion: Distortion,
}

impl Camera {
    /// A validated camera.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32, distortion: Distortion) -> Result<Self, CameraError> {
        let ok = fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite() && width > 0 && height > 0;
        if !ok {
            return Err(CameraError::DegenerateIntrinsics { fx, fy, cx, cy, width, height });
        }
        distortion.check()?;
        Ok(Self { fx, fy, cx, cy, width, height, distortion })
    }

    /// From a row-major 3×3 K ([[fx, 0, cx], [0, fy, cy], `[0, 0, 1]`]).
    pub fn from_k(k: [[f64; 3]; 3], width: u32, height: u32, distortion: Distortion) -> Result<Self, CameraError> {
        Self::new(k[0][0], k[1][1], k[0][2], k[1][2], width, height, distortion)
    }

    /// The same intrinsics without distortion.
    pub fn pinhole(&self) -> Self {
        Self { distortion: Distortion::default(), ..*self }
    }

    /// Pixel of a camera-frame point (m). Errors for z ≤ [`MIN_DEPTH_M`].
    pub fn project(&self, p: &Vector3<f64>) -> Result<Vector2<f64>, CameraError> {
        self.project_with_jacobian(p).map(|(uv, _)| uv)
    }

    /// Pixel and ∂(u, v)/∂(X, Y, Z) (2×3, px per m).
    pub fn project_with_jacobian(&self, p: &Vector3<f64>) -> Result<(Vector2<f64>, Matrix2x3<f64>), CameraError> {
        if p.z.is_nan() || p.z <= MIN_DEPTH_M {
            return Err(CameraError::BehindCamera { z: p.z });
        }
        let iz = 1.0 / p.z;
        let xn = Vector2::new(p.x * iz, p.y * iz);
        // ∂x'/∂P = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]].
        let dn = Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz);
        let (xd, jd) = if self.distortion.is_zero() { (xn, Matrix2::identity()) } else { self.distortion.apply(xn) };
        let f = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        let uv = Vector2::new(self.fx * xd.x + self.cx, self.fy * xd.y + self.cy);
        Ok((uv, f * jd * dn))
    }

    /// Undistorted pixel (in this camera's pinhole) of a raw, distorted pixel: solves
    /// distort(x) = x_d for the normalised point by Newton's method from x = x_d.
    pub fn undistort_pixel(&self, uv: Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        let xd = Vector2::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy);
        let x = self.undistort_normalised(xd).map_err(|residual| CameraError::UndistortDidNotConverge { u: uv.x, v: uv.y, residual })?;
        Ok(Vector2::new(self.fx * x.x + self.cx, self.fy * x.y + self.cy))
    }

    /// Undistorted normalised point; Err(residual) when Newton fails.
    pub fn undistort_normalised(&self, xd: Vector2<f64>) -> Result<Vector2<f64>, f64> {
        if self.distortion.is_zero() {
            return Ok(xd);
        }
        let mut x = xd;
        let mut residual = f64::INFINITY;
        for _ in 0..UNDISTORT_MAX_ITERS {
            let (d, j) = self.distortion.apply(x);
            let r = d - xd;
            residual = r.norm();
            if residual < UNDISTORT_TOL {
                return Ok(x);
            }
            let Some(inv) = j.try_inverse() else {
                return Err(residual);
            };
            x -= inv * r;
            if !x.x.is_finite() || !x.y.is_finite() {
                return Err(residual);
            }
        }
        if residual < 1e-10 {
            Ok(x)
        } else {
            Err(residual)
        }
    }

    /// Pinhole pixel of a camera-frame point, ignoring distortion (the undistorted event
    /// image), as plain arrays for the per-vertex loops: (u, v) = (fx X/Z + cx, fy Y/Z + cy). The
    /// caller keeps Z > 0.
    #[inline]
    pub fn pinhole_project(&self, x: &[f64; 3]) -> [f64; 2] {
        let iz = 1.0 / x[2];
        [self.fx * x[0] * iz + self.cx, self.fy * x[1] * iz + self.cy]
    }

    /// [`Camera::pinhole_project`] and its Jacobian ∂(u, v)/∂(X, Y, Z) (2×3, rows u, v).
    #[inline]
    pub fn pinhole_project_with_jacobian(&self, x: &[f64; 3]) -> ([f64; 2], [[f64; 3]; 2]) {
        let iz = 1.0 / x[2];
        let (u, v) = (x[0] * iz, x[1] * iz);
        ([self.fx * u + self.cx, self.fy * v + self.cy], [[self.fx * iz, 0.0, -self.fx * u * iz], [0.0, self.fy * iz, -self.fy * v * iz]])
    }

    /// Whether a pixel lies in the image ([−½, W − ½) × [−½, H − ½), integer centres).
    pub fn contains(&self, uv: &Vector2<f64>) -> bool {
        uv.x >= -0.5 && uv.y >= -0.5 && uv.x < self.width as f64 - 0.5 && uv.y < self.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hand_model::testing::central;

    /// A DAVIS346-like camera with realistic, fairly strong distortion, every one of OpenCV's 14
    /// coefficients non-zero (thin prism and sensor tilt included).
    fn cam() -> Camera {
        let d = Distortion {
            k1: -0.35,
            k2: 0.18,
            p1: 1.2e-3,
            p2: -8e-4,
            k3: -0.04,
            k4: 0.02,
            k5: -0.01,
            k6: 0.005,
            s1: 2e-3,
            s2: -1e-3,
            s3: -1.5e-3,
            s4: 5e-4,
            tau_x: 0.01,
            tau_y: -0.008,
        };
        Camera::new(260.0, 259.0, 172.5, 131.0, 346, 260, d).unwrap()
    }

    #[test]
    fn pinhole_projection_by_hand() {
        let c = Camera::new(100.0, 200.0, 50.0, 40.0, 100, 80, Distortion::default()).unwrap();
        let uv = c.project(&Vector3::new(0.1, -0.2, 2.0)).unwrap();
        assert!((uv - Vector2::new(55.0, 20.0)).norm() < 1e-12);
    }

    #[test]
    fn pinhole_helpers_equal_the_general_projection_without_distortion() {
        let c = cam().pinhole();
        for p in [[0.0, 0.0, 0.5], [0.1, -0.05, 0.4], [-0.12, 0.09, 0.35]] {
            let (uv, j) = c.project_with_jacobian(&Vector3::from(p)).unwrap();
            let (uv2, j2) = c.pinhole_project_with_jacobian(&p);
            assert_eq!(c.pinhole_project(&p), uv2);
            for r in 0..2 {
                assert!((uv[r] - uv2[r]).abs() < 1e-12);
                for k in 0..3 {
                    assert!((j[(r, k)] - j2[r][k]).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn projection_jacobian_matches_central_differences() {
        // h = 1e-7 m on points at 0.3–1 m: truncation ≈ h²|∂³π| ~ 1e-10 px, rounding
        // ≈ ε·500 px/h ≈ 1e-6 px/m; bound 1e-4 px/m against entries of order 300–1000 px/m.
        let c = cam();
        let mut worst = 0.0f64;
        for (i, p) in [[0.0, 0.0, 0.5], [0.1, -0.05, 0.4], [-0.12, 0.09, 0.35], [0.2, 0.15, 1.0]].iter().enumerate() {
            let p = Vector3::from(*p);
            let (_, j) = c.project_with_jacobian(&p).unwrap();
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = 1.0;
                let fd = central(|s| c.project(&(p + s * e)).unwrap(), 1e-7);
                let err = (fd - j.column(k)).norm();
                worst = worst.max(err / j.norm());
                assert!(err < 1e-4, "point {i} axis {k}: {err}");
            }
        }
        eprintln!("projection Jacobian: max relative error {worst:.2e}");
    }

    #[test]
    fn undistortion_inverts_distortion() {
        let c = cam();
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.45, 0.35), (0.5, 0.4)] {
            let p = Vector3::new(x, y, 1.0);
            let raw = c.project(&p).unwrap();
            let und = c.undistort_pixel(raw).unwrap();
            let ideal = c.pinhole().project(&p).unwrap();
            assert!((und - ideal).norm() < 1e-8, "({x}, {y}): {und} vs {ideal}");
        }
    }

    /// [`Distortion::undistort_opencv`] against OpenCV's `cv2.undistortPoints` (P = K_new) on
    /// the pixels of a 346 × 260 sensor, for 5, 8, 12 and 14 coefficients
    /// (`tests/fixtures/opencv/make_undistort_points.py` wrote the fixture): ≤ 0.01 px. The
    /// same through an event stream: one event per pixel, undistorted
    /// ([`crate::events::Undistorter`]) and then mirrored about a cx that is no whole or half
    /// pixel, its positions (pixel + sub-pixel offset) equal OpenCV's and their mirror images to
    /// ≤ 0.01 px, and every pixel whose nearest undistorted pixel is inside the image is kept.
    #[test]
    fn undistortion_equals_opencv_undistort_points() {
        use hand_model::io::ArrayData;
        let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/opencv/undistort_points.npz")).unwrap();
        let npz = hand_model::io::npz::decode(&bytes).unwrap();
        let get = |k: String| match &npz.arrays[&k].data {
            ArrayData::Float(v) => v.clone(),
            ArrayData::Int(v) => v.iter().map(|&x| x as f64).collect(),
        };
        for case in ["davis5", "rational8", "prism12", "tilted14"] {
            let (k_old, dist, k_new) = (get(format!("{case}.K_old")), get(format!("{case}.dist")), get(format!("{case}.K_new")));
            let (step, und) = (get(format!("{case}.step"))[0] as usize, get(format!("{case}.und")));
            let d = Distortion::from_opencv(&dist).unwrap();
            let mut worst = 0.0f64;
            let mut i = 0;
            for v in (0..260).step_by(step) {
                for u in (0..346).step_by(step) {
                    let xd = Vector2::new((u as f64 - k_old[2]) / k_old[0], (v as f64 - k_old[5]) / k_old[4]);
                    let x = d.undistort_opencv(xd);
                    let uv = [k_new[0] * x.x + k_new[2], k_new[4] * x.y + k_new[5]];
                    worst = worst.max((uv[0] - und[2 * i]).abs()).max((uv[1] - und[2 * i + 1]).abs());
                    i += 1;
                }
            }
            assert_eq!(2 * i, und.len(), "{case}");
            assert!(worst <= 0.01, "{case}: {worst} px from OpenCV");
            // Through a stream: event k (time k) at the fixture's k-th pixel.
            let mut raw = crate::events::EventStream::new(346, 260);
            for v in (0..260u16).step_by(step) {
                for u in (0..346u16).step_by(step) {
                    raw.push(raw.len() as i64, u, v, true);
                }
            }
            let raw_cam = Camera::new(k_old[0], k_old[4], k_old[2], k_old[5], 346, 260, d).unwrap();
            let new_cam = Camera::new(k_new[0], k_new[4], k_new[2], k_new[5], 346, 260, Distortion::default()).unwrap();
            let s = crate::events::Undistorter::new(&raw_cam, &new_cam).unwrap().apply(&raw, &new_cam);
            s.validate().unwrap();
            let inside = (0..i)
                .filter(|&k| {
                    und[2 * k].round() >= 0.0
                        && und[2 * k + 1].round() >= 0.0
                        && und[2 * k].round() < 346.0
                        && und[2 * k + 1].round() < 260.0
                })
                .count();
            assert_eq!(s.len(), inside, "{case}: the pixels kept");
            assert!(!s.sub.is_empty(), "{case}: sub-pixel offsets kept");
            let cx = 171.37;
            let m = s.mirrored_x(cx);
            let (mut worst_stream, mut worst_mirror, mut j) = (0.0f64, 0.0f64, 0);
            for e in 0..s.len() {
                let k = s.t[e] as usize;
                let pos = [s.x[e] as f64 + s.sub[e][0] as f64, s.y[e] as f64 + s.sub[e][1] as f64];
                worst_stream = worst_stream.max((pos[0] - und[2 * k]).abs()).max((pos[1] - und[2 * k + 1]).abs());
                if m.t.get(j) == Some(&s.t[e]) {
                    let mx = m.x[j] as f64 + m.sub[j][0] as f64;
                    worst_mirror = worst_mirror.max((mx - (2.0 * cx - und[2 * k])).abs());
                    assert_eq!((m.y[j], m.sub[j][1]), (s.y[e], s.sub[e][1]));
                    j += 1;
                }
            }
            assert_eq!(j, m.len(), "{case}: every mirrored event checked");
            assert!(worst_stream <= 0.01 && worst_mirror <= 0.01, "{case}: stream {worst_stream}, mirrored {worst_mirror} px from OpenCV");
            eprintln!(
                "{case}: {} coefficients, {i} pixels, worst {worst:.2e} px from OpenCV; as events {worst_stream:.2e}, mirrored {worst_mirror:.2e}",
                dist.len()
            );
        }
    }

    #[test]
    fn degenerate_inputs_are_typed_errors() {
        assert!(matches!(Camera::new(0.0, 1.0, 0.0, 0.0, 10, 10, Distortion::default()), Err(CameraError::DegenerateIntrinsics { .. })));
        assert!(matches!(
            Camera::new(1.0, f64::NAN, 0.0, 0.0, 10, 10, Distortion::default()),
            Err(CameraError::DegenerateIntrinsics { .. })
        ));
        assert!(matches!(Camera::new(1.0, 1.0, 0.0, 0.0, 0, 10, Distortion::default()), Err(CameraError::DegenerateIntrinsics { .. })));
        let d = Distortion { k2: f64::INFINITY, ..Default::default() };
        assert!(matches!(Camera::new(1.0, 1.0, 0.0, 0.0, 10, 10, d), Err(CameraError::BadDistortion { name: "k2", .. })));
        assert!(matches!(cam().project(&Vector3::new(0.0, 0.0, -1.0)), Err(CameraError::BehindCamera { .. })));
        assert!(matches!(cam().project(&Vector3::new(0.0, 0.0, 0.0)), Err(CameraError::BehindCamera { .. })));
        assert!(Distortion::from_opencv(&[0.1, 0.2, 0.0]).is_none());
        assert!(Distortion::from_opencv(&[0.0; 13]).is_none());
        let all: Vec<f64> = (1..=14).map(|i| i as f64 * 0.01).collect();
        assert_eq!(Distortion::from_opencv(&all).map(|d| d.to_opencv().to_vec()), Some(all.clone()));
        assert_eq!(Distortion::from_opencv(&all[..12]).map(|d| (d.s4, d.tau_x)), Some((0.12, 0.0)));
        assert_eq!(Distortion::from_opencv(&[0.1, 0.2, 0.3, 0.4, 0.5]).map(|d| d.k3), Some(0.5));
    }
}
