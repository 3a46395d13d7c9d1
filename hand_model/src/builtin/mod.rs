//! The built-in open hand: a procedural, licence-free right hand with MANO's structure, so that
//! everything runs without the licensed MANO download.
//!
//! Built on MANO's rest skeleton (REFERENCE.md §1, identity rest rotations), so real MANO pose
//! vectors (e.g. EvRealHands annotations) articulate it the same way:
//! - surface ([`geometry`]): 778 vertices, 1538 faces, open at the wrist;
//! - `J_regressor`: each joint a weighted mean of the ring(s) around it, corrected by the
//!   least-norm change of weights that makes J_regressor·v_template equal the rest skeleton;
//! - `weights`: smooth LBS weights along each chain (smoothstep blends of half-width
//!   `BLEND_M` around each joint), the palm on the wrist with knuckle blending;
//! - `shapedirs`: 10 linear modes, β_k = 1 ≈ one standard deviation (size, palm width, finger
//!   length, thickness, palm length, thumb length, index:ring ratio, pinky length, finger
//!   slenderness, palm thickness);
//! - `posedirs`: a volume-preserving corrective, Δv = −c w(1−w)((R−I) + (R−I)ᵀ)(v − J_k)
//!   = 2c(1 − cos θ) w(1−w)(I − nnᵀ)(v − J_k) for a rotation θ about n, which is linear in
//!   the pose feature R − I and pushes the skin of a bent joint's blend zone outwards,
//!   countering LBS's collapse;
//! - `hands_mean`: a relaxed, slightly flexed hand; `hands_components`: an orthonormal basis
//!   whose first rows are whole-hand synergies (flexion, spread, thumb, hook).
//!
//! Stored in `data/builtin_hand.npz` and embedded; [`generate`] rebuilds it bit for bit.

pub mod geometry;

use nalgebra::{DMatrix, DVector, Vector3};

use crate::io::{ArrayData, RawArray, RawModel};
use crate::model::{HandModel, LoadOptions, Side, NUM_BETAS, NUM_JOINTS, NUM_POSE, NUM_POSE_FEATURES};
use geometry::{Part, Surface, CHAINS, THUMB};

/// The embedded built-in model file.
pub const BUILTIN_NPZ: &[u8] = include_bytes!("../../../data/builtin_hand.npz");

/// MANO's right-hand rest skeleton at β = 0 (m, native order), REFERENCE.md §1.
pub const MANO_REST_JOINTS: [[f64; 3]; NUM_JOINTS] = [
    [0.09567, 0.00638, 0.00619],
    [0.00757, 0.00118, 0.02687],
    [-0.02511, 0.00519, 0.02909],
    [-0.04726, 0.00389, 0.02898],
    [0.00101, 0.00490, 0.00283],
    [-0.03017, 0.00677, -0.00277],
    [-0.05308, 0.00551, -0.00671],
    [0.02688, -0.00356, -0.03702],
    [0.00987, -0.00350, -0.04952],
    [-0.00600, -0.00419, -0.05985],
    [0.01393, 0.00243, -0.02049],
    [-0.01438, 0.00449, -0.02559],
    [-0.03790, 0.00280, -0.03322],
    [0.07158, -0.00914, 0.03200],
    [0.05195, -0.00825, 0.05570],
    [0.02973, -0.01368, 0.07022],
];

/// Half-width (m) of the LBS blend around each finger joint.
const BLEND_M: f64 = 0.0055;
/// Strength c of the volume-preserving pose corrective (0.8 restores the cross-section length
/// of a 90° bend at w = ½ to ≈ 0.99 of rest).
const CORRECTIVE_GAIN: f64 = 0.8;

