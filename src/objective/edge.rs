//! Hand-edge terms (REFERENCE.md §6): pull the projected hand silhouette onto the edges the
//! events show, at the window's end frame φ₁.
//!
//! **IWE-to-vertex (the paper's):** the events warped to t₁ by the mesh flow make the forward
//! IWE; its M brightest pixels (both polarities summed) are the key pixels e_i. Candidates for e_i
//! are the visible vertices (facing the camera or on its contour, n̂·X̂ < 0.1, and not occluded: the raster's depth at their
//! pixel is within 5 mm of theirs) projected within the 12×12 neighbourhood of e_i. Weights:
//! orientation w°_j = 1.2 − |cos(n_j, X_j)|, motion w^m_j = sqrt(‖π₀(v_j) − π₁(v_j)‖² + 4),
//! metric_ij = w°_j w^m_j / (‖π₁(v_j) − e_i‖² + 4); the candidate with the highest metric is e_i's
//! vertex v(i) and w_i = w°w^m of it. L = Σ_i w_i ‖π₁(v(i)) − e_i‖² / Σ_i w_i (the paper), or
//! Σ_i w_i sqrt(‖·‖² + 4) / Σ_i w_i (the reference code's form, which also takes its key pixels
//! per polarity above the 99.9 % quantile, from the forward IWE of the latest 30 % of the
//! window's events — [`crate::objective::total`] does the slicing; the reference code's
//! rendered-pixel candidates are not reproduced: candidates are vertices in both forms).
//!
//! **Vertex-to-event (EventCap-style, for the comparison):** each visible vertex takes the IWE
//! pixel u in its 12×12 window maximising IWE(u)/(‖π₁(v) − u‖² + 4);
//! L = Σ_j IWE(u_j)‖π₁(v_j) − u_j‖² / Σ_j IWE(u_j).
//!
//! Frozen within one evaluation (docs/ARCHITECTURE.md): key pixels, visibility, correspondences and weights.
//! The gradient flows through π₁(v) only, so ∂L/∂φ₀ = 0 and ∂L/∂φ₁ = Σ (∂L/∂π₁)·(∂π₁/∂X)·(∂X/∂φ₁).

use hand_model::{HandJacobian, HandModel, HandOutput, HandParams, NUM_PARAMS};

use crate::camera::Camera;
use crate::flow::mesh::SIDES;
use crate::iwe::{Iwe, SparseIwe};
use crate::raster::{floor_i, rasterize, rasterize_at_into, PixelSet, PointRaster, Raster};

use super::Term;

/// Which edge term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum EdgeForm {
    /// IWE-to-vertex, squared distances (the paper).
    #[default]
    IweToVertex,
    /// IWE-to-vertex with the reference code's unsquared sqrt(d² + 4).
    IweToVertexReference,
    /// Vertex-to-event (EventCap-style).
    VertexToEvent,
}

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EdgeConfig {
    /// The variant.
    pub form: EdgeForm,
    /// Number of key pixels (IWE-to-vertex).
    pub key_pixels: usize,
    /// Half side of the candidate neighbourhood (px): 6 gives 12×12.
    pub half_window: f64,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self { form: EdgeForm::IweToVertex, key_pixels: 180, half_window: 6.0 }
    }
}

/// One correspondence: vertex, target pixel, weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Vertex id.
    pub vertex: usize,
    /// Target (key pixel or IWE pixel), px.
    pub target: [f64; 2],
    /// Its weight.
    pub weight: f64,
}

