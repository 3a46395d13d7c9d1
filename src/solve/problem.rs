//! The fitting problem of one window as argmin sees it: φ₁ (61 values) with φ₀ held, the
//! objective of [`crate::objective::total`] as `CostFunction` + `Gradient`, and the
//! Gauss–Newton matrix of its least-squares terms (edge, smoothness) as `Hessian`.
//!
//! Evaluations are cached by parameter vector (the last 6 points), so a solver that asks for
//! the cost, then the gradient, then the Gauss–Newton matrix at the same point pays for one
//! objective evaluation.

use std::cell::{Cell, RefCell};

use argmin::core::{CostFunction, Error, Gradient, Hessian};
use hand_model::{HandModel, HandParams, JointLimits, NUM_PARAMS};
use nalgebra::{DMatrix, DVector};

use crate::objective::contour::ContourPairs;
use crate::objective::edge::Correspondence;
use crate::objective::total::{gauss_newton_1, objective_with_gradient_in, ObjectiveConfig, ObjectiveScratch, Terms};
use crate::window::FitWindow;

/// Box bounds on φ₁ (lower ≤ φ ≤ upper, per component; equal bounds hold a component).
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    /// Lower bounds.
    pub lower: [f64; NUM_PARAMS],
    /// Upper bounds.
    pub upper: [f64; NUM_PARAMS],
}

impl Bounds {
    /// Anatomical joint limits on the articulation ([`JointLimits::anatomical`], in the model's
    /// `pose` convention), translation within `trans_m` of `init`, shape within ±`shape` (or held
    /// at `init`'s when `fix_shape`), global rotation unbounded.
    pub fn anatomical(model: &HandModel, init: &HandParams, trans_m: f64, shape: f64, fix_shape: bool) -> Self {
        let (lo, hi) = JointLimits::anatomical().pose_bounds(model);
        let mut b = Self::none();
        for a in 0..3 {
            b.lower[a] = init.trans[a] - trans_m;
            b.upper[a] = init.trans[a] + trans_m;
        }
        b.lower[6..51].copy_from_slice(&lo);
        b.upper[6..51].copy_from_slice(&hi);
        for k in 0..10 {
            (b.lower[51 + k], b.upper[51 + k]) = if fix_shape { (init.betas[k], init.betas[k]) } else { (-shape, shape) };
        }
        b
    }

    /// No bounds (every component within ±10³, which no parameter reaches).
    pub fn none() -> Self {
        Self { lower: [-1e3; NUM_PARAMS], upper: [1e3; NUM_PARAMS] }
    }

    /// The nearest point inside the bounds.
    pub fn clamp(&self, x: &[f64]) -> Vec<f64> {
        x.iter().zip(self.lower.iter().zip(&self.upper)).map(|(v, (l, u))| v.clamp(*l, *u)).collect()
    }

    /// Whether x lies inside (inclusive).
    pub fn contains(&self, x: &[f64]) -> bool {
        x.iter().zip(self.lower.iter().zip(&self.upper)).all(|(v, (l, u))| *v >= *l && *v <= *u)
    }
}

thread_local! {
    /// The buffers of this thread's last finished fit, taken by its next one: a track fits
    /// window after window, and its images are then allocated and zeroed once, not per window
    /// (a reused scratch gives the same results as a new one; `total.rs` tests it).
    static SPARE_SCRATCH: RefCell<Option<ObjectiveScratch>> = const { RefCell::new(None) };
}

/// Evaluations kept: the trust region's last accepted point survives the rejected steps that
/// end a fit (radius 1 → below 0.05 takes 3), so the result's evaluation finds it.
const CACHED: usize = 6;

/// One cached evaluation.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The point.
    pub x: Vec<f64>,
    /// Per-term values.
    pub terms: Terms,
    /// ∂L/∂φ₁.
    pub grad: [f64; NUM_PARAMS],
    /// λ_CM ∂L_CM/∂φ₁.
    pub cm_grad: [f64; NUM_PARAMS],
    /// The edge correspondences chosen there.
    pub corr: Vec<Correspondence>,
    /// The contour pairs chosen there.
    pub contour: ContourPairs,
}

/// The problem: fit φ₁ on one window with φ₀ held.
#[derive(Debug)]
pub struct FitProblem<'a> {
    win: &'a FitWindow<'a>,
    cfg: ObjectiveConfig,
    /// The box.
    pub bounds: Bounds,
    scratch: RefCell<ObjectiveScratch>,
    cache: RefCell<Vec<Evaluation>>,
    evaluations: Cell<u64>,
}

