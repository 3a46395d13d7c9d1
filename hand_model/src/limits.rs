//! Anatomical joint limits as box bounds on each axis-angle component of the full 45-D pose
//! (MANO joints 1..15), for the solvers.
//!
//! In MANO's rest frame the fingers point along −x, the palm faces −y and the thumb lies
//! towards +z (REFERENCE.md §1), so for the four fingers the components are, approximately,
//! x = twist about the bone, y = abduction/adduction (about the palm normal) and
//! z = flexion (+z curls the finger towards the palm). The ranges are rounded, deliberately
//! generous versions of the active ranges of motion reported in hand-surgery references
//! (e.g. Hume et al. 1990; the AAOS tables): MCP flexion ≈ 90–100°, hyperextension ≈ 30°,
//! abduction ≈ ±20–25°; PIP flexion ≈ 100–110°; DIP flexion ≈ 80–90°, hyperextension ≈ 20°;
//! twist, which a real finger barely has, is allowed a little to absorb MANO's non-aligned
//! axes. The thumb's axes are oblique in this frame (its flexion axis is ≈ (0.77, 0, 0.64)), so
//! its boxes are wide and symmetric rather than precise. These are approximations to keep a
//! fit plausible, not clinical limits.

use crate::model::{HandModel, NUM_POSE};

/// Degrees → radians.
const DEG: f64 = std::f64::consts::PI / 180.0;

/// [lower, upper] (rad) of (x, y, z) per finger-joint kind.
const MCP: [[f64; 2]; 3] = [[-20.0 * DEG, 20.0 * DEG], [-25.0 * DEG, 25.0 * DEG], [-30.0 * DEG, 100.0 * DEG]];
const PIP: [[f64; 2]; 3] = [[-12.0 * DEG, 12.0 * DEG], [-10.0 * DEG, 10.0 * DEG], [-5.0 * DEG, 110.0 * DEG]];
const DIP: [[f64; 2]; 3] = [[-12.0 * DEG, 12.0 * DEG], [-10.0 * DEG, 10.0 * DEG], [-20.0 * DEG, 90.0 * DEG]];
const THUMB_CMC: [[f64; 2]; 3] = [[-60.0 * DEG, 60.0 * DEG], [-60.0 * DEG, 60.0 * DEG], [-60.0 * DEG, 60.0 * DEG]];
const THUMB_MCP: [[f64; 2]; 3] = [[-45.0 * DEG, 45.0 * DEG], [-45.0 * DEG, 45.0 * DEG], [-45.0 * DEG, 70.0 * DEG]];
const THUMB_IP: [[f64; 2]; 3] = [[-30.0 * DEG, 90.0 * DEG], [-30.0 * DEG, 30.0 * DEG], [-30.0 * DEG, 90.0 * DEG]];

/// Box bounds on the full pose (45 components, joints 1..15 in MANO order).
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    /// Lower bounds (rad).
    pub lower: [f64; NUM_POSE],
    /// Upper bounds (rad).
    pub upper: [f64; NUM_POSE],
}

impl JointLimits {
    /// The anatomical limits above (right hand; mirror for a left-hand model in its own frame).
    pub fn anatomical() -> Self {
        // MANO joint order 1..15: index 1–3, middle 4–6, pinky 7–9, ring 10–12, thumb 13–15.
        let kinds = [MCP, PIP, DIP, MCP, PIP, DIP, MCP, PIP, DIP, MCP, PIP, DIP, THUMB_CMC, THUMB_MCP, THUMB_IP];
        let mut l = Self { lower: [0.0; NUM_POSE], upper: [0.0; NUM_POSE] };
        for (j, kind) in kinds.iter().enumerate() {
            for c in 0..3 {
                l.lower[3 * j + c] = kind[c][0];
                l.upper[3 * j + c] = kind[c][1];
            }
        }
        l
    }

    /// Bounds on the `pose` entries of `HandParams` for `model`: the full-pose limits minus
    /// `hands_mean` unless the model uses flat_hand_mean.
    pub fn pose_bounds(&self, model: &HandModel) -> ([f64; NUM_POSE], [f64; NUM_POSE]) {
        let mut lo = self.lower;
        let mut hi = self.upper;
        if !model.flat_hand_mean {
            for i in 0..NUM_POSE {
                lo[i] -= model.hands_mean[i];
                hi[i] -= model.hands_mean[i];
            }
        }
        (lo, hi)
    }

    /// Whether a full pose lies within the limits.
    pub fn contains(&self, full_pose: &[f64; NUM_POSE]) -> bool {
        (0..NUM_POSE).all(|i| full_pose[i] >= self.lower[i] && full_pose[i] <= self.upper[i])
    }

    /// Clamps a full pose into the limits.
    pub fn clamp(&self, full_pose: &mut [f64; NUM_POSE]) {
        for i in 0..NUM_POSE {
            full_pose[i] = full_pose[i].clamp(self.lower[i], self.upper[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_are_ordered_and_contain_the_flat_hand() {
        let l = JointLimits::anatomical();
        assert!((0..NUM_POSE).all(|i| l.lower[i] < l.upper[i]));
        assert!(l.contains(&[0.0; NUM_POSE]));
        let mut p = [3.0; NUM_POSE];
        l.clamp(&mut p);
        assert_eq!(p, l.upper);
        // Index MCP flexion (joint 1, z) allows 100° but not 120°.
        assert!((l.upper[2] - 100.0 * DEG).abs() < 1e-12);
    }
}
