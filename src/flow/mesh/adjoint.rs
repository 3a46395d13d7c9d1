//! The mesh flow's adjoint: ∂L/∂φ₀ and ∂L/∂φ₁ for a gradient ∂L/∂F given at pixels, through the
//! sample meshes' vertex–Jacobian products; the flow's Jacobian w.r.t. φ₁ at pixels; the frozen
//! flow the finite-difference tests differentiate.

use super::*;

impl MeshFlow {
    /// The flow recomputed at new parameters with this evaluation's frozen rasters (coverage,
    /// triangles, barycentrics): the function [`MeshFlow::adjoint`] differentiates.
    pub fn frozen(&self, model: &HandModel, p0: &HandParams, p1: &HandParams, cfg: &MeshFlowConfig) -> FlowField {
        let mut copy = self.clone();
        for s in copy.samples.iter_mut() {
            let p = crate::interp::interpolate(model, p0, p1, s.c, cfg.space);
            s.out = model.forward(&p);
        }
        copy.update_speeds();
        copy.clear_field();
        if copy.sparse {
            copy.splat_at();
        } else {
            copy.splat(&model.faces);
        }
        copy.into_field()
    }

    /// ∂L/∂φ₀ and ∂L/∂φ₁ for G = ∂L/∂F (px per window per pixel, row-major).
    pub fn adjoint(&self, model: &HandModel, grad: &[[f64; 2]]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        let w = self.field.width;
        let [x0, y0, x1, y1] = self.bbox;
        let mut sparse = Vec::new();
        let mut take = |k: usize| {
            if grad[k] != [0.0; 2] {
                sparse.push((k as u32, grad[k]));
            }
        };
        if self.sparse {
            self.set.pixels().iter().for_each(|&k| take(k as usize));
        } else {
            (y0..y1).for_each(|y| (x0..x1).for_each(|x| take(y * w + x)));
        }
        self.adjoint_sparse(model, &sparse)
    }

    /// [`MeshFlow::adjoint`] for a G that is non-zero only at the listed pixels (flat index
    /// y·W + x, each listed once): the events' pixels, for the CM term.
    pub fn adjoint_sparse(&self, model: &HandModel, grad: &[(u32, [f64; 2])]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        self.adjoint_sparse_with(model, grad, true)
    }

