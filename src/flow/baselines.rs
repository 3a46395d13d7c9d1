//! The flow representations the paper's supplement compares mesh flow with (REFERENCE.md §4),
//! value only (they are baselines for the comparison study, not fitted through):
//! - **linear flow** (EventHPE): each vertex's image displacement π(X₁) − π(X₀) splatted
//!   bilinearly at its mid-window projection ½(π(X₀) + π(X₁)) and normalised by the splatted
//!   weight; pixels between vertices get nothing (holes), as in the original;
//! - **vertex flow** (Hasson et al.): the mesh-flow machinery with the sample meshes made by
//!   linear interpolation of vertex positions, X(c) = (1 − c)X₀ + cX₁, instead of interpolated
//!   parameters — finger rotations become straight-line motions.

use hand_model::{HandModel, HandParams};

use super::FlowField;
use crate::camera::Camera;
use crate::raster::rasterize;

/// Linear flow of the window φ₀ → φ₁.
pub fn linear_flow(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams) -> FlowField {
    let (v0, v1) = (model.forward(p0).vertices, model.forward(p1).vertices);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut sum = vec![[0.0f64; 2]; w * h];
    let mut weight = vec![0.0f64; w * h];
    for (a, b) in v0.iter().zip(&v1) {
        if a[2] <= 1e-3 || b[2] <= 1e-3 {
            continue;
        }
        let (pa, pb) = (cam.pinhole_project(a), cam.pinhole_project(b));
        let d = [pb[0] - pa[0], pb[1] - pa[1]];
        let m = [0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1])];
        let (u0, v0) = (m[0].floor(), m[1].floor());
        let (fu, fv) = (m[0] - u0, m[1] - v0);
        for (du, dv, wt) in
            [(0.0, 0.0, (1.0 - fu) * (1.0 - fv)), (1.0, 0.0, fu * (1.0 - fv)), (0.0, 1.0, (1.0 - fu) * fv), (1.0, 1.0, fu * fv)]
        {
            let (x, y) = (u0 + du, v0 + dv);
            if x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64 {
                let k = y as usize * w + x as usize;
                sum[k][0] += wt * d[0];
                sum[k][1] += wt * d[1];
                weight[k] += wt;
            }
        }
    }
    let mut f = FlowField::zeros(w, h);
    for k in 0..w * h {
        if weight[k] > 1e-9 {
            f.flow[k] = [sum[k][0] / weight[k], sum[k][1] / weight[k]];
            f.covered[k] = true;
        }
    }
    f
}

/// Vertex flow of the window φ₀ → φ₁ with sample meshes at `samples` (ascending, ending at 1).
pub fn vertex_flow(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, samples: &[f64]) -> FlowField {
    let (v0, v1) = (model.forward(p0).vertices, model.forward(p1).vertices);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let meshes: Vec<Vec<[f64; 3]>> =
        samples.iter().map(|&c| v0.iter().zip(&v1).map(|(a, b)| std::array::from_fn(|i| (1.0 - c) * a[i] + c * b[i])).collect()).collect();
    let proj: Vec<Vec<[f64; 2]>> = meshes.iter().map(|m| m.iter().map(|x| cam.pinhole_project(x)).collect()).collect();
    let n = samples.len();
    let mut sum = vec![[0.0f64; 2]; w * h];
    let mut count = vec![0u32; w * h];
    for k in 0..n {
        // S_k = (P_L − P_k)/(1 − c_k); the last sample reuses the previous one's.
        let kk = if k + 1 == n { k.saturating_sub(1) } else { k };
        if kk + 1 >= n {
            continue;
        }
        let inv = 1.0 / (1.0 - samples[kk]);
        let r = rasterize(cam, &meshes[k], &model.faces);
        for (x, y, t, b) in r.covered() {
            let f = model.faces[t as usize];
            let p = y * w + x;
            for j in 0..3 {
                let v = f[j] as usize;
                sum[p][0] += b[j] * (proj[n - 1][v][0] - proj[kk][v][0]) * inv;
                sum[p][1] += b[j] * (proj[n - 1][v][1] - proj[kk][v][1]) * inv;
            }
            count[p] += 1;
        }
    }
    let mut out = FlowField::zeros(w, h);
    for p in 0..w * h {
        if count[p] > 0 {
            out.flow[p] = [sum[p][0] / count[p] as f64, sum[p][1] / count[p] as f64];
            out.covered[p] = true;
        }
    }
    out
}
