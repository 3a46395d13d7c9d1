//! What the FlowNet sees and learns: the hand crop, its voxel-grid input and the mesh-flow
//! target, and the simulated training sets.
//!
//! **Crop.** A square box of side s = margin · max(width, height) of the projected hand's
//! bounding box at φ₀ (the window's start: at tracking time the previous frame), centred on it
//! and resized to N×N (REFERENCE.md §3's crop convention, [`crate::repr`]): crop pixel (u, v)
//! has its centre at sensor (x0 + (u + ½)·s/N − ½, y0 + (v + ½)·s/N − ½).
//!
//! **Input.** The B-bin voxel grid of the window's events in the crop, divided by the RMS of
//! its non-zero cells (the event count varies with speed, distance and window length).
//!
//! **Target.** The mesh flow at ground truth (φ₀ → φ₁, [`crate::flow::mesh`]) at the nearest
//! sensor pixel of each crop pixel centre, in crop px per window (sensor px · N/s), with the
//! hand mask (mesh coverage).

use hand_model::{HandModel, HandParams};
use rand::{Rng, SeedableRng};

use crate::camera::Camera;
use crate::events::{CropBox, Window};
use crate::flow::mesh::{MeshFlow, MeshFlowConfig};
use crate::flow::FlowField;
use crate::repr::{voxel_grid, Region};
use crate::sim::{simulate, Gesture, Motion, SimConfig};

/// Temporal bins of the voxel grid (the paper's FlowNet input).
pub const BINS: usize = 5;

/// A square crop of the sensor resized to `size`×`size`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crop {
    /// The sensor box (square, may extend past the right and bottom edges).
    pub area: CropBox,
    /// Output side N (px).
    pub size: usize,
}

