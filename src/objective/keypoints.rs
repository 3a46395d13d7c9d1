//! The keypoint term: absolute evidence of where the hand's 21 keypoints are at t₁, from a
//! detector (the keypoint network, [`crate::flownet::keynet`]) that gives each keypoint k_j in
//! sensor px with its σ_j. A robust reprojection error weighted by the confidence:
//!
//! L = (1/21) Σ_j ρ(‖π(K_j(φ₁)) − k_j‖² / σ_j²),  ρ(s) = τ² ln(1 + s/τ²) (Cauchy, τ in σ),
//!
//! with K_j the model's keypoints (MANO-native order). It reads φ₁ alone: ∂L/∂φ₀ = 0, and
//! ∂L/∂φ₁ = (2/21) Σ_j ρ′(s_j) (π_j − k_j)ᵀ/σ_j² ∂π_j/∂φ₁, ρ′(s) = 1/(1 + s/τ²). Detections
//! with root-relative depths d_j (σ_{d,j}) add (1/21) Σ_{j≥1} ρ((z_j − z_0 − d_j)²/σ_{d,j}²), z
//! the keypoints' camera-frame depth.

use hand_model::{HandJacobian, HandModel, HandOutput, HandParams, KeypointOrder, NUM_KEYPOINTS, NUM_PARAMS};

use super::Term;
use crate::camera::Camera;

/// Detected keypoints of one window's end (native order).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detections {
    /// k_j, sensor px.
    pub uv: [[f64; 2]; NUM_KEYPOINTS],
    /// σ_j, sensor px (per axis).
    pub sigma: [f64; NUM_KEYPOINTS],
    /// Root-relative depths z_j − z_0 (m) with their σ (m), if the detector gives them.
    #[serde(default)]
    pub depth: Option<([f64; NUM_KEYPOINTS], [f64; NUM_KEYPOINTS])>,
}

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointConfig {
    /// τ of the Cauchy kernel, in units of each keypoint's σ.
    pub tau: f64,
    /// σ_j is floored at this many sensor px (a detector's over-confident keypoint cannot
    /// outweigh the others).
    pub sigma_min_px: f64,
    /// σ_{d,j} is floored at this many mm.
    pub sigma_min_depth_mm: f64,
    /// Read the detected root-relative depths (false: the 2-D keypoints alone).
    pub depth: bool,
}

impl Default for KeypointConfig {
    fn default() -> Self {
        Self { tau: 2.0, sigma_min_px: 1.5, sigma_min_depth_mm: 3.0, depth: true }
    }
}

/// ρ(s) and ρ′(s).
fn cauchy(s: f64, tau: f64) -> (f64, f64) {
    let t2 = tau * tau;
    (t2 * (1.0 + s / t2).ln(), 1.0 / (1.0 + s / t2))
}

/// Keypoint j's projection, σ_j and the rows ∂π/∂φ₁ from the keypoint Jacobian `jk`
/// (`[21·3][61]`, native order).
fn projected(cam: &Camera, k: &[f64; 3], jk: &[f64], j: usize) -> ([f64; 2], [[f64; NUM_PARAMS]; 2]) {
    let (p, jc) = cam.pinhole_project_with_jacobian(k);
    let rows = &jk[3 * NUM_PARAMS * j..][..3 * NUM_PARAMS];
    (p, std::array::from_fn(|d| std::array::from_fn(|c| (0..3).map(|a| jc[d][a] * rows[a * NUM_PARAMS + c]).sum())))
}

/// One residual of L: its components r (2 for a keypoint's reprojection, 1 for a depth; unused
/// ones 0), σ² and ∂r/∂φ₁ per component.
struct Residual {
    r: [f64; 2],
    s2: f64,
    rows: [[f64; NUM_PARAMS]; 2],
    dims: usize,
}

