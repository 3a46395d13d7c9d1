//! `evhandfit demo`, the README's main command: simulate a short sequence with the built-in
//! hand, perturb each window's ground truth with the paper's noise (σ = 0.16), fit it with the
//! trust-region solver, print the MPJPE before and after with timings, log every iteration to
//! `demo.rrd` (Rerun) and write `demo_iwe.png` (the forward IWE of the window the fit improved
//! most, at the start, the fit and the ground truth). `--poses` also writes the built-in hand
//! in five poses.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use evhandfit::events::Window;
use evhandfit::flow::mesh::{MeshFlow, MeshFlowConfig};
use evhandfit::iwe::{normalised_times, warp_and_vote};
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::objective::cm::event_flow;
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::preview::{iwe_image, RgbImage};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window_with, perturb, FitConfig};
use evhandfit::window::FitWindow;
use hand_model::{builtin, HandJacobian, HandModel, HandOutput, HandParams, KeypointOrder};
use nalgebra::Vector3;

use super::common::VizArgs;
use super::logging::{FrameLog, Logger};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Windows to fit (66.67 ms each).
    #[arg(long, default_value_t = 8)]
    pub frames: usize,
    /// Noise σ of the starts (rad; σ/20 m on translation).
    #[arg(long, default_value_t = 0.16)]
    pub sigma: f64,
    /// Seed (motion, events, noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The Rerun log (`--no-rrd` to skip).
    #[arg(long, default_value = "demo.rrd")]
    pub rrd: PathBuf,
    /// No Rerun log.
    #[arg(long)]
    pub no_rrd: bool,
    /// The IWE picture: start | fit | ground truth.
    #[arg(long, default_value = "demo_iwe.png")]
    pub iwe_png: PathBuf,
    /// Also write the built-in hand in five poses, with forward + Jacobian timings.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Size of each pose view (px).
    #[arg(long, default_value_t = 320)]
    pub size: usize,
    /// Fit with the fast setting (`FitConfig::fast`, as `fit --fast`) instead of the defaults.
    #[arg(long)]
    pub fast: bool,
}

pub fn run(a: &DemoArgs) -> Result<()> {
    if a.frames == 0 {
        anyhow::bail!("--frames must be at least 1");
    }
    let model = builtin::load().context("loading the built-in hand")?;
    if let Some(p) = &a.poses {
        poses(&model, p, a.size)?;
    }
    let sc = SimConfig::default();
    let seconds = (a.frames as f64 + 1.0) / 15.0 + 0.01;
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, seconds, a.seed);
    let t = Instant::now();
    let sim = simulate(&model, &motion, &sc, seconds, a.seed);
    println!(
        "simulated {:.2} s of a grab at 0.45 m: {} events in {:.1} s (built-in hand, DAVIS346-like camera)",
        seconds,
        sim.events.len(),
        t.elapsed().as_secs_f64()
    );
    #[cfg(feature = "viz")]
    let viz = VizArgs { rerun_save: (!a.no_rrd).then(|| a.rrd.clone()), ..VizArgs::default() };
    #[cfg(not(feature = "viz"))]
    let viz = {
        if !a.no_rrd {
            println!("(built without the `viz` feature: no {})", a.rrd.display());
        }
        VizArgs::default()
    };
    let logger = Logger::open(&viz, &model, &sc.camera)?;
    let cfg = if a.fast { FitConfig::default().fast() } else { FitConfig::default() };
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::OpenPose);
    println!(
        "fitting {} windows of 66.67 ms from the ground truth + N(0, {}) (σ/20 m on translation), trust region{}, `fit` preset:",
        a.frames,
        a.sigma,
        if a.fast { " (fast setting)" } else { "" }
    );
    println!(
        "{:>6} {:>7} {:>12} {:>12} {:>15} {:>6} {:>9}",
        "window", "events", "MPJPE start", "MPJPE fit", "hold φ₀ (base)", "iters", "time"
    );
    let (mut before, mut after, mut hold, mut better, mut ms) = (0.0, 0.0, 0.0, 0, vec![]);
    // (rank, window, (t0, t1), [φ₀, start, fit, ground truth]) of the window to draw.
    type Drawn = ((bool, f64), usize, (i64, i64), [HandParams; 4]);
    let mut best: Option<Drawn> = None;
    for k in 1..=a.frames {
        let (t0, t1) = (((k - 1) as f64 * 1e6 / 15.0).round() as i64, (k as f64 * 1e6 / 15.0).round() as i64);
        let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
        let init = perturb(&gt, a.sigma, 8840 + a.seed * 100 + k as u64);
        let w = sim.events.window(t0, t1);
        let win = FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg.objective);
        let hook = logger.begin_frame(&FrameLog { win: &win, gt: Some(&gt), objective: &cfg.objective, frame: k as i64, init: &init })?;
        let r = fit_window_with(&win, &init, &cfg, hook).map_err(|e| anyhow::anyhow!("window {k}: {e}"))?;
        let (b, af) =
            (mpjpe_mm(&kp(&init), &kp(&gt), 0, RootInMean::Exclude)?, mpjpe_mm(&kp(&r.params), &kp(&gt), 0, RootInMean::Exclude)?);
        let h = mpjpe_mm(&kp(&p0), &kp(&gt), 0, RootInMean::Exclude)?;
        println!("{k:>6} {:>7} {b:>9.2} mm {af:>9.2} mm {h:>12.2} mm {:>6} {:>6.0} ms", w.len(), r.iterations, r.seconds * 1e3);
        before += b;
        hold += h;
        after += af;
        better += (af < b) as usize;
        ms.push(r.seconds * 1e3);
        // The picture: the window whose MPJPE improved most among those with ≥ 2 000 events
        // (a well-filled IWE), or among all when none has that many; drawn after the loop.
        let rank = (w.len() >= 2000, b - af);
        if best.as_ref().is_none_or(|(r, ..)| rank > *r) {
            best = Some((rank, k, (t0, t1), [p0, init, r.params, gt]));
        }
    }
    logger.flush()?;
    ms.sort_by(f64::total_cmp);
    let n = a.frames.max(1) as f64;
    println!(
        "MPJPE {:.2} mm → {:.2} mm (mean over {} windows; lower on {better}); the no-event baseline, holding φ₀: {:.2} mm; {:.0} ms per window (median)",
        before / n,
        after / n,
        a.frames,
        hold / n,
        ms.get(ms.len() / 2).copied().unwrap_or(0.0)
    );
    if let Some((_, k, (t0, t1), [p0, init, fit, gt])) = best {
        let img = iwe_picture(&model, &sc.camera, &cfg.objective, &sim.events.window(t0, t1), (t0, t1), &p0, [&init, &fit, &gt]);
        img.write_png(&a.iwe_png)?;
        println!("wrote {} (forward IWE of window {k}: start | fit | ground truth; red ON, green OFF)", a.iwe_png.display());
    }
    if logger.active() {
        println!("wrote {} (open with `rerun {}`; entities in docs/RERUN.md)", a.rrd.display(), a.rrd.display());
    }
    Ok(())
}

