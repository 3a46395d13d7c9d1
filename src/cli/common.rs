//! What `fit`, `track`, `refine` and `demo` share: the solver settings (a TOML config file,
//! every setting also a flag), the Rerun target, and safe output writing.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::solve::{PriorCentre, SolverKind};
use evhandfit::track::{InitKind, TrackConfig};

/// Solver and tracking settings. Precedence: flags, then `--config`, then the defaults.
#[derive(Debug, Clone, Args, Default)]
pub struct SolveArgs {
    /// A TOML config file: the fields of `TrackConfig` (`window_us`, `init`, …), with `[fit]`
    /// and `[fit.objective]` tables (docs/CONFIG.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Objective preset: `fit` (default), `paper`, `reference-code`, `events` (a weak prior, for fits from φ₀).
    #[arg(long)]
    pub preset: Option<String>,
    /// Solver: `trust-region` (default), `adam`, `lbfgs`.
    #[arg(long)]
    pub solver: Option<SolverKind>,
    /// The fast setting, for ≤ 8.3 ms per frame: `--samples 0,0.5,1 --event-cap 1500
    /// --tr-min-radius 0.05 --dither --iwe-scale 3` (those flags, given as well, override it;
    /// docs/PERFORMANCE.md).
    #[arg(long)]
    pub fast: bool,
    /// Iteration cap per window.
    #[arg(long)]
    pub max_iters: Option<u64>,
    /// Stop when an iteration changes the objective by at most this.
    #[arg(long)]
    pub tol: Option<f64>,
    /// The trust region's smallest radius (parameter-scale units; it stops below it; default
    /// 0.001, 0.05 for about half the iterations at some accuracy).
    #[arg(long)]
    pub tr_min_radius: Option<f64>,
    /// The trust region without the self-scaling of its curvature estimate (plain BFGS updates;
    /// docs/PERFORMANCE.md, "Fitting").
    #[arg(long)]
    pub tr_no_self_scaling: bool,
    /// λ_CM.
    #[arg(long)]
    pub lambda_cm: Option<f64>,
    /// λ_edge.
    #[arg(long)]
    pub lambda_edge: Option<f64>,
    /// λ_smooth.
    #[arg(long)]
    pub lambda_smooth: Option<f64>,
    /// λ_contour: the hand's occluding contour against the window's latest events (absolute
    /// evidence of φ₁; 0 by default).
    #[arg(long)]
    pub lambda_contour: Option<f64>,
    /// Multipliers of the smoothness weights per group: translation, global rotation,
    /// articulation, shape (e.g. `0.01,1,1,1` lets the hand translate freely).
    #[arg(long, value_delimiter = ',')]
    pub smooth_scale: Option<Vec<f64>>,
    /// Events per window at most (seeded subsample beyond).
    #[arg(long)]
    pub event_cap: Option<usize>,
    /// The mesh-flow samples c_k (ascending, ending at 1): `0,0.5,1` gives 3 meshes (the
    /// paper's K = 2, as `--fast`), a cheaper evaluation than the default 4
    /// (`0,0.3333,0.6667,1`).
    #[arg(long, value_delimiter = ',')]
    pub samples: Option<Vec<f64>>,
    /// The CM term's IWE grid in pixels per cell side (default 1, the pixel grid): `3` votes the
    /// warped events into 3 × 3-pixel cells, which fits capped windows of fast motion better
    /// (docs/PERFORMANCE.md, "Fitting").
    #[arg(long)]
    pub iwe_scale: Option<usize>,
    /// Warp each event from a seeded position within its pixel (sub-pixel dither): lets fits
    /// started at zero motion (`--init previous`) move (docs/RESULTS.md).
    #[arg(long)]
    pub dither: bool,
    /// Hold the shape at its initial value.
    #[arg(long)]
    pub fix_shape: bool,
    /// What the motion prior pulls towards: `phi0` (the previous frame), `start` (between φ₀
    /// and the fit's start, see --prior-start-weight; for absolute predictions), `auto`
    /// (default: `start` for `--init external` and `refine`, else `phi0`).
    #[arg(long)]
    pub prior_centre: Option<PriorCentre>,
    /// The start's weight w in the prior's centre φ₀ + w·(start − φ₀) (default 0.5; 1: the
    /// start alone).
    #[arg(long)]
    pub prior_start_weight: Option<f64>,
    /// Window length (ms).
    #[arg(long)]
    pub window_ms: Option<f64>,
    /// Distance between window ends (ms); default: the window length.
    #[arg(long)]
    pub stride_ms: Option<f64>,
    /// Initialiser: `previous`, `constant-velocity`, `external` (needs --predictions),
    /// `flownet` (the learned FlowNet: its predicted flow turned into a pose).
    #[arg(long)]
    pub init: Option<InitKind>,
    /// FlowNet weights for `--init flownet` (safetensors, its .json beside it); default: the
    /// shipped `data/flownet.safetensors`.
    #[arg(long)]
    pub flownet_weights: Option<PathBuf>,
    /// The keypoint network's 2-D keypoints and root-relative depths as absolute evidence in
    /// every window (`track`): the shipped `data/keynet.safetensors`, or the weights given.
    #[arg(long)]
    pub keypoints: bool,
    /// Keypoint network weights for `--keypoints` (safetensors, its .json beside it).
    #[arg(long)]
    pub keynet_weights: Option<PathBuf>,
    /// With `--keypoints`: the 2-D keypoints alone, not the network's root-relative depths.
    #[arg(long)]
    pub no_keypoint_depth: bool,
    /// λ_kp, the keypoint term's weight with `--keypoints` (default 1).
    #[arg(long)]
    pub lambda_keypoints: Option<f64>,
    /// λ_pose, the pull of the articulation and shape towards the mean hand (default 0).
    #[arg(long)]
    pub lambda_pose: Option<f64>,
    /// Per-frame uncertainty (keypoint standard deviations, mm).
    #[arg(long)]
    pub uncertainty: bool,
    /// At most this many windows.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Fixed-lag smoothing (`track`): fit the last N windows together, re-estimating the past
    /// frames as new events arrive, under a constant-velocity motion model (1, the default:
    /// each window alone; 3 tracks best, docs/RESULTS.md). Not with Rerun logging, which
    /// follows single-window fits; with `--uncertainty` the σ is the smoother's.
    #[arg(long)]
    pub lag: Option<usize>,
    /// λ_cv, the constant-velocity model's weight with `--lag` (default 10).
    #[arg(long)]
    pub lambda_cv: Option<f64>,
}

