//! Fixed-lag smoothing: the last N windows fitted as one problem, so that a frame's pose is
//! re-estimated while the events of the N − 1 windows after it arrive.
//!
//! Unknowns x = (φ_1 … φ_N), the ends of the N windows; φ_0 (the end of the window before them)
//! and φ_−1 are held: they have left the lag. With L_i the window objective of window i between
//! φ_{i−1} and φ_i ([`crate::objective::total`], its own terms and weights) and S the quadratic
//! motion prior's weighted squares ([`SmoothForm::Quadratic`]),
//!
//!   L(x) = Σ_{i=1..N} L_i(φ_{i−1}, φ_i) + λ_cv Σ_{i=1..N} S(2φ_{i−1} − φ_{i−2}, φ_i),
//!
//! the second sum a constant-velocity motion model: the squared accelerations
//! φ_i − 2φ_{i−1} + φ_{i−2}. A window with an absolute prediction s_i of φ_i (a network's)
//! splits its motion prior as the single-window fit centred between φ₀ and the start does:
//! (1 − w)·λ_smooth·L_smooth(φ_{i−1}, φ_i) + w·λ_smooth·L_smooth(s_i, φ_i). Every window's φ₀ is now a variable, so ∂L_i/∂φ₀ is used. The
//! Gauss–Newton matrix holds each window's least-squares terms in its φ_i block and the motion
//! model exactly (a banded quadratic); the trust region's curvature estimate learns the rest.

use std::cell::RefCell;

use argmin::core::{CostFunction, Error, Executor, Gradient, Hessian, State};
use hand_model::{HandParams, NUM_PARAMS};
use nalgebra::{DMatrix, DVector};

use super::problem::{Anchor, Bounds};
use super::{parameter_scales, trust_region, FitConfig};
use crate::objective::contour::ContourPairs;
use crate::objective::edge::Correspondence;
use crate::objective::smooth::{smooth_residuals, smooth_with_gradient, SmoothForm};
use crate::objective::total::{gauss_newton_1, objective_with_gradient_in, ObjectiveConfig, ObjectiveScratch, Terms};
use crate::window::FitWindow;

/// Fixed-lag settings (serde: the `[track.lag]` part of a config file).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LagConfig {
    /// N, the windows fitted together (1: each window alone, no smoothing).
    pub frames: usize,
    /// λ_cv, the weight of the constant-velocity model (on the quadratic prior's squares).
    pub lambda_cv: f64,
    /// The smoother's keypoint σ ([`frame_uncertainty`]) is multiplied by this: the objective is
    /// not a negative log-likelihood, and its Laplace σ is ≈ 16× too wide. 0.064 puts 61 % of the
    /// keypoint errors within 1σ (a calibrated 3-D Gaussian's share) on four tuning sequences
    /// tracked from σ = 0.16 predictions with `--fast --lag 3` (docs/RESULTS.md).
    pub sigma_scale: f64,
    /// The same for windows with detected keypoints (`--keypoints`), whose term dominates the
    /// curvature: 0.33 puts 61 % within 1σ on the same four sequences tracked from their first
    /// frame with `--keypoints --lag 3`.
    pub sigma_scale_keypoints: f64,
}

impl Default for LagConfig {
    fn default() -> Self {
        Self { frames: 1, lambda_cv: 10.0, sigma_scale: 0.064, sigma_scale_keypoints: 0.33 }
    }
}

/// One window's evaluation at x.
#[derive(Debug, Clone)]
struct WindowEval {
    terms: Terms,
    corr: Vec<Correspondence>,
    contour: ContourPairs,
}

/// A window's prediction s_i and the weight w of the motion prior's share towards it.
pub type Towards = Option<(HandParams, f64)>;

/// The last evaluation: x, the total, the gradient, each window's terms and pairs.
type Cached = (Vec<f64>, f64, Vec<f64>, Vec<WindowEval>);

