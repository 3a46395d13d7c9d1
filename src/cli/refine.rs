//! `evhandfit refine`: offline refinement of a network's predictions. Each predicted frame is
//! fitted on the window ending at its time, from the prediction, with φ₀ = the previous frame's
//! refined result; the output has the input's format and layout (EvHandPose 61 values, camera
//! frame), and a before/after report where the folder has ground truth.
//!
//! `--passes backward` runs the same fits the other way in time: frame k is the end of the
//! time-reversed window [t_k, t_k + window] ([`reversed`]) from φ₀ = the next frame's refined
//! result, so each fit sees the events after its frame instead of before (its objective is the
//! forward one's mirror, up to the mesh flow's speeds, chords to the window's end; see
//! [`evhandfit::study::noise`]). `--passes both` (the default) runs both, on two threads, and
//! keeps per frame the midpoint of the two results (per-joint slerp at ½, shape and translation
//! averaged): the two passes pull towards different neighbours' predictions, so their errors
//! partly cancel.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::dataset::Sequence;
use evhandfit::events::{reversed, EventStream};
use evhandfit::interp::interpolate;
use evhandfit::metrics::{mpjpe_mm, pa_mpjpe_mm, RootInMean};
use evhandfit::predictions::{self, Format, Prediction};
use evhandfit::solve::{fit_window_with, FitConfig};
use evhandfit::track::gt_keypoints;
use hand_model::{HandParams, KeypointOrder};
use indicatif::ProgressBar;

use super::common::{check_not_input, write_atomic, SolveArgs, VizArgs};
use super::logging::{FrameLog, Logger};

#[derive(Debug, Args)]
pub struct RefineArgs {
    /// The sequence folder (events and camera; ground truth optional).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Predictions: `.json`, `.csv` or `.npz` (the EvHandPose 61-value layout, `evhandfit::predictions`);
    /// with a per-frame `bbox` [scale, x0, y0] the translations are the network's crop-relative
    /// ones, decoded with the sequence's K (the output holds the decoded ones).
    #[arg(long)]
    pub predictions: PathBuf,
    /// Refined predictions, same format as the input.
    #[arg(long)]
    pub out: PathBuf,
    /// The before/after report (JSON).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// `both` (the midpoint of a forward and a backward pass, twice the time), `forward` (each
    /// frame from the events before it, as `track` fits) or `backward` (from the events after it).
    #[arg(long, value_enum, default_value_t = Passes::Both)]
    pub passes: Passes,
    #[command(flatten)]
    pub model: super::model::ModelArgs,
    #[command(flatten)]
    pub solve: SolveArgs,
    #[command(flatten)]
    pub viz: VizArgs,
}

/// Which way in time the fits run (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Passes {
    /// From the first frame to the last.
    Forward,
    /// From the last frame to the first.
    Backward,
    /// Both, averaged per frame.
    Both,
}

/// The midpoint of two results of one frame: per-joint slerp at ½, shape and translation
/// averaged; exactly `a` when the two are equal (frames neither pass fitted).
fn midpoint(model: &hand_model::HandModel, a: &HandParams, b: &HandParams, space: evhandfit::interp::RotationSpace) -> HandParams {
    if a == b {
        *a
    } else {
        interpolate(model, a, b, 0.5, space)
    }
}

/// One frame's fit in one pass.
#[derive(Debug, Clone, Copy)]
struct Fitted {
    params: HandParams,
    iterations: u64,
    ms: f64,
    events: usize,
}

/// One frame of the report (`events`, `iterations` and `ms` summed over the passes).
#[derive(Debug, serde::Serialize)]
struct Row {
    frame: Option<usize>,
    t_us: i64,
    events: usize,
    iterations: u64,
    ms: f64,
    /// MPJPE over 21 joints, the paper's convention.
    before_mpjpe_mm: Option<f64>,
    after_mpjpe_mm: Option<f64>,
    before_pa_mpjpe_mm: Option<f64>,
    after_pa_mpjpe_mm: Option<f64>,
}

