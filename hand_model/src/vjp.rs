//! The vector–Jacobian product of the forward pass, ∂L/∂φ = Σ_i g_iᵀ ∂v_i/∂φ for g = ∂L/∂v,
//! without forming the 2334 × 61 Jacobian (what an objective's adjoint needs).
//!
//! From the Jacobian's columns ([`crate::forward`]), summed over the vertices before the
//! per-joint factors that do not depend on the vertex are applied:
//! - trans: Σ_i g_i.
//! - θ_kq (rigid part): gᵀ(ω_kq × (U_k − W_k t^w_k)) = ω_kq · ((U_k − W_k t^w_k) × g), so
//!   Σ_i = ω_kq · (X_k − t^w_k × Y_k) with X_k = Σ_{j∈sub(k)} Z_j, Y_k = Σ_{j∈sub(k)} b_j and
//!   per joint Z_j = Σ_i w_ij (y_ij × g_i), b_j = Σ_i w_ij g_i (y_ij = R^w_j v_p,i + T_j).
//! - θ_kq (pose corrective, k ≥ 1): with h_i = M_iᵀ g_i (M_i = Σ_j w_ij R^w_j),
//!   Σ_e Q_k[e] D_k[e][q], Q_k[e] = Σ_i Σ_c h_i,c P_i,k[c][e] and D_k = vec(∂R_k/∂θ_kq).
//! - β_b: Σ_i Σ_c h_i,c S_i[c][b] + Σ_j b_jᵀ ∂T_j/∂β_b.
//!
//! Per block of four vertices this is the forward pass plus ≈ 60 multiply-adds per vertex; blocks
//! whose g is zero are skipped (a window's events touch part of the mesh).

use crate::blocks::{Blocks, Lane, LANES};
use crate::forward::HandOutput;
use crate::kernels::Sums;
use crate::kinematics::Flat;
use crate::model::{HandModel, NUM_BETAS, NUM_JOINTS};
use crate::params::{HandParams, BETAS, GLOBAL_ORIENT, NUM_PARAMS, TRANS};

/// The block-sum kernel (the dispatched or the baseline build).
type SumsKernel = fn(&Blocks, &[f64; NUM_BETAS], &Flat, &[[f64; 3]], Option<&[Lane3]>, &mut Sums);

/// A block's v_p, as the forward pass keeps it.
type Lane3 = [Lane; 3];

impl HandModel {
    /// ∂L/∂φ = Σ_i g_iᵀ ∂v_i/∂φ at φ = `p` for g = ∂L/∂v (`[V][3]`), the same product as
    /// [`crate::HandJacobian::vertex_vjp`] of this model's Jacobian at `p` without computing it
    /// (the module doc gives the sums).
    pub fn vertex_vjp(&self, p: &HandParams, g: &[[f64; 3]]) -> [f64; NUM_PARAMS] {
        self.vertex_vjp_with(p, g, None, crate::kernels::vjp_sums)
    }

    /// [`Self::vertex_vjp`] at the φ = `p` of a forward pass `out` ([`HandModel::forward_into`]
    /// of this model), which keeps each vertex's shaped and pose-corrected rest position v_p:
    /// the product then skips recomputing it (the shape blend and the pose correctives, a
    /// third of the product's work on the built-in hand, half on a dense MANO file). The same
    /// result bit for bit; an `out` of other parameters, of another model or from
    /// [`HandModel::forward_with_jacobian_into`] falls back to [`Self::vertex_vjp`].
    pub fn vertex_vjp_at(&self, out: &HandOutput, p: &HandParams, g: &[[f64; 3]]) -> [f64; NUM_PARAMS] {
        let rest = out.rest_for(self.id(), p);
        self.vertex_vjp_with(p, g, rest, crate::kernels::vjp_sums)
    }