impl SolveArgs {
    /// Refuses the settings only `track` reads (`--lag`, `--keypoints`, `--keynet-weights`,
    /// `--no-keypoint-depth`) in `command`, which would otherwise ignore them.
    pub fn track_only(&self, command: &str) -> Result<()> {
        if self.lag.is_some_and(|n| n != 1) || self.keypoints || self.keynet_weights.is_some() || self.no_keypoint_depth {
            bail!("--lag, --keypoints, --keynet-weights and --no-keypoint-depth are `track` settings: `{command}` fits each window alone");
        }
        Ok(())
    }

    /// The settings.
    pub fn track_config(&self) -> Result<TrackConfig> {
        let mut c = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
                toml::from_str::<TrackConfig>(&text).with_context(|| format!("{}: bad config", p.display()))?
            }
            None => TrackConfig::default(),
        };
        if let Some(name) = &self.preset {
            c.fit.objective =
                ObjectiveConfig::preset(name).with_context(|| format!("unknown preset `{name}` (fit, paper, reference-code, events)"))?;
        }
        if self.fast {
            c.fit = c.fit.fast();
        }
        let o = &mut c.fit.objective;
        for (v, slot) in [
            (self.lambda_cm, &mut o.lambda_cm),
            (self.lambda_edge, &mut o.lambda_edge),
            (self.lambda_smooth, &mut o.lambda_smooth),
            (self.lambda_contour, &mut o.lambda_contour),
            (self.lambda_keypoints, &mut o.lambda_keypoints),
            (self.lambda_pose, &mut o.lambda_pose),
        ] {
            if let Some(v) = v {
                if !v.is_finite() || v < 0.0 {
                    bail!("weights must be finite and ≥ 0 (got {v})");
                }
                *slot = v;
            }
        }
        if self.no_keypoint_depth {
            o.keypoints.depth = false;
            c.lift.depth = false;
        }
        if let Some(v) = &self.smooth_scale {
            o.smooth_scale = group_scale(v)?;
        }
        if let Some(n) = self.event_cap {
            o.event_cap = n.max(1);
        }
        if let Some(c) = &self.samples {
            o.samples.clone_from(c);
        }
        if let Some(s) = self.iwe_scale {
            o.iwe_scale = s;
        }
        if o.iwe_scale == 0 {
            bail!("iwe_scale must be ≥ 1 (pixels per IWE cell side)");
        }
        evhandfit::interp::check_samples(&o.samples).map_err(|e| anyhow::anyhow!("mesh-flow samples: {e}"))?;
        o.dither |= self.dither;
        if let Some(s) = self.solver {
            c.fit.solver = s;
        }
        if let Some(n) = self.max_iters {
            c.fit.max_iters = n;
        }
        if let Some(t) = self.tol {
            c.fit.tol_cost = t;
        }
        if let Some(r) = self.tr_min_radius {
            if !(r.is_finite() && r > 0.0) {
                bail!("--tr-min-radius must be finite and > 0 (got {r})");
            }
            c.fit.tr_min_radius = r;
        }
        c.fit.tr_self_scaling &= !self.tr_no_self_scaling;
        c.fit.fix_shape |= self.fix_shape;
        if let Some(p) = self.prior_centre {
            c.fit.prior_centre = p;
        }
        if let Some(w) = self.prior_start_weight {
            c.fit.prior_start_weight = w;
        }
        if !(0.0..=1.0).contains(&c.fit.prior_start_weight) {
            bail!("the prior's start weight must be in [0, 1] (got {})", c.fit.prior_start_weight);
        }
        c.uncertainty |= self.uncertainty;
        if let Some(w) = self.window_ms {
            c.window_us = (w * 1e3).round() as i64;
            c.stride_us = c.window_us;
        }
        if let Some(s) = self.stride_ms {
            c.stride_us = (s * 1e3).round() as i64;
        }
        if c.window_us <= 0 || c.stride_us <= 0 {
            bail!("window and stride must be positive ({} µs, {} µs)", c.window_us, c.stride_us);
        }
        if let Some(i) = self.init {
            c.init = i;
        }
        if let Some(n) = self.max_frames {
            c.max_frames = n;
        }
        if let Some(n) = self.lag {
            if n == 0 {
                bail!("--lag counts windows: at least 1 (1: each window alone)");
            }
            c.lag.frames = n;
        }
        if let Some(v) = self.lambda_cv {
            if !v.is_finite() || v < 0.0 {
                bail!("--lambda-cv must be finite and ≥ 0 (got {v})");
            }
            c.lag.lambda_cv = v;
        }
        Ok(c)
    }
}

