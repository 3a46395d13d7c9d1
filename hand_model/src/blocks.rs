//! Vertices in blocks of [`LANES`] consecutive ids, stored structure-of-arrays, for the forward
//! pass.
//!
//! The forward pass and its Jacobian process one block at a time with every per-vertex quantity
//! held as a `[f64; LANES]` lane: the loops over lanes compile to packed SIMD, the per-call
//! kinematics (R^w_k, ω_kq, …) are loaded once per block instead of once per vertex, and the
//! block's Jacobian is one contiguous run of the output (see [`crate::forward::HandJacobian`]).
//! A block runs the union of its vertices' sparsity patterns (weighted joints, non-zero
//! corrective blocks), with zeros where a vertex lacks an entry; neighbouring ids are neighbours
//! on the mesh, so the union is rarely larger than each (the built-in hand: 1.8 weights and 1.0
//! corrective blocks per vertex, 2.0 and 1.1 per block). The last block is padded by repeating
//! the last vertex.
//!
//! Per block the data are, each a lane: v_template `[3]`, shapedirs `[3][10]`, the LBS weights
//! of the pattern's joints `[n_w]`, and the corrective blocks `[n_b][3][9]`.

use crate::dims::{NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES};

/// Vertices per block.
pub(crate) const LANES: usize = 4;
/// One value per vertex of a block.
pub(crate) type Lane = [f64; LANES];

/// The sparsity pattern shared by a block's vertices.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Pattern {
    /// Joints with non-zero LBS weight in some lane.
    pub(crate) weighted: Vec<u8>,
    /// Ancestors-or-self of the weighted joints, children before parents: the joints whose
    /// rotation moves these vertices.
    pub(crate) active: Vec<u8>,
    /// Non-zero posedirs blocks in some lane, by joint k − 1 (k = 1..15).
    pub(crate) blocks: Vec<u8>,
    /// Joints whose columns are structurally non-zero: `active` ∪ {k : block k − 1}, ascending.
    pub(crate) written: Vec<u8>,
    /// `active` minus `weighted`: subtree sums that start at zero.
    pub(crate) unweighted_active: Vec<u8>,
    /// `written` minus `active`: columns with only a pose-corrective part, which starts at zero.
    pub(crate) corrective_only: Vec<u8>,
}

impl Pattern {
    /// Lanes per block in the data.
    pub(crate) fn stride(&self) -> usize {
        3 + 3 * NUM_BETAS + self.weighted.len() + 27 * self.blocks.len()
    }
}

/// All blocks of a model.
#[derive(Debug, Clone, Default)]
pub(crate) struct Blocks {
    /// Distinct patterns.
    pub(crate) patterns: Vec<Pattern>,
    /// Per block: its pattern and the start of its data.
    pub(crate) index: Vec<(u16, u32)>,
    /// The blocks' data (layout in the module doc).
    pub(crate) data: Vec<Lane>,
    /// Number of vertices (the last block may be partial).
    pub(crate) n_vertices: usize,
}

impl Blocks {
    /// Block b: its pattern, its data and its number of real vertices.
    #[inline]
    pub(crate) fn block(&self, b: usize) -> (&Pattern, &[Lane], usize) {
        let (p, start) = self.index[b];
        let pattern = &self.patterns[p as usize];
        (pattern, &self.data[start as usize..][..pattern.stride()], (self.n_vertices - b * LANES).min(LANES))
    }

    /// Number of blocks.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.index.len()
    }
}

/// Lays out the blocks. `weights` `[V][16]`, `v_template` `[V·3]`, `shapedirs` `[V·3][10]`,
/// `posedirs` `[V·3][135]`.
pub(crate) fn build(
    weights: &[f64],
    v_template: &[f64],
    shapedirs: &[f64],
    posedirs: &[f64],
    parents: &[Option<usize>; NUM_JOINTS],
) -> Blocks {
    let n = v_template.len() / 3;
    let block_value = |v: usize, k: usize, c: usize, e: usize| posedirs[(v * 3 + c) * NUM_POSE_FEATURES + 9 * k + e];
    let mut out = Blocks { n_vertices: n, ..Default::default() };
    for first in (0..n).step_by(LANES) {
        let ids: [usize; LANES] = std::array::from_fn(|l| (first + l).min(n - 1));
        let weighted: Vec<u8> =
            (0..NUM_JOINTS).filter(|&j| ids.iter().any(|&v| weights[v * NUM_JOINTS + j] != 0.0)).map(|j| j as u8).collect();
        let blocks: Vec<u8> = (0..NUM_JOINTS - 1)
            .filter(|&k| ids.iter().any(|&v| (0..3).any(|c| (0..9).any(|e| block_value(v, k, c, e) != 0.0))))
            .map(|k| k as u8)
            .collect();
        let mut on = [false; NUM_JOINTS];
        for &j in &weighted {
            let mut k = Some(j as usize);
            while let Some(a) = k {
                on[a] = true;
                k = parents[a];
            }
        }
        let active: Vec<u8> = (0..NUM_JOINTS).rev().filter(|&k| on[k]).map(|k| k as u8).collect();
        let written: Vec<u8> = (0..NUM_JOINTS).filter(|&k| on[k] || (k > 0 && blocks.contains(&(k as u8 - 1)))).map(|k| k as u8).collect();
        let unweighted_active = active.iter().copied().filter(|k| !weighted.contains(k)).collect();
        let corrective_only = written.iter().copied().filter(|k| !active.contains(k)).collect();
        let pattern = Pattern { weighted, active, blocks, written, unweighted_active, corrective_only };
        let p = match out.patterns.iter().position(|q| *q == pattern) {
            Some(p) => p,
            None => {
                out.patterns.push(pattern);
                out.patterns.len() - 1
            }
        };
        out.index.push((p as u16, out.data.len() as u32));
        let pattern = &out.patterns[p];
        let lane = |f: &dyn Fn(usize) -> f64| -> Lane { ids.map(f) };
        for c in 0..3 {
            out.data.push(lane(&|v| v_template[v * 3 + c]));
        }
        for c in 0..3 {
            for b in 0..NUM_BETAS {
                out.data.push(lane(&|v| shapedirs[(v * 3 + c) * NUM_BETAS + b]));
            }
        }
        for &j in &pattern.weighted {
            out.data.push(lane(&|v| weights[v * NUM_JOINTS + j as usize]));
        }
        for &k in &pattern.blocks {
            for c in 0..3 {
                for e in 0..9 {
                    out.data.push(lane(&|v| block_value(v, k as usize, c, e)));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_the_vertices_and_their_patterns_hold_every_non_zero() {
        let m = crate::builtin::load().unwrap();
        let blocks = &m.derived.blocks;
        assert_eq!(blocks.len(), m.n_vertices.div_ceil(LANES));
        let (mut weights, mut correctives) = (0, 0);
        for b in 0..blocks.len() {
            let (p, data, len) = blocks.block(b);
            assert_eq!(data.len(), p.stride());
            weights += p.weighted.len();
            correctives += p.blocks.len();
            for v in (b * LANES..).take(len) {
                for j in 0..NUM_JOINTS {
                    if m.weights[v * NUM_JOINTS + j] != 0.0 {
                        assert!(p.weighted.contains(&(j as u8)), "vertex {v} joint {j}");
                    }
                }
            }
        }
        // The figures quoted in the module doc.
        let per_block = |x: usize| x as f64 / blocks.len() as f64;
        eprintln!("weights per block {:.2}, corrective blocks per block {:.2}", per_block(weights), per_block(correctives));
        assert!(per_block(weights) < 2.1 && per_block(correctives) < 1.2);
    }
}