/// The joint problem of N windows (module doc).
pub struct FixedLag<'w, 'a> {
    windows: RefCell<Vec<(&'w mut FitWindow<'a>, ObjectiveScratch)>>,
    /// Per window: its prediction s_i and the weight w, or None.
    predictions: Vec<Towards>,
    /// Per window: its objective, the motion prior's weight times 1 − w where it has a
    /// prediction.
    objectives: Vec<ObjectiveConfig>,
    held: [HandParams; 2],
    cfg: FitConfig,
    lambda_cv: f64,
    /// The last evaluation.
    cache: RefCell<Option<Cached>>,
}

/// φ_i of x (i = 1 … N), or the held frames for i = 0, −1.
fn frame(x: &[f64], held: &[HandParams; 2], i: isize) -> Result<HandParams, Error> {
    match i {
        -1 => Ok(held[0]),
        0 => Ok(held[1]),
        _ => {
            let k = (i - 1) as usize * NUM_PARAMS;
            HandParams::try_from_slice(&x[k..k + NUM_PARAMS]).map_err(|e| Error::msg(e.to_string()))
        }
    }
}

impl<'w, 'a> FixedLag<'w, 'a> {
    /// The problem over `windows` (in time order; window i's φ₀ is set to φ_{i−1} at every
    /// evaluation), with `held` = [φ_−1, φ_0].
    pub fn new(windows: Vec<&'w mut FitWindow<'a>>, held: [HandParams; 2], cfg: &FitConfig, lambda_cv: f64) -> Self {
        let (predictions, objectives) = (vec![None; windows.len()], vec![cfg.objective.clone(); windows.len()]);
        let windows = windows.into_iter().map(|w| (w, ObjectiveScratch::default())).collect();
        Self { windows: RefCell::new(windows), predictions, objectives, held, cfg: cfg.clone(), lambda_cv, cache: RefCell::new(None) }
    }

    /// Splits the motion prior of each window i with a prediction `predictions[i]` = (s_i, w)
    /// between φ_{i−1} and s_i (module doc).
    pub fn with_predictions(mut self, predictions: Vec<Towards>) -> Self {
        self.predictions = predictions;
        self.predictions.resize(self.frames(), None);
        for (o, t) in self.objectives.iter_mut().zip(&self.predictions) {
            o.lambda_smooth = self.cfg.objective.lambda_smooth * t.map_or(1.0, |(_, w)| 1.0 - w);
        }
        *self.cache.get_mut() = None;
        self
    }

    /// N.
    pub fn frames(&self) -> usize {
        self.windows.borrow().len()
    }

    /// The objective and its gradient at x (cached for the last point).
    fn evaluate(&self, x: &[f64]) -> Result<(f64, Vec<f64>), Error> {
        if let Some((cx, f, g, _)) = self.cache.borrow().as_ref() {
            if cx == x {
                return Ok((*f, g.clone()));
            }
        }
        let n = self.frames();
        let mut grad = vec![0.0; n * NUM_PARAMS];
        let mut total = 0.0;
        let mut evals = Vec::with_capacity(n);
        let mut windows = self.windows.borrow_mut();
        for (i, (win, sc)) in windows.iter_mut().enumerate() {
            let i1 = i as isize + 1;
            let (p0, p1) = (frame(x, &self.held, i1 - 1)?, frame(x, &self.held, i1)?);
            win.p0 = p0;
            let o = &self.objectives[i];
            let (terms, g0, g1) = objective_with_gradient_in(sc, win, &p1, o);
            total += terms.total;
            // The prediction's share of the motion prior: w·λ_smooth·L_smooth(s_i, φ_i).
            if let Some((s, w)) = self.predictions[i] {
                let t = smooth_with_gradient(&s, &p1, o.smooth, &o.smooth_scale);
                let lambda = w * self.cfg.objective.lambda_smooth;
                total += lambda * t.loss;
                for k in 0..NUM_PARAMS {
                    grad[i * NUM_PARAMS + k] += lambda * t.d_phi1[k];
                }
            }
            for k in 0..NUM_PARAMS {
                grad[i * NUM_PARAMS + k] += g1[k];
                if i > 0 {
                    grad[(i - 1) * NUM_PARAMS + k] += g0[k];
                }
            }
            evals.push(WindowEval { terms, corr: sc.correspondences().to_vec(), contour: sc.contour_pairs().clone() });
            // The motion model: S(2φ_{i−1} − φ_{i−2}, φ_i).
            if self.lambda_cv != 0.0 {
                let pm = frame(x, &self.held, i1 - 2)?;
                let c = centre(&p0, &pm)?;
                let t = smooth_with_gradient(&c, &p1, SmoothForm::Quadratic, &o.smooth_scale);
                total += self.lambda_cv * t.loss;
                for k in 0..NUM_PARAMS {
                    grad[i * NUM_PARAMS + k] += self.lambda_cv * t.d_phi1[k];
                    // ∂c/∂φ_{i−1} = 2, ∂c/∂φ_{i−2} = −1.
                    if i >= 1 {
                        grad[(i - 1) * NUM_PARAMS + k] += 2.0 * self.lambda_cv * t.d_phi0[k];
                    }
                    if i >= 2 {
                        grad[(i - 2) * NUM_PARAMS + k] -= self.lambda_cv * t.d_phi0[k];
                    }
                }
            }
        }
        *self.cache.borrow_mut() = Some((x.to_vec(), total, grad.clone(), evals));
        Ok((total, grad))
    }

