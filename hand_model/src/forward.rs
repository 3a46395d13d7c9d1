//! MANO forward kinematics and its exact Jacobian w.r.t. φ = [trans, global_orient, pose, betas].
//!
//! Forward (REFERENCE.md §1): v_s = v_template + S·β; J = J_regressor·v_s = J_t + (∂J/∂β)·β;
//! θ_k = global_orient (k = 0) or pose_k (+ hands_mean unless flat); R_k = exp(θ_k);
//! world transforms along the tree, R^w_k = R^w_{p(k)} R_k, t^w_k = t^w_{p(k)} + R^w_{p(k)}(J_k − J_{p(k)}),
//! t^w_0 = J_0 (global rotation about the wrist); v_p = v_s + P·vec(R_k − I)_{k=1..15};
//! y_ij = R^w_j (v_p,i − J_j) + t^w_j; v_i = Σ_j w_ij y_ij + trans. Joints = t^w_k + trans.
//!
//! Jacobian (all analytic):
//! - ∂v/∂trans = I.
//! - θ_k component p: ω_kp = R^w_{p(k)} J_l(θ_k) e_p is the world rotation axis of the subtree of
//!   k about t^w_k, so ∂v_i/∂θ_kp = ω_kp × (Σ_{j∈sub(k)} w_ij y_ij − W_ik t^w_k) + M_i P_i,k vec(∂R_k/∂θ_kp),
//!   with W_ik = Σ_{j∈sub(k)} w_ij, M_i = Σ_j w_ij R^w_j, P_i,k the posedirs columns of joint k.
//! - β_b: ∂v_i/∂β_b = M_i S_ib + Σ_j w_ij ∂T_j/∂β_b with T_j = t^w_j − R^w_j J_j.
//! - joints: ∂J^w_k/∂θ_mp = ω_mp × (t^w_k − t^w_m) for m on the path root..k; ∂/∂β = ∂t^w_k/∂β.
//!
//! Units: metres, radians. Layouts: vertices `[V][3]`; the vertex Jacobian in blocks of four
//! vertices ([`HandJacobian`]), the joint Jacobian row-major `[16·3][61]`. The per-vertex arithmetic
//! runs four vertices at a time (the private `kernels` and `blocks` modules).

use nalgebra::{Matrix3, Vector3};

use crate::blocks::{Lane, LANES};
use crate::kernels::{self, Scratch};
use crate::kinematics::{Flat, Kinematics};
use crate::model::{HandModel, NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES};
use crate::params::{HandParams, BETAS, GLOBAL_ORIENT, NUM_PARAMS, TRANS};
use crate::rotation;

/// Posed vertices and the 16 chain joints.
#[derive(Debug, Clone, Default)]
pub struct HandOutput {
    /// Vertices `[V][3]`, metres.
    pub vertices: Vec<[f64; 3]>,
    /// Chain joints `[16][3]` (MANO native order), metres.
    pub joints: [[f64; 3]; NUM_JOINTS],
    /// Fingertip vertex ids used for keypoints (thumb, index, middle, ring, pinky).
    pub fingertip_ids: [usize; 5],
    /// Per 4-vertex block, the shaped and pose-corrected rest positions v_p of
    /// [`HandModel::forward_into`], for [`HandModel::vertex_vjp_at`].
    rest: Vec<[Lane; 3]>,
    /// The (model id, φ) `rest` is of; `None` when it holds nothing.
    rest_key: Option<(u64, HandParams)>,
}

impl HandOutput {
    /// The kept v_p, if this output is the forward pass of model `id` at `p`.
    pub(crate) fn rest_for(&self, id: u64, p: &HandParams) -> Option<&[[Lane; 3]]> {
        (self.rest_key == Some((id, *p))).then_some(&self.rest[..])
    }
}

