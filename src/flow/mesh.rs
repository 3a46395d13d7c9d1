//! Mesh flow (REFERENCE.md §4) and its adjoint w.r.t. both frames' parameters.
//!
//! For samples c_0 < … < c_L = 1 between φ₀ and φ₁ ([`crate::interp`]): meshes X_k = forward(φ(c_k)),
//! projected vertices P_k = π(X_k) (pinhole, the undistorted event image); vertex image speeds
//! S_k = (P_L − P_k)/(1 − c_k) px per window for k < L, S_L = S_{L−1}; per sample the rasterised
//! front triangle and barycentrics b give F_k(x) = Σ_j b_j S_k[v_j]; the mesh flow is
//! F(x) = Σ_k m_k(x) F_k(x) / Σ_k m_k(x), m_k = 1 where mesh k covers x; 0 off the hand.
//!
//! Frozen within one evaluation (DESIGN.md): coverage, triangle ids and barycentrics. The
//! adjoint differentiates F through S only: ∂L/∂S_k[v] = Σ_x (m_k b_j / M)(x) ∂L/∂F(x);
//! S → P_L, P_k; P → X by the projection Jacobian; X → φ(c_k) by the hand model's
//! vertex–Jacobian product; φ(c_k) → (φ₀, φ₁) by the interpolation's.

use hand_model::{HandJacobian, HandModel, HandOutput, HandParams, NUM_PARAMS};

use super::FlowField;
use crate::camera::Camera;
use crate::interp::{interpolate_with_jacobian, InterpJacobian, RotationSpace};
use crate::raster::{rasterize_into, Raster};

/// Settings.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshFlowConfig {
    /// Samples c_k, ascending, ending at 1 (default: the paper's K = 4, i.e. 5 meshes).
    pub samples: Vec<f64>,
    /// What the slerp interpolates.
    pub space: RotationSpace,
}

impl Default for MeshFlowConfig {
    fn default() -> Self {
        Self { samples: crate::interp::samples_paper(4), space: RotationSpace::Full }
    }
}

/// One sample's state, kept for the adjoint.
#[derive(Debug, Clone)]
struct Sample {
    c: f64,
    interp: InterpJacobian,
    vertices: Vec<[f64; 3]>,
    jacobian: HandJacobian,
    raster: Raster,
}

/// Mesh flow with everything its adjoint needs.
#[derive(Debug, Clone)]
pub struct MeshFlow {
    /// The flow field.
    pub field: FlowField,
    samples: Vec<Sample>,
    /// S_k per sample and vertex.
    speeds: Vec<Vec<[f64; 2]>>,
    /// Σ_k m_k per pixel.
    count: Vec<u16>,
    camera: Camera,
}

impl MeshFlow {
    /// Computes the mesh flow of the window from φ₀ to φ₁.
    pub fn compute(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig) -> Self {
        let mut samples = Vec::with_capacity(cfg.samples.len());
        let mut out = HandOutput::default();
        for &c in &cfg.samples {
            let (p, interp) = interpolate_with_jacobian(model, p0, p1, c, cfg.space);
            let mut jacobian = HandJacobian::default();
            model.forward_with_jacobian_into(&p, &mut out, &mut jacobian);
            let mut raster = Raster::default();
            rasterize_into(cam, &out.vertices, &model.faces, &mut raster);
            samples.push(Sample { c, interp, vertices: out.vertices.clone(), jacobian, raster });
        }
        let mut mf =
            Self { field: FlowField::zeros(cam.width as usize, cam.height as usize), samples, speeds: vec![], count: vec![], camera: *cam };
        mf.speeds = mf.vertex_speeds();
        mf.splat(&model.faces);
        mf
    }

    /// S_k from the projected sample meshes.
    fn vertex_speeds(&self) -> Vec<Vec<[f64; 2]>> {
        let n = self.samples.len();
        let proj: Vec<Vec<[f64; 2]>> =
            self.samples.iter().map(|s| s.vertices.iter().map(|x| self.camera.pinhole_project(x)).collect()).collect();
        let mut speeds: Vec<Vec<[f64; 2]>> = (0..n.saturating_sub(1))
            .map(|k| {
                let inv = 1.0 / (1.0 - self.samples[k].c);
                proj[k].iter().zip(&proj[n - 1]).map(|(a, b)| [(b[0] - a[0]) * inv, (b[1] - a[1]) * inv]).collect()
            })
            .collect();
        if let Some(last) = speeds.last().cloned() {
            speeds.push(last);
        }
        speeds
    }

