//! Interpolation between two frames' parameters φ_{n−1} → φ_n (REFERENCE.md §4), with its
//! Jacobians w.r.t. both endpoints.
//!
//! At c ∈ [0, 1]: β(c) and t(c) linear, (1 − c)·x₀ + c·x₁; each of the 16 joint rotations
//! (global orient + 15) by quaternion slerp on the shortest arc (q₁ ← −q₁ when q₀·q₁ < 0):
//! q(c) = sin((1 − c)Ω)/sin Ω · q₀ + sin(cΩ)/sin Ω · q₁, Ω = ∠(q₀, q₁), falling back to
//! normalised lerp for Ω < 10⁻⁴ (error O(Ω³)); θ(c) = rotvec(q(c)). The paper slerps the full
//! joint rotations (offset + hands_mean); the reference code slerps the 45-D offsets from
//! hands_mean — [`RotationSpace`] chooses.
//!
//! Samples: the paper uses K + 1 meshes at c_k = k/K (K = 4 in its figure); the reference code
//! uses 4 samples {0, 1/3, 2/3, 1}.
//!
//! Derivatives: ∂θ(c)/∂θ₀ and ∂θ(c)/∂θ₁ per joint (3×3) by the chain rotvec → quat → slerp →
//! rotvec; ∂q/∂q₀ = a I + (a′ q₀ + b′ q₁) q₁ᵀ, ∂q/∂q₁ = b I + (a′ q₀ + b′ q₁) q₀ᵀ with a, b the
//! slerp weights and ′ = ∂/∂(q₀·q₁) = −(1/sin Ω) ∂/∂Ω (valid along the unit sphere, which is
//! where quat(θ) moves). The shortest-arc flip is piecewise constant (frozen within one evaluation, docs/ARCHITECTURE.md).

use hand_model::{rotation, HandModel, HandParams, NUM_JOINTS, NUM_PARAMS};
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use hand_model::params::{BETAS, GLOBAL_ORIENT, POSE, TRANS};

/// Below this arc (rad) slerp becomes normalised lerp.
const NLERP_OMEGA: f64 = 1e-4;

/// What the slerp interpolates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum RotationSpace {
    /// Full joint rotations, offset + hands_mean (the paper).
    #[default]
    Full,
    /// The stored 45-D offsets from hands_mean (the reference code).
    Offsets,
}

/// Why a list of mesh-flow samples c_k cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplesError {
    /// Fewer than the two meshes a vertex speed needs.
    #[error("the mesh flow needs at least 2 samples c_k (got {0})")]
    TooFew(usize),
    /// A sample outside [0, 1] (or not a number).
    #[error("sample {index} is {value}: the samples c_k must lie in [0, 1]")]
    OutOfRange {
        /// Its position in the list.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A sample not above the one before it.
    #[error("the samples c_k must be strictly ascending (sample {index}: {value} after {previous})")]
    NotAscending {
        /// Its position in the list.
        index: usize,
        /// Its value.
        value: f64,
        /// The sample before it.
        previous: f64,
    },
    /// The last sample is not φ₁'s mesh.
    #[error("the last sample must be 1, the mesh at φ₁ (got {0})")]
    LastNotOne(f64),
}

/// Checks mesh-flow samples: at least two, in [0, 1], strictly ascending, the last 1 (the
/// vertex speeds are chords to the mesh at φ₁, S_k = (P_L − P_k)/(1 − c_k)).
pub fn check_samples(c: &[f64]) -> Result<(), SamplesError> {
    if c.len() < 2 {
        return Err(SamplesError::TooFew(c.len()));
    }
    for (index, &value) in c.iter().enumerate() {
        if !(0.0..=1.0).contains(&value) {
            return Err(SamplesError::OutOfRange { index, value });
        }
        if index > 0 && value <= c[index - 1] {
            return Err(SamplesError::NotAscending { index, value, previous: c[index - 1] });
        }
    }
    let last = c[c.len() - 1];
    if last == 1.0 {
        Ok(())
    } else {
        Err(SamplesError::LastNotOne(last))
    }
}

/// The paper's samples c_k = k/K, k = 0..K.
pub fn samples_paper(k: usize) -> Vec<f64> {
    let k = k.max(1);
    (0..=k).map(|i| i as f64 / k as f64).collect()
}

/// The reference code's 4 samples {0, 1/3, 2/3, 1}.
pub fn samples_reference() -> Vec<f64> {
    vec![0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]
}

