//! `evhandfit fit`: one window of a sequence (annotation N − 1 → N), φ₀ = frame N − 1's
//! ground truth (or `--params-prev`), from a start (`--start`): the ground truth perturbed by the
//! paper's noise protocol, or a parameters file. Prints the terms and, with ground truth, the
//! MPJPE before and after; writes the result (parameters, terms, trace, uncertainty) as JSON.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::dataset::Sequence;
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::solve::{fit_window_with, perturb};
use evhandfit::window::FitWindow;
use hand_model::{HandParams, KeypointOrder};

use super::common::{check_not_input, write_atomic, SolveArgs, VizArgs};
use super::logging::{FrameLog, Logger};
use super::model::ParamsFile;

#[derive(Debug, Args)]
pub struct FitArgs {
    /// The sequence folder.
    #[arg(long)]
    pub sequence: PathBuf,
    /// Annotation id N: the window runs from frame N − 1 to frame N.
    #[arg(long)]
    pub frame: usize,
    /// Start: `perturb:SIGMA` (ground truth + the paper's noise, default `perturb:0.16`), `gt`,
    /// `flownet` (the FlowNet initialiser from φ₀), or a parameters JSON file.
    #[arg(long, default_value = "perturb:0.16")]
    pub start: String,
    /// Seed of the perturbation.
    #[arg(long, default_value_t = 8840)]
    pub seed: u64,
    /// φ₀ from a parameters file instead of frame N − 1's ground truth.
    #[arg(long)]
    pub params_prev: Option<PathBuf>,
    /// The result (JSON).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: super::model::ModelArgs,
    #[command(flatten)]
    pub solve: SolveArgs,
    #[command(flatten)]
    pub viz: VizArgs,
}

pub fn run(a: &FitArgs) -> Result<()> {
    a.solve.track_only("fit")?;
    let cfg = a.solve.track_config()?;
    if a.frame == 0 {
        bail!("--frame must be ≥ 1 (the window runs from frame N − 1 to N)");
    }
    if let Some(o) = &a.out {
        check_not_input(o, &[&a.sequence])?;
        if o.exists() && !a.force {
            bail!("{} exists (pass --force to overwrite)", o.display());
        }
    }
    let model = a.model.load()?;
    let (seq, events) = Sequence::load_with_events(&a.sequence).with_context(|| format!("loading {}", a.sequence.display()))?;
    let frame =
        |id: usize| seq.frames.iter().find(|f| f.id == id).with_context(|| format!("no annotation {id} in {}", a.sequence.display()));
    let (f0, f1) = (frame(a.frame - 1)?, frame(a.frame)?);
    let p0 = match &a.params_prev {
        Some(p) => ParamsFile::read(p)?.to_params(&model)?,
        None => f0.params.with_context(|| format!("frame {} has no MANO annotation; pass --params-prev", f0.id))?,
    };
    let gt = f1.params;
    let w = events.window(f0.t_us, f1.t_us);
    let init: HandParams = if a.start == "flownet" || cfg.init == evhandfit::track::InitKind::FlowNet {
        let f = super::common::learned_init(a.solve.flownet_weights.as_deref(), &model, &seq.camera, &cfg)?;
        f(&w, f0.t_us, f1.t_us, &p0).map_err(|e| anyhow::anyhow!("--start flownet: {e}"))?
    } else if let Some(s) = a.start.strip_prefix("perturb:") {
        let sigma: f64 = s.parse().with_context(|| format!("--start {}: bad σ", a.start))?;
        perturb(&gt.with_context(|| format!("--start perturb needs frame {}'s ground truth", f1.id))?, sigma, a.seed)
    } else if a.start == "gt" {
        gt.with_context(|| format!("frame {} has no ground truth", f1.id))?
    } else {
        ParamsFile::read(&PathBuf::from(&a.start))?.to_params(&model)?
    };
    if w.len() < cfg.min_events {
        bail!("the window {}–{} µs has {} events (< {}): nothing to fit", f0.t_us, f1.t_us, w.len(), cfg.min_events);
    }
    let mut fcfg = cfg.fit.clone();
    fcfg.uncertainty = cfg.uncertainty;
    let logger = Logger::open(&a.viz, &model, &seq.camera)?;
    let win = FitWindow::new(&model, &seq.camera, w, (f0.t_us, f1.t_us), &p0, &fcfg.objective);
    let hook =
        logger.begin_frame(&FrameLog { win: &win, gt: gt.as_ref(), objective: &fcfg.objective, frame: a.frame as i64, init: &init })?;
    let r = fit_window_with(&win, &init, &fcfg, hook).map_err(|e| anyhow::anyhow!("{e}"))?;
    logger.flush()?;
    let gt_kp = f1.joints.or_else(|| gt.map(|g| model.forward(&g).keypoints(KeypointOrder::OpenPose)));
    let m = |p: &HandParams| {
        gt_kp.and_then(|g| mpjpe_mm(&model.forward(p).keypoints(KeypointOrder::OpenPose), &g, 0, RootInMean::Exclude).ok())
    };
    let (before, after) = (m(&init), m(&r.params));
    let doc = serde_json::json!({
        "frame": a.frame, "t0_us": f0.t_us, "t1_us": f1.t_us, "events": w.len(),
        "init": init.to_vec(), "params": r.params.to_vec(),
        "initial_terms": r.initial, "terms": r.terms,
        "mpjpe_before_mm": before, "mpjpe_after_mm": after,
        "iterations": r.iterations, "evaluations": r.evaluations, "seconds": r.seconds, "termination": r.termination,
        "uncertainty": r.uncertainty, "trace": r.trace,
    });
    if let Some(o) = &a.out {
        write_atomic(o, &serde_json::to_vec_pretty(&doc)?, a.force)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!("window {}–{} µs, {} events, {:?} solver", f0.t_us, f1.t_us, w.len(), fcfg.solver);
    println!(
        "objective {:.5} → {:.5} (cm {:.5} → {:.5}, edge {:.4} → {:.4}, smooth {:.5} → {:.5})",
        r.initial.total, r.terms.total, r.initial.cm, r.terms.cm, r.initial.edge, r.terms.edge, r.initial.smooth, r.terms.smooth
    );
    if let (Some(b), Some(af)) = (before, after) {
        println!("MPJPE {b:.2} → {af:.2} mm");
    }
    println!("{} iterations, {} evaluations, {:.1} ms ({})", r.iterations, r.evaluations, r.seconds * 1e3, r.termination);
    if let Some(u) = &r.uncertainty {
        let s: Vec<String> = u.keypoint_std_mm.iter().map(|x| format!("{x:.1}")).collect();
        println!("keypoint σ (mm, OpenPose order): {}", s.join(" "));
    }
    Ok(())
}