/// `--smooth-scale T,R,P,B`: four finite multipliers ≥ 0.
pub fn group_scale(v: &[f64]) -> Result<[f64; 4]> {
    let g: [f64; 4] = v
        .try_into()
        .map_err(|_| anyhow::anyhow!("--smooth-scale takes 4 values (translation,rotation,articulation,shape), got {}", v.len()))?;
    if let Some(x) = g.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
        bail!("--smooth-scale values must be finite and ≥ 0 (got {x})");
    }
    Ok(g)
}

/// The FlowNet at `weights` (default: the shipped ones).
#[cfg(feature = "flownet")]
pub fn load_flownet(weights: Option<&Path>) -> Result<evhandfit::flownet::infer::FlowNet> {
    use evhandfit::flownet::infer::{FlowNet, SHIPPED_WEIGHTS};
    let path = weights.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(SHIPPED_WEIGHTS));
    FlowNet::load(&path).with_context(|| format!("loading the FlowNet from {}", path.display()))
}

/// The keypoint network from `weights` (default: the shipped ones).
#[cfg(feature = "flownet")]
pub fn load_keynet(weights: Option<&Path>) -> Result<evhandfit::flownet::keynet::KeypointNet> {
    use evhandfit::flownet::keynet::{KeypointNet, SHIPPED_KEYNET};
    let path = weights.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(SHIPPED_KEYNET));
    KeypointNet::load(&path).with_context(|| format!("loading the keypoint network from {}", path.display()))
}