    /// Each window's terms at x.
    pub fn terms(&self, x: &[f64]) -> Result<Vec<Terms>, Error> {
        self.evaluate(x)?;
        Ok(self.cache.borrow().as_ref().map(|c| c.3.iter().map(|e| e.terms.clone()).collect()).unwrap_or_default())
    }

    /// The Gauss–Newton matrix at x (module doc).
    fn gauss_newton(&self, x: &[f64]) -> Result<DMatrix<f64>, Error> {
        self.evaluate(x)?;
        let n = self.frames();
        let dim = n * NUM_PARAMS;
        let mut h = DMatrix::zeros(dim, dim);
        let cache = self.cache.borrow();
        let evals = cache.as_ref().map(|c| &c.3).ok_or_else(|| Error::msg("no evaluation"))?;
        let windows = self.windows.borrow();
        for (i, (win, _)) in windows.iter().enumerate() {
            let i1 = i as isize + 1;
            let (p0, p1) = (frame(x, &self.held, i1 - 1)?, frame(x, &self.held, i1)?);
            let e = &evals[i];
            let o = &self.objectives[i];
            // The window's own terms in its φ_i block (its smoothness with φ₀ held there)…
            let b = gauss_newton_1(win, &p0, &p1, (&e.corr, &e.contour), o);
            if let Some((s, w)) = self.predictions[i] {
                let (_, jd, outer) = smooth_residuals(&s, &p1, o.smooth, &o.smooth_scale);
                for k in 0..NUM_PARAMS {
                    h[(i * NUM_PARAMS + k, i * NUM_PARAMS + k)] += 2.0 * w * self.cfg.objective.lambda_smooth * outer * jd[k] * jd[k];
                }
            }
            for r in 0..NUM_PARAMS {
                for c in 0..NUM_PARAMS {
                    h[(i * NUM_PARAMS + r, i * NUM_PARAMS + c)] += b[r * NUM_PARAMS + c];
                }
            }
            // … with the smoothness term's blocks on φ_{i−1} (r = √w (φ_i − φ_{i−1})).
            if i > 0 && o.lambda_smooth != 0.0 {
                let (_, jd, outer) = smooth_residuals(&p0, &p1, o.smooth, &o.smooth_scale);
                for k in 0..NUM_PARAMS {
                    let v = 2.0 * o.lambda_smooth * outer * jd[k] * jd[k];
                    h[((i - 1) * NUM_PARAMS + k, (i - 1) * NUM_PARAMS + k)] += v;
                    h[((i - 1) * NUM_PARAMS + k, i * NUM_PARAMS + k)] -= v;
                    h[(i * NUM_PARAMS + k, (i - 1) * NUM_PARAMS + k)] -= v;
                }
            }
            // The motion model: r = √w (φ_i − 2φ_{i−1} + φ_{i−2}), exact.
            if self.lambda_cv != 0.0 {
                let (_, jd, _) = smooth_residuals(&p0, &p1, SmoothForm::Quadratic, &o.smooth_scale);
                let coef: Vec<(usize, f64)> = [(i as isize, 1.0), (i as isize - 1, -2.0), (i as isize - 2, 1.0)]
                    .into_iter()
                    .filter(|(j, _)| *j >= 0)
                    .map(|(j, c)| (j as usize, c))
                    .collect();
                for &(a, ca) in &coef {
                    for &(b, cb) in &coef {
                        for k in 0..NUM_PARAMS {
                            h[(a * NUM_PARAMS + k, b * NUM_PARAMS + k)] += 2.0 * self.lambda_cv * ca * cb * jd[k] * jd[k];
                        }
                    }
                }
            }
        }
        Ok(h)
    }
}

