//! Hand motion for the simulator: the paper's 15 fixed gestures, random poses inside the joint
//! limits, global motion, a fast mode, and a shape sampled from the model's components.
//!
//! The hand is placed palm towards the camera, fingers up, the wrist `distance_m` in front of it.
//! Finger articulation is written as curls c ∈ [0, 1] about each finger's flexion axis (MCP 80°,
//! PIP 95°, DIP 65° at c = 1; thumb 45°/45°/60° about its oblique axis) plus a spread (abduction
//! about the palm normal); the pose vector is the resulting full pose minus `hands_mean`.

use hand_model::rotation;
use hand_model::{builtin, HandModel, HandParams, JointLimits, NUM_POSE};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// The gestures (EvHandPose's fixed-gesture set) and random motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Gesture {
    /// Close and open the whole hand.
    Grab,
    /// Tap with the index finger.
    Tap,
    /// Spread the fingers from a loose fist.
    Expand,
    /// Thumb and index together and apart.
    Pinch,
    /// Rotate the hand about the camera's x axis.
    RotateX,
    /// About the camera's y axis.
    RotateY,
    /// About the camera's optical axis.
    RotateZ,
    /// Move left and back.
    SwipeLeft,
    /// Move right and back.
    SwipeRight,
    /// Move up and back.
    SwipeUp,
    /// Move down and back.
    SwipeDown,
    /// Fast small side-to-side shaking.
    Shake,
    /// Waving (rotation about the optical axis), fingers open.
    Wave,
    /// Fingers closing one after another.
    Count,
    /// Pointing with the index, the others curled.
    Point,
    /// Random poses inside the joint limits, smoothly interpolated, with global motion.
    Random,
}

impl Gesture {
    /// The 15 fixed gestures.
    pub const FIXED: [Gesture; 15] = [
        Gesture::Grab,
        Gesture::Tap,
        Gesture::Expand,
        Gesture::Pinch,
        Gesture::RotateX,
        Gesture::RotateY,
        Gesture::RotateZ,
        Gesture::SwipeLeft,
        Gesture::SwipeRight,
        Gesture::SwipeUp,
        Gesture::SwipeDown,
        Gesture::Shake,
        Gesture::Wave,
        Gesture::Count,
        Gesture::Point,
    ];
}

/// A motion: a gesture at a speed, placed at a distance, with a sampled shape.
#[derive(Debug, Clone)]
pub struct Motion {
    /// What the hand does.
    pub gesture: Gesture,
    /// Gesture cycles per second (1 normal; the fast mode uses 3).
    pub speed: f64,
    /// Wrist distance from the camera (m).
    pub distance_m: f64,
    /// Shape.
    pub betas: [f64; 10],
    /// Random-gesture keyframes: full poses every `KEY_S` seconds, with offsets of rotation
    /// (rotvec) and translation (m).
    keys: Vec<([f64; NUM_POSE], [f64; 3], [f64; 3])>,
    /// hands_mean of the model (pose = full − mean).
    hands_mean: [f64; NUM_POSE],
    flat_hand_mean: bool,
    axes: [[f64; 3]; 5],
    /// The rest wrist J_0(β) (global rotation turns the hand about it).
    wrist: [f64; 3],
    /// Time the motion is advanced by (s): [`Motion::params_at`]`(t)` is the pose at t + this.
    offset_s: f64,
    /// A fixed extra rotation of the hand about its wrist (rotation vector, camera frame).
    turn: [f64; 3],
}

/// Random keyframe spacing (s).
const KEY_S: f64 = 0.4;

/// Where random keyframe poses may go in each joint's anatomical range [lo, hi], as fractions
/// (0: lo, 1: hi): the whole range and 10 % beyond both ends. The solvers keep the anatomical
/// box, and ground truth drawn only from inside it would hand the bounded fits part of the
/// answer; real hands do not respect a model's limits exactly either.
pub const RANDOM_POSE_RANGE: (f64, f64) = (-0.1, 1.1);

/// The random keyframes walk: the first pose uniform in the middle 60 % of each range, each
/// next one a step uniform in ±0.4 of the range from the last (reflected at
/// [`RANDOM_POSE_RANGE`]'s ends). Its mean |step|, 0.2 of the range, is that of independent
/// draws from the middle 60 %, so the speed of a "normal" random motion does not depend on how
/// far the range reaches.
pub const RANDOM_POSE_STEP: f64 = 0.4;

