//! What the keypoint network sees and learns: the voxel grid of the hand crop (as the FlowNet's,
//! [`super::data`]) and, at the window's end t₁, the hand's 21 keypoints in the crop and its
//! mask, on simulated windows whose scene is randomised so that the network does not learn one
//! simulator setting.
//!
//! **Randomised per window** ([`SceneRanges`]): the focal length and principal point, the
//! contrast thresholds and their mismatch, the refractory period, shot and leak noise, the skin
//! albedo and the ambient light (shading), a static or drifting background, the wrist distance,
//! the gesture's speed, the window length, where in the gesture's cycle it lies and how the hand
//! is turned; the crop's centre and side are jittered as a
//! tracked hand's previous box differs from the true one, and in a share of the windows
//! ([`SceneRanges::wide`]) the crop is widened up to 3×, so that the network measures the
//! hand's size instead of taking the crop's.
//!
//! **Keypoints** are MANO-native order (16 joints, then the 5 fingertips), in crop pixel
//! coordinates ([`Crop::to_crop`]) of their projection at φ₁, with their root-relative depths
//! z_j − z₀ in the camera frame (m). **Mask**: the crop pixels whose
//! nearest sensor pixel shows the hand at φ₁ (front faces).

use hand_model::{HandModel, KeypointOrder, NUM_KEYPOINTS};
use rand::{Rng, SeedableRng};

use super::data::{input_of, Crop, MIN_EVENTS};
use crate::camera::Camera;
use crate::flow::mesh::SIDES;
use crate::raster::{rasterize_into, Raster};
use crate::sim::{davis346, simulate, Background, Gesture, Motion, SimConfig};

/// One training example.
#[derive(Debug, Clone, PartialEq)]
pub struct KeySample {
    /// Voxel grid, `BINS × N × N`.
    pub input: Vec<f32>,
    /// The keypoints at t₁, crop px, `[21][2]` flattened (native order).
    pub keypoints: Vec<f32>,
    /// The hand's mask at t₁, `N × N` (1/0).
    pub mask: Vec<f32>,
    /// The keypoints' root-relative depths z_j − z₀ at t₁ (m, camera frame, native order), `[21]`.
    pub depth: Vec<f32>,
}

/// The ranges each window's scene is drawn from (uniform).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneRanges {
    /// Crop side N (px, divisible by 4).
    pub size: usize,
    /// Crop margin around the hand's box at t₁.
    pub margin: f64,
    /// Crop jitter: centre shift (fraction of the side) and side scale.
    pub jitter: f64,
    /// Share of windows whose crop is widened by a factor k, log-uniform in [1, `wide_max`], and
    /// moved so that the hand stays inside (the network learns the hand's size, not the crop's).
    pub wide: f64,
    /// The largest widening factor.
    pub wide_max: f64,
    /// Each window taken anywhere in its gesture's first two cycles (the motion advanced by a
    /// time uniform in [0, 2 / speed)), not only near its start (the simulations run ≤ 0.4 s):
    /// at the slowest speeds a gesture barely leaves its first pose in 0.4 s.
    pub whole_cycle: bool,
    /// The hand turned about its wrist by a rotation vector with each component uniform in
    /// ±this (rad), on top of its gesture: most gestures keep the palm facing the camera, a
    /// real hand does not.
    pub turn_rad: f64,
    /// Window lengths (ms).
    pub window_ms: [f64; 2],
    /// Wrist distances (m).
    pub distance_m: [f64; 2],
    /// Gesture speeds (cycles per second).
    pub speed: [f64; 2],
    /// Focal length (px, fx = fy).
    pub focal_px: [f64; 2],
    /// Principal point offset from the sensor centre (px, each axis ±).
    pub principal_px: f64,
    /// ON and OFF thresholds (log units, drawn separately).
    pub threshold: [f64; 2],
    /// Per-pixel threshold mismatch (std, log units).
    pub sigma_c: [f64; 2],
    /// Refractory period (µs).
    pub refractory_us: [f64; 2],
    /// Shot-noise rate (Hz per pixel).
    pub shot_noise_hz: [f64; 2],
    /// Leak rate (Hz per pixel).
    pub leak_hz: [f64; 2],
    /// Skin albedo.
    pub albedo: [f64; 2],
    /// Ambient light fraction.
    pub ambient: [f64; 2],
    /// Share of windows with a drifting background.
    pub moving_background: f64,
    /// The drifting background's largest speed (px/s, each axis ±).
    pub background_px_s: f64,
    /// Gestures drawn from (empty: the 15 fixed ones and random motion).
    pub gestures: Vec<Gesture>,
    /// Share of windows with random motion (random keyframes over each joint's whole range,
    /// `sim::motion`) instead of one of `gestures`: the fixed gestures are narrow families of
    /// poses, random motion covers the hand's range.
    pub random_share: f64,
}

