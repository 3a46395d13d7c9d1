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
//! the original, so the IWE, edge and smoothness terms are the original's at that frame.

use hand_model::{HandModel, HandParams, KeypointOrder};

use crate::events::{EventStream, Window};
use crate::metrics::{mpjpe_mm, pa_mpjpe_mm, RootInMean};
use crate::objective::edge::EdgeForm;
use crate::objective::total::ObjectiveConfig;
use crate::sim::{simulate, Gesture, Motion, SimConfig};
use crate::solve::{fit_window, perturb, FitConfig, SolverKind};

/// The window reversed in time: event times t ↦ t0 + t1 − t (in increasing order again) and
/// polarities flipped (a brightening seen backwards is a darkening).
pub fn reversed(w: &Window<'_>, t0: i64, t1: i64) -> EventStream {
    let mut s = EventStream::new(w.width, w.height);
    for i in (0..w.len()).rev() {
        s.push(t0 + t1 - w.t[i], w.x[i], w.y[i], !w.p[i]);
    }
    s
}

/// One row of the study's table: an objective and a solver.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Row {
    /// Its name in the table.
    pub name: String,
    /// The fit (objective, solver, limits).
    pub fit: FitConfig,
}

/// The paper's two rows (λ_edge·edge + λ_smooth·smooth, Adam lr 0.005, ≤ 100 iterations, stop at
/// |ΔL| ≤ 8e−5; no CM) and ours (the `fit` preset with the trust region and joint limits).
pub fn default_rows() -> Vec<Row> {
    let paper = |form: EdgeForm| {
        let mut o = ObjectiveConfig::paper();
        o.lambda_cm = 0.0;
        o.edge.form = form;
        FitConfig { objective: o, solver: SolverKind::Adam, max_iters: 100, tol_cost: 8e-5, adam_lr: 0.005, ..FitConfig::default() }
    };
    vec![
        Row { name: "paper: IWE-to-vertex (Adam)".into(), fit: paper(EdgeForm::IweToVertex) },
        Row { name: "paper: vertex-to-event (Adam)".into(), fit: paper(EdgeForm::VertexToEvent) },
        Row { name: "ours: CM + motion prior (trust region, joint limits)".into(), fit: FitConfig::default() },
    ]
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
    /// Frame spacing = window length (µs).
    pub window_us: i64,
    /// The rows.
    pub rows: Vec<Row>,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self { sigmas: vec![0.16, 0.20, 0.24, 0.28, 0.32], samples: 65, seed: 8840, window_us: 66_667, rows: default_rows() }
    }
}

/// A simulated triple: the events of the two windows and the three ground-truth frames.
#[derive(Debug, Clone)]
pub struct Triple {
    /// Frame times t_{k−1}, t_k, t_{k+1} (µs).
    pub t: [i64; 3],
    /// Ground truth at those times.
    pub gt: [HandParams; 3],
    /// Events over [t_{k−1}, t_{k+1}].
    pub events: EventStream,
}

/// Triple `i` of the study: random motion ("normal random") at normal speed, 0.4–0.5 m, its own
/// simulation (seed from (seed, i)), frames at 0.1 s + n·window.
pub fn triple(model: &HandModel, cfg: &NoiseConfig, i: usize) -> Triple {
    let seed = cfg.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
    let dist = 0.4 + 0.1 * ((seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64);
    let t = [100_000, 100_000 + cfg.window_us, 100_000 + 2 * cfg.window_us];
    let dur = t[2] as f64 * 1e-6 + 0.01;
    let motion = Motion::new(model, Gesture::Random, 1.0, dist, dur + 0.05, seed);
    let sim = simulate(model, &motion, &SimConfig::default(), dur, seed);
    let gt = t.map(|us| motion.params_at(us as f64 * 1e-6));
    Triple { t, gt, events: sim.events.window(t[0], t[2]).to_stream() }
}

/// One fitted sample of one row at one σ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleResult {
    /// Mean root-aligned MPJPE of the two perturbed frames before the fit (mm).
    pub before_mm: f64,
    /// … after.
    pub after_mm: f64,
    /// PA-MPJPE after (mm).
    pub pa_after_mm: f64,
    /// Wall time of the two fits (s).
    pub seconds: f64,
}

/// Fits triple `tr` at noise σ with `row` (noise seeds: (cfg.seed, sample index, frame)).
pub fn run_sample(model: &HandModel, cfg: &NoiseConfig, tr: &Triple, i: usize, sigma: f64, row: &Row) -> Result<SampleResult, String> {
    let cam = SimConfig::default().camera;
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::OpenPose);
    let err = |p: &HandParams, g: &HandParams| mpjpe_mm(&kp(p), &kp(g), 0, RootInMean::Exclude).map_err(|e| e.to_string());
    let [ta, tb, tc] = tr.t;
    let (mut before, mut after, mut pa, mut secs) = (0.0, 0.0, 0.0, 0.0);
    for (side, gt) in [(0usize, tr.gt[0]), (1, tr.gt[2])] {
        let start = perturb(&gt, sigma, cfg.seed + 2 * i as u64 + side as u64);
        let r = if side == 1 {
            fit_window(model, &cam, &tr.events.window(tb, tc), tb, tc, &tr.gt[1], &start, &row.fit)
        } else {
            let rev = reversed(&tr.events.window(ta, tb), ta, tb);
            fit_window(model, &cam, &rev.as_window(), ta, tb, &tr.gt[1], &start, &row.fit)
        }
        .map_err(|e| e.to_string())?;
        before += err(&start, &gt)? / 2.0;
        after += err(&r.params, &gt)? / 2.0;
        pa += pa_mpjpe_mm(&kp(&r.params), &kp(&gt)).map_err(|e| e.to_string())? / 2.0;
        secs += r.seconds;
    }
    Ok(SampleResult { before_mm: before, after_mm: after, pa_after_mm: pa, seconds: secs })
}

