//! Tracking a sequence window by window (REFERENCE.md §9–10): windows of a given length ending
//! every `stride` after the first annotated frame, each fitted with φ₀ = the previous window's
//! result, from an initialiser (the previous result, a constant-velocity extrapolation, or an
//! external prediction), with per-frame metrics where the folder has ground truth.

use hand_model::{HandModel, HandParams, KeypointOrder, NUM_PARAMS};

use crate::dataset::{GtFrame, Sequence};
use crate::events::EventStream;
use crate::metrics::{
    auc, camera_error, default_thresholds_mm, joint_errors_mm, mpjpe_2d_px, mpjpe_mm, pa_mpjpe_mm, palm_rotation_deg, pck_curve,
    reference_2d_errors, RootInMean,
};
use crate::objective::keypoints::Detections;
use crate::objective::total::Terms;
use crate::solve::lag::{fit_fixed_lag, LagConfig};
use crate::solve::uncertainty::Uncertainty;
use crate::solve::{fit_window_with, FitConfig, FitResult, FitWindow, IterationHook, PriorCentre};

/// How each window's fit starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitKind {
    /// The previous window's result.
    #[default]
    Previous,
    /// φ_{n−1} + (φ_{n−1} − φ_{n−2}) (translation, rotations and articulation; shape held).
    ConstantVelocity,
    /// An external prediction for the window's end (e.g. a network's), see [`Tracker`].
    External,
    /// The FlowNet's predicted flow turned into φ₁ from the previous result
    /// ([`crate::flownet`]), see [`Tracker`].
    #[serde(rename = "flownet")]
    FlowNet,
}

impl std::str::FromStr for InitKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "previous" | "previous-frame" => Ok(Self::Previous),
            "constant-velocity" | "cv" => Ok(Self::ConstantVelocity),
            "external" | "predictions" => Ok(Self::External),
            "flownet" => Ok(Self::FlowNet),
            _ => Err(format!("unknown initialiser {s:?} (previous, constant-velocity, external, flownet)")),
        }
    }
}

/// Tracking settings (serde: the `[track]` part of a config file).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackConfig {
    /// The per-window fit.
    pub fit: FitConfig,
    /// Window length (µs).
    pub window_us: i64,
    /// Distance between window ends (µs).
    pub stride_us: i64,
    /// Initialiser.
    pub init: InitKind,
    /// Windows with fewer events are not fitted (the initialiser is kept, and the frame says so).
    pub min_events: usize,
    /// Compute the per-frame uncertainty (2 × 61 extra evaluations per frame; with the fixed lag,
    /// 2 × N × 61 evaluations of the N windows).
    pub uncertainty: bool,
    /// At most this many windows (0: all).
    pub max_frames: usize,
    /// The flow → pose step of the FlowNet initialiser.
    pub flownet: crate::flownet::init::FlowInitConfig,
    /// Fixed-lag smoothing: the last N windows fitted together ([`crate::solve::lag`]; N = 1,
    /// the default, fits each window alone).
    pub lag: LagConfig,
    /// The automatic start's lift ([`crate::start`]).
    pub lift: crate::start::LiftConfig,
    /// When a track counts as lost and is restarted (with a restart given, [`Tracker::restart`]).
    pub lost: LostConfig,
    /// The keypoint network's crop around the hand expected at the window's end, over its hand
    /// crop (1.3× the hand's box, as trained): a wider one still holds a hand that the track has
    /// placed too far.
    pub detect_widen: f64,
}

/// A track is lost when the fitted keypoint term (mean ρ over the 21 keypoints, in σ²) stays
/// above `keypoint_loss` for `frames` frames in a row, or when the start of a fit leaves the
/// image; the next window is then started from a fresh lift of its own detections.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LostConfig {
    /// The keypoint term's threshold (τ = 2: ρ = 4 ln(1 + d²/4σ²); 6 is a mean error of ≈ 4σ).
    pub keypoint_loss: f64,
    /// Frames in a row above it.
    pub frames: usize,
}

impl Default for LostConfig {
    fn default() -> Self {
        Self { keypoint_loss: 6.0, frames: 3 }
    }
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            fit: FitConfig::default(),
            window_us: 66_667,
            stride_us: 66_667,
            init: InitKind::Previous,
            min_events: 200,
            uncertainty: false,
            max_frames: 0,
            flownet: Default::default(),
            lag: LagConfig::default(),
            lift: Default::default(),
            lost: LostConfig::default(),
            detect_widen: 1.5,
        }
    }
}