    /// F(x) from the speeds and the frozen rasters.
    fn splat(&mut self, faces: &[[u32; 3]]) {
        let (w, h) = (self.field.width, self.field.height);
        let mut sum = vec![[0.0f64; 2]; w * h];
        let mut count = vec![0u16; w * h];
        for (s, speed) in self.samples.iter().zip(&self.speeds) {
            for (x, y, t, b) in s.raster.covered() {
                let f = faces[t as usize];
                let k = y * w + x;
                for j in 0..3 {
                    let sv = speed[f[j] as usize];
                    sum[k][0] += b[j] * sv[0];
                    sum[k][1] += b[j] * sv[1];
                }
                count[k] += 1;
            }
        }
        for k in 0..w * h {
            if count[k] > 0 {
                self.field.flow[k] = [sum[k][0] / count[k] as f64, sum[k][1] / count[k] as f64];
                self.field.covered[k] = true;
            } else {
                self.field.flow[k] = [0.0; 2];
                self.field.covered[k] = false;
            }
        }
        self.count = count;
    }

    /// The flow recomputed at new parameters with this evaluation's frozen rasters (coverage,
    /// triangles, barycentrics): the function [`MeshFlow::adjoint`] differentiates.
    pub fn frozen(&self, model: &HandModel, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig) -> FlowField {
        let mut copy = self.clone();
        for s in copy.samples.iter_mut() {
            let p = crate::interp::interpolate(model, p0, p1, s.c, cfg.space);
            s.vertices = model.forward(&p).vertices;
        }
        copy.speeds = copy.vertex_speeds();
        copy.splat(&model.faces);
        copy.field
    }

    /// ∂L/∂φ₀ and ∂L/∂φ₁ for G = ∂L/∂F (px per window per pixel, row-major).
    pub fn adjoint(&self, faces: &[[u32; 3]], grad: &[[f64; 2]]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        let n = self.samples.len();
        let nv = self.samples.first().map_or(0, |s| s.vertices.len());
        let w = self.field.width;
        // ∂L/∂S_k.
        let mut gs = vec![vec![[0.0f64; 2]; nv]; n];
        for (k, s) in self.samples.iter().enumerate() {
            for (x, y, t, b) in s.raster.covered() {
                let p = y * w + x;
                let m = self.count[p] as f64;
                if m == 0.0 {
                    continue;
                }
                let g = grad[p];
                let f = faces[t as usize];
                for j in 0..3 {
                    let wt = b[j] / m;
                    gs[k][f[j] as usize][0] += wt * g[0];
                    gs[k][f[j] as usize][1] += wt * g[1];
                }
            }
        }
        // S_L = S_{L−1}; S_k = (P_L − P_k)/(1 − c_k).
        let mut gp = vec![vec![[0.0f64; 2]; nv]; n];
        if n >= 2 {
            let last = std::mem::take(&mut gs[n - 1]);
            for (a, b) in gs[n - 2].iter_mut().zip(&last) {
                a[0] += b[0];
                a[1] += b[1];
            }
            for k in 0..n - 1 {
                let inv = 1.0 / (1.0 - self.samples[k].c);
                for v in 0..nv {
                    let g = [gs[k][v][0] * inv, gs[k][v][1] * inv];
                    gp[n - 1][v][0] += g[0];
                    gp[n - 1][v][1] += g[1];
                    gp[k][v][0] -= g[0];
                    gp[k][v][1] -= g[1];
                }
            }
        }
        let (mut g0, mut g1) = ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
        for (k, s) in self.samples.iter().enumerate() {
            let gx: Vec<[f64; 3]> = s
                .vertices
                .iter()
                .zip(&gp[k])
                .map(|(x, g)| {
                    let (_, j) = self.camera.pinhole_project_with_jacobian(x);
                    std::array::from_fn(|a| j[0][a] * g[0] + j[1][a] * g[1])
                })
                .collect();
            let gphi = s.jacobian.vertex_vjp(&gx);
            let (a, b) = s.interp.vjp(&gphi);
            for i in 0..NUM_PARAMS {
                g0[i] += a[i];
                g1[i] += b[i];
            }
        }
        (g0, g1)
    }

    /// Number of sample meshes.
    pub fn n_samples(&self) -> usize {
        self.samples.len()
    }

    /// The raster of sample k.
    pub fn raster(&self, k: usize) -> &Raster {
        &self.samples[k].raster
    }

    /// Maps ∂L/∂φ(c_k) to (∂L/∂φ₀, ∂L/∂φ₁) through sample k's interpolation.
    pub fn sample_vjp(&self, k: usize, g: &[f64; NUM_PARAMS]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        self.samples[k].interp.vjp(g)
    }