impl<'a> FitProblem<'a> {
    /// The fit of φ₁ on `win` (its φ₀ held) under the objective `cfg`, inside `bounds`.
    pub fn new(win: &'a FitWindow<'a>, cfg: &ObjectiveConfig, bounds: Bounds) -> Self {
        let mut scratch = SPARE_SCRATCH.with(|s| s.borrow_mut().take()).unwrap_or_else(ObjectiveScratch::holding_phi0);
        scratch.centre_prior_on(None);
        Self { win, cfg: cfg.clone(), bounds, scratch: RefCell::new(scratch), cache: RefCell::new(Vec::new()), evaluations: Cell::new(0) }
    }

    /// Number of objective evaluations so far.
    pub fn evaluations(&self) -> u64 {
        self.evaluations.get()
    }

    /// Number of events the objective sees.
    pub fn n_events(&self) -> usize {
        self.win.len()
    }

    /// The objective settings.
    pub fn config(&self) -> &ObjectiveConfig {
        &self.cfg
    }

    /// φ₀.
    pub fn p0(&self) -> &HandParams {
        &self.win.p0
    }

    /// Centres the smoothness term on `c` instead of φ₀ (at or towards an absolute prediction
    /// of φ₁, see [`ObjectiveScratch::centre_prior_on`]), for every evaluation from now on.
    pub fn centre_prior_on(mut self, c: &HandParams) -> Self {
        self.scratch.get_mut().centre_prior_on(Some(*c));
        self.cache.get_mut().clear();
        self
    }

    /// The objective, gradient and correspondences at x (cached).
    pub fn evaluate(&self, x: &[f64]) -> Result<Evaluation, Error> {
        if let Some(e) = self.cache.borrow().iter().find(|e| e.x == x) {
            return Ok(e.clone());
        }
        let p1 = HandParams::try_from_slice(x).map_err(|e| Error::msg(e.to_string()))?;
        let mut sc = self.scratch.borrow_mut();
        let (terms, _, grad) = objective_with_gradient_in(&mut sc, self.win, &p1, &self.cfg);
        self.evaluations.set(self.evaluations.get() + 1);
        let e = Evaluation {
            x: x.to_vec(),
            terms,
            grad,
            cm_grad: *sc.cm_gradient_1(),
            corr: sc.correspondences().to_vec(),
            contour: sc.contour_pairs().clone(),
        };
        let mut cache = self.cache.borrow_mut();
        if cache.len() >= CACHED {
            cache.remove(0);
        }
        cache.push(e.clone());
        Ok(e)
    }

    /// Re-chooses the edge correspondences at x and holds them for the evaluations that follow
    /// (ICP-style: between anchors the objective is smooth in φ₁); returns x's evaluation.
    pub fn anchor(&self, x: &[f64]) -> Result<Evaluation, Error> {
        if self.cfg.lambda_edge == 0.0 && self.cfg.lambda_contour == 0.0 {
            // No correspondences to re-choose.
            return self.evaluate(x);
        }
        self.scratch.borrow_mut().release();
        self.cache.borrow_mut().clear();
        let e = self.evaluate(x)?;
        self.scratch.borrow_mut().hold_correspondences(e.corr.clone());
        Ok(e)
    }

    /// Lets every evaluation choose its own correspondences (the paper's protocol). The cached
    /// evaluations are dropped only if they were made with held correspondences: otherwise they
    /// are what an evaluation would compute again (the start, evaluated before the solver
    /// runs and again as its first iterate, and the last iterate, evaluated for the result).
    pub fn release(&self) {
        let mut sc = self.scratch.borrow_mut();
        if sc.holds_correspondences() {
            sc.release();
            self.cache.borrow_mut().clear();
        }
    }

    /// The Gauss–Newton matrix (edge + smoothness) at x, with x's correspondences.
    pub fn gauss_newton(&self, x: &[f64]) -> Result<DMatrix<f64>, Error> {
        let e = self.evaluate(x)?;
        let p1 = HandParams::try_from_slice(x).map_err(|e| Error::msg(e.to_string()))?;
        let centre = self.scratch.borrow().prior_centre().unwrap_or(self.win.p0);
        let h = gauss_newton_1(self.win, &centre, &p1, (&e.corr, &e.contour), &self.cfg);
        Ok(DMatrix::from_row_slice(NUM_PARAMS, NUM_PARAMS, &h))
    }
}

impl CostFunction for &FitProblem<'_> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, Error> {
        Ok(self.evaluate(x.as_slice())?.terms.total)
    }
}

impl Gradient for &FitProblem<'_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;

    fn gradient(&self, x: &Self::Param) -> Result<Self::Gradient, Error> {
        Ok(DVector::from_row_slice(&self.evaluate(x.as_slice())?.grad))
    }
}