/// Metrics of one frame against ground truth (root-aligned, mm / px).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameMetrics {
    /// Root-aligned MPJPE, the mean over all 21 joints (the root's zero error included: the
    /// paper's and the reference code's convention).
    pub mpjpe_mm: f64,
    /// The same over the 20 non-root joints (21/20 of [`FrameMetrics::mpjpe_mm`]).
    #[serde(default)]
    pub mpjpe20_mm: f64,
    /// After similarity Procrustes.
    pub pa_mpjpe_mm: f64,
    /// Wrist-aligned 2-D error.
    pub mpjpe_2d_px: f64,
    /// MPJPE of the initialiser (21 joints).
    pub init_mpjpe_mm: f64,
    /// Camera-frame (unaligned) keypoint error, mean over 21 joints (mm).
    #[serde(default)]
    pub camera_mm: f64,
    /// Unaligned 2-D keypoint error in the image, mean over 21 joints (px).
    #[serde(default)]
    pub camera_2d_px: f64,
    /// The no-event baseline: the start pose held to this frame, root-aligned MPJPE (21 joints).
    #[serde(default)]
    pub hold_mpjpe_mm: f64,
    /// … and its camera-frame keypoint error (mm).
    #[serde(default)]
    pub hold_camera_mm: f64,
    /// The palm's rotation error (degrees, [`crate::metrics::palm_rotation_deg`]): how far the
    /// hand is turned from the truth.
    #[serde(default)]
    pub palm_deg: f64,
    /// … and the start held's.
    #[serde(default)]
    pub hold_palm_deg: f64,
}

/// One tracked window.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameResult {
    /// Window index.
    pub frame: usize,
    /// Window start (µs).
    pub t0: i64,
    /// Window end (µs).
    pub t1: i64,
    /// Annotation id at the window's end, when there is one.
    pub annotation: Option<usize>,
    /// Events in the window.
    pub events: usize,
    /// The fitted parameters (camera frame, `HandParams` layout of 61).
    pub params: Vec<f64>,
    /// The 21 keypoints (m, camera frame, OpenPose order).
    pub keypoints: Vec<[f64; 3]>,
    /// The terms at the result.
    pub terms: Option<Terms>,
    /// Solver iterations.
    pub iterations: u64,
    /// Wall time of the fit (s).
    pub seconds: f64,
    /// Wall time of the initialiser and the keypoint detector (s; the networks' inference and
    /// the FlowNet's flow → pose).
    #[serde(default)]
    pub init_seconds: f64,
    /// Why the solver stopped, or why the window was not fitted.
    pub status: String,
    /// Per-keypoint standard deviation (mm), when asked for.
    pub keypoint_std_mm: Option<Vec<f64>>,
    /// Against ground truth, when the folder has it at this time.
    pub metrics: Option<FrameMetrics>,
    /// A fast-motion frame against its 2-D ground truth ([`crate::metrics::reference_2d_errors`]):
    /// [px, palm-scaled].
    #[serde(default)]
    pub fast_2d: Option<[f64; 2]>,
}

/// Why tracking could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// No start pose.
    #[error("no start pose: the sequence has no MANO annotation and no external prediction covers its start")]
    NoStart,
    /// The solver failed.
    #[error("frame {frame}: {message}")]
    Solver {
        /// The window.
        frame: usize,
        /// argmin's message.
        message: String,
    },
    /// Bad settings.
    #[error("bad tracking settings: {0}")]
    Settings(String),
    /// The hand left the image.
    #[error("frame {frame}: the hand left the image (no vertex projects inside it)")]
    HandLeftImage {
        /// The window.
        frame: usize,
    },
}

/// Summary over frames with metrics.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Frames with ground truth.
    pub frames: usize,
    /// Mean MPJPE over 21 joints, the paper's convention (mm).
    pub mpjpe_mm: f64,
    /// Mean MPJPE over the 20 non-root joints (mm).
    #[serde(default)]
    pub mpjpe20_mm: f64,
    /// Mean PA-MPJPE (mm).
    pub pa_mpjpe_mm: f64,
    /// AUC of the PCK curve 0–100 mm (root excluded).
    pub auc: f64,
    /// Mean 2-D MPJPE (px).
    pub mpjpe_2d_px: f64,
    /// Mean MPJPE of the initialisers (mm).
    pub init_mpjpe_mm: f64,
    /// Mean camera-frame (unaligned) keypoint error (mm).
    #[serde(default)]
    pub camera_mm: f64,
    /// Mean unaligned 2-D keypoint error (px).
    #[serde(default)]
    pub camera_2d_px: f64,
    /// The no-event baseline, the start pose held: mean MPJPE (mm) …
    #[serde(default)]
    pub hold_mpjpe_mm: f64,
    /// … and mean camera-frame keypoint error (mm).
    #[serde(default)]
    pub hold_camera_mm: f64,
    /// Mean palm rotation error (degrees) …
    #[serde(default)]
    pub palm_deg: f64,
    /// … and the start held's.
    #[serde(default)]
    pub hold_palm_deg: f64,
    /// Mean MPJPE over the first, middle and last third of the frames with ground truth (mm):
    /// whether the error grows along the sequence.
    #[serde(default)]
    pub thirds_mpjpe_mm: [f64; 3],
    /// How well the per-frame keypoint σ (`--uncertainty`) covers the camera-frame keypoint
    /// errors (None without σ).
    #[serde(default)]
    pub calibration: Option<Calibration>,
    /// Fast-motion frames scored in 2-D.
    #[serde(default)]
    pub fast_frames: usize,
    /// Their mean 2-D MPJPE (px, the reference's root-aligned mean over 21 joints).
    #[serde(default)]
    pub fast_mpjpe_2d_px: f64,
    /// Their mean palm-scaled 2-D MPJPE.
    #[serde(default)]
    pub fast_mpjpe_2d_scaled: f64,
    /// Median fit time per frame (ms).
    pub median_ms: f64,
    /// Mean iterations.
    pub mean_iterations: f64,
}

