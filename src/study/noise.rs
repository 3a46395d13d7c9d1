//! The paper's σ-noise fitting experiment (REFERENCE.md §9): triples of consecutive annotated
//! frames (k − 1, k, k + 1); frame k is held at ground truth, the outer two are perturbed (the
//! paper's protocol, [`crate::solve::perturb`]) and fitted; ΔMPJPE = after − before, mean over
//! the two fitted frames and the samples.
//!
//! The two fits decouple: every term of the objective couples only the two ends of one window
//! (the smoothness term is per consecutive pair), and frame k is fixed. Frame k + 1 is the end
//! of window [t_k, t_{k+1}] from φ_k; frame k − 1 is the *start* of window [t_{k−1}, t_k], which
//! is fitted as the end of the time-reversed window ([`reversed`]: t ↦ t_{k−1} + t_k − t,
//! polarity flipped) from φ_k — a warp to t̃ = 1 of the reversed window is a warp to t̃ = 0 of
//! the original, so the IWE, edge and smoothness terms are the original's at that frame, up to
//! the mesh flow's vertex speeds: they are chords to the window's end, which for the reversed
//! window is frame k − 1. With the samples {0, 1} the two objectives agree to rounding, with the
//! reference code's 4 samples to within 2 % (`tests/objectives.rs`).

use std::collections::BTreeMap;

use hand_model::params::BETAS;
use hand_model::{HandModel, HandParams, KeypointOrder};

use super::journal::{cell_mean, Journal, Key, Record, StudyError};
use super::{run_units, Unit};
use crate::camera::Camera;
use crate::dataset::Sequence;
use crate::events::{EventStream, Window};
use crate::metrics::{mpjpe_mm, pa_mpjpe_mm, RootInMean};
use crate::objective::edge::EdgeForm;
use crate::objective::keypoints::Detections;
use crate::objective::total::ObjectiveConfig;
use crate::sim::{simulate, Gesture, Motion, SimConfig};
use crate::solve::joint::fit_constant_velocity;
use crate::solve::problem::Bounds;
use crate::solve::{fit_window, perturb, FitConfig, FitWindow, SolverKind};
use crate::track::constant_velocity;

pub use crate::events::reversed;

/// The paper's published table (REFERENCE.md §9, EvRealHands): σ, initial MPJPE, IWE-to-vertex
/// ΔMPJPE, vertex-to-event ΔMPJPE (mm).
pub const PAPER_TABLE: [[f64; 4]; 5] = [
    [0.16, 23.25, -1.95, 3.40],
    [0.20, 28.90, -2.98, 0.81],
    [0.24, 34.44, -3.40, -0.81],
    [0.28, 39.87, -3.84, -0.53],
    [0.32, 45.16, -5.35, -1.55],
];

/// Where a row's fit starts (for a [`RowKind::Baseline`] row: its estimate, unfitted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Start {
    /// The perturbed ground truth, clamped into the anatomical joint box (the protocol; every
    /// row that starts here starts from the same point, and the initial MPJPE is its error).
    #[default]
    Perturbed,
    /// The learned initialiser's prediction from the middle frame's ground truth and the window's
    /// events (the perturbation is not used; ΔMPJPE is still against the perturbed start).
    FlowNet,
    /// φ₀, the middle frame (the prior's centre; the perturbation is not used).
    #[serde(rename = "phi0")]
    Phi0,
    /// Constant velocity from the ground-truth neighbours: φ_k + (φ_k − φ_{k∓1}) for frame
    /// k ± 1 (shape held), a baseline that has the other outer frame's ground truth.
    ConstantVelocity,
}

/// What a row is, for the reader of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RowKind {
    /// No events: the row's start is its estimate ([`Start::Phi0`]: what a fit with no event
    /// term gives; [`Start::ConstantVelocity`]).
    Baseline,
    /// The paper's objective and protocol.
    Paper,
    /// This project's fits.
    #[default]
    Ours,
}

/// How a row estimates the triple's outer frames k ∓ 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Combine {
    /// Two fits, one per window.
    #[default]
    Separate,
    /// The two fits combined afterwards: each outer frame becomes φ_k ± v̄, v̄ = ½((φ_{k+1} −
    /// φ_k) + (φ_k − φ_{k−1})) of the fits (shape: their mean) ([`symmetric_velocity`]).
    Averaged,
    /// One fit of both windows with one velocity, φ_{k±1} = φ_k ± v
    /// ([`crate::solve::joint::fit_constant_velocity`]; the row's start is not used: v starts at 0).
    Joint,
}

