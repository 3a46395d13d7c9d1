//! The per-chunk arithmetic of the forward pass and its Jacobian ([`crate::blocks`] explains the
//! chunks): every per-vertex quantity is a `[f64; LANES]` lane, so the loops over lanes compile
//! to packed SIMD. On x86-64 CPUs with AVX2 and FMA (detected at run time, as every x86-64 CPU
//! since 2013–2015 has them) the same code is compiled a second time with both enabled: 4-wide
//! instead of SSE2's 2-wide, and every `a·b + c` ([`Madd`]) one fused instruction. The two builds
//! differ in rounding only (FMA rounds once), ~1e-16 relative; each is deterministic.

use crate::blocks::{Blocks, Lane, Pattern, LANES};
use crate::dims::{NUM_BETAS, NUM_JOINTS};
use crate::kinematics::Flat;
use crate::params::{BETAS, GLOBAL_ORIENT, NUM_PARAMS};

use crate::cpu::has_avx2_fma;

/// Vertices (+ trans) of every chunk, forward only, and each chunk's v_p (`rest`, one entry
/// per chunk) for [`crate::HandModel::vertex_vjp_at`].
pub(crate) fn forward(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    trans: &[f64; 3],
    s: &mut Scratch,
    vertices: &mut [[f64; 3]],
    rest: &mut [[Lane; 3]],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        avx2::forward(blocks, betas, f, trans, s, vertices, rest);
        return;
    }
    forward_blocks::<Separate>(blocks, betas, f, trans, s, vertices, rest);
}

/// Vertices (+ trans) of every chunk and their Jacobian (`jac`: `[61][3][V]`; only the
/// structurally non-zero entries other than ∂v/∂trans are written).
pub(crate) fn with_jacobian(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    trans: &[f64; 3],
    s: &mut Scratch,
    vertices: &mut [[f64; 3]],
    jac: &mut [Lane],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        avx2::with_jacobian(blocks, betas, f, trans, s, vertices, jac);
        return;
    }
    jacobian_blocks::<Separate>(blocks, betas, f, trans, s, vertices, jac);
}

/// The lane sums of [`crate::vjp`] over every block with a non-zero g (`rest`: each block's
/// v_p from the forward pass at the same φ, or `None` to compute it).
pub(crate) fn vjp_sums(blocks: &Blocks, betas: &[f64; NUM_BETAS], f: &Flat, g: &[[f64; 3]], rest: Option<&[[Lane; 3]]>, s: &mut Sums) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        avx2::vjp_sums(blocks, betas, f, g, rest, s);
        return;
    }
    sums_blocks::<Separate>(blocks, betas, f, g, rest, s);
}

/// [`with_jacobian`] forced onto the baseline build (to test it on machines that have AVX2).
#[cfg(test)]
pub(crate) fn with_jacobian_baseline(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    trans: &[f64; 3],
    s: &mut Scratch,
    vertices: &mut [[f64; 3]],
    jac: &mut [Lane],
) {
    jacobian_blocks::<Separate>(blocks, betas, f, trans, s, vertices, jac);
}

