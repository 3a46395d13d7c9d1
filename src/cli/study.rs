//! `evhandfit study noise | losses | flow | merge`: the paper's fitting studies. Each run keeps
//! its finished samples in `DIR/<study>.jsonl` (resumed by rerunning the same command),
//! `--shard i/N` runs every N-th sample, `study merge` joins shards, and the tables are written
//! as Markdown, CSV, JSON and (σ studies) a PNG plot.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use evhandfit::study::flow::{self as flow_study, FlowStudyConfig, Scene};
use evhandfit::study::journal::{check_complete, Journal, Key, Shard};
use evhandfit::study::noise::{self, NoiseConfig, Source};
use evhandfit::study::plot::{line_plot, Series};
use evhandfit::study::{pending, Unit};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;

use super::common::write_atomic;
use super::model::ModelArgs;

#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// The σ-noise ablation: perturbed outer frames of triples, fitted by each row's objective.
    Noise(NoiseArgs),
    /// The loss ablation on the noise protocol: all terms, without CM, without edge, without
    /// smooth (the paper's weights with Adam, ours with the trust region).
    Losses(NoiseArgs),
    /// Mesh vs linear vs vertex flow: contrast at the ground truth and the CM fit, per scene type.
    Flow(FlowArgs),
    /// Joins the folders of sharded runs of one study into one table.
    Merge(MergeArgs),
}

/// What every study run takes.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Output folder: the tables and the run's records (rerun the same command to resume).
    #[arg(long)]
    pub out: PathBuf,
    /// Only samples i, i + N, … (0-based `i/N`, e.g. a Slurm array index); `study merge` joins.
    #[arg(long)]
    pub shard: Option<String>,
    /// Discard earlier records in the folder and overwrite its tables.
    #[arg(long)]
    pub force: bool,
    /// Print the table as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct NoiseArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Noise levels, comma-separated (default: the paper's five; `losses`: 0.16,0.24,0.32).
    #[arg(long, value_delimiter = ',')]
    pub sigmas: Option<Vec<f64>>,
    /// Triples per σ (default 65; `losses`: 32).
    #[arg(long)]
    pub samples: Option<usize>,
    /// Seed of the sequences and the noise.
    #[arg(long, default_value_t = 8840)]
    pub seed: u64,
    /// Speed of the simulated random motion (1: normal; 0.5: half speed).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// EvRealHands-style folders to take the triples from (consecutive annotated frames)
    /// instead of simulating.
    #[arg(long, num_args = 1..)]
    pub sequences: Vec<PathBuf>,
    /// Leave out the FlowNet row (`noise`; it is in by default in builds with `flownet`).
    #[arg(long)]
    pub no_flownet: bool,
    /// Add the keypoint rows (`noise`): ours with the keypoint network's keypoints of each
    /// window as a second term (λ_kp, `--lambda-keypoints`), one window and both windows.
    #[arg(long)]
    pub keypoints: bool,
    /// λ_kp of the keypoint rows (default 1, as `track --keypoints`; implies `--keypoints`).
    #[arg(long)]
    pub lambda_keypoints: Option<f64>,
    /// Keypoint network weights for those rows (default: the shipped ones; implies `--keypoints`).
    #[arg(long)]
    pub keynet_weights: Option<PathBuf>,
    /// Add the diagnostic row: the paper's IWE-to-vertex objective minimised by the trust region
    /// (`noise`; about 4 extra minutes at the defaults).
    #[arg(long)]
    pub extra_rows: bool,
    /// λ of the motion prior in our rows (default: 10 from the perturbed start, the `fit` preset; 0.1 from φ₀, the `events` preset).
    #[arg(long)]
    pub lambda_smooth: Option<f64>,
    /// Per-group multipliers of our rows' motion prior: translation,rotation,articulation,shape.
    #[arg(long, value_delimiter = ',')]
    pub smooth_scale: Option<Vec<f64>>,
    /// Our rows' trust-region smallest radius (default 0.001; 0.05: about half the iterations).
    #[arg(long)]
    pub tr_min_radius: Option<f64>,
    /// Our rows' trust region without the self-scaling of its curvature estimate (plain BFGS updates).
    #[arg(long)]
    pub tr_no_self_scaling: bool,
    /// Our rows' event cap per window (default: the `fit` preset's 10 000).
    #[arg(long)]
    pub event_cap: Option<usize>,
    /// Our rows' events warped from a seeded position within their pixel (sub-pixel dither).
    #[arg(long)]
    pub dither: bool,
    /// Our rows' CM term voted into cells of s × s pixels (a smoother contrast).
    #[arg(long)]
    pub iwe_scale: Option<usize>,
    /// Our rows' focus measure: variance, normalized-variance or gradient-magnitude.
    #[arg(long)]
    pub focus: Option<String>,
    /// Keep only the rows whose name contains one of these (comma-separated; the baselines are
    /// always kept), e.g. `--rows "ours:"`.
    #[arg(long, value_delimiter = ',')]
    pub rows: Vec<String>,
    /// FlowNet weights for that row (default: the shipped ones).
    #[arg(long)]
    pub flownet_weights: Option<PathBuf>,
    #[command(flatten)]
    pub model: ModelArgs,
}