/// ∂φ(c)/∂φ₀ and ∂φ(c)/∂φ₁: 3×3 blocks per joint rotation, scalars for β and t.
#[derive(Debug, Clone, PartialEq)]
pub struct InterpJacobian {
    /// ∂θ_k(c)/∂θ_k,0 per joint (k = 0 global orient).
    pub rot0: [Matrix3<f64>; NUM_JOINTS],
    /// ∂θ_k(c)/∂θ_k,1.
    pub rot1: [Matrix3<f64>; NUM_JOINTS],
    /// 1 − c (∂β(c)/∂β₀, ∂t(c)/∂t₀).
    pub lin0: f64,
    /// c.
    pub lin1: f64,
}

/// Offset of joint k's three rotation entries in the 61-vector.
fn rot_offset(k: usize) -> usize {
    if k == 0 {
        GLOBAL_ORIENT
    } else {
        POSE + 3 * (k - 1)
    }
}

impl InterpJacobian {
    /// Vector–Jacobian product: for g = ∂L/∂φ(c), returns (∂L/∂φ₀, ∂L/∂φ₁).
    pub fn vjp(&self, g: &[f64; NUM_PARAMS]) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
        let (mut g0, mut g1) = ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
        for i in (TRANS..TRANS + 3).chain(BETAS..NUM_PARAMS) {
            g0[i] = self.lin0 * g[i];
            g1[i] = self.lin1 * g[i];
        }
        for k in 0..NUM_JOINTS {
            let o = rot_offset(k);
            let gk = Vector3::new(g[o], g[o + 1], g[o + 2]);
            let (a, b) = (self.rot0[k].transpose() * gk, self.rot1[k].transpose() * gk);
            for c in 0..3 {
                g0[o + c] = a[c];
                g1[o + c] = b[c];
            }
        }
        (g0, g1)
    }

    /// Dense 61×61 matrices (row-major, row = output component).
    pub fn dense(&self) -> (Vec<f64>, Vec<f64>) {
        let (mut d0, mut d1) = (vec![0.0; NUM_PARAMS * NUM_PARAMS], vec![0.0; NUM_PARAMS * NUM_PARAMS]);
        for i in (TRANS..TRANS + 3).chain(BETAS..NUM_PARAMS) {
            d0[i * NUM_PARAMS + i] = self.lin0;
            d1[i * NUM_PARAMS + i] = self.lin1;
        }
        for k in 0..NUM_JOINTS {
            let o = rot_offset(k);
            for r in 0..3 {
                for c in 0..3 {
                    d0[(o + r) * NUM_PARAMS + o + c] = self.rot0[k][(r, c)];
                    d1[(o + r) * NUM_PARAMS + o + c] = self.rot1[k][(r, c)];
                }
            }
        }
        (d0, d1)
    }
}

/// Slerp of unit quaternions on the shortest arc and its derivatives w.r.t. both ends.
pub fn slerp_with_jacobian(q0: &Vector4<f64>, q1: &Vector4<f64>, c: f64) -> (Vector4<f64>, Matrix4<f64>, Matrix4<f64>) {
    let (q1, flip) = if q0.dot(q1) < 0.0 { (-q1, -1.0) } else { (*q1, 1.0) };
    let omega = 2.0 * (q0 - q1).norm().atan2((q0 + q1).norm());
    if omega < NLERP_OMEGA {
        let m = q0 * (1.0 - c) + q1 * c;
        let n = m.norm();
        let q = m / n;
        let p = (Matrix4::identity() - q * q.transpose()) / n;
        return (q, p * (1.0 - c), p * (c * flip));
    }
    let s = omega.sin();
    let (sa, sb) = (((1.0 - c) * omega).sin(), (c * omega).sin());
    let (a, b) = (sa / s, sb / s);
    let q = q0 * a + q1 * b;
    // ∂/∂Ω of the weights, then ∂/∂d = −(1/sin Ω) ∂/∂Ω, d = q₀·q₁.
    let da = ((1.0 - c) * ((1.0 - c) * omega).cos() * s - sa * omega.cos()) / (s * s);
    let db = (c * (c * omega).cos() * s - sb * omega.cos()) / (s * s);
    let u = (q0 * da + q1 * db) * (-1.0 / s);
    let j0 = Matrix4::identity() * a + u * q1.transpose();
    let j1 = (Matrix4::identity() * b + u * q0.transpose()) * flip;
    (q, j0, j1)
}

/// The joint rotations θ_k (k = 0..16) of `p` in the chosen space.
fn rotations(model: &HandModel, p: &HandParams, space: RotationSpace) -> [Vector3<f64>; NUM_JOINTS] {
    std::array::from_fn(|k| match (k, space) {
        (0, _) => Vector3::from(p.global_orient),
        (_, RotationSpace::Full) => model.joint_rotvec(p, k),
        (_, RotationSpace::Offsets) => Vector3::new(p.pose[3 * (k - 1)], p.pose[3 * (k - 1) + 1], p.pose[3 * (k - 1) + 2]),
    })
}