/// ∂(vertices, joints)/∂φ.
///
/// The vertex Jacobian is stored in blocks of four consecutive vertices, the layout the forward
/// pass computes it in (one vector store per column and coordinate, each block one contiguous
/// run): entry ∂v_i,a/∂φ_c is lane `i mod 4` of element `61·3·⌊i/4⌋ + 3c + a`. Read it through
/// [`HandJacobian::vertex_entry`] or [`HandJacobian::vertex_rows`]. Reuse one buffer across
/// evaluations of the same model: its structural zeros (columns of joints that do not move a
/// vertex) and the constant ∂v/∂trans = I are written once, later evaluations write only the
/// other entries.
#[derive(Debug, Clone, Default)]
pub struct HandJacobian {
    vertices: Vec<Lane>,
    n_vertices: usize,
    joints: Vec<f64>,
    /// The pattern id of the model whose structure `vertices` holds (0: none yet).
    pattern: u64,
}

impl HandJacobian {
    /// Number of vertices V.
    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }

    /// ∂v_i,a/∂φ_c.
    #[inline]
    pub fn vertex_entry(&self, i: usize, a: usize, c: usize) -> f64 {
        debug_assert!(i < self.n_vertices && a < 3 && c < NUM_PARAMS);
        self.vertices[3 * NUM_PARAMS * (i / LANES) + 3 * c + a][i % LANES]
    }

    /// ∂v_i/∂φ as three rows of 61.
    pub fn vertex_rows(&self, i: usize) -> [[f64; NUM_PARAMS]; 3] {
        std::array::from_fn(|a| std::array::from_fn(|c| self.vertex_entry(i, a, c)))
    }

    /// `[16·3][61]` row-major: row `3k + c` is ∂J_k,c/∂φ.
    pub fn joints(&self) -> &[f64] {
        &self.joints
    }

    /// Vector–Jacobian product: Σ_i Σ_a g_i,a ∂v_i,a/∂φ for g = ∂L/∂v (`[V][3]`).
    pub fn vertex_vjp(&self, g: &[[f64; 3]]) -> [f64; NUM_PARAMS] {
        // Lane-wise accumulators over the blocks (one vector multiply-add per block, column and
        // axis), summed across lanes once at the end.
        let mut acc = [[0.0f64; LANES]; NUM_PARAMS];
        for (b, block) in self.vertices.chunks_exact(3 * NUM_PARAMS).enumerate() {
            let n = (self.n_vertices - b * LANES).min(LANES);
            let mut gl = [[0.0f64; LANES]; 3];
            for l in 0..n {
                for a in 0..3 {
                    gl[a][l] = g[b * LANES + l][a];
                }
            }
            if gl.iter().flatten().all(|&x| x == 0.0) {
                // Nothing to add (a gradient that touches part of the mesh).
                continue;
            }
            for (col, o) in acc.iter_mut().enumerate() {
                for a in 0..3 {
                    let lanes = &block[3 * col + a];
                    for l in 0..LANES {
                        o[l] += lanes[l] * gl[a][l];
                    }
                }
            }
        }
        acc.map(|o| o.iter().sum())
    }
}

impl HandModel {
    /// Full rotation vector of joint k (0 = global orient) under the model's pose convention.
    pub fn joint_rotvec(&self, p: &HandParams, k: usize) -> Vector3<f64> {
        if k == 0 {
            return Vector3::from(p.global_orient);
        }
        let o = 3 * (k - 1);
        let mut r = Vector3::new(p.pose[o], p.pose[o + 1], p.pose[o + 2]);
        if !self.flat_hand_mean {
            r += Vector3::new(self.hands_mean[o], self.hands_mean[o + 1], self.hands_mean[o + 2]);
        }
        r
    }