/// The AVX2 + FMA builds. One of the two `unsafe` places of the workspace (the other: the point
/// raster's AVX2 groups in `evhandfit::raster`): calling a `#[target_feature]`
/// function, whose one requirement is that the CPU has the features.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::*;

    pub(super) fn forward(
        blocks: &Blocks,
        betas: &[f64; NUM_BETAS],
        f: &Flat,
        trans: &[f64; 3],
        s: &mut Scratch,
        vertices: &mut [[f64; 3]],
        rest: &mut [[Lane; 3]],
    ) {
        #[target_feature(enable = "avx2,fma")]
        fn run(
            blocks: &Blocks,
            betas: &[f64; NUM_BETAS],
            f: &Flat,
            trans: &[f64; 3],
            s: &mut Scratch,
            vertices: &mut [[f64; 3]],
            rest: &mut [[Lane; 3]],
        ) {
            forward_blocks::<Fused>(blocks, betas, f, trans, s, vertices, rest);
        }
        debug_assert!(has_avx2_fma());
        // SAFETY: only called after `has_avx2_fma()` returned true.
        unsafe { run(blocks, betas, f, trans, s, vertices, rest) }
    }

    pub(super) fn with_jacobian(
        blocks: &Blocks,
        betas: &[f64; NUM_BETAS],
        f: &Flat,
        trans: &[f64; 3],
        s: &mut Scratch,
        vertices: &mut [[f64; 3]],
        jac: &mut [Lane],
    ) {
        #[target_feature(enable = "avx2,fma")]
        fn run(
            blocks: &Blocks,
            betas: &[f64; NUM_BETAS],
            f: &Flat,
            trans: &[f64; 3],
            s: &mut Scratch,
            vertices: &mut [[f64; 3]],
            jac: &mut [Lane],
        ) {
            jacobian_blocks::<Fused>(blocks, betas, f, trans, s, vertices, jac);
        }
        debug_assert!(has_avx2_fma());
        // SAFETY: only called after `has_avx2_fma()` returned true.
        unsafe { run(blocks, betas, f, trans, s, vertices, jac) }
    }

    pub(super) fn vjp_sums(blocks: &Blocks, betas: &[f64; NUM_BETAS], f: &Flat, g: &[[f64; 3]], rest: Option<&[[Lane; 3]]>, s: &mut Sums) {
        #[target_feature(enable = "avx2,fma")]
        fn run(blocks: &Blocks, betas: &[f64; NUM_BETAS], f: &Flat, g: &[[f64; 3]], rest: Option<&[[Lane; 3]]>, s: &mut Sums) {
            sums_blocks::<Fused>(blocks, betas, f, g, rest, s);
        }
        debug_assert!(has_avx2_fma());
        // SAFETY: only called after `has_avx2_fma()` returned true.
        unsafe { run(blocks, betas, f, g, rest, s) }
    }
}

/// Every block, forward only.
#[inline(always)]
fn forward_blocks<M: Madd>(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    trans: &[f64; 3],
    s: &mut Scratch,
    vertices: &mut [[f64; 3]],
    rest: &mut [[Lane; 3]],
) {
    for ((b, out), vp) in vertices.chunks_mut(LANES).enumerate().zip(rest.iter_mut()) {
        let (pattern, data, _) = blocks.block(b);
        let v = block_forward::<M>(pattern, data, betas, f, s);
        *vp = s.vp;
        store_vertices(&v, trans, out);
    }
}

/// Every block with its Jacobian (`jac`: one `[61][3]` run of lanes per block; only the
/// pattern's entries written).
#[inline(always)]
fn jacobian_blocks<M: Madd>(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    trans: &[f64; 3],
    s: &mut Scratch,
    vertices: &mut [[f64; 3]],
    jac: &mut [Lane],
) {
    for (b, (out, jb)) in vertices.chunks_mut(LANES).zip(jac.chunks_exact_mut(3 * NUM_PARAMS)).enumerate() {
        let Ok(cols) = <&mut [[Lane; 3]; NUM_PARAMS]>::try_from(jb.as_chunks_mut::<3>().0) else { unreachable!("chunks of 183") };
        let (pattern, data, _) = blocks.block(b);
        let v = block_with_jacobian::<M>(pattern, data, betas, f, s);
        store_vertices(&v, trans, out);
        // Column c of the block holds its three coordinates' lanes.
        for &k in &pattern.written {
            let k = k as usize;
            for q in 0..3 {
                cols[GLOBAL_ORIENT + 3 * k + q] = s.rot[k][q];
            }
        }
        // Element-wise on purpose: `copy_from_slice` here became a `memcpy` call (+6 % instructions).
        #[allow(clippy::manual_memcpy)]
        for b in 0..NUM_BETAS {
            cols[BETAS + b] = s.shape[b];
        }
    }
}

