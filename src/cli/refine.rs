//! `evhandfit refine`: offline refinement of a network's predictions ([`evhandfit::refine`]):
//! each predicted frame fitted on the window ending at its time, from the prediction, with φ₀ =
//! the previous frame's refined result, forward, backward or both ways in time. The output has
//! the input's format and layout (EvHandPose 61 values, camera frame), and a before/after
//! report where the folder has ground truth.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::dataset::Sequence;
use evhandfit::metrics::{mpjpe_mm, pa_mpjpe_mm, RootInMean};
use evhandfit::predictions::{self, Format};
use evhandfit::refine;
use evhandfit::track::gt_keypoints;
use hand_model::KeypointOrder;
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

/// Which way in time the fits run ([`evhandfit::refine`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Passes {
    /// From the first frame to the last.
    Forward,
    /// From the last frame to the first.
    Backward,
    /// Both, averaged per frame.
    Both,
}

impl From<Passes> for refine::Passes {
    fn from(p: Passes) -> Self {
        match p {
            Passes::Forward => Self::Forward,
            Passes::Backward => Self::Backward,
            Passes::Both => Self::Both,
        }
    }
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
    a.solve.track_only("refine")?;
    let cfg = a.solve.track_config()?;
    if Format::of(&a.out)? != Format::of(&a.predictions)? {
        bail!("--out must have the input's format ({})", a.predictions.display());
    }
    check_not_input(&a.out, &[&a.predictions, &a.sequence])?;
    if a.out.exists() && !a.force {
        bail!("{} exists (pass --force to overwrite)", a.out.display());
    }
    let model = a.model.load()?;
    let (seq, events) = Sequence::load_with_events(&a.sequence).with_context(|| format!("loading {}", a.sequence.display()))?;
    let preds = predictions::read_with_camera(&a.predictions, Some(&seq.camera))?;
    if preds.is_empty() {
        bail!("{}: no predictions to refine", a.predictions.display());
    }
    let logger = Logger::open(&a.viz, &model, &seq.camera)?;
    let bar =
        if a.json { ProgressBar::hidden() } else { ProgressBar::new(preds.len() as u64 * if a.passes == Passes::Both { 2 } else { 1 }) };
    let learned = match cfg.init {
        evhandfit::track::InitKind::FlowNet => {
            Some(super::common::learned_init(a.solve.flownet_weights.as_deref(), &model, &seq.camera, &cfg)?)
        }
        evhandfit::track::InitKind::Previous | evhandfit::track::InitKind::ConstantVelocity | evhandfit::track::InitKind::External => None,
    };
    let log_err = std::sync::Mutex::new(None);
    let hook_for = |f: &refine::RefineFrame<'_>| {
        let gt = f.prediction.frame.and_then(|id| seq.frames.iter().find(|g| g.id == id).and_then(|g| g.params));
        let entry = FrameLog { win: f.win, gt: gt.as_ref(), objective: &cfg.fit.objective, frame: f.step as i64, init: f.init };
        logger.begin_frame(&entry).map_err(|e| log_err.lock().map(|mut g| g.get_or_insert(e.to_string()).clone())).ok().flatten()
    };
    let job = refine::Refine { model: &model, seq: &seq, events: &events, cfg: &cfg, passes: a.passes.into(), learned: learned.as_deref() };
    let results = job.run(&preds, &hook_for, &|| bar.inc(1))?;
    if let Ok(Some(e)) = log_err.into_inner() {
        bail!("logging to Rerun: {e}");
    }
    let mut refined = preds.clone();
    let mut rows = vec![];
    for ((p, r), out) in preds.iter().zip(&results).zip(refined.iter_mut()) {
        out.params = r.params;
        let gt = p.frame.and_then(|id| gt_keypoints(&model, &seq, id));
        let kp = |q: &hand_model::HandParams| model.forward(q).keypoints(KeypointOrder::OpenPose);
        let m = |q: &hand_model::HandParams| gt.and_then(|g| mpjpe_mm(&kp(q), &g, 0, RootInMean::Include).ok());
        let pa = |q: &hand_model::HandParams| gt.and_then(|g| pa_mpjpe_mm(&kp(q), &g).ok());
        rows.push(Row {
            frame: p.frame,
            t_us: r.t_us,
            events: r.events,
            iterations: r.iterations,
            ms: r.ms,
            before_mpjpe_mm: m(&p.params),
            after_mpjpe_mm: m(&r.params),
            before_pa_mpjpe_mm: pa(&p.params),
            after_pa_mpjpe_mm: pa(&r.params),
        });
    }
    rows.sort_by_key(|r| r.t_us);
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