/// One row of the study's table: an objective, a solver and a start.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Row {
    /// Its name in the table.
    pub name: String,
    /// Baseline, paper or ours.
    #[serde(default)]
    pub kind: RowKind,
    /// The fit (objective, solver, limits); unused by a baseline.
    pub fit: FitConfig,
    /// Where the fit starts.
    #[serde(default)]
    pub start: Start,
    /// How the triple's two outer frames are estimated: two fits, or under constant velocity
    /// through the middle frame from both windows' events.
    #[serde(default)]
    pub combine: Combine,
    /// The fit also reads the keypoint network's 21 keypoints of its window (the keypoint term,
    /// λ_kp of the row's objective; the crop around φ_k's projected hand, [`Networks::detector`]).
    #[serde(default)]
    pub keypoints: bool,
}

impl Row {
    fn named(mut self, name: &str) -> Self {
        self.name = name.into();
        self
    }

    fn new(name: &str, kind: RowKind, fit: FitConfig) -> Self {
        Self { name: name.into(), kind, fit, start: Start::Perturbed, combine: Combine::Separate, keypoints: false }
    }

    /// A row whose estimate is `start` itself, no fit.
    pub fn baseline(name: &str, start: Start) -> Self {
        Self { start, ..Self::new(name, RowKind::Baseline, FitConfig::default()) }
    }
}

/// The no-event baselines: hold φ₀ (the prior's centre) and constant velocity from the
/// ground-truth neighbours.
pub fn baseline_rows() -> Vec<Row> {
    vec![
        Row::baseline("hold φ₀ (no events)", Start::Phi0),
        Row::baseline("constant velocity from the ground-truth neighbours (no events)", Start::ConstantVelocity),
    ]
}

/// [`ours_row`] with the two fits combined under constant velocity ([`Combine::Averaged`]).
pub fn ours_symmetric_row() -> Row {
    Row { combine: Combine::Averaged, ..ours_row() }.named("ours, both windows: CM + weak prior from φ₀, velocities averaged through φ₀")
}

/// [`ours_row`]'s objective on both windows at once, one velocity through φ₀ ([`Combine::Joint`]).
pub fn ours_joint_row() -> Row {
    Row { combine: Combine::Joint, ..ours_row() }.named("ours, both windows: CM + weak prior, one velocity through φ₀ fitted")
}

/// Our default fit: the `events` preset (CM with a weak motion prior, dithered events) with the
/// trust region inside the joint limits, started at φ₀.
pub fn ours_row() -> Row {
    Row {
        start: Start::Phi0,
        ..Row::new(
            "ours: CM + weak prior from φ₀ (trust region, joint limits)",
            RowKind::Ours,
            FitConfig { objective: ObjectiveConfig::events(), ..FitConfig::default() },
        )
    }
}

/// The paper's edge + smoothness objective (no CM) with Adam lr 0.005, ≤ 100 iterations, stop
/// at |ΔL| ≤ 8e−5.
fn paper_adam(form: EdgeForm) -> FitConfig {
    let mut o = ObjectiveConfig::paper();
    o.lambda_cm = 0.0;
    o.edge.form = form;
    FitConfig {
        objective: o,
        solver: SolverKind::Adam,
        max_iters: 100,
        tol_cost: 8e-5,
        adam_lr: 0.005,
        unconstrained: true,
        ..FitConfig::default()
    }
}

/// The baselines, the paper's three rows (IWE-to-vertex as published and in the reference
/// code's form, vertex-to-event; Adam unconstrained, its last iterate), ours from the perturbed
/// start with the `fit` preset's strong prior and with the `events` preset's weak one, ours
/// from φ₀ ([`ours_row`]), its two fits combined ([`ours_symmetric_row`]) and both windows
/// fitted with one velocity ([`ours_joint_row`]).
pub fn default_rows() -> Vec<Row> {
    let mut rows = baseline_rows();
    rows.extend([
        Row::new("paper: IWE-to-vertex (Adam)", RowKind::Paper, paper_adam(EdgeForm::IweToVertex)),
        Row::new("paper: IWE-to-vertex, reference-code form (Adam)", RowKind::Paper, paper_adam(EdgeForm::IweToVertexReference)),
        Row::new("paper: vertex-to-event (Adam)", RowKind::Paper, paper_adam(EdgeForm::VertexToEvent)),
        Row::new("ours: CM + prior λ 10 from the perturbed start (trust region, joint limits)", RowKind::Ours, FitConfig::default()),
        Row { start: Start::Perturbed, ..ours_row() }.named("ours: CM + weak prior from the perturbed start (trust region, joint limits)"),
        ours_row(),
        ours_symmetric_row(),
        ours_joint_row(),
    ]);
    rows
}

/// The diagnostic row (`--extra-rows`): the paper's IWE-to-vertex objective minimised by the
/// trust region instead of 100 small Adam steps — is the paper's row limited by its loss or by
/// its optimiser?
pub fn paper_objective_trust_region_row() -> Row {
    Row::new(
        "paper's IWE-to-vertex objective, trust region",
        RowKind::Paper,
        FitConfig { objective: paper_adam(EdgeForm::IweToVertex).objective, ..FitConfig::default() },
    )
}