/// Where a visibility test reads φ₁'s front-most depth: a raster over the mesh's box, or a
/// point raster at the vertices' own pixels ([`VertexDepth`]), which sees the same depths there
/// for less work.
pub enum DepthAt<'a> {
    /// A dense raster.
    Raster(&'a Raster),
    /// A point raster at the vertices' pixels.
    Points(&'a VertexDepth),
}

/// The point raster of a mesh at its front-facing vertices' rounded projections inside the
/// image (what [`visible`] reads: a vertex facing away is not visible whatever the depth), with
/// the mesh's vertex normals and the buffers kept for the next mesh.
#[derive(Debug, Clone, Default)]
pub struct VertexDepth {
    pixels: Vec<u32>,
    set: PixelSet,
    points: PointRaster,
    normals: Vec<[f64; 3]>,
}

impl VertexDepth {
    /// Rasterises the mesh `out` at its front-facing vertices' pixels (the correspondences of
    /// the same mesh then reuse its normals).
    pub fn compute(&mut self, cam: &Camera, out: &HandOutput, faces: &[[u32; 3]]) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let vertices = &out.vertices;
        self.normals = out.vertex_normals(faces);
        self.pixels.clear();
        let facing = vertices.iter().zip(&self.normals).filter(|(x, n)| front_facing(x, n)).map(|(x, _)| x);
        self.pixels.extend(facing.filter_map(|x| {
            let p = cam.pinhole_project(x);
            let (px, py) = (p[0].round(), p[1].round());
            (px >= 0.0 && py >= 0.0 && px < w as f64 && py < h as f64).then(|| py as u32 * w as u32 + px as u32)
        }));
        self.set.rebuild(w, h, &self.pixels);
        rasterize_at_into(cam, vertices, faces, SIDES, &self.set, &mut self.points);
    }
}

impl VertexDepth {
    /// The vertex normals of the last mesh [`VertexDepth::compute`] saw.
    pub fn normals(&self) -> &[[f64; 3]] {
        &self.normals
    }
}

impl DepthAt<'_> {
    /// The front-most depth at pixel (x, y), if the mesh covers it (and, for a point raster,
    /// the set holds it).
    fn depth(&self, x: usize, y: usize, width: usize) -> Option<f64> {
        match self {
            DepthAt::Raster(r) => r.at(x, y).map(|h| h.2),
            DepthAt::Points(v) => {
                if x >= width {
                    return None;
                }
                v.points.hit(v.set.slot((y * width + x) as u32)?).map(|h| h.2)
            }
        }
    }
}

/// cos(n, X) below which a vertex counts as facing the camera: slightly above 0, so that the
/// silhouette's contour vertices (n ⟂ X, where n·X changes sign by rounding) are kept.
const CONTOUR_COS: f64 = 0.1;

/// Whether a vertex X with normal n is in front of the camera and faces it or lies on the
/// contour: n̂·X̂ < [`CONTOUR_COS`] (as n·X < 0 or (n·X)² < c²‖n‖²‖X‖², without a square root).
#[inline]
fn front_facing(x: &[f64; 3], n: &[f64; 3]) -> bool {
    let dot = n[0] * x[0] + n[1] * x[1] + n[2] * x[2];
    let (nn, xx) = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2], x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
    x[2] > 1e-3 && (dot < 0.0 || dot * dot < CONTOUR_COS * CONTOUR_COS * nn * xx)
}

/// Visible vertices: front-facing and not occluded in `depth`.
pub(crate) fn visible(cam: &Camera, out: &HandOutput, normals: &[[f64; 3]], depth: &DepthAt<'_>) -> Vec<bool> {
    let width = cam.width as usize;
    out.vertices
        .iter()
        .zip(normals)
        .map(|(x, n)| {
            if !front_facing(x, n) {
                return false;
            }
            let p = cam.pinhole_project(x);
            let (px, py) = (p[0].round(), p[1].round());
            if px < 0.0 || py < 0.0 {
                return false;
            }
            depth.depth(px as usize, py as usize, width).is_some_and(|z| x[2] <= z + 0.005)
        })
        .collect()
}

/// The correspondences of one evaluation (all frozen choices).
pub fn correspondences(
    model: &HandModel,
    cam: &Camera,
    p0: &HandParams,
    p1: &HandParams,
    iwe_fw: &Iwe,
    cfg: &EdgeConfig,
) -> Vec<Correspondence> {
    let (out0, out1) = (model.forward(p0), model.forward(p1));
    let raster = rasterize(cam, &out1.vertices, &model.faces, SIDES);
    correspondences_from(model, cam, &out0.vertices, &out1, &raster, iwe_fw, cfg)
}

