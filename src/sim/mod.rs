//! Event simulation, ESIM/v2e-style (REFERENCE.md §12): render the hand, turn per-pixel log
//! intensity into events, add sensor noise; exact ground truth comes with it.
//!
//! - Rendering ([`render`]): the rasterised hand, Lambertian + ambient shading of a skin albedo
//!   (two-sided: the mesh is open at the wrist), over a procedural background texture, static
//!   or moving.
//! - Time stepping: adaptive — each step is sized so that no projected vertex moves more than
//!   `max_px_per_step` (default 0.5 px), between 20 µs and 5 ms.
//! - Pixel model: each pixel remembers the log intensity L_ref of its last event; between two
//!   renders L is interpolated linearly in time and an event is placed at each crossing of
//!   L_ref ± C (ON: +C_on, OFF: −C_off); thresholds have per-pixel mismatch N(C, σ_C²); events
//!   within the refractory period of the pixel's previous event are dropped (its L_ref still
//!   moves, as the circuit's reset does not wait for the readout).
//! - Noise: shot noise (Poisson, random polarity) and leak events (Poisson, ON), rates per pixel.
//!   Defaults: C 0.2, σ_C 0.03, refractory 0.5 ms (v2e's), shot noise 0.1 Hz and leak 0.01 Hz
//!   per pixel — between v2e's clean (0.001 / 0.01 Hz) and noisy (5 / 0.1 Hz) presets, about the
//!   background activity of a DAVIS346 under indoor light (≈ 10 k noise events/s over the
//!   sensor).
//! - Camera: DAVIS346, 346×260, f = 320 px (a 6 mm lens on 18.5 µm pixels ≈ 324 px), principal
//!   point at the centre; the hand 0.3–0.7 m away.
//!
//! Everything random takes the seed: the same seed gives the same events.

pub mod motion;
pub mod render;

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson};

use crate::camera::{Camera, Distortion};
use crate::events::EventStream;
use hand_model::{HandModel, HandParams};
pub use motion::{Gesture, Motion};
pub use render::{Background, Renderer};

/// Simulator settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimConfig {
    /// Camera (pinhole; the simulated events are undistorted).
    pub camera: Camera,
    /// ON threshold (log units).
    pub c_on: f64,
    /// OFF threshold (log units).
    pub c_off: f64,
    /// Per-pixel threshold mismatch (std, log units).
    pub sigma_c: f64,
    /// Refractory period (µs).
    pub refractory_us: i64,
    /// Shot-noise rate per pixel (Hz).
    pub shot_noise_hz: f64,
    /// Leak-event rate per pixel (Hz).
    pub leak_hz: f64,
    /// Largest image motion of any vertex per render step (px).
    pub max_px_per_step: f64,
    /// The scene behind the hand.
    pub background: Background,
    /// Skin albedo (0–1).
    pub albedo: f64,
    /// Ambient light fraction.
    pub ambient: f64,
    /// ε in L = ln(ε + I).
    pub log_eps: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            camera: davis346(),
            c_on: 0.2,
            c_off: 0.2,
            sigma_c: 0.03,
            refractory_us: 500,
            shot_noise_hz: 0.1,
            leak_hz: 0.01,
            max_px_per_step: 0.5,
            background: Background::Static,
            albedo: 0.75,
            ambient: 0.35,
            log_eps: 0.01,
        }
    }
}

impl SimConfig {
    /// The same settings without noise (shot, leak) and without threshold mismatch.
    pub fn noiseless(mut self) -> Self {
        self.shot_noise_hz = 0.0;
        self.leak_hz = 0.0;
        self.sigma_c = 0.0;
        self
    }
}

/// DAVIS346 geometry: 346×260, f = 320 px, principal point at the centre, no distortion.
pub fn davis346() -> Camera {
    Camera { fx: 320.0, fy: 320.0, cx: 172.5, cy: 129.5, width: 346, height: 260, distortion: Distortion::default() }
}

/// One ground-truth frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    /// Annotation id (15 fps).
    pub id: usize,
    /// Event time (µs).
    pub t_us: i64,
    /// Camera-frame parameters.
    pub params: HandParams,
}

/// What a simulation produced.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The events (time from 0).
    pub events: EventStream,
    /// Ground truth at 15 fps from t = 0.
    pub annotations: Vec<Annotation>,
    /// Render steps taken.
    pub steps: usize,
    /// The camera.
    pub camera: Camera,
}

/// Annotation rate (EvRealHands: 15 fps).
pub const ANNOTATION_FPS: f64 = 15.0;