/// [`ours_row`] with the keypoint network's keypoints of each window ([`Row::keypoints`]), one
/// fit per window and the two combined through φ₀ ([`Combine::Averaged`]): absolute evidence of
/// the pose beside the contrast's evidence of its motion.
pub fn keypoint_rows() -> [Row; 2] {
    let kp = Row { keypoints: true, ..ours_row() }.named("ours + keypoints: CM + keypoint term + weak prior from φ₀");
    let both = Row { combine: Combine::Averaged, ..kp.clone() }
        .named("ours + keypoints, both windows: CM + keypoint term + weak prior from φ₀, velocities averaged through φ₀");
    [kp, both]
}

/// Ours started from the FlowNet's prediction instead of the perturbed frame.
pub fn flownet_row() -> Row {
    Row { start: Start::FlowNet, ..ours_row() }.named("ours: CM + weak prior, FlowNet start")
}

/// The loss ablation (`study losses`): all terms, without CM, without edge, without smooth —
/// with the paper's weights and Adam (λ_CM 3, λ_edge 0.2, λ_smooth 0.1) and with ours and the
/// trust region (λ_CM 3, IWE-to-vertex λ_edge 0.2, quadratic motion prior λ 10).
pub fn loss_rows() -> Vec<Row> {
    let paper = FitConfig { objective: ObjectiveConfig::paper(), ..paper_adam(EdgeForm::IweToVertex) };
    let ours = FitConfig { objective: ObjectiveConfig { lambda_edge: 0.2, ..ObjectiveConfig::fit() }, ..FitConfig::default() };
    let mut rows = baseline_rows();
    for (family, kind, fit) in [("paper weights, Adam", RowKind::Paper, paper), ("ours, trust region", RowKind::Ours, ours)] {
        rows.push(Row::new(&format!("{family}: all"), kind, fit.clone()));
        for (term, zero) in [("CM", 0usize), ("edge", 1), ("smooth", 2)] {
            let mut f = fit.clone();
            *[&mut f.objective.lambda_cm, &mut f.objective.lambda_edge, &mut f.objective.lambda_smooth][zero] = 0.0;
            rows.push(Row::new(&format!("{family}: without {term}"), kind, f));
        }
    }
    rows
}

/// Where the triples come from.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Source {
    /// Simulated random-motion sequences ([`simulated_triple`]).
    #[default]
    Simulated,
    /// EvRealHands-style folders: consecutive annotated frames with MANO parameters
    /// ([`sequence_triples`]).
    Sequences(Vec<std::path::PathBuf>),
}

/// Study settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseConfig {
    /// Noise levels.
    pub sigmas: Vec<f64>,
    /// Triples per σ (the same triples at every σ).
    pub samples: usize,
    /// Seed of the sequences and of the noise (the paper's 8840).
    pub seed: u64,
    /// Frame spacing = window length (µs) of simulated triples.
    pub window_us: i64,
    /// Speed of the simulated motion (1: the simulator's normal speed).
    #[serde(default = "unit_speed")]
    pub speed: f64,
    /// The rows.
    pub rows: Vec<Row>,
    /// The triples.
    #[serde(default)]
    pub source: Source,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            sigmas: vec![0.16, 0.20, 0.24, 0.28, 0.32],
            samples: 65,
            seed: 8840,
            window_us: 66_667,
            speed: 1.0,
            rows: default_rows(),
            source: Source::Simulated,
        }
    }
}

impl NoiseConfig {
    /// The table's groups: one per σ, as the records name them.
    pub fn groups(&self) -> Vec<String> {
        self.sigmas.iter().map(|s| sigma_label(*s)).collect()
    }

    /// Every (group, row) of the table.
    pub fn keys(&self) -> Vec<(String, String)> {
        self.groups().into_iter().flat_map(|g| self.rows.iter().map(move |r| (g.clone(), r.name.clone()))).collect()
    }
}

fn unit_speed() -> f64 {
    1.0
}

/// σ as a group name ("0.16").
pub fn sigma_label(s: f64) -> String {
    format!("{s}")
}

/// A triple: the events of the two windows, the three ground-truth frames and the camera.
#[derive(Debug, Clone)]
pub struct Triple {
    /// Frame times t_{k−1}, t_k, t_{k+1} (µs).
    pub t: [i64; 3],
    /// Ground truth at those times.
    pub gt: [HandParams; 3],
    /// Events over [t_{k−1}, t_{k+1}].
    pub events: EventStream,
    /// The (undistorted) camera of the events.
    pub camera: Camera,
}