/// φ(c) and its Jacobians w.r.t. φ₀ and φ₁.
pub fn interpolate_with_jacobian(
    model: &HandModel,
    p0: &HandParams,
    p1: &HandParams,
    c: f64,
    space: RotationSpace,
) -> (HandParams, InterpJacobian) {
    let (r0, r1) = (rotations(model, p0, space), rotations(model, p1, space));
    let mut out = HandParams::zeros();
    for i in 0..3 {
        out.trans[i] = (1.0 - c) * p0.trans[i] + c * p1.trans[i];
    }
    for i in 0..out.betas.len() {
        out.betas[i] = (1.0 - c) * p0.betas[i] + c * p1.betas[i];
    }
    let mut jac = InterpJacobian { rot0: [Matrix3::zeros(); NUM_JOINTS], rot1: [Matrix3::zeros(); NUM_JOINTS], lin0: 1.0 - c, lin1: c };
    for k in 0..NUM_JOINTS {
        let (q0, q1) = (rotation::quat_from_rotvec(&r0[k]), rotation::quat_from_rotvec(&r1[k]));
        let (q, j0, j1) = slerp_with_jacobian(&q0, &q1, c);
        let r = rotation::rotvec_from_quat(&q);
        let dr = rotation::rotvec_from_quat_jacobian(&q);
        jac.rot0[k] = dr * j0 * rotation::quat_from_rotvec_jacobian(&r0[k]);
        jac.rot1[k] = dr * j1 * rotation::quat_from_rotvec_jacobian(&r1[k]);
        if k == 0 {
            out.global_orient = r.into();
        } else {
            let mean = match space {
                RotationSpace::Full if !model.flat_hand_mean => {
                    Vector3::new(model.hands_mean[3 * (k - 1)], model.hands_mean[3 * (k - 1) + 1], model.hands_mean[3 * (k - 1) + 2])
                }
                _ => Vector3::zeros(),
            };
            for i in 0..3 {
                out.pose[3 * (k - 1) + i] = r[i] - mean[i];
            }
        }
    }
    (out, jac)
}

/// φ(c) only.
pub fn interpolate(model: &HandModel, p0: &HandParams, p1: &HandParams, c: f64, space: RotationSpace) -> HandParams {
    interpolate_with_jacobian(model, p0, p1, c, space).0
}

#[cfg(test)]
mod tests {
    use super::*;
    use hand_model::testing::central_each;
    use hand_model::testing::XorShift;

    /// Each way a sample list can be wrong gets its own error; the presets' lists and the
    /// two- and three-mesh lists pass.
    #[test]
    fn bad_sample_lists_are_refused_by_name() {
        for ok in [samples_paper(4), samples_paper(2), samples_paper(1), samples_reference()] {
            assert_eq!(check_samples(&ok), Ok(()), "{ok:?}");
        }
        let cases: [(&[f64], SamplesError); 6] = [
            (&[], SamplesError::TooFew(0)),
            (&[1.0], SamplesError::TooFew(1)),
            (&[0.0, 1.5], SamplesError::OutOfRange { index: 1, value: 1.5 }),
            (&[-0.5, 1.0], SamplesError::OutOfRange { index: 0, value: -0.5 }),
            (&[0.0, 0.6, 0.3, 1.0], SamplesError::NotAscending { index: 2, value: 0.3, previous: 0.6 }),
            (&[0.0, 0.5], SamplesError::LastNotOne(0.5)),
        ];
        for (c, e) in cases {
            assert_eq!(check_samples(c), Err(e), "{c:?}");
        }
        assert!(matches!(check_samples(&[0.0, f64::NAN, 1.0]), Err(SamplesError::OutOfRange { index: 1, .. })));
        assert!(matches!(check_samples(&[0.0, 1.0, 1.0]), Err(SamplesError::NotAscending { index: 2, .. })));
    }

    fn random_params(g: &mut XorShift, scale: f64) -> HandParams {
        let phi: Vec<f64> = (0..NUM_PARAMS).map(|i| if i < 3 { 0.1 * g.symmetric() } else { scale * g.symmetric() }).collect();
        HandParams::try_from_slice(&phi).unwrap()
    }

    /// The rotations of φ(c) as matrices, for comparing parameter vectors that may differ by
    /// 2π-equivalent rotation vectors.
    fn same_rotations(model: &HandModel, a: &HandParams, b: &HandParams, tol: f64) -> bool {
        (0..NUM_JOINTS).all(|k| (rotation::exp(&model.joint_rotvec(a, k)) - rotation::exp(&model.joint_rotvec(b, k))).norm() < tol)
    }

