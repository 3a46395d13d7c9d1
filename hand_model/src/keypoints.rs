//! The 21 keypoints: 16 chain joints + 5 fingertip vertices (thumb, index, middle, ring, pinky)
//! in MANO-native order, and the OpenPose/FreiHAND order (0 wrist, 1–4 thumb, 5–8 index,
//! 9–12 middle, 13–16 ring, 17–20 pinky) that EvRealHands files use. REFERENCE.md §1.
//! Also vertex normals.

use crate::forward::{HandJacobian, HandOutput};
use crate::model::NUM_JOINTS;
use crate::params::NUM_PARAMS;

/// Number of keypoints.
pub const NUM_KEYPOINTS: usize = 21;
/// `openpose[i] = native[NATIVE_OF_OPENPOSE[i]]`.
pub const NATIVE_OF_OPENPOSE: [usize; NUM_KEYPOINTS] = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20];
/// `native[i] = openpose[OPENPOSE_OF_NATIVE[i]]`.
pub const OPENPOSE_OF_NATIVE: [usize; NUM_KEYPOINTS] = [0, 5, 6, 7, 9, 10, 11, 17, 18, 19, 13, 14, 15, 1, 2, 3, 4, 8, 12, 16, 20];

/// Keypoint order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeypointOrder {
    /// 16 MANO joints then tips thumb, index, middle, ring, pinky.
    Native,
    /// OpenPose / FreiHAND.
    OpenPose,
}

/// Reorders native keypoints to OpenPose order.
pub fn native_to_openpose<T: Copy>(native: &[T; NUM_KEYPOINTS]) -> [T; NUM_KEYPOINTS] {
    NATIVE_OF_OPENPOSE.map(|i| native[i])
}

/// Reorders OpenPose keypoints to native order.
pub fn openpose_to_native<T: Copy>(openpose: &[T; NUM_KEYPOINTS]) -> [T; NUM_KEYPOINTS] {
    OPENPOSE_OF_NATIVE.map(|i| openpose[i])
}

impl HandOutput {
    /// The 21 keypoints (metres) in the given order.
    pub fn keypoints(&self, order: KeypointOrder) -> [[f64; 3]; NUM_KEYPOINTS] {
        let mut native = [[0.0; 3]; NUM_KEYPOINTS];
        native[..NUM_JOINTS].copy_from_slice(&self.joints);
        for (t, &v) in self.fingertip_ids.iter().enumerate() {
            native[NUM_JOINTS + t] = self.vertices[v];
        }
        match order {
            KeypointOrder::Native => native,
            KeypointOrder::OpenPose => native_to_openpose(&native),
        }
    }

    /// Area-weighted vertex normals (unit; zero for vertices in no face).
    pub fn vertex_normals(&self, faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
        let mut n = vec![[0.0f64; 3]; self.vertices.len()];
        for f in faces {
            let [a, b, c] = f.map(|i| self.vertices[i as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let cr = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
            for &i in f {
                for d in 0..3 {
                    n[i as usize][d] += cr[d];
                }
            }
        }
        for v in &mut n {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if l > 0.0 {
                v.iter_mut().for_each(|x| *x /= l);
            }
        }
        n
    }
}

impl HandJacobian {
    /// ∂keypoints/∂φ, `[21·3][61]` row-major, in the given order.
    pub fn keypoints(&self, fingertip_ids: &[usize; 5], order: KeypointOrder) -> Vec<f64> {
        let row3 = 3 * NUM_PARAMS;
        let mut out = vec![0.0; NUM_KEYPOINTS * row3];
        for (i, rows) in out.chunks_exact_mut(row3).enumerate() {
            let src = match order {
                KeypointOrder::Native => i,
                KeypointOrder::OpenPose => NATIVE_OF_OPENPOSE[i],
            };
            if src < NUM_JOINTS {
                rows.copy_from_slice(&self.joints()[src * row3..][..row3]);
            } else {
                let v = fingertip_ids[src - NUM_JOINTS];
                for (a, row) in rows.chunks_exact_mut(NUM_PARAMS).enumerate() {
                    for (c, x) in row.iter_mut().enumerate() {
                        *x = self.vertex_entry(v, a, c);
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::central_each;

    /// Central differences (h = 1e-6) of the OpenPose-ordered keypoints against the keypoint
    /// Jacobian; bound 1e-8 as in the forward tests (entries are O(0.01–0.1)).
    #[test]
    fn keypoint_jacobian_matches_central_differences() {
        let m = crate::builtin::load().unwrap();
        let phi: Vec<f64> = (0..NUM_PARAMS).map(|i| ((i * 29 % 13) as f64 - 6.0) * 0.07).collect();
        let p = crate::HandParams::try_from_slice(&phi).unwrap();
        let (_, jac) = m.forward_with_jacobian(&p);
        let jk = jac.keypoints(&m.fingertip_ids, KeypointOrder::OpenPose);
        let mut worst = 0.0f64;
        for col in 0..NUM_PARAMS {
            let at = |s: f64| {
                let mut a = phi.clone();
                a[col] += s;
                m.forward(&crate::HandParams::try_from_slice(&a).unwrap())
                    .keypoints(KeypointOrder::OpenPose)
                    .iter()
                    .flatten()
                    .copied()
                    .collect()
            };
            let fd = central_each(at, 1e-6);
            for k in 0..NUM_KEYPOINTS {
                for c in 0..3 {
                    let fd = fd[3 * k + c];
                    worst = worst.max((fd - jk[(3 * k + c) * NUM_PARAMS + col]).abs());
                }
            }
        }
        eprintln!("keypoint Jacobian: max abs error {worst:.2e}");
        assert!(worst < 1e-8);
    }

    #[test]
    fn normals_of_the_builtin_hand_point_outwards() {
        let m = crate::builtin::load().unwrap();
        let out = m.forward(&crate::HandParams::zeros());
        let n = out.vertex_normals(&m.faces);
        // Fingertip poles: the normal points along the finger, away from the distal joint.
        for (t, &dip) in [15usize, 3, 6, 12, 9].iter().enumerate() {
            let v = out.vertices[m.fingertip_ids[t]];
            let d: Vec<f64> = (0..3).map(|c| v[c] - out.joints[dip][c]).collect();
            let dot: f64 = (0..3).map(|c| d[c] * n[m.fingertip_ids[t]][c]).sum();
            assert!(dot > 0.0, "tip {t}");
        }
    }

    #[test]
    fn orders_are_inverse_permutations() {
        let native: [usize; NUM_KEYPOINTS] = std::array::from_fn(|i| i);
        assert_eq!(openpose_to_native(&native_to_openpose(&native)), native);
        let op = native_to_openpose(&native);
        // OpenPose 4 is the thumb tip = native 16; OpenPose 20 the pinky tip = native 20.
        assert_eq!((op[4], op[8], op[12], op[16], op[20]), (16, 17, 18, 19, 20));
        assert_eq!((op[1], op[5], op[9], op[13], op[17]), (13, 1, 4, 10, 7));
    }
}