/// Triple `i` of a simulated study: random motion ("normal random") at `cfg.speed`,
/// 0.4–0.5 m, its own simulation (seed from (seed, i)), frames at 0.1 s + n·window.
pub fn simulated_triple(model: &HandModel, cfg: &NoiseConfig, i: usize) -> Triple {
    let seed = cfg.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
    let dist = 0.4 + 0.1 * ((seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64);
    let t = [100_000, 100_000 + cfg.window_us, 100_000 + 2 * cfg.window_us];
    let dur = t[2] as f64 * 1e-6 + 0.01;
    let motion = Motion::new(model, Gesture::Random, cfg.speed, dist, dur + 0.05, seed);
    let sc = SimConfig::default();
    let sim = simulate(model, &motion, &sc, dur, seed);
    let gt = t.map(|us| motion.params_at(us as f64 * 1e-6));
    Triple { t, gt, events: sim.events.window(t[0], t[2]).to_stream(), camera: sc.camera }
}

/// The triples of sequence folders: every three consecutive annotated frames that all have MANO
/// parameters, `samples` of them spread evenly over all folders (in folder order), with the
/// folder's undistorted, right-hand events.
pub fn sequence_triples(dirs: &[std::path::PathBuf], samples: usize) -> Result<Vec<Triple>, String> {
    let mut all: Vec<(usize, [usize; 3])> = vec![];
    let mut seqs = vec![];
    for (s, d) in dirs.iter().enumerate() {
        let seq = Sequence::load(d).map_err(|e| format!("{}: {e}", d.display()))?;
        let mut frames: Vec<_> = seq.frames.iter().enumerate().filter(|(_, f)| f.params.is_some()).collect();
        frames.sort_by_key(|(_, f)| f.id);
        for w in frames.windows(3) {
            if w[1].1.id == w[0].1.id + 1 && w[2].1.id == w[1].1.id + 1 {
                all.push((s, [w[0].0, w[1].0, w[2].0]));
            }
        }
        seqs.push(seq);
    }
    if all.len() < samples {
        return Err(format!("the folders have {} triples of consecutive annotated frames; {samples} asked for", all.len()));
    }
    let mut events: Vec<Option<EventStream>> = vec![None; seqs.len()];
    (0..samples)
        .map(|i| {
            let (s, idx) = all[i * all.len() / samples];
            let seq = &seqs[s];
            if events[s].is_none() {
                events[s] = Some(seq.events().map_err(|e| format!("{}: {e}", seq.dir.display()))?);
            }
            let ev = events[s].as_ref().ok_or("events")?;
            let f = idx.map(|k| &seq.frames[k]);
            let t = f.map(|f| f.t_us);
            let gt = f.map(|f| f.params.unwrap_or_else(HandParams::zeros));
            Ok(Triple { t, gt, events: ev.window(t[0], t[2]).to_stream(), camera: seq.camera })
        })
        .collect()
}

/// One fitted sample of one row at one σ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleResult {
    /// Mean root-aligned MPJPE of the two perturbed frames (mm).
    pub before_mm: f64,
    /// … of the fits' starts (the perturbed frames, or the FlowNet's predictions).
    pub start_mm: f64,
    /// … after the fits.
    pub after_mm: f64,
    /// PA-MPJPE after (mm).
    pub pa_after_mm: f64,
    /// Mean solver iterations of the two fits.
    pub iterations: f64,
    /// Wall time of the two fits, the start's included (s).
    pub seconds: f64,
}

/// What the FlowNet row calls: (camera, window, t0, t1, φ₀) → φ₁.
pub type Initialiser<'a> = dyn Fn(&Camera, &Window<'_>, i64, i64, &HandParams) -> Result<HandParams, String> + Sync + 'a;

/// What the keypoint rows call: (camera, window, (t0, t1), the pose whose projected hand is the
/// crop) → the 21 keypoints at t1.
pub type KeypointDetector<'a> = dyn Fn(&Camera, &Window<'_>, (i64, i64), &HandParams) -> Result<Detections, String> + Sync + 'a;

/// The learned parts a study's rows may call.
#[derive(Clone, Copy, Default)]
pub struct Networks<'a> {
    /// The FlowNet's start ([`Start::FlowNet`] rows).
    pub initialiser: Option<&'a Initialiser<'a>>,
    /// The keypoint network ([`Row::keypoints`] rows).
    pub detector: Option<&'a KeypointDetector<'a>>,
}

