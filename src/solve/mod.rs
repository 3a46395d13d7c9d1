//! Fitting one window (REFERENCE.md §9): φ₁ minimising the Pose-to-IWE objective with φ₀ held
//! (the previous frame), inside box bounds — anatomical joint limits on the articulation,
//! optional bounds on shape and translation — with one of three argmin solvers:
//! - [`adam::Adam`], the paper's protocol (lr 0.005, ≤ 100 iterations, |ΔL| ≤ 8e−5);
//! - argmin's L-BFGS with a More–Thuente line search, on the projected problem
//!   ([`problem::Projected`]), its result projected;
//! - [`trust_region::BoxTrustRegion`], Gauss–Newton + curvature model, box-QP steps by clarabel.
//!
//! Every iteration is recorded by a [`TraceObserver`] (iteration, cost, best cost).

pub mod adam;
pub mod joint;
pub mod lag;
pub mod problem;
pub mod trust_region;
pub mod uncertainty;

use std::sync::{Arc, Mutex};

use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{Executor, State, KV};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use hand_model::{HandParams, NUM_PARAMS};
use nalgebra::DVector;

use crate::objective::smooth::blended_centre;
use crate::objective::total::{ObjectiveConfig, Terms};
pub use crate::window::FitWindow;
use problem::{Bounds, FitProblem, Projected};

/// Which solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverKind {
    /// Adam, the paper's protocol.
    Adam,
    /// L-BFGS (More–Thuente).
    Lbfgs,
    /// Box trust region with clarabel steps.
    #[default]
    TrustRegion,
}

impl std::str::FromStr for SolverKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "adam" => Ok(Self::Adam),
            "lbfgs" | "l-bfgs" => Ok(Self::Lbfgs),
            "trust-region" | "tr" => Ok(Self::TrustRegion),
            _ => Err(format!("unknown solver {s:?} (adam, lbfgs, trust-region)")),
        }
    }
}

/// What the smoothness (motion prior) term pulls φ₁ towards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorCentre {
    /// [`PriorCentre::Start`] when the fit starts from an absolute prediction of φ₁ (`track
    /// --init external`, `refine`), [`PriorCentre::Phi0`] otherwise (docs/RESULTS.md,
    /// "Refining predictions").
    #[default]
    Auto,
    /// φ₀, the previous frame: the prior penalises motion (the paper's smoothness).
    #[serde(rename = "phi0")]
    Phi0,
    /// Between φ₀ and the fit's start: φ₀ + w·(start − φ₀), w = `prior_start_weight`. For the
    /// quadratic prior this is a pull towards φ₀ with weight 1 − w and towards the prediction
    /// with weight w ([`crate::objective::smooth::blended_centre`]); w = 1 no longer depends on
    /// φ₀, whose error a tracked φ₀ passes on.
    Start,
}

impl PriorCentre {
    /// `Auto` made concrete for a fit whose start is (`absolute`) or is not an absolute
    /// prediction of φ₁.
    pub fn resolve(self, absolute: bool) -> Self {
        match self {
            Self::Auto if absolute => Self::Start,
            Self::Auto => Self::Phi0,
            c => c,
        }
    }
}

impl std::str::FromStr for PriorCentre {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "phi0" | "previous" => Ok(Self::Phi0),
            "start" | "prediction" => Ok(Self::Start),
            _ => Err(format!("unknown prior centre {s:?} (auto, phi0, start)")),
        }
    }
}

