//! Mesh flow (REFERENCE.md §4) and its adjoint w.r.t. both frames' parameters.
//!
//! For samples c_0 < … < c_L = 1 between φ₀ and φ₁ ([`crate::interp`]): meshes X_k = forward(φ(c_k)),
//! projected vertices P_k = π(X_k) (pinhole, the undistorted event image); vertex image speeds
//! S_k = (P_L − P_k)/(1 − c_k) px per window for k < L, S_L = S_{L−1}; per sample the rasterised
//! front triangle and barycentrics b give F_k(x) = Σ_j b_j S_k[v_j]; the mesh flow is
//! F(x) = Σ_k m_k(x) F_k(x) / Σ_k m_k(x), m_k = 1 where mesh k covers x; 0 off the hand.
//!
//! Frozen within one evaluation (docs/ARCHITECTURE.md): coverage, triangle ids and barycentrics. The
//! adjoint differentiates F through S only: ∂L/∂S_k[v] = Σ_x (m_k b_j / M)(x) ∂L/∂F(x);
//! S → P_L, P_k; P → X by the projection Jacobian; X → φ(c_k) by the hand model's
//! vertex–Jacobian product; φ(c_k) → (φ₀, φ₁) by the interpolation's.
//!
//! The rasters see the hand's front faces only ([`SIDES`]): the surface a pixel shows, and
//! half the triangles to scan.

use hand_model::{HandModel, HandOutput, HandParams, NUM_PARAMS};

use super::FlowField;
use crate::camera::Camera;
use crate::interp::{interpolate_with_jacobian, InterpJacobian, RotationSpace};
use crate::raster::{rasterize_at_into, rasterize_into, PixelSet, PointRaster, Raster, Sides};

/// The triangles the objectives' rasters see (mesh flow, the flow baselines, the edge term's
/// visibility): the front faces. Where the open wrist shows the inside of the mesh the pixel
/// is uncovered, as off the hand ([`crate::raster`]).
pub const SIDES: Sides = Sides::Front;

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

/// Two rows of 61 (∂(u, v)/∂φ).
type Rows2 = [[f64; NUM_PARAMS]; 2];

/// One sample's state, kept for the adjoint.
#[derive(Debug, Clone)]
struct Sample {
    c: f64,
    interp: InterpJacobian,
    /// The forward pass at φ(c_k): its vertices, and what [`HandModel::vertex_vjp_at`] reuses.
    out: HandOutput,
    /// φ(c_k), where the adjoint takes the hand model's vector–Jacobian product.
    params: HandParams,
    /// The raster over the mesh's box (current when `dense`).
    raster: Raster,
    /// The raster at the pixel set's pixels (current when not `dense`).
    points: PointRaster,
    /// Its covered slots resolved (current when not `dense`).
    hits: Vec<SlotHit>,
    dense: bool,
    /// What `out` and the raster were computed from: (model id, φ(c_k),
    /// camera, pixel set generation or `None` for the dense raster).
    key: Option<(u64, HandParams, Camera, Option<u64>)>,
}

/// A covered slot of a sample's point raster, resolved once per raster for the splat and the
/// adjoint: the slot, its triangle's vertices v_j and the barycentrics b_j there.
#[derive(Debug, Clone, Copy)]
struct SlotHit {
    slot: u32,
    v: [u32; 3],
    b: [f64; 3],
}

impl Sample {
    /// Resolves the point raster's covered slots into `hits`.
    fn resolve_hits(&mut self, faces: &[[u32; 3]]) {
        let (points, hits) = (&self.points, &mut self.hits);
        let covered = points.covered();
        hits.resize(covered.len(), SlotHit { slot: 0, v: [0; 3], b: [0.0; 3] });
        for (h, &slot) in hits.iter_mut().zip(covered) {
            let (t, b, _) = points.covered_hit(slot as usize);
            *h = SlotHit { slot, v: faces[t as usize], b };
        }
    }

    /// The triangle and barycentrics at pixel k = y·W + x of an image W wide, whose slot in the
    /// pixel set is `slot` (needed when the raster is a point raster).
    #[inline]
    fn hit(&self, k: u32, w: usize, slot: Option<usize>) -> Option<(u32, [f64; 3])> {
        let h = if self.dense { self.raster.at(k as usize % w, k as usize / w) } else { self.points.hit(slot?) };
        h.map(|(t, b, _)| (t, b))
    }
}