impl Crop {
    /// The crop around the hand projected at `p`, side `margin` times the larger side of its
    /// bounding box, moved right/down where it would leave the sensor's top or left; `None`
    /// when no vertex projects in front of the camera or the box misses the sensor.
    pub fn around_hand(model: &HandModel, cam: &Camera, p: &HandParams, size: usize, margin: f64) -> Option<Self> {
        let v = model.forward(p).vertices;
        let (mut u0, mut v0, mut u1, mut v1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for x in v.iter().filter(|x| x[2] > 1e-3) {
            let q = cam.pinhole_project(x);
            u0 = u0.min(q[0]);
            u1 = u1.max(q[0]);
            v0 = v0.min(q[1]);
            v1 = v1.max(q[1]);
        }
        if !(u0 <= u1 && v0 <= v1) {
            return None;
        }
        Self::square(cam, [0.5 * (u0 + u1), 0.5 * (v0 + v1)], margin * (u1 - u0).max(v1 - v0), size)
    }

    /// The square of side `side` (≥ 8 px) centred at `centre` (sensor px).
    pub fn square(cam: &Camera, centre: [f64; 2], side: f64, size: usize) -> Option<Self> {
        let side = side.clamp(8.0, 4.0 * cam.width.max(cam.height) as f64).round();
        let x0 = (centre[0] - 0.5 * side).round().max(0.0);
        let y0 = (centre[1] - 0.5 * side).round().max(0.0);
        if !(x0 < cam.width as f64 && y0 < cam.height as f64) || size == 0 {
            return None;
        }
        let s = side as u16;
        Some(Self { area: CropBox { x0: x0 as u16, y0: y0 as u16, width: s, height: s }, size })
    }

    /// This crop with its side scaled by 1 + j·u₁ and its centre moved by j·side·(u₂, u₃), u
    /// uniform in [−1, 1] (the previous frame's box is not the true one when tracking).
    pub fn jittered(&self, cam: &Camera, jitter: f64, rng: &mut impl Rng) -> Option<Self> {
        let mut u = || 2.0 * rng.random::<f64>() - 1.0;
        let side = self.area.width as f64 * (1.0 + jitter * u());
        let c = self.to_sensor(0.5 * self.size as f64 - 0.5, 0.5 * self.size as f64 - 0.5);
        let shift = [jitter * side * u(), jitter * side * u()];
        Self::square(cam, [c[0] + shift[0], c[1] + shift[1]], side, self.size)
    }

    /// This crop with its side times k ≥ 1, its centre moved by `at`·(k − 1)·side/2 (`at` in
    /// [−1, 1]²), so that the crop still holds the original one.
    pub fn widened(&self, cam: &Camera, k: f64, at: [f64; 2]) -> Option<Self> {
        let side = self.area.width as f64;
        let c = self.to_sensor(0.5 * self.size as f64 - 0.5, 0.5 * self.size as f64 - 0.5);
        let reach = 0.5 * (k.max(1.0) - 1.0) * side;
        Self::square(cam, [c[0] + at[0] * reach, c[1] + at[1] * reach], k.max(1.0) * side, self.size)
    }

    /// Sensor px per crop px, s/N.
    pub fn scale(&self) -> f64 {
        self.area.width as f64 / self.size as f64
    }

    /// Sensor coordinates of crop pixel (u, v)'s centre.
    pub fn to_sensor(&self, u: f64, v: f64) -> [f64; 2] {
        let s = self.scale();
        [self.area.x0 as f64 + (u + 0.5) * s - 0.5, self.area.y0 as f64 + (v + 0.5) * s - 0.5]
    }

    /// Crop coordinates of sensor point (x, y).
    pub fn to_crop(&self, x: f64, y: f64) -> [f64; 2] {
        let s = self.scale();
        [(x - self.area.x0 as f64 + 0.5) / s - 0.5, (y - self.area.y0 as f64 + 0.5) / s - 0.5]
    }
}

/// The normalised B-bin voxel grid of the window in the crop, `[bin][row][col]`.
pub fn input_of(w: &Window<'_>, t0: i64, t1: i64, crop: &Crop) -> Vec<f32> {
    let mut f = voxel_grid(w, t0, t1, BINS, Region::Crop { area: crop.area, size: crop.size }).data;
    let (mut ss, mut n) = (0.0f64, 0usize);
    for &x in f.iter().filter(|x| **x != 0.0) {
        ss += (x as f64) * (x as f64);
        n += 1;
    }
    if n > 0 {
        let inv = (1.0 / (ss / n as f64).sqrt()) as f32;
        f.iter_mut().for_each(|x| *x *= inv);
    }
    f
}

/// The flow `field` (sensor px per window) read at the crop's pixel centres (nearest sensor
/// pixel), in crop px per window `[2][row][col]`, and the covered mask `[row][col]` (1/0).
pub fn target_of(field: &FlowField, crop: &Crop) -> (Vec<f32>, Vec<f32>) {
    let n = crop.size;
    let inv = 1.0 / crop.scale();
    let mut flow = vec![0.0f32; 2 * n * n];
    let mut mask = vec![0.0f32; n * n];
    for v in 0..n {
        for u in 0..n {
            let [x, y] = crop.to_sensor(u as f64, v as f64);
            let (x, y) = (x.round(), y.round());
            if x < 0.0 || y < 0.0 || x >= field.width as f64 || y >= field.height as f64 {
                continue;
            }
            let k = y as usize * field.width + x as usize;
            if field.covered[k] {
                let f = field.flow[k];
                flow[v * n + u] = (f[0] * inv) as f32;
                flow[n * n + v * n + u] = (f[1] * inv) as f32;
                mask[v * n + u] = 1.0;
            }
        }
    }
    (flow, mask)
}

/// One training example.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Voxel grid, `BINS × N × N`.
    pub input: Vec<f32>,
    /// Mesh flow at ground truth, crop px per window, `2 × N × N`.
    pub target: Vec<f32>,
    /// Hand mask, `N × N`.
    pub mask: Vec<f32>,
}