/// 2a − b, the constant-velocity prediction from the frames a and b before it.
fn centre(a: &HandParams, b: &HandParams) -> Result<HandParams, Error> {
    let (va, vb) = (a.to_vec(), b.to_vec());
    HandParams::try_from_slice(&va.iter().zip(&vb).map(|(a, b)| 2.0 * a - b).collect::<Vec<_>>()).map_err(|e| Error::msg(e.to_string()))
}

/// The result of one fixed-lag fit.
#[derive(Debug, Clone)]
pub struct LagFit {
    /// φ_1 … φ_N.
    pub params: Vec<HandParams>,
    /// Each window's terms at the result.
    pub terms: Vec<Terms>,
    /// Trust-region iterations.
    pub iterations: u64,
    /// Wall time (s).
    pub seconds: f64,
    /// Per frame, the keypoint σ (mm, OpenPose order) of the joint fit, when asked for
    /// (`cfg.uncertainty`, [`frame_uncertainty`]).
    pub keypoint_std_mm: Option<Vec<Vec<f64>>>,
}

/// The smoother's σ: the Laplace approximation of the joint problem at x, H by central
/// differences of its gradient (step 0.02 parameter scales) over the parameters the box leaves
/// free (`free`, indices into x), Σ = H⁻¹ ([`super::uncertainty::laplace_covariance`]); per
/// frame i its marginal block Σ_i and the keypoint σ sqrt(trace J_k Σ_i J_kᵀ) in mm (OpenPose
/// order). 2·|free| evaluations of the N windows.
pub fn frame_uncertainty(problem: &FixedLag<'_, '_>, x: &[f64], free: &[usize]) -> Result<Vec<Vec<f64>>, Error> {
    use super::uncertainty::{keypoint_std_mm, laplace_covariance};
    let scales = parameter_scales();
    let mut h = DMatrix::<f64>::zeros(free.len(), free.len());
    for (b, &j) in free.iter().enumerate() {
        let step = 0.02 * scales[j % NUM_PARAMS];
        let at = |s: f64| -> Result<Vec<f64>, Error> {
            let mut v = x.to_vec();
            v[j] += s;
            Ok(problem.evaluate(&v)?.1)
        };
        let (gp, gm) = (at(step)?, at(-step)?);
        for (a, &i) in free.iter().enumerate() {
            h[(a, b)] = (gp[i] - gm[i]) / (2.0 * step);
        }
    }
    let cov = laplace_covariance(&h);
    let model = problem.windows.borrow()[0].0.model;
    (0..problem.frames())
        .map(|f| {
            let local: Vec<(usize, usize)> =
                free.iter().enumerate().filter(|(_, &i)| i / NUM_PARAMS == f).map(|(a, &i)| (a, i % NUM_PARAMS)).collect();
            let block = DMatrix::from_fn(local.len(), local.len(), |r, c| cov[(local[r].0, local[c].0)]);
            let idx: Vec<usize> = local.iter().map(|l| l.1).collect();
            Ok(keypoint_std_mm(model, &frame(x, &problem.held, f as isize + 1)?, &block, &idx))
        })
        .collect()
}