    pub(crate) fn kinematics(&self, p: &HandParams, with_derivatives: bool) -> Kinematics {
        let joints = self.joints_for_shape(&p.betas);
        let jv: [Vector3<f64>; NUM_JOINTS] = joints.map(Vector3::from);
        let mut kin = Kinematics {
            rw: [Matrix3::identity(); NUM_JOINTS],
            tw: [Vector3::zeros(); NUM_JOINTS],
            tk: [Vector3::zeros(); NUM_JOINTS],
            feat: [0.0; NUM_POSE_FEATURES],
            omega: [[Vector3::zeros(); 3]; NUM_JOINTS],
            df: [[[0.0; 4]; 9]; NUM_JOINTS - 1],
            dtw: [[Vector3::zeros(); NUM_BETAS]; NUM_JOINTS],
            dtk: [[[0.0; NUM_BETAS]; 3]; NUM_JOINTS],
        };
        let dj = |k: usize, b: usize| {
            let s = &self.derived.joint_shapedirs;
            Vector3::new(s[(k * 3) * NUM_BETAS + b], s[(k * 3 + 1) * NUM_BETAS + b], s[(k * 3 + 2) * NUM_BETAS + b])
        };
        for k in 0..NUM_JOINTS {
            let r = self.joint_rotvec(p, k);
            // ∂R/∂θ only when differentiating.
            let (rot, drot) = if with_derivatives { rotation::exp_and_derivatives(&r) } else { (rotation::exp(&r), [Matrix3::zeros(); 3]) };
            let (rw_par, tw_par, jpar) = match self.parents[k] {
                Some(par) => (kin.rw[par], kin.tw[par], jv[par]),
                None => (Matrix3::identity(), Vector3::zeros(), Vector3::zeros()),
            };
            kin.rw[k] = rw_par * rot;
            kin.tw[k] = tw_par + rw_par * (jv[k] - jpar);
            kin.tk[k] = kin.tw[k] - kin.rw[k] * jv[k];
            if k > 0 {
                for a in 0..3 {
                    for b in 0..3 {
                        kin.feat[9 * (k - 1) + 3 * a + b] = rot[(a, b)] - if a == b { 1.0 } else { 0.0 };
                    }
                }
            }
            if !with_derivatives {
                continue;
            }
            if k > 0 {
                for e in 0..9 {
                    kin.df[k - 1][e][3] = kin.feat[9 * (k - 1) + e];
                }
            }
            let jl = rotation::left_jacobian(&r);
            for q in 0..3 {
                kin.omega[k][q] = rw_par * jl.column(q);
                if k > 0 {
                    for a in 0..3 {
                        for b in 0..3 {
                            kin.df[k - 1][3 * a + b][q] = drot[q][(a, b)];
                        }
                    }
                }
            }
            for b in 0..NUM_BETAS {
                let (dtw_par, djpar) = match self.parents[k] {
                    Some(par) => (kin.dtw[par][b], dj(par, b)),
                    None => (Vector3::zeros(), Vector3::zeros()),
                };
                kin.dtw[k][b] = dtw_par + rw_par * (dj(k, b) - djpar);
                let dtk = kin.dtw[k][b] - kin.rw[k] * dj(k, b);
                for a in 0..3 {
                    kin.dtk[k][a][b] = dtk[a];
                }
            }
        }
        kin
    }

    /// Vertices and chain joints at φ.
    pub fn forward(&self, p: &HandParams) -> HandOutput {
        let mut out = HandOutput::default();
        self.evaluate(p, &mut out, None);
        out
    }

    /// [`HandModel::forward`] into a caller-owned buffer (reuse it to avoid allocation).
    pub fn forward_into(&self, p: &HandParams, out: &mut HandOutput) {
        self.evaluate(p, out, None);
    }

    /// Vertices, joints and the full 61-column Jacobians, written into caller-owned buffers
    /// (resized as needed; reuse them to avoid allocation).
    pub fn forward_with_jacobian_into(&self, p: &HandParams, out: &mut HandOutput, jac: &mut HandJacobian) {
        self.evaluate(p, out, Some(jac));
    }

    /// Convenience: [`HandModel::forward_with_jacobian_into`] with new buffers.
    pub fn forward_with_jacobian(&self, p: &HandParams) -> (HandOutput, HandJacobian) {
        let mut out = HandOutput::default();
        let mut jac = HandJacobian::default();
        self.evaluate(p, &mut out, Some(&mut jac));
        (out, jac)
    }