    /// [`Self::vertex_vjp`] with the block sums of `kernel` (the dispatched or the baseline
    /// build), with the blocks' v_p given or not.
    fn vertex_vjp_with(&self, p: &HandParams, g: &[[f64; 3]], rest: Option<&[Lane3]>, kernel: SumsKernel) -> [f64; NUM_PARAMS] {
        assert_eq!(g.len(), self.n_vertices, "one gradient per vertex");
        let kin = self.kinematics(p, true);
        let flat = Flat::new(&kin, &self.parents);
        let z = [0.0; LANES];
        let mut s = Box::new(Sums {
            z: [[z; 3]; NUM_JOINTS],
            b: [[z; 3]; NUM_JOINTS],
            q: [[z; 9]; NUM_JOINTS - 1],
            shape: [z; NUM_BETAS],
            trans: [z; 3],
        });
        kernel(&self.derived.blocks, &p.betas, &flat, g, rest, &mut s);
        let total = |l: &Lane| l.iter().sum::<f64>();
        let mut out = [0.0; NUM_PARAMS];
        for a in 0..3 {
            out[TRANS + a] = total(&s.trans[a]);
        }
        // X_k, Y_k: subtree sums, children first (a parent's index is below its children's).
        let mut x: [[f64; 3]; NUM_JOINTS] = s.z.map(|v| v.each_ref().map(total));
        let mut y: [[f64; 3]; NUM_JOINTS] = s.b.map(|v| v.each_ref().map(total));
        let bj = y;
        for k in (0..NUM_JOINTS).rev() {
            if let Some(par) = self.parents[k] {
                debug_assert!(par < k);
                for a in 0..3 {
                    x[par][a] += x[k][a];
                    y[par][a] += y[k][a];
                }
            }
        }
        for k in 0..NUM_JOINTS {
            let [tx, ty, tz] = flat.tw[k];
            let [yx, yy, yz] = y[k];
            let lever = [x[k][0] - (ty * yz - tz * yy), x[k][1] - (tz * yx - tx * yz), x[k][2] - (tx * yy - ty * yx)];
            for q in 0..3 {
                let o = flat.omega[k][q];
                let mut d = o[0] * lever[0] + o[1] * lever[1] + o[2] * lever[2];
                if k > 0 {
                    let (qk, df) = (&s.q[k - 1], &kin.df[k - 1]);
                    for e in 0..9 {
                        d += total(&qk[e]) * df[e][q];
                    }
                }
                out[GLOBAL_ORIENT + 3 * k + q] = d;
            }
        }
        for b in 0..NUM_BETAS {
            let mut d = total(&s.shape[b]);
            for j in 0..NUM_JOINTS {
                for a in 0..3 {
                    d += bj[j][a] * kin.dtk[j][a][b];
                }
            }
            out[BETAS + b] = d;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::LoadOptions;
    use crate::testing::central;
    use crate::testing::XorShift;

    fn models() -> Vec<HandModel> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/mano_format_small_right.pkl");
        let opts = LoadOptions { fingertip_ids: Some([3, 7, 11, 15, 19]), ..Default::default() };
        // The fixture (dense weights and posedirs), the built-in hand and its densified version.
        vec![
            HandModel::load(&path, &opts).unwrap(),
            crate::builtin::load().unwrap(),
            crate::testing::densified(crate::builtin::load().unwrap(), 7),
        ]
    }

    fn random_params(rng: &mut XorShift) -> HandParams {
        let phi: Vec<f64> = (0..NUM_PARAMS).map(|i| if i < 3 { 0.1 * rng.symmetric() } else { 0.8 * rng.symmetric() }).collect();
        HandParams::try_from_slice(&phi).unwrap()
    }

    #[test]
    fn the_vjp_equals_the_jacobians_product() {
        let mut rng = XorShift::new(0x9e37_79b9_7f4a_7c15);
        for model in models() {
            for t in 0..4 {
                let p = random_params(&mut rng);
                // A dense gradient, and one zero on most blocks (the skipped ones).
                let g: Vec<[f64; 3]> = (0..model.n_vertices)
                    .map(|i| if t % 2 == 1 && i % 9 != 0 { [0.0; 3] } else { [rng.symmetric(), rng.symmetric(), rng.symmetric()] })
                    .collect();
                let (_, jac) = model.forward_with_jacobian(&p);
                let want = jac.vertex_vjp(&g);
                let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                // The dispatched build (AVX2 + FMA where the CPU has them) and the baseline one.
                let baseline = model.vertex_vjp_with(&p, &g, None, crate::kernels::sums_blocks::<crate::kernels::Separate>);
                for got in [model.vertex_vjp(&p, &g), baseline] {
                    for c in 0..NUM_PARAMS {
                        assert!((got[c] - want[c]).abs() <= 1e-12 * scale.max(1.0), "column {c}: {} vs {}", got[c], want[c]);
                    }
                }
            }
        }
    }

    /// The product at a forward pass (its kept v_p) equals the one that recomputes it, bit for
    /// bit; an output of other parameters, of another model or with a Jacobian is not used.
    #[test]
    fn the_vjp_at_a_forward_pass_equals_the_vjp() {
        let mut rng = XorShift::new(0x2545_f491_4f6c_dd1d);
        let models = models();
        let mut out = HandOutput::default();
        for (m, model) in models.iter().enumerate() {
            for t in 0..3 {
                let p = random_params(&mut rng);
                let g: Vec<[f64; 3]> = (0..model.n_vertices)
                    .map(|i| if t == 1 && i % 5 != 0 { [0.0; 3] } else { [rng.symmetric(), rng.symmetric(), rng.symmetric()] })
                    .collect();
                let want = model.vertex_vjp(&p, &g);
                model.forward_into(&p, &mut out);
                assert!(out.rest_for(model.id(), &p).is_some());
                assert_eq!(model.vertex_vjp_at(&out, &p, &g), want, "model {m}, trial {t}");
                // Other parameters: the kept v_p is not theirs.
                let q = random_params(&mut rng);
                assert!(out.rest_for(model.id(), &q).is_none());
                assert_eq!(model.vertex_vjp_at(&out, &q, &g), model.vertex_vjp(&q, &g));
                // Another model (with as many vertices) or a pass with the Jacobian: not used.
                for other in models.iter().filter(|o| o.id() != model.id() && o.n_vertices == model.n_vertices) {
                    assert!(out.rest_for(other.id(), &p).is_none());
                }
                let mut jac = crate::HandJacobian::default();
                model.forward_with_jacobian_into(&p, &mut out, &mut jac);
                assert!(out.rest_for(model.id(), &p).is_none());
                assert_eq!(model.vertex_vjp_at(&out, &p, &g), want);
            }
        }
    }

    #[test]
    fn the_vjp_matches_finite_differences() {
        // L = Σ_i g_i · v_i(φ); ∂L/∂φ_c by central differences (h = 1e-6), relative error ≤ 1e-6.
        let mut rng = XorShift::new(0x51_7cc1_b727_220a);
        let model = crate::testing::densified(crate::builtin::load().unwrap(), 3);
        let p = random_params(&mut rng);
        let g: Vec<[f64; 3]> = (0..model.n_vertices).map(|_| [rng.symmetric(), rng.symmetric(), rng.symmetric()]).collect();
        let loss = |q: &HandParams| -> f64 {
            model.forward(q).vertices.iter().zip(&g).map(|(v, gi)| v[0] * gi[0] + v[1] * gi[1] + v[2] * gi[2]).sum()
        };
        let got = model.vertex_vjp(&p, &g);
        let x = p.to_vec();
        for c in 0..NUM_PARAMS {
            let h = 1e-6;
            let at = |d: f64| {
                let mut y = x.clone();
                y[c] += d;
                loss(&HandParams::try_from_slice(&y).unwrap())
            };
            let fd = central(at, h);
            assert!((got[c] - fd).abs() <= 1e-6 * fd.abs().max(1.0), "column {c}: {} vs {fd}", got[c]);
        }
    }
}
