//! The flow representations the paper's supplement compares mesh flow with (REFERENCE.md §4),
//! with their adjoints so that the CM term can be fitted through them (`study flow`):
//! - **linear flow** (EventHPE): each vertex's image displacement d = π(X₁) − π(X₀) splatted
//!   bilinearly at its mid-window projection m = ½(π(X₀) + π(X₁)) and normalised by the
//!   splatted weight, F(x) = Σ_v w_v(x) d_v / Σ_v w_v(x); pixels between vertices get nothing
//!   (holes), as in the original;
//! - **vertex flow** (Hasson et al.): the mesh-flow machinery with the sample meshes made by
//!   linear interpolation of vertex positions, X(c) = (1 − c)X₀ + cX₁, instead of interpolated
//!   parameters — finger rotations become straight-line motions.
//!
//! Frozen within one evaluation, as for mesh flow: linear flow's splat cells (⌊m⌋) and covered
//! pixels; vertex flow's rasters (coverage, triangles, barycentrics). The adjoints
//! differentiate through d, the bilinear weights w(m) and the speeds, then through the
//! projection and the hand model's vertex Jacobian at both ends.

use hand_model::{HandJacobian, HandModel, HandParams, NUM_PARAMS};

use super::mesh::SIDES;
use super::{FlowField, FlowRepr};
use crate::camera::Camera;
use crate::raster::{rasterize, Raster, NEAR_M};

/// A baseline flow of the window φ₀ → φ₁ with what its adjoint needs.
#[derive(Debug, Clone)]
pub struct BaselineFlow {
    /// The flow field.
    pub field: FlowField,
    kind: FlowRepr,
    samples: Vec<f64>,
    v0: Vec<[f64; 3]>,
    v1: Vec<[f64; 3]>,
    j0: HandJacobian,
    j1: HandJacobian,
    /// Linear: each vertex's splat cell ⌊m⌋ (None: behind the camera).
    cells: Vec<Option<[i64; 2]>>,
    /// Vertex: the sample meshes' rasters.
    rasters: Vec<Raster>,
    camera: Camera,
}

/// Bilinear weights of the four corners (0,0), (1,0), (0,1), (1,1) at fraction (fu, fv), and
/// their derivatives w.r.t. fu and fv.
fn bilinear(fu: f64, fv: f64) -> [([i64; 2], f64, [f64; 2]); 4] {
    [
        ([0, 0], (1.0 - fu) * (1.0 - fv), [-(1.0 - fv), -(1.0 - fu)]),
        ([1, 0], fu * (1.0 - fv), [1.0 - fv, -fu]),
        ([0, 1], (1.0 - fu) * fv, [-fv, 1.0 - fu]),
        ([1, 1], fu * fv, [fv, fu]),
    ]
}

impl BaselineFlow {
    /// The `kind` flow (linear or vertex; vertex uses the sample times `samples`, ascending,
    /// ending at 1) of the window φ₀ → φ₁.
    pub fn compute(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, kind: FlowRepr, samples: &[f64]) -> Self {
        let (o0, j0) = model.forward_with_jacobian(p0);
        let (o1, j1) = model.forward_with_jacobian(p1);
        let (v0, v1) = (o0.vertices, o1.vertices);
        let mut f = Self {
            field: FlowField::zeros(cam.width as usize, cam.height as usize),
            kind,
            samples: samples.to_vec(),
            cells: vec![],
            rasters: vec![],
            camera: *cam,
            v0,
            v1,
            j0,
            j1,
        };
        match kind {
            FlowRepr::Linear => {
                f.cells =
                    f.v0.iter()
                        .zip(&f.v1)
                        .map(|(a, b)| {
                            (a[2] > NEAR_M && b[2] > NEAR_M).then(|| {
                                let (pa, pb) = (cam.pinhole_project(a), cam.pinhole_project(b));
                                [(0.5 * (pa[0] + pb[0])).floor() as i64, (0.5 * (pa[1] + pb[1])).floor() as i64]
                            })
                        })
                        .collect();
            }
            FlowRepr::Vertex | FlowRepr::Mesh => {
                f.rasters = samples.iter().map(|&c| rasterize(cam, &lerp(&f.v0, &f.v1, c), &model.faces, SIDES)).collect();
            }
        }
        f.field = f.field_of(&model.faces, &f.v0, &f.v1, true);
        f
    }

