//! `evhandfit model {info, convert, forward, render, build-builtin}`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use hand_model::io::{ArrayData, RawModel};
use hand_model::{builtin, HandModel, HandParams, KeypointOrder, LoadOptions, Side};
use serde::{Deserialize, Serialize};

/// Model subcommands.
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Keys, shapes, dtypes, value ranges, side and validation of a model file.
    Info(InfoArgs),
    /// Any supported model file → `.npz` with the standard keys (float64, dense J_regressor).
    Convert(ConvertArgs),
    /// Vertices, 16 joints and 21 keypoints (both orders) for parameters from a JSON file.
    Forward(ForwardArgs),
    /// Renders the hand for parameters from a JSON file (or the mean pose) to PNG.
    Render(RenderArgs),
    /// Regenerates the built-in hand file (bit for bit the shipped one).
    BuildBuiltin(BuildArgs),
}

/// Which model and how to read it.
#[derive(Debug, Args, Clone)]
pub struct ModelArgs {
    /// Model file (MANO .pkl or .npz), or `builtin`.
    #[arg(long, default_value = "builtin")]
    pub model: String,
    /// Side, when the file name does not say (default: `left` if the name contains it).
    #[arg(long, value_parser = ["right", "left"])]
    pub side: Option<String>,
    /// Fingertip vertex ids, thumb,index,middle,ring,pinky (default: the file's, else the
    /// smplx/EvRealHands set 744,320,443,554,671).
    #[arg(long, value_delimiter = ',')]
    pub tips: Option<Vec<usize>>,
}

impl ModelArgs {
    fn options(&self) -> Result<LoadOptions> {
        let fingertip_ids = match &self.tips {
            Some(t) => Some(
                <[usize; 5]>::try_from(t.as_slice())
                    .map_err(|_| anyhow::anyhow!("--tips takes 5 vertex ids (thumb,index,middle,ring,pinky), got {}", t.len()))?,
            ),
            None => None,
        };
        Ok(LoadOptions {
            side: self.side.as_deref().map(|s| if s == "left" { Side::Left } else { Side::Right }),
            fingertip_ids,
            flat_hand_mean: false,
        })
    }

    pub fn load(&self) -> Result<HandModel> {
        if self.model == "builtin" {
            return builtin::load().context("loading the built-in hand");
        }
        let path = Path::new(&self.model);
        HandModel::load(path, &self.options()?).with_context(|| format!("loading {}", path.display()))
    }
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The model file, or `builtin`.
    pub file: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[arg(long, value_delimiter = ',', help = "Fingertip vertex ids for validation")]
    pub tips: Option<Vec<usize>>,
}

#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// Input model file.
    pub input: PathBuf,
    /// Output `.npz`.
    pub output: PathBuf,
    #[command(flatten)]
    pub model: ConvertModelArgs,
}

#[derive(Debug, Args)]
pub struct ConvertModelArgs {
    /// Side, when the file name does not say.
    #[arg(long, value_parser = ["right", "left"])]
    pub side: Option<String>,
    /// Fingertip vertex ids (thumb,index,middle,ring,pinky) to store.
    #[arg(long, value_delimiter = ',')]
    pub tips: Option<Vec<usize>>,
}

#[derive(Debug, Args)]
pub struct ForwardArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Parameters JSON: `trans` 3, `global_orient` 3, `pose` 45, `betas` 10, optional
    /// `flat_hand_mean` (false: `pose` is the offset from hands_mean).
    #[arg(long)]
    pub params: PathBuf,
    /// Output JSON.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Parameters JSON (as for `forward`); default: the mean pose.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Image size (px).
    #[arg(long, default_value_t = 480)]
    pub size: usize,
}

#[derive(Debug, Args)]
pub struct BuildArgs {
    /// Where to write it.
    #[arg(long, default_value = "data/builtin_hand.npz")]
    pub out: PathBuf,
}