    #[test]
    fn endpoints_are_reproduced_and_midpoints_are_on_the_geodesic() {
        let m = hand_model::builtin::load().unwrap();
        let mut g = XorShift::new(4);
        for space in [RotationSpace::Full, RotationSpace::Offsets] {
            let (p0, p1) = (random_params(&mut g, 0.6), random_params(&mut g, 0.6));
            assert!(same_rotations(&m, &interpolate(&m, &p0, &p1, 0.0, space), &p0, 1e-12));
            assert!(same_rotations(&m, &interpolate(&m, &p0, &p1, 1.0, space), &p1, 1e-12));
            // Global rotation at c = ½: the geodesic midpoint R₀ exp(½ log(R₀ᵀ R₁)).
            let half = interpolate(&m, &p0, &p1, 0.5, space);
            let (r0, r1) = (rotation::exp(&Vector3::from(p0.global_orient)), rotation::exp(&Vector3::from(p1.global_orient)));
            let mid = r0 * rotation::exp(&(rotation::log(&(r0.transpose() * r1)) * 0.5));
            assert!((rotation::exp(&Vector3::from(half.global_orient)) - mid).norm() < 1e-12);
            assert!((half.betas[3] - 0.5 * (p0.betas[3] + p1.betas[3])).abs() < 1e-15);
        }
    }

    /// Central differences (h = 1e-6) of φ(c) w.r.t. both endpoints at random parameters,
    /// including endpoints ≈ π apart (the shortest-arc flip side) and nearly equal endpoints
    /// (the nlerp branch). Bound 1e-6 absolute on entries of size O(1): truncation h²·|f‴| ≲ 1e-11,
    /// rounding ε/h ≈ 1e-10.
    #[test]
    fn jacobians_match_central_differences_for_both_endpoints() {
        let m = hand_model::builtin::load().unwrap();
        let mut g = XorShift::new(77);
        const H: f64 = 1e-6;
        let mut worst = 0.0f64;
        for case in 0..8 {
            let p0 = random_params(&mut g, 0.8);
            let mut p1 = random_params(&mut g, 0.8);
            if case == 6 {
                p1 = p0;
                p1.pose[4] += 3e-5; // nlerp branch for joint 2
                p1.global_orient[0] += 2e-5;
            }
            if case == 7 {
                p1.global_orient = (Vector3::from(p0.global_orient) + Vector3::new(0.3, 2.6, -1.0)).into();
            }
            for &c in &[0.0, 1.0 / 3.0, 0.5, 0.8, 1.0] {
                for space in [RotationSpace::Full, RotationSpace::Offsets] {
                    let (_, jac) = interpolate_with_jacobian(&m, &p0, &p1, c, space);
                    let (d0, d1) = jac.dense();
                    for (end, d) in [(0, &d0), (1, &d1)] {
                        for col in 0..NUM_PARAMS {
                            let perturbed = |delta: f64| {
                                let (mut a, mut b) = (p0.to_vec(), p1.to_vec());
                                if end == 0 {
                                    a[col] += delta
                                } else {
                                    b[col] += delta
                                }
                                interpolate(
                                    &m,
                                    &HandParams::try_from_slice(&a).unwrap(),
                                    &HandParams::try_from_slice(&b).unwrap(),
                                    c,
                                    space,
                                )
                                .to_vec()
                            };
                            let fd = central_each(perturbed, H);
                            for row in 0..NUM_PARAMS {
                                let fd = fd[row];
                                let err = (fd - d[row * NUM_PARAMS + col]).abs();
                                worst = worst.max(err);
                                assert!(
                                    err < 1e-6,
                                    "case {case} c {c} {space:?} end {end}: ∂φ[{row}]/∂φ[{col}] analytic {} fd {fd}",
                                    d[row * NUM_PARAMS + col]
                                );
                            }
                        }
                    }
                }
            }
        }
        eprintln!("interp Jacobians: worst absolute error vs central differences {worst:.2e}");
    }

    #[test]
    fn vjp_equals_the_transposed_dense_jacobian() {
        let m = hand_model::builtin::load().unwrap();
        let mut g = XorShift::new(8);
        let (p0, p1) = (random_params(&mut g, 0.7), random_params(&mut g, 0.7));
        let (_, jac) = interpolate_with_jacobian(&m, &p0, &p1, 0.4, RotationSpace::Full);
        let gvec: [f64; NUM_PARAMS] = std::array::from_fn(|_| g.symmetric());
        let (g0, g1) = jac.vjp(&gvec);
        let (d0, d1) = jac.dense();
        for col in 0..NUM_PARAMS {
            let e0: f64 = (0..NUM_PARAMS).map(|r| d0[r * NUM_PARAMS + col] * gvec[r]).sum();
            let e1: f64 = (0..NUM_PARAMS).map(|r| d1[r * NUM_PARAMS + col] * gvec[r]).sum();
            assert!((e0 - g0[col]).abs() < 1e-12 && (e1 - g1[col]).abs() < 1e-12);
        }
    }
}