/// Fitting settings (serde: part of the config file).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    /// The objective.
    pub objective: ObjectiveConfig,
    /// The solver.
    pub solver: SolverKind,
    /// Iteration cap.
    pub max_iters: u64,
    /// Stop when a step changes the objective by at most this.
    pub tol_cost: f64,
    /// The trust region stops when its radius falls below this, in parameter-scale units
    /// ([`parameter_scales`]: 0.001 = 10 µm of translation, 0.1 mrad of rotation). 0.05 stops
    /// at about half the iterations, slightly less accurate (docs/PERFORMANCE.md, "Fitting").
    pub tr_min_radius: f64,
    /// The trust region scales its curvature estimate by min(1, sᵀy/sᵀCs) before each update
    /// ([`trust_region::BoxTrustRegion::self_scaling`]; off: plain BFGS updates).
    pub tr_self_scaling: bool,
    /// Adam's step size.
    pub adam_lr: f64,
    /// Hold the shape at its initial value.
    pub fix_shape: bool,
    /// What the smoothness term pulls towards (`Auto` is φ₀ for [`fit_window`] itself; `track`
    /// and `refine` resolve it by their initialiser).
    pub prior_centre: PriorCentre,
    /// With [`PriorCentre::Start`]: the weight w ∈ [0, 1] of the start in the prior's centre
    /// φ₀ + w·(start − φ₀).
    pub prior_start_weight: f64,
    /// Translation bound around the initial value (m).
    pub trans_bound_m: f64,
    /// Shape bound (±, per β).
    pub shape_bound: f64,
    /// Compute the uncertainty at the result ([`uncertainty::uncertainty`]).
    pub uncertainty: bool,
    /// No box at all, and Adam returns its last iterate rather than its best: the paper's
    /// protocol as a PyTorch loop runs it (the trust region and L-BFGS keep their own results).
    pub unconstrained: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            objective: ObjectiveConfig::fit(),
            solver: SolverKind::TrustRegion,
            max_iters: 100,
            tol_cost: 8e-5,
            tr_min_radius: 1e-3,
            tr_self_scaling: true,
            adam_lr: 0.005,
            fix_shape: false,
            prior_centre: PriorCentre::Auto,
            prior_start_weight: 0.5,
            trans_bound_m: 0.05,
            shape_bound: 3.0,
            uncertainty: false,
            unconstrained: false,
        }
    }
}

impl FitConfig {
    /// The fast setting (`--fast`; docs/PERFORMANCE.md, "Fitting"): these settings with 3 mesh-flow samples {0, ½, 1}, at most 1 500 events, the
    /// trust region stopped at radius 0.05, the events dithered within their pixels (without
    /// the dither, starts without motion stay where they are at this event cap) and voted into
    /// 3 × 3-pixel IWE cells (the capped events of fast windows fill the pixel grid too thinly;
    /// "A coarser IWE grid").
    pub fn fast(mut self) -> Self {
        self.objective.samples = vec![0.0, 0.5, 1.0];
        self.objective.event_cap = 1500;
        self.objective.dither = true;
        self.objective.iwe_scale = 3;
        self.tr_min_radius = 0.05;
        self
    }
}

/// One recorded iteration.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TraceEntry {
    /// Iteration.
    pub iter: u64,
    /// Objective at the iterate.
    pub cost: f64,
    /// Best objective so far.
    pub best_cost: f64,
    /// The iterate φ₁ (61 values, the `HandParams` layout).
    pub params: Vec<f64>,
}

/// An argmin observer that records every iteration (for the JSON trace and Rerun).
#[derive(Debug, Clone, Default)]
pub struct TraceObserver {
    /// The entries (shared with the caller).
    pub entries: Arc<Mutex<Vec<TraceEntry>>>,
}

impl TraceObserver {
    fn record(&self, iter: u64, cost: f64, best_cost: f64, params: Option<&DVector<f64>>) {
        if let Ok(mut e) = self.entries.lock() {
            e.push(TraceEntry { iter, cost, best_cost, params: params.map(|p| p.iter().copied().collect()).unwrap_or_default() });
        }
    }
}

impl Observe<adam::State> for TraceObserver {
    fn observe_iter(&mut self, state: &adam::State, _kv: &KV) -> Result<(), argmin::core::Error> {
        self.record(state.get_iter(), state.get_cost(), state.get_best_cost(), state.get_param());
        Ok(())
    }
}

impl Observe<trust_region::State> for TraceObserver {
    fn observe_iter(&mut self, state: &trust_region::State, _kv: &KV) -> Result<(), argmin::core::Error> {
        self.record(state.get_iter(), state.get_cost(), state.get_best_cost(), state.get_param());
        Ok(())
    }
}