/// The calibration of keypoint standard deviations σ_k = sqrt(trace Σ_k) against the
/// camera-frame keypoint errors e_k = ‖p_k − g_k‖. A calibrated Gaussian of equal spread in each
/// axis puts P(χ²₃ ≤ 3) = 61 % of the errors within 1σ and P(χ²₃ ≤ 12) = 99 % within 2σ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Keypoints with both a σ and ground truth.
    pub keypoints: usize,
    /// The share with e ≤ σ.
    pub within_1sigma: f64,
    /// The share with e ≤ 2σ.
    pub within_2sigma: f64,
    /// Pearson's correlation of σ with e over those keypoints (None where it is undefined, and
    /// for pooled summaries).
    pub correlation: Option<f64>,
}

/// [`Calibration`] of (σ, e) pairs (mm); None for none.
pub fn calibration(pairs: &[(f64, f64)]) -> Option<Calibration> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let share = |k: f64| pairs.iter().filter(|(s, e)| *e <= k * s).count() as f64 / n;
    let (ms, me) = (pairs.iter().map(|p| p.0).sum::<f64>() / n, pairs.iter().map(|p| p.1).sum::<f64>() / n);
    let (mut sse, mut sss, mut sxy) = (0.0, 0.0, 0.0);
    for (s, e) in pairs {
        (sss, sse, sxy) = (sss + (s - ms).powi(2), sse + (e - me).powi(2), sxy + (s - ms) * (e - me));
    }
    let correlation = (sss > 0.0 && sse > 0.0).then(|| sxy / (sss * sse).sqrt());
    Some(Calibration { keypoints: pairs.len(), within_1sigma: share(1.0), within_2sigma: share(2.0), correlation })
}

/// Summary of `frames` (None when none has ground truth).
pub fn summarise(frames: &[FrameResult], gt_keypoints: &dyn Fn(&FrameResult) -> Option<[[f64; 3]; 21]>) -> Option<Summary> {
    let with: Vec<&FrameResult> = frames.iter().filter(|f| f.metrics.is_some()).collect();
    let fast: Vec<[f64; 2]> = frames.iter().filter_map(|f| f.fast_2d).collect();
    if with.is_empty() && fast.is_empty() {
        return None;
    }
    let n = with.len().max(1) as f64;
    let fast_mean = |k: usize| if fast.is_empty() { 0.0 } else { fast.iter().map(|e| e[k]).sum::<f64>() / fast.len() as f64 };
    let mean = |g: &dyn Fn(&FrameMetrics) -> f64| {
        if with.is_empty() {
            0.0
        } else {
            with.iter().map(|f| f.metrics.as_ref().map_or(0.0, g)).sum::<f64>() / n
        }
    };
    let mut errors = vec![];
    for f in &with {
        if let (Some(gt), Ok(kp)) = (gt_keypoints(f), <[[f64; 3]; 21]>::try_from(f.keypoints.as_slice())) {
            if let Ok(e) = joint_errors_mm(&kp, &gt, 0) {
                errors.extend(e.into_iter().skip(1));
            }
        }
    }
    let mut sigma_error = vec![];
    for f in &with {
        if let (Some(gt), Some(sd)) = (gt_keypoints(f), &f.keypoint_std_mm) {
            for ((k, g), s) in f.keypoints.iter().zip(&gt).zip(sd) {
                sigma_error.push((*s, 1000.0 * ((k[0] - g[0]).powi(2) + (k[1] - g[1]).powi(2) + (k[2] - g[2]).powi(2)).sqrt()));
            }
        }
    }
    let mut ms: Vec<f64> = frames.iter().filter(|f| f.terms.is_some()).map(|f| f.seconds * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    Some(Summary {
        frames: with.len(),
        mpjpe_mm: mean(&|m| m.mpjpe_mm),
        mpjpe20_mm: mean(&|m| m.mpjpe20_mm),
        pa_mpjpe_mm: mean(&|m| m.pa_mpjpe_mm),
        auc: auc(&pck_curve(&errors, &default_thresholds_mm())),
        mpjpe_2d_px: mean(&|m| m.mpjpe_2d_px),
        init_mpjpe_mm: mean(&|m| m.init_mpjpe_mm),
        camera_mm: mean(&|m| m.camera_mm),
        camera_2d_px: mean(&|m| m.camera_2d_px),
        hold_mpjpe_mm: mean(&|m| m.hold_mpjpe_mm),
        hold_camera_mm: mean(&|m| m.hold_camera_mm),
        palm_deg: mean(&|m| m.palm_deg),
        hold_palm_deg: mean(&|m| m.hold_palm_deg),
        thirds_mpjpe_mm: thirds(&with.iter().filter_map(|f| f.metrics.map(|m| m.mpjpe_mm)).collect::<Vec<_>>()),
        calibration: calibration(&sigma_error),
        fast_frames: fast.len(),
        fast_mpjpe_2d_px: fast_mean(0),
        fast_mpjpe_2d_scaled: fast_mean(1),
        median_ms: ms.get(ms.len() / 2).copied().unwrap_or(0.0),
        mean_iterations: frames.iter().map(|f| f.iterations as f64).sum::<f64>() / frames.len().max(1) as f64,
    })
}

/// The means of the first, middle and last third of `v` (in order; a third of k = ⌊n/3⌋ values
/// each for the first and last, the middle the rest; all zero for fewer than three values).
pub fn thirds(v: &[f64]) -> [f64; 3] {
    let k = v.len() / 3;
    if k == 0 {
        return [0.0; 3];
    }
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    [mean(&v[..k]), mean(&v[k..v.len() - k]), mean(&v[v.len() - k..])]
}

/// The ground-truth keypoints of annotation `id` (OpenPose order), from its joints or its MANO
/// parameters.
pub fn gt_keypoints(model: &HandModel, seq: &Sequence, id: usize) -> Option<[[f64; 3]; 21]> {
    let f = seq.frames.iter().find(|f| f.id == id)?;
    f.joints.or_else(|| f.params.map(|p| model.forward(&p).keypoints(KeypointOrder::OpenPose)))
}

/// The windows' end times: every `stride` after `start` until the last event.
pub fn window_ends(start_us: i64, last_us: i64, cfg: &TrackConfig) -> Vec<i64> {
    let mut ends = vec![];
    let mut t = start_us + cfg.stride_us;
    while t <= last_us && (cfg.max_frames == 0 || ends.len() < cfg.max_frames) {
        ends.push(t);
        t += cfg.stride_us;
    }
    ends
}

/// φ_b + (φ_b − φ_a) on translation, rotations and articulation; the shape of φ_b.
pub fn constant_velocity(a: &HandParams, b: &HandParams) -> HandParams {
    let (va, vb) = (a.to_vec(), b.to_vec());
    let v: Vec<f64> = (0..NUM_PARAMS).map(|i| if i >= 51 { vb[i] } else { 2.0 * vb[i] - va[i] }).collect();
    HandParams::try_from_slice(&v).unwrap_or(*b)
}

/// A window about to be fitted (what a live view needs to set itself up).
#[derive(Debug, Clone, Copy)]
pub struct FrameStart<'a> {
    /// Window index.
    pub frame: usize,
    /// The window (its span, φ₀ and events as the objective sees them).
    pub win: &'a FitWindow<'a>,
    /// Annotation id at the window's end.
    pub annotation: Option<usize>,
    /// The start of the fit.
    pub init: &'a HandParams,
}