/// The forward IWEs of window [t0, t1) under the mesh flow from φ₀ to each of `p1s` (the
/// start, the fit, the ground truth — the last also places the crop: its projection with a
/// 12 px margin), side by side, 2× nearest.
fn iwe_picture(
    model: &HandModel,
    cam: &evhandfit::camera::Camera,
    objective: &ObjectiveConfig,
    w: &Window<'_>,
    (t0, t1): (i64, i64),
    p0: &HandParams,
    p1s: [&HandParams; 3],
) -> RgbImage {
    let iwe_at = |p1: &HandParams| {
        let mf =
            MeshFlow::compute(model, cam, p0, p1, &MeshFlowConfig { samples: objective.samples.clone(), space: objective.rotation_space });
        iwe_image(&warp_and_vote(w, &normalised_times(w, t0, t1), &event_flow(w, mf.field()), 1.0, mf.field().width, mf.field().height))
    };
    let proj: Vec<[f64; 2]> = model.forward(p1s[2]).vertices.iter().map(|v| cam.pinhole_project(v)).collect();
    let (iw, ih) = (cam.width as f64, cam.height as f64);
    let lo = |d: usize, m: f64| (proj.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min) - 12.0).clamp(0.0, m - 1.0) as usize;
    let hi = |d: usize, m: f64| (proj.iter().map(|p| p[d]).fold(f64::NEG_INFINITY, f64::max) + 12.0).clamp(1.0, m) as usize;
    let (x0, x1, y0, y1) = (lo(0, iw), hi(0, iw), lo(1, ih), hi(1, ih));
    let crop = |img: &RgbImage| {
        let (cw, ch) = (2 * (x1 - x0), 2 * (y1 - y0));
        let mut out = RgbImage::new(cw, ch, [0, 0, 0]);
        for y in 0..ch {
            for x in 0..cw {
                let src = 3 * ((y0 + y / 2) * img.width + x0 + x / 2);
                out.data[3 * (y * cw + x)..3 * (y * cw + x) + 3].copy_from_slice(&img.data[src..src + 3]);
            }
        }
        out
    };
    let tiles = p1s.map(|p| crop(&iwe_at(p)));
    let mut img = RgbImage::new(tiles.iter().map(|t| t.width).sum::<usize>() + 8, tiles[0].height, [255, 255, 255]);
    let mut x = 0;
    for t in &tiles {
        img.blit(t, x, 0);
        x += t.width + 4;
    }
    img
}

/// The built-in hand in five poses, with forward + Jacobian timings.
fn poses(model: &HandModel, path: &std::path::Path, size: usize) -> Result<()> {
    println!("built-in hand: {} vertices, {} faces, fingertips {:?}", model.n_vertices, model.faces.len(), model.fingertip_ids);
    let poses = evhandfit::preview::demo_poses();
    let mut sheet = RgbImage::new(evhandfit::preview::VIEWS * size, size * poses.len(), [255, 255, 255]);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    for (row, (name, full)) in poses.iter().enumerate() {
        let p = evhandfit::preview::pose_offsets(model, full);
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps {
            model.forward_with_jacobian_into(&p, &mut out, &mut jac);
        }
        let us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
        let kp = out.keypoints(KeypointOrder::OpenPose);
        let span = (Vector3::from(kp[12]) - Vector3::from(kp[0])).norm() * 1000.0;
        println!("{name:>15}: wrist→middle tip {span:6.1} mm, forward + 61-column Jacobian {us:7.1} µs");
        let tile = evhandfit::preview::render_views(model, &p, size)?;
        sheet.blit(&tile, 0, row * size);
    }
    sheet.write_png(path)?;
    println!("wrote {}", path.display());
    Ok(())
}