    /// [`MeshFlow::adjoint_sparse`]; without `phi0` only ∂L/∂φ₁ is computed (∂L/∂φ₀ is returned
    /// as zeros): the c = 0 sample, the mesh at φ₀, then needs no vertex–Jacobian product.
    pub fn adjoint_sparse_with(&self, model: &HandModel, grad: &[(u32, [f64; 2])], phi0: bool) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        self.adjoint_given(model, Given::Pairs(grad), phi0)
    }

    /// [`MeshFlow::adjoint_sparse_with`] for G = `grad[i]` at pixel `pixels[i]` (ascending, each
    /// once; `u32::MAX` entries are ignored). When the pixels begin with the pixel set's (the
    /// CM term's event pixels after [`MeshFlow::compute_at_into`] at them), each slot reads its
    /// entry directly, without looking its pixel up.
    pub fn adjoint_listed_with(
        &self,
        model: &HandModel,
        pixels: &[u32],
        grad: &[[f64; 2]],
        phi0: bool,
    ) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        self.adjoint_given(model, Given::Listed(pixels, grad), phi0)
    }

    /// The adjoint for G given either way.
    fn adjoint_given(&self, model: &HandModel, grad: Given<'_>, phi0: bool) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        let faces = &model.faces;
        let n = self.samples.len();
        let nv = self.samples.first().map_or(0, |s| s.out.vertices.len());
        let w = self.field.width.max(1);
        // ∂L/∂S_k[v] = Σ_x (m_k b_j / M)(x) G(x), sample k's vertices at k·nv.. in one buffer
        // kept between calls.
        let mut scratch = self.adjoint_scratch.borrow_mut();
        let AdjointScratch { gs, slot_grad, gx, inv } = &mut *scratch;
        gs.clear();
        gs.resize(n * nv, [0.0; 2]);
        if self.sparse {
            // G per slot, then each sample's covered slots: no test per (pixel, sample).
            let ns = self.slot_count.len();
            let slot_grad: &[[f64; 2]] = match grad {
                Given::Listed(px, g) if px.len() >= ns && g.len() >= ns && px[..ns] == *self.set.pixels() => &g[..ns],
                _ => {
                    slot_grad.clear();
                    slot_grad.resize(ns, [0.0; 2]);
                    let mut cursor = 0;
                    for (p, g) in grad.pairs() {
                        if let Some(slot) = self.set.slot_walking(&mut cursor, p) {
                            slot_grad[slot] = g;
                        }
                    }
                    slot_grad
                }
            };
            for (s, gk) in self.samples.iter().zip(gs.chunks_exact_mut(nv.max(1))) {
                for h in &s.hits {
                    let slot = h.slot as usize;
                    scatter(gk, h.v, h.b, self.slot_inv[slot], slot_grad[slot]);
                }
            }
        } else {
            for (p, g) in grad.pairs() {
                let m = self.count.get(p as usize).copied().unwrap_or(0);
                if m == 0 {
                    continue;
                }
                let inv = 1.0 / m as f64;
                for (s, gk) in self.samples.iter().zip(gs.chunks_exact_mut(nv.max(1))) {
                    if let Some((t, b)) = s.hit(p, w, None) {
                        scatter(gk, faces[t as usize], b, inv, g);
                    }
                }
            }
        }
        // S_L = S_{L−1}; S_k = (P_L − P_k)/(1 − c_k): ∂L/∂P_k = −∂L/∂S_k/(1 − c_k) for k < L,
        // ∂L/∂P_L = Σ_{k<L} ∂L/∂S_k/(1 − c_k), written over ∂L/∂S in place.
        if n >= 2 {
            let (head, last) = gs.split_at_mut((n - 1) * nv);
            for (a, b) in head[(n - 2) * nv..].iter_mut().zip(last.iter()) {
                a[0] += b[0];
                a[1] += b[1];
            }
            inv.clear();
            inv.extend(self.samples[..n - 1].iter().map(|s| 1.0 / (1.0 - s.c)));
            for v in 0..nv {
                let mut acc = [0.0f64; 2];
                for (k, &inv) in inv.iter().enumerate() {
                    let q = &mut head[k * nv + v];
                    let g = [q[0] * inv, q[1] * inv];
                    acc[0] += g[0];
                    acc[1] += g[1];
                    *q = [-g[0], -g[1]];
                }
                last[v] = acc;
            }
        } else {
            gs.fill([0.0; 2]);
        }
        let (mut g0, mut g1) = ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
        gx.resize(nv, [0.0; 3]);
        for (k, s) in self.samples.iter().enumerate() {
            if !phi0 && s.c == 0.0 {
                // φ(0) = φ₀: nothing of this sample reaches φ₁.
                continue;
            }
            for ((o, x), g) in gx.iter_mut().zip(&s.out.vertices).zip(&gs[k * nv..(k + 1) * nv]) {
                let (_, j) = self.camera.pinhole_project_with_jacobian(x);
                *o = std::array::from_fn(|a| j[0][a] * g[0] + j[1][a] * g[1]);
            }
            let gphi = model.vertex_vjp_at(&s.out, &s.params, gx);
            let (a, b) = s.interp.vjp(&gphi);
            for i in 0..NUM_PARAMS {
                g0[i] += a[i];
                g1[i] += b[i];
            }
        }
        if !phi0 {
            g0 = [0.0; NUM_PARAMS];
        }
        (g0, g1)
    }

    /// ∂F(x)/∂φ₁ with φ₀ held (rows u, v), at the listed pixels (flat index y·W + x), with this
    /// evaluation's frozen rasters; zero where F covers nothing. From F(x) = Σ_k (m_k/M) Σ_j b_j
    /// S_k[v_j], S_k = (P_L − P_k)/(1 − c_k) and ∂P_k[v]/∂φ₁ = (∂π/∂X · ∂X_k[v]/∂φ(c_k)) ·
    /// ∂φ(c_k)/∂φ₁ (the interpolation's block-diagonal Jacobian, applied as its VJP).
    pub fn jacobian_phi1(&self, model: &HandModel, pixels: &[u32]) -> Vec<[[f64; NUM_PARAMS]; 2]> {
        let faces = &model.faces;
        let n = self.samples.len();
        // The sample meshes' vertex Jacobians (the flow itself keeps only their forward passes).
        let jacobians: Vec<_> = self.samples.iter().map(|s| model.forward_with_jacobian(&s.params).1).collect();
        let nv = self.samples.first().map_or(0, |s| s.out.vertices.len());
        let w = self.field.width.max(1);
        // ∂P_k[v]/∂φ₁, computed on first use.
        let mut dp: Vec<Vec<Option<Box<Rows2>>>> = vec![vec![None; nv]; n];
        let mut dproj = |k: usize, v: usize| -> Rows2 {
            if let Some(d) = &dp[k][v] {
                return **d;
            }
            let s = &self.samples[k];
            let (_, j) = self.camera.pinhole_project_with_jacobian(&s.out.vertices[v]);
            let rows = jacobians[k].vertex_rows(v);
            let d: Rows2 = std::array::from_fn(|a| {
                let g: [f64; NUM_PARAMS] = std::array::from_fn(|c| j[a][0] * rows[0][c] + j[a][1] * rows[1][c] + j[a][2] * rows[2][c]);
                s.interp.vjp(&g).1
            });
            dp[k][v] = Some(Box::new(d));
            d
        };
        let mut out = vec![[[0.0; NUM_PARAMS]; 2]; pixels.len()];
        if n < 2 {
            return out;
        }
        let mut cursor = 0;
        for (o, &p) in out.iter_mut().zip(pixels) {
            let slot = self.slot(&mut cursor, p);
            let m = if self.sparse { slot.map_or(0, |i| self.slot_count[i]) } else { self.count.get(p as usize).copied().unwrap_or(0) };
            if m == 0 {
                continue;
            }
            let inv = 1.0 / m as f64;
            for k in 0..n {
                let Some((t, b)) = self.samples[k].hit(p, w, slot) else { continue };
                let src = if k + 1 < n { k } else { n - 2 };
                let scale = inv / (1.0 - self.samples[src].c);
                for (jj, &v) in faces[t as usize].iter().enumerate() {
                    let (dl, ds) = (dproj(n - 1, v as usize), dproj(src, v as usize));
                    let wt = b[jj] * scale;
                    for a in 0..2 {
                        for c in 0..NUM_PARAMS {
                            o[a][c] += wt * (dl[a][c] - ds[a][c]);
                        }
                    }
                }
            }
        }
        out
    }
}
