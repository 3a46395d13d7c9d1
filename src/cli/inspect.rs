//! `evhandfit inspect {iwe, flow}`: the IWEs, the mesh flow and the per-term losses of one window
//! of a sequence folder, at the ground-truth parameters or given ones.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use evhandfit::dataset::Sequence;
use evhandfit::flow::mesh::{MeshFlow, MeshFlowConfig};
use evhandfit::iwe::{normalised_times, warp_and_vote};
use evhandfit::objective::cm::event_flow;
use evhandfit::objective::total::{objective_with_gradient, ObjectiveConfig};
use evhandfit::preview::{flow_image, iwe_image};
use evhandfit::window::FitWindow;
use hand_model::io::{ArrayData, RawArray};
use hand_model::{builtin, HandParams};

use super::model::ParamsFile;

/// Inspect subcommands.
#[derive(Debug, Subcommand)]
pub enum InspectCommand {
    /// IWEs (forward and backward, PNG + npz), mesh flow, per-term losses (JSON).
    Iwe(InspectArgs),
    /// The mesh flow of a window (colour-wheel PNG + raw field npz).
    Flow(InspectArgs),
}

/// Which window and parameters.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A sequence folder (EvRealHands or simulated).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Annotation id N: the window runs from frame N − 1 to frame N.
    #[arg(long)]
    pub frame: usize,
    /// Parameters of frame N (JSON, as `model forward` takes); default: the ground truth.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Parameters of frame N − 1; default: the ground truth.
    #[arg(long)]
    pub params_prev: Option<PathBuf>,
    /// Objective preset: `paper` or `reference-code`.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

fn frame_params(seq: &Sequence, id: usize, file: &Option<PathBuf>, model: &hand_model::HandModel) -> Result<HandParams> {
    if let Some(f) = file {
        return ParamsFile::read(f)?.to_params(model);
    }
    seq.frames
        .iter()
        .find(|f| f.id == id)
        .and_then(|f| f.params)
        .with_context(|| format!("frame {id} has no MANO annotation; pass --params"))
}

fn write_npz(path: &Path, arrays: &[(&str, Vec<usize>, Vec<f64>)]) -> Result<()> {
    let raw: Vec<(&str, RawArray)> = arrays
        .iter()
        .map(|(n, shape, v)| (*n, RawArray { shape: shape.clone(), dtype: "<f8".into(), data: ArrayData::Float(v.clone()) }))
        .collect();
    let bytes = hand_model::io::npz::encode(&raw.iter().map(|(n, a)| (*n, a)).collect::<Vec<_>>())?;
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn run(cmd: InspectCommand) -> Result<()> {
    let (a, iwe_too) = match cmd {
        InspectCommand::Iwe(a) => (a, true),
        InspectCommand::Flow(a) => (a, false),
    };
    let seq = Sequence::load(&a.sequence).with_context(|| format!("loading {}", a.sequence.display()))?;
    if a.frame == 0 {
        bail!("--frame must be ≥ 1 (the window runs from frame N − 1 to N)");
    }
    let model = builtin::load()?;
    let cfg = ObjectiveConfig::preset(&a.preset).with_context(|| format!("unknown preset `{}` (paper, reference-code)", a.preset))?;
    let t_of = |id: usize| seq.frames.iter().find(|f| f.id == id).map(|f| f.t_us).with_context(|| format!("no frame {id} in the sequence"));
    let (t0, t1) = (t_of(a.frame - 1)?, t_of(a.frame)?);
    let (p0, p1) = (frame_params(&seq, a.frame - 1, &a.params_prev, &model)?, frame_params(&seq, a.frame, &a.params, &model)?);
    std::fs::create_dir_all(&a.out)?;
    let cam = seq.camera;
    let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &MeshFlowConfig { samples: cfg.samples.clone(), space: cfg.rotation_space });
    let (w, h) = (mf.field().width, mf.field().height);
    flow_image(mf.field()).write_png(&a.out.join("flow.png"))?;
    write_npz(
        &a.out.join("flow.npz"),
        &[
            ("flow", vec![h, w, 2], mf.field().flow.iter().flatten().copied().collect()),
            ("covered", vec![h, w], mf.field().covered.iter().map(|&c| c as u8 as f64).collect()),
        ],
    )?;
    eprintln!(
        "mesh flow of frames {} → {} ({} px covered) → {}",
        a.frame - 1,
        a.frame,
        mf.field().covered.iter().filter(|&&c| c).count(),
        a.out.display()
    );
    if !iwe_too {
        return Ok(());
    }
    let all = seq.events()?;
    let win = all.window(t0, t1);
    let tt = normalised_times(&win, t0, t1);
    let flow = event_flow(&win, mf.field());
    let (fw, bw) = (warp_and_vote(&win, &tt, &flow, 1.0, w, h), warp_and_vote(&win, &tt, &flow, 0.0, w, h));
    iwe_image(&fw).write_png(&a.out.join("iwe_fw.png"))?;
    iwe_image(&bw).write_png(&a.out.join("iwe_bw.png"))?;
    let zero = vec![[0.0; 2]; win.len()];
    let raw = warp_and_vote(&win, &tt, &zero, 1.0, w, h);
    iwe_image(&raw).write_png(&a.out.join("events.png"))?;
    write_npz(
        &a.out.join("iwe.npz"),
        &[
            ("iwe_fw", vec![2, h, w], fw.data.clone()),
            ("iwe_bw", vec![2, h, w], bw.data.clone()),
            ("unwarped", vec![2, h, w], raw.data.clone()),
        ],
    )?;
    let (terms, _, _) = objective_with_gradient(&FitWindow::new(&model, &cam, win, (t0, t1), &p0, &cfg), &p1, &cfg);
    let unwarped_var = evhandfit::iwe::focus_with_gradient(&raw, cfg.focus).0;
    let json = serde_json::json!({ "sequence": a.sequence, "frames": [a.frame - 1, a.frame], "t_us": [t0, t1], "events": win.len(), "preset": a.preset, "terms": terms, "focus_unwarped": unwarped_var });
    std::fs::write(a.out.join("terms.json"), serde_json::to_string_pretty(&json)?)?;
    println!("{}", serde_json::to_string_pretty(&json)?);
    Ok(())
}