    fn evaluate(&self, p: &HandParams, out: &mut HandOutput, jac: Option<&mut HandJacobian>) {
        let n = self.n_vertices;
        let kin = self.kinematics(p, jac.is_some());
        let trans = p.trans;
        out.vertices.resize(n, [0.0; 3]);
        out.fingertip_ids = self.fingertip_ids;
        for k in 0..NUM_JOINTS {
            out.joints[k] = (kin.tw[k] + Vector3::from(trans)).into();
        }
        let flat = Flat::new(&kin, &self.parents);
        let mut s = Box::new(Scratch::default());
        let Some(jac) = jac else {
            out.rest.resize(n.div_ceil(LANES), [[0.0; LANES]; 3]);
            kernels::forward(&self.derived.blocks, &p.betas, &flat, &trans, &mut s, &mut out.vertices, &mut out.rest);
            out.rest_key = Some((self.id(), *p));
            return;
        };
        out.rest_key = None;
        let len = n.div_ceil(LANES) * 3 * NUM_PARAMS;
        if jac.pattern != self.derived.pattern_id || jac.vertices.len() != len {
            // Structural zeros and the constant ∂v/∂trans = I, written once per buffer and model.
            jac.vertices.clear();
            jac.vertices.resize(len, [0.0; LANES]);
            for block in jac.vertices.chunks_exact_mut(3 * NUM_PARAMS) {
                for a in 0..3 {
                    block[3 * (TRANS + a) + a] = [1.0; LANES];
                }
            }
            jac.n_vertices = n;
            jac.pattern = self.derived.pattern_id;
        }
        self.joint_jacobian(&kin, &mut jac.joints);
        kernels::with_jacobian(&self.derived.blocks, &p.betas, &flat, &trans, &mut s, &mut out.vertices, &mut jac.vertices);
    }