impl Default for SceneRanges {
    fn default() -> Self {
        Self {
            size: 64,
            margin: 1.3,
            jitter: 0.15,
            wide: 0.5,
            wide_max: 3.0,
            whole_cycle: false,
            turn_rad: 0.0,
            window_ms: [10.0, 100.0],
            distance_m: [0.25, 0.8],
            speed: [0.3, 2.0],
            focal_px: [240.0, 420.0],
            principal_px: 12.0,
            threshold: [0.12, 0.35],
            sigma_c: [0.0, 0.06],
            refractory_us: [100.0, 1000.0],
            shot_noise_hz: [0.0, 2.0],
            leak_hz: [0.0, 0.1],
            albedo: [0.5, 0.95],
            ambient: [0.15, 0.6],
            moving_background: 0.3,
            background_px_s: 60.0,
            gestures: vec![],
            random_share: 0.0,
        }
    }
}

/// The held-out set's ranges at crop side `size`: the held-out gestures
/// ([`super::data::HELD_OUT`]) in the hand crop (none widened), the training ranges
/// otherwise.
pub fn held_out_ranges(size: usize) -> SceneRanges {
    SceneRanges { size, wide: 0.0, gestures: super::data::HELD_OUT.to_vec(), ..SceneRanges::default() }
}

/// How far [`held_out_turned_ranges`] turns the hand (rad per rotation-vector component).
pub const HELD_OUT_TURN_RAD: f64 = 0.8;

/// [`held_out_ranges`] with the hand turned ([`HELD_OUT_TURN_RAD`]) and the windows anywhere in
/// the gestures' cycles: poses beyond the gestures' own, which face the camera.
pub fn held_out_turned_ranges(size: usize) -> SceneRanges {
    SceneRanges { whole_cycle: true, turn_rad: HELD_OUT_TURN_RAD, ..held_out_ranges(size) }
}

/// [`held_out_ranges`] with every crop widened (up to `wide_max` times the hand crop's side).
pub fn held_out_wide_ranges(size: usize) -> SceneRanges {
    SceneRanges { wide: 1.0, ..held_out_ranges(size) }
}

/// The 21 keypoints of `out` projected into `crop` (crop px, native order).
pub fn keypoints_in_crop(cam: &Camera, out: &hand_model::HandOutput, crop: &Crop) -> [[f64; 2]; NUM_KEYPOINTS] {
    out.keypoints(KeypointOrder::Native).map(|k| {
        let q = cam.pinhole_project(&k);
        crop.to_crop(q[0], q[1])
    })
}

/// The hand's mask in `crop` from its front-face `raster` (nearest sensor pixel).
pub fn mask_in_crop(raster: &Raster, crop: &Crop, cam: &Camera) -> Vec<f32> {
    let n = crop.size;
    let mut mask = vec![0.0f32; n * n];
    for v in 0..n {
        for u in 0..n {
            let [x, y] = crop.to_sensor(u as f64, v as f64);
            let (x, y) = (x.round(), y.round());
            if x >= 0.0 && y >= 0.0 && x < cam.width as f64 && y < cam.height as f64 && raster.at(x as usize, y as usize).is_some() {
                mask[v * n + u] = 1.0;
            }
        }
    }
    mask
}

/// A window's gesture: random motion with probability `random_share`, else one of `gestures`
/// (empty: the 15 fixed ones and random motion) uniformly.
fn gesture_of(ranges: &SceneRanges, rng: &mut impl Rng) -> Gesture {
    if ranges.random_share > 0.0 && rng.random::<f64>() < ranges.random_share {
        return Gesture::Random;
    }
    let all: Vec<Gesture>;
    let from = if ranges.gestures.is_empty() {
        all = Gesture::FIXED.iter().copied().chain([Gesture::Random]).collect();
        &all
    } else {
        &ranges.gestures
    };
    from[rng.random_range(0..from.len())]
}