/// [`correspondences`] from the meshes at φ₀ (`v0`) and φ₁ (`out1`) and φ₁'s raster, when the
/// caller has them already (the mesh flow's first and last samples).
pub fn correspondences_from(
    model: &HandModel,
    cam: &Camera,
    v0: &[[f64; 3]],
    out1: &HandOutput,
    raster: &Raster,
    iwe_fw: &Iwe,
    cfg: &EdgeConfig,
) -> Vec<Correspondence> {
    let plane = iwe_fw.width * iwe_fw.height;
    correspondences_impl(
        model,
        cam,
        v0,
        out1,
        &DepthAt::Raster(raster),
        KeySource { iwe: iwe_fw, candidates: &|_| (0..plane).collect() },
        cfg,
    )
}

/// [`correspondences_from`] for an IWE voted in place: the key pixels are looked for among the
/// pixels that received votes instead of over the whole image.
pub fn correspondences_sparse(
    model: &HandModel,
    cam: &Camera,
    v0: &[[f64; 3]],
    out1: &HandOutput,
    depth: &DepthAt<'_>,
    iwe_fw: &SparseIwe,
    cfg: &EdgeConfig,
) -> Vec<Correspondence> {
    let plane = iwe_fw.iwe.width * iwe_fw.iwe.height;
    let candidates = |c: Option<usize>| -> Vec<usize> {
        match c {
            Some(c) => iwe_fw.support().iter().map(|&k| k as usize).filter(|&k| k / plane == c).map(|k| k % plane).collect(),
            None => iwe_fw.pixels(),
        }
    };
    correspondences_impl(model, cam, v0, out1, depth, KeySource { iwe: &iwe_fw.iwe, candidates: &candidates }, cfg)
}

/// For each key pixel k (flat y·W + x, W = `w`), the visible vertex j within its window
/// (|π(X_j) − x_k|∞ ≤ hw) of largest weight_j / (d² + 4), ties to the smaller index; `None`
/// when the window holds no visible vertex. The vertices are binned into a grid of cells of
/// side 2·hw over the key pixels' windows (a counting sort), so a window reads the vertex
/// lists of at most 2×2 cells, one contiguous run per cell row (the same candidates as a scan
/// over all vertices; the choice does not depend on their order).
fn best_vertices(idx: &[usize], w: usize, proj1: &[[f64; 2]], vis: &[bool], weight: &[f64], hw: f64) -> Vec<Option<usize>> {
    let side = (2.0 * hw).max(1.0);
    let cell = |v: f64| floor_i(v / side);
    let (Some(y_min), Some(y_max)) = (idx.iter().map(|&k| k / w).min(), idx.iter().map(|&k| k / w).max()) else {
        return vec![];
    };
    // The cells the windows meet: key pixels have 0 ≤ x ≤ W − 1 and y_min ≤ y ≤ y_max, so a
    // vertex outside them is in no window.
    let (cx0, cx1) = (cell(-hw), cell((w - 1) as f64 + hw));
    let (cy0, cy1) = (cell(y_min as f64 - hw), cell(y_max as f64 + hw));
    let nx = (cx1 - cx0 + 1) as usize;
    let bin = |p: [f64; 2]| -> Option<usize> {
        let (cx, cy) = (cell(p[0]), cell(p[1]));
        (p[0].is_finite() && p[1].is_finite() && (cx0..=cx1).contains(&cx) && (cy0..=cy1).contains(&cy))
            .then(|| (cy - cy0) as usize * nx + (cx - cx0) as usize)
    };
    let binned: Vec<(usize, u32)> = (0..proj1.len()).filter(|&j| vis[j]).filter_map(|j| Some((bin(proj1[j])?, j as u32))).collect();
    // start[c]..start[c + 1]: cell c's vertices in `ids`.
    let mut start = vec![0u32; nx * (cy1 - cy0 + 1) as usize + 1];
    binned.iter().for_each(|&(c, _)| start[c + 1] += 1);
    for c in 1..start.len() {
        start[c] += start[c - 1];
    }
    let mut next = start.clone();
    let mut ids = vec![0u32; binned.len()];
    for &(c, j) in &binned {
        ids[next[c] as usize] = j;
        next[c] += 1;
    }
    idx.iter()
        .map(|&k| {
            let e = [(k % w) as f64, (k / w) as f64];
            let (xa, xb) = (cell(e[0] - hw).max(cx0), cell(e[0] + hw).min(cx1));
            let mut best: Option<(usize, f64)> = None;
            for cy in cell(e[1] - hw).max(cy0)..=cell(e[1] + hw).min(cy1) {
                let row = (cy - cy0) as usize * nx;
                let run = start[row + (xa - cx0) as usize] as usize..start[row + (xb - cx0) as usize + 1] as usize;
                for &j in &ids[run] {
                    let (j, p) = (j as usize, proj1[j as usize]);
                    if (p[0] - e[0]).abs() > hw || (p[1] - e[1]).abs() > hw {
                        continue;
                    }
                    let score = weight[j] / ((p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2) + 4.0);
                    // Larger score, ties to the smaller index.
                    if best.is_none_or(|(bj, bs)| score.total_cmp(&bs).then(bj.cmp(&j)).is_gt()) {
                        best = Some((j, score));
                    }
                }
            }
            best.map(|(j, _)| j)
        })
        .collect()
}

