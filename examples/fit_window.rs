//! Fit one window of a sequence folder and compare the fit with the no-event baseline.
//!
//! ```sh
//! cargo run --release --example fit_window                      # data/sample_grab, frame 5
//! cargo run --release --example fit_window -- DIR FRAME [MANO_RIGHT.pkl]
//! ```
//!
//! The window runs from annotation FRAME − 1 to FRAME. φ₀ (the window's start) is frame
//! FRAME − 1's ground truth, held; a fit moves φ₁ so that the events, warped by the hand's
//! motion φ₀ → φ₁, are sharpest. Two fits: from a start perturbed by the paper's noise
//! (σ = 0.16) with the `fit` preset, and from φ₀ itself with the `events` preset (a weak motion
//! prior). Holding φ₀ is what a fit without events returns: a fit is worth it when it ends below
//! that. Single windows vary; over the σ-noise study's 130 windows the fits from φ₀ end at 0.68×
//! the error of holding φ₀, those from a start 20 mm away above it (docs/RESULTS.md).
use std::path::PathBuf;

use anyhow::{Context, Result};
use evhandfit::dataset::Sequence;
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::solve::{fit_window, perturb, FitConfig};
use evhandfit::window::FitWindow;
use hand_model::{HandParams, KeypointOrder};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().map(String::as_str).unwrap_or("data/sample_grab"));
    let frame: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(5);
    // The built-in hand, or a MANO file as downloaded (`MANO_RIGHT.pkl` or a converted `.npz`).
    let model = match args.get(2) {
        Some(path) => hand_model::HandModel::load(std::path::Path::new(path), &hand_model::LoadOptions::default())?,
        None => hand_model::builtin::load()?,
    };

    // The folder's events, undistorted and (for a left hand) mirrored, and its annotations.
    let (seq, events) = Sequence::load_with_events(&dir).with_context(|| format!("loading {}", dir.display()))?;
    let annotation = |id: usize| seq.frames.iter().find(|f| f.id == id).with_context(|| format!("no annotation {id}"));
    let (f0, f1) = (annotation(frame - 1)?, annotation(frame)?);
    let (p0, truth) = (f0.params.context("φ₀ needs MANO ground truth")?, f1.params.context("no ground truth to score")?);
    let window = events.window(f0.t_us, f1.t_us);

    // The fits: the box trust region inside the anatomical joint limits, on the window's events
    // (capped at the objective's event cap when the window is made).
    let start = perturb(&truth, 0.16, 1);
    let from_start = FitConfig::default(); // the `fit` preset: contrast + a quadratic prior λ 10
    let win = FitWindow::new(&model, &seq.camera, window, (f0.t_us, f1.t_us), &p0, &from_start.objective);
    let fit = fit_window(&win, &start, &from_start)?;
    let from_phi0 = FitConfig { objective: ObjectiveConfig::events(), ..FitConfig::default() };
    let win = FitWindow::new(&model, &seq.camera, window, (f0.t_us, f1.t_us), &p0, &from_phi0.objective);
    let fit0 = fit_window(&win, &p0, &from_phi0)?;

    // Root-aligned MPJPE over the 21 keypoints (OpenPose order), as the paper scores.
    let error = |p: &HandParams| -> Result<f64> {
        let kp = |q: &HandParams| model.forward(q).keypoints(KeypointOrder::OpenPose);
        Ok(mpjpe_mm(&kp(p), &kp(&truth), 0, RootInMean::Include)?)
    };
    println!("window {}–{} µs, {} events", f0.t_us, f1.t_us, window.len());
    println!("no-event baseline (holding φ₀): {:.2} mm", error(&p0)?);
    println!(
        "from the perturbed start, `fit` preset: {:.2} mm → {:.2} mm ({} iterations, {:.1} ms)",
        error(&start)?,
        error(&fit.params)?,
        fit.iterations,
        fit.seconds * 1e3
    );
    println!("from φ₀, `events` preset: {:.2} mm ({} iterations, {:.1} ms)", error(&fit0.params)?, fit0.iterations, fit0.seconds * 1e3);
    Ok(())
}
