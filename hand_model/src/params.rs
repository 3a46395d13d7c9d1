//! `HandParams`: one frame's hand parameters, and the flat 61-vector layout
//! `φ = [trans 3, global_orient 3, pose 45, betas 10]` (docs/ARCHITECTURE.md). `pose` follows the model's
//! convention: offsets from `hands_mean` unless the model says `flat_hand_mean`.

use crate::error::ModelError;
use crate::model::{HandModel, NUM_BETAS, NUM_POSE};

/// Length of the flat parameter vector φ.
pub const NUM_PARAMS: usize = 61;
/// Offset of `trans` (metres, camera/world frame) in φ.
pub const TRANS: usize = 0;
/// Offset of `global_orient` (axis-angle, rad; rotation about the wrist J_0(β)).
pub const GLOBAL_ORIENT: usize = 3;
/// Offset of `pose` (15 joints × axis-angle).
pub const POSE: usize = 6;
/// Offset of `betas`.
pub const BETAS: usize = 51;

/// One frame's hand parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandParams {
    /// Translation added last, metres.
    pub trans: [f64; 3],
    /// Global rotation about the wrist, axis-angle (rad).
    #[serde(default)]
    pub global_orient: [f64; 3],
    /// 15 joint rotations, axis-angle (rad), MANO joint order 1..15.
    #[serde(with = "serde_pose")]
    pub pose: [f64; NUM_POSE],
    /// Shape coefficients.
    #[serde(default)]
    pub betas: [f64; NUM_BETAS],
}

mod serde_pose {
    use super::NUM_POSE;
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(v: &[f64; NUM_POSE], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter())
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; NUM_POSE], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into().map_err(|v: Vec<f64>| serde::de::Error::custom(format!("pose has {} values, expected 45", v.len())))
    }
}

impl Default for HandParams {
    fn default() -> Self {
        Self::zeros()
    }
}

impl HandParams {
    /// All zeros: with offsets from `hands_mean`, the relaxed mean hand at the origin.
    pub fn zeros() -> Self {
        Self { trans: [0.0; 3], global_orient: [0.0; 3], pose: [0.0; NUM_POSE], betas: [0.0; NUM_BETAS] }
    }

    /// φ as a 61-vector.
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(NUM_PARAMS);
        v.extend_from_slice(&self.trans);
        v.extend_from_slice(&self.global_orient);
        v.extend_from_slice(&self.pose);
        v.extend_from_slice(&self.betas);
        v
    }

    /// From a 61-vector; errors on a wrong length or a non-finite value.
    pub fn try_from_slice(phi: &[f64]) -> Result<Self, ModelError> {
        if phi.len() != NUM_PARAMS {
            return Err(ModelError::BadParams(format!("{} values, expected {NUM_PARAMS}", phi.len())));
        }
        if let Some(i) = phi.iter().position(|x| !x.is_finite()) {
            return Err(ModelError::BadParams(format!("value {} at index {i} is not finite", phi[i])));
        }
        let mut p = Self::zeros();
        p.trans.copy_from_slice(&phi[TRANS..GLOBAL_ORIENT]);
        p.global_orient.copy_from_slice(&phi[GLOBAL_ORIENT..POSE]);
        p.pose.copy_from_slice(&phi[POSE..BETAS]);
        p.betas.copy_from_slice(&phi[BETAS..]);
        Ok(p)
    }

    /// From the EvHandPose network layout `[pose 45, trans 3, betas 10, rot 3]`.
    pub fn try_from_evhandpose_layout(v: &[f64]) -> Result<Self, ModelError> {
        let mut phi = Vec::with_capacity(NUM_PARAMS);
        if v.len() == NUM_PARAMS {
            phi.extend_from_slice(&v[45..48]);
            phi.extend_from_slice(&v[58..61]);
            phi.extend_from_slice(&v[0..45]);
            phi.extend_from_slice(&v[48..58]);
        }
        Self::try_from_slice(&phi)
            .map_err(|_| ModelError::BadParams(format!("EvHandPose layout: {} values, expected {NUM_PARAMS} finite", v.len())))
    }

    /// The EvHandPose network layout `[pose 45, trans 3, betas 10, rot 3]`.
    pub fn to_evhandpose_layout(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(NUM_PARAMS);
        v.extend_from_slice(&self.pose);
        v.extend_from_slice(&self.trans);
        v.extend_from_slice(&self.betas);
        v.extend_from_slice(&self.global_orient);
        v
    }

    /// Pose from k PCA coefficients: full pose = hands_mean + Σ c_i · hands_components\[i\];
    /// stored in the model's convention (offsets when not flat_hand_mean).
    pub fn set_pose_from_pca(&mut self, model: &HandModel, coeffs: &[f64]) -> Result<(), ModelError> {
        let k = model.hands_components.len() / NUM_POSE;
        if coeffs.len() > k {
            return Err(ModelError::BadParams(format!("{} PCA coefficients, the model has {k} components", coeffs.len())));
        }
        let mut full = [0.0; NUM_POSE];
        for (i, c) in coeffs.iter().enumerate() {
            for (d, x) in full.iter_mut().enumerate() {
                *x += c * model.hands_components[i * NUM_POSE + d];
            }
        }
        if model.flat_hand_mean {
            for (x, m) in full.iter_mut().zip(&model.hands_mean) {
                *x += m;
            }
        }
        self.pose = full;
        Ok(())
    }

    /// Mirror right ↔ left: the reflection x → −x maps a rotation vector (a, b, c) to
    /// (a, −b, −c) and a translation (x, y, z) to (−x, y, z); shape is unchanged. REFERENCE.md §1.
    pub fn mirrored(&self) -> Self {
        let mut p = *self;
        p.trans[0] = -p.trans[0];
        for i in [1, 2] {
            p.global_orient[i] = -p.global_orient[i];
        }
        for r in p.pose.chunks_exact_mut(3) {
            r[1] = -r[1];
            r[2] = -r[2];
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_pose_is_the_mean_plus_components() {
        let mut m = crate::builtin::load().unwrap();
        let mut p = HandParams::zeros();
        p.set_pose_from_pca(&m, &[0.5, -0.25]).unwrap();
        for i in 0..45 {
            let want = 0.5 * m.hands_components[i] - 0.25 * m.hands_components[45 + i];
            assert!((p.pose[i] - want).abs() < 1e-15); // offsets from hands_mean
        }
        m.flat_hand_mean = true;
        p.set_pose_from_pca(&m, &[0.5, -0.25]).unwrap();
        assert!((p.pose[2] - (m.hands_mean[2] + 0.5 * m.hands_components[2] - 0.25 * m.hands_components[47])).abs() < 1e-15);
        assert!(matches!(p.set_pose_from_pca(&m, &[0.0; 46]), Err(ModelError::BadParams(_))));
    }

    #[test]
    fn layouts_round_trip() {
        let phi: Vec<f64> = (0..NUM_PARAMS).map(|i| i as f64 * 0.01).collect();
        let p = HandParams::try_from_slice(&phi).unwrap();
        assert_eq!(p.to_vec(), phi);
        let e = p.to_evhandpose_layout();
        assert_eq!(HandParams::try_from_evhandpose_layout(&e).unwrap(), p);
        assert_eq!(p.mirrored().mirrored(), p);
        assert_eq!(p.mirrored().pose[1], -p.pose[1]);
        assert!(HandParams::try_from_slice(&phi[..60]).is_err());
        let mut bad = phi.clone();
        bad[7] = f64::NAN;
        assert!(matches!(HandParams::try_from_slice(&bad), Err(ModelError::BadParams(_))));
    }
}
