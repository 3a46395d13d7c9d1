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
//! Units: metres, radians. Layouts: vertices `[V][3]`; Jacobians row-major `[V·3][61]` and `[16·3][61]`.

use nalgebra::{Matrix3, Vector3};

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
}

/// ∂(vertices, joints)/∂φ.
#[derive(Debug, Clone, Default)]
pub struct HandJacobian {
    /// `[V·3][61]`, row `3i + c` is ∂v_i,c/∂φ.
    pub vertices: Vec<f64>,
    /// `[16·3][61]`, row `3k + c` is ∂J_k,c/∂φ.
    pub joints: Vec<f64>,
}

/// Everything that depends on φ but not on the vertex: computed once per evaluation.
struct Kinematics {
    /// World rotations R^w_k.
    rw: [Matrix3<f64>; NUM_JOINTS],
    /// World joint positions t^w_k (without trans).
    tw: [Vector3<f64>; NUM_JOINTS],
    /// T_k = t^w_k − R^w_k J_k, so y_ik = R^w_k v_p + T_k.
    tk: [Vector3<f64>; NUM_JOINTS],
    /// Pose feature vec(R_k − I), k = 1..15, row-major 3×3 each.
    feat: [f64; NUM_POSE_FEATURES],
    /// ω_kp: world axes of the 48 rotation parameters.
    omega: [[Vector3<f64>; 3]; NUM_JOINTS],
    /// [D_k | f_k] per joint k ≥ 1 (index k − 1), row e = 3a + b: columns 0..3 = vec(∂R_k/∂θ_kq),
    /// column 3 = vec(R_k − I), so one 9×4 product per posedirs block gives the corrective and
    /// its derivatives.
    df: [[[f64; 4]; 9]; NUM_JOINTS - 1],
    /// ∂t^w_k/∂β_b [k][b].
    dtw: [[Vector3<f64>; NUM_BETAS]; NUM_JOINTS],
    /// ∂T_k/∂β as [k][a][b] (betas contiguous).
    dtk: [[[f64; NUM_BETAS]; 3]; NUM_JOINTS],
}

/// The nalgebra parts of [`Kinematics`] as plain arrays for the per-vertex loops.
struct Flat<'a> {
    /// R^w_j row-major.
    rw: [[f64; 9]; NUM_JOINTS],
    /// T_j.
    tk: [[f64; 3]; NUM_JOINTS],
    /// t^w_k.
    tw: [[f64; 3]; NUM_JOINTS],
    /// ω_kq.
    omega: [[[f64; 3]; 3]; NUM_JOINTS],
    /// The rest of the kinematics (`df`, `dtk`).
    kin: &'a Kinematics,
}

/// Per-vertex work arrays, allocated once per evaluation: the subtree sums
/// U_k = Σ_{j∈sub(k)} w_ij y_ij and W_k = Σ_{j∈sub(k)} w_ij (all zero between vertices: each
/// vertex resets what it wrote) and the corrective derivatives of the current vertex.
struct Scratch {
    u: [[f64; 3]; NUM_JOINTS],
    wsum: [f64; NUM_JOINTS],
    corr: [[[f64; 4]; 3]; NUM_JOINTS - 1],
}