/// The result of one fit.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FitResult {
    /// φ₁ found (inside the bounds).
    pub params: HandParams,
    /// The terms at the start.
    pub initial: Terms,
    /// The terms at the result.
    pub terms: Terms,
    /// Solver iterations.
    pub iterations: u64,
    /// Objective evaluations.
    pub evaluations: u64,
    /// Wall time (s), without the time spent in an [`IterationHook`].
    pub seconds: f64,
    /// Why it stopped.
    pub termination: String,
    /// Per-iteration record.
    pub trace: Vec<TraceEntry>,
    /// Standard deviations at the result, when asked for.
    pub uncertainty: Option<uncertainty::Uncertainty>,
}

/// Parameter scales D (trust region): translation 1 cm, rotations 0.1 rad, shape 0.3.
pub fn parameter_scales() -> [f64; NUM_PARAMS] {
    std::array::from_fn(|i| match i {
        0..3 => 0.01,
        3..51 => 0.1,
        _ => 0.3,
    })
}

/// Called by the solver after every iteration with (iteration, φ₁, objective): a live view
/// (e.g. a Rerun stream) of a fit in progress.
pub type IterationHook = Box<dyn FnMut(u64, &[f64], f64) + Send>;

/// An argmin observer calling an [`IterationHook`], timing it (so that a fit's reported time
/// leaves out the hook's own work).
#[derive(Clone)]
struct HookObserver(Arc<Mutex<(IterationHook, f64)>>);

impl HookObserver {
    fn new(h: IterationHook) -> Self {
        Self(Arc::new(Mutex::new((h, 0.0))))
    }

    fn call(&self, iter: u64, p: Option<&DVector<f64>>, cost: f64) {
        if let (Ok(mut h), Some(p)) = (self.0.lock(), p) {
            let t = std::time::Instant::now();
            (h.0)(iter, p.as_slice(), cost);
            h.1 += t.elapsed().as_secs_f64();
        }
    }

    fn seconds(&self) -> f64 {
        self.0.lock().map(|h| h.1).unwrap_or(0.0)
    }
}

impl Observe<adam::State> for HookObserver {
    fn observe_iter(&mut self, state: &adam::State, _kv: &KV) -> Result<(), argmin::core::Error> {
        self.call(state.get_iter(), state.get_param(), state.get_cost());
        Ok(())
    }
}

impl Observe<trust_region::State> for HookObserver {
    fn observe_iter(&mut self, state: &trust_region::State, _kv: &KV) -> Result<(), argmin::core::Error> {
        self.call(state.get_iter(), state.get_param(), state.get_cost());
        Ok(())
    }
}

/// Fits φ₁ on `win` (its φ₀ held) from `init`. Make the window with `cfg.objective` (its
/// event cap): [`FitWindow::new`].
pub fn fit_window(win: &FitWindow<'_>, init: &HandParams, cfg: &FitConfig) -> Result<FitResult, argmin::core::Error> {
    fit_window_with(win, init, cfg, None)
}