/// A candidate key pixel (value, flat index), ordered by value, then by the smaller index: the
/// greater of two is the better one.
#[derive(Clone, Copy, PartialEq)]
struct Ranked(f64, usize);

impl Eq for Ranked {}

impl PartialOrd for Ranked {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Ranked {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(other.1.cmp(&self.1))
    }
}

/// The `m` best of the candidates (value, pixel) with a value > 0, best first (larger value,
/// ties to the smaller pixel index): the key pixels. Two passes: a histogram of the values by
/// their leading bits ([`value_bin`], monotonic in the value) finds the lowest bin that, with
/// those above it, holds m candidates; only the candidates from that bin up (the m best and
/// that bin's others) are then sorted. O(n + k log k) for k ≈ m kept, without a heap's
/// data-dependent sifts.
fn top_pixels(candidates: impl Iterator<Item = (f64, usize)> + Clone, m: usize) -> Vec<usize> {
    if m == 0 {
        return vec![];
    }
    let mut hist = [0u32; VALUE_BINS];
    candidates.clone().filter(|&(v, _)| v > 0.0).for_each(|(v, _)| hist[value_bin(v)] += 1);
    let (mut above, mut lowest) = (0, 0);
    for b in (0..VALUE_BINS).rev() {
        above += hist[b] as usize;
        if above >= m {
            lowest = b;
            break;
        }
    }
    let mut kept: Vec<Ranked> = candidates.filter(|&(v, _)| v > 0.0 && value_bin(v) >= lowest).map(|(v, k)| Ranked(v, k)).collect();
    kept.sort_unstable_by(|a, b| b.cmp(a));
    kept.truncate(m);
    kept.into_iter().map(|r| r.1).collect()
}

/// Bins of [`value_bin`]: 8 per octave over [2⁻³², 2³²), and one below and one above.
const VALUE_BINS: usize = 64 * 8 + 2;

/// The histogram bin of a value v > 0: its exponent and 3 leading mantissa bits (clamped to
/// the end bins outside [2⁻³², 2³²)), so that v < w implies bin(v) ≤ bin(w).
#[inline]
fn value_bin(v: f64) -> usize {
    let b = (v.to_bits() >> 49) as i64 - ((1023 - 32) << 3) + 1;
    b.clamp(0, VALUE_BINS as i64 - 1) as usize
}

/// Where the key pixels come from: the forward IWE, and the pixels to look among,
/// `candidates(Some(c))` (pixel indices of channel c) or `candidates(None)` (pixels, both
/// channels summed).
struct KeySource<'a> {
    iwe: &'a Iwe,
    candidates: &'a dyn Fn(Option<usize>) -> Vec<usize>,
}