#[derive(Debug, Args)]
pub struct FlowArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Scene types, comma-separated (fixed, rotation, translation, random, fast).
    #[arg(long, value_delimiter = ',', default_values_t = ["fixed".to_string(), "rotation".into(), "translation".into(), "random".into(), "fast".into()])]
    pub scenes: Vec<String>,
    /// Windows per scene type.
    #[arg(long, default_value_t = 24)]
    pub samples: usize,
    /// Noise of the fits' starts.
    #[arg(long, default_value_t = 0.16)]
    pub sigma: f64,
    /// Seed of the simulations and the noise.
    #[arg(long, default_value_t = 8841)]
    pub seed: u64,
    /// λ of the fit's motion prior (default: the `fit` preset's 10).
    #[arg(long)]
    pub lambda_smooth: Option<f64>,
    /// Per-group multipliers of the fit's motion prior: translation,rotation,articulation,shape.
    #[arg(long, value_delimiter = ',')]
    pub smooth_scale: Option<Vec<f64>>,
    /// The fit's trust-region smallest radius (default 0.001; 0.05: about half the iterations).
    #[arg(long)]
    pub tr_min_radius: Option<f64>,
    /// The fit's trust region without the self-scaling of its curvature estimate (plain BFGS updates).
    #[arg(long)]
    pub tr_no_self_scaling: bool,
    /// The fit's event cap per window (default: the `fit` preset's 10 000).
    #[arg(long)]
    pub event_cap: Option<usize>,
    /// The fit's events warped from a seeded position within their pixel (sub-pixel dither).
    #[arg(long)]
    pub dither: bool,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shards' output folders.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Folder of the merged tables.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite its tables.
    #[arg(long)]
    pub force: bool,
}

pub fn run(c: StudyCommand) -> Result<()> {
    match c {
        StudyCommand::Noise(a) => run_noise(&a, "noise"),
        StudyCommand::Losses(a) => run_noise(&a, "losses"),
        StudyCommand::Flow(a) => run_flow(&a),
        StudyCommand::Merge(a) => run_merge(&a),
    }
}

fn shard_of(r: &RunArgs) -> Result<Shard> {
    match &r.shard {
        None => Ok(Shard::ALL),
        Some(s) => {
            let (i, n) = super::track::parse_shard(s)?;
            Ok(Shard::new(i, n)?)
        }
    }
}

fn bar(len: usize, hidden: bool) -> ProgressBar {
    let b = if hidden { ProgressBar::hidden() } else { ProgressBar::new(len as u64) };
    b.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} fits [{elapsed}<{eta}]").unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// A run's wall-time summary line.