/// One cell of the table: a row at a σ, over the samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cell {
    /// The row's name.
    pub row: String,
    /// σ.
    pub sigma: f64,
    /// Samples.
    pub samples: usize,
    /// Mean initial MPJPE (mm).
    pub initial_mm: f64,
    /// Mean ΔMPJPE = after − before (mm).
    pub delta_mm: f64,
    /// Mean PA-MPJPE after the fit (mm).
    pub pa_after_mm: f64,
    /// Mean time per sample (two fits, s).
    pub seconds: f64,
}

/// The study: every (σ, sample, row), samples in parallel (rayon; each sample's result depends
/// only on its indices, so the table is the same on any thread count).
pub fn run(model: &HandModel, cfg: &NoiseConfig, progress: &(dyn Fn() + Sync)) -> Result<Vec<Cell>, String> {
    use rayon::prelude::*;
    let triples: Vec<Triple> = (0..cfg.samples).into_par_iter().map(|i| triple(model, cfg, i)).collect();
    let mut cells = vec![];
    for &sigma in &cfg.sigmas {
        for row in &cfg.rows {
            let res: Result<Vec<SampleResult>, String> = triples
                .par_iter()
                .enumerate()
                .map(|(i, tr)| {
                    let r = run_sample(model, cfg, tr, i, sigma, row);
                    progress();
                    r
                })
                .collect();
            let res = res?;
            let n = res.len().max(1) as f64;
            let mean = |f: &dyn Fn(&SampleResult) -> f64| res.iter().map(f).sum::<f64>() / n;
            cells.push(Cell {
                row: row.name.clone(),
                sigma,
                samples: res.len(),
                initial_mm: mean(&|r| r.before_mm),
                delta_mm: mean(&|r| r.after_mm - r.before_mm),
                pa_after_mm: mean(&|r| r.pa_after_mm),
                seconds: mean(&|r| r.seconds),
            });
        }
    }
    Ok(cells)
}

/// The paper-style Markdown table: one line per σ, the initial MPJPE and each row's ΔMPJPE.
pub fn markdown(cells: &[Cell], rows: &[Row]) -> String {
    let mut sigmas: Vec<f64> = vec![];
    for c in cells {
        if !sigmas.contains(&c.sigma) {
            sigmas.push(c.sigma);
        }
    }
    let mut s = String::from("| σ | initial MPJPE (mm) |");
    for r in rows {
        s += &format!(" {} ΔMPJPE (mm) |", r.name);
    }
    s += "\n|---|---|";
    s += &"---|".repeat(rows.len());
    s += "\n";
    for sg in sigmas {
        let at: Vec<&Cell> = cells.iter().filter(|c| c.sigma == sg).collect();
        let init = at.first().map_or(f64::NAN, |c| c.initial_mm);
        s += &format!("| {sg:.2} | {init:.2} |");
        for r in rows {
            match at.iter().find(|c| c.row == r.name) {
                Some(c) => s += &format!(" {:+.2} |", c.delta_mm),
                None => s += " – |",
            }
        }
        s += "\n";
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reversing_twice_gives_the_window_back() {
        let mut s = EventStream::new(10, 10);
        for (t, x, p) in [(5, 1, true), (7, 2, false), (9, 3, true)] {
            s.push(t, x, 4, p);
        }
        let r = reversed(&s.as_window(), 0, 10);
        assert_eq!(r.t, vec![1, 3, 5]);
        assert_eq!(r.p, vec![false, true, false]);
        let back = reversed(&r.as_window(), 0, 10);
        assert_eq!((back.t, back.x, back.p), (s.t.clone(), s.x.clone(), s.p.clone()));
    }

    /// The tiny study (1 σ, 2 samples, the paper's first row and ours at 5 iterations): the
    /// table has one line per σ and a column per row, and a second run, on one thread, gives the
    /// same numbers.
    #[test]
    fn a_tiny_study_has_the_table_structure_and_repeats_exactly() {
        let model = hand_model::builtin::load().unwrap();
        let mut rows = default_rows();
        rows.remove(1);
        for r in rows.iter_mut() {
            r.fit.max_iters = 5;
        }
        let cfg = NoiseConfig { sigmas: vec![0.2], samples: 2, rows: rows.clone(), ..NoiseConfig::default() };
        let a = run(&model, &cfg, &|| {}).unwrap();
        // The same on one thread.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = pool.install(|| run(&model, &cfg, &|| {})).unwrap();
        assert_eq!(a.len(), 2);
        let strip = |c: &[Cell]| c.iter().map(|c| (c.initial_mm, c.delta_mm, c.pa_after_mm)).collect::<Vec<_>>();
        assert_eq!(strip(&a), strip(&b));
        assert!(a.iter().all(|c| c.initial_mm > 5.0 && c.delta_mm.is_finite() && c.samples == 2));
        let md = markdown(&a, &rows);
        assert_eq!(md.lines().count(), 3, "{md}");
        assert!(md.lines().nth(2).unwrap().starts_with("| 0.20 |"), "{md}");
        assert_eq!(md.lines().next().unwrap().matches("ΔMPJPE").count(), 2);
    }
}