    /// The field at end meshes (X₀, X₁) with this evaluation's frozen cells or rasters
    /// (`fresh`: decide coverage; otherwise keep this field's).
    fn field_of(&self, faces: &[[u32; 3]], v0: &[[f64; 3]], v1: &[[f64; 3]], fresh: bool) -> FlowField {
        let cam = self.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut out = FlowField::zeros(w, h);
        let mut sum = vec![[0.0f64; 2]; w * h];
        let mut weight = vec![0.0f64; w * h];
        match self.kind {
            FlowRepr::Linear => {
                for ((a, b), cell) in v0.iter().zip(v1).zip(&self.cells) {
                    let Some([cu, cv]) = *cell else { continue };
                    let (pa, pb) = (cam.pinhole_project(a), cam.pinhole_project(b));
                    let d = [pb[0] - pa[0], pb[1] - pa[1]];
                    let m = [0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1])];
                    for (o, wt, _) in bilinear(m[0] - cu as f64, m[1] - cv as f64) {
                        let (x, y) = (cu + o[0], cv + o[1]);
                        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                            let k = y as usize * w + x as usize;
                            sum[k][0] += wt * d[0];
                            sum[k][1] += wt * d[1];
                            weight[k] += wt;
                        }
                    }
                }
            }
            FlowRepr::Vertex | FlowRepr::Mesh => {
                let speeds = self.speeds(v0, v1);
                for (k, r) in self.rasters.iter().enumerate() {
                    let Some(sp) = speeds.get(self.speed_index(k)) else { continue };
                    for (x, y, t, b) in r.covered() {
                        let f = faces[t as usize];
                        let p = y * w + x;
                        for j in 0..3 {
                            let s = sp[f[j] as usize];
                            sum[p][0] += b[j] * s[0];
                            sum[p][1] += b[j] * s[1];
                        }
                        weight[p] += 1.0;
                    }
                }
            }
        }
        for p in 0..w * h {
            let covered = if fresh { weight[p] > 1e-9 } else { self.field.covered[p] };
            if covered {
                out.flow[p] = [sum[p][0] / weight[p], sum[p][1] / weight[p]];
                out.covered[p] = true;
            }
        }
        out
    }

    /// Vertex flow: which speed sample k's raster carries (S_L = S_{L−1}).
    fn speed_index(&self, k: usize) -> usize {
        if k + 1 == self.samples.len() {
            k.saturating_sub(1)
        } else {
            k
        }
    }

    /// Vertex flow: the speeds S_k = (P_L − P_k)/(1 − c_k), k < L, of the projected sample
    /// meshes P_k.
    fn speeds(&self, v0: &[[f64; 3]], v1: &[[f64; 3]]) -> Vec<Vec<[f64; 2]>> {
        let n = self.samples.len();
        let proj: Vec<Vec<[f64; 2]>> =
            self.samples.iter().map(|&c| lerp(v0, v1, c).iter().map(|x| self.camera.pinhole_project(x)).collect()).collect();
        (0..n.saturating_sub(1))
            .map(|k| {
                let inv = 1.0 / (1.0 - self.samples[k]);
                proj[k].iter().zip(&proj[n - 1]).map(|(a, b)| [(b[0] - a[0]) * inv, (b[1] - a[1]) * inv]).collect()
            })
            .collect()
    }

    /// The flow recomputed at new parameters with this evaluation's frozen cells or rasters:
    /// the function [`BaselineFlow::adjoint_sparse`] differentiates.
    pub fn frozen(&self, model: &HandModel, p0: &HandParams, p1: &HandParams) -> FlowField {
        self.field_of(&model.faces, &model.forward(p0).vertices, &model.forward(p1).vertices, false)
    }

    /// ∂L/∂φ₀ and ∂L/∂φ₁ for G = ∂L/∂F given at the listed pixels (flat index y·W + x).
    pub fn adjoint_sparse(&self, faces: &[[u32; 3]], grad: &[(u32, [f64; 2])]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        let cam = self.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let nv = self.v0.len();
        let mut gmap = vec![[0.0f64; 2]; w * h];
        for &(p, g) in grad {
            if let Some(m) = gmap.get_mut(p as usize) {
                m[0] += g[0];
                m[1] += g[1];
            }
        }
        let (mut gx0, mut gx1) = (vec![[0.0f64; 3]; nv], vec![[0.0f64; 3]; nv]);
        let add = |gx: &mut [f64; 3], j: &[[f64; 3]; 2], g: [f64; 2], s: f64| {
            for a in 0..3 {
                gx[a] += s * (j[0][a] * g[0] + j[1][a] * g[1]);
            }
        };
        match self.kind {
            FlowRepr::Linear => {
                // Σ_v w per pixel (the splat weight W).
                let mut weight = vec![0.0f64; w * h];
                let mut geo = Vec::with_capacity(nv);
                for (v, cell) in self.cells.iter().enumerate() {
                    let Some([cu, cv]) = *cell else {
                        geo.push(None);
                        continue;
                    };
                    let (pa, ja) = cam.pinhole_project_with_jacobian(&self.v0[v]);
                    let (pb, jb) = cam.pinhole_project_with_jacobian(&self.v1[v]);
                    let m = [0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1])];
                    let corners = bilinear(m[0] - cu as f64, m[1] - cv as f64);
                    for (o, wt, _) in corners {
                        let (x, y) = (cu + o[0], cv + o[1]);
                        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                            weight[y as usize * w + x as usize] += wt;
                        }
                    }
                    geo.push(Some(([pb[0] - pa[0], pb[1] - pa[1]], corners, ja, jb)));
                }
                for (v, g) in geo.iter().enumerate() {
                    let Some((d, corners, ja, jb)) = g else { continue };
                    let [cu, cv] = self.cells[v].unwrap_or([0, 0]);
                    let (mut gd, mut gm) = ([0.0f64; 2], [0.0f64; 2]);
                    for (o, wt, dw) in corners {
                        let (x, y) = (cu + o[0], cv + o[1]);
                        if x < 0 || y < 0 || x as usize >= w || y as usize >= h {
                            continue;
                        }
                        let k = y as usize * w + x as usize;
                        if !self.field.covered[k] {
                            continue;
                        }
                        let (gk, f, inv) = (gmap[k], self.field.flow[k], 1.0 / weight[k]);
                        // ∂F/∂d_v = w/W; ∂F/∂w = (d_v − F)/W.
                        gd[0] += wt * inv * gk[0];
                        gd[1] += wt * inv * gk[1];
                        let dl_dw = inv * (gk[0] * (d[0] - f[0]) + gk[1] * (d[1] - f[1]));
                        gm[0] += dl_dw * dw[0];
                        gm[1] += dl_dw * dw[1];
                    }
                    // d = P₁ − P₀, m = ½(P₀ + P₁).
                    add(&mut gx1[v], jb, [gd[0] + 0.5 * gm[0], gd[1] + 0.5 * gm[1]], 1.0);
                    add(&mut gx0[v], ja, [-gd[0] + 0.5 * gm[0], -gd[1] + 0.5 * gm[1]], 1.0);
                }
            }
            FlowRepr::Vertex | FlowRepr::Mesh => {
                let n = self.samples.len();
                if n < 2 {
                    return ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
                }
                let mut count = vec![0u32; w * h];
                for r in &self.rasters {
                    for (x, y, _, _) in r.covered() {
                        count[y * w + x] += 1;
                    }
                }
                // ∂L/∂S_k[v] = Σ_x (b_j / M)(x) G(x) over the rasters carrying S_k.
                let mut gs = vec![vec![[0.0f64; 2]; nv]; n - 1];
                for (k, r) in self.rasters.iter().enumerate() {
                    let gk = &mut gs[self.speed_index(k)];
                    for (x, y, t, b) in r.covered() {
                        let p = y * w + x;
                        let g = gmap[p];
                        if g == [0.0; 2] {
                            continue;
                        }
                        let inv = 1.0 / count[p] as f64;
                        let f = faces[t as usize];
                        for j in 0..3 {
                            gk[f[j] as usize][0] += b[j] * inv * g[0];
                            gk[f[j] as usize][1] += b[j] * inv * g[1];
                        }
                    }
                }
                // S_k = (P_L − P_k)/(1 − c_k), P_k = π((1 − c_k)X₀ + c_k X₁).
                let mut gp = vec![vec![[0.0f64; 2]; nv]; n];
                for (k, g) in gs.iter().enumerate() {
                    let inv = 1.0 / (1.0 - self.samples[k]);
                    for v in 0..nv {
                        gp[n - 1][v][0] += g[v][0] * inv;
                        gp[n - 1][v][1] += g[v][1] * inv;
                        gp[k][v][0] -= g[v][0] * inv;
                        gp[k][v][1] -= g[v][1] * inv;
                    }
                }
                for (k, &c) in self.samples.iter().enumerate() {
                    for v in 0..nv {
                        if gp[k][v] == [0.0; 2] {
                            continue;
                        }
                        let x: [f64; 3] = std::array::from_fn(|a| (1.0 - c) * self.v0[v][a] + c * self.v1[v][a]);
                        let (_, j) = cam.pinhole_project_with_jacobian(&x);
                        add(&mut gx0[v], &j, gp[k][v], 1.0 - c);
                        add(&mut gx1[v], &j, gp[k][v], c);
                    }
                }
            }
        }
        (self.j0.vertex_vjp(&gx0), self.j1.vertex_vjp(&gx1))
    }
}