/// Mesh flow with everything its adjoint needs. Its buffers are reused by
/// [`MeshFlow::compute_into`]: a solver evaluating many windows allocates nothing per call, and
/// every image pass is limited to the box the sample meshes cover.
#[derive(Debug, Clone)]
pub struct MeshFlow {
    /// The flow field of [`MeshFlow::compute_into`] ([`MeshFlow::field`]).
    field: FlowField,
    /// The field of [`MeshFlow::compute_at_into`], built from the per-slot flow when first
    /// asked for.
    set_field: std::cell::OnceCell<FlowField>,
    samples: Vec<Sample>,
    /// Projected vertices P_k per sample.
    proj: Vec<Vec<[f64; 2]>>,
    /// S_k per sample and vertex.
    speeds: Vec<Vec<[f64; 2]>>,
    /// Σ_k m_k per pixel (full image; zero outside `bbox`).
    count: Vec<u16>,
    /// Splat sums over `bbox` (scratch).
    sum: Vec<[f64; 2]>,
    /// F and Σ_k m_k per slot of the pixel set (current when `sparse`).
    slot_flow: Vec<[f64; 2]>,
    slot_count: Vec<u16>,
    /// 1/max(1, Σ_k m_k) per slot.
    slot_inv: Vec<f64>,
    /// Union of the samples' raster boxes [x0, x1) × [y0, y1): outside it the field is zero.
    bbox: [usize; 4],
    /// Whether the last call computed the field at the pixel set's pixels only.
    sparse: bool,
    /// The pixels of [`MeshFlow::compute_at_into`], the list it was built from, and a
    /// generation number that changes with it (part of the sample meshes' keys).
    set: PixelSet,
    set_input: Vec<u32>,
    set_generation: u64,
    camera: Camera,
    out: HandOutput,
    /// Buffers of the adjoint.
    adjoint_scratch: std::cell::RefCell<AdjointScratch>,
}

/// Buffers of [`MeshFlow::adjoint_sparse_with`]: ∂L/∂S (then ∂L/∂P) of every sample's vertices,
/// one sample's ∂L/∂X, and the samples' 1/(1 − c_k).
#[derive(Debug, Clone, Default)]
struct AdjointScratch {
    gs: Vec<[f64; 2]>,
    /// ∂L/∂F per slot of the pixel set (zero where G is not given).
    slot_grad: Vec<[f64; 2]>,
    gx: Vec<[f64; 3]>,
    /// 1/(1 − c_k) per sample k < L.
    inv: Vec<f64>,
}

/// ∂L/∂F as an adjoint is given it: (pixel, G) pairs, or the pixels and G in two lists.
#[derive(Clone, Copy)]
enum Given<'a> {
    Pairs(&'a [(u32, [f64; 2])]),
    Listed(&'a [u32], &'a [[f64; 2]]),
}

impl<'a> Given<'a> {
    /// The (pixel, G) pairs.
    fn pairs(self) -> impl Iterator<Item = (u32, [f64; 2])> + 'a {
        let (pairs, listed) = match self {
            Given::Pairs(p) => (p, None),
            Given::Listed(px, g) => (&[][..], Some((px, g))),
        };
        let listed = listed.into_iter().flat_map(|(px, g)| px.iter().copied().zip(g.iter().copied()));
        pairs.iter().copied().chain(listed)
    }
}

/// ∂L/∂S at a triangle's vertices from one (pixel, sample): ∂L/∂S[f_j] += (b_j/M) G.
#[inline(always)]
fn scatter(gk: &mut [[f64; 2]], f: [u32; 3], b: [f64; 3], inv: f64, g: [f64; 2]) {
    for j in 0..3 {
        let wt = b[j] * inv;
        gk[f[j] as usize][0] += wt * g[0];
        gk[f[j] as usize][1] += wt * g[1];
    }
}

impl Default for MeshFlow {
    fn default() -> Self {
        Self {
            field: FlowField::zeros(0, 0),
            set_field: Default::default(),
            samples: vec![],
            proj: vec![],
            speeds: vec![],
            count: vec![],
            sum: vec![],
            slot_flow: vec![],
            slot_count: vec![],
            slot_inv: vec![],
            bbox: [0; 4],
            sparse: false,
            set: PixelSet::default(),
            set_input: vec![],
            set_generation: 0,
            camera: Camera { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0, width: 0, height: 0, distortion: Default::default() },
            out: HandOutput::default(),
            adjoint_scratch: Default::default(),
        }
    }
}

