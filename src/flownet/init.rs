//! Flow → pose: the parameters φ₁ at a window's end whose mesh flow from φ₀ (the previous
//! frame) matches a given flow field (the FlowNet's prediction), by Levenberg–Marquardt with the
//! analytic mesh-flow Jacobian ([`MeshFlow::jacobian_phi1`]).
//!
//! Residuals, at the pixels x both the mesh flow and the given field cover (every `stride`-th,
//! at most `max_pixels`): r(x) = F(φ₀, φ₁)(x) − F̂(x), px per window. Step: (JᵀJ + λ·D + μ·S⁻²) δ
//! = −Jᵀr − μ·S⁻²(φ₁ − φ₀), D = diag(JᵀJ), S the parameter scales
//! ([`crate::solve::parameter_scales`]) and μ a weak prior towards φ₀ for what the flow does
//! not see; the shape is held at φ₀'s, the articulation is clamped into the anatomical limits.
//! A step is kept when the mean squared residual (over the pixels covered at the new φ₁) plus
//! the prior falls; λ is divided by 3 after a kept step and multiplied by 4 otherwise.

use hand_model::params::BETAS;
use hand_model::{HandModel, HandParams};
use nalgebra::{DMatrix, DVector};

use crate::camera::Camera;
use crate::flow::mesh::{MeshFlow, MeshFlowConfig};
use crate::flow::FlowField;
use crate::solve::problem::Bounds;

/// Settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlowInitConfig {
    /// Most LM iterations.
    pub iterations: usize,
    /// Initial λ.
    pub damping: f64,
    /// Weight μ of the prior towards φ₀ (per pixel residual, in scale units).
    pub prior: f64,
    /// Use every n-th jointly covered pixel.
    pub stride: usize,
    /// At most this many residual pixels.
    pub max_pixels: usize,
    /// Stop when the relative decrease of the cost falls below this.
    pub tol: f64,
}

impl Default for FlowInitConfig {
    fn default() -> Self {
        Self { iterations: 12, damping: 1e-3, prior: 0.1, stride: 2, max_pixels: 500, tol: 1e-4 }
    }
}

/// What the initialiser found.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowInit {
    /// φ₁.
    pub params: HandParams,
    /// LM iterations run.
    pub iterations: usize,
    /// RMS flow residual (px per window) at φ₀ and at the result.
    pub rms: [f64; 2],
}

/// Free parameters: translation, global rotation and articulation (shape held).
const FREE: usize = BETAS;

/// Pixels covered by both `mf` and `target` (every `stride`-th, capped).
fn pixels(mf: &MeshFlow, target: &FlowField, cfg: &FlowInitConfig) -> Vec<u32> {
    let all: Vec<u32> =
        mf.field().covered.iter().zip(&target.covered).enumerate().filter(|(_, (a, b))| **a && **b).map(|(k, _)| k as u32).collect();
    let stride = cfg.stride.max(1).max(all.len().div_ceil(cfg.max_pixels.max(1)));
    all.into_iter().step_by(stride).collect()
}