/// What a simulated set is drawn from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Crop side N (px, divisible by 4).
    pub size: usize,
    /// Window lengths (ms), drawn uniformly.
    pub window_ms: [f64; 2],
    /// Wrist distances (m).
    pub distance_m: [f64; 2],
    /// Gesture speeds (cycles per second).
    pub speed: [f64; 2],
    /// Shot-noise rates per pixel (Hz).
    pub shot_noise_hz: [f64; 2],
    /// Gestures drawn from (empty: the 15 fixed ones and random motion).
    pub gestures: Vec<Gesture>,
    /// Crop jitter: centre shift (fraction of the side) and side scale range, as the previous
    /// frame's hand box differs from the true one when tracking.
    pub jitter: f64,
    /// Crop margin around the hand's box.
    pub margin: f64,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            size: 64,
            window_ms: [10.0, 100.0],
            distance_m: [0.3, 0.6],
            speed: [0.5, 1.5],
            shot_noise_hz: [0.0, 1.0],
            gestures: vec![],
            jitter: 0.1,
            margin: 1.3,
        }
    }
}

/// Gestures kept out of training: the held-out set draws only these, with [`EVAL_SEED`].
pub const HELD_OUT: [Gesture; 3] = [Gesture::Wave, Gesture::Pinch, Gesture::RotateY];

/// Seed of the held-out set (no training set here uses it).
pub const EVAL_SEED: u64 = 9001;

/// The training gestures: the fixed ones but [`HELD_OUT`], and random motion.
pub fn training_gestures() -> Vec<Gesture> {
    Gesture::FIXED.iter().copied().filter(|g| !HELD_OUT.contains(g)).chain([Gesture::Random]).collect()
}

/// The held-out set's settings at crop side `size`: [`HELD_OUT`] gestures, the default ranges.
pub fn held_out_config(size: usize) -> DataConfig {
    DataConfig { size, gestures: HELD_OUT.to_vec(), ..DataConfig::default() }
}

/// Fewest events for a usable window.
pub const MIN_EVENTS: usize = 100;

/// Example `index` of the set drawn with `seed`: a fresh simulation per example (gesture,
/// shape, speed, distance, noise and window length drawn from `cfg`), deterministic in
/// (seed, index). Windows with fewer than [`MIN_EVENTS`] events or no hand in the crop are
/// redrawn (sub-seeds), at most 16 times.
pub fn sample(model: &HandModel, cfg: &DataConfig, seed: u64, index: u64) -> Option<Sample> {
    let gestures: Vec<Gesture> =
        if cfg.gestures.is_empty() { Gesture::FIXED.iter().copied().chain([Gesture::Random]).collect() } else { cfg.gestures.clone() };
    for attempt in 0..16u64 {
        let s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9)
            ^ attempt.wrapping_mul(0x94D0_49BB_1331_11EB);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(s);
        let pick = |rng: &mut rand_pcg::Pcg64Mcg, r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
        let gesture = gestures[rng.random_range(0..gestures.len())];
        let (speed, dist, len_ms, shot) =
            (pick(&mut rng, cfg.speed), pick(&mut rng, cfg.distance_m), pick(&mut rng, cfg.window_ms), pick(&mut rng, cfg.shot_noise_hz));
        let t0_s = 0.05 + 0.25 * rng.random::<f64>();
        let t1_s = t0_s + len_ms * 1e-3;
        let sim_cfg = SimConfig { shot_noise_hz: shot, ..SimConfig::default() };
        let motion = Motion::new(model, gesture, speed, dist, t1_s + 0.05, rng.random());
        let sim = simulate(model, &motion, &sim_cfg, t1_s + 1e-3, rng.random());
        let (t0, t1) = ((t0_s * 1e6).round() as i64, (t1_s * 1e6).round() as i64);
        let w = sim.events.window(t0, t1);
        if w.len() < MIN_EVENTS {
            continue;
        }
        let (p0, p1) = (motion.params_at(t0_s), motion.params_at(t1_s));
        let Some(exact) = Crop::around_hand(model, &sim.camera, &p0, cfg.size, cfg.margin) else { continue };
        let Some(crop) = exact.jittered(&sim.camera, cfg.jitter, &mut rng) else { continue };
        let field = MeshFlow::compute(model, &sim.camera, &p0, &p1, &MeshFlowConfig::default()).into_field();
        let (target, mask) = target_of(&field, &crop);
        if mask.iter().sum::<f32>() < 16.0 {
            continue;
        }
        return Some(Sample { input: input_of(&w, t0, t1, &crop), target, mask });
    }
    None
}