/// Per-chunk work lanes ([`crate::blocks`]). The joint-indexed arrays are written and read only
/// at the chunk's pattern joints.
pub(crate) struct Scratch {
    /// v_p.
    vp: [Lane; 3],
    /// Subtree sums U_k = Σ_{j∈sub(k)} w_j y_j.
    u: [[Lane; 3]; NUM_JOINTS],
    /// Subtree weights W_k = Σ_{j∈sub(k)} w_j.
    ws: [Lane; NUM_JOINTS],
    /// ∂v_p/∂θ_(k+1)q per corrective block of the pattern (by position), `[c][q]`.
    corr: [[[Lane; 3]; 3]; NUM_JOINTS - 1],
    /// ∂v/∂θ_kq `[k][q][a]`.
    rot: [[[Lane; 3]; 3]; NUM_JOINTS],
    /// ∂v/∂β `[b][a]`.
    shape: [[Lane; 3]; NUM_BETAS],
}

impl Default for Scratch {
    fn default() -> Self {
        let z = [0.0; LANES];
        Scratch {
            vp: [z; 3],
            u: [[z; 3]; NUM_JOINTS],
            ws: [z; NUM_JOINTS],
            corr: [[[z; 3]; 3]; NUM_JOINTS - 1],
            rot: [[[z; 3]; 3]; NUM_JOINTS],
            shape: [[z; 3]; NUM_BETAS],
        }
    }
}

/// `a·b + c`: two roundings in the baseline build, one (FMA) in the AVX2 + FMA build.
pub(crate) trait Madd {
    fn madd(a: f64, b: f64, c: f64) -> f64;
}

/// Multiply, then add.
pub(crate) struct Separate;

impl Madd for Separate {
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// Fused multiply-add (only where the CPU has FMA: elsewhere `mul_add` is a slow library call).
pub(crate) struct Fused;

impl Madd for Fused {
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

/// The chunk's data split as in [`crate::blocks`]: v_template `[3]`, shapedirs `[3·10]`, weights,
/// corrective blocks `[n_b·27]`.
fn split<'d>(g: &Pattern, data: &'d [Lane]) -> (&'d [Lane], &'d [Lane], &'d [Lane], &'d [Lane]) {
    let (vt, rest) = data.split_at(3);
    let (sd, rest) = rest.split_at(3 * NUM_BETAS);
    let (w, pd) = rest.split_at(g.weighted.len());
    (vt, sd, w, pd)
}

/// v_s = v_template + S β, per lane.
#[inline(always)]
fn shaped<M: Madd>(vt: &[Lane], sd: &[Lane], betas: &[f64; NUM_BETAS]) -> [Lane; 3] {
    let mut x = [vt[0], vt[1], vt[2]];
    for c in 0..3 {
        for (b, &beta) in betas.iter().enumerate() {
            let s = &sd[c * NUM_BETAS + b];
            for l in 0..LANES {
                x[c][l] = M::madd(s[l], beta, x[c][l]);
            }
        }
    }
    x
}

/// y_j = R^w_j v_p + T_j for one joint, per lane.
#[inline(always)]
pub(crate) fn transformed<M: Madd>(f: &Flat, j: usize, vp: &[Lane; 3]) -> [Lane; 3] {
    let (r, t) = (&f.rw[j], &f.tk[j]);
    let mut y = [[0.0; LANES]; 3];
    for a in 0..3 {
        for l in 0..LANES {
            y[a][l] = M::madd(r[3 * a], vp[0][l], M::madd(r[3 * a + 1], vp[1][l], M::madd(r[3 * a + 2], vp[2][l], t[a])));
        }
    }
    y
}

/// A block's v_p = v_s + Σ_k P_k vec(R_k − I) and its shapedirs, weights and corrective
/// blocks.
pub(crate) struct Parts<'d> {
    /// v_p.
    pub(crate) vp: [Lane; 3],
    /// Shapedirs `[3·10]`.
    pub(crate) sd: &'d [Lane],
    /// The pattern's weights.
    pub(crate) w: &'d [Lane],
    /// Corrective blocks `[n_b·27]`.
    pub(crate) pd: &'d [Lane],
}