impl Motion {
    /// A motion for `model` of `duration_s`; the seed draws the shape (β ~ N(0, 0.8²)) and the
    /// random keyframes.
    pub fn new(model: &HandModel, gesture: Gesture, speed: f64, distance_m: f64, duration_s: f64, seed: u64) -> Self {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let betas = std::array::from_fn(|_| 0.8 * Distribution::<f64>::sample(&StandardNormal, &mut rng));
        let f = builtin::finger_flexion_axes();
        let axes = [f[0], f[1], f[2], f[3], [0.77, 0.0, 0.64]];
        let limits = JointLimits::anatomical();
        let n_keys = (duration_s * speed / KEY_S).ceil() as usize + 2;
        let mut pose: [f64; NUM_POSE] =
            std::array::from_fn(|i| limits.lower[i] + (limits.upper[i] - limits.lower[i]) * (0.2 + 0.6 * rng.random::<f64>()));
        let keys = (0..n_keys)
            .map(|k| {
                if k > 0 {
                    // A reflected random walk in each range (see RANDOM_POSE_RANGE).
                    for (i, x) in pose.iter_mut().enumerate() {
                        let (lo, width) = (limits.lower[i], limits.upper[i] - limits.lower[i]);
                        let (a, b) = (lo + RANDOM_POSE_RANGE.0 * width, lo + RANDOM_POSE_RANGE.1 * width);
                        let mut y = *x + RANDOM_POSE_STEP * width * (2.0 * rng.random::<f64>() - 1.0);
                        if y < a {
                            y = 2.0 * a - y;
                        }
                        if y > b {
                            y = 2.0 * b - y;
                        }
                        *x = y.clamp(a, b);
                    }
                }
                let rot = std::array::from_fn(|_| 0.35 * rng.random::<f64>() - 0.175);
                let tr = [0.06 * rng.random::<f64>() - 0.03, 0.06 * rng.random::<f64>() - 0.03, 0.08 * rng.random::<f64>() - 0.04];
                (pose, rot, tr)
            })
            .collect();
        let wrist = model.joints_for_shape(&betas)[0];
        Self {
            gesture,
            speed,
            distance_m,
            betas,
            keys,
            hands_mean: model.hands_mean,
            flat_hand_mean: model.flat_hand_mean,
            axes,
            wrist,
            offset_s: 0.0,
            turn: [0.0; 3],
        }
    }