/// Parameters as users write them.
#[derive(Debug, Deserialize)]
pub struct ParamsFile {
    #[serde(default)]
    pub trans: [f64; 3],
    #[serde(default)]
    pub global_orient: [f64; 3],
    #[serde(default)]
    pub pose: Option<Vec<f64>>,
    #[serde(default)]
    pub betas: Option<Vec<f64>>,
    #[serde(default)]
    pub flat_hand_mean: bool,
}

impl ParamsFile {
    /// Into the model's convention (offsets from hands_mean).
    pub fn to_params(&self, model: &HandModel) -> Result<HandParams> {
        let mut p = HandParams { trans: self.trans, global_orient: self.global_orient, ..HandParams::zeros() };
        if let Some(pose) = &self.pose {
            p.pose = pose.as_slice().try_into().with_context(|| format!("`pose` has {} values, expected 45", pose.len()))?;
        }
        if let Some(b) = &self.betas {
            p.betas = b.as_slice().try_into().with_context(|| format!("`betas` has {} values, expected 10", b.len()))?;
        }
        if self.flat_hand_mean && !model.flat_hand_mean {
            for (x, m) in p.pose.iter_mut().zip(&model.hands_mean) {
                *x -= m;
            }
        }
        HandParams::try_from_slice(&p.to_vec()).context("parameters")
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

#[derive(Debug, Serialize)]
struct ForwardOut {
    vertices: Vec<[f64; 3]>,
    joints: Vec<[f64; 3]>,
    keypoints_native: Vec<[f64; 3]>,
    keypoints_openpose: Vec<[f64; 3]>,
}

#[derive(Debug, Serialize)]
struct KeyInfo {
    key: String,
    shape: Vec<usize>,
    dtype: String,
    min: Option<f64>,
    max: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Info {
    file: String,
    keys: Vec<KeyInfo>,
    strings: Vec<(String, String)>,
    side: Option<Side>,
    n_vertices: Option<usize>,
    n_faces: Option<usize>,
    fingertip_ids: Option<[usize; 5]>,
    valid: bool,
    validation: String,
    left_shapedirs_fix_applied: Option<bool>,
}

pub fn run(cmd: ModelCommand) -> Result<()> {
    match cmd {
        ModelCommand::Info(a) => info(&a),
        ModelCommand::Convert(a) => convert(&a),
        ModelCommand::Forward(a) => forward(&a),
        ModelCommand::Render(a) => render(&a),
        ModelCommand::BuildBuiltin(a) => build(&a),
    }
}

fn read_raw(file: &str) -> Result<RawModel> {
    if file == "builtin" {
        return builtin::embedded_raw().context("decoding the built-in hand");
    }
    hand_model::io::read_raw(Path::new(file)).with_context(|| format!("reading {file}"))
}

fn info(a: &InfoArgs) -> Result<()> {
    let raw = read_raw(&a.file)?;
    let keys = raw
        .arrays
        .iter()
        .map(|(k, v)| {
            let (min, max) = match &v.data {
                ArrayData::Float(x) => x.iter().fold((None, None), |(lo, hi): (Option<f64>, Option<f64>), &y| {
                    (Some(lo.map_or(y, |l| l.min(y))), Some(hi.map_or(y, |h| h.max(y))))
                }),
                ArrayData::Int(x) => (x.iter().min().map(|&y| y as f64), x.iter().max().map(|&y| y as f64)),
            };
            KeyInfo { key: k.clone(), shape: v.shape.clone(), dtype: v.dtype.clone(), min, max }
        })
        .collect();
    let args = ModelArgs { model: a.file.clone(), side: None, tips: a.tips.clone() };
    // The same path as every command (side from the name, MANO_LEFT fix), errors kept as text.
    let model = args.load();
    let info = Info {
        file: a.file.clone(),
        keys,
        strings: raw.strings.clone().into_iter().collect(),
        side: model.as_ref().ok().map(|m| m.side),
        n_vertices: model.as_ref().ok().map(|m| m.n_vertices),
        n_faces: model.as_ref().ok().map(|m| m.faces.len()),
        fingertip_ids: model.as_ref().ok().map(|m| m.fingertip_ids),
        valid: model.is_ok(),
        validation: match &model {
            Ok(_) => "ok".into(),
            Err(e) => format!("{:#}", e.root_cause()),
        },
        left_shapedirs_fix_applied: model.as_ref().ok().map(|m| m.left_fix_applied()),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
        return Ok(());
    }
    println!("{}", info.file);
    for k in &info.keys {
        let range = match (k.min, k.max) {
            (Some(lo), Some(hi)) => format!("[{lo:.6}, {hi:.6}]"),
            _ => "(empty)".into(),
        };
        println!("  {:<18} {:<16} {:<5} {}", k.key, format!("{:?}", k.shape), k.dtype, range);
    }
    for (k, v) in &info.strings {
        println!("  {k:<18} {v:?}");
    }
    match (&model, info.side) {
        (Ok(m), Some(side)) => {
            println!("  side {side:?}, {} vertices, {} faces, fingertips {:?}", m.n_vertices, m.faces.len(), m.fingertip_ids);
            if side == Side::Left {
                let fix = if m.left_fix_applied() {
                    "applied (MANO_RIGHT found beside it)"
                } else {
                    "not applied (no MANO_RIGHT beside it, or not needed)"
                };
                println!("  MANO_LEFT shapedirs fix: {fix}");
            }
            let j = m.rest_joints();
            println!("  rest wrist J0 = [{:.5}, {:.5}, {:.5}] m", j[0][0], j[0][1], j[0][2]);
        }
        _ => println!("  not usable as a hand model: {}", info.validation),
    }
    Ok(())
}

fn convert(a: &ConvertArgs) -> Result<()> {
    let args = ModelArgs { model: a.input.display().to_string(), side: a.model.side.clone(), tips: a.model.tips.clone() };
    let model = args.load()?;
    let bytes = model.to_npz_bytes()?;
    std::fs::write(&a.output, bytes).with_context(|| format!("writing {}", a.output.display()))?;
    println!("wrote {} ({} vertices, side {:?})", a.output.display(), model.n_vertices, model.side);
    Ok(())
}

fn forward(a: &ForwardArgs) -> Result<()> {
    let model = a.model.load()?;
    let p = ParamsFile::read(&a.params)?.to_params(&model)?;
    let out = model.forward(&p);
    let result = ForwardOut {
        vertices: out.vertices.clone(),
        joints: out.joints.to_vec(),
        keypoints_native: out.keypoints(KeypointOrder::Native).to_vec(),
        keypoints_openpose: out.keypoints(KeypointOrder::OpenPose).to_vec(),
    };
    let text = serde_json::to_string(&result)?;
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    Ok(())
}

fn render(a: &RenderArgs) -> Result<()> {
    let model = a.model.load()?;
    let p = match &a.params {
        Some(f) => ParamsFile::read(f)?.to_params(&model)?,
        None => HandParams::zeros(),
    };
    let img = evhandfit::preview::render_views(&model, &p, a.size)?;
    img.write_png(&a.out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

fn build(a: &BuildArgs) -> Result<()> {
    let bytes = builtin::generate_npz()?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&a.out, &bytes).with_context(|| format!("writing {}", a.out.display()))?;
    let same = bytes == builtin::BUILTIN_NPZ;
    println!("wrote {} ({} bytes; {} the embedded copy)", a.out.display(), bytes.len(), if same { "identical to" } else { "differs from" });
    if !same && a.out == Path::new("data/builtin_hand.npz") {
        eprintln!("note: rebuild evhandfit to embed the new file");
    }
    if bytes.is_empty() {
        bail!("generated an empty file");
    }
    Ok(())
}