/// [`Parts`] of one block whose v_p is known.
#[inline(always)]
pub(crate) fn block_parts_given<'d>(g: &Pattern, data: &'d [Lane], vp: [Lane; 3]) -> Parts<'d> {
    let (_, sd, w, pd) = split(g, data);
    Parts { vp, sd, w, pd }
}

/// [`Parts`] of one block.
#[inline(always)]
pub(crate) fn block_vertex_parts<'d, M: Madd>(g: &Pattern, data: &'d [Lane], betas: &[f64; NUM_BETAS], f: &Flat) -> Parts<'d> {
    let (vt, sd, w, pd) = split(g, data);
    let mut vp = shaped::<M>(vt, sd, betas);
    for (&k, pd) in g.blocks.iter().zip(pd.chunks_exact(27)) {
        let feat = &f.kin.feat[9 * k as usize..][..9];
        for c in 0..3 {
            for e in 0..9 {
                let x = &pd[9 * c + e];
                for l in 0..LANES {
                    vp[c][l] = M::madd(x[l], feat[e], vp[c][l]);
                }
            }
        }
    }
    Parts { vp, sd, w, pd }
}

/// Forward only: v = Σ_j w_j (R^w_j v_p + T_j), v_p = v_s + Σ_k P_k vec(R_k − I).
#[inline(always)]
fn block_forward<M: Madd>(g: &Pattern, data: &[Lane], betas: &[f64; NUM_BETAS], f: &Flat, s: &mut Scratch) -> [Lane; 3] {
    let Parts { vp, w, .. } = block_vertex_parts::<M>(g, data, betas, f);
    s.vp = vp;
    let mut v = [[0.0; LANES]; 3];
    for (wj, &j) in w.iter().zip(&g.weighted) {
        let y = transformed::<M>(f, j as usize, &s.vp);
        for a in 0..3 {
            for l in 0..LANES {
                v[a][l] = M::madd(wj[l], y[a][l], v[a][l]);
            }
        }
    }
    v
}