/// Calls `f` on each residual of L at φ₁ (`out`, `jac`): each keypoint in front of the camera,
/// then each root-relative depth (j ≥ 1) when the detections have them and `cfg.depth`.
fn for_each_residual(
    cam: &Camera,
    (out, jac): (&HandOutput, &HandJacobian),
    det: &Detections,
    cfg: &KeypointConfig,
    mut f: impl FnMut(&Residual),
) {
    let kp = out.keypoints(KeypointOrder::Native);
    let jk = jac.keypoints(&out.fingertip_ids, KeypointOrder::Native);
    for j in 0..NUM_KEYPOINTS {
        if kp[j][2] <= 1e-6 {
            continue;
        }
        let (p, rows) = projected(cam, &kp[j], &jk, j);
        let s2 = det.sigma[j].max(cfg.sigma_min_px).powi(2);
        f(&Residual { r: [p[0] - det.uv[j][0], p[1] - det.uv[j][1]], s2, rows, dims: 2 });
    }
    if let Some((dz, sz)) = det.depth.filter(|_| cfg.depth) {
        let zrow = |j: usize| &jk[3 * NUM_PARAMS * j + 2 * NUM_PARAMS..][..NUM_PARAMS];
        for j in 1..NUM_KEYPOINTS {
            let s2 = sz[j].max(1e-3 * cfg.sigma_min_depth_mm).powi(2);
            let (a, b) = (zrow(j), zrow(0));
            let rows = [std::array::from_fn(|c| a[c] - b[c]), [0.0; NUM_PARAMS]];
            f(&Residual { r: [kp[j][2] - kp[0][2] - dz[j], 0.0], s2, rows, dims: 1 });
        }
    }
}

/// L and ∂L/∂φ₁ at φ₁ from its forward pass and Jacobian (`out`, `jac`).
pub fn keypoint_loss_from(cam: &Camera, fwd: (&HandOutput, &HandJacobian), det: &Detections, cfg: &KeypointConfig) -> Term {
    let w = 1.0 / NUM_KEYPOINTS as f64;
    let (mut loss, mut g) = (0.0, [0.0; NUM_PARAMS]);
    for_each_residual(cam, fwd, det, cfg, |e| {
        let (v, dv) = cauchy((e.r[0] * e.r[0] + e.r[1] * e.r[1]) / e.s2, cfg.tau);
        loss += w * v;
        let f = w * dv * 2.0 / e.s2;
        for (r, row) in e.r.iter().zip(&e.rows).take(e.dims) {
            for c in 0..NUM_PARAMS {
                g[c] += f * r * row[c];
            }
        }
    });
    Term::of_phi1(loss, g)
}

/// L and ∂L/∂φ₁ at `p1`.
pub fn keypoint_loss(model: &HandModel, cam: &Camera, p1: &HandParams, det: &Detections, cfg: &KeypointConfig) -> Term {
    let (out, jac) = model.forward_with_jacobian(p1);
    keypoint_loss_from(cam, (&out, &jac), det, cfg)
}

/// The Gauss–Newton rows of L at φ₁ (ρ″ dropped, the iteratively reweighted form): ∂²L/∂φ₁² ≈
/// 2 Σ rowᵀrow with row = sqrt(ρ′/21)/σ_j ∂π_a/∂φ₁ per keypoint j and axis a.
pub fn keypoint_rows(cam: &Camera, fwd: (&HandOutput, &HandJacobian), det: &Detections, cfg: &KeypointConfig) -> Vec<[f64; NUM_PARAMS]> {
    let mut rows = Vec::with_capacity(3 * NUM_KEYPOINTS);
    for_each_residual(cam, fwd, det, cfg, |e| {
        let s = (cauchy((e.r[0] * e.r[0] + e.r[1] * e.r[1]) / e.s2, cfg.tau).1 / (NUM_KEYPOINTS as f64 * e.s2)).sqrt();
        rows.extend(e.rows[..e.dims].iter().map(|r| r.map(|x| s * x)));
    });
    rows
}