/// Simulates `duration_s` of `motion`.
pub fn simulate(model: &HandModel, motion: &Motion, cfg: &SimConfig, duration_s: f64, seed: u64) -> Simulation {
    let cam = cfg.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let n = w * h;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x5eed_e7e7);
    let thresholds = |c: f64, rng: &mut rand_pcg::Pcg64Mcg| -> Vec<f64> {
        match Normal::new(c, cfg.sigma_c.max(0.0)) {
            Ok(d) if cfg.sigma_c > 0.0 => (0..n).map(|_| d.sample(rng).max(0.01)).collect(),
            _ => vec![c; n],
        }
    };
    let c_on = thresholds(cfg.c_on, &mut rng);
    let c_off = thresholds(cfg.c_off, &mut rng);
    let mut renderer = Renderer::new(model, cfg);
    let t_end = (duration_s * 1e6).round() as i64;
    let mut t = 0i64;
    renderer.render(&motion.params_at(0.0), 0.0);
    let mut level = renderer.image().to_vec();
    let mut reference = level.clone();
    let mut last_event = vec![i64::MIN / 2; n];
    let mut events = EventStream::new(w as u16, h as u16);
    let mut step_events: Vec<(i64, u32, bool)> = Vec::new();
    let mut dt = 1000i64;
    let mut steps = 0;
    let mut prev_uv = renderer.projected(&motion.params_at(0.0));
    while t < t_end {
        // Step size: shrink until no vertex moves more than max_px_per_step.
        let (t_next, uv_next) = loop {
            let tn = (t + dt).min(t_end);
            let uv = renderer.projected(&motion.params_at(tn as f64 * 1e-6));
            let moved = prev_uv.iter().zip(&uv).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()).fold(0.0, f64::max);
            if moved <= cfg.max_px_per_step || dt <= 20 {
                if moved < 0.5 * cfg.max_px_per_step {
                    dt = (dt * 3 / 2).min(5000);
                }
                break (tn, uv);
            }
            dt = ((dt as f64 * 0.9 * cfg.max_px_per_step / moved) as i64).max(20);
        };
        let region = renderer.render(&motion.params_at(t_next as f64 * 1e-6), t_next as f64 * 1e-6);
        let img = renderer.image();
        step_events.clear();
        let span = (t_next - t) as f64;
        for y in region.1..region.3 {
            for k in y * w + region.0..y * w + region.2 {
                let (la, lb) = (level[k], img[k]);
                level[k] = lb;
                if la == lb {
                    continue;
                }
                loop {
                    let (up, down) = (reference[k] + c_on[k], reference[k] - c_off[k]);
                    let (crossing, on) = if lb >= up {
                        (up, true)
                    } else if lb <= down {
                        (down, false)
                    } else {
                        break;
                    };
                    let te = t + ((crossing - la) / (lb - la) * span).round().clamp(0.0, span) as i64;
                    reference[k] = crossing;
                    if te - last_event[k] >= cfg.refractory_us {
                        last_event[k] = te;
                        step_events.push((te, k as u32, on));
                    }
                }
            }
        }
        // Noise over the whole sensor.
        let step_s = span * 1e-6;
        for (rate, kind) in [(cfg.shot_noise_hz, 0u8), (cfg.leak_hz, 1u8)] {
            let lambda = rate * n as f64 * step_s;
            if lambda <= 0.0 {
                continue;
            }
            let count = Poisson::new(lambda).map(|d| d.sample(&mut rng) as usize).unwrap_or(0);
            for _ in 0..count {
                let k = rng.random_range(0..n);
                let te = t + rng.random_range(1..=(t_next - t).max(1));
                let on = if kind == 1 { true } else { rng.random::<bool>() };
                step_events.push((te, k as u32, on));
            }
        }
        step_events.sort_unstable();
        for &(te, k, on) in &step_events {
            events.push(te, (k as usize % w) as u16, (k as usize / w) as u16, on);
        }
        prev_uv = uv_next;
        t = t_next;
        steps += 1;
    }
    let n_ann = (duration_s * ANNOTATION_FPS).floor() as usize + 1;
    let annotations = (0..n_ann)
        .map(|id| {
            let t_us = (id as f64 * 1e6 / ANNOTATION_FPS).round() as i64;
            Annotation { id, t_us, params: motion.params_at(t_us as f64 * 1e-6) }
        })
        .filter(|a| a.t_us <= t_end)
        .collect();
    Simulation { events, annotations, steps, camera: cam }
}

/// Union of two pixel boxes (x0, y0, x1, y1), clipped.
fn union(a: (usize, usize, usize, usize), b: (usize, usize, usize, usize), w: usize, h: usize) -> (usize, usize, usize, usize) {
    let empty = |r: &(usize, usize, usize, usize)| r.0 >= r.2 || r.1 >= r.3;
    let r = match (empty(&a), empty(&b)) {
        (true, true) => (0, 0, 0, 0),
        (true, false) => b,
        (false, true) => a,
        _ => (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3)),
    };
    (r.0.min(w), r.1.min(h), r.2.min(w), r.3.min(h))
}

#[cfg(test)]
mod tests;