/// Vertices (without trans) and, into `s.rot` / `s.shape`, their Jacobian at the pattern's
/// columns: ∂v/∂θ_kq = ω_kq × (U_k − W_k t^w_k) + M ∂v_p/∂θ_kq, ∂v/∂β = M S + Σ_j w_j ∂T_j/∂β.
#[inline(always)]
fn block_with_jacobian<M: Madd>(g: &Pattern, data: &[Lane], betas: &[f64; NUM_BETAS], f: &Flat, s: &mut Scratch) -> [Lane; 3] {
    let (vt, sd, w, pd) = split(g, data);
    let z = [0.0; LANES];
    // v_p and ∂v_p/∂θ: each 3×9 block times [D_k | f_k] (9×4), e outermost.
    s.vp = shaped::<M>(vt, sd, betas);
    for (kb, (&k, pd)) in g.blocks.iter().zip(pd.chunks_exact(27)).enumerate() {
        let df = &f.kin.df[k as usize];
        let mut acc = [[z; 4]; 3];
        for e in 0..9 {
            let d = &df[e];
            for c in 0..3 {
                let x = &pd[9 * c + e];
                for q in 0..4 {
                    for l in 0..LANES {
                        acc[c][q][l] = M::madd(x[l], d[q], acc[c][q][l]);
                    }
                }
            }
        }
        for c in 0..3 {
            for l in 0..LANES {
                s.vp[c][l] += acc[c][3][l];
            }
            s.corr[kb][c] = [acc[c][0], acc[c][1], acc[c][2]];
        }
    }
    // u_j = w_j y_j, M, then subtree sums (children first).
    for &k in &g.unweighted_active {
        s.u[k as usize] = [z; 3];
        s.ws[k as usize] = z;
    }
    let mut m = [z; 9];
    for (wj, &j) in w.iter().zip(&g.weighted) {
        let j = j as usize;
        let y = transformed::<M>(f, j, &s.vp);
        for a in 0..3 {
            for l in 0..LANES {
                s.u[j][a][l] = wj[l] * y[a][l];
            }
        }
        s.ws[j] = *wj;
        let r = &f.rw[j];
        for e in 0..9 {
            for l in 0..LANES {
                m[e][l] = M::madd(wj[l], r[e], m[e][l]);
            }
        }
    }
    for &k in &g.active {
        if let Some(par) = f.parents[k as usize] {
            let (uk, wk) = (s.u[k as usize], s.ws[k as usize]);
            for a in 0..3 {
                for l in 0..LANES {
                    s.u[par][a][l] += uk[a][l];
                }
            }
            for l in 0..LANES {
                s.ws[par][l] += wk[l];
            }
        }
    }
    // Rigid rotation columns; corrective-only joints start at zero.
    for &k in &g.corrective_only {
        s.rot[k as usize] = [[z; 3]; 3];
    }
    for &k in &g.active {
        let k = k as usize;
        let (tw, ws, u) = (&f.tw[k], &s.ws[k], &s.u[k]);
        let mut lever = [z; 3];
        for a in 0..3 {
            for l in 0..LANES {
                lever[a][l] = M::madd(-tw[a], ws[l], u[a][l]);
            }
        }
        for q in 0..3 {
            let [ox, oy, oz] = f.omega[k][q];
            let r = &mut s.rot[k][q];
            for l in 0..LANES {
                r[0][l] = M::madd(oy, lever[2][l], -oz * lever[1][l]);
                r[1][l] = M::madd(oz, lever[0][l], -ox * lever[2][l]);
                r[2][l] = M::madd(ox, lever[1][l], -oy * lever[0][l]);
            }
        }
    }
    // Pose correctives: + M ∂v_p/∂θ_kq.
    for (kb, &k) in g.blocks.iter().enumerate() {
        let cb = &s.corr[kb];
        for q in 0..3 {
            for a in 0..3 {
                for l in 0..LANES {
                    let r = &mut s.rot[k as usize + 1][q][a][l];
                    *r =
                        M::madd(m[3 * a][l], cb[0][q][l], M::madd(m[3 * a + 1][l], cb[1][q][l], M::madd(m[3 * a + 2][l], cb[2][q][l], *r)));
                }
            }
        }
    }
    // Shape.
    for a in 0..3 {
        let mut d = [z; NUM_BETAS];
        for c in 0..3 {
            let mc = &m[3 * a + c];
            for b in 0..NUM_BETAS {
                let sdb = &sd[c * NUM_BETAS + b];
                for l in 0..LANES {
                    d[b][l] = M::madd(mc[l], sdb[l], d[b][l]);
                }
            }
        }
        for (wj, &j) in w.iter().zip(&g.weighted) {
            let t = &f.kin.dtk[j as usize][a];
            for b in 0..NUM_BETAS {
                for l in 0..LANES {
                    d[b][l] = M::madd(wj[l], t[b], d[b][l]);
                }
            }
        }
        for b in 0..NUM_BETAS {
            s.shape[b][a] = d[b];
        }
    }
    s.u[0]
}

/// Writes the block's real vertices (+ trans) into `out` (at most [`LANES`]).
#[inline]
fn store_vertices(v: &[Lane; 3], trans: &[f64; 3], out: &mut [[f64; 3]]) {
    for (l, x) in out.iter_mut().enumerate() {
        *x = [v[0][l] + trans[0], v[1][l] + trans[1], v[2][l] + trans[2]];
    }
}