fn timing(wall: f64, kept: usize, ran: usize, shard: Shard) -> String {
    let sh = if shard == Shard::ALL { String::new() } else { format!(" (shard {}/{})", shard.index, shard.count) };
    let kept = if kept > 0 { format!(", {kept} finished samples kept from an earlier run") } else { String::new() };
    format!("wall time {wall:.0} s for {ran} samples on {} threads{sh}{kept}", rayon::current_num_threads())
}

fn noise_config(a: &NoiseArgs, study: &str) -> Result<NoiseConfig> {
    let losses = study == "losses";
    let mut cfg = NoiseConfig {
        sigmas: a.sigmas.clone().unwrap_or_else(|| if losses { vec![0.16, 0.24, 0.32] } else { NoiseConfig::default().sigmas }),
        samples: a.samples.unwrap_or(if losses { 32 } else { 65 }),
        seed: a.seed,
        speed: a.speed,
        rows: if losses { noise::loss_rows() } else { noise::default_rows() },
        source: if a.sequences.is_empty() { Source::Simulated } else { Source::Sequences(a.sequences.clone()) },
        ..NoiseConfig::default()
    };
    if !losses && !a.no_flownet && cfg!(feature = "flownet") {
        cfg.rows.push(noise::flownet_row());
    }
    if !losses && (a.keypoints || a.lambda_keypoints.is_some() || a.keynet_weights.is_some()) {
        let mut rows = noise::keypoint_rows();
        if let Some(l) = a.lambda_keypoints {
            if !(l.is_finite() && l >= 0.0) {
                bail!("--lambda-keypoints must be finite and ≥ 0 (got {l})");
            }
            for r in &mut rows {
                r.fit.objective.lambda_keypoints = l;
                r.name += &format!(" [λ_kp {l}]");
            }
        }
        cfg.rows.extend(rows);
    }
    if !losses && a.extra_rows {
        let at = cfg.rows.iter().position(|r| r.kind == noise::RowKind::Ours).unwrap_or(cfg.rows.len());
        cfg.rows.insert(at, noise::paper_objective_trust_region_row());
    }
    if let Some(l) = a.lambda_smooth {
        if !(l.is_finite() && l >= 0.0) {
            bail!("--lambda-smooth must be finite and ≥ 0 (got {l})");
        }
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.lambda_smooth = l;
            r.name += &format!(" [λ_smooth {l}]");
        }
    }
    if let Some(v) = &a.smooth_scale {
        let g = super::common::group_scale(v)?;
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.smooth_scale = g;
            r.name += &format!(" [prior × {g:?}]");
        }
    }
    if let Some(m) = a.tr_min_radius {
        let m = min_radius(m)?;
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.tr_min_radius = m;
            r.name += &format!(" [radius ≥ {m}]");
        }
    }
    if a.tr_no_self_scaling {
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.tr_self_scaling = false;
            r.name += " [unscaled curvature]";
        }
    }
    if let Some(n) = a.event_cap {
        let n = event_cap(n)?;
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.event_cap = n;
            r.name += &format!(" [≤ {n} events]");
        }
    }
    if a.dither {
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.dither = true;
            r.name += " [dither]";
        }
    }
    if let Some(k) = a.iwe_scale {
        if !(1..=16).contains(&k) {
            bail!("--iwe-scale must be 1–16 (got {k})");
        }
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.iwe_scale = k;
            r.name += &format!(" [{k}×{k} IWE cells]");
        }
    }
    if let Some(f) = &a.focus {
        let focus = match f.as_str() {
            "variance" => evhandfit::iwe::Focus::Variance,
            "normalized-variance" | "normalised-variance" => evhandfit::iwe::Focus::NormalizedVariance,
            "gradient-magnitude" => evhandfit::iwe::Focus::GradientMagnitude,
            other => bail!("unknown focus {other:?} (variance, normalized-variance, gradient-magnitude)"),
        };
        for r in cfg.rows.iter_mut().filter(|r| r.name.starts_with("ours")) {
            r.fit.objective.focus = focus;
            r.name += &format!(" [{f}]");
        }
    }
    if !a.rows.is_empty() {
        cfg.rows.retain(|r| r.kind == noise::RowKind::Baseline || a.rows.iter().any(|k| r.name.contains(k.as_str())));
    }
    if cfg.samples == 0 || cfg.sigmas.is_empty() {
        bail!("need at least one sample and one σ");
    }
    if !(cfg.speed.is_finite() && cfg.speed > 0.0) {
        bail!("--speed must be finite and > 0 (got {})", cfg.speed);
    }
    if let Some(s) = cfg.sigmas.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        bail!("σ must be finite and ≥ 0 (got {s})");
    }
    Ok(cfg)
}