    /// Full pose from finger curls (index, middle, pinky, ring, thumb) and a spread.
    fn curled(&self, curl: [f64; 5], spread: f64) -> [f64; NUM_POSE] {
        const DEG: f64 = std::f64::consts::PI / 180.0;
        let mut pose = [0.0; NUM_POSE];
        let chains = [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12], [13, 14, 15]];
        let finger_max = [80.0 * DEG, 95.0 * DEG, 65.0 * DEG];
        let thumb_max = [45.0 * DEG, 45.0 * DEG, 60.0 * DEG];
        // Spread: index +, middle 0, ring −, pinky −− about the palm normal (y).
        let spread_of = [1.0, 0.0, -1.6, -0.8, 0.6];
        for (f, chain) in chains.iter().enumerate() {
            for (k, &j) in chain.iter().enumerate() {
                let a = if f == 4 { thumb_max[k] } else { finger_max[k] };
                for c in 0..3 {
                    pose[3 * (j - 1) + c] = curl[f] * a * self.axes[f][c];
                }
                if k == 0 {
                    pose[3 * (j - 1) + 1] += spread * 15.0 * DEG * spread_of[f];
                }
            }
        }
        pose
    }

    /// The same motion advanced by `offset_s` seconds: its pose at t is this one's at
    /// t + `offset_s`, so that a simulation from t = 0 starts mid-gesture. The random gesture's
    /// keyframes cover the `duration_s` given to [`Motion::new`] (make it t + `offset_s`); it
    /// holds its last keyframe beyond.
    pub fn advanced(self, offset_s: f64) -> Self {
        Self { offset_s: self.offset_s + offset_s, ..self }
    }

    /// The same motion with the hand turned about its wrist by the rotation vector `turn`
    /// (camera frame) throughout, on top of the gesture's own rotation (replacing an earlier
    /// turn).
    pub fn turned(self, turn: [f64; 3]) -> Self {
        Self { turn, ..self }
    }

    /// Parameters at time `t_s` (camera frame).
    pub fn params_at(&self, t_s: f64) -> HandParams {
        use std::f64::consts::PI;
        let t_s = t_s + self.offset_s;
        let ph = 2.0 * PI * self.speed * t_s;
        let wave = |phase: f64| 0.5 - 0.5 * phase.cos(); // 0 → 1 → 0 per cycle
        let mut rot_offset = Vector3::zeros();
        let mut tr_offset = Vector3::zeros();
        let full = match self.gesture {
            Gesture::Grab => self.curled([wave(ph); 5], 0.0),
            Gesture::Tap => self.curled([0.6 * wave(ph), 0.1, 0.1, 0.1, 0.1], 0.0),
            Gesture::Expand => self.curled([0.5 * (1.0 - wave(ph)); 5], wave(ph)),
            Gesture::Pinch => self.curled([0.55 * wave(ph), 0.1, 0.1, 0.1, 0.8 * wave(ph)], 0.0),
            Gesture::RotateX | Gesture::RotateY | Gesture::RotateZ => {
                let axis = match self.gesture {
                    Gesture::RotateX => Vector3::x(),
                    Gesture::RotateY => Vector3::y(),
                    _ => Vector3::z(),
                };
                rot_offset = axis * (0.7 * ph.sin());
                self.curled([0.15; 5], 0.3)
            }
            Gesture::SwipeLeft | Gesture::SwipeRight | Gesture::SwipeUp | Gesture::SwipeDown => {
                let d = match self.gesture {
                    Gesture::SwipeLeft => Vector3::new(-1.0, 0.0, 0.0),
                    Gesture::SwipeRight => Vector3::x(),
                    Gesture::SwipeUp => Vector3::new(0.0, -1.0, 0.0),
                    _ => Vector3::y(),
                };
                tr_offset = d * (0.12 * wave(ph));
                self.curled([0.2; 5], 0.2)
            }
            Gesture::Shake => {
                tr_offset = Vector3::x() * (0.025 * (3.0 * ph).sin());
                self.curled([0.3; 5], 0.0)
            }
            Gesture::Wave => {
                rot_offset = Vector3::z() * (0.5 * (2.0 * ph).sin());
                self.curled([0.05; 5], 0.8)
            }
            Gesture::Count => {
                let c = |k: f64| wave((ph - k * 0.6).max(0.0) / 1.0);
                self.curled([c(0.0), c(1.0), c(3.0), c(2.0), c(4.0)], 0.3)
            }
            Gesture::Point => self.curled([0.1 * wave(ph), 0.9, 0.9, 0.9, 0.6], 0.0),
            Gesture::Random => {
                let u = (t_s * self.speed / KEY_S).max(0.0);
                let i = (u.floor() as usize).min(self.keys.len() - 2);
                let s = (u - i as f64).clamp(0.0, 1.0);
                let s = s * s * (3.0 - 2.0 * s); // smoothstep: zero velocity at keys
                let (a, b) = (&self.keys[i], &self.keys[i + 1]);
                rot_offset = Vector3::from(std::array::from_fn(|c| a.1[c] + s * (b.1[c] - a.1[c])));
                tr_offset = Vector3::from(std::array::from_fn(|c| a.2[c] + s * (b.2[c] - a.2[c])));
                std::array::from_fn(|k| a.0[k] + s * (b.0[k] - a.0[k]))
            }
        };
        // Palm to the camera, fingers up: R = Rz(90°)·Rx(90°), then the gesture's rotation
        // (camera frame, about the wrist).
        let base = rotation::exp(&(Vector3::z() * (PI / 2.0))) * rotation::exp(&(Vector3::x() * (PI / 2.0)));
        let mut r: Matrix3<f64> = rotation::exp(&rot_offset) * base;
        if self.turn != [0.0; 3] {
            r = rotation::exp(&Vector3::from(self.turn)) * r;
        }
        let mut p = HandParams::zeros();
        p.global_orient = rotation::log(&r).into();
        for i in 0..NUM_POSE {
            p.pose[i] = full[i] - if self.flat_hand_mean { 0.0 } else { self.hands_mean[i] };
        }
        p.betas = self.betas;
        // The wrist (which the global rotation leaves in place) at (0, 0.07, d) + offset: the
        // hand then extends upwards around the optical axis.
        let target = [tr_offset.x, 0.07 + tr_offset.y, self.distance_m + tr_offset.z];
        p.trans = std::array::from_fn(|c| target[c] - self.wrist[c]);
        p
    }
}