/// Lane-wise sums over the blocks (summed across lanes once at the end).
pub(crate) struct Sums {
    /// Z_j.
    pub(crate) z: [[Lane; 3]; NUM_JOINTS],
    /// b_j.
    pub(crate) b: [[Lane; 3]; NUM_JOINTS],
    /// Q_k (k = 1..15 at k − 1).
    pub(crate) q: [[Lane; 9]; NUM_JOINTS - 1],
    /// Σ h_c S[c][b].
    pub(crate) shape: [Lane; NUM_BETAS],
    /// Σ g.
    pub(crate) trans: [Lane; 3],
}

/// The lane sums of every block with a non-zero g.
#[inline(always)]
pub(crate) fn sums_blocks<M: Madd>(
    blocks: &Blocks,
    betas: &[f64; NUM_BETAS],
    f: &Flat,
    g: &[[f64; 3]],
    rest: Option<&[[Lane; 3]]>,
    s: &mut Sums,
) {
    for (b, gb) in g.chunks(LANES).enumerate() {
        let mut gl = [[0.0f64; LANES]; 3];
        for (l, v) in gb.iter().enumerate() {
            for a in 0..3 {
                gl[a][l] = v[a];
            }
        }
        if gl.iter().flatten().all(|&x| x == 0.0) {
            continue;
        }
        let (pattern, data, _) = blocks.block(b);
        let parts = match rest {
            Some(r) => block_parts_given(pattern, data, r[b]),
            None => block_vertex_parts::<M>(pattern, data, betas, f),
        };
        // Σ g, and per weighted joint Z_j += w (y × g), b_j += w g; M = Σ w R^w_j.
        let mut m = [[0.0; LANES]; 9];
        for a in 0..3 {
            for l in 0..LANES {
                s.trans[a][l] += gl[a][l];
            }
        }
        for (wj, &j) in parts.w.iter().zip(&pattern.weighted) {
            let j = j as usize;
            let y = transformed::<M>(f, j, &parts.vp);
            let (zj, bj) = (&mut s.z[j], &mut s.b[j]);
            for l in 0..LANES {
                let w = wj[l];
                let cross = [
                    y[1][l] * gl[2][l] - y[2][l] * gl[1][l],
                    y[2][l] * gl[0][l] - y[0][l] * gl[2][l],
                    y[0][l] * gl[1][l] - y[1][l] * gl[0][l],
                ];
                for a in 0..3 {
                    zj[a][l] = M::madd(w, cross[a], zj[a][l]);
                    bj[a][l] = M::madd(w, gl[a][l], bj[a][l]);
                }
            }
            let r = &f.rw[j];
            for e in 0..9 {
                for l in 0..LANES {
                    m[e][l] = M::madd(wj[l], r[e], m[e][l]);
                }
            }
        }
        // h = Mᵀ g.
        let mut h = [[0.0; LANES]; 3];
        for c in 0..3 {
            for l in 0..LANES {
                h[c][l] = M::madd(m[c][l], gl[0][l], M::madd(m[3 + c][l], gl[1][l], m[6 + c][l] * gl[2][l]));
            }
        }
        for (&k, pd) in pattern.blocks.iter().zip(parts.pd.chunks_exact(27)) {
            let qk = &mut s.q[k as usize];
            for e in 0..9 {
                for l in 0..LANES {
                    qk[e][l] = M::madd(h[0][l], pd[e][l], M::madd(h[1][l], pd[9 + e][l], M::madd(h[2][l], pd[18 + e][l], qk[e][l])));
                }
            }
        }
        for c in 0..3 {
            for b in 0..NUM_BETAS {
                let sd = &parts.sd[c * NUM_BETAS + b];
                for l in 0..LANES {
                    s.shape[b][l] = M::madd(h[c][l], sd[l], s.shape[b][l]);
                }
            }
        }
    }
}