/// Fits triple `tr` (sample `i`) at noise σ with `row` (noise seeds: (cfg.seed, i, frame)).
pub fn run_sample(
    model: &HandModel,
    cfg: &NoiseConfig,
    tr: &Triple,
    i: usize,
    sigma: f64,
    row: &Row,
    nets: Networks<'_>,
) -> Result<SampleResult, String> {
    let cam = tr.camera;
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::OpenPose);
    let err = |p: &HandParams, g: &HandParams| mpjpe_mm(&kp(p), &kp(g), 0, RootInMean::Exclude).map_err(|e| e.to_string());
    let [ta, tb, tc] = tr.t;
    let mut r = SampleResult { before_mm: 0.0, start_mm: 0.0, after_mm: 0.0, pa_after_mm: 0.0, iterations: 0.0, seconds: 0.0 };
    let mut estimates = [tr.gt[1]; 2];
    for (side, gt) in [(0usize, tr.gt[0]), (1, tr.gt[2])] {
        // Every row starts from the same perturbed point, clamped into the default joint box that
        // the bounded solvers keep (the unconstrained rows start there too).
        let noisy = perturb(&gt, sigma, cfg.seed + 2 * i as u64 + side as u64);
        let d = FitConfig::default();
        let bounds = Bounds::anatomical(model, &noisy, d.trans_bound_m, d.shape_bound, false);
        let perturbed = HandParams::try_from_slice(&bounds.clamp(&noisy.to_vec())).map_err(|e| e.to_string())?;
        let rev;
        let (w, t0, t1) = if side == 1 {
            (tr.events.window(tb, tc), tb, tc)
        } else {
            rev = reversed(&tr.events.window(ta, tb), ta, tb);
            (rev.as_window(), ta, tb)
        };
        let clock = std::time::Instant::now();
        let start = match row.start {
            Start::Perturbed => perturbed,
            Start::FlowNet => nets.initialiser.ok_or("the FlowNet row needs the learned initialiser")?(&cam, &w, t0, t1, &tr.gt[1])?,
            Start::Phi0 => tr.gt[1],
            Start::ConstantVelocity => constant_velocity(&tr.gt[2 - 2 * side], &tr.gt[1]),
        };
        let detections = match (row.keypoints, nets.detector) {
            (false, _) => None,
            (true, Some(d)) => Some(d(&cam, &w, (t0, t1), &tr.gt[1])?),
            (true, None) => return Err("the keypoint rows need the keypoint network".into()),
        };
        let init_s = clock.elapsed().as_secs_f64();
        let (estimate, iterations, seconds) = if row.kind == RowKind::Baseline || row.combine == Combine::Joint {
            // No fit, or one fit of both windows below.
            (start, 0, 0.0)
        } else {
            let win = FitWindow::new(model, &cam, w, (t0, t1), &tr.gt[1], &row.fit.objective).with_detections(detections);
            let fit = fit_window(&win, &start, &row.fit).map_err(|e| e.to_string())?;
            (fit.params, fit.iterations, fit.seconds)
        };
        r.before_mm += err(&perturbed, &gt)? / 2.0;
        r.start_mm += err(&start, &gt)? / 2.0;
        r.iterations += iterations as f64 / 2.0;
        r.seconds += seconds + init_s;
        estimates[side] = estimate;
    }
    match row.combine {
        Combine::Separate => {}
        Combine::Averaged => estimates = symmetric_velocity(&estimates[0], &tr.gt[1], &estimates[1]),
        Combine::Joint => {
            let fit = fit_constant_velocity(model, &cam, &tr.events.window(ta, tb), &tr.events.window(tb, tc), tr.t, &tr.gt[1], &row.fit)
                .map_err(|e| e.to_string())?;
            estimates = fit.params;
            r.iterations = fit.iterations as f64;
            r.seconds = fit.seconds;
        }
    }
    for (estimate, gt) in estimates.iter().zip([tr.gt[0], tr.gt[2]]) {
        r.after_mm += err(estimate, &gt)? / 2.0;
        r.pa_after_mm += pa_mpjpe_mm(&kp(estimate), &kp(&gt)).map_err(|e| e.to_string())? / 2.0;
    }
    Ok(r)
}

/// (φ_k − v̄, φ_k + v̄) with v̄ = ½((b − φ_k) + (φ_k − a)) = ½(b − a) per component, the shape
/// the mean of a's and b's ([`Combine::Averaged`]).
pub fn symmetric_velocity(a: &HandParams, phi_k: &HandParams, b: &HandParams) -> [HandParams; 2] {
    let (a, m, b) = (a.to_vec(), phi_k.to_vec(), b.to_vec());
    let at = |sign: f64| {
        let v: Vec<f64> = (0..a.len()).map(|i| if i >= BETAS { 0.5 * (a[i] + b[i]) } else { m[i] + sign * 0.5 * (b[i] - a[i]) }).collect();
        HandParams::try_from_slice(&v).unwrap_or(*phi_k)
    };
    [at(-1.0), at(1.0)]
}