#[cfg(feature = "flownet")]
fn flownet<'a>(weights: Option<&Path>, model: &'a hand_model::HandModel) -> Result<Box<noise::Initialiser<'a>>> {
    let net = super::common::load_flownet(weights)?;
    let track = evhandfit::track::TrackConfig::default();
    let (flow_cfg, init_cfg) = (track.fit.objective.flow_config(), track.flownet);
    Ok(Box::new(move |cam, w, t0, t1, p0| {
        let win = evhandfit::window::FitWindow::uncapped(model, cam, *w, (t0, t1), p0);
        net.initialise(&win, &flow_cfg, &init_cfg).map(|r| r.params).map_err(|e| e.to_string())
    }))
}

#[cfg(not(feature = "flownet"))]
fn flownet<'a>(_weights: Option<&Path>, _model: &'a hand_model::HandModel) -> Result<Box<noise::Initialiser<'a>>> {
    bail!("the FlowNet row needs a build with the `flownet` feature (or pass --no-flownet)")
}

/// The keypoint rows' detector: the network in the crop around the pose's projected hand,
/// widened as `track --keypoints` widens it.
#[cfg(feature = "flownet")]
fn keynet<'a>(weights: Option<&Path>, model: &'a hand_model::HandModel) -> Result<Box<noise::KeypointDetector<'a>>> {
    let net = super::common::load_keynet(weights)?;
    let widen = evhandfit::track::TrackConfig::default().detect_widen;
    Ok(Box::new(move |cam, w, span, p| net.detect_around(model, cam, w, span, p, widen).map_err(|e| e.to_string())))
}

#[cfg(not(feature = "flownet"))]
fn keynet<'a>(_weights: Option<&Path>, _model: &'a hand_model::HandModel) -> Result<Box<noise::KeypointDetector<'a>>> {
    bail!("the keypoint rows (--keypoints) need a build with the `flownet` feature")
}

fn run_noise(a: &NoiseArgs, study: &str) -> Result<()> {
    let cfg = noise_config(a, study)?;
    let shard = shard_of(&a.run)?;
    let model = a.model.load()?;
    let learned =
        if cfg.rows.iter().any(|r| r.start == noise::Start::FlowNet) { Some(flownet(a.flownet_weights.as_deref(), &model)?) } else { None };
    let detector = if cfg.rows.iter().any(|r| r.keypoints) { Some(keynet(a.keynet_weights.as_deref(), &model)?) } else { None };
    let nets = noise::Networks { initialiser: learned.as_deref(), detector: detector.as_deref() };
    let journal = Journal::open(&a.run.out, study, &cfg, a.run.force)?;
    let (keys, units) = (cfg.keys(), noise::units(&cfg));
    let kept = journal.done().len();
    let todo = pending(&journal, &keys, &units, shard);
    let jobs: usize = todo.iter().map(|u| u.keys.len()).sum();
    let b = bar(jobs, a.run.json);
    let t = Instant::now();
    let new = noise::run(&model, &cfg, &journal, todo, nets, &|| b.inc(1))?;
    b.finish_and_clear();
    let wall = t.elapsed().as_secs_f64();
    let records = journal.finish(new);
    let line = timing(wall, kept, jobs, shard);
    write_noise(
        &a.run.out,
        study,
        &cfg,
        &records,
        &Tables { timing: &line, wall, complete_expected: shard == Shard::ALL, json: a.run.json },
    )
}