/// The correspondences, key pixels looked for among `keys`' candidates.
fn correspondences_impl(
    model: &HandModel,
    cam: &Camera,
    v0: &[[f64; 3]],
    out1: &HandOutput,
    depth: &DepthAt<'_>,
    keys: KeySource<'_>,
    cfg: &EdgeConfig,
) -> Vec<Correspondence> {
    let KeySource { iwe: iwe_fw, candidates } = keys;
    // (A point raster at the vertices was computed from this mesh, with its normals.)
    let computed;
    let normals: &[[f64; 3]] = match depth {
        DepthAt::Points(v) => &v.normals,
        DepthAt::Raster(_) => {
            computed = out1.vertex_normals(&model.faces);
            &computed
        }
    };
    let vis = visible(cam, out1, normals, depth);
    let proj1: Vec<[f64; 2]> = out1.vertices.iter().map(|x| cam.pinhole_project(x)).collect();
    let (w, h) = (iwe_fw.width, iwe_fw.height);
    let plane = w * h;
    let summed = |k: usize| iwe_fw.data[k] + iwe_fw.data[plane + k];
    let hw = cfg.half_window;
    match cfg.form {
        EdgeForm::IweToVertex | EdgeForm::IweToVertexReference => {
            // Key pixels. Paper: the M largest summed IWE values. Reference code: per polarity,
            // the pixels above the channel's 99.9 % quantile (0.1 % of the pixels, ≈ 90 at
            // 346×260). Ties by index (deterministic). (A candidate's value is read as the
            // selection's passes stream over the candidates.)
            let idx: Vec<usize> = if cfg.form == EdgeForm::IweToVertexReference {
                let m = (plane as f64 * 0.001).ceil() as usize;
                let (on, off) = (candidates(Some(0)), candidates(Some(1)));
                let mut both = top_pixels(on.iter().map(|&k| (iwe_fw.data[k], k)), m);
                both.extend(top_pixels(off.iter().map(|&k| (iwe_fw.data[plane + k], k)), m));
                both.sort_unstable();
                both.dedup();
                both
            } else {
                top_pixels(candidates(None).iter().map(|&k| (summed(k), k)), cfg.key_pixels)
            };
            let weight: Vec<f64> = (0..out1.vertices.len())
                .map(|j| {
                    let (x, n) = (out1.vertices[j], normals[j]);
                    let cos = (n[0] * x[0] + n[1] * x[1] + n[2] * x[2]) / (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt().max(1e-12);
                    let p0j = cam.pinhole_project(&v0[j]);
                    let m = ((p0j[0] - proj1[j][0]).powi(2) + (p0j[1] - proj1[j][1]).powi(2) + 4.0).sqrt();
                    (1.2 - cos.abs()) * m
                })
                .collect();
            let chosen = best_vertices(&idx, w, &proj1, &vis, &weight, hw);
            idx.iter()
                .zip(chosen)
                .filter_map(|(&k, j)| Some(Correspondence { vertex: j?, target: [(k % w) as f64, (k / w) as f64], weight: weight[j?] }))
                .collect()
        }
        EdgeForm::VertexToEvent => (0..proj1.len())
            .filter(|&j| vis[j])
            .filter_map(|j| {
                let p = proj1[j];
                let (x0, x1) = ((p[0] - hw).ceil().max(0.0) as usize, ((p[0] + hw).floor().max(-1.0) + 1.0).min(w as f64) as usize);
                let (y0, y1) = ((p[1] - hw).ceil().max(0.0) as usize, ((p[1] + hw).floor().max(-1.0) + 1.0).min(h as f64) as usize);
                let mut best: Option<(f64, [f64; 2], f64)> = None;
                for y in y0..y1 {
                    for x in x0..x1 {
                        let v = summed(y * w + x);
                        if v <= 0.0 {
                            continue;
                        }
                        let d2 = (p[0] - x as f64).powi(2) + (p[1] - y as f64).powi(2);
                        let m = v / (d2 + 4.0);
                        if best.is_none_or(|b| m > b.0) {
                            best = Some((m, [x as f64, y as f64], v));
                        }
                    }
                }
                best.map(|(_, target, v)| Correspondence { vertex: j, target, weight: v })
            })
            .collect(),
    }
}

/// L_edge for frozen correspondences at φ₁, and ∂L/∂φ₁ (a term of φ₁ alone).
pub fn edge_loss_with_gradient(model: &HandModel, cam: &Camera, p1: &HandParams, corr: &[Correspondence], form: EdgeForm) -> Term {
    let mut out = HandOutput::default();
    model.forward_into(p1, &mut out);
    edge_loss_from(model, cam, &out, p1, corr, form)
}

/// [`edge_loss_with_gradient`] from φ₁'s forward pass `out1`, when the caller has it (the
/// gradient is the hand model's vector–Jacobian product at φ₁, [`HandModel::vertex_vjp_at`]).
pub fn edge_loss_from(
    model: &HandModel,
    cam: &Camera,
    out1: &HandOutput,
    p1: &HandParams,
    corr: &[Correspondence],
    form: EdgeForm,
) -> Term {
    let vertices = &out1.vertices;
    let wsum: f64 = corr.iter().map(|c| c.weight).sum();
    let mut gx = vec![[0.0f64; 3]; vertices.len()];
    if corr.is_empty() || wsum <= 0.0 {
        return Term::of_phi1(0.0, [0.0; NUM_PARAMS]);
    }
    let mut loss = 0.0;
    for c in corr {
        let (p, j) = cam.pinhole_project_with_jacobian(&vertices[c.vertex]);
        let d = [p[0] - c.target[0], p[1] - c.target[1]];
        let d2 = d[0] * d[0] + d[1] * d[1];
        let (l, dl) = match form {
            EdgeForm::IweToVertexReference => {
                let r = (d2 + 4.0).sqrt();
                (r, [d[0] / r, d[1] / r])
            }
            _ => (d2, [2.0 * d[0], 2.0 * d[1]]),
        };
        loss += c.weight * l / wsum;
        for a in 0..3 {
            gx[c.vertex][a] += c.weight / wsum * (dl[0] * j[0][a] + dl[1] * j[1][a]);
        }
    }
    Term::of_phi1(loss, model.vertex_vjp_at(out1, p1, &gx))
}

/// Vertex j's projection π(v_j) and its rows ∂π_d/∂φ = Σ_a ∂π_d/∂X_a ∂X_a/∂φ (d = x, y).
pub(crate) fn projection_rows(cam: &Camera, vertices: &[[f64; 3]], jac: &HandJacobian, j: usize) -> ([f64; 2], [[f64; NUM_PARAMS]; 2]) {
    let (p, jc) = cam.pinhole_project_with_jacobian(&vertices[j]);
    let vr = jac.vertex_rows(j);
    (p, std::array::from_fn(|d| std::array::from_fn(|k| (0..3).map(|a| jc[d][a] * vr[a][k]).sum())))
}

/// L_edge as a least-squares residual vector at φ₁, with the rows ∂r/∂φ₁ (correspondences
/// frozen): L = Σ r². Squared forms: two residuals per pair, r = sqrt(w_i/W)·(π₁(v) − e_i).
/// The reference code's form: one residual per pair, r = sqrt(w_i/W)·(‖π₁(v) − e_i‖² + 4)^¼.
pub fn edge_residuals(
    cam: &Camera,
    vertices: &[[f64; 3]],
    jac: &HandJacobian,
    corr: &[Correspondence],
    form: EdgeForm,
) -> (Vec<f64>, Vec<[f64; NUM_PARAMS]>) {
    let wsum: f64 = corr.iter().map(|c| c.weight).sum();
    let (mut r, mut rows) = (vec![], vec![]);
    if corr.is_empty() || wsum <= 0.0 {
        return (r, rows);
    }
    for c in corr {
        let s = (c.weight / wsum).sqrt();
        let (p, dp) = projection_rows(cam, vertices, jac, c.vertex);
        let d = [p[0] - c.target[0], p[1] - c.target[1]];
        match form {
            EdgeForm::IweToVertexReference => {
                let q = d[0] * d[0] + d[1] * d[1] + 4.0;
                let v = q.powf(0.25);
                r.push(s * v);
                // ∂q^¼ = ¼ q^(−¾) · 2 d·∂π.
                let f = s * 0.5 * q.powf(-0.75);
                rows.push(std::array::from_fn(|k| f * (d[0] * dp[0][k] + d[1] * dp[1][k])));
            }
            _ => {
                for a in 0..2 {
                    r.push(s * d[a]);
                    rows.push(dp[a].map(|x| s * x));
                }
            }
        }
    }
    (r, rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::mesh::{MeshFlow, MeshFlowConfig};
    use crate::iwe::{normalised_times, warp_and_vote};
    use crate::objective::cm::event_flow;
    use crate::sim::{simulate, Gesture, Motion, SimConfig};
    use hand_model::testing::{central, central_each};

    /// The bucketed search for each key pixel's vertex picks what a scan over every vertex
    /// picks (random projections, some invisible, windows at the image's edges, ties).
    #[test]
    fn the_bucketed_vertex_search_equals_the_full_scan() {
        let mut g = hand_model::testing::XorShift::new(9);
        let (w, h) = (60usize, 40usize);
        for hw in [0.5, 3.0, 6.0] {
            let n = 300;
            let proj1: Vec<[f64; 2]> = (0..n).map(|_| [g.uniform() * 70.0 - 5.0, g.uniform() * 50.0 - 5.0]).collect();
            let vis: Vec<bool> = (0..n).map(|_| g.uniform() < 0.7).collect();
            // Quantised weights make ties.
            let weight: Vec<f64> = (0..n).map(|_| (g.uniform() * 4.0).floor()).collect();
            let idx: Vec<usize> = (0..200).map(|_| (g.uniform() * (w * h) as f64) as usize).collect();
            let fast = best_vertices(&idx, w, &proj1, &vis, &weight, hw);
            let mut found = 0;
            for (&k, got) in idx.iter().zip(&fast) {
                let e = [(k % w) as f64, (k / w) as f64];
                let want = (0..n)
                    .filter(|&j| vis[j] && (proj1[j][0] - e[0]).abs() <= hw && (proj1[j][1] - e[1]).abs() <= hw)
                    .map(|j| (j, weight[j] / ((proj1[j][0] - e[0]).powi(2) + (proj1[j][1] - e[1]).powi(2) + 4.0)))
                    .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
                    .map(|(j, _)| j);
                assert_eq!(*got, want, "hw {hw}, pixel {k}");
                found += want.is_some() as usize;
            }
            assert!(found > if hw < 1.0 { 3 } else { 20 }, "hw {hw}: {found}");
        }
    }

    /// The key pixels from the histogram and the partial sort are the full sort's: the m
    /// largest values with a value > 0, best first, ties to the smaller pixel (random values
    /// with many ties and zeros, and values over 600 orders of magnitude with infinities and
    /// NaNs, beyond the histogram's range at both ends; m from 0 to beyond the candidates).
    #[test]
    fn the_key_pixels_equal_a_full_sort() {
        let mut g = hand_model::testing::XorShift::new(21);
        let cases = [(0, 5), (10, 0), (10, 3), (50, 50), (50, 80), (2000, 180), (2000, 1)];
        for ((n, m), wide) in cases.iter().flat_map(|&c| [(c, false), (c, true)]) {
            let mut pixels: Vec<usize> = (0..n).map(|i| i * 7 % 5003).collect();
            // Candidates in any order (the IWE's pixels come in voting order).
            for i in (1..pixels.len()).rev() {
                pixels.swap(i, (g.uniform() * (i + 1) as f64) as usize);
            }
            let mut value = || {
                if !wide {
                    return (g.uniform() * 6.0).floor() - 1.0;
                }
                match (g.uniform() * 20.0) as u32 {
                    0 => f64::INFINITY,
                    1 => f64::NAN,
                    2 => -1.0,
                    _ => 10f64.powf(g.uniform() * 600.0 - 300.0),
                }
            };
            let cand: Vec<(f64, usize)> = pixels.iter().map(|&k| (value(), k)).collect();
            let mut want: Vec<(f64, usize)> = cand.iter().copied().filter(|c| c.0 > 0.0).collect();
            want.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            want.truncate(m);
            let want: Vec<usize> = want.into_iter().map(|c| c.1).collect();
            assert_eq!(top_pixels(cand.into_iter(), m), want, "n {n}, m {m}");
        }
    }

    /// A simulated grab window: the model, the camera settings, φ₀, φ₁ and the forward IWE
    /// under the ground truth's mesh flow.
    fn grab_window() -> (HandModel, SimConfig, HandParams, HandParams, Iwe) {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::Grab, 1.0, 0.4, 0.3, 6);
        let cfg = SimConfig::default();
        let sim = simulate(&model, &motion, &cfg, 0.3, 6);
        let (t0, t1) = (100_000, 166_667);
        let (p0, p1) = (motion.params_at(0.1), motion.params_at(0.166667));
        let w = sim.events.window(t0, t1);
        let mf = MeshFlow::compute(&model, &cfg.camera, &p0, &p1, &MeshFlowConfig::default());
        let iwe = warp_and_vote(&w, &normalised_times(&w, t0, t1), &event_flow(&w, mf.field()), 1.0, 346, 260);
        (model, cfg, p0, p1, iwe)
    }

    /// The residual form reproduces the loss (L = Σ r²) and its gradient (2 Jᵀr), and its rows
    /// match central differences of the residuals (h = 1e-6, bound 1e-6 relative).
    #[test]
    fn edge_residuals_reproduce_the_loss_and_match_central_differences() {
        let (model, cfg, p0, p1, iwe) = grab_window();
        let mut q1 = p1;
        q1.trans[0] += 0.004;
        for form in [EdgeForm::IweToVertex, EdgeForm::IweToVertexReference, EdgeForm::VertexToEvent] {
            let ecfg = EdgeConfig { form, ..EdgeConfig::default() };
            let corr = correspondences(&model, &cfg.camera, &p0, &q1, &iwe, &ecfg);
            assert!(corr.len() > 20, "{form:?}");
            let (out, jac) = model.forward_with_jacobian(&q1);
            let (r, rows) = edge_residuals(&cfg.camera, &out.vertices, &jac, &corr, form);
            let Term { loss: l, d_phi1: g, .. } = edge_loss_from(&model, &cfg.camera, &out, &q1, &corr, form);
            let l2: f64 = r.iter().map(|x| x * x).sum();
            assert!((l - l2).abs() < 1e-9 * l.max(1.0), "{form:?}: {l} vs {l2}");
            let g2: Vec<f64> = (0..NUM_PARAMS).map(|k| 2.0 * r.iter().zip(&rows).map(|(ri, row)| ri * row[k]).sum::<f64>()).collect();
            let gn = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(g.iter().zip(&g2).all(|(a, b)| (a - b).abs() < 1e-9 * gn), "{form:?}");
            const H: f64 = 1e-6;
            for k in [0, 4, 10, 30, 55] {
                let at = |s: f64| {
                    let mut v = q1.to_vec();
                    v[k] += s;
                    let p = HandParams::try_from_slice(&v).unwrap();
                    let (o, j) = model.forward_with_jacobian(&p);
                    edge_residuals(&cfg.camera, &o.vertices, &j, &corr, form).0
                };
                let fd = central_each(at, H);
                let scale = rows.iter().fold(0.0f64, |m, row| m.max(row[k].abs())).max(1e-9);
                for i in 0..r.len() {
                    let fd = fd[i];
                    assert!((fd - rows[i][k]).abs() < 1e-6 * scale, "{form:?} residual {i} param {k}: {} vs {fd}", rows[i][k]);
                }
            }
        }
    }

    #[test]
    fn edge_gradients_match_central_differences_for_every_form() {
        let (model, cfg, p0, p1, iwe) = grab_window();
        // Evaluate away from the ground truth so that gradients are not ~0.
        let mut q1 = p1;
        q1.trans[0] += 0.004;
        q1.pose[5] += 0.1;
        for form in [EdgeForm::IweToVertex, EdgeForm::IweToVertexReference, EdgeForm::VertexToEvent] {
            let ecfg = EdgeConfig { form, ..Default::default() };
            let corr = correspondences(&model, &cfg.camera, &p0, &q1, &iwe, &ecfg);
            assert!(corr.len() > 20, "{form:?}: {} correspondences", corr.len());
            let Term { loss: l, d_phi1: g, .. } = edge_loss_with_gradient(&model, &cfg.camera, &q1, &corr, form);
            let norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(l > 0.0 && norm > 0.0);
            const H: f64 = 1e-6;
            for i in [0usize, 1, 2, 4, 10, 30, 55] {
                let at = |s: f64| {
                    let mut v = q1.to_vec();
                    v[i] += s;
                    edge_loss_with_gradient(&model, &cfg.camera, &HandParams::try_from_slice(&v).unwrap(), &corr, form).loss
                };
                let fd = central(at, H);
                assert!((fd - g[i]).abs() < 1e-6 * norm, "{form:?} ∂L/∂φ[{i}]: analytic {} fd {fd}", g[i]);
            }
        }
    }
}