/// A learned initialiser: (window, t0, t1, φ₀) → the start of the fit, or a message why not.
pub type LearnedInit<'a> = dyn Fn(&crate::events::Window<'_>, i64, i64, &HandParams) -> Result<HandParams, String> + 'a;

/// A keypoint detector: (window, (t0, t1), the pose expected at t1, whose projected hand is
/// the crop) → the keypoints at t1 ([`crate::flownet::keynet::KeypointNet::detect_around`]).
pub type Detector<'a> = dyn Fn(&crate::events::Window<'_>, (i64, i64), &HandParams) -> Result<Detections, String> + 'a;

/// A restart: (window, (t0, t1)) → a fresh pose at t1 from the window alone (the automatic
/// start, [`crate::start::auto_start`]), None where it finds no hand.
pub type Restart<'a> = dyn Fn(&crate::events::Window<'_>, (i64, i64)) -> Option<HandParams> + 'a;

/// What [`Tracker::run`] asks before each fit for a per-iteration hook (None: no live view).
pub type HookFor<'a> = dyn FnMut(&FrameStart<'_>) -> Option<IterationHook> + 'a;

/// What [`Tracker::run`] calls with each finished frame: the frame, its fit (None when the window was
/// not fitted), φ₀ and the initialiser.
pub type OnFrame<'a> = dyn FnMut(&FrameResult, Option<&FitResult>, &HandParams, &HandParams) + 'a;

/// The tracking of one sequence (its prepared events, [`Sequence::events`]) window by window.
pub struct Tracker<'a> {
    /// The hand model.
    pub model: &'a HandModel,
    /// The sequence (camera and annotations).
    pub seq: &'a Sequence,
    /// Its events.
    pub events: &'a EventStream,
    /// Windows, initialiser and fit.
    pub cfg: &'a TrackConfig,
    /// A prediction for a window ending at t (used by [`InitKind::External`]; the previous
    /// result where it has none).
    pub external: &'a dyn Fn(i64) -> Option<HandParams>,
    /// The initialiser of [`InitKind::FlowNet`] (where it fails, or is None, the previous
    /// result is used and the frame's status says so).
    pub learned: Option<&'a LearnedInit<'a>>,
    /// The keypoint detector whose keypoints each window's fit reads (the keypoint term,
    /// weighted by `cfg.fit.objective.lambda_keypoints`), None for none.
    pub detector: Option<&'a Detector<'a>>,
    /// How a lost track restarts ([`TrackConfig::lost`]); None: it does not (a start outside
    /// the image is then an error).
    pub restart: Option<&'a Restart<'a>>,
}

/// No predictions (every start other than [`InitKind::External`]).
pub fn no_predictions(_: i64) -> Option<HandParams> {
    None
}

/// Where a frame sits: its window, events, annotation and the initialiser's time.
#[derive(Debug, Clone, Copy)]
struct Span {
    frame: usize,
    t0: i64,
    t1: i64,
    events: usize,
    annotation: Option<usize>,
    init_seconds: f64,
}