/// Example `index` of the set drawn with `seed`: a fresh simulation of a randomised scene
/// (module doc), deterministic in (seed, index). Windows with fewer than [`MIN_EVENTS`] events,
/// or fewer than 16 mask pixels in the crop, are redrawn (sub-seeds), at most 16 times.
pub fn key_sample(model: &HandModel, ranges: &SceneRanges, seed: u64, index: u64) -> Option<KeySample> {
    for attempt in 0..16u64 {
        let s = seed.wrapping_mul(0xD6E8_FEB8_6659_FD93)
            ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9)
            ^ attempt.wrapping_mul(0x94D0_49BB_1331_11EB);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(s);
        let pick = |rng: &mut rand_pcg::Pcg64Mcg, r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
        let gesture = gesture_of(ranges, &mut rng);
        let f = pick(&mut rng, ranges.focal_px);
        let base = davis346();
        let camera = Camera {
            fx: f,
            fy: f,
            cx: base.cx + ranges.principal_px * (2.0 * rng.random::<f64>() - 1.0),
            cy: base.cy + ranges.principal_px * (2.0 * rng.random::<f64>() - 1.0),
            ..base
        };
        let background = if rng.random::<f64>() < ranges.moving_background {
            let v = ranges.background_px_s;
            Background::Moving { vx: v * (2.0 * rng.random::<f64>() - 1.0), vy: v * (2.0 * rng.random::<f64>() - 1.0) }
        } else {
            Background::Static
        };
        let sim_cfg = SimConfig {
            camera,
            c_on: pick(&mut rng, ranges.threshold),
            c_off: pick(&mut rng, ranges.threshold),
            sigma_c: pick(&mut rng, ranges.sigma_c),
            refractory_us: pick(&mut rng, ranges.refractory_us).round() as i64,
            shot_noise_hz: pick(&mut rng, ranges.shot_noise_hz),
            leak_hz: pick(&mut rng, ranges.leak_hz),
            background,
            albedo: pick(&mut rng, ranges.albedo),
            ambient: pick(&mut rng, ranges.ambient),
            ..SimConfig::default()
        };
        let (speed, dist, len_ms) = (pick(&mut rng, ranges.speed), pick(&mut rng, ranges.distance_m), pick(&mut rng, ranges.window_ms));
        let t0_s = 0.05 + 0.25 * rng.random::<f64>();
        let t1_s = t0_s + len_ms * 1e-3;
        let offset = if ranges.whole_cycle { 2.0 / speed * rng.random::<f64>() } else { 0.0 };
        let mut motion = Motion::new(model, gesture, speed, dist, t1_s + 0.05 + offset, rng.random()).advanced(offset);
        if ranges.turn_rad > 0.0 {
            motion = motion.turned(std::array::from_fn(|_| ranges.turn_rad * (2.0 * rng.random::<f64>() - 1.0)));
        }
        let sim = simulate(model, &motion, &sim_cfg, t1_s + 1e-3, rng.random());
        let (t0, t1) = ((t0_s * 1e6).round() as i64, (t1_s * 1e6).round() as i64);
        let w = sim.events.window(t0, t1);
        if w.len() < MIN_EVENTS {
            continue;
        }
        let p1 = motion.params_at(t1_s);
        let out1 = model.forward(&p1);
        let Some(exact) = Crop::around_hand(model, &camera, &p1, ranges.size, ranges.margin) else { continue };
        let Some(mut crop) = exact.jittered(&camera, ranges.jitter, &mut rng) else { continue };
        if ranges.wide > 0.0 && rng.random::<f64>() < ranges.wide {
            let k = ranges.wide_max.max(1.0).powf(rng.random::<f64>());
            let at = [2.0 * rng.random::<f64>() - 1.0, 2.0 * rng.random::<f64>() - 1.0];
            let Some(c) = crop.widened(&camera, k, at) else { continue };
            crop = c;
        }
        let mut raster = Raster::default();
        rasterize_into(&camera, &out1.vertices, &model.faces, SIDES, &mut raster);
        let mask = mask_in_crop(&raster, &crop, &camera);
        if mask.iter().sum::<f32>() < 16.0 {
            continue;
        }
        let keypoints = keypoints_in_crop(&camera, &out1, &crop).iter().flat_map(|k| [k[0] as f32, k[1] as f32]).collect();
        let kp = out1.keypoints(KeypointOrder::Native);
        let depth = kp.iter().map(|k| (k[2] - kp[0][2]) as f32).collect();
        return Some(KeySample { input: input_of(&w, t0, t1, &crop), keypoints, mask, depth });
    }
    None
}