/// The detections a perfect detector would give at φ (for tests and the oracle study): the
/// projected keypoints, each with σ `sigma_px`.
pub fn exact_detections(model: &HandModel, cam: &Camera, p: &HandParams, sigma_px: f64) -> Detections {
    let kp = model.forward(p).keypoints(KeypointOrder::Native);
    Detections { uv: kp.map(|k| cam.pinhole_project(&k)), sigma: [sigma_px; NUM_KEYPOINTS], depth: None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{davis346, Gesture, Motion};
    use hand_model::testing::central;

    #[test]
    fn the_keypoint_gradient_matches_central_differences() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let motion = Motion::new(&model, Gesture::Grab, 1.0, 0.4, 0.5, 2);
        let mut det = exact_detections(&model, &cam, &motion.params_at(0.3), 2.0);
        // Some keypoints far off (the kernel's tail), different σ.
        det.uv[3][0] += 25.0;
        det.sigma[7] = 4.0;
        let cfg = KeypointConfig::default();
        let p1 = motion.params_at(0.25);
        let kp = model.forward(&motion.params_at(0.3)).keypoints(KeypointOrder::Native);
        det.depth = Some((
            std::array::from_fn(|j| kp[j][2] - kp[0][2] + 0.002 * (j % 3) as f64),
            std::array::from_fn(|j| 0.01 + 0.001 * (j % 4) as f64),
        ));
        let t = keypoint_loss(&model, &cam, &p1, &det, &cfg);
        let x = p1.to_vec();
        let f = |y: &[f64]| keypoint_loss(&model, &cam, &HandParams::try_from_slice(y).unwrap(), &det, &cfg).loss;
        let fd: Vec<f64> = (0..NUM_PARAMS)
            .map(|k| {
                central(
                    |h| {
                        let mut y = x.clone();
                        y[k] += h;
                        f(&y)
                    },
                    1e-6,
                )
            })
            .collect();
        let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(scale > 0.0);
        for (k, (a, b)) in t.d_phi1.iter().zip(&fd).enumerate() {
            assert!((a - b).abs() <= 1e-6 * scale, "param {k}: {a} vs {b}");
        }
        assert_eq!(t.d_phi0, [0.0; NUM_PARAMS]);
        // The truth scores zero, a shifted pose more.
        let at_truth =
            keypoint_loss(&model, &cam, &motion.params_at(0.3), &exact_detections(&model, &cam, &motion.params_at(0.3), 2.0), &cfg);
        assert!(at_truth.loss.abs() < 1e-18 && t.loss > 0.01, "{} {}", at_truth.loss, t.loss);
    }

    #[test]
    fn the_keypoint_rows_give_the_gauss_newton_step_to_the_truth() {
        // Inside the kernel's core (ρ′ ≈ 1), one Gauss–Newton step on the rows from a 3-mm
        // shift lands close to the pose that made the detections.
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.4, 0.5, 4);
        let truth = motion.params_at(0.2);
        let det = exact_detections(&model, &cam, &truth, 50.0);
        let cfg = KeypointConfig { tau: 100.0, ..KeypointConfig::default() };
        let mut p = truth;
        p.trans[0] += 0.003;
        p.trans[1] -= 0.002;
        let (out, jac) = model.forward_with_jacobian(&p);
        let rows = keypoint_rows(&cam, (&out, &jac), &det, &cfg);
        let g = keypoint_loss_from(&cam, (&out, &jac), &det, &cfg).d_phi1;
        // Solve (2 Σ rowᵀrow + μI) δ = −g on the translation alone (3 unknowns).
        let tr = hand_model::params::TRANS;
        let mut h = nalgebra::Matrix3::<f64>::zeros();
        for r in &rows {
            for a in 0..3 {
                for b in 0..3 {
                    h[(a, b)] += 2.0 * r[tr + a] * r[tr + b];
                }
            }
        }
        let rhs = nalgebra::Vector3::new(-g[tr], -g[tr + 1], -g[tr + 2]);
        let d = h.lu().solve(&rhs).unwrap();
        let moved = [p.trans[0] + d[0] - truth.trans[0], p.trans[1] + d[1] - truth.trans[1], p.trans[2] + d[2] - truth.trans[2]];
        let err = moved.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(err < 2e-4, "{err} m after one step (from 3.6 mm)");
    }
}
