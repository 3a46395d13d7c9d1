//! `evhandfit track`: fit whole sequences window by window, sequences in parallel (rayon),
//! results per sequence as JSON and CSV, metrics against ground truth where the folder has it.
//! Interrupted runs keep every finished frame (`<name>.partial.jsonl`, one line per frame,
//! flushed as it is finished) and resume after the last one.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::dataset::Sequence;
use evhandfit::predictions;
use evhandfit::track::{gt_keypoints, summarise, FrameResult, FrameStart, InitKind, Summary, TrackConfig, Tracker};
use hand_model::HandParams;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::common::{check_not_input, write_atomic, SolveArgs, VizArgs};
use super::logging::{FrameLog, Logger};

#[derive(Debug, Args)]
pub struct TrackArgs {
    /// Sequence folders (EvRealHands or simulated); repeatable.
    #[arg(long = "sequence")]
    pub sequences: Vec<PathBuf>,
    /// A folder whose sub-folders with an `annot.json` are the sequences.
    #[arg(long)]
    pub sequences_in: Option<PathBuf>,
    /// Output folder: `<name>.json`, `<name>.csv` per sequence.
    #[arg(long)]
    pub out: PathBuf,
    /// Predictions (JSON/CSV/npz, EvHandPose layout) for `--init external` and the start pose.
    #[arg(long)]
    pub predictions: Option<PathBuf>,
    /// Only this shard of the sequences, `i/N` (0-based), e.g. a Slurm array index.
    #[arg(long)]
    pub shard: Option<String>,
    /// Overwrite finished outputs and ignore partial ones.
    #[arg(long)]
    pub force: bool,
    /// Print the summaries as JSON.
    #[arg(long)]
    pub json: bool,
    /// Start from the keypoint network's estimate of the busiest of the first windows (its
    /// keypoints lifted to 3-D; `[lift]` in docs/CONFIG.md) even where the folder has a MANO
    /// annotation or predictions; without either this is the start anyway.
    #[arg(long)]
    pub auto_start: bool,
    /// The keypoint term on the annotation's own keypoints, projected, with Gaussian noise of
    /// this σ (px) and that σ: what the term gives with a detector of known accuracy (needs
    /// 3-D annotations at the window ends; replaces `--keypoints`' network).
    #[arg(long)]
    pub oracle_keypoints: Option<f64>,
    /// With `--oracle-keypoints`: also the root-relative depths, with noise of this σ (mm).
    #[arg(long)]
    pub oracle_depth: Option<f64>,
    #[command(flatten)]
    pub model: super::model::ModelArgs,
    #[command(flatten)]
    pub solve: SolveArgs,
    #[command(flatten)]
    pub viz: VizArgs,
}

/// A sequence's output file.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct SequenceOutput {
    pub sequence: String,
    /// EvRealHands' `scene` and `motion_type` (empty when the folder has none).
    #[serde(default)]
    pub scene: String,
    #[serde(default)]
    pub motion_type: String,
    /// EvRealHands' `gesture_type` (`fixed`, `random`; empty when the folder has none).
    #[serde(default)]
    pub gesture_type: String,
    pub config: TrackConfig,
    pub frames: Vec<FrameResult>,
    pub summary: Option<Summary>,
}

impl SequenceOutput {
    /// The group of the paper's tables: `fast` for fast-motion sequences, otherwise
    /// `{scene}_{gesture_type}` (`normal_fixed`, `flash_random`, …), as the reference's
    /// evaluation pools them.
    pub fn group(&self) -> String {
        if self.motion_type == "fast" {
            "fast".into()
        } else {
            format!("{}_{}", self.scene, self.gesture_type)
        }
    }
}