/// One cell of the table: a row at a σ, over the samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cell {
    /// The row's name.
    pub row: String,
    /// Baseline, paper or ours.
    pub kind: RowKind,
    /// σ.
    pub sigma: f64,
    /// Samples.
    pub samples: usize,
    /// Mean initial (perturbed) MPJPE (mm).
    pub initial_mm: f64,
    /// Mean MPJPE of the fits' starts (mm).
    pub start_mm: f64,
    /// Mean ΔMPJPE = after − initial (mm).
    pub delta_mm: f64,
    /// Mean MPJPE after the fit (a baseline: of its estimate) (mm).
    pub after_mm: f64,
    /// Mean PA-MPJPE after the fit (mm).
    pub pa_after_mm: f64,
    /// Mean solver iterations per fit.
    pub iterations: f64,
    /// Mean time per sample (two fits, s).
    pub seconds: f64,
}

/// The study's units: one per triple, with every (σ, row).
pub fn units(cfg: &NoiseConfig) -> Vec<Unit> {
    let n = cfg.sigmas.len() * cfg.rows.len();
    (0..cfg.samples).map(|i| Unit { sample: i, keys: (0..n).collect() }).collect()
}

/// Runs the unfinished jobs of `todo` (from [`super::pending`] of [`units`]), appending each to
/// `journal` (`learned`: the FlowNet row's initialiser). Triples are prepared per sample
/// (simulated, or read from the folders of the source).
pub fn run(
    model: &HandModel,
    cfg: &NoiseConfig,
    journal: &Journal<SampleResult>,
    todo: Vec<Unit>,
    nets: Networks<'_>,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Record<SampleResult>>, StudyError> {
    let loaded = match &cfg.source {
        Source::Sequences(dirs) if !todo.is_empty() => Some(sequence_triples(dirs, cfg.samples).map_err(StudyError::Sample)?),
        _ => None,
    };
    let keys = cfg.keys();
    let prepare = |u: &Unit| -> Result<Triple, String> {
        Ok(match &loaded {
            Some(t) => t[u.sample].clone(),
            None => simulated_triple(model, cfg, u.sample),
        })
    };
    let nr = cfg.rows.len();
    let eval = |tr: &Triple, i: usize, k: usize| run_sample(model, cfg, tr, i, cfg.sigmas[k / nr], &cfg.rows[k % nr], nets);
    run_units(journal, &keys, todo, &prepare, &eval, progress)
}

/// The table's cells from the records (means in sample order: the same for any thread count,
/// shard split or resumption).
pub fn cells(cfg: &NoiseConfig, records: &BTreeMap<Key, SampleResult>) -> Vec<Cell> {
    let mut out = vec![];
    for &sigma in &cfg.sigmas {
        let g = sigma_label(sigma);
        for row in &cfg.rows {
            let m = |f: fn(&SampleResult) -> f64| cell_mean(records, &g, &row.name, f);
            let (initial_mm, samples) = m(|r| r.before_mm);
            if samples == 0 {
                continue;
            }
            out.push(Cell {
                row: row.name.clone(),
                kind: row.kind,
                sigma,
                samples,
                initial_mm,
                start_mm: m(|r| r.start_mm).0,
                delta_mm: m(|r| r.after_mm - r.before_mm).0,
                after_mm: m(|r| r.after_mm).0,
                pa_after_mm: m(|r| r.pa_after_mm).0,
                iterations: m(|r| r.iterations).0,
                seconds: m(|r| r.seconds).0,
            });
        }
    }
    out
}

