//! Track a sequence window by window and watch every solver iteration in the Rerun viewer.
//!
//! ```sh
//! pip install rerun-sdk==0.36.3   # the viewer; its version must match the SDK's
//! cargo run --release --example track_rerun                     # data/sample_grab, spawns `rerun`
//! cargo run --release --example track_rerun -- DIR rerun+http://127.0.0.1:9876/proxy   # a running viewer
//! cargo run --release --example track_rerun -- DIR track.rrd    # a file: `rerun track.rrd`
//! ```
//!
//! From the first annotated frame's ground truth, each window of 66.67 ms is fitted from the
//! previous window's result (φ₀ = that result, held). Scrub the `iteration` timeline with
//! `frame` fixed to watch one fit converge (mesh, keypoints, the IWEs and the per-term losses;
//! docs/RERUN.md lists the entities), and `frame` to follow the track. The baseline printed
//! beside the track's MPJPE is the first frame held for the whole sequence.
use std::path::PathBuf;

use anyhow::{Context, Result};
use evhandfit::dataset::Sequence;
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::track::{gt_keypoints, no_predictions, summarise, FrameStart, TrackConfig, Tracker};
use evhandfit::viz::{FrameContext, Recorder, Target};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().map(String::as_str).unwrap_or("data/sample_grab"));
    let target = match args.get(1) {
        None => Target::Spawn,
        Some(url) if url.starts_with("rerun") => Target::Connect(url.clone()),
        Some(file) => Target::Save(PathBuf::from(file)),
    };
    let model = hand_model::builtin::load()?;
    let (seq, events) = Sequence::load_with_events(&dir).with_context(|| format!("loading {}", dir.display()))?;
    let first = seq.frames.iter().find(|f| f.params.is_some()).context("no annotated frame to start from")?;
    let start = first.params.context("no start")?;

    let cfg = TrackConfig::default(); // 66.67 ms windows, the `fit` preset, the trust region
    let rec = Recorder::new(&target, &model, &seq.camera)?;
    // Before each fit: log its window and start, and hand the solver a hook for its iterates.
    let mut hook_for = |s: &FrameStart<'_>| {
        let gt = s.annotation.and_then(|id| seq.frames.iter().find(|g| g.id == id).and_then(|g| g.params));
        let ctx = FrameContext { win: s.win, gt: gt.as_ref(), objective: &cfg.fit.objective, frame: s.frame as i64 };
        rec.iteration_hook(&ctx, s.init).ok()
    };
    let mut on_frame = |f: &evhandfit::track::FrameResult, _: Option<&_>, _: &_, _: &_| {
        if let Some(m) = &f.metrics {
            println!("frame {:>3}: {:>5} events, MPJPE {:6.2} mm, {} iterations", f.frame, f.events, m.mpjpe_mm, f.iterations);
        }
    };
    let tracker = Tracker {
        model: &model,
        seq: &seq,
        events: &events,
        cfg: &cfg,
        external: &no_predictions,
        learned: None,
        detector: None,
        restart: None,
    };
    let frames = tracker.run((&start, first.t_us), &[], &mut hook_for, &mut on_frame)?;
    rec.flush()?;

    // The same frames scored with the first frame held: what ignoring the events gives.
    let truth = |f: &evhandfit::track::FrameResult| f.annotation.and_then(|id| gt_keypoints(&model, &seq, id));
    let held = model.forward(&start).keypoints(hand_model::KeypointOrder::OpenPose);
    let base: Vec<f64> =
        frames.iter().filter(|f| f.metrics.is_some()).filter_map(|f| mpjpe_mm(&held, &truth(f)?, 0, RootInMean::Include).ok()).collect();
    if let Some(ours) = summarise(&frames, &truth) {
        let base_mean = base.iter().sum::<f64>() / base.len().max(1) as f64;
        println!("{} frames: MPJPE {:.2} mm; the first frame held: {base_mean:.2} mm", ours.frames, ours.mpjpe_mm);
    }
    Ok(())
}