/// `i/N` → (i, N).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let (i, n) = s.split_once('/').with_context(|| format!("--shard {s:?}: expected i/N"))?;
    let (i, n): (usize, usize) =
        (i.trim().parse().with_context(|| format!("--shard {s:?}"))?, n.trim().parse().with_context(|| format!("--shard {s:?}"))?);
    if n == 0 || i >= n {
        bail!("--shard {s:?}: need 0 ≤ i < N");
    }
    Ok((i, n))
}

fn sequence_list(a: &TrackArgs) -> Result<Vec<PathBuf>> {
    let mut seqs = a.sequences.clone();
    if let Some(root) = &a.sequences_in {
        let mut sub: Vec<PathBuf> = std::fs::read_dir(root)
            .with_context(|| format!("reading {}", root.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("annot.json").is_file())
            .collect();
        sub.sort();
        seqs.extend(sub);
    }
    if seqs.is_empty() {
        bail!("no sequences: pass --sequence DIR or --sequences-in ROOT");
    }
    for s in &seqs {
        if !s.join("annot.json").is_file() {
            bail!("{}: not a sequence folder (no annot.json)", s.display());
        }
    }
    if let Some(sh) = &a.shard {
        let (i, n) = parse_shard(sh)?;
        seqs = seqs.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, s)| s).collect();
    }
    Ok(seqs)
}

fn name_of(dir: &Path) -> String {
    dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "sequence".into())
}

/// The CSV table of a sequence's frames.
fn csv(frames: &[FrameResult]) -> String {
    let mut s = String::from(
        "frame,t0_us,t1_us,annotation,events,iterations,ms,total,cm,edge,smooth,mpjpe_mm,pa_mpjpe_mm,mpjpe_2d_px,init_mpjpe_mm,camera_mm,camera_2d_px,hold_mpjpe_mm,hold_camera_mm,palm_deg,hold_palm_deg,status",
    );
    for k in 0..61 {
        s.push_str(&format!(",phi{k}"));
    }
    for k in 0..21 {
        s.push_str(&format!(",kp{k}_x,kp{k}_y,kp{k}_z"));
    }
    s.push('\n');
    for f in frames {
        let t = f.terms.as_ref();
        let m = f.metrics.as_ref();
        let opt = |v: Option<f64>| v.map(|x| format!("{x:?}")).unwrap_or_default();
        s.push_str(&format!(
            "{},{},{},{},{},{},{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"",
            f.frame,
            f.t0,
            f.t1,
            f.annotation.map(|a| a.to_string()).unwrap_or_default(),
            f.events,
            f.iterations,
            f.seconds * 1e3,
            opt(t.map(|t| t.total)),
            opt(t.map(|t| t.cm)),
            opt(t.map(|t| t.edge)),
            opt(t.map(|t| t.smooth)),
            opt(m.map(|m| m.mpjpe_mm)),
            opt(m.map(|m| m.pa_mpjpe_mm)),
            opt(m.map(|m| m.mpjpe_2d_px)),
            opt(m.map(|m| m.init_mpjpe_mm)),
            opt(m.map(|m| m.camera_mm)),
            opt(m.map(|m| m.camera_2d_px)),
            opt(m.map(|m| m.hold_mpjpe_mm)),
            opt(m.map(|m| m.hold_camera_mm)),
            opt(m.map(|m| m.palm_deg)),
            opt(m.map(|m| m.hold_palm_deg)),
            f.status.replace('"', "'")
        ));
        for x in &f.params {
            s.push_str(&format!(",{x:?}"));
        }
        for k in &f.keypoints {
            s.push_str(&format!(",{:?},{:?},{:?}", k[0], k[1], k[2]));
        }
        s.push('\n');
    }
    s
}