/// The paper-style Markdown tables: ΔMPJPE per σ and row (with the initial MPJPE), then
/// PA-MPJPE after the fit, iterations and time per sample.
pub fn markdown(cells: &[Cell], rows: &[Row]) -> String {
    let mut sigmas: Vec<f64> = vec![];
    for c in cells {
        if !sigmas.contains(&c.sigma) {
            sigmas.push(c.sigma);
        }
    }
    let table = |title: &str, with_initial: bool, f: &dyn Fn(&Cell) -> String| {
        let mut s = format!("| σ |{}", if with_initial { " initial MPJPE (mm) |" } else { "" });
        for r in rows {
            s += &format!(" {} {title} |", r.name);
        }
        s += &format!("\n|---|{}{}\n", if with_initial { "---|" } else { "" }, "---|".repeat(rows.len()));
        for &sg in &sigmas {
            let at: Vec<&Cell> = cells.iter().filter(|c| c.sigma == sg).collect();
            s += &format!("| {sg:.2} |");
            if with_initial {
                s += &format!(" {:.2} |", at.first().map_or(f64::NAN, |c| c.initial_mm));
            }
            for r in rows {
                match at.iter().find(|c| c.row == r.name) {
                    Some(c) => s += &format!(" {} |", f(c)),
                    None => s += " – |",
                }
            }
            s += "\n";
        }
        s
    };
    let hold =
        |sg: f64| cells.iter().find(|c| c.sigma == sg && c.kind == RowKind::Baseline && c.row.starts_with("hold")).map(|c| c.after_mm);
    let mut s = table("MPJPE after (mm)", true, &|c| match hold(c.sigma) {
        Some(h) if h > 0.0 => format!("{:.2} ({:.2} × hold φ₀)", c.after_mm, c.after_mm / h),
        _ => format!("{:.2}", c.after_mm),
    });
    s += "\n";
    s += &table("ΔMPJPE (mm)", true, &|c| format!("{:+.2}", c.delta_mm));
    s += "\n";
    s += &table("PA-MPJPE after (mm)", false, &|c| format!("{:.2}", c.pa_after_mm));
    s += "\n";
    s += &table("iterations / s per sample", false, &|c| format!("{:.1} / {:.2}", c.iterations, c.seconds));
    let elsewhere: Vec<String> = rows
        .iter()
        .filter_map(|r| {
            let c = cells.iter().find(|c| c.row == r.name && (c.start_mm - c.initial_mm).abs() > 1e-9)?;
            Some(format!("\"{}\" (start MPJPE {:.2} mm at σ {:.2})", r.name, c.start_mm, c.sigma))
        })
        .collect();
    if !elsewhere.is_empty() {
        s += &format!(
            "\nRows that start elsewhere than the perturbed frame have ΔMPJPE against the perturbed frame's MPJPE: {}. Baseline rows are not fitted: their start is their estimate.\n",
            elsewhere.join(", ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::journal::Shard;

    /// The tiny study (1 σ, 2 samples, the paper's first row and ours at 5 iterations): the
    /// table has one line per σ and a column per row, a second run on one thread gives the same
    /// records, and two shards merged give them too.
    #[test]
    fn a_tiny_study_has_the_table_structure_and_repeats_exactly() {
        let model = hand_model::builtin::load().unwrap();
        let all = default_rows();
        let rows: Vec<Row> = all
            .iter()
            .filter(|r| r.name.starts_with("hold") || r.name == "paper: IWE-to-vertex (Adam)" || r.name == ours_row().name)
            .cloned()
            .collect();
        assert_eq!(rows.len(), 3);
        let mut rows = rows;
        for r in rows.iter_mut() {
            r.fit.max_iters = 5;
        }
        let cfg = NoiseConfig { sigmas: vec![0.2], samples: 2, rows: rows.clone(), ..NoiseConfig::default() };
        let dir = std::env::temp_dir().join(format!("evhandfit-noise-tiny-{}", std::process::id()));
        let run_in = |sub: &str, shard: Shard| {
            let j = Journal::open(&dir.join(sub), "noise", &cfg, true).unwrap();
            let todo = super::super::pending(&j, &cfg.keys(), &units(&cfg), shard);
            let new = run(&model, &cfg, &j, todo, Networks::default(), &|| {}).unwrap();
            j.finish(new)
        };
        let a = run_in("a", Shard::ALL);
        // The same on one thread, and from two shards.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = pool.install(|| run_in("b", Shard::ALL));
        // The same numbers but the wall times.
        let untimed =
            |r: &BTreeMap<Key, SampleResult>| r.iter().map(|(k, v)| (k.clone(), SampleResult { seconds: 0.0, ..*v })).collect::<Vec<_>>();
        assert_eq!(untimed(&a), untimed(&b));
        run_in("s0", Shard::new(0, 2).unwrap());
        run_in("s1", Shard::new(1, 2).unwrap());
        let (settings, merged) = Journal::<SampleResult>::merge(&[dir.join("s0"), dir.join("s1")], "noise").unwrap();
        assert_eq!(untimed(&merged), untimed(&a));
        assert_eq!(serde_json::from_value::<NoiseConfig>(settings).unwrap(), cfg);
        let c = cells(&cfg, &a);
        assert_eq!(c.len(), 3);
        assert!(c.iter().all(|c| c.initial_mm > 5.0 && c.delta_mm.is_finite() && c.samples == 2));
        assert!((c[0].after_mm - c[0].start_mm).abs() < 1e-12 && c[0].kind == RowKind::Baseline, "the hold baseline is not fitted");
        assert!(c[1].start_mm == c[1].initial_mm && c[1].kind == RowKind::Paper);
        assert!(c[2].kind == RowKind::Ours && (c[2].start_mm - c[0].after_mm).abs() < 1e-12, "ours starts at φ₀");
        let md = markdown(&c, &rows);
        let first: Vec<&str> = md.split("\n\n").next().unwrap().lines().collect();
        assert_eq!(first.len(), 3, "{md}");
        assert!(first[2].starts_with("| 0.20 |"), "{md}");
        assert!(first[2].contains("1.00 × hold φ₀"), "{md}");
        assert_eq!(md.split("\n\n").nth(1).unwrap().lines().next().unwrap().matches("ΔMPJPE").count(), 3);
        let json = serde_json::to_value(&c).unwrap();
        assert_eq!(json[0]["kind"], "baseline");
        assert_eq!(json[1]["kind"], "paper");
        assert_eq!(json[2]["kind"], "ours");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn symmetric_velocity_passes_through_the_middle_frame() {
        let mut a = HandParams::zeros();
        let mut b = HandParams::zeros();
        let mut m = HandParams::zeros();
        (a.pose[0], m.pose[0], b.pose[0]) = (0.1, 0.2, 0.5);
        (a.betas[0], b.betas[0]) = (1.0, 3.0);
        let [x, y] = symmetric_velocity(&a, &m, &b);
        assert!((x.pose[0] - 0.0).abs() < 1e-12 && (y.pose[0] - 0.4).abs() < 1e-12, "{} {}", x.pose[0], y.pose[0]);
        assert_eq!((x.betas[0], y.betas[0]), (2.0, 2.0));
    }

    /// The hold baseline's figure does not depend on σ (its estimate is φ₀ whatever the
    /// perturbation), and constant velocity is taken from the other outer frame's truth.
    #[test]
    fn keypoint_rows_read_the_detector_and_need_one() {
        let model = hand_model::builtin::load().unwrap();
        let cfg = NoiseConfig { samples: 1, ..NoiseConfig::default() };
        let tr = simulated_triple(&model, &cfg, 0);
        let [kp, _] = keypoint_rows();
        let err = run_sample(&model, &cfg, &tr, 0, 0.16, &kp, Networks::default()).unwrap_err();
        assert!(err.contains("keypoint network"), "{err}");
        // A detector that knows the truth: the keypoints of the frame at the window's far end
        // (frame k − 1 for the reversed window), 2 px σ.
        let exact = |cam: &Camera, _w: &Window<'_>, span: (i64, i64), p: &HandParams| -> Result<Detections, String> {
            assert_eq!(*p, tr.gt[1], "the crop is around φ_k");
            let side = if span.1 == tr.t[2] { 2 } else { 0 };
            Ok(crate::objective::keypoints::exact_detections(&model, cam, &tr.gt[side], 2.0))
        };
        let nets = Networks { initialiser: None, detector: Some(&exact) };
        let with = run_sample(&model, &cfg, &tr, 0, 0.16, &kp, nets).unwrap();
        let hold = run_sample(&model, &cfg, &tr, 0, 0.16, &baseline_rows()[0], nets).unwrap();
        let without = run_sample(&model, &cfg, &tr, 0, 0.16, &ours_row(), nets).unwrap();
        assert!(
            with.after_mm < 0.5 * hold.after_mm && with.after_mm < without.after_mm,
            "{} {} {}",
            with.after_mm,
            without.after_mm,
            hold.after_mm
        );
    }

    #[test]
    fn the_baselines_do_not_depend_on_sigma() {
        let model = hand_model::builtin::load().unwrap();
        let cfg = NoiseConfig { samples: 1, ..NoiseConfig::default() };
        let tr = simulated_triple(&model, &cfg, 0);
        let [hold, cv] = [0, 1].map(|k| baseline_rows()[k].clone());
        let a = run_sample(&model, &cfg, &tr, 0, 0.16, &hold, Networks::default()).unwrap();
        let b = run_sample(&model, &cfg, &tr, 0, 0.32, &hold, Networks::default()).unwrap();
        assert_eq!(a.after_mm, b.after_mm);
        assert!(a.before_mm < b.before_mm && a.iterations == 0.0);
        let c = run_sample(&model, &cfg, &tr, 0, 0.16, &cv, Networks::default()).unwrap();
        assert!(c.after_mm != a.after_mm && c.after_mm.is_finite());
    }

    #[test]
    fn the_loss_rows_switch_off_one_term_each() {
        let rows: Vec<Row> = loss_rows().into_iter().filter(|r| r.kind != RowKind::Baseline).collect();
        assert_eq!(rows.len(), 8);
        for family in rows.chunks(4) {
            let all = &family[0].fit.objective;
            assert!(all.lambda_cm > 0.0 && all.lambda_edge > 0.0 && all.lambda_smooth > 0.0);
            let zeros: Vec<[bool; 3]> = family[1..]
                .iter()
                .map(|r| [r.fit.objective.lambda_cm == 0.0, r.fit.objective.lambda_edge == 0.0, r.fit.objective.lambda_smooth == 0.0])
                .collect();
            assert_eq!(zeros, vec![[true, false, false], [false, true, false], [false, false, true]]);
        }
    }

    #[test]
    fn triples_come_from_a_sequence_folder() {
        let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/sample_grab");
        let t = sequence_triples(std::slice::from_ref(&dir), 2).unwrap();
        assert_eq!(t.len(), 2);
        assert!(t.iter().all(|t| t.t[0] < t.t[1] && t.t[1] < t.t[2] && !t.events.t.is_empty()));
        let e = sequence_triples(&[dir], 10_000).unwrap_err();
        assert!(e.contains("10000 asked for"), "{e}");
    }
}