pub fn run(a: &RefineArgs) -> Result<()> {
    let cfg = a.solve.track_config()?;
    if Format::of(&a.out)? != Format::of(&a.predictions)? {
        bail!("--out must have the input's format ({})", a.predictions.display());
    }
    check_not_input(&a.out, &[&a.predictions, &a.sequence])?;
    if a.out.exists() && !a.force {
        bail!("{} exists (pass --force to overwrite)", a.out.display());
    }
    let model = a.model.load()?;
    let seq = Sequence::load(&a.sequence).with_context(|| format!("loading {}", a.sequence.display()))?;
    let events = seq.events()?;
    let preds = predictions::read_with_camera(&a.predictions, Some(&seq.camera))?;
    let time_of = |p: &Prediction| -> Result<i64> {
        p.t_us
            .or_else(|| p.frame.and_then(|id| seq.frames.iter().find(|f| f.id == id).map(|f| f.t_us)))
            .with_context(|| format!("prediction for frame {:?}: no time (give t_us, or a frame the sequence annotates)", p.frame))
    };
    let mut order: Vec<(usize, i64)> = preds.iter().enumerate().map(|(i, p)| Ok((i, time_of(p)?))).collect::<Result<_>>()?;
    order.sort_by_key(|&(_, t)| t);
    let logger = Logger::open(&a.viz, &model, &seq.camera)?;
    let bar = if a.json { ProgressBar::hidden() } else { ProgressBar::new(preds.len() as u64) };
    let mut refined = preds.clone();
    let mut rows = vec![];
    // `--init flownet`: each fit starts from the FlowNet initialiser from φ₀ (the previous
    // refined frame) instead of the prediction (the first frame still starts from its prediction).
    let learned = match cfg.init {
        evhandfit::track::InitKind::FlowNet => {
            Some(super::common::learned_init(a.solve.flownet_weights.as_deref(), &model, &seq.camera, &cfg)?)
        }
        evhandfit::track::InitKind::Previous | evhandfit::track::InitKind::ConstantVelocity | evhandfit::track::InitKind::External => None,
    };
    // One pass over the frames in `steps` order (indices into `order`); `backward`: each fit on
    // the reversed window after its frame; `log`: this pass is the one the Rerun log shows.
    type Learned<'l> = Option<&'l evhandfit::track::LearnedInit<'l>>;
    let pass = |steps: &mut dyn Iterator<Item = usize>, backward: bool, log: bool, learned: Learned<'_>| -> Result<Vec<Option<Fitted>>> {
        let mut fitted = vec![None; order.len()];
        let mut prev: Option<HandParams> = None;
        for k in steps {
            let (i, tk) = order[k];
            let p = &preds[i];
            let rev: EventStream;
            let (w, t0, t1) = if backward {
                rev = reversed(&events.window(tk, tk + cfg.window_us), tk, tk + cfg.window_us);
                (rev.as_window(), tk, tk + cfg.window_us)
            } else {
                (events.window(tk - cfg.window_us, tk), tk - cfg.window_us, tk)
            };
            let p0 = prev.unwrap_or(p.params);
            let (start, absolute) = match (learned, prev) {
                (Some(f), Some(p0)) if w.len() >= cfg.min_events => {
                    (f(&w, t0, t1, &p0).map_err(|e| anyhow::anyhow!("frame {:?}: {e}", p.frame))?, false)
                }
                _ => (p.params, true),
            };
            let fit_cfg = FitConfig { prior_centre: cfg.fit.prior_centre.resolve(absolute), ..cfg.fit.clone() };
            let f = if w.len() < cfg.min_events || cfg.fit.max_iters == 0 {
                Fitted { params: p.params, iterations: 0, ms: 0.0, events: w.len() }
            } else {
                let gt = p.frame.and_then(|id| seq.frames.iter().find(|f| f.id == id).and_then(|f| f.params));
                let hook = if log {
                    logger.begin_frame(&FrameLog {
                        model: &model,
                        camera: &seq.camera,
                        events: w,
                        t0,
                        t1,
                        p0: &p0,
                        gt: gt.as_ref(),
                        objective: &cfg.fit.objective,
                        frame: k as i64,
                        init: &start,
                    })?
                } else {
                    None
                };
                let r = fit_window_with(&model, &seq.camera, &w, t0, t1, &p0, &start, &fit_cfg, hook)
                    .map_err(|e| anyhow::anyhow!("frame {:?}: {e}", p.frame))?;
                Fitted { params: r.params, iterations: r.iterations, ms: r.seconds * 1e3, events: w.len() }
            };
            prev = Some(f.params);
            fitted[k] = Some(f);
            bar.inc(1);
        }
        Ok(fitted)
    };
    let n = order.len();
    let (fw, bw) = match a.passes {
        Passes::Forward => (Some(pass(&mut (0..n), false, true, learned.as_deref())?), None),
        Passes::Backward => (None, Some(pass(&mut (0..n).rev(), true, true, learned.as_deref())?)),
        Passes::Both => {
            bar.set_length(2 * n as u64);
            // The two passes are independent: on two threads when there are (the same results;
            // the FlowNet initialiser is not shared between threads, so with it they take turns).
            let (f, b) = match learned.as_deref() {
                None => rayon::join(|| pass(&mut (0..n), false, true, None), || pass(&mut (0..n).rev(), true, false, None)),
                Some(l) => (pass(&mut (0..n), false, true, Some(l)), pass(&mut (0..n).rev(), true, false, Some(l))),
            };
            (Some(f?), Some(b?))
        }
    };
    for (k, &(i, t1)) in order.iter().enumerate() {
        let p = &preds[i];
        let (f, b) = (fw.as_ref().and_then(|v| v[k]), bw.as_ref().and_then(|v| v[k]));
        let (out, iterations, ms, n_events) = match (f, b) {
            (Some(f), Some(b)) => (
                midpoint(&model, &f.params, &b.params, cfg.fit.objective.rotation_space),
                f.iterations + b.iterations,
                f.ms + b.ms,
                f.events + b.events,
            ),
            (Some(x), None) | (None, Some(x)) => (x.params, x.iterations, x.ms, x.events),
            (None, None) => bail!("frame {:?} was not fitted", p.frame),
        };
        refined[i].params = out;
        let gt = p.frame.and_then(|id| gt_keypoints(&model, &seq, id));
        let kp = |q: &hand_model::HandParams| model.forward(q).keypoints(KeypointOrder::OpenPose);
        let m = |q: &hand_model::HandParams| gt.and_then(|g| mpjpe_mm(&kp(q), &g, 0, RootInMean::Include).ok());
        let pa = |q: &hand_model::HandParams| gt.and_then(|g| pa_mpjpe_mm(&kp(q), &g).ok());
        rows.push(Row {
            frame: p.frame,
            t_us: t1,
            events: n_events,
            iterations,
            ms,
            before_mpjpe_mm: m(&p.params),
            after_mpjpe_mm: m(&out),
            before_pa_mpjpe_mm: pa(&p.params),
            after_pa_mpjpe_mm: pa(&out),
        });
    }
    bar.finish_and_clear();
    logger.flush()?;
    write_atomic(&a.out, &predictions::encode(&refined, Format::of(&a.out)?)?, a.force)?;
    let with: Vec<&Row> = rows.iter().filter(|r| r.before_mpjpe_mm.is_some()).collect();
    let mean = |g: &dyn Fn(&Row) -> Option<f64>| with.iter().filter_map(|r| g(r)).sum::<f64>() / with.len().max(1) as f64;
    let passes = format!("{:?}", a.passes).to_lowercase();
    let summary = serde_json::json!({
        "passes": passes,
        "frames": rows.len(),
        "frames_with_ground_truth": with.len(),
        "before_mpjpe_mm": mean(&|r| r.before_mpjpe_mm),
        "after_mpjpe_mm": mean(&|r| r.after_mpjpe_mm),
        "before_pa_mpjpe_mm": mean(&|r| r.before_pa_mpjpe_mm),
        "after_pa_mpjpe_mm": mean(&|r| r.after_pa_mpjpe_mm),
    });
    let report = serde_json::json!({ "summary": summary, "frames": rows });
    if let Some(r) = &a.report {
        write_atomic(r, &serde_json::to_vec_pretty(&report)?, a.force)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("refined {} frames ({passes} passes) → {}", rows.len(), a.out.display());
        if !with.is_empty() {
            println!(
                "{} with ground truth: MPJPE {:.2} → {:.2} mm, PA-MPJPE {:.2} → {:.2} mm",
                with.len(),
                summary["before_mpjpe_mm"].as_f64().unwrap_or(0.0),
                summary["after_mpjpe_mm"].as_f64().unwrap_or(0.0),
                summary["before_pa_mpjpe_mm"].as_f64().unwrap_or(0.0),
                summary["after_pa_mpjpe_mm"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}
