//! `evhandfit simulate`: one simulated EvRealHands-style sequence folder (events + annot.json),
//! optionally with a picture of a few windows (rendered hand next to the events' ECI).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use evhandfit::preview::RgbImage;
use evhandfit::repr::{eci, Region};
use evhandfit::sim::{simulate, Background, Gesture, Motion, Renderer, SimConfig, Simulation};
use hand_model::builtin;

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// The gesture (or `random`).
    #[arg(long, value_enum, default_value = "grab")]
    pub gesture: Gesture,
    /// Duration (s).
    #[arg(long, default_value_t = 1.0)]
    pub seconds: f64,
    /// Seed (shape, random motion, thresholds, noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Wrist distance from the camera (m).
    #[arg(long, default_value_t = 0.5)]
    pub distance: f64,
    /// Fast mode: three gesture cycles per second instead of one.
    #[arg(long)]
    pub fast: bool,
    /// Write the events as AEDAT4 (LZ4) instead of npz.
    #[arg(long)]
    pub aedat4: bool,
    /// Record the hand as a left hand, as EvRealHands does: events mirrored about cx, `manos`
    /// the left hand's parameters, `manos_flip` the right hand the loader reads back.
    #[arg(long)]
    pub left: bool,
    /// Record through a distorted DAVIS346-like raw camera (`K_old` + 5 coefficients; `K` the
    /// simulation's pinhole), as a real recording is: the loader undistorts.
    #[arg(long)]
    pub distorted: bool,
    /// Write a `K_new` (the undistortion's target) that differs from `K`: 3 % shorter focal
    /// lengths, the principal point 0.8/0.6 px off; the events are recorded so that the loader
    /// (undistort onto `K_new`, project with `K`) sees them where the simulation did.
    #[arg(long)]
    pub distinct_k_new: bool,
    /// No shot/leak noise and no threshold mismatch.
    #[arg(long)]
    pub noiseless: bool,
    /// A drifting background, px/s in x and y (e.g. `40,0`).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub moving_background: Option<Vec<f64>>,
    /// Also write a PNG of a few windows (rendered hand | ECI of its events).
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Also write `OUT/predictions.json`: stand-in predictions for `refine` and `track --init
    /// external`, each annotated frame's ground truth perturbed by the paper's noise at this σ.
    #[arg(long)]
    pub predictions_sigma: Option<f64>,
    /// Seed of those predictions' noise.
    #[arg(long, default_value_t = 1)]
    pub predictions_seed: u64,
    /// Correlation of those predictions' errors from frame to frame (0: independent).
    #[arg(long, default_value_t = 0.0)]
    pub predictions_rho: f64,
}

pub fn run(a: &SimulateArgs) -> Result<()> {
    let model = builtin::load().context("loading the built-in hand")?;
    let mut cfg = SimConfig::default();
    if a.noiseless {
        cfg = cfg.noiseless();
    }
    if let Some(v) = &a.moving_background {
        cfg.background = Background::Moving { vx: v[0], vy: v[1] };
    }
    let speed = if a.fast { 3.0 } else { 1.0 };
    let motion = Motion::new(&model, a.gesture, speed, a.distance, a.seconds, a.seed);
    let t = std::time::Instant::now();
    let sim = simulate(&model, &motion, &cfg, a.seconds, a.seed);
    let wall = t.elapsed().as_secs_f64();
    let style = evhandfit::dataset::FolderStyle {
        aedat4: a.aedat4,
        left: a.left,
        raw_camera: a.distorted.then(|| evhandfit::dataset::davis346_raw_camera(&sim.camera)),
        undistorted_camera: a.distinct_k_new.then(|| evhandfit::dataset::davis346_undistorted_camera(&sim.camera)),
    };
    let events = evhandfit::dataset::write_simulated(&a.out, &model, &sim, &motion, &style).context("writing the sequence folder")?;
    eprintln!(
        "{:?}: {} events ({:.2} Mev/s) in {} render steps, {:.2} s simulated in {:.2} s ({:.1}× real time) → {}",
        a.gesture,
        sim.events.len(),
        sim.events.len() as f64 / a.seconds / 1e6,
        sim.steps,
        a.seconds,
        wall,
        a.seconds / wall,
        events.display()
    );
    if let Some(sigma) = a.predictions_sigma {
        anyhow::ensure!(sigma >= 0.0 && (0.0..1.0).contains(&a.predictions_rho), "--predictions-sigma ≥ 0 and 0 ≤ --predictions-rho < 1");
        let seq = evhandfit::dataset::Sequence::load(&a.out).context("reading the folder back")?;
        let preds = evhandfit::predictions::perturbed_ground_truth(&seq, sigma, a.predictions_seed, a.predictions_rho)?;
        let path = a.out.join("predictions.json");
        std::fs::write(&path, evhandfit::predictions::encode(&preds, evhandfit::predictions::Format::Json)?)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("{} predictions (σ = {sigma}, seed {}) → {}", preds.len(), a.predictions_seed, path.display());
    }
    if let Some(png) = &a.preview {
        preview(&model, &motion, &cfg, &sim, a.seconds)?.write_png(png).context("writing the preview")?;
        eprintln!("preview → {}", png.display());
    }
    Ok(())
}

/// Four 33 ms windows: the rendered log intensity (grey) above the ECI (ON red, OFF blue).
fn preview(model: &hand_model::HandModel, motion: &Motion, cfg: &SimConfig, sim: &Simulation, seconds: f64) -> Result<RgbImage> {
    let (w, h) = (cfg.camera.width as usize, cfg.camera.height as usize);
    let n = 4;
    let mut img = RgbImage::new(n * w + (n - 1) * 4, 2 * h + 4, [255, 255, 255]);
    let mut renderer = Renderer::new(model, cfg);
    for k in 0..n {
        // Mid-motion windows (a gesture cycle rests at its ends).
        let t1 = ((k as f64 + 0.6) / n as f64 * seconds * 1e6) as i64;
        let t0 = t1 - 33_333;
        renderer.render(&motion.params_at(t1 as f64 * 1e-6), t1 as f64 * 1e-6);
        let l = renderer.image();
        let (lo, hi) = l.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        let mut top = RgbImage::new(w, h, [0, 0, 0]);
        for (p, &x) in top.data.chunks_exact_mut(3).zip(l) {
            let g = (255.0 * (x - lo) / (hi - lo).max(1e-9)) as u8;
            p.copy_from_slice(&[g, g, g]);
        }
        let e = eci(&sim.events.window(t0, t1), Region::Full);
        let mut bottom = RgbImage::new(w, h, [255, 255, 255]);
        for (i, p) in bottom.data.chunks_exact_mut(3).enumerate() {
            let (on, off) = (e.data[i], e.data[w * h + i]);
            if on + off > 0.0 {
                let s = ((on + off).min(4.0) / 4.0 * 0.6 + 0.4) as f64;
                let r = on / (on + off);
                p.copy_from_slice(&[
                    (255.0 * (1.0 - s * (1.0 - r as f64))) as u8,
                    (255.0 * (1.0 - s)) as u8,
                    (255.0 * (1.0 - s * r as f64)) as u8,
                ]);
            }
        }
        img.blit(&top, k * (w + 4), 0);
        img.blit(&bottom, k * (w + 4), h + 4);
    }
    Ok(img)
}