/// Examples `range` of the set drawn with `seed`, in parallel (the same set on any thread
/// count); indices that found no usable window are left out.
pub fn generate(model: &HandModel, cfg: &DataConfig, seed: u64, range: std::ops::Range<u64>) -> Vec<Sample> {
    use rayon::prelude::*;
    let v: Vec<Option<Sample>> = range.into_par_iter().map(|i| sample(model, cfg, seed, i)).collect();
    v.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::davis346;

    #[test]
    fn crop_maps_round_trip_and_cover_the_hand() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.45, 0.5, 3);
        let p = motion.params_at(0.1);
        let crop = Crop::around_hand(&model, &cam, &p, 64, 1.3).unwrap();
        let [x, y] = crop.to_sensor(10.0, 20.0);
        let [u, v] = crop.to_crop(x, y);
        assert!((u - 10.0).abs() < 1e-9 && (v - 20.0).abs() < 1e-9);
        // Every projected vertex lies inside the crop.
        for x in model.forward(&p).vertices {
            let q = cam.pinhole_project(&x);
            let [u, v] = crop.to_crop(q[0], q[1]);
            assert!((-0.5..63.5).contains(&u) && (-0.5..63.5).contains(&v), "{u} {v}");
        }
    }

    /// A widened crop is k times the side and, wherever it is moved to, holds the original.
    #[test]
    fn a_widened_crop_holds_the_original() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let p = Motion::new(&model, Gesture::Grab, 1.0, 0.6, 0.5, 3).params_at(0.1);
        let crop = Crop::around_hand(&model, &cam, &p, 64, 1.3).unwrap();
        for at in [[0.0, 0.0], [1.0, 1.0], [-1.0, 0.5], [0.3, -1.0]] {
            let w = crop.widened(&cam, 2.0, at).unwrap();
            assert!((w.area.width as f64 / crop.area.width as f64 - 2.0).abs() < 0.02, "{:?} from {:?}", w.area, crop.area);
            let (a, b) = (crop.area, w.area);
            assert!(
                b.x0 <= a.x0 && b.y0 <= a.y0 && b.x0 + b.width >= a.x0 + a.width && b.y0 + b.height >= a.y0 + a.height,
                "{b:?} misses {a:?}"
            );
        }
        assert_eq!(crop.widened(&cam, 0.5, [1.0, 1.0]), Some(crop), "k below 1 is 1");
    }

    #[test]
    fn samples_are_deterministic_and_carry_a_hand() {
        let model = hand_model::builtin::load().unwrap();
        let cfg = DataConfig { size: 32, ..DataConfig::default() };
        let a = sample(&model, &cfg, 5, 2).unwrap();
        let b = sample(&model, &cfg, 5, 2).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.input.len(), BINS * 32 * 32);
        assert!(a.mask.iter().sum::<f32>() >= 16.0);
        assert!(a.input.iter().any(|x| *x != 0.0));
        // Off the hand the target is zero.
        for (k, m) in a.mask.iter().enumerate() {
            if *m == 0.0 {
                assert_eq!((a.target[k], a.target[32 * 32 + k]), (0.0, 0.0));
            }
        }
    }
}