fn run_one(dir: &Path, a: &TrackArgs, cfg: &TrackConfig, logger: Option<&Logger>, bars: &MultiProgress) -> Result<Option<Summary>> {
    let model = a.model.load()?;
    let name = name_of(dir);
    let (json_out, csv_out, partial) =
        (a.out.join(format!("{name}.json")), a.out.join(format!("{name}.csv")), a.out.join(format!("{name}.partial.jsonl")));
    if json_out.exists() && !a.force {
        eprintln!("{name}: {} exists, skipped (--force to redo)", json_out.display());
        return Ok(None);
    }
    let (seq, events) = Sequence::load_with_events(dir).with_context(|| format!("loading {}", dir.display()))?;
    let preds = match &a.predictions {
        Some(p) => predictions::read_with_camera(p, Some(&seq.camera))?,
        None => vec![],
    };
    let pred_time =
        |p: &predictions::Prediction| p.t_us.or_else(|| p.frame.and_then(|id| seq.frames.iter().find(|f| f.id == id).map(|f| f.t_us)));
    let external = |t: i64| preds.iter().find(|p| pred_time(p).is_some_and(|pt| (pt - t).abs() <= 500)).map(|p| p.params);
    if cfg.init == InitKind::External && preds.is_empty() {
        bail!("--init external needs --predictions");
    }
    let learned = match cfg.init {
        InitKind::FlowNet => Some(super::common::learned_init(a.solve.flownet_weights.as_deref(), &model, &seq.camera, cfg)?),
        _ => None,
    };
    let no_start = seq.frames.iter().all(|f| f.params.is_none()) && preds.is_empty();
    let tools = if a.solve.keypoints || a.solve.keynet_weights.is_some() || a.auto_start || no_start {
        Some(super::common::keypoint_tools(a.solve.keynet_weights.as_deref(), &model, &seq.camera, (cfg.lift, cfg.detect_widen))?)
    } else {
        None
    };
    // The detector only with --keypoints (an automatic start alone does not add the term).
    let keypoints_on = a.solve.keypoints || a.solve.keynet_weights.is_some();
    let (mut detector, restart) = match &tools {
        Some((d, r)) => (keypoints_on.then_some(&**d), Some(&**r)),
        None => (None, None),
    };
    let oracle = a.oracle_keypoints.map(|sigma| oracle_detector(&model, &seq, sigma, a.oracle_depth));
    if let Some(o) = &oracle {
        detector = Some(&**o);
    }
    // Start: the first annotated frame with MANO parameters, else the first prediction, else
    // (or with --auto-start) the keypoint network's estimate of the first window.
    let given = match seq.frames.iter().find(|f| f.params.is_some()) {
        Some(f) => Some((f.params.unwrap_or_else(HandParams::zeros), f.t_us)),
        None => preds.iter().find_map(|p| Some((p.params, pred_time(p)?))),
    };
    let (start, start_us) = match given.filter(|_| !a.auto_start) {
        Some(s) => s,
        None => match restart {
            Some(r) => super::common::auto_start(r, &seq, &events, cfg)?,
            None => bail!("no start pose: no MANO annotation and no prediction"),
        },
    };
    // Resume.
    let done: Vec<FrameResult> = if partial.exists() && !a.force {
        let text = std::fs::read_to_string(&partial)?;
        text.lines().filter(|l| !l.trim().is_empty()).map_while(|l| serde_json::from_str(l).ok()).collect()
    } else {
        vec![]
    };
    std::fs::create_dir_all(&a.out)?;
    let mut log_file =
        std::fs::OpenOptions::new().create(true).write(true).append(!done.is_empty()).truncate(done.is_empty()).open(&partial)?;
    if !done.is_empty() {
        // Rewrite the readable prefix (drops a torn last line).
        log_file = std::fs::File::create(&partial)?;
        for f in &done {
            writeln!(log_file, "{}", serde_json::to_string(f)?)?;
        }
        eprintln!("{name}: resuming after {} finished frames", done.len());
    }
    let last = events.t.last().copied().unwrap_or(start_us);
    let total = evhandfit::track::window_ends(start_us, last, cfg).len() as u64;
    let bar = bars.add(ProgressBar::new(total));
    bar.set_style(
        ProgressStyle::with_template("{prefix:>12} {bar:30} {pos}/{len} frames {msg} [{elapsed}<{eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(name.clone());
    bar.set_position(done.len() as u64);
    let mut write_err = None;
    let mut log_err = None;
    let mut hook_for = |s: &FrameStart<'_>| -> Option<evhandfit::solve::IterationHook> {
        let lg = logger?;
        let gt = s.annotation.and_then(|id| seq.frames.iter().find(|g| g.id == id).and_then(|g| g.params));
        let entry = FrameLog { win: s.win, gt: gt.as_ref(), objective: &cfg.fit.objective, frame: s.frame as i64, init: s.init };
        lg.begin_frame(&entry).map_err(|e| log_err.get_or_insert(e)).ok().flatten()
    };
    let tracker =
        Tracker { model: &model, seq: &seq, events: &events, cfg, external: &external, learned: learned.as_deref(), detector, restart };
    let frames = tracker.run((&start, start_us), &done, &mut hook_for, &mut |f, _fit, _p0, _init| {
        if let Err(e) = serde_json::to_string(f)
            .map_err(anyhow::Error::from)
            .and_then(|l| Ok(writeln!(log_file, "{l}")?))
            .and_then(|_| Ok(log_file.flush()?))
        {
            write_err.get_or_insert(e);
        }
        bar.inc(1);
        if let Some(m) = &f.metrics {
            bar.set_message(format!("MPJPE {:.1} mm", m.mpjpe_mm));
        }
    })?;
    if let Some(e) = write_err {
        return Err(e.context(format!("{name}: writing results")));
    }
    if let Some(e) = log_err {
        return Err(e.context(format!("{name}: Rerun log")));
    }
    bar.finish();
    let summary = summarise(&frames, &|f| f.annotation.and_then(|id| gt_keypoints(&model, &seq, id)));
    let out = SequenceOutput {
        sequence: name.clone(),
        scene: seq.scene.clone(),
        motion_type: seq.motion_type.clone(),
        gesture_type: seq.gesture_type.clone(),
        config: cfg.clone(),
        frames,
        summary: summary.clone(),
    };
    write_atomic(&csv_out, csv(&out.frames).as_bytes(), true)?;
    write_atomic(&json_out, &serde_json::to_vec_pretty(&out)?, true)?;
    std::fs::remove_file(&partial).ok();
    Ok(summary)
}

pub fn run(a: &TrackArgs) -> Result<()> {
    let cfg = a.solve.track_config()?;
    let seqs = sequence_list(a)?;
    let inputs: Vec<&Path> = seqs.iter().map(PathBuf::as_path).chain(a.predictions.as_deref()).collect();
    check_not_input(&a.out, &inputs)?;
    let bars = MultiProgress::new();
    if a.json {
        bars.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    if a.viz.any() && cfg.lag.frames > 1 {
        bail!("Rerun logging shows each window's fit as it iterates: not with --lag {} (use --lag 1)", cfg.lag.frames);
    }
    let results: Vec<(String, Result<Option<Summary>>)> = if a.viz.any() {
        if seqs.len() != 1 {
            bail!("Rerun logging follows one sequence: pass one --sequence with --rerun-*");
        }
        let seq = Sequence::load(&seqs[0]).with_context(|| format!("loading {}", seqs[0].display()))?;
        let model = a.model.load()?;
        let logger = Logger::open(&a.viz, &model, &seq.camera)?;
        let r = run_one(&seqs[0], a, &cfg, Some(&logger), &bars);
        logger.flush()?;
        vec![(name_of(&seqs[0]), r)]
    } else {
        seqs.par_iter().map(|s| (name_of(s), run_one(s, a, &cfg, None, &bars))).collect()
    };
    let mut failed = 0;
    let mut all = vec![];
    for (name, r) in results {
        match r {
            Ok(Some(s)) => {
                if !a.json && s.frames > 0 {
                    println!(
                        "{name}: {} frames with ground truth, MPJPE {:.2} mm over 21 joints ({:.2} over 20; initialisers {:.2}; thirds {:.2} / {:.2} / {:.2}), camera-frame keypoints {:.2} mm, {:.2} px, the palm turned {:.1}° off; the start held: MPJPE {:.2} mm, camera-frame {:.2} mm, palm {:.1}°; PA-MPJPE {:.2} mm, AUC {:.3}, 2D {:.2} px, {:.1} ms per frame (median), {:.1} iterations",
                        s.frames,
                        s.mpjpe_mm,
                        s.mpjpe20_mm,
                        s.init_mpjpe_mm,
                        s.thirds_mpjpe_mm[0],
                        s.thirds_mpjpe_mm[1],
                        s.thirds_mpjpe_mm[2],
                        s.camera_mm,
                        s.camera_2d_px,
                        s.palm_deg,
                        s.hold_mpjpe_mm,
                        s.hold_camera_mm,
                        s.hold_palm_deg,
                        s.pa_mpjpe_mm,
                        s.auc,
                        s.mpjpe_2d_px,
                        s.median_ms,
                        s.mean_iterations
                    );
                }
                if let (false, Some(c)) = (a.json, &s.calibration) {
                    println!(
                        "{name}: keypoint σ against the camera-frame errors of {} keypoints: {:.1} % within 1σ, {:.1} % within 2σ (a calibrated σ: 61 %, 99 %), correlation {}",
                        c.keypoints,
                        100.0 * c.within_1sigma,
                        100.0 * c.within_2sigma,
                        c.correlation.map_or("—".into(), |r| format!("{r:.2}"))
                    );
                }
                if !a.json && s.fast_frames > 0 {
                    println!(
                        "{name}: {} fast-motion frames scored in 2-D, 2D-MPJPE {:.2} px, palm-scaled {:.4}",
                        s.fast_frames, s.fast_mpjpe_2d_px, s.fast_mpjpe_2d_scaled
                    );
                }
                all.push((name, Some(s)));
            }
            Ok(None) => all.push((name, None)),
            Err(e) => {
                eprintln!("error: {name}: {e:#}");
                failed += 1;
            }
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    }
    if failed > 0 {
        bail!("{failed} sequence(s) failed");
    }
    Ok(())
}

/// The detector of `--oracle-keypoints`: the annotation's keypoints at the window's end,
/// projected, each moved by Gaussian noise of σ `sigma` px (seeded by the annotation id).
fn oracle_detector<'a>(
    model: &'a hand_model::HandModel,
    seq: &'a Sequence,
    sigma: f64,
    depth_mm: Option<f64>,
) -> Box<evhandfit::track::Detector<'a>> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    Box::new(move |_w, (_, t1), _p| {
        let f = seq.frames.iter().find(|f| (f.t_us - t1).abs() <= 500).ok_or("no annotation at the window's end")?;
        let kp = gt_keypoints(model, seq, f.id).ok_or("no 3-D keypoints at the window's end")?;
        let native = hand_model::keypoints::openpose_to_native(&kp);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(f.id as u64);
        let noise = Normal::new(0.0, sigma.max(1e-9)).map_err(|e| e.to_string())?;
        let uv = native.map(|k| {
            let q = seq.camera.pinhole_project(&k);
            [q[0] + noise.sample(&mut rng), q[1] + noise.sample(&mut rng)]
        });
        let depth = depth_mm.map(|sd| {
            let n = Normal::new(0.0, (sd * 1e-3).max(1e-9)).unwrap_or(noise);
            let z: [f64; 21] = std::array::from_fn(|j| native[j][2] - native[0][2] + if j > 0 { n.sample(&mut rng) } else { 0.0 });
            (z, [(sd * 1e-3).max(1e-4); 21])
        });
        Ok(evhandfit::objective::keypoints::Detections { uv, sigma: [sigma; 21], depth })
    })
}