    fn joint_jacobian(&self, kin: &Kinematics, out: &mut Vec<f64>) {
        out.clear();
        out.resize(NUM_JOINTS * 3 * NUM_PARAMS, 0.0);
        for k in 0..NUM_JOINTS {
            let rows = &mut out[k * 3 * NUM_PARAMS..][..3 * NUM_PARAMS];
            for c in 0..3 {
                rows[c * NUM_PARAMS + TRANS + c] = 1.0;
            }
            // Ancestors m of k (k itself contributes nothing: ω × 0).
            let mut m = self.parents[k];
            while let Some(a) = m {
                let lever = kin.tw[k] - kin.tw[a];
                for q in 0..3 {
                    let d = kin.omega[a][q].cross(&lever);
                    for c in 0..3 {
                        rows[c * NUM_PARAMS + GLOBAL_ORIENT + 3 * a + q] = d[c];
                    }
                }
                m = self.parents[a];
            }
            for b in 0..NUM_BETAS {
                for c in 0..3 {
                    rows[c * NUM_PARAMS + BETAS + b] = kin.dtw[k][b][c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::LoadOptions;
    use crate::params::NUM_PARAMS;
    use crate::testing::central_each;

    fn fixture_model() -> HandModel {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/mano_format_small_right.pkl");
        // 24 random vertices: dense weights, dense posedirs — every term of the Jacobian is live.
        let opts = LoadOptions { fingertip_ids: Some([3, 7, 11, 15, 19]), ..Default::default() };
        HandModel::load(&path, &opts).unwrap()
    }

    /// Seeded parameter vectors: generic ones, zero rotations, and rotations near π (global
    /// orient and several joints, as full rotations).
    fn samples(model: &HandModel) -> Vec<HandParams> {
        let mut g = crate::testing::XorShift::new(0x2545_f491_4f6c_dd1d);
        let mut rnd = move || g.symmetric();
        let mut out = vec![];
        let mut zero = HandParams::zeros();
        if !model.flat_hand_mean {
            for i in 0..45 {
                zero.pose[i] = -model.hands_mean[i]; // full rotations exactly 0
            }
        }
        out.push(zero);
        for t in 0..6 {
            let phi: Vec<f64> = (0..NUM_PARAMS)
                .map(|i| {
                    if i < 3 {
                        0.2 * rnd()
                    } else if i < 51 {
                        0.8 * rnd()
                    } else {
                        1.5 * rnd()
                    }
                })
                .collect();
            let mut p = HandParams::try_from_slice(&phi).unwrap();
            if t % 2 == 1 {
                let axis = nalgebra::Vector3::new(rnd(), rnd(), rnd()).normalize() * (std::f64::consts::PI - 1e-4);
                p.global_orient = axis.into();
                for j in [0usize, 4, 13] {
                    let full = axis * (1.0 - 1e-3 * j as f64);
                    for c in 0..3 {
                        p.pose[3 * j + c] = full[c] - if model.flat_hand_mean { 0.0 } else { model.hands_mean[3 * j + c] };
                    }
                }
            }
            out.push(p);
        }
        out
    }

    /// Central differences, h = 1e-6: truncation h²/6·|f'''| ≲ 1e-13 (f''' is O(0.1–1) for a
    /// hand of 0.1–0.2 m) and rounding ≈ ε|f|/h ≈ 1e-11; the bound 1e-8 (m per unit of φ) is
    /// ~1000× that, and ~1e-6 of the typical entry (0.01–0.1).
    fn check(model: &HandModel) -> f64 {
        const H: f64 = 1e-6;
        let mut worst_rel = 0.0f64;
        for p in samples(model) {
            let (out, jac) = model.forward_with_jacobian(&p);
            // The forward-only path sums Σ_j w_ij y_ij directly, the Jacobian path through subtree
            // sums: the same formula in another order, equal to rounding (≈ 1e-17 m).
            let f = model.forward(&p);
            for (a, b) in out.vertices.iter().zip(&f.vertices) {
                assert!((0..3).all(|c| (a[c] - b[c]).abs() < 1e-14), "{a:?} vs {b:?}");
            }
            let phi = p.to_vec();
            for col in 0..NUM_PARAMS {
                // The vertices, then the joints, by central differences along φ_col.
                let fd = central_each(
                    |s| {
                        let mut a = phi.clone();
                        a[col] += s;
                        let f = model.forward(&HandParams::try_from_slice(&a).unwrap());
                        f.vertices.iter().chain(&f.joints).flatten().copied().collect()
                    },
                    H,
                );
                let mut scale = 1e-3f64;
                let mut err = 0.0f64;
                for v in 0..model.n_vertices {
                    for c in 0..3 {
                        let fd = fd[3 * v + c];
                        let an = jac.vertex_entry(v, c, col);
                        scale = scale.max(an.abs());
                        err = err.max((fd - an).abs());
                        assert!((fd - an).abs() < 1e-8, "vertex {v}.{c} column {col}: analytic {an:e} fd {fd:e}");
                    }
                }
                for k in 0..NUM_JOINTS {
                    for c in 0..3 {
                        let fd = fd[3 * (model.n_vertices + k) + c];
                        let an = jac.joints()[(3 * k + c) * NUM_PARAMS + col];
                        err = err.max((fd - an).abs());
                        assert!((fd - an).abs() < 1e-8, "joint {k}.{c} column {col}: analytic {an:e} fd {fd:e}");
                    }
                }
                worst_rel = worst_rel.max(err / scale);
            }
        }
        worst_rel
    }

    #[test]
    fn jacobian_matches_central_differences_on_a_dense_random_model() {
        let rel = check(&fixture_model());
        eprintln!("fixture model: max relative error (per column, vs its largest entry) {rel:.2e}");
        assert!(rel < 1e-6);
    }

    #[test]
    fn jacobian_matches_central_differences_on_the_builtin_hand() {
        let rel = check(&crate::builtin::load().unwrap());
        eprintln!("built-in hand: max relative error (per column, vs its largest entry) {rel:.2e}");
        assert!(rel < 1e-6);
    }

    #[test]
    fn vertex_vjp_equals_the_transposed_jacobian() {
        let m = crate::builtin::load().unwrap();
        let p = samples(&m)[1];
        let (_, jac) = m.forward_with_jacobian(&p);
        let mut g = crate::testing::XorShift::new(3);
        let gv: Vec<[f64; 3]> = (0..m.n_vertices).map(|_| [g.symmetric(), g.symmetric(), g.symmetric()]).collect();
        let vjp = jac.vertex_vjp(&gv);
        for c in 0..NUM_PARAMS {
            let e: f64 = (0..m.n_vertices).map(|i| (0..3).map(|a| jac.vertex_entry(i, a, c) * gv[i][a]).sum::<f64>()).sum();
            assert!((e - vjp[c]).abs() < 1e-11 * e.abs().max(1.0), "column {c}: {e} vs {}", vjp[c]);
        }
    }

    /// One buffer reused across parameter vectors and across models (with other structural
    /// zeros) holds exactly what a fresh buffer gets.
    #[test]
    fn a_reused_jacobian_buffer_equals_a_fresh_one() {
        let builtin = crate::builtin::load().unwrap();
        let dense = crate::testing::densified(builtin.clone(), 7);
        let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
        for (model, p) in [&builtin, &dense, &builtin, &fixture_model(), &builtin].into_iter().zip(samples(&builtin)) {
            model.forward_with_jacobian_into(&p, &mut out, &mut jac);
            let (fresh_out, fresh) = model.forward_with_jacobian(&p);
            assert_eq!(out.vertices, fresh_out.vertices);
            for i in 0..model.n_vertices {
                assert_eq!(jac.vertex_rows(i), fresh.vertex_rows(i), "vertex {i}");
            }
            assert_eq!(jac.joints(), fresh.joints());
        }
    }

    /// The baseline (SSE2) build of the block kernels, which machines with AVX2 + FMA never run
    /// otherwise, agrees with the dispatched one to rounding (FMA rounds once per multiply-add).
    #[test]
    fn the_baseline_kernels_agree_with_the_dispatched_ones() {
        for model in [crate::builtin::load().unwrap(), fixture_model()] {
            for p in samples(&model) {
                let (out, jac) = model.forward_with_jacobian(&p);
                let kin = model.kinematics(&p, true);
                let flat = Flat::new(&kin, &model.parents);
                let mut vertices = vec![[0.0; 3]; model.n_vertices];
                let mut lanes = jac.vertices.clone();
                lanes.iter_mut().for_each(|l| *l = [f64::NAN; LANES]);
                let mut s = Box::new(Scratch::default());
                kernels::with_jacobian_baseline(&model.derived.blocks, &p.betas, &flat, &p.trans, &mut s, &mut vertices, &mut lanes);
                for (a, b) in vertices.iter().zip(&out.vertices) {
                    assert!((0..3).all(|c| (a[c] - b[c]).abs() < 1e-14));
                }
                // Every entry the kernels write matches to 1e-13; the ones they leave (still NaN)
                // are the structural zeros and ∂v/∂trans.
                let mut written = 0;
                for (x, y) in lanes.iter().flatten().zip(jac.vertices.iter().flatten()) {
                    if x.is_nan() {
                        assert!(*y == 0.0 || *y == 1.0, "unwritten entry {y}");
                    } else {
                        written += 1;
                        assert!((x - y).abs() < 1e-13, "{x} vs {y}");
                    }
                }
                assert!(written > 20 * model.n_vertices, "{written} entries written");
            }
        }
    }

    #[test]
    fn global_rotation_turns_the_hand_about_the_wrist_and_trans_adds_last() {
        let m = crate::builtin::load().unwrap();
        let mut p = HandParams::zeros();
        let rest = m.forward(&p);
        p.global_orient = [0.0, 0.0, 1.0];
        p.trans = [0.1, -0.2, 0.5];
        let moved = m.forward(&p);
        let r = crate::rotation::exp(&Vector3::new(0.0, 0.0, 1.0));
        let j0 = Vector3::from(rest.joints[0]);
        for (a, b) in rest.vertices.iter().zip(&moved.vertices) {
            let expect = r * (Vector3::from(*a) - j0) + j0 + Vector3::new(0.1, -0.2, 0.5);
            assert!((expect - Vector3::from(*b)).norm() < 1e-12);
        }
    }
}