    /// Sample k's c, vertices, vertex Jacobian (w.r.t. φ(c_k)) and raster.
    pub fn sample(&self, k: usize) -> (f64, &[[f64; 3]], &HandJacobian, &Raster) {
        let s = &self.samples[k];
        (s.c, &s.vertices, &s.jacobian, &s.raster)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{davis346, Gesture, Motion};
    use hand_model::testing::XorShift;

    fn setup(gap_s: f64) -> (HandModel, Camera, HandParams, HandParams) {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.4, 1.0, 3);
        (model.clone(), davis346(), motion.params_at(0.3), motion.params_at(0.3 + gap_s))
    }

    /// The adjoint is the exact derivative of the frozen-raster flow: a random linear functional
    /// L = Σ_x G(x)·F(x), central differences (h = 1e-6) in random directions of φ₀ and φ₁ and along
    /// single coordinates. Bound: 1e-6 relative to |∂L/∂φ|.
    #[test]
    fn adjoint_matches_central_differences_of_the_frozen_flow() {
        let (model, cam, p0, p1) = setup(0.0667);
        let cfg = MeshFlowConfig::default();
        let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
        assert!(mf.field.covered.iter().filter(|&&c| c).count() > 1000);
        let mut g = XorShift::new(5);
        let grad: Vec<[f64; 2]> = (0..mf.field.flow.len()).map(|_| [g.symmetric(), g.symmetric()]).collect();
        let functional = |f: &FlowField| f.flow.iter().zip(&grad).map(|(a, b)| a[0] * b[0] + a[1] * b[1]).sum::<f64>();
        // The frozen flow at the same parameters is the flow itself.
        assert!((functional(&mf.frozen(&model, &p0, &p1, &cfg)) - functional(&mf.field)).abs() < 1e-9);
        let (g0, g1) = mf.adjoint(&model.faces, &grad);
        let scale = g0.iter().chain(&g1).fold(0.0f64, |m, x| m.max(x.abs()));
        const H: f64 = 1e-6;
        let mut worst = 0.0f64;
        for trial in 0..12 {
            let dir: Vec<f64> = (0..2 * NUM_PARAMS)
                .map(|i| {
                    if trial < 10 {
                        g.symmetric()
                    } else if i == (trial - 10) * 61 + 20 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let shifted = |s: f64| {
                let a: Vec<f64> = p0.to_vec().iter().zip(&dir[..NUM_PARAMS]).map(|(x, d)| x + s * d).collect();
                let b: Vec<f64> = p1.to_vec().iter().zip(&dir[NUM_PARAMS..]).map(|(x, d)| x + s * d).collect();
                functional(&mf.frozen(&model, &HandParams::try_from_slice(&a).unwrap(), &HandParams::try_from_slice(&b).unwrap(), &cfg))
            };
            let fd = (shifted(H) - shifted(-H)) / (2.0 * H);
            let an: f64 = g0.iter().chain(&g1).zip(&dir).map(|(a, b)| a * b).sum();
            let err = (fd - an).abs() / scale;
            worst = worst.max(err);
            assert!(err < 1e-6, "trial {trial}: analytic {an} fd {fd}");
        }
        eprintln!("mesh-flow adjoint: worst error {worst:.2e} relative to max |∂L/∂φ| = {scale:.3e}");
    }

    /// For a small motion, the mesh flow at a pixel is the image motion of the surface point the
    /// camera sees there: track the point under each pixel (its triangle and barycentrics at c = 0)
    /// to c = 1 and compare displacements.
    #[test]
    fn mesh_flow_follows_the_surface_point_under_each_pixel() {
        let (model, cam, p0, p1) = setup(0.01);
        let cfg = MeshFlowConfig::default();
        let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
        let v1 = model.forward(&p1).vertices;
        let r0 = mf.raster(0);
        let (mut errs, mut mags) = (vec![], vec![]);
        for (x, y, t, b) in r0.covered() {
            let f = model.faces[t as usize];
            let point1: [f64; 3] = std::array::from_fn(|a| (0..3).map(|j| b[j] * v1[f[j] as usize][a]).sum());
            let u1 = cam.pinhole_project(&point1);
            let d = [u1[0] - x as f64, u1[1] - y as f64];
            let fl = mf.field.at(x, y);
            errs.push(((fl[0] - d[0]).powi(2) + (fl[1] - d[1]).powi(2)).sqrt());
            mags.push((d[0] * d[0] + d[1] * d[1]).sqrt());
        }
        errs.sort_by(f64::total_cmp);
        mags.sort_by(f64::total_cmp);
        let (median_err, median_mag) = (errs[errs.len() / 2], mags[mags.len() / 2]);
        eprintln!("{} pixels: median motion {median_mag:.3} px, median |mesh flow − point motion| {median_err:.4} px", errs.len());
        assert!(median_mag > 0.2, "the test needs visible motion");
        assert!(median_err < 0.05 * median_mag, "median error {median_err} vs motion {median_mag}");
    }
}
