//! Anatomical joint limits as box bounds on each axis-angle component of the full 45-D pose
//! (MANO joints 1..15), for the solvers.
//!
//! In MANO's rest frame the fingers point along −x, the palm faces −y and the thumb lies
//! towards +z (REFERENCE.md §1). Each finger's limits are set in its own anatomical axes —
//! flexion about a = d × (−y) (d the rest direction of its proximal bone in the palm plane,
//! [`crate::builtin::finger_flexion_axes`]), twist about d, abduction about y — and boxed in
//! MANO's components: r = θ_f a + θ_t d + θ_ab y gives x ∈ θ_f a_x ⊕ θ_t d_x, z ∈ θ_f a_z ⊕ θ_t d_z,
//! y ∈ θ_ab (⊕ the Minkowski sum of intervals). For the middle finger (d ≈ −x) that is
//! x = twist, y = abduction, z = flexion. The ranges are rounded, deliberately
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

/// [lower, upper] (rad) of (twist, abduction, flexion) per finger-joint kind.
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
        let finger = [MCP, PIP, DIP];
        let axes = crate::builtin::finger_flexion_axes();
        let mut l = Self { lower: [0.0; NUM_POSE], upper: [0.0; NUM_POSE] };
        let scaled = |r: [f64; 2], w: f64| if w >= 0.0 { [r[0] * w, r[1] * w] } else { [r[1] * w, r[0] * w] };
        for c in 0..4 {
            let a = axes[c];
            let d = bone_direction(c);
            for (k, kind) in finger.iter().enumerate() {
                let j = 3 * c + k; // pose slot of MANO joint 1 + 3c + k
                let (twist, abd, flex) = (kind[0], kind[1], kind[2]);
                for (comp, (wa, wd)) in [(0, (a[0], d[0])), (2, (a[2], d[2]))] {
                    let (f, t) = (scaled(flex, wa), scaled(twist, wd));
                    l.lower[3 * j + comp] = f[0] + t[0];
                    l.upper[3 * j + comp] = f[1] + t[1];
                }
                l.lower[3 * j + 1] = abd[0];
                l.upper[3 * j + 1] = abd[1];
            }
        }
        for (k, kind) in [THUMB_CMC, THUMB_MCP, THUMB_IP].iter().enumerate() {
            for comp in 0..3 {
                l.lower[3 * (12 + k) + comp] = kind[comp][0];
                l.upper[3 * (12 + k) + comp] = kind[comp][1];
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

/// Unit rest direction of finger chain c's proximal bone, projected into the palm plane (xz).
fn bone_direction(c: usize) -> [f64; 3] {
    let [a, b, _] = crate::builtin::geometry::CHAINS[c].map(|j| crate::builtin::MANO_REST_JOINTS[j]);
    let (dx, dz) = (b[0] - a[0], b[2] - a[2]);
    let n = (dx * dx + dz * dz).sqrt();
    [dx / n, 0.0, dz / n]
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
        // Middle MCP (joint 4, pose slot 3): its bone is ≈ −x, so z ≈ flexion, up to ≈ 100°.
        assert!((l.upper[3 * 3 + 2] - 100.0 * DEG).abs() < 3.0 * DEG, "{}", l.upper[11] / DEG);
        // The flexion segment of every finger lies inside its box.
        let axes = crate::builtin::finger_flexion_axes();
        for c in 0..4 {
            for t in [-0.3, 0.0, 0.8, 1.5] {
                let mut p = [0.0; NUM_POSE];
                for comp in 0..3 {
                    p[3 * (3 * c) + comp] = t * axes[c][comp];
                }
                assert!(l.contains(&p), "finger {c} at {t} rad");
            }
        }
    }
}