/// The mesh flow at the slots of its pixel set ([`MeshFlow::at_set`]).
#[derive(Debug, Clone, Copy)]
pub struct SetFlow<'a> {
    /// The image's width (px).
    pub width: usize,
    /// The image's height (px).
    pub height: usize,
    /// The set's pixels y·W + x, ascending, each once.
    pub pixels: &'a [u32],
    /// F per slot ((0, 0) where no sample covers it).
    pub flow: &'a [[f64; 2]],
    /// Σ_k m_k per slot (0: not covered).
    pub count: &'a [u16],
}

impl MeshFlow {
    /// Computes the mesh flow of the window from φ₀ to φ₁.
    pub fn compute(model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig) -> Self {
        let mut mf = Self::default();
        mf.compute_into(model, cam, p0, p1, cfg);
        mf
    }

    /// [`MeshFlow::compute`] into this value's buffers.
    pub fn compute_into(&mut self, model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig) {
        self.prepare(model, cam, p0, p1, cfg, false);
        self.clear_field();
        self.sparse = false;
        self.splat(&model.faces);
    }

    /// [`MeshFlow::compute_into`] with the field computed only at `pixels` (flat y·W + x;
    /// duplicates and pixels outside the image are ignored) and zero elsewhere: all a term
    /// needs that reads the flow at the events' pixels (the CM term). The sample meshes are
    /// rasterised at those pixels only ([`PointRaster`]). The adjoints take gradients at these
    /// pixels.
    pub fn compute_at_into(
        &mut self,
        model: &HandModel,
        cam: &Camera,
        (p0, p1): (&HandParams, &HandParams),
        cfg: &MeshFlowConfig,
        pixels: &[u32],
    ) {
        // What the last call wrote goes first (its box or its pixel set).
        self.clear_field();
        let (w, h) = (cam.width as usize, cam.height as usize);
        if self.set_input != pixels || self.field.width != w || self.field.height != h {
            self.set_input.clear();
            self.set_input.extend_from_slice(pixels);
            self.set.rebuild_with_table(w, h, pixels);
            self.set_generation += 1;
        }
        self.prepare(model, cam, p0, p1, cfg, true);
        self.sparse = true;
        self.splat_at();
    }

