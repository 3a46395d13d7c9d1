//! `evhandfit merge`: the outputs of sharded `track` runs (`<name>.json` files) in one file,
//! with the summary over all sequences (frame-weighted: the pooled PCK is the frame-weighted
//! mean of the per-sequence curves, so the pooled AUC is too).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::track::Summary;

use super::common::{check_not_input, write_atomic};
use super::track::SequenceOutput;

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Track outputs (`<name>.json`), or folders holding them.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The merged file.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an existing output.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, serde::Serialize)]
struct Merged {
    sequences: Vec<SequenceOutput>,
    /// Over all sequences.
    summary: Option<Summary>,
    /// Per EvRealHands scene × gesture type (`normal_fixed`, `flash_random`, …) and `fast`, as
    /// the paper's tables and the reference's evaluation split them.
    per_scene: std::collections::BTreeMap<String, Summary>,
}

/// The sequences' calibrations pooled by keypoint (exact for the shares; no correlation).
fn pooled_calibration(with: &[&Summary]) -> Option<evhandfit::track::Calibration> {
    let all: Vec<evhandfit::track::Calibration> = with.iter().filter_map(|s| s.calibration).collect();
    let n: usize = all.iter().map(|c| c.keypoints).sum();
    let share = |g: &dyn Fn(&evhandfit::track::Calibration) -> f64| all.iter().map(|c| g(c) * c.keypoints as f64).sum::<f64>() / n as f64;
    (n > 0).then(|| evhandfit::track::Calibration {
        keypoints: n,
        within_1sigma: share(&|c| c.within_1sigma),
        within_2sigma: share(&|c| c.within_2sigma),
        correlation: None,
    })
}

/// The frame-weighted summary of several sequences' summaries.
fn pooled(with: &[&Summary]) -> Option<Summary> {
    let n: usize = with.iter().map(|s| s.frames).sum();
    let nf: usize = with.iter().map(|s| s.fast_frames).sum();
    (n + nf > 0).then(|| {
        let w = |g: &dyn Fn(&Summary) -> f64| with.iter().map(|s| g(s) * s.frames as f64).sum::<f64>() / n.max(1) as f64;
        let wf = |g: &dyn Fn(&Summary) -> f64| with.iter().map(|s| g(s) * s.fast_frames as f64).sum::<f64>() / nf.max(1) as f64;
        Summary {
            frames: n,
            mpjpe_mm: w(&|s| s.mpjpe_mm),
            mpjpe20_mm: w(&|s| s.mpjpe20_mm),
            pa_mpjpe_mm: w(&|s| s.pa_mpjpe_mm),
            auc: w(&|s| s.auc),
            mpjpe_2d_px: w(&|s| s.mpjpe_2d_px),
            init_mpjpe_mm: w(&|s| s.init_mpjpe_mm),
            camera_mm: w(&|s| s.camera_mm),
            camera_2d_px: w(&|s| s.camera_2d_px),
            hold_mpjpe_mm: w(&|s| s.hold_mpjpe_mm),
            hold_camera_mm: w(&|s| s.hold_camera_mm),
            palm_deg: w(&|s| s.palm_deg),
            hold_palm_deg: w(&|s| s.hold_palm_deg),
            thirds_mpjpe_mm: [0, 1, 2].map(|k| w(&|s| s.thirds_mpjpe_mm[k])),
            calibration: pooled_calibration(with),
            fast_frames: nf,
            fast_mpjpe_2d_px: wf(&|s| s.fast_mpjpe_2d_px),
            fast_mpjpe_2d_scaled: wf(&|s| s.fast_mpjpe_2d_scaled),
            median_ms: w(&|s| s.median_ms),
            mean_iterations: w(&|s| s.mean_iterations),
        }
    })
}

pub fn run(a: &MergeArgs) -> Result<()> {
    let mut files = vec![];
    for p in &a.inputs {
        if p.is_dir() {
            let mut inner: Vec<PathBuf> = std::fs::read_dir(p)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|e| e == "json"))
                .collect();
            inner.sort();
            files.extend(inner);
        } else {
            files.push(p.clone());
        }
    }
    check_not_input(&a.out, &files.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
    let mut seqs: Vec<SequenceOutput> = vec![];
    for f in &files {
        let text = std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
        let s: SequenceOutput = serde_json::from_str(&text).with_context(|| format!("{}: not a track output", f.display()))?;
        if seqs.iter().any(|o| o.sequence == s.sequence) {
            bail!("sequence {} appears twice (in {})", s.sequence, f.display());
        }
        seqs.push(s);
    }
    seqs.sort_by(|a, b| a.sequence.cmp(&b.sequence));
    let with: Vec<&Summary> = seqs.iter().filter_map(|s| s.summary.as_ref()).collect();
    let summary = pooled(&with);
    let mut per_scene = std::collections::BTreeMap::new();
    let mut keys: Vec<String> = seqs.iter().map(SequenceOutput::group).collect();
    keys.sort();
    keys.dedup();
    for k in keys {
        let members: Vec<&Summary> = seqs.iter().filter(|s| s.group() == k).filter_map(|s| s.summary.as_ref()).collect();
        if let Some(p) = pooled(&members) {
            per_scene.insert(k, p);
        }
    }
    if let Some(s) = &summary {
        println!(
            "{} sequences, {} frames with ground truth: MPJPE {:.2} mm (21 joints; {:.2} over 20), camera-frame keypoints {:.2} mm; the start held: MPJPE {:.2} mm, camera-frame {:.2} mm; PA-MPJPE {:.2} mm, AUC {:.3}",
            seqs.len(),
            s.frames,
            s.mpjpe_mm,
            s.mpjpe20_mm,
            s.camera_mm,
            s.hold_mpjpe_mm,
            s.hold_camera_mm,
            s.pa_mpjpe_mm,
            s.auc
        );
    }
    for (k, p) in &per_scene {
        if p.frames > 0 {
            println!("  {k}: {} frames, MPJPE {:.2} mm, PA-MPJPE {:.2} mm, AUC {:.3}", p.frames, p.mpjpe_mm, p.pa_mpjpe_mm, p.auc);
        }
        if p.fast_frames > 0 {
            println!("  {k}: {} frames in 2-D, 2D-MPJPE {:.2} px, scaled {:.4}", p.fast_frames, p.fast_mpjpe_2d_px, p.fast_mpjpe_2d_scaled);
        }
    }
    write_atomic(&a.out, &serde_json::to_vec_pretty(&Merged { sequences: seqs, summary, per_scene })?, a.force)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