/// What the fit of a frame reports.
#[derive(Debug, Clone, Default)]
struct Fitted {
    terms: Option<Terms>,
    iterations: u64,
    seconds: f64,
    keypoint_std_mm: Option<Vec<f64>>,
}

impl Tracker<'_> {
    /// The frame's result: its parameters and keypoints, scored against the ground truth where
    /// the folder has it (beside the start held, `hold_kp`).
    fn score(
        &self,
        hold_kp: &[[f64; 3]; 21],
        at: Span,
        (init, params): (&HandParams, &HandParams),
        fitted: Fitted,
        status: String,
    ) -> FrameResult {
        let Tracker { model, seq, .. } = *self;
        let cam = seq.camera;
        let Span { frame, t0, t1, events, annotation, init_seconds } = at;
        let keypoints = model.forward(params).keypoints(KeypointOrder::OpenPose);
        let metrics = annotation.and_then(|id| gt_keypoints(model, seq, id)).and_then(|gt| {
            let init_kp = model.forward(init).keypoints(KeypointOrder::OpenPose);
            let px = |k: &[[f64; 3]; 21]| -> Vec<[f64; 2]> { k.iter().map(|x| cam.pinhole_project(x)).collect() };
            Some(FrameMetrics {
                mpjpe_mm: mpjpe_mm(&keypoints, &gt, 0, RootInMean::Include).ok()?,
                mpjpe20_mm: mpjpe_mm(&keypoints, &gt, 0, RootInMean::Exclude).ok()?,
                pa_mpjpe_mm: pa_mpjpe_mm(&keypoints, &gt).ok()?,
                mpjpe_2d_px: mpjpe_2d_px(&px(&keypoints), &px(&gt), 0).ok()?,
                init_mpjpe_mm: mpjpe_mm(&init_kp, &gt, 0, RootInMean::Include).ok()?,
                camera_mm: camera_error(&keypoints, &gt, 1000.0).ok()?,
                camera_2d_px: camera_error(&px(&keypoints), &px(&gt), 1.0).ok()?,
                hold_mpjpe_mm: mpjpe_mm(hold_kp, &gt, 0, RootInMean::Include).ok()?,
                hold_camera_mm: camera_error(hold_kp, &gt, 1000.0).ok()?,
                palm_deg: palm_rotation_deg(&keypoints, &gt).ok()?,
                hold_palm_deg: palm_rotation_deg(hold_kp, &gt).ok()?,
            })
        });
        let fast_2d = match (annotation.and_then(|id| seq.frames.iter().find(|f| f.id == id)), &seq.fast_camera) {
            (Some(GtFrame { joints_2d: Some(gt), .. }), Some(fc)) => {
                let px: Vec<[f64; 2]> = keypoints.iter().map(|x| fc.pinhole_project(x)).collect();
                reference_2d_errors(&px, gt, 0, 9).ok().map(|(a, b)| [a, b])
            }
            _ => None,
        };
        FrameResult {
            fast_2d,
            frame,
            t0,
            t1,
            annotation,
            events,
            params: params.to_vec(),
            keypoints: keypoints.to_vec(),
            terms: fitted.terms,
            iterations: fitted.iterations,
            seconds: fitted.seconds,
            init_seconds,
            status,
            keypoint_std_mm: fitted.keypoint_std_mm,
            metrics,
        }
    }

    /// The start of window (t0, t1)'s fit from the initialiser, with the prediction it used
    /// (External) and a note when it fell back on the previous frame.
    fn start_of(
        &self,
        w: &crate::events::Window<'_>,
        (t0, t1): (i64, i64),
        prev: &HandParams,
        prev2: &HandParams,
    ) -> (HandParams, Option<HandParams>, Option<String>) {
        let cfg = self.cfg;
        let prediction = if cfg.init == InitKind::External { (self.external)(t1) } else { None };
        let (init, note) = match cfg.init {
            InitKind::Previous => (*prev, None),
            InitKind::ConstantVelocity => (constant_velocity(prev2, prev), None),
            InitKind::External => (prediction.unwrap_or(*prev), None),
            InitKind::FlowNet if w.len() < cfg.min_events => (*prev, None),
            InitKind::FlowNet => match self.learned.map(|f| f(w, t0, t1, prev)) {
                Some(Ok(p)) => (p, None),
                Some(Err(e)) => (*prev, Some(format!("flownet initialiser failed ({e}); previous frame used"))),
                None => (*prev, Some("no flownet initialiser given; previous frame used".into())),
            },
        };
        (init, prediction, note)
    }

    /// The detector's keypoints of window `w` in the crop around `init` (None without a
    /// detector, without λ_kp, or where it fails).
    fn detect(&self, w: &crate::events::Window<'_>, span: (i64, i64), init: &HandParams) -> Option<Detections> {
        let d = self.detector.filter(|_| self.cfg.fit.objective.lambda_keypoints != 0.0)?;
        d(w, span, init).ok()
    }

    /// A restart's pose when the track is lost (`lost` frames in a row above the keypoint
    /// threshold, or a start `init` outside the image), resetting the count; None otherwise.
    fn restart_if_lost(&self, w: &crate::events::Window<'_>, span: (i64, i64), init: &HandParams, lost: &mut usize) -> Option<HandParams> {
        let r = self.restart?;
        if *lost < self.cfg.lost.frames.max(1) && self.in_image(init) {
            return None;
        }
        let p = r(w, span)?;
        *lost = 0;
        Some(p)
    }

    /// Counts a frame whose fitted keypoint term is above the threshold (see [`LostConfig`]).
    fn count_lost(&self, terms: &Terms, win: &FitWindow<'_>, lost: &mut usize) {
        if win.detections().is_some() && self.cfg.fit.objective.lambda_keypoints != 0.0 {
            *lost = if terms.keypoints > self.cfg.lost.keypoint_loss { *lost + 1 } else { 0 };
        }
    }

    /// Whether any vertex of the hand at `p` projects inside the image.
    fn in_image(&self, p: &HandParams) -> bool {
        let cam = self.seq.camera;
        self.model.forward(p).vertices.iter().any(|v| {
            let q = cam.pinhole_project(v);
            v[2] > 0.0 && q[0] >= 0.0 && q[1] >= 0.0 && q[0] < cam.width as f64 && q[1] < cam.height as f64
        })
    }

    /// Tracks from `start` at `start_us`. `done` holds frames finished by an earlier,
    /// interrupted run: tracking resumes after the last of them. `hook_for` may give each fit a
    /// per-iteration hook (a live view). `on_frame` sees every new frame as it is finished, with
    /// its fit (to save it, log it, show progress). With fixed-lag smoothing (`cfg.lag.frames`
    /// above 1) a frame is finished when it leaves the lag, and its result is the last joint
    /// fit's estimate of it: `on_frame` gets no fit and `hook_for` is not asked.
    pub fn run(
        &self,
        (start, start_us): (&HandParams, i64),
        done: &[FrameResult],
        hook_for: &mut HookFor<'_>,
        on_frame: &mut OnFrame<'_>,
    ) -> Result<Vec<FrameResult>, TrackError> {
        let Tracker { model, seq, events, cfg, .. } = *self;
        if cfg.window_us <= 0 || cfg.stride_us <= 0 {
            return Err(TrackError::Settings(format!("window {} µs and stride {} µs must be positive", cfg.window_us, cfg.stride_us)));
        }
        let cam = seq.camera;
        let last = events.t.last().copied().unwrap_or(start_us);
        let ends = window_ends(start_us, last, cfg);
        let mut out: Vec<FrameResult> = done.to_vec();
        let param_of = |f: &FrameResult| HandParams::try_from_slice(&f.params).unwrap_or(*start);
        let prev = out.last().map(param_of).unwrap_or(*start);
        let prev2 = if out.len() >= 2 { param_of(&out[out.len() - 2]) } else { prev };
        // The no-event baseline every frame is scored beside: the start pose held.
        let hold_kp = model.forward(start).keypoints(KeypointOrder::OpenPose);
        if cfg.lag.frames > 1 {
            self.run_lag(&ends, [prev2, prev], &hold_kp, &mut out, on_frame)?;
            return Ok(out);
        }
        let (mut prev, mut prev2) = (prev, prev2);
        let mut lost = 0;
        for (frame, &t1) in ends.iter().enumerate().skip(out.len()) {
            let t0 = t1 - cfg.window_us;
            let w = events.window(t0, t1);
            let t_init = std::time::Instant::now();
            let (mut init, prediction, mut init_note) = self.start_of(&w, (t0, t1), &prev, &prev2);
            if let Some(p) = self.restart_if_lost(&w, (t0, t1), &init, &mut lost) {
                (init, prev) = (p, p);
                init_note = Some(init_note.map_or_else(|| "restarted".to_string(), |n| format!("restarted; {n}")));
            }
            let detections = if w.len() >= cfg.min_events { self.detect(&w, (t0, t1), &init) } else { None };
            let init_seconds = t_init.elapsed().as_secs_f64();
            let annotation = seq.frames.iter().find(|f| (f.t_us - t1).abs() <= 500).map(|f| f.id);
            let (params, fit, status) = if w.len() < cfg.min_events {
                (init, None, format!("not fitted: {} events (< {})", w.len(), cfg.min_events))
            } else {
                if !self.in_image(&init) {
                    return Err(TrackError::HandLeftImage { frame });
                }
                let mut fcfg = cfg.fit.clone();
                fcfg.uncertainty = cfg.uncertainty;
                fcfg.prior_centre = cfg.fit.prior_centre.resolve(prediction.is_some());
                let win = FitWindow::new(model, &cam, w, (t0, t1), &prev, &fcfg.objective).with_detections(detections);
                let hook = hook_for(&FrameStart { frame, win: &win, annotation, init: &init });
                let r = fit_window_with(&win, &init, &fcfg, hook).map_err(|e| TrackError::Solver { frame, message: e.to_string() })?;
                self.count_lost(&r.terms, &win, &mut lost);
                (r.params, Some(r.clone()), r.termination.clone())
            };
            let status = match init_note {
                Some(n) => format!("{status}; {n}"),
                None => status,
            };
            let fitted = Fitted {
                terms: fit.as_ref().map(|r| r.terms.clone()),
                iterations: fit.as_ref().map_or(0, |r| r.iterations),
                seconds: fit.as_ref().map_or(0.0, |r| r.seconds),
                keypoint_std_mm: fit.as_ref().and_then(|r| r.uncertainty.as_ref().map(|u: &Uncertainty| u.keypoint_std_mm.clone())),
            };
            let at = Span { frame, t0, t1, events: w.len(), annotation, init_seconds };
            let result = self.score(&hold_kp, at, (&init, &params), fitted, status);
            on_frame(&result, fit.as_ref(), &prev, &init);
            out.push(result);
            prev2 = prev;
            prev = params;
        }
        Ok(out)
    }

    /// [`Tracker::run`] with fixed-lag smoothing ([`crate::solve::lag`]): each new window joins
    /// the last N − 1 in one fit, from their current estimates and the new window's
    /// initialiser, with the two frames before them held; a frame leaving the lag is finished.
    fn run_lag(
        &self,
        ends: &[i64],
        mut held: [HandParams; 2],
        hold_kp: &[[f64; 3]; 21],
        out: &mut Vec<FrameResult>,
        on_frame: &mut OnFrame<'_>,
    ) -> Result<(), TrackError> {
        let Tracker { model, seq, events, cfg, .. } = *self;
        let cam = seq.camera;
        struct Pending<'e> {
            at: Span,
            init: HandParams,
            towards: crate::solve::lag::Towards,
            win: FitWindow<'e>,
            estimate: HandParams,
            fitted: Fitted,
            status: String,
        }
        let mut pending: std::collections::VecDeque<Pending<'_>> = std::collections::VecDeque::new();
        let mut lost = 0;
        let mut finish = |p: Pending<'_>, out: &mut Vec<FrameResult>| {
            let result = self.score(hold_kp, p.at, (&p.init, &p.estimate), p.fitted, p.status);
            on_frame(&result, None, &p.win.p0, &p.init);
            out.push(result);
        };
        for (frame, &t1) in ends.iter().enumerate().skip(out.len()) {
            let t0 = t1 - cfg.window_us;
            let w = events.window(t0, t1);
            let t_init = std::time::Instant::now();
            let prev = pending.back().map_or(held[1], |p| p.estimate);
            let prev2 = match pending.len() {
                0 => held[0],
                1 => held[1],
                n => pending[n - 2].estimate,
            };
            let (mut init, prediction, mut note) = self.start_of(&w, (t0, t1), &prev, &prev2);
            if let Some(p) = self.restart_if_lost(&w, (t0, t1), &init, &mut lost) {
                init = p;
                note = Some(note.map_or_else(|| "restarted".to_string(), |n| format!("restarted; {n}")));
            }
            // A prediction splits the window's motion prior as the single-window fit's centre
            // between φ₀ and the start does.
            let towards = match cfg.fit.prior_centre.resolve(prediction.is_some()) {
                PriorCentre::Start => Some((init, cfg.fit.prior_start_weight)),
                _ => None,
            };
            let detections = if w.len() >= cfg.min_events { self.detect(&w, (t0, t1), &init) } else { None };
            let init_seconds = t_init.elapsed().as_secs_f64();
            if !self.in_image(&init) {
                return Err(TrackError::HandLeftImage { frame });
            }
            let annotation = seq.frames.iter().find(|f| (f.t_us - t1).abs() <= 500).map(|f| f.id);
            let at = Span { frame, t0, t1, events: w.len(), annotation, init_seconds };
            let win = FitWindow::new(model, &cam, w, (t0, t1), &prev, &cfg.fit.objective).with_detections(detections);
            pending.push_back(Pending {
                at,
                init,
                towards,
                win,
                estimate: init,
                fitted: Fitted::default(),
                status: note.unwrap_or_default(),
            });
            if pending.len() > cfg.lag.frames {
                if let Some(p) = pending.pop_front() {
                    held = [held[1], p.estimate];
                    finish(p, out);
                }
            }
            let starts: Vec<HandParams> = pending.iter().map(|p| p.estimate).collect();
            let towards = pending.iter().map(|p| p.towards).collect();
            let fit_cfg = FitConfig { uncertainty: cfg.uncertainty, ..cfg.fit.clone() };
            let r = fit_fixed_lag(pending.iter_mut().map(|p| &mut p.win).collect(), held, (&starts, towards), &fit_cfg, cfg.lag.lambda_cv)
                .map_err(|e| TrackError::Solver { frame, message: e.to_string() })?;
            let n = pending.len();
            for (k, (p, (e, t))) in pending.iter_mut().zip(r.params.iter().zip(r.terms)).enumerate() {
                p.estimate = *e;
                p.fitted.terms = Some(t);
                let scale = if p.win.detections().is_some() { cfg.lag.sigma_scale_keypoints } else { cfg.lag.sigma_scale };
                p.fitted.keypoint_std_mm = r.keypoint_std_mm.as_ref().and_then(|s| s.get(k)).map(|s| s.iter().map(|v| v * scale).collect());
                if k + 1 == n {
                    if let Some(t) = &p.fitted.terms {
                        self.count_lost(t, &p.win, &mut lost);
                    }
                    // The newest frame carries the joint fit's cost: one fit per frame.
                    (p.fitted.iterations, p.fitted.seconds) = (r.iterations, r.seconds);
                    let lag = format!("fixed lag {n}: {} iterations", r.iterations);
                    p.status = if p.status.is_empty() { lag } else { format!("{lag}; {}", p.status) };
                }
            }
        }
        while let Some(p) = pending.pop_front() {
            finish(p, out);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calibration by hand: errors 1, 3, 5 against σ 2, 2, 2 are 1/3 within 1σ and 2/3
    /// within 2σ; σ proportional to the errors correlates exactly; equal σ has no correlation.
    #[test]
    fn calibration_by_hand() {
        let c = calibration(&[(2.0, 1.0), (2.0, 3.0), (2.0, 5.0)]).unwrap();
        assert_eq!((c.keypoints, c.within_1sigma, c.within_2sigma, c.correlation), (3, 1.0 / 3.0, 2.0 / 3.0, None));
        let c = calibration(&[(1.0, 2.0), (2.0, 4.0), (4.0, 8.0)]).unwrap();
        assert!((c.correlation.unwrap() - 1.0).abs() < 1e-12 && c.within_1sigma == 0.0 && c.within_2sigma == 1.0);
        assert!(calibration(&[]).is_none());
    }

    /// Thirds: ⌊n/3⌋ values at each end, the rest in the middle; nothing below three values.
    #[test]
    fn thirds_split_the_frames_in_order() {
        assert_eq!(thirds(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]), [1.5, 4.0, 6.5]);
        assert_eq!(thirds(&[1.0, 2.0, 3.0]), [1.0, 2.0, 3.0]);
        assert_eq!(thirds(&[1.0, 2.0]), [0.0; 3]);
    }

    #[test]
    fn window_ends_step_by_the_stride_and_stop_at_the_data() {
        let cfg = TrackConfig { stride_us: 10, max_frames: 0, ..TrackConfig::default() };
        assert_eq!(window_ends(100, 135, &cfg), vec![110, 120, 130]);
        assert_eq!(window_ends(100, 105, &cfg), Vec::<i64>::new());
        let capped = TrackConfig { max_frames: 2, ..cfg };
        assert_eq!(window_ends(100, 1000, &capped), vec![110, 120]);
    }

    /// Constant velocity extrapolates translation, rotations and articulation linearly and holds
    /// the shape.
    #[test]
    fn constant_velocity_extrapolates_all_but_the_shape() {
        let mut a = HandParams::zeros();
        let mut b = HandParams::zeros();
        a.trans = [0.0, 0.0, 0.4];
        b.trans = [0.01, 0.0, 0.41];
        b.pose[5] = 0.2;
        a.betas[0] = 1.0;
        b.betas[0] = 0.5;
        let c = constant_velocity(&a, &b);
        assert!((c.trans[0] - 0.02).abs() < 1e-15 && (c.trans[2] - 0.42).abs() < 1e-15);
        assert!((c.pose[5] - 0.4).abs() < 1e-15);
        assert_eq!(c.betas[0], 0.5);
    }

    #[test]
    fn initialisers_parse_by_name_and_refuse_others() {
        assert_eq!("previous".parse::<InitKind>(), Ok(InitKind::Previous));
        assert_eq!("constant-velocity".parse::<InitKind>(), Ok(InitKind::ConstantVelocity));
        assert_eq!("external".parse::<InitKind>(), Ok(InitKind::External));
        assert_eq!("flownet".parse::<InitKind>(), Ok(InitKind::FlowNet));
        assert!("flow-net".parse::<InitKind>().unwrap_err().contains("unknown initialiser"));
        // The config-file spelling is the flag's.
        let c: TrackConfig = toml::from_str("init = \"flownet\"\n").unwrap();
        assert_eq!(c.init, InitKind::FlowNet);
    }

    /// A TOML config fills in what it leaves out and refuses unknown keys.
    #[test]
    fn configs_are_partial_and_strict() {
        let c: TrackConfig = toml::from_str("window_us = 5000\n[fit]\nsolver = \"adam\"\n[fit.objective]\nlambda_cm = 1.5\n").unwrap();
        assert_eq!((c.window_us, c.fit.solver, c.fit.objective.lambda_cm), (5000, crate::solve::SolverKind::Adam, 1.5));
        assert_eq!(c.fit.objective.lambda_smooth, crate::objective::total::ObjectiveConfig::fit().lambda_smooth);
        assert!(toml::from_str::<TrackConfig>("windw_us = 5000\n").is_err());
        assert!(toml::from_str::<TrackConfig>("[fit.objective]\nlamda_cm = 1.0\n").is_err());
    }

    /// docs/CONFIG.md's blocks parse to what it says they are: the defaults, and the fast
    /// setting (`FitConfig::fast`, what `--fast` sets).
    #[test]
    fn the_config_docs_blocks_are_the_defaults_and_the_fast_setting() {
        let doc = include_str!("../docs/CONFIG.md");
        let blocks: Vec<&str> = doc.split("```toml\n").skip(1).map(|b| b.split("```").next().unwrap_or("")).collect();
        assert_eq!(blocks.len(), 2, "docs/CONFIG.md's TOML blocks");
        let shown: TrackConfig = toml::from_str(blocks[0]).unwrap();
        assert_eq!(shown, TrackConfig::default());
        let fast: TrackConfig = toml::from_str(blocks[1]).unwrap();
        let expect = TrackConfig { fit: TrackConfig::default().fit.fast(), ..TrackConfig::default() };
        assert_eq!(fast, expect);
    }
}