impl<'a> Flat<'a> {
    fn new(kin: &'a Kinematics) -> Self {
        Flat {
            rw: kin.rw.map(|m| [m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)], m[(2, 0)], m[(2, 1)], m[(2, 2)]]),
            tk: kin.tk.map(Into::into),
            tw: kin.tw.map(Into::into),
            omega: kin.omega.map(|o| o.map(Into::into)),
            kin,
        }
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

    fn kinematics(&self, p: &HandParams, with_derivatives: bool) -> Kinematics {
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
        let trans = Vector3::from(p.trans);
        out.vertices.resize(n, [0.0; 3]);
        out.fingertip_ids = self.fingertip_ids;
        for k in 0..NUM_JOINTS {
            out.joints[k] = (kin.tw[k] + trans).into();
        }
        let flat = Flat::new(&kin);
        let Some(jac) = jac else {
            // Forward only: v_i = Σ_j w_ij (R^w_j v_p,i + T_j) + trans, no subtree sums.
            for i in 0..n {
                let vp = self.posed_rest_vertex(i, &p.betas, &kin.feat);
                let (wj, wv) = self.derived.weights_sparse.row(i);
                let mut v = [trans.x, trans.y, trans.z];
                for (&j, &w) in wj.iter().zip(wv) {
                    let (r, t) = (&flat.rw[j as usize], &flat.tk[j as usize]);
                    for a in 0..3 {
                        v[a] += w * (r[3 * a] * vp[0] + r[3 * a + 1] * vp[1] + r[3 * a + 2] * vp[2] + t[a]);
                    }
                }
                out.vertices[i] = v;
            }
            return;
        };
        jac.vertices.resize(n * 3 * NUM_PARAMS, 0.0);
        self.joint_jacobian(&kin, &mut jac.joints);
        let mut scratch = Scratch { u: [[0.0; 3]; NUM_JOINTS], wsum: [0.0; NUM_JOINTS], corr: [[[0.0; 4]; 3]; NUM_JOINTS - 1] };
        for (i, rows) in jac.vertices.chunks_exact_mut(3 * NUM_PARAMS).enumerate() {
            let v = self.vertex_with_jacobian(i, &p.betas, &flat, &mut scratch, rows);
            out.vertices[i] = [v[0] + trans.x, v[1] + trans.y, v[2] + trans.z];
        }
    }

    /// Vertex i (without trans) and its three Jacobian rows (`rows`: 3 × 61, every entry written).
    #[inline]
    fn vertex_with_jacobian(&self, i: usize, betas: &[f64; NUM_BETAS], f: &Flat, scratch: &mut Scratch, rows: &mut [f64]) -> [f64; 3] {
        // v_p and, per corrective block, ∂v_p/∂θ_(k+1)q (corr[k][row][q]; only the blocks of this
        // vertex are written, and only those are read).
        let Scratch { u, wsum, corr } = scratch;
        let (blocks, block_values) = self.derived.correctives.row(i);
        let mut vp = self.shaped_vertex(i, betas);
        for (&k, bv) in blocks.iter().zip(block_values) {
            let k = k as usize;
            // The 3×9 block times the 9×4 [D_k | f_k], e outermost so each row of D_k is loaded
            // once for the three rows of the block.
            let mut acc = [[0.0f64; 4]; 3];
            for e in 0..9 {
                let d = &f.kin.df[k][e];
                for c in 0..3 {
                    let x = bv[c][e];
                    for q in 0..4 {
                        acc[c][q] += x * d[q];
                    }
                }
            }
            for c in 0..3 {
                vp[c] += acc[c][3];
            }
            corr[k] = acc;
        }
        // u_j = w_ij y_ij and M_i = Σ_j w_ij R^w_j, then subtree sums over the active joints
        // (children before parents).
        let (wj, wv) = self.derived.weights_sparse.row(i);
        let (active, _) = self.derived.active_joints.row(i);
        let mut m = [0.0f64; 9];
        for (&j, &w) in wj.iter().zip(wv) {
            let (j, r) = (j as usize, &f.rw[j as usize]);
            for a in 0..3 {
                u[j][a] = w * (r[3 * a] * vp[0] + r[3 * a + 1] * vp[1] + r[3 * a + 2] * vp[2] + f.tk[j][a]);
            }
            wsum[j] = w;
            for e in 0..9 {
                m[e] += w * r[e];
            }
        }
        for &j in active {
            if let Some(par) = self.parents[j as usize] {
                let (uj, wj) = (u[j as usize], wsum[j as usize]);
                for a in 0..3 {
                    u[par][a] += uj[a];
                }
                wsum[par] += wj;
            }
        }
        // One zero-fill of the three rows; then trans, the active rotation columns and betas.
        rows.fill(0.0);
        let (r0, rest) = rows.split_at_mut(NUM_PARAMS);
        let (r1, r2) = rest.split_at_mut(NUM_PARAMS);
        r0[TRANS] = 1.0;
        r1[TRANS + 1] = 1.0;
        r2[TRANS + 2] = 1.0;
        // Fixed-size views (the row layout guarantees 48 rotation columns), so the constant
        // indices below need no bounds checks.
        let rot0: &mut [f64; 48] = (&mut r0[GLOBAL_ORIENT..BETAS]).try_into().unwrap_or_else(|_| unreachable!());
        let rot1: &mut [f64; 48] = (&mut r1[GLOBAL_ORIENT..BETAS]).try_into().unwrap_or_else(|_| unreachable!());
        let rot2: &mut [f64; 48] = (&mut r2[GLOBAL_ORIENT..BETAS]).try_into().unwrap_or_else(|_| unreachable!());
        // ∂v/∂θ_kq = ω_kq × lever_k, lever_k = U_k − W_k t^w_k; zero outside the active joints.
        for &k in active {
            let k = k as usize;
            let (tw, ws) = (&f.tw[k], wsum[k]);
            let (lx, ly, lz) = (u[k][0] - tw[0] * ws, u[k][1] - tw[1] * ws, u[k][2] - tw[2] * ws);
            for q in 0..3 {
                let [ox, oy, oz] = f.omega[k][q];
                rot0[3 * k + q] = oy * lz - oz * ly;
                rot1[3 * k + q] = oz * lx - ox * lz;
                rot2[3 * k + q] = ox * ly - oy * lx;
            }
        }
        // Pose correctives: + M_i · ∂v_p/∂θ_kq.
        for &k in blocks {
            let cb = &corr[k as usize];
            for q in 0..3 {
                let c = 3 * (k as usize + 1) + q;
                rot0[c] += m[0] * cb[0][q] + m[1] * cb[1][q] + m[2] * cb[2][q];
                rot1[c] += m[3] * cb[0][q] + m[4] * cb[1][q] + m[5] * cb[2][q];
                rot2[c] += m[6] * cb[0][q] + m[7] * cb[1][q] + m[8] * cb[2][q];
            }
        }
        // Shape: M_i S_i + Σ_j w_ij ∂T_j/∂β, all 10 betas at once.
        for (a, row) in [r0, r1, r2].into_iter().enumerate() {
            let mut d = [0.0f64; NUM_BETAS];
            for c in 0..3 {
                let mc = m[3 * a + c];
                let sdr = &self.shapedirs[(i * 3 + c) * NUM_BETAS..][..NUM_BETAS];
                for b in 0..NUM_BETAS {
                    d[b] += mc * sdr[b];
                }
            }
            for (&j, &w) in wj.iter().zip(wv) {
                let t = &f.kin.dtk[j as usize][a];
                for b in 0..NUM_BETAS {
                    d[b] += w * t[b];
                }
            }
            let dst: &mut [f64; NUM_BETAS] = (&mut row[BETAS..]).try_into().unwrap_or_else(|_| unreachable!());
            *dst = d;
        }
        let v = u[0];
        // Leave the scratch as found: zero where this vertex wrote.
        for &k in active {
            u[k as usize] = [0.0; 3];
            wsum[k as usize] = 0.0;
        }
        v
    }

    /// v_s,i = v_template_i + S_i β.
    #[inline]
    fn shaped_vertex(&self, i: usize, betas: &[f64; NUM_BETAS]) -> [f64; 3] {
        std::array::from_fn(|c| {
            let r = i * 3 + c;
            let sd = &self.shapedirs[r * NUM_BETAS..][..NUM_BETAS];
            self.v_template[r] + sd.iter().zip(betas).map(|(a, b)| a * b).sum::<f64>()
        })
    }

    /// v_p,i = v_template_i + S_i β + Σ_k P_i,k vec(R_k − I) (non-zero corrective blocks only).
    #[inline]
    fn posed_rest_vertex(&self, i: usize, betas: &[f64; NUM_BETAS], feat: &[f64; NUM_POSE_FEATURES]) -> [f64; 3] {
        let mut vp = self.shaped_vertex(i, betas);
        let (blocks, block_values) = self.derived.correctives.row(i);
        for (&k, bv) in blocks.iter().zip(block_values) {
            let f = &feat[9 * k as usize..][..9];
            for c in 0..3 {
                vp[c] += bv[c].iter().zip(f).map(|(a, b)| a * b).sum::<f64>();
            }
        }
        vp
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
                let mut a = phi.clone();
                let mut b = phi.clone();
                a[col] += H;
                b[col] -= H;
                let fa = model.forward(&HandParams::try_from_slice(&a).unwrap());
                let fb = model.forward(&HandParams::try_from_slice(&b).unwrap());
                let mut scale = 1e-3f64;
                let mut err = 0.0f64;
                for v in 0..model.n_vertices {
                    for c in 0..3 {
                        let fd = (fa.vertices[v][c] - fb.vertices[v][c]) / (2.0 * H);
                        let an = jac.vertices[(3 * v + c) * NUM_PARAMS + col];
                        scale = scale.max(an.abs());
                        err = err.max((fd - an).abs());
                        assert!((fd - an).abs() < 1e-8, "vertex {v}.{c} column {col}: analytic {an:e} fd {fd:e}");
                    }
                }
                for k in 0..NUM_JOINTS {
                    for c in 0..3 {
                        let fd = (fa.joints[k][c] - fb.joints[k][c]) / (2.0 * H);
                        let an = jac.joints[(3 * k + c) * NUM_PARAMS + col];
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