/// φ_1 … φ_N from `init` (one start per window) on `windows` with [φ_−1, φ_0] = `held` and
/// the windows' `predictions` ([`FixedLag::with_predictions`]), by the
/// trust region on [`FixedLag`] inside each frame's box ([`Bounds::anatomical`] around its
/// start), with `cfg`'s objective and stopping rules (its solver setting is not read).
pub fn fit_fixed_lag(
    windows: Vec<&mut FitWindow<'_>>,
    held: [HandParams; 2],
    (init, predictions): (&[HandParams], Vec<Towards>),
    cfg: &FitConfig,
    lambda_cv: f64,
) -> Result<LagFit, Error> {
    crate::interp::check_samples(&cfg.objective.samples).map_err(|e| Error::msg(e.to_string()))?;
    if windows.len() != init.len() || windows.is_empty() {
        return Err(Error::msg(format!("{} windows and {} starts", windows.len(), init.len())));
    }
    let clock = std::time::Instant::now();
    let model = windows[0].model;
    let (mut lower, mut upper, mut scale, mut x0) = (vec![], vec![], vec![], vec![]);
    for p in init {
        let b = Bounds::anatomical(model, p, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape);
        x0.extend(b.clamp(&p.to_vec()));
        lower.extend(b.lower);
        upper.extend(b.upper);
        scale.extend(parameter_scales());
    }
    let problem = FixedLag::new(windows, held, cfg, lambda_cv).with_predictions(predictions);
    let mut s = trust_region::BoxTrustRegion::new(&lower, &upper, &scale);
    s.tol_cost = cfg.tol_cost;
    s.min_radius = cfg.tr_min_radius;
    s.self_scaling = cfg.tr_self_scaling;
    let x0 = DVector::from_vec(x0);
    let res = Executor::new(&problem, s).configure(|st| st.param(x0.clone()).max_iters(cfg.max_iters)).run()?;
    let iterations = res.state.get_iter();
    let x = res.state.param.clone().unwrap_or(x0);
    let params = (1..=init.len() as isize).map(|i| frame(x.as_slice(), &problem.held, i)).collect::<Result<Vec<_>, _>>()?;
    let terms = problem.terms(x.as_slice())?;
    let seconds = clock.elapsed().as_secs_f64();
    let keypoint_std_mm = if cfg.uncertainty {
        let free: Vec<usize> = (0..lower.len()).filter(|&i| upper[i] > lower[i]).collect();
        Some(frame_uncertainty(&problem, x.as_slice(), &free)?)
    } else {
        None
    };
    Ok(LagFit { params, terms, iterations, seconds, keypoint_std_mm })
}

// The trust region runs on `&FixedLag` (the problem stays the caller's, for its terms after).
impl CostFunction for &FixedLag<'_, '_> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, Error> {
        Ok(self.evaluate(x.as_slice())?.0)
    }
}

impl Gradient for &FixedLag<'_, '_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;

    fn gradient(&self, x: &Self::Param) -> Result<Self::Gradient, Error> {
        Ok(DVector::from_vec(self.evaluate(x.as_slice())?.1))
    }
}

impl Hessian for &FixedLag<'_, '_> {
    type Param = DVector<f64>;
    type Hessian = DMatrix<f64>;

    fn hessian(&self, x: &Self::Param) -> Result<Self::Hessian, Error> {
        self.gauss_newton(x.as_slice())
    }
}

/// Every evaluation chooses its own correspondences (the paper's protocol): anchoring is the cost.
impl Anchor for &FixedLag<'_, '_> {
    fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error> {
        self.cost(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objective::total::ObjectiveConfig;
    use crate::sim::{simulate, Gesture, Motion, SimConfig};
    use hand_model::testing::{central, worst_relative_error};

    /// Three windows of a simulated grab and the truth at their ends (and the two before).
    fn setup() -> (hand_model::HandModel, crate::sim::Simulation, Motion, Vec<(i64, i64)>) {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::Grab, 0.7, 0.45, 0.5, 4);
        let sim = simulate(&model, &motion, &SimConfig::default(), 0.4, 4);
        let spans = (2..5).map(|k| (k * 66_667, (k + 1) * 66_667)).collect();
        (model, sim, motion, spans)
    }

    fn at(motion: &Motion, t: i64) -> HandParams {
        motion.params_at(t as f64 * 1e-6)
    }

    fn problem_at<'w, 'a>(wins: &'w mut [FitWindow<'a>], held: [HandParams; 2], cfg: &FitConfig) -> FixedLag<'w, 'a> {
        FixedLag::new(wins.iter_mut().collect(), held, cfg, 10.0)
    }