/// (1 − c)·X₀ + c·X₁ per vertex.
fn lerp(v0: &[[f64; 3]], v1: &[[f64; 3]], c: f64) -> Vec<[f64; 3]> {
    v0.iter().zip(v1).map(|(a, b)| std::array::from_fn(|i| (1.0 - c) * a[i] + c * b[i])).collect()
}

/// Linear flow of the window φ₀ → φ₁.
pub fn linear_flow(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams) -> FlowField {
    BaselineFlow::compute(model, cam, p0, p1, FlowRepr::Linear, &[]).field
}

/// Vertex flow of the window φ₀ → φ₁ with sample meshes at `samples` (ascending, ending at 1).
pub fn vertex_flow(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, samples: &[f64]) -> FlowField {
    BaselineFlow::compute(model, cam, p0, p1, FlowRepr::Vertex, samples).field
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interp::samples_paper;
    use crate::sim::{Gesture, Motion, SimConfig};
    use hand_model::testing::central;

    /// The adjoints against central differences of the frozen field: for a random G on the
    /// covered pixels, ⟨∂L/∂φ, δ⟩ vs (L(φ + hδ) − L(φ − hδ))/2h for random directions δ at both
    /// ends, relative error ≤ 1e-5 (linear: the cells ⌊m⌋ and coverage frozen; vertex: the
    /// rasters frozen).
    #[test]
    fn baseline_adjoints_match_finite_differences() {
        use rand::{Rng, SeedableRng};
        let model = hand_model::builtin::load().unwrap();
        let cam = SimConfig::default().camera;
        let motion = Motion::new(&model, Gesture::Grab, 1.0, 0.4, 0.3, 5);
        let (p0, p1) = (motion.params_at(0.1), motion.params_at(0.166));
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for kind in [FlowRepr::Linear, FlowRepr::Vertex] {
            let bf = BaselineFlow::compute(&model, &cam, &p0, &p1, kind, &samples_paper(4));
            let grad: Vec<(u32, [f64; 2])> = (0..bf.field.flow.len())
                .filter(|&p| bf.field.covered[p])
                .map(|p| (p as u32, [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]))
                .collect();
            assert!(grad.len() > 200, "{kind:?} covers {} pixels", grad.len());
            let loss = |f: &FlowField| grad.iter().map(|&(p, g)| g[0] * f.flow[p as usize][0] + g[1] * f.flow[p as usize][1]).sum::<f64>();
            assert!((loss(&bf.frozen(&model, &p0, &p1)) - loss(&bf.field)).abs() < 1e-12 * loss(&bf.field).abs().max(1.0));
            let (g0, g1) = bf.adjoint_sparse(&model.faces, &grad);
            for end in 0..2 {
                for _ in 0..3 {
                    let dir: Vec<f64> = (0..NUM_PARAMS).map(|i| rng.random_range(-1.0..1.0) * if i < 3 { 0.01 } else { 0.1 }).collect();
                    let step = |s: f64| {
                        let mut v = if end == 0 { p0.to_vec() } else { p1.to_vec() };
                        v.iter_mut().zip(&dir).for_each(|(a, d)| *a += s * d);
                        HandParams::try_from_slice(&v).unwrap()
                    };
                    let fd = central(
                        |s| loss(&if end == 0 { bf.frozen(&model, &step(s), &p1) } else { bf.frozen(&model, &p0, &step(s)) }),
                        1e-5,
                    );
                    let an: f64 = (if end == 0 { &g0 } else { &g1 }).iter().zip(&dir).map(|(g, d)| g * d).sum();
                    assert!((fd - an).abs() <= 1e-5 * fd.abs().max(an.abs()).max(1e-3), "{kind:?} end {end}: fd {fd} vs adjoint {an}");
                }
            }
        }
    }
}