/// The keypoint network's tools for `track`: the detector of `--keypoints` (the network in the
/// crop around the pose expected at the window's end, `widen` times its hand crop) and the
/// restart of a lost track (the automatic start on the window, [`evhandfit::start::auto_start`]:
/// the network in the crop around the window's events widened by `lift.widen`, lifted to 3-D,
/// then detected again around the lifted hand and lifted again until it settles).
#[cfg(feature = "flownet")]
pub fn keypoint_tools<'a>(
    weights: Option<&Path>,
    model: &'a hand_model::HandModel,
    cam: &'a evhandfit::camera::Camera,
    (lift, widen): (evhandfit::start::LiftConfig, f64),
) -> Result<(Box<evhandfit::track::Detector<'a>>, Box<evhandfit::track::Restart<'a>>)> {
    use evhandfit::flownet::keypoints::crop_around_events;
    let net = std::rc::Rc::new(load_keynet(weights)?);
    let n = net.clone();
    let detector = Box::new(move |w: &evhandfit::events::Window<'_>, span, p: &hand_model::HandParams| {
        n.detect_around(model, cam, w, span, p, widen).map_err(|e| e.to_string())
    });
    let restart = Box::new(move |w: &evhandfit::events::Window<'_>, span: (i64, i64)| {
        let crop = crop_around_events(w, cam, net.info.size, net.info.margin)?;
        let cap = (cam.width.max(cam.height) as f64 / crop.area.width as f64).max(1.0);
        let crop = crop.widened(cam, lift.widen.clamp(1.0, cap), [0.0, 0.0])?;
        let (det, _) = net.detect(w, span, &crop).ok()?;
        let redetect = |p: &hand_model::HandParams, widen: f64| net.detect_around(model, cam, w, span, p, widen).ok();
        evhandfit::start::auto_start(model, cam, (*w, span), &det, &redetect, &lift).map(|l| l.params)
    });
    Ok((detector, restart))
}

/// Without the `flownet` feature there is no keypoint network.
#[cfg(not(feature = "flownet"))]
pub fn keypoint_tools<'a>(
    _weights: Option<&Path>,
    _model: &'a hand_model::HandModel,
    _cam: &'a evhandfit::camera::Camera,
    _cfg: (evhandfit::start::LiftConfig, f64),
) -> Result<(Box<evhandfit::track::Detector<'a>>, Box<evhandfit::track::Restart<'a>>)> {
    bail!("--keypoints and the automatic start need a build with the `flownet` feature")
}

/// The automatic start: the restart of [`keypoint_tools`] on the window with the most events
/// among the first `cfg.lift.windows` that end at annotated frames (for the scores; windows of
/// events where there are none), its pose taken as the first window's. Returns the pose and the
/// first window's end.
pub fn auto_start(
    restart: &evhandfit::track::Restart<'_>,
    seq: &evhandfit::dataset::Sequence,
    events: &evhandfit::events::EventStream,
    cfg: &TrackConfig,
) -> Result<(hand_model::HandParams, i64)> {
    let first = events.t.first().copied().context("no events")?;
    let mut ends: Vec<i64> = seq.frames.iter().map(|f| f.t_us).filter(|&t| t >= first + cfg.window_us).collect();
    ends.sort_unstable();
    if ends.is_empty() {
        ends = (1..=cfg.lift.windows.max(1) as i64).map(|k| first + k * cfg.window_us).collect();
    }
    ends.truncate(cfg.lift.windows.max(1));
    let count = |t1: i64| events.window(t1 - cfg.window_us, t1).len();
    let best = ends.iter().copied().max_by_key(|&t| (count(t), std::cmp::Reverse(t))).context("no window")?;
    let span = (best - cfg.window_us, best);
    let p = restart(&events.window(span.0, span.1), span).context("the keypoint network found no hand in the first windows")?;
    Ok((p, ends[0]))
}

/// The learned initialiser of `--init flownet`: the FlowNet's prediction on the window, then
/// flow → pose from φ₀, with the objective's mesh-flow samples.
#[cfg(feature = "flownet")]
pub fn learned_init<'a>(
    weights: Option<&Path>,
    model: &'a hand_model::HandModel,
    cam: &'a evhandfit::camera::Camera,
    cfg: &TrackConfig,
) -> Result<Box<evhandfit::track::LearnedInit<'a>>> {
    Ok(load_flownet(weights)?.into_initialiser(model, cam, cfg))
}