    /// The joint cost's gradient against central differences along 8 pseudo-random directions
    /// (`hand_model::testing::worst_relative_error`), at a point off the truth:
    /// - with the windows' smoothness terms (window 2's split towards a prediction), window 3's
    ///   keypoint term and the motion model (smooth functions, each window's ∂L/∂φ₀ carried to the frame before it):
    ///   to 1e-9 of |∇L|·|d|; the same gradient without the windows' ∂L/∂φ₀ fails;
    /// - with the contrast term as well: to 5e-2, the bound of the single-window solver's total
    ///   gradient with the contrast on (`solve::problem`'s test: the bilinear votes are kinked
    ///   at pixel borders, which differences of 1e-6 cross). The contour term's gradient is
    ///   checked with its pairs held (`objective::contour`); re-chosen at every evaluation, its
    ///   few vertices' lookups cross cell borders as often.
    #[test]
    fn the_fixed_lag_gradient_matches_central_differences() {
        let (model, sim, motion, spans) = setup();
        let cam = SimConfig::default().camera;
        let held = [at(&motion, spans[0].0 - 66_667), at(&motion, spans[0].0)];
        let mut x: Vec<f64> = spans.iter().flat_map(|&(_, b)| at(&motion, b).to_vec()).collect();
        for (i, v) in x.iter_mut().enumerate() {
            *v += if i % NUM_PARAMS < 3 { 0.002 } else { 0.03 } * ((i * 7 % 5) as f64 - 2.0) / 2.0;
        }
        for (objective, bound) in [
            (ObjectiveConfig { lambda_cm: 0.0, ..ObjectiveConfig::fit() }, 1e-9),
            (ObjectiveConfig { dither: true, ..ObjectiveConfig::fit() }, 5e-2),
        ] {
            let cfg = FitConfig { objective, ..FitConfig::default() };
            let mut wins: Vec<FitWindow> = spans
                .iter()
                .map(|&(a, b)| FitWindow::new(&model, &cam, sim.events.window(a, b), (a, b), &held[1], &cfg.objective))
                .collect();
            // Window 3 with detected keypoints (the truth's, a few px off).
            let mut det = crate::objective::keypoints::exact_detections(&model, &cam, &at(&motion, spans[2].1), 2.0);
            det.uv.iter_mut().enumerate().for_each(|(j, k)| k[1] += (j % 3) as f64 - 1.0);
            wins[2] = wins[2].clone().with_detections(Some(det));
            // Window 2 with a prediction (the truth moved), splitting its motion prior.
            let mut s2 = at(&motion, spans[1].1);
            s2.trans[1] += 0.004;
            let problem = problem_at(&mut wins, held, &cfg).with_predictions(vec![None, Some((s2, 0.5)), None]);
            let err = worst_relative_error(&x, &|y| problem.evaluate(y).unwrap());
            assert!(err < bound, "λ_CM {}: relative error {err:e}", cfg.objective.lambda_cm);
            if cfg.objective.lambda_cm != 0.0 {
                assert!(problem.terms(&x).unwrap().iter().all(|t| t.cm < 0.0));
                continue;
            }
            // Without the windows' ∂L/∂φ₀: the smoothness term's −∂L/∂φ₁ on the frame before.
            let wrong = |y: &[f64]| {
                let (f, mut g) = problem.evaluate(y).unwrap();
                for i in 1..spans.len() {
                    let (p0, p1) = (frame(y, &held, i as isize).unwrap(), frame(y, &held, i as isize + 1).unwrap());
                    let t = smooth_with_gradient(&p0, &p1, cfg.objective.smooth, &cfg.objective.smooth_scale);
                    for k in 0..NUM_PARAMS {
                        // (Window 2's prior is split: 1 − w = ½ of it is towards φ₀.)
                        let share = if i == 1 { 0.5 } else { 1.0 };
                        g[(i - 1) * NUM_PARAMS + k] -= share * cfg.objective.lambda_smooth * t.d_phi0[k];
                    }
                }
                (f, g)
            };
            let bad = worst_relative_error(&x, &wrong);
            assert!(bad > 1e-3, "a gradient without ∂L/∂φ₀ passes too ({bad:e})");
        }
    }