/// Loads the embedded built-in hand.
pub fn load() -> Result<HandModel, crate::ModelError> {
    let raw = crate::io::npz::decode(BUILTIN_NPZ)?;
    HandModel::from_raw(&raw, &LoadOptions { side: Some(Side::Right), ..Default::default() })
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Generates the built-in hand from scratch (deterministic), as the raw arrays of its file.
pub fn generate_raw() -> RawModel {
    let surf = geometry::build(&MANO_REST_JOINTS);
    let n = surf.verts.len();
    let weights = skinning_weights(&surf);
    let float = |shape: Vec<usize>, v: Vec<f64>| RawArray { shape, dtype: "<f8".into(), data: ArrayData::Float(v) };
    let int = |shape: Vec<usize>, dtype: &str, v: Vec<i64>| RawArray { shape, dtype: dtype.into(), data: ArrayData::Int(v) };
    let kintree = crate::model::kintree_table(&crate::model::MANO_PARENTS);
    let tips = [surf.poles[THUMB], surf.poles[0], surf.poles[1], surf.poles[3], surf.poles[2]];
    let arrays = [
        ("v_template", float(vec![n, 3], surf.verts.iter().flat_map(|v| [v.pos.x, v.pos.y, v.pos.z]).collect())),
        ("shapedirs", float(vec![n, 3, NUM_BETAS], shape_modes(&surf))),
        ("posedirs", float(vec![n, 3, NUM_POSE_FEATURES], pose_correctives(&surf, &weights))),
        ("J_regressor", float(vec![NUM_JOINTS, n], joint_regressor(&surf))),
        ("weights", float(vec![n, NUM_JOINTS], weights)),
        ("kintree_table", int(vec![2, NUM_JOINTS], "<i8", kintree)),
        ("f", int(vec![surf.faces.len(), 3], "<u4", surf.faces.iter().flatten().map(|&i| i64::from(i)).collect())),
        ("hands_components", float(vec![NUM_POSE, NUM_POSE], pose_basis())),
        ("hands_mean", float(vec![NUM_POSE], relaxed_mean().to_vec())),
        ("fingertip_ids", int(vec![5], "<i8", tips.iter().map(|&i| i as i64).collect())),
    ];
    RawModel { arrays: arrays.into_iter().map(|(k, a)| (k.to_owned(), a)).collect(), strings: Default::default() }
}

/// The generated hand, validated by the same loader as every model file.
pub fn generate() -> Result<HandModel, crate::ModelError> {
    HandModel::from_raw(&generate_raw(), &LoadOptions { side: Some(Side::Right), ..Default::default() })
}

/// The generated model as npz bytes (what `data/builtin_hand.npz` holds).
pub fn generate_npz() -> Result<Vec<u8>, crate::ModelError> {
    generate()?.to_npz_bytes()
}

/// Weights of a chain vertex at arc length s along chain c: the proximal joint up to the
/// middle joint, then the middle, then the distal joint, blended by smoothsteps.
fn chain_weights(surf: &Surface, c: usize, s: f64, row: &mut [f64]) {
    let [l1, l2, _] = surf.lengths[c];
    let [ja, jb, jc] = CHAINS[c];
    let to_b = smoothstep((s - l1 + BLEND_M) / (2.0 * BLEND_M));
    let to_c = smoothstep((s - l1 - l2 + BLEND_M) / (2.0 * BLEND_M));
    // Near the base the palm (wrist joint) still pulls a little.
    let base = BLEND_M * 2.5;
    let from_wrist = 1.0 - smoothstep(s / base);
    row[0] += from_wrist;
    let rest = 1.0 - from_wrist;
    row[ja] += rest * (1.0 - to_b);
    row[jb] += rest * (to_b - to_c);
    row[jc] += rest * to_c;
}

fn skinning_weights(surf: &Surface) -> Vec<f64> {
    let n = surf.verts.len();
    let mut w = vec![0.0; n * NUM_JOINTS];
    for (i, v) in surf.verts.iter().enumerate() {
        let row = &mut w[i * NUM_JOINTS..][..NUM_JOINTS];
        match v.part {
            Part::Chain { chain, s } => chain_weights(surf, chain, s, row),
            Part::Base { chains } => {
                let k = chains.iter().flatten().count() as f64;
                row[0] += 0.5;
                for c in chains.iter().flatten() {
                    row[CHAINS[*c][0]] += 0.5 / k;
                }
            }
            Part::Palm { t } => {
                // Distal palm follows the nearest knuckles a little (Gaussian in z).
                let knuckle = 0.35 * smoothstep((t - 0.5) / 0.5);
                row[0] += 1.0 - knuckle;
                if knuckle > 0.0 {
                    let g: Vec<(usize, f64)> = [0usize, 1, 3, 2]
                        .iter()
                        .map(|&c| {
                            let j = MANO_REST_JOINTS[CHAINS[c][0]];
                            (CHAINS[c][0], (-((v.pos.z - j[2]) / 0.012).powi(2)).exp())
                        })
                        .collect();
                    let total: f64 = g.iter().map(|x| x.1).sum();
                    for (j, gi) in g {
                        row[j] += knuckle * gi / total;
                    }
                }
                // The thenar side of the mid palm moves with the thumb's first joint.
                let r = (v.pos - Vector3::from(MANO_REST_JOINTS[13])).norm();
                let thenar = 0.4 * (1.0 - smoothstep((r - 0.008) / 0.014));
                if thenar > 0.0 {
                    for x in row.iter_mut() {
                        *x *= 1.0 - thenar;
                    }
                    row[13] += thenar;
                }
            }
        }
        let total: f64 = row.iter().sum();
        row.iter_mut().for_each(|x| *x /= total);
    }
    w
}

/// Rows of J_regressor: uniform over the joint's ring(s), then the least-norm correction
/// Δ = A λ, A = [1 | V] (V the ring positions), that makes the row sum to 1 and regress the
/// rest joint exactly (solved by SVD, so coplanar rings are fine).
fn joint_regressor(surf: &Surface) -> Vec<f64> {
    let n = surf.verts.len();
    let mut reg = vec![0.0; NUM_JOINTS * n];
    for j in 0..NUM_JOINTS {
        let ids: Vec<usize> = if j == 0 {
            surf.palm_rings[0].clone()
        } else {
            let c = CHAINS.iter().position(|ch| ch.contains(&j)).unwrap_or(0);
            let k = CHAINS[c].iter().position(|&x| x == j).unwrap_or(0);
            match k {
                // A finger's MCP: its knuckle loop only, so that finger-length modes leave the
                // palm alone. The thumb's CMC: base loop and first ring (its loop is far from
                // J13, and the two are not coplanar).
                0 if c != THUMB => surf.base_loops[c].clone(),
                0 => surf.base_loops[c].iter().chain(&surf.chain_rings[c][0]).copied().collect(),
                // Middle and distal joints: the ring centred on the joint.
                _ => {
                    let station = if c == THUMB { [2, 4][k - 1] } else { [3, 6][k - 1] };
                    surf.chain_rings[c][station].clone()
                }
            }
        };
        let m = ids.len();
        let target = Vector3::from(MANO_REST_JOINTS[j]);
        let mut a = DMatrix::<f64>::zeros(m, 4);
        let mut mean = Vector3::zeros();
        for (r, &i) in ids.iter().enumerate() {
            let p = surf.verts[i].pos;
            a[(r, 0)] = 1.0;
            a[(r, 1)] = p.x;
            a[(r, 2)] = p.y;
            a[(r, 3)] = p.z;
            mean += p / m as f64;
        }
        let e = target - mean;
        let rhs = DVector::from_vec(vec![0.0, e.x, e.y, e.z]);
        let gram = a.transpose() * &a;
        let lambda = gram.svd(true, true).solve(&rhs, 1e-14).unwrap_or_else(|_| DVector::zeros(4));
        let delta = &a * lambda;
        for (r, &i) in ids.iter().enumerate() {
            reg[j * n + i] += 1.0 / m as f64 + delta[r];
        }
    }
    reg
}

/// The 10 shape modes as displacement fields `[V,3,10]`.
fn shape_modes(surf: &Surface) -> Vec<f64> {
    let n = surf.verts.len();
    let mut sd = vec![0.0; n * 3 * NUM_BETAS];
    let wrist = Vector3::from(MANO_REST_JOINTS[0]);
    let midline_z = -0.003;
    for (i, v) in surf.verts.iter().enumerate() {
        let chain = match v.part {
            Part::Chain { chain, .. } => Some(chain),
            _ => None,
        };
        let root = chain.map(|c| Vector3::from(MANO_REST_JOINTS[CHAINS[c][0]]));
        // The point that moves rigidly with the palm: the vertex itself on the palm, the
        // chain's root joint for a finger.
        let anchor = root.unwrap_or(v.pos);
        let along = v.center - root.unwrap_or(v.center);
        let radial = v.pos - v.center;
        let is = |c: usize| chain == Some(c);
        let modes: [Vector3<f64>; NUM_BETAS] = [
            (v.pos - wrist) * 0.05,
            Vector3::new(0.0, 0.0, 0.07 * (anchor.z - midline_z)),
            if chain.is_some_and(|c| c != THUMB) { along * 0.07 } else { Vector3::zeros() },
            radial * 0.08,
            Vector3::new(0.06 * (anchor.x - wrist.x), 0.0, 0.0),
            if is(THUMB) { along * 0.08 } else { Vector3::zeros() },
            if is(0) {
                along * 0.05
            } else if is(3) {
                along * -0.05
            } else {
                Vector3::zeros()
            },
            if is(2) { along * 0.10 } else { Vector3::zeros() },
            match v.part {
                Part::Chain { chain, s } => radial * (0.10 * s / surf.lengths[chain].iter().sum::<f64>()),
                _ => Vector3::zeros(),
            },
            if chain.is_none() { Vector3::new(0.0, 0.10 * radial.y, 0.0) } else { Vector3::zeros() },
        ];
        for (b, d) in modes.iter().enumerate() {
            for c in 0..3 {
                sd[(i * 3 + c) * NUM_BETAS + b] = d[c];
            }
        }
    }
    sd
}

/// posedirs `[V,3,135]`: for joint k ≥ 1 and feature (a, b) = (R_k − I)_{ab},
/// ∂Δv_{a'}/∂(R−I)_{ab} = −c w(1−w)(δ_{a'a} d_b + δ_{a'b} d_a), d = v − J_k.
fn pose_correctives(surf: &Surface, weights: &[f64]) -> Vec<f64> {
    let n = surf.verts.len();
    let mut pd = vec![0.0; n * 3 * NUM_POSE_FEATURES];
    for (i, v) in surf.verts.iter().enumerate() {
        for k in 1..NUM_JOINTS {
            let w = weights[i * NUM_JOINTS + k];
            let g = -CORRECTIVE_GAIN * w * (1.0 - w);
            if g == 0.0 {
                continue;
            }
            let d = v.pos - Vector3::from(MANO_REST_JOINTS[k]);
            for a in 0..3 {
                for b in 0..3 {
                    let f = 9 * (k - 1) + 3 * a + b;
                    pd[(i * 3 + a) * NUM_POSE_FEATURES + f] += g * d[b];
                    pd[(i * 3 + b) * NUM_POSE_FEATURES + f] += g * d[a];
                }
            }
        }
    }
    pd
}

/// Flexion axis of each finger (chain order index, middle, pinky, ring) at rest: perpendicular
/// to the proximal bone d within the palm plane, a = d × (−y) normalised, so that a rotation
/// θ about a curls the finger straight towards the palm (−y). For the middle finger it is ≈ +z.
pub fn finger_flexion_axes() -> [[f64; 3]; 4] {
    std::array::from_fn(|c| {
        let [a, b, _] = CHAINS[c].map(|j| Vector3::from(MANO_REST_JOINTS[j]));
        let mut d = b - a;
        d.y = 0.0;
        d.normalize().cross(&-Vector3::y()).normalize().into()
    })
}

/// Flexion axis of the thumb at rest (unit, ≈ perpendicular to the thumb in the palm plane).
const THUMB_FLEX_AXIS: [f64; 3] = [0.769, 0.0, 0.639];

/// Relaxed hand: fingers slightly curled about their flexion axes, thumb slightly flexed.
fn relaxed_mean() -> [f64; NUM_POSE] {
    let mut m = [0.0; NUM_POSE];
    let flex = [0.22, 0.30, 0.15];
    // Pinky (chain 2) and ring (chain 3) curl a little more at rest.
    let extra = [1.0, 1.0, 1.25, 1.12];
    let axes = finger_flexion_axes();
    for c in 0..4 {
        for (k, &j) in CHAINS[c].iter().enumerate() {
            for a in 0..3 {
                m[3 * (j - 1) + a] = flex[k] * extra[c] * axes[c][a];
            }
        }
    }
    for (k, &j) in CHAINS[THUMB].iter().enumerate() {
        let a = [0.10, 0.15, 0.12][k];
        for c in 0..3 {
            m[3 * (j - 1) + c] = a * THUMB_FLEX_AXIS[c];
        }
    }
    m
}

/// Orthonormal 45×45 basis, rows: all-finger flexion, finger spread, thumb flexion, hook
/// (MCP vs PIP/DIP), then the standard basis completed by Gram–Schmidt.
fn pose_basis() -> Vec<f64> {
    let mut seeds: Vec<[f64; NUM_POSE]> = Vec::new();
    let mut flex = [0.0; NUM_POSE];
    let mut spread = [0.0; NUM_POSE];
    let mut hook = [0.0; NUM_POSE];
    let axes = finger_flexion_axes();
    for c in 0..4 {
        for (k, &j) in CHAINS[c].iter().enumerate() {
            for a in 0..3 {
                flex[3 * (j - 1) + a] = axes[c][a];
                hook[3 * (j - 1) + a] = if k == 0 { -axes[c][a] } else { 0.5 * axes[c][a] };
            }
        }
        // Spread: abduction of MCPs away from the middle finger (index +, ring/pinky −).
        spread[3 * (CHAINS[c][0] - 1) + 1] = [1.0, 0.0, -1.5, -0.7][c];
    }
    let mut thumb = [0.0; NUM_POSE];
    for &j in &CHAINS[THUMB] {
        for c in 0..3 {
            thumb[3 * (j - 1) + c] = THUMB_FLEX_AXIS[c];
        }
    }
    seeds.extend([flex, spread, thumb, hook]);
    for e in 0..NUM_POSE {
        let mut v = [0.0; NUM_POSE];
        v[e] = 1.0;
        seeds.push(v);
    }
    let mut basis: Vec<[f64; NUM_POSE]> = Vec::new();
    for mut v in seeds {
        for _ in 0..2 {
            for b in &basis {
                let d: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
                v.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 1e-6 {
            v.iter_mut().for_each(|x| *x /= norm);
            basis.push(v);
        }
        if basis.len() == NUM_POSE {
            break;
        }
    }
    basis.into_iter().flatten().collect()
}

/// The built-in hand as raw arrays decoded from the embedded file.
pub fn embedded_raw() -> Result<RawModel, crate::ModelError> {
    crate::io::npz::decode(BUILTIN_NPZ)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn has_manos_sizes_and_is_an_oriented_disk_open_at_the_wrist() {
        let m = generate().unwrap();
        assert_eq!(m.n_vertices, 778);
        assert_eq!(m.faces.len(), 1538);
        // Every directed edge at most once (consistent orientation); undirected edges used by
        // two faces except the 16 wrist boundary edges.
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for f in &m.faces {
            assert!(f[0] != f[1] && f[1] != f[2] && f[0] != f[2], "degenerate face {f:?}");
            for e in 0..3 {
                *directed.entry((f[e], f[(e + 1) % 3])).or_default() += 1;
            }
        }
        assert!(directed.values().all(|&c| c == 1), "an edge is used twice in one direction");
        let boundary: Vec<_> = directed.keys().filter(|(a, b)| !directed.contains_key(&(*b, *a))).collect();
        assert_eq!(boundary.len(), 16);
        let wrist: Vec<u32> = (0..16).collect();
        assert!(boundary.iter().all(|(a, b)| wrist.contains(a) && wrist.contains(b)));
        // Outward orientation: positive enclosed volume when the wrist is closed by a fan.
        let c = Vector3::from(MANO_REST_JOINTS[0]);
        let p = |i: u32| Vector3::new(m.v_template[3 * i as usize], m.v_template[3 * i as usize + 1], m.v_template[3 * i as usize + 2]) - c;
        let vol: f64 = m.faces.iter().map(|f| p(f[0]).dot(&p(f[1]).cross(&p(f[2]))) / 6.0).sum();
        assert!(vol > 5e-5, "volume {vol} m³ (a hand is ≈ 3–4e-4)");
    }

    #[test]
    fn regresses_manos_rest_skeleton_exactly() {
        let m = generate().unwrap();
        let j = m.rest_joints();
        for k in 0..NUM_JOINTS {
            for c in 0..3 {
                assert!((j[k][c] - MANO_REST_JOINTS[k][c]).abs() < 1e-12, "joint {k}: {:?}", j[k]);
            }
        }
        for k in 0..NUM_JOINTS {
            let s: f64 = (0..m.n_vertices).map(|v| m.j_regressor[k * m.n_vertices + v]).sum();
            assert!((s - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn weights_are_a_partition_of_unity_and_basis_is_orthonormal() {
        let m = generate().unwrap();
        for row in m.weights.chunks_exact(NUM_JOINTS) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert!(row.iter().all(|&w| w >= 0.0));
        }
        let k = m.hands_components.len() / NUM_POSE;
        assert_eq!(k, NUM_POSE);
        for a in 0..k {
            for b in 0..k {
                let d: f64 = (0..NUM_POSE).map(|i| m.hands_components[a * NUM_POSE + i] * m.hands_components[b * NUM_POSE + i]).sum();
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(crate::JointLimits::anatomical().contains(&m.hands_mean));
    }

    #[test]
    fn shape_modes_do_what_their_names_say() {
        let m = generate().unwrap();
        let len = |betas: [f64; NUM_BETAS], a: usize, b: usize| {
            let p = crate::HandParams { betas, ..crate::HandParams::zeros() };
            let kp = m.forward(&p).keypoints(crate::KeypointOrder::Native);
            (Vector3::from(kp[a]) - Vector3::from(kp[b])).norm()
        };
        let unit = |k: usize, s: f64| {
            let mut b = [0.0; NUM_BETAS];
            b[k] = s;
            b
        };
        // 0 size: everything ×1.05 per unit; 2 finger length: middle finger (MCP 4 → tip 18)
        // longer, palm (wrist 0 → MCP 4) unchanged; 4 palm length: the reverse; 7 pinky only.
        let base_finger = len([0.0; NUM_BETAS], 4, 18);
        let base_palm = len([0.0; NUM_BETAS], 0, 4);
        assert!((len(unit(0, 1.0), 0, 18) / len([0.0; NUM_BETAS], 0, 18) - 1.05).abs() < 1e-9);
        assert!(len(unit(2, 1.0), 4, 18) > base_finger * 1.05);
        assert!((len(unit(2, 1.0), 0, 4) - base_palm).abs() < 1e-9);
        assert!(len(unit(4, 1.0), 0, 4) > base_palm * 1.04);
        assert!((len(unit(7, 1.0), 4, 18) - base_finger).abs() < 1e-9);
        assert!(len(unit(7, 1.0), 7, 20) > len([0.0; NUM_BETAS], 7, 20) * 1.08);
    }

    #[test]
    fn embedded_file_is_what_generate_writes_bit_for_bit() {
        let bytes = generate_npz().unwrap();
        assert!(bytes == BUILTIN_NPZ, "data/builtin_hand.npz is stale: run `evhandfit model build-builtin`");
    }
}