/// How a study's tables are written: the run's timing line and wall time, whether every sample
/// must be there (a whole run or a merge; a shard may hold part), whether to print the JSON.
struct Tables<'a> {
    timing: &'a str,
    wall: f64,
    complete_expected: bool,
    json: bool,
}

/// The noise (or losses) tables of `records`: `<study>.md`, `.csv`, `.json`, `.png`.
fn write_noise(out: &Path, study: &str, cfg: &NoiseConfig, records: &BTreeMap<Key, noise::SampleResult>, t: &Tables<'_>) -> Result<()> {
    let Tables { timing, wall, complete_expected, json } = *t;
    let complete = check_complete(records, &cfg.groups(), &cfg.rows.iter().map(|r| r.name.clone()).collect::<Vec<_>>(), cfg.samples);
    if complete_expected {
        complete.as_ref().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let cells = noise::cells(cfg, records);
    let source = match &cfg.source {
        Source::Simulated => {
            format!(
                "simulated random-motion triples at speed {}, seed {}, {:.2} ms windows",
                cfg.speed,
                cfg.seed,
                cfg.window_us as f64 * 1e-3
            )
        }
        Source::Sequences(d) => format!("triples of consecutive annotated frames from {} folder(s), noise seed {}", d.len(), cfg.seed),
    };
    let partial = if complete.is_err() { " — partial (a shard's samples only; `evhandfit study merge` joins the shards)" } else { "" };
    let md = format!("{}\n{} {source} per σ; {timing}{partial}.\n", noise::markdown(&cells, &cfg.rows), cfg.samples);
    let mut csv =
        String::from("row,sigma,samples,initial_mpjpe_mm,start_mpjpe_mm,delta_mpjpe_mm,pa_mpjpe_after_mm,iterations,seconds_per_sample\n");
    for c in &cells {
        csv += &format!(
            "\"{}\",{},{},{},{},{},{},{},{}\n",
            c.row, c.sigma, c.samples, c.initial_mm, c.start_mm, c.delta_mm, c.pa_after_mm, c.iterations, c.seconds
        );
    }
    let doc = serde_json::json!({"config": cfg, "cells": cells, "wall_seconds": wall, "complete": complete.is_ok()});
    let mut series: Vec<Series> = cfg
        .rows
        .iter()
        .map(|r| Series { name: r.name.clone(), points: cells.iter().filter(|c| c.row == r.name).map(|c| (c.sigma, c.delta_mm)).collect() })
        .collect();
    if study == "noise" {
        // The paper's published rows, at the σ this run has.
        let at = |k: usize| noise::PAPER_TABLE.iter().filter(|r| cfg.sigmas.contains(&r[0])).map(|r| (r[0], r[k])).collect::<Vec<_>>();
        for (name, k) in [("published (EvRealHands): IWE-to-vertex", 2), ("published (EvRealHands): vertex-to-event", 3)] {
            if !at(k).is_empty() {
                series.push(Series { name: name.into(), points: at(k) });
            }
        }
    }
    let title = if study == "losses" { "Loss ablation: ΔMPJPE against σ" } else { "ΔMPJPE against σ (after − before fitting)" };
    let png = line_plot(&series, title, "σ", "ΔMPJPE (mm)", 900, 560).map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    write_atomic(&out.join(format!("{study}.png")), &png.to_png().map_err(|e| anyhow::anyhow!("plot: {e}"))?, true)?;
    write_tables(out, study, &md, &csv, &doc, json)
}

/// `<study>.json`, `.csv` and `.md` (the Markdown last: its presence marks a finished table),
/// and the table (or the JSON) on stdout.
fn write_tables(out: &Path, study: &str, md: &str, csv: &str, doc: &serde_json::Value, json: bool) -> Result<()> {
    write_atomic(&out.join(format!("{study}.json")), &serde_json::to_vec_pretty(doc)?, true)?;
    write_atomic(&out.join(format!("{study}.csv")), csv.as_bytes(), true)?;
    write_atomic(&out.join(format!("{study}.md")), md.as_bytes(), true)?;
    if json {
        println!("{}", serde_json::to_string_pretty(doc)?);
    } else {
        print!("{md}");
    }
    Ok(())
}

fn run_flow(a: &FlowArgs) -> Result<()> {
    let scenes = a
        .scenes
        .iter()
        .map(|s| match s.trim() {
            "fixed" => Ok(Scene::Fixed),
            "rotation" => Ok(Scene::Rotation),
            "translation" => Ok(Scene::Translation),
            "random" => Ok(Scene::Random),
            "fast" | "fast-random" => Ok(Scene::Fast),
            other => bail!("unknown scene type {other:?} (fixed, rotation, translation, random, fast)"),
        })
        .collect::<Result<Vec<_>>>()?;
    if a.samples == 0 || scenes.is_empty() {
        bail!("need at least one window and one scene type");
    }
    if !(a.sigma.is_finite() && a.sigma >= 0.0) {
        bail!("σ must be finite and ≥ 0 (got {})", a.sigma);
    }
    let mut cfg = FlowStudyConfig { scenes, samples: a.samples, sigma: a.sigma, seed: a.seed, ..FlowStudyConfig::default() };
    if let Some(l) = a.lambda_smooth {
        if !(l.is_finite() && l >= 0.0) {
            bail!("--lambda-smooth must be finite and ≥ 0 (got {l})");
        }
        cfg.fit.objective.lambda_smooth = l;
    }
    if let Some(v) = &a.smooth_scale {
        cfg.fit.objective.smooth_scale = super::common::group_scale(v)?;
    }
    if let Some(m) = a.tr_min_radius {
        cfg.fit.tr_min_radius = min_radius(m)?;
    }
    cfg.fit.tr_self_scaling &= !a.tr_no_self_scaling;
    if let Some(n) = a.event_cap {
        cfg.fit.objective.event_cap = event_cap(n)?;
    }
    cfg.fit.objective.dither |= a.dither;
    let shard = shard_of(&a.run)?;
    let model = hand_model::builtin::load()?;
    let journal = Journal::open(&a.run.out, "flow", &cfg, a.run.force)?;
    let kept = journal.done().len();
    let todo: Vec<Unit> = pending(&journal, &cfg.keys(), &flow_study::units(&cfg), shard);
    let jobs: usize = todo.iter().map(|u| u.keys.len()).sum();
    let b = bar(jobs, a.run.json);
    let t = Instant::now();
    let new = flow_study::run(&model, &cfg, &journal, todo, &|| b.inc(1))?;
    b.finish_and_clear();
    let wall = t.elapsed().as_secs_f64();
    let records = journal.finish(new);
    let line = timing(wall, kept, jobs, shard);
    write_flow(&a.run.out, &cfg, &records, &Tables { timing: &line, wall, complete_expected: shard == Shard::ALL, json: a.run.json })
}

fn write_flow(out: &Path, cfg: &FlowStudyConfig, records: &BTreeMap<Key, flow_study::FlowResult>, t: &Tables<'_>) -> Result<()> {
    let Tables { timing, wall, complete_expected, json } = *t;
    let groups: Vec<String> = cfg.scenes.iter().map(|s| s.name().to_string()).collect();
    let rows: Vec<String> = cfg.flows.iter().map(|f| f.name().to_string()).collect();
    let complete = check_complete(records, &groups, &rows, cfg.samples);
    if complete_expected {
        complete.as_ref().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let cells = flow_study::cells(cfg, records);
    let partial = if complete.is_err() { " — partial (a shard's samples only; `evhandfit study merge` joins the shards)" } else { "" };
    let md = format!(
        "{}\n{} simulated {:.2} ms windows per scene type, seed {}, fits from σ = {} starts (motion prior λ {}, group multipliers {:?}); {timing}{partial}.\n",
        flow_study::markdown(&cells, &cfg.flows),
        cfg.samples,
        cfg.window_us as f64 * 1e-3,
        cfg.seed,
        cfg.sigma,
        cfg.fit.objective.lambda_smooth,
        cfg.fit.objective.smooth_scale
    );
    let mut csv = String::from(
        "scene,flow,windows,contrast_gt,contrast_zero_flow,start_mpjpe_mm,after_mpjpe_mm,pa_mpjpe_after_mm,iterations,seconds\n",
    );
    for c in &cells {
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            c.scene, c.flow, c.samples, c.contrast_gt, c.contrast_zero, c.start_mm, c.after_mm, c.pa_after_mm, c.iterations, c.seconds
        );
    }
    let doc = serde_json::json!({"config": cfg, "cells": cells, "wall_seconds": wall, "complete": complete.is_ok()});
    write_tables(out, "flow", &md, &csv, &doc, json)
}

/// The wall times recorded in the inputs' `<study>.json`, summed.
fn wall_of(dirs: &[PathBuf], study: &str) -> f64 {
    dirs.iter()
        .filter_map(|d| std::fs::read_to_string(d.join(format!("{study}.json"))).ok())
        .filter_map(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .filter_map(|v| v.get("wall_seconds").and_then(serde_json::Value::as_f64))
        .sum()
}

fn run_merge(a: &MergeArgs) -> Result<()> {
    let study = ["noise", "losses", "flow"]
        .into_iter()
        .find(|s| a.inputs[0].join(format!("{s}.settings.json")).exists())
        .with_context(|| format!("{}: no study records (noise/losses/flow.settings.json)", a.inputs[0].display()))?;
    for d in &a.inputs {
        if d.canonicalize().ok() == a.out.canonicalize().ok() {
            bail!("{} is an input; choose another output", a.out.display());
        }
    }
    if a.out.join(format!("{study}.md")).exists() && !a.force {
        bail!("{} exists (pass --force to overwrite)", a.out.join(format!("{study}.md")).display());
    }
    let wall = wall_of(&a.inputs, study);
    let line = format!("merged from {} shard folders; their wall times sum to {wall:.0} s", a.inputs.len());
    if study == "flow" {
        let (settings, records) = Journal::<flow_study::FlowResult>::merge(&a.inputs, study)?;
        let cfg: FlowStudyConfig = serde_json::from_value(settings.clone()).context("the settings of a flow study")?;
        save_merged(&a.out, study, &settings, &records)?;
        write_flow(&a.out, &cfg, &records, &Tables { timing: &line, wall, complete_expected: true, json: false })
    } else {
        let (settings, records) = Journal::<noise::SampleResult>::merge(&a.inputs, study)?;
        let cfg: NoiseConfig = serde_json::from_value(settings.clone()).context("the settings of a noise study")?;
        save_merged(&a.out, study, &settings, &records)?;
        write_noise(&a.out, study, &cfg, &records, &Tables { timing: &line, wall, complete_expected: true, json: false })
    }
}

/// The merged records as a journal of their own (the merged folder can be merged again).
fn save_merged<R: serde::Serialize + Clone>(
    out: &Path,
    study: &str,
    settings: &serde_json::Value,
    records: &BTreeMap<Key, R>,
) -> Result<()> {
    let mut lines = String::new();
    for ((group, row, sample), result) in records {
        let rec = evhandfit::study::journal::Record { group: group.clone(), row: row.clone(), sample: *sample, result: result.clone() };
        lines += &serde_json::to_string(&rec)?;
        lines.push('\n');
    }
    write_atomic(&out.join(format!("{study}.settings.json")), &serde_json::to_vec_pretty(settings)?, true)?;
    write_atomic(&out.join(format!("{study}.jsonl")), lines.as_bytes(), true)
}

/// A trust-region smallest radius from a flag: finite and > 0.
fn min_radius(m: f64) -> Result<f64> {
    if !(m.is_finite() && m > 0.0) {
        bail!("--tr-min-radius must be finite and > 0 (got {m})");
    }
    Ok(m)
}

/// An event cap from a flag: at least one event.
fn event_cap(n: usize) -> Result<usize> {
    if n == 0 {
        bail!("--event-cap must be at least 1");
    }
    Ok(n)
}