/// Without the `flownet` feature there is no learned initialiser.
#[cfg(not(feature = "flownet"))]
pub fn learned_init<'a>(
    _weights: Option<&Path>,
    _model: &'a hand_model::HandModel,
    _cam: &'a evhandfit::camera::Camera,
    _cfg: &TrackConfig,
) -> Result<Box<evhandfit::track::LearnedInit<'a>>> {
    bail!("--init flownet needs a build with the `flownet` feature")
}

/// Where Rerun logs go (at most one).
#[derive(Debug, Clone, Args, Default)]
pub struct VizArgs {
    /// Save the log to an `.rrd` file.
    #[arg(long)]
    pub rerun_save: Option<PathBuf>,
    /// Start a Rerun viewer (`rerun` on PATH) and log to it.
    #[arg(long)]
    pub rerun_spawn: bool,
    /// Log to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    #[arg(long)]
    pub rerun_connect: Option<String>,
}

impl VizArgs {
    /// Whether any target is set.
    pub fn any(&self) -> bool {
        self.rerun_save.is_some() || self.rerun_spawn || self.rerun_connect.is_some()
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so that
/// an interrupted run never leaves a half-written output. Refuses to replace an existing file
/// unless `force`.
pub fn write_atomic(path: &Path, bytes: &[u8], force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!("{} exists (pass --force to overwrite)", path.display());
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

/// Refuses an output that is one of the inputs (inputs are never written).
pub fn check_not_input(out: &Path, inputs: &[&Path]) -> Result<()> {
    let canon = |p: &Path| p.canonicalize().ok();
    if let Some(o) = canon(out) {
        for i in inputs {
            if canon(i).as_ref() == Some(&o) {
                bail!("{} is an input; choose another output", out.display());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use evhandfit::solve::FitConfig;

    /// `--fast` sets `FitConfig::fast` over the config file and preset; a flag given with it
    /// overrides it; a bad sample list from a flag is refused.
    #[test]
    fn the_fast_setting_and_what_overrides_it() {
        let fast = SolveArgs { fast: true, ..SolveArgs::default() }.track_config().unwrap();
        assert_eq!(fast.fit, FitConfig::default().fast());
        assert_ne!(fast.fit, FitConfig::default());
        let over =
            SolveArgs { fast: true, event_cap: Some(4000), samples: Some(vec![0.0, 1.0]), ..SolveArgs::default() }.track_config().unwrap();
        assert_eq!((over.fit.objective.event_cap, &over.fit.objective.samples[..]), (4000, &[0.0, 1.0][..]));
        assert_eq!((over.fit.tr_min_radius, over.fit.objective.dither), (0.05, true));
        let paper = SolveArgs { fast: true, preset: Some("paper".into()), ..SolveArgs::default() }.track_config().unwrap();
        assert_eq!((paper.fit.objective.lambda_edge, paper.fit.objective.event_cap), (0.2, 1500));
        let bad = SolveArgs { samples: Some(vec![0.0, 0.7, 0.7, 1.0]), ..SolveArgs::default() }.track_config().unwrap_err();
        assert!(format!("{bad:#}").contains("strictly ascending"), "{bad:#}");
        // Self-scaling is on unless turned off, with or without --fast.
        assert!(fast.fit.tr_self_scaling && FitConfig::default().tr_self_scaling);
        let off = SolveArgs { fast: true, tr_no_self_scaling: true, ..SolveArgs::default() }.track_config().unwrap();
        assert_eq!(off.fit, FitConfig { tr_self_scaling: false, ..FitConfig::default().fast() });
        // The IWE grid: 3 × 3 cells with --fast, 1 by default, a flag overrides both; 0 is
        // refused with the setting's name.
        assert_eq!((fast.fit.objective.iwe_scale, FitConfig::default().objective.iwe_scale), (3, 1));
        let fine = SolveArgs { fast: true, iwe_scale: Some(1), ..SolveArgs::default() }.track_config().unwrap();
        assert_eq!(
            fine.fit.objective,
            evhandfit::objective::total::ObjectiveConfig { iwe_scale: 1, ..FitConfig::default().fast().objective }
        );
        let zero = SolveArgs { iwe_scale: Some(0), ..SolveArgs::default() }.track_config().unwrap_err();
        assert!(format!("{zero:#}").contains("iwe_scale"), "{zero:#}");
    }
}