/// Examples `range` of the set drawn with `seed`, in parallel (the same set on any thread
/// count); indices that found no usable window are left out.
pub fn generate_keys(model: &HandModel, ranges: &SceneRanges, seed: u64, range: std::ops::Range<u64>) -> Vec<KeySample> {
    use rayon::prelude::*;
    let v: Vec<Option<KeySample>> = range.into_par_iter().map(|i| key_sample(model, ranges, seed, i)).collect();
    v.into_iter().flatten().collect()
}

/// Side of the cells [`crop_around_events`] counts events in (px).
const CELL_PX: usize = 8;

/// The crop around a window's events when no pose is known (the automatic start): the events
/// are counted in 8 × 8-pixel cells, and those in cells holding at least a tenth of the fullest
/// cell's count (and at least 3) are the hand's — isolated noise events are not. The crop is the
/// square of side `margin` times the larger side of the box holding the central 96 % of them
/// (2nd to 98th percentile on each axis), centred on that box.
pub fn crop_around_events(w: &crate::events::Window<'_>, cam: &Camera, size: usize, margin: f64) -> Option<Crop> {
    let (cw, ch) = ((cam.width as usize).div_ceil(CELL_PX), (cam.height as usize).div_ceil(CELL_PX));
    let cell = |i: usize| (w.y[i] as usize / CELL_PX).min(ch - 1) * cw + (w.x[i] as usize / CELL_PX).min(cw - 1);
    let mut count = vec![0u32; cw * ch];
    (0..w.len()).for_each(|i| count[cell(i)] += 1);
    let floor = (count.iter().copied().max()? / 10).max(3);
    let kept: Vec<usize> = (0..w.len()).filter(|&i| count[cell(i)] >= floor).collect();
    if kept.is_empty() {
        return None;
    }
    let pct = |mut v: Vec<u16>| {
        v.sort_unstable();
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64;
        (at(0.02), at(0.98))
    };
    let (x0, x1) = pct(kept.iter().map(|&i| w.x[i]).collect());
    let (y0, y1) = pct(kept.iter().map(|&i| w.y[i]).collect());
    Crop::square(cam, [0.5 * (x0 + x1), 0.5 * (y0 + y1)], margin * (x1 - x0).max(y1 - y0).max(8.0), size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_samples_are_deterministic_and_hold_the_hand() {
        let model = hand_model::builtin::load().unwrap();
        let ranges = SceneRanges { size: 32, ..SceneRanges::default() };
        let a = key_sample(&model, &ranges, 3, 1).unwrap();
        assert_eq!(a, key_sample(&model, &ranges, 3, 1).unwrap());
        assert_eq!((a.input.len(), a.keypoints.len(), a.mask.len()), (super::super::data::BINS * 32 * 32, 42, 32 * 32));
        // Root-relative depths: the wrist's is 0, the others within a hand's length.
        assert_eq!((a.depth.len(), a.depth[0]), (21, 0.0));
        assert!(a.depth.iter().all(|d| d.abs() < 0.25) && a.depth.iter().any(|d| d.abs() > 0.005), "{:?}", a.depth);
        // The jittered crop keeps the wrist (joint 0) within a jitter's reach of the crop.
        let (u, v) = (a.keypoints[0], a.keypoints[1]);
        assert!((-16.0..48.0).contains(&u) && (-16.0..48.0).contains(&v), "{u} {v}");
        // The mask covers the hand at t₁: most keypoints fall on or next to it.
        let on = (0..21)
            .filter(|&j| {
                let (u, v) = (a.keypoints[2 * j].round() as i64, a.keypoints[2 * j + 1].round() as i64);
                (-1..=1).any(|du| {
                    (-1..=1).any(|dv| {
                        let (x, y) = (u + du, v + dv);
                        (0..32).contains(&x) && (0..32).contains(&y) && a.mask[(y * 32 + x) as usize] > 0.0
                    })
                })
            })
            .count();
        assert!(on >= 15, "{on} of 21 keypoints on the mask");
    }

    /// Widened crops (every one, up to 3×) are wider than the hand crop on average and still
    /// hold the hand: every keypoint inside the crop, the mask smaller in it.
    #[test]
    fn widened_samples_hold_a_smaller_hand() {
        let model = hand_model::builtin::load().unwrap();
        let tight = SceneRanges { size: 32, wide: 0.0, ..SceneRanges::default() };
        let wide = SceneRanges { wide: 1.0, ..tight.clone() };
        let (mut area_tight, mut area_wide) = (0.0, 0.0);
        for i in 0..6 {
            let (a, b) = (key_sample(&model, &tight, 5, i).unwrap(), key_sample(&model, &wide, 5, i).unwrap());
            area_tight += a.mask.iter().sum::<f32>();
            area_wide += b.mask.iter().sum::<f32>();
            assert!(b.keypoints.iter().all(|k| (-2.0..34.0).contains(k)), "keypoints out of the widened crop: {:?}", b.keypoints);
        }
        assert!(area_wide < 0.7 * area_tight, "mask area {area_wide} in widened crops against {area_tight}");
    }

    /// `random_share` of the windows are random motion, the others the listed gestures.
    #[test]
    fn a_share_of_windows_is_random_motion() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let ranges = |share| SceneRanges { gestures: vec![Gesture::Grab, Gesture::Tap], random_share: share, ..SceneRanges::default() };
        let count = |r: &SceneRanges, rng: &mut rand_pcg::Pcg64Mcg| (0..4000).filter(|_| gesture_of(r, rng) == Gesture::Random).count();
        assert_eq!(count(&ranges(0.0), &mut rng), 0);
        assert_eq!(count(&ranges(1.0), &mut rng), 4000);
        let n = count(&ranges(0.3), &mut rng);
        assert!((1100..1300).contains(&n), "{n} of 4000 random at a share of 0.3");
        assert!((0..100).all(|_| [Gesture::Grab, Gesture::Tap, Gesture::Random].contains(&gesture_of(&ranges(0.3), &mut rng))));
    }

    /// A slow grab (0.3 cycles/s) barely closes in the first 0.4 s: the fingertips stay at the
    /// open hand's depths. Drawn over its whole cycle, some windows show the fist (tips at least
    /// 3 cm further from the wrist's depth).
    #[test]
    fn windows_drawn_over_the_whole_cycle_reach_the_closed_hand() {
        let model = hand_model::builtin::load().unwrap();
        let start = SceneRanges {
            size: 32,
            wide: 0.0,
            whole_cycle: false,
            speed: [0.3, 0.3],
            window_ms: [20.0, 30.0],
            gestures: vec![Gesture::Grab],
            ..SceneRanges::default()
        };
        let whole = SceneRanges { whole_cycle: true, ..start.clone() };
        let deepest = |r: &SceneRanges| {
            (0..8).filter_map(|i| key_sample(&model, r, 7, i)).flat_map(|s| s.depth[16..].to_vec()).fold(0.0f32, |m, d| m.max(d.abs()))
        };
        let (a, b) = (deepest(&start), deepest(&whole));
        assert!(b > a + 0.03, "fingertips' largest root-relative depth: {a} m near the start, {b} m over the cycle");
    }

    /// With noise events spread over the sensor (2 Hz per pixel), the crop around the events
    /// still fits the hand's box (within 40 % of its side), where the percentiles of all the
    /// events would not.
    #[test]
    fn the_crop_around_events_ignores_scattered_noise() {
        let model = hand_model::builtin::load().unwrap();
        let cfg = SimConfig { shot_noise_hz: 2.0, ..SimConfig::default() };
        let motion = Motion::new(&model, Gesture::Grab, 1.0, 0.45, 0.5, 3);
        let sim = simulate(&model, &motion, &cfg, 0.3, 3);
        let (t0, t1) = (200_000, 266_667);
        let w = sim.events.window(t0, t1);
        let truth = Crop::around_hand(&model, &cfg.camera, &motion.params_at(0.266667), 64, 1.3).unwrap();
        let crop = crop_around_events(&w, &cfg.camera, 64, 1.3).unwrap();
        let (a, b) = (crop.area.width as f64, truth.area.width as f64);
        assert!((a / b - 1.0).abs() < 0.4, "crop side {a} against the hand's {b}");
        let centre = |c: &Crop| c.to_sensor(31.5, 31.5);
        let (p, q) = (centre(&crop), centre(&truth));
        assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 0.3 * b, "centres {p:?} and {q:?}");
        // All events' percentiles: a box of most of the sensor.
        let xs: Vec<u16> = w.x.to_vec();
        let spread = *xs.iter().max().unwrap() as f64 - *xs.iter().min().unwrap() as f64;
        assert!(spread > 2.0 * b, "noise spans {spread} px");
    }
}