    /// With the quadratic terms alone (the windows' smoothness, split towards a prediction in
    /// window 2, and the motion model) the
    /// Gauss–Newton matrix is the exact Hessian: its action on a direction matches the
    /// gradient's change along it.
    #[test]
    fn the_fixed_lag_gauss_newton_matrix_is_exact_for_the_quadratic_terms() {
        let cfg = FitConfig { objective: ObjectiveConfig { lambda_cm: 0.0, ..ObjectiveConfig::fit() }, ..FitConfig::default() };
        let (model, sim, motion, spans) = setup();
        let cam = SimConfig::default().camera;
        let held = [at(&motion, spans[0].0 - 66_667), at(&motion, spans[0].0)];
        let mut wins: Vec<FitWindow> =
            spans.iter().map(|&(a, b)| FitWindow::new(&model, &cam, sim.events.window(a, b), (a, b), &held[1], &cfg.objective)).collect();
        let mut s2 = at(&motion, spans[1].1);
        s2.trans[1] += 0.004;
        let problem = problem_at(&mut wins, held, &cfg).with_predictions(vec![None, Some((s2, 0.5)), None]);
        let x = DVector::from_iterator(3 * NUM_PARAMS, spans.iter().flat_map(|&(_, b)| at(&motion, b).to_vec())).add_scalar(0.01);
        let h = (&problem).hessian(&x).unwrap();
        let d = DVector::from_iterator(3 * NUM_PARAMS, (0..3 * NUM_PARAMS).map(|i| ((i * 13 % 7) as f64 - 3.0) / 3.0));
        let dg = central(|s| (&problem).gradient(&(&x + s * &d)).unwrap(), 1e-6);
        let err = (&h * &d - &dg).norm() / dg.norm();
        assert!(err < 1e-6, "relative error {err:e}");
    }

    /// The smoother's σ: finite and positive for every frame and keypoint, and it shrinks where a
    /// window carries more evidence (keypoint detections on window 3).
    #[test]
    fn the_smoothers_sigma_is_finite_and_shrinks_with_evidence() {
        let cfg = FitConfig { objective: ObjectiveConfig { lambda_cm: 0.0, ..ObjectiveConfig::fit() }, ..FitConfig::default() };
        let (model, sim, motion, spans) = setup();
        let cam = SimConfig::default().camera;
        let held = [at(&motion, spans[0].0 - 66_667), at(&motion, spans[0].0)];
        let x: Vec<f64> = spans.iter().flat_map(|&(_, b)| at(&motion, b).to_vec()).collect();
        let free: Vec<usize> = (0..x.len()).filter(|i| i % NUM_PARAMS < 51).collect();
        let sigma = |with_det: bool| {
            let mut wins: Vec<FitWindow> = spans
                .iter()
                .map(|&(a, b)| FitWindow::new(&model, &cam, sim.events.window(a, b), (a, b), &held[1], &cfg.objective))
                .collect();
            if with_det {
                let det = crate::objective::keypoints::exact_detections(&model, &cam, &at(&motion, spans[2].1), 2.0);
                wins[2] = wins[2].clone().with_detections(Some(det));
            }
            frame_uncertainty(&problem_at(&mut wins, held, &cfg), &x, &free).unwrap()
        };
        let (without, with) = (sigma(false), sigma(true));
        assert_eq!((without.len(), without[0].len()), (3, 21));
        assert!(without.iter().chain(&with).flatten().all(|s| s.is_finite() && *s > 0.0));
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean(&with[2]) < 0.5 * mean(&without[2]), "{} vs {}", mean(&with[2]), mean(&without[2]));
    }
}