impl Hessian for &FitProblem<'_> {
    type Param = DVector<f64>;
    type Hessian = DMatrix<f64>;

    fn hessian(&self, x: &Self::Param) -> Result<Self::Hessian, Error> {
        self.gauss_newton(x.as_slice())
    }
}

impl Drop for FitProblem<'_> {
    fn drop(&mut self) {
        let mut scratch = std::mem::take(self.scratch.get_mut());
        scratch.release();
        SPARE_SCRATCH.with(|s| *s.borrow_mut() = Some(scratch));
    }
}

/// Problems whose edge correspondences a solver can re-anchor (see [`FitProblem::anchor`]).
pub trait Anchor {
    /// Re-anchors at x and returns the objective there.
    fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error>;
}

impl Anchor for &FitProblem<'_> {
    fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error> {
        Ok(FitProblem::anchor(self, x.as_slice())?.terms.total)
    }
}

/// The problem for an unconstrained solver (L-BFGS): f(P(x)) + ½κ‖x − P(x)‖² with P the
/// projection onto the box, equal to f inside the box and continuous. Its gradient is
/// ∂f/∂x_i at P(x) on the components inside their bounds and κ(x_i − P(x)_i) on those outside:
/// it jumps at a bound where ∂f/∂x_i ≠ 0 (from ∂f/∂x_i inside to ≈ 0 just outside), so a line
/// search may stop there. The solver's result is projected.
#[derive(Debug)]
pub struct Projected<'p, 'a> {
    /// The bounded problem.
    pub inner: &'p FitProblem<'a>,
    /// κ.
    pub kappa: f64,
}

impl CostFunction for Projected<'_, '_> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, Error> {
        let p = self.inner.bounds.clamp(x.as_slice());
        let out: f64 = x.iter().zip(&p).map(|(a, b)| (a - b) * (a - b)).sum();
        Ok(self.inner.evaluate(&p)?.terms.total + 0.5 * self.kappa * out)
    }
}