/// [`fit_window`] with a hook called after every iteration.
pub fn fit_window_with(
    win: &FitWindow<'_>,
    init: &HandParams,
    cfg: &FitConfig,
    hook: Option<IterationHook>,
) -> Result<FitResult, argmin::core::Error> {
    let (model, p0) = (win.model, &win.p0);
    crate::interp::check_samples(&cfg.objective.samples).map_err(|e| argmin::core::Error::msg(e.to_string()))?;
    let hook = hook.map(HookObserver::new);
    let start = std::time::Instant::now();
    let bounds =
        if cfg.unconstrained { Bounds::none() } else { Bounds::anatomical(model, init, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape) };
    let x0 = DVector::from_vec(bounds.clamp(&init.to_vec()));
    let mut problem = FitProblem::new(win, &cfg.objective, bounds.clone());
    if cfg.prior_centre == PriorCentre::Start {
        let w = cfg.prior_start_weight;
        if !(0.0..=1.0).contains(&w) {
            return Err(argmin::core::Error::msg(format!("the prior's start weight must be in [0, 1] (got {w})")));
        }
        let start = HandParams::try_from_slice(x0.as_slice()).unwrap_or(*init);
        problem = problem.centre_prior_on(&blended_centre(p0, &start, w));
    }
    let initial = problem.evaluate(x0.as_slice())?.terms;
    problem.release();
    let trace = TraceObserver::default();
    let (best, iterations, termination) = match cfg.solver {
        SolverKind::Adam => {
            let mut s = adam::Adam::new(&bounds.lower, &bounds.upper);
            s.lr = cfg.adam_lr;
            s.tol_cost = cfg.tol_cost;
            let res = Executor::new(&problem, s)
                .configure(|st| st.param(x0.clone()).max_iters(cfg.max_iters))
                .add_observer(trace.clone(), ObserverMode::Always)
                .add_observer(hook.clone().unwrap_or_else(|| HookObserver::new(Box::new(|_, _, _| {}))), ObserverMode::Always)
                .run()?;
            let result = if cfg.unconstrained { res.state.param.clone() } else { res.state.best_param.clone() };
            (result, res.state.iter, format!("{}", res.state.termination_status))
        }
        SolverKind::Lbfgs => {
            // Rounds of L-BFGS between re-anchored correspondences (argmin's line search needs
            // one smooth function per run).
            let rounds = 4u64;
            let mut x = x0.clone();
            let (mut iters, mut status) = (0, String::new());
            for _ in 0..rounds {
                let f_start = problem.anchor(x.as_slice())?.terms.total;
                let proj = Projected { inner: &problem, kappa: 1e4 };
                let s = LBFGS::new(MoreThuenteLineSearch::new(), 7).with_tolerance_cost(cfg.tol_cost)?;
                let res = Executor::new(proj, s)
                    .configure(|st| st.param(x.clone()).max_iters(cfg.max_iters.div_ceil(rounds)))
                    .add_observer(trace.clone(), ObserverMode::Always)
                    .add_observer(hook.clone().unwrap_or_else(|| HookObserver::new(Box::new(|_, _, _| {}))), ObserverMode::Always)
                    .run()?;
                iters += res.state.iter;
                status = format!("{}", res.state.termination_status);
                let best = res.state.best_param.clone().unwrap_or_else(|| x.clone());
                let improved = f_start - res.state.best_cost;
                x = DVector::from_vec(bounds.clamp(best.as_slice()));
                if improved <= cfg.tol_cost {
                    break;
                }
            }
            (Some(x), iters, status)
        }
        SolverKind::TrustRegion => {
            let mut s = trust_region::BoxTrustRegion::new(&bounds.lower, &bounds.upper, &parameter_scales());
            s.tol_cost = cfg.tol_cost;
            s.min_radius = cfg.tr_min_radius;
            s.self_scaling = cfg.tr_self_scaling;
            let res = Executor::new(&problem, s)
                .configure(|st| st.param(x0.clone()).max_iters(cfg.max_iters))
                .add_observer(trace.clone(), ObserverMode::Always)
                .add_observer(hook.clone().unwrap_or_else(|| HookObserver::new(Box::new(|_, _, _| {}))), ObserverMode::Always)
                .run()?;
            // The last iterate, not argmin's "best": costs under different anchors do not compare.
            (res.state.param.clone(), res.state.iter, format!("{}", res.state.termination_status))
        }
    };
    // The result's terms with its own correspondences.
    problem.release();
    let best = bounds.clamp(best.unwrap_or(x0).as_slice());
    let terms = problem.evaluate(&best)?.terms;
    let unc = if cfg.uncertainty { Some(uncertainty::uncertainty(model, &problem, &best)?) } else { None };
    let params = HandParams::try_from_slice(&best).map_err(|e| argmin::core::Error::msg(e.to_string()))?;
    let trace = trace.entries.lock().map(|e| e.clone()).unwrap_or_default();
    Ok(FitResult {
        params,
        initial,
        terms,
        iterations,
        evaluations: problem.evaluations(),
        seconds: start.elapsed().as_secs_f64() - hook.as_ref().map_or(0.0, HookObserver::seconds),
        termination,
        trace,
        uncertainty: unc,
    })
}

/// φ + N(0, σ) on global rotation, articulation and shape and N(0, σ/20) metres on translation,
/// i.i.d. per component (the paper's noise protocol, REFERENCE.md §9), seeded.
pub fn perturb(p: &HandParams, sigma: f64, seed: u64) -> HandParams {
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut v = p.to_vec();
    for (i, x) in v.iter_mut().enumerate() {
        let n: f64 = StandardNormal.sample(&mut rng);
        *x += n * if i < 3 { sigma / 20.0 } else { sigma };
    }
    HandParams::try_from_slice(&v).unwrap_or(*p)
}