/// Mean squared residual over the jointly covered pixels and the prior, at `mf`.
fn cost(mf: &MeshFlow, target: &FlowField, px: &[u32], phi: &[f64], phi0: &[f64], scales: &[f64], mu: f64) -> f64 {
    if px.is_empty() {
        return f64::INFINITY;
    }
    let data: f64 = px
        .iter()
        .map(|&p| {
            let (a, b) = (mf.field().flow[p as usize], target.flow[p as usize]);
            (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
        })
        .sum::<f64>()
        / px.len() as f64;
    data + mu * (0..FREE).map(|i| ((phi[i] - phi0[i]) / scales[i]).powi(2)).sum::<f64>()
}

/// φ₁ from φ₀ and the flow `target` (sensor px per window, with its covered pixels).
pub fn pose_from_flow(
    model: &HandModel,
    cam: &Camera,
    p0: &HandParams,
    target: &FlowField,
    flow_cfg: &MeshFlowConfig,
    cfg: &FlowInitConfig,
) -> FlowInit {
    let scales = crate::solve::parameter_scales();
    let bounds = Bounds::anatomical(model, p0, f64::INFINITY, f64::INFINITY, true);
    let phi0 = p0.to_vec();
    let mut phi = phi0.clone();
    let mut mf = MeshFlow::compute(model, cam, p0, p0, flow_cfg);
    let mut px = pixels(&mf, target, cfg);
    let mut c = cost(&mf, target, &px, &phi, &phi0, &scales, cfg.prior);
    let rms0 = c.sqrt();
    let mut lambda = cfg.damping;
    let mut iterations = 0;
    let mut trial = MeshFlow::default();
    while iterations < cfg.iterations && !px.is_empty() {
        iterations += 1;
        let jac = mf.jacobian_phi1(model, &px);
        let n = px.len() as f64;
        let mut jtj = DMatrix::<f64>::zeros(FREE, FREE);
        let mut jtr = DVector::<f64>::zeros(FREE);
        for (j, &p) in jac.iter().zip(&px) {
            let (a, b) = (mf.field().flow[p as usize], target.flow[p as usize]);
            let r = [a[0] - b[0], a[1] - b[1]];
            for (ja, ra) in j.iter().zip(r) {
                for u in 0..FREE {
                    jtr[u] += ja[u] * ra / n;
                    for v in u..FREE {
                        jtj[(u, v)] += ja[u] * ja[v] / n;
                    }
                }
            }
        }
        for u in 0..FREE {
            for v in 0..u {
                jtj[(u, v)] = jtj[(v, u)];
            }
            let s2 = 1.0 / (scales[u] * scales[u]);
            jtr[u] += cfg.prior * s2 * (phi[u] - phi0[u]);
            jtj[(u, u)] += cfg.prior * s2;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for u in 0..FREE {
                a[(u, u)] += lambda * jtj[(u, u)].max(1e-12);
            }
            let Some(delta) = a.cholesky().map(|ch| ch.solve(&(-&jtr))) else {
                lambda *= 4.0;
                continue;
            };
            let mut cand = phi.clone();
            for u in 0..FREE {
                cand[u] += delta[u];
            }
            let cand = bounds.clamp(&cand);
            let Ok(p1) = HandParams::try_from_slice(&cand) else { break };
            trial.compute_into(model, cam, p0, &p1, flow_cfg);
            let tpx = pixels(&trial, target, cfg);
            let tc = cost(&trial, target, &tpx, &cand, &phi0, &scales, cfg.prior);
            if tc < c {
                let rel = (c - tc) / c.max(1e-300);
                std::mem::swap(&mut mf, &mut trial);
                phi = cand;
                px = tpx;
                c = tc;
                lambda = (lambda / 3.0).max(1e-9);
                improved = rel > cfg.tol;
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    let params = HandParams::try_from_slice(&phi).unwrap_or(*p0);
    FlowInit { params, iterations, rms: [rms0, c.sqrt()] }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{davis346, Gesture, Motion};

    /// Given the exact mesh flow of a known motion, the initialiser recovers the window's end:
    /// keypoint error ≤ 25 % of holding φ₀, flow residual ≤ 10 % of the start's. The prior is
    /// set weak (10⁻³): it is there for noisy predicted flows (the default 0.1 was chosen on the
    /// FlowNet's, docs/RESULTS.md), and exact flow needs none.
    #[test]
    fn recovers_a_known_motion_from_exact_mesh_flow() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let cfg = MeshFlowConfig::default();
        for (gesture, t) in [(Gesture::SwipeLeft, 0.2), (Gesture::Grab, 0.15), (Gesture::RotateZ, 0.1)] {
            let motion = Motion::new(&model, gesture, 1.0, 0.45, 1.0, 4);
            let (p0, p1) = (motion.params_at(t), motion.params_at(t + 0.0667));
            let exact = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg).into_field();
            let got = pose_from_flow(&model, &cam, &p0, &exact, &cfg, &FlowInitConfig { prior: 1e-3, ..FlowInitConfig::default() });
            // Mean 3-D joint distance in the camera frame (absolute: the motion includes translation).
            let err = |p: &HandParams| {
                let (a, b) = (model.forward(p).joints, model.forward(&p1).joints);
                a.iter().zip(&b).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()).sum::<f64>()
                    / a.len() as f64
            };
            let (held, found) = (err(&p0), err(&got.params));
            eprintln!("{gesture:?}: held {:.2} mm, found {:.2} mm, rms {:?}, {} it", held * 1e3, found * 1e3, got.rms, got.iterations);
            assert!(found <= 0.25 * held, "{gesture:?}: {found} vs {held}");
            assert!(got.rms[1] <= 0.1 * got.rms[0], "{gesture:?}: {:?}", got.rms);
        }
    }
}
