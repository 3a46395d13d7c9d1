//! Refine a network's predictions with the events: npz in, npz out.
//!
//! ```sh
//! cargo run --release --example refine_npz                             # stand-in predictions on data/sample_grab
//! cargo run --release --example refine_npz -- DIR PRED.npz OUT.npz
//! ```
//!
//! A Python network writes its predictions as EvHandPose lays them out, one row of 61 values
//! per frame, `[pose 45, trans 3, betas 10, rot 3]` in the camera frame:
//!
//! ```python
//! np.savez("pred.npz", params=params,   # [N, 61] float64
//!          frame=frame_ids,             # [N] annotation ids (and/or t_us: [N] event times, µs)
//!          bbox=bboxes)                 # optional [N, 3] crops [scale, x0, y0]: trans is then
//!                                       # the network's crop-relative value, decoded with K
//! ```
//!
//! Each frame is fitted on the window of events before it, from its prediction, with φ₀ = the
//! previous frame's refined result and the motion prior halfway between the two (what
//! `evhandfit refine --passes forward` does; the command also runs a backward pass and averages).
//! The output has the same layout, read back in Python with `np.load("out.npz")["params"]`.
//! The baseline is the predictions themselves: the refinement is worth it when it ends below.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use evhandfit::dataset::Sequence;
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::predictions::{self, Format, Prediction};
use evhandfit::solve::{fit_window, FitConfig};
use evhandfit::track::gt_keypoints;
use evhandfit::window::FitWindow;
use hand_model::{HandParams, KeypointOrder};

fn main() -> Result<()> {
    let args: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    let dir = args.first().cloned().unwrap_or_else(|| PathBuf::from("data/sample_grab"));
    let out = args.get(2).cloned().unwrap_or_else(|| std::env::temp_dir().join("refined.npz"));
    let model = hand_model::builtin::load()?;
    let (seq, events) = Sequence::load_with_events(&dir).with_context(|| format!("loading {}", dir.display()))?;

    let input = match args.get(1) {
        Some(path) => path.clone(),
        None => {
            // No network at hand: its stand-in, the ground truth perturbed by the paper's noise.
            let path = std::env::temp_dir().join("predictions.npz");
            let stand_in = predictions::perturbed_ground_truth(&seq, 0.1, 1, 0.0)?;
            std::fs::write(&path, predictions::encode(&stand_in, Format::Npz)?)?;
            path
        }
    };
    // With the camera, crop-relative translations (a `bbox` per frame) are decoded with K.
    let preds = predictions::read_with_camera(&input, Some(&seq.camera))?;
    let time_of = |p: &Prediction| p.t_us.or_else(|| p.frame.and_then(|id| seq.frames.iter().find(|f| f.id == id)).map(|f| f.t_us));

    let window_us = 66_667; // the annotations' 15 fps
    let cfg = FitConfig { prior_centre: FitConfig::default().prior_centre.resolve(true), ..FitConfig::default() };
    let mut refined = preds.clone();
    let mut previous: Option<HandParams> = None;
    let (mut before, mut after, mut scored) = (0.0, 0.0, 0);
    for (p, r) in preds.iter().zip(refined.iter_mut()) {
        let t1 = time_of(p).context("a prediction needs t_us or an annotated frame id")?;
        let window = events.window(t1 - window_us, t1);
        let p0 = previous.unwrap_or(p.params);
        if window.len() >= 200 {
            r.params =
                fit_window(&FitWindow::new(&model, &seq.camera, window, (t1 - window_us, t1), &p0, &cfg.objective), &p.params, &cfg)?
                    .params;
        }
        previous = Some(r.params);
        // Scored where the folder has ground truth: 21 keypoints, root-aligned, the paper's MPJPE.
        if let Some(truth) = p.frame.and_then(|id| gt_keypoints(&model, &seq, id)) {
            let kp = |q: &HandParams| model.forward(q).keypoints(KeypointOrder::OpenPose);
            before += mpjpe_mm(&kp(&p.params), &truth, 0, RootInMean::Include)?;
            after += mpjpe_mm(&kp(&r.params), &truth, 0, RootInMean::Include)?;
            scored += 1;
        }
    }
    write(&out, &predictions::encode(&refined, Format::of(&out)?)?)?;
    println!("refined {} frames → {}", refined.len(), out.display());
    if scored > 0 {
        let n = scored as f64;
        println!("MPJPE over {scored} frames: predictions (the baseline) {:.2} mm → refined {:.2} mm", before / n, after / n);
    }
    Ok(())
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}