impl Gradient for Projected<'_, '_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;

    fn gradient(&self, x: &Self::Param) -> Result<Self::Gradient, Error> {
        let p = self.inner.bounds.clamp(x.as_slice());
        let g = self.inner.evaluate(&p)?.grad;
        Ok(DVector::from_iterator(NUM_PARAMS, (0..NUM_PARAMS).map(|i| if x[i] == p[i] { g[i] } else { self.kappa * (x[i] - p[i]) })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{simulate, Gesture, Motion, SimConfig, Simulation};
    use hand_model::testing::worst_relative_error;

    /// A simulated grab at half speed: the model, the simulator's settings, its events, the
    /// window [t0, t1) and the ground truth (φ₀, φ₁) at its ends.
    fn grab_window() -> (HandModel, SimConfig, Simulation, [i64; 2], [HandParams; 2]) {
        let model = hand_model::builtin::load().unwrap();
        let sc = SimConfig::default();
        let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.5, 4);
        let sim = simulate(&model, &motion, &sc, 0.2, 4);
        let (t0, t1) = (66_667, 133_334);
        let ends = [motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6)];
        (model, sc, sim, [t0, t1], ends)
    }

    /// The gradient the solvers use — `FitProblem`'s, the λ-weighted total of every term over
    /// the capped events (half the window's), the edge term with its correspondences held
    /// (as between the trust region's anchors), the keypoint term on detections beside the
    /// truth, the prior centred on φ₀ or on a start —
    /// against central differences of the same problem's cost, for every edge form.
    /// - Without the CM term the terms are smooth: agreement to 1e-7 of |∇L|·|d| (measured
    ///   ≤ 1.4e-8). A sign error in the smoothness weight gives 1.7e-2, in the edge weight 0.4.
    /// - The CM gradient holds the mesh flow's coverage and barycentrics and the voting cells
    ///   constant (documented in `cm.rs`, where it is tested to 1e-6 against that frozen
    ///   objective). Against the objective itself what those choices leave out measures
    ///   1.5e-2 of |∇L|·|d| for CM alone (bound 5e-2; a sign error in its weight gives 0.38) and ≤ 3.4e-4
    ///   with the edge and smoothness terms beside it (bound 1e-3).
    #[test]
    fn the_solvers_total_gradient_matches_central_differences() {
        use crate::objective::edge::EdgeForm;
        use crate::objective::smooth::SmoothForm;
        let (model, sc, sim, [t0, t1], [p0, mut p1]) = grab_window();
        let ends_truth = p1;
        let w = sim.events.window(t0, t1);
        p1.trans[0] += 0.004;
        p1.pose[4] += 0.1;
        p1.global_orient[1] += 0.05;
        let x = p1.to_vec();
        let mut start = p1;
        start.pose[7] -= 0.2;
        for form in [EdgeForm::IweToVertex, EdgeForm::IweToVertexReference, EdgeForm::VertexToEvent] {
            // (λ_CM, λ_edge, λ_smooth, bound): the smooth terms alone, CM alone, all three.
            for (lambda_cm, lambda_edge, lambda_smooth, bound) in [(0.0, 0.2, 10.0, 1e-7), (3.0, 0.0, 0.0, 5e-2), (3.0, 0.2, 0.1, 1e-3)] {
                for centred in [false, true] {
                    let mut cfg = ObjectiveConfig::paper();
                    (cfg.lambda_cm, cfg.lambda_edge, cfg.lambda_smooth, cfg.smooth) =
                        (lambda_cm, lambda_edge, lambda_smooth, SmoothForm::Quadratic);
                    cfg.edge.form = form;
                    cfg.event_cap = w.len() / 2;
                    // Detected keypoints: the truth's, a few px off, with unequal σ.
                    let mut det = crate::objective::keypoints::exact_detections(&model, &sc.camera, &ends_truth, 2.0);
                    det.uv.iter_mut().enumerate().for_each(|(j, k)| k[0] += (j % 5) as f64 - 2.0);
                    det.sigma[4] = 5.0;
                    cfg.lambda_keypoints = 0.5;
                    let win = FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg).with_detections(Some(det));
                    let mut prob = FitProblem::new(&win, &cfg, Bounds::none());
                    if centred {
                        prob = prob.centre_prior_on(&start);
                    }
                    assert_eq!(prob.n_events(), w.len() / 2);
                    let e = prob.anchor(&x).unwrap();
                    assert!(lambda_edge == 0.0 || e.terms.edge_pairs > 10, "{form:?}: {} pairs", e.terms.edge_pairs);
                    let eval = |y: &[f64]| {
                        let e = prob.evaluate(y).unwrap();
                        (e.terms.total, e.grad.to_vec())
                    };
                    let err = worst_relative_error(&x, &eval);
                    assert!(
                        err < bound,
                        "{form:?}, λ ({lambda_cm}, {lambda_edge}, {lambda_smooth}), centred {centred}: relative error {err:e}"
                    );
                }
            }
        }
    }

    /// The projected problem's gradient (L-BFGS) against central differences of its cost, at
    /// a point with components above, below and inside the box, none within h of a bound
    /// (where the gradient jumps, as documented).
    #[test]
    fn the_projected_gradient_matches_central_differences_off_the_bounds() {
        let (model, sc, sim, [t0, t1], [p0, p1]) = grab_window();
        let w = sim.events.window(t0, t1);
        let cfg = ObjectiveConfig { lambda_cm: 0.0, lambda_edge: 0.0, lambda_smooth: 10.0, ..ObjectiveConfig::preset("fit").unwrap() };
        let bounds = Bounds::anatomical(&model, &p1, 0.01, 1.0, false);
        let win = FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg);
        let prob = FitProblem::new(&win, &cfg, bounds.clone());
        let mut x = p1.to_vec();
        x[0] += 0.03; // translation 2 cm above its bound
        x[51] = -1.5; // a shape coefficient 0.5 below its bound
        x[52] = 2.5;
        let inside = bounds.clamp(&x);
        assert!(inside[0] < x[0] && inside[51] > x[51] && inside[52] < x[52]);
        assert!((0..NUM_PARAMS).all(|i| (x[i] - bounds.lower[i]).abs() > 1e-4 && (x[i] - bounds.upper[i]).abs() > 1e-4));
        let proj = Projected { inner: &prob, kappa: 1e4 };
        let eval = |y: &[f64]| {
            let v = DVector::from_row_slice(y);
            (proj.cost(&v).unwrap(), proj.gradient(&v).unwrap().iter().copied().collect())
        };
        let err = worst_relative_error(&x, &eval);
        assert!(err < 1e-7, "relative error {err:e}");
    }

    /// A release keeps the cached evaluations made without held correspondences (a fit
    /// evaluates its start before the solver runs and its last iterate after it, and neither
    /// is computed twice), and drops those made with held ones, which a free evaluation at the
    /// same point would not reproduce.
    #[test]
    fn release_drops_only_the_evaluations_made_with_held_correspondences() {
        let (model, sc, sim, [t0, t1], [p0, p1]) = grab_window();
        let mut cfg = ObjectiveConfig::preset("fit").unwrap();
        cfg.lambda_edge = 0.2;
        let win = FitWindow::new(&model, &sc.camera, sim.events.window(t0, t1), (t0, t1), &p0, &cfg);
        let problem = |p1: &HandParams| FitProblem::new(&win, &cfg, Bounds::anatomical(&model, p1, 0.05, 3.0, false));
        let fit = problem(&p1);
        let x = p1.to_vec();
        let free = fit.evaluate(&x).unwrap();
        fit.release();
        assert_eq!(fit.evaluate(&x).unwrap().terms, free.terms);
        assert_eq!(fit.evaluations(), 1, "a free evaluation is kept across a release");
        // Correspondences held at x, then a point elsewhere.
        fit.anchor(&x).unwrap();
        let mut y = x.clone();
        y[3] += 0.05;
        y[10] -= 0.1;
        fit.evaluate(&y).unwrap();
        assert_eq!(fit.evaluations(), 3);
        fit.release();
        let again = fit.evaluate(&y).unwrap();
        assert_eq!(fit.evaluations(), 4, "an evaluation with held correspondences is dropped by a release");
        assert_eq!(again.terms, problem(&p1).evaluate(&y).unwrap().terms, "y evaluated with its own correspondences");
    }

    /// A prior centred on c: the value and ∂L/∂φ₁ are the φ₀-centred ones with λ S(φ₀, φ₁)
    /// replaced by λ S(c, φ₁), the Gauss–Newton matrix is the same diagonal (the weights do not
    /// depend on the centre), and a problem made afterwards (which reuses the thread's scratch)
    /// is centred on φ₀ again.
    #[test]
    fn a_prior_centred_on_the_start_replaces_the_motion_prior_only() {
        use crate::objective::{smooth::smooth_with_gradient, Term};
        let (model, sc, sim, [t0, t1], [p0, p1]) = grab_window();
        let cfg = ObjectiveConfig::preset("fit").unwrap();
        let win = FitWindow::new(&model, &sc.camera, sim.events.window(t0, t1), (t0, t1), &p0, &cfg);
        let problem = || FitProblem::new(&win, &cfg, Bounds::anatomical(&model, &p1, 0.05, 3.0, false));
        let mut c = p1;
        c.pose[4] += 0.2;
        c.trans[2] -= 0.01;
        c.global_orient[0] += 0.1;
        let x = p1.to_vec();
        let plain = problem().evaluate(&x).unwrap();
        let centred_problem = problem().centre_prior_on(&c);
        let centred = centred_problem.evaluate(&x).unwrap();
        let Term { loss: s0, d_phi1: g0, .. } = smooth_with_gradient(&p0, &p1, cfg.smooth, &cfg.smooth_scale);
        let Term { loss: sc_, d_phi1: gc, .. } = smooth_with_gradient(&c, &p1, cfg.smooth, &cfg.smooth_scale);
        assert!(sc_ > 0.0 && (sc_ - s0).abs() > 1e-3, "the two centres give different priors");
        assert_eq!(centred.terms.smooth, sc_);
        assert_eq!(centred.terms.cm, plain.terms.cm);
        let l = cfg.lambda_smooth;
        assert!((centred.terms.total - (plain.terms.total - l * s0 + l * sc_)).abs() < 1e-12);
        for i in 0..NUM_PARAMS {
            let want = plain.grad[i] - l * g0[i] + l * gc[i];
            assert!((centred.grad[i] - want).abs() < 1e-9 * (1.0 + want.abs()), "component {i}: {} vs {want}", centred.grad[i]);
        }
        assert_eq!(centred_problem.gauss_newton(&x).unwrap(), problem().gauss_newton(&x).unwrap());
        drop(centred_problem);
        assert_eq!(problem().evaluate(&x).unwrap().terms, plain.terms, "a new problem is centred on φ₀");
    }

    /// `Auto` is the start for absolute predictions and φ₀ otherwise; explicit choices stay.
    #[test]
    fn auto_resolves_by_the_kind_of_start() {
        use super::super::PriorCentre;
        assert_eq!(PriorCentre::Auto.resolve(true), PriorCentre::Start);
        assert_eq!(PriorCentre::Auto.resolve(false), PriorCentre::Phi0);
        assert_eq!(PriorCentre::Phi0.resolve(true), PriorCentre::Phi0);
        assert_eq!(PriorCentre::Start.resolve(false), PriorCentre::Start);
        assert_eq!("start".parse::<PriorCentre>(), Ok(PriorCentre::Start));
        assert!("middle".parse::<PriorCentre>().unwrap_err().contains("auto, phi0, start"));
    }
}