    /// The sample meshes (forward pass, Jacobian, raster) and their speeds, rasterised at the
    /// pixel set (`at_set`) or densely.
    fn prepare(&mut self, model: &HandModel, cam: &Camera, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig, at_set: bool) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        if self.field.width != w || self.field.height != h {
            self.field = FlowField::zeros(w, h);
            self.count = vec![0; w * h];
            self.bbox = [0; 4];
            self.sparse = false;
        }
        self.camera = *cam;
        let n = cfg.samples.len();
        self.samples.truncate(n);
        for (k, &c) in cfg.samples.iter().enumerate() {
            let (p, interp) = interpolate_with_jacobian(model, p0, p1, c, cfg.space);
            if k == self.samples.len() {
                self.samples.push(Sample {
                    c,
                    interp: interp.clone(),
                    out: HandOutput::default(),
                    params: p,
                    raster: Raster::default(),
                    points: PointRaster::default(),
                    hits: vec![],
                    dense: true,
                    key: None,
                });
            }
            let s = &mut self.samples[k];
            s.c = c;
            s.interp = interp;
            let dense = !at_set;
            // A sample mesh whose parameters (and raster kind) equal those of the last call
            // (the c = 0 mesh at φ₀, which a fit holds) keeps its forward pass and raster.
            let key = Some((model.id(), p, *cam, (!dense).then_some(self.set_generation)));
            if s.key != key {
                model.forward_into(&p, &mut self.out);
                s.params = p;
                // The forward pass becomes the sample's; its buffers get the old one's, which
                // the next forward pass overwrites.
                std::mem::swap(&mut s.out, &mut self.out);
                if dense {
                    rasterize_into(cam, &s.out.vertices, &model.faces, SIDES, &mut s.raster);
                } else {
                    rasterize_at_into(cam, &s.out.vertices, &model.faces, SIDES, &self.set, &mut s.points);
                    s.resolve_hits(&model.faces);
                }
                s.dense = dense;
                s.key = key;
            }
        }
        self.update_speeds();
    }

    /// Zeroes what the last dense splat wrote (its box), and drops a field built from the slots.
    fn clear_field(&mut self) {
        let w = self.field.width;
        let [bx0, by0, bx1, by1] = self.bbox;
        for y in by0..by1 {
            let r = y * w;
            self.field.flow[r + bx0..r + bx1].fill([0.0; 2]);
            self.field.covered[r + bx0..r + bx1].fill(false);
            self.count[r + bx0..r + bx1].fill(0);
        }
        self.bbox = [0; 4];
        self.set_field.take();
    }

    /// F(x) at the pixel set's slots (the same sums in the same order as [`Self::splat`]):
    /// each sample adds its speeds at the slots it covers, then every slot takes the mean
    /// (zero where no sample covers it), without a test per slot. The dense field is not
    /// written ([`MeshFlow::field`] builds it when asked for).
    fn splat_at(&mut self) {
        // (Every sample holds a point raster at the set here, its hits resolved.)
        let n = self.set.pixels().len();
        let (flow, count, inv) = (&mut self.slot_flow, &mut self.slot_count, &mut self.slot_inv);
        flow.clear();
        flow.resize(n, [0.0; 2]);
        count.clear();
        count.resize(n, 0);
        for (s, speed) in self.samples.iter().zip(&self.speeds) {
            for h in &s.hits {
                let (slot, [i, j, k], b) = (h.slot as usize, h.v, h.b);
                let (a, bb, c) = (speed[i as usize], speed[j as usize], speed[k as usize]);
                let q = &mut flow[slot];
                q[0] += b[0] * a[0] + b[1] * bb[0] + b[2] * c[0];
                q[1] += b[0] * a[1] + b[1] * bb[1] + b[2] * c[1];
                count[slot] += 1;
            }
        }
        inv.clear();
        inv.extend(count.iter().map(|&m| 1.0 / m.max(1) as f64));
        for (q, &inv) in flow.iter_mut().zip(&*inv) {
            // 1/M where M > 0; an uncovered slot's zero sum stays zero.
            *q = [q[0] * inv, q[1] * inv];
        }
    }

    /// The flow field: over the sample meshes' box after [`MeshFlow::compute_into`], at the
    /// pixel set's pixels (zero elsewhere) after [`MeshFlow::compute_at_into`].
    pub fn field(&self) -> &FlowField {
        if !self.sparse {
            return &self.field;
        }
        self.set_field.get_or_init(|| {
            let mut f = FlowField::zeros(self.field.width, self.field.height);
            for ((&p, &q), &m) in self.set.pixels().iter().zip(&self.slot_flow).zip(&self.slot_count) {
                f.flow[p as usize] = q;
                f.covered[p as usize] = m > 0;
            }
            f
        })
    }

    /// F at pixel (x, y), as [`MeshFlow::field`] holds it, without building that field after
    /// [`MeshFlow::compute_at_into`] (zero outside the image and, then, off the set).
    pub fn flow_at(&self, x: usize, y: usize) -> [f64; 2] {
        if !self.sparse {
            return self.field.at(x, y);
        }
        let inside = x < self.field.width && y < self.field.height;
        let slot = if inside { self.set.slot((y * self.field.width + x) as u32) } else { None };
        slot.map_or([0.0; 2], |i| self.slot_flow[i])
    }

    /// The flow field, owned ([`MeshFlow::field`]).
    pub fn into_field(self) -> FlowField {
        if self.sparse {
            self.field().clone()
        } else {
            self.field
        }
    }

    /// The flow at the pixel set's slots after [`MeshFlow::compute_at_into`] (`None` after
    /// [`MeshFlow::compute_into`]).
    pub fn at_set(&self) -> Option<SetFlow<'_>> {
        self.sparse.then(|| SetFlow {
            width: self.field.width,
            height: self.field.height,
            pixels: self.set.pixels(),
            flow: &self.slot_flow,
            count: &self.slot_count,
        })
    }

    /// P_k and S_k from the sample meshes.
    fn update_speeds(&mut self) {
        let n = self.samples.len();
        let cam = self.camera;
        self.proj.resize_with(n, Vec::new);
        self.speeds.resize_with(n, Vec::new);
        for (s, p) in self.samples.iter().zip(&mut self.proj) {
            p.clear();
            p.extend(s.out.vertices.iter().map(|x| cam.pinhole_project(x)));
        }
        if n == 0 {
            return;
        }
        for k in 0..n {
            let src = if k + 1 < n { k } else { n.saturating_sub(2) };
            let inv = 1.0 / (1.0 - self.samples[src].c);
            let (a, b) = (&self.proj[src], &self.proj[n - 1]);
            let sp = &mut self.speeds[k];
            sp.clear();
            if n >= 2 {
                sp.extend(a.iter().zip(b).map(|(a, b)| [(b[0] - a[0]) * inv, (b[1] - a[1]) * inv]));
            } else {
                sp.resize(a.len(), [0.0; 2]);
            }
        }
    }

    /// F(x) from the speeds and the frozen rasters, written over the union of the raster boxes
    /// (on a cleared field).
    fn splat(&mut self, faces: &[[u32; 3]]) {
        let w = self.field.width;
        let rasters = self.samples.iter().map(|s| &s.raster).filter(|r| r.width > 0 && r.height > 0);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for r in rasters.clone() {
            x0 = x0.min(r.x0);
            y0 = y0.min(r.y0);
            x1 = x1.max(r.x0 + r.width);
            y1 = y1.max(r.y0 + r.height);
        }
        if x0 >= x1 || y0 >= y1 {
            self.bbox = [0; 4];
            return;
        }
        self.bbox = [x0, y0, x1, y1];
        let bw = x1 - x0;
        self.sum.clear();
        self.sum.resize(bw * (y1 - y0), [0.0; 2]);
        for (s, speed) in self.samples.iter().zip(&self.speeds) {
            for (x, y, t, b) in s.raster.covered() {
                let f = faces[t as usize];
                let (a, bb, c) = (speed[f[0] as usize], speed[f[1] as usize], speed[f[2] as usize]);
                let q = &mut self.sum[(y - y0) * bw + (x - x0)];
                q[0] += b[0] * a[0] + b[1] * bb[0] + b[2] * c[0];
                q[1] += b[0] * a[1] + b[1] * bb[1] + b[2] * c[1];
                self.count[y * w + x] += 1;
            }
        }
        for y in y0..y1 {
            let (r, rb) = (y * w, (y - y0) * bw);
            for x in x0..x1 {
                let m = self.count[r + x];
                if m > 0 {
                    let q = self.sum[rb + x - x0];
                    let inv = 1.0 / m as f64;
                    self.field.flow[r + x] = [q[0] * inv, q[1] * inv];
                    self.field.covered[r + x] = true;
                }
            }
        }
    }

    /// Pixel k's slot in the pixel set, when the last call rasterised at it, for pixels asked
    /// for in ascending order ([`PixelSet::slot_walking`]; `cursor` starts at 0).
    fn slot(&self, cursor: &mut usize, k: u32) -> Option<usize> {
        if self.sparse {
            self.set.slot_walking(cursor, k)
        } else {
            None
        }
    }

    /// Number of sample meshes.
    pub fn n_samples(&self) -> usize {
        self.samples.len()
    }

    /// The raster of sample k (over the mesh's box after [`MeshFlow::compute_into`]; empty or
    /// stale after [`MeshFlow::compute_at_into`]).
    pub fn raster(&self, k: usize) -> &Raster {
        &self.samples[k].raster
    }

    /// Maps ∂L/∂φ(c_k) to (∂L/∂φ₀, ∂L/∂φ₁) through sample k's interpolation.
    pub fn sample_vjp(&self, k: usize, g: &[f64; NUM_PARAMS]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        self.samples[k].interp.vjp(g)
    }

    /// Sample k's c, forward pass (vertices), parameters φ(c_k) and raster (see
    /// [`MeshFlow::raster`] for when it is current).
    pub fn sample(&self, k: usize) -> (f64, &HandOutput, &HandParams, &Raster) {
        let s = &self.samples[k];
        (s.c, &s.out, &s.params, &s.raster)
    }
}

mod adjoint;

#[cfg(test)]
mod tests;
