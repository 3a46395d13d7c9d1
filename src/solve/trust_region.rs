//! A box-constrained trust-region solver (argmin `Solver`) whose step is a box QP solved by
//! clarabel.
//!
//! At x with gradient g the model is m(s) = gᵀs + ½ sᵀBs, B = G + C: G the Gauss–Newton matrix
//! of the least-squares terms (edge, smoothness; [`super::problem::FitProblem`]'s `Hessian`),
//! C a curvature estimate for the rest (the CM term), built by damped BFGS updates (Powell) from
//! the steps s and the part of the gradient change G does not explain, y = Δg − G s, started at
//! c₀·D⁻² (D the parameter scales, c₀ = ‖D g₀‖∞ so that a first step is about one scale unit)
//! and rescaled after the first step to the curvature measured along it (Oren–Luenberger).
//! Before every later update C is scaled by τ = min(1, sᵀy / sᵀCs) (self-scaling BFGS with
//! Al-Baali's 1998 τ, which only shrinks C): a C that overstates the curvature along the step
//! is shrunk as a whole, not only along s, so that steps are not held short. With the fast
//! setting this takes a quarter to a third fewer iterations, 6–35 % across the studies
//! (docs/PERFORMANCE.md, "Fitting").
//! The step solves min m(s) s.t. max(lower − x, −Δ·D) ≤ s ≤ min(upper − x, Δ·D) — the box of
//! the bounds intersected with a scaled ∞-norm trust region — and is clamped into those bounds
//! (clarabel's interior point can sit a hair outside). ρ = (f(x) − f(x + s))/(−m(s)): accept if
//! ρ > 10⁻⁴; Δ ← Δ/4 if ρ < ¼, Δ ← min(2Δ, Δ_max) if ρ > ¾ and the step reached the region's
//! edge. Iterates never leave the bounds. Stops when the model predicts a decrease below the
//! tolerance (−m(s) ≤ tol) or the radius falls below its minimum.

use argmin::core::{CostFunction, Error, Gradient, Hessian, IterState, Problem, Solver, TerminationReason, TerminationStatus, KV};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use nalgebra::{DMatrix, DVector};

use super::problem::Anchor;

/// The state argmin keeps for this solver.
pub type State = IterState<DVector<f64>, DVector<f64>, (), DMatrix<f64>, (), f64>;

/// The trust-region solver.
#[derive(Debug, Clone)]
pub struct BoxTrustRegion {
    /// Initial radius (scale units).
    pub radius: f64,
    /// Largest radius.
    pub max_radius: f64,
    /// Stop on an accepted step with |Δf| ≤ this, or when the radius falls below `min_radius`.
    pub tol_cost: f64,
    /// Stop when the radius falls below this (scale units).
    pub min_radius: f64,
    /// Scale C by min(1, sᵀy / sᵀCs) before each update after the first (self-scaling).
    pub self_scaling: bool,
    scale: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// C (the curvature estimate beyond Gauss–Newton).
    curvature: Option<DMatrix<f64>>,
    /// Whether C is still C₀ (the first update rescales it).
    first_update: bool,
    converged: bool,
}

impl BoxTrustRegion {
    /// A solver inside `lower..upper` with parameter scales `scale`.
    pub fn new(lower: &[f64], upper: &[f64], scale: &[f64]) -> Self {
        Self {
            radius: 1.0,
            max_radius: 8.0,
            tol_cost: 8e-5,
            min_radius: 1e-3,
            self_scaling: true,
            scale: scale.to_vec(),
            lower: lower.to_vec(),
            upper: upper.to_vec(),
            curvature: None,
            first_update: true,
            converged: false,
        }
    }

    fn clamp(&self, x: &DVector<f64>) -> DVector<f64> {
        DVector::from_iterator(x.len(), x.iter().zip(self.lower.iter().zip(&self.upper)).map(|(v, (l, u))| v.clamp(*l, *u)))
    }
}

/// min ½ sᵀBs + gᵀs subject to lo ≤ s ≤ hi (lo ≤ 0 ≤ hi; B symmetric positive semi-definite):
/// [`box_qp_active_set`] when it finds the minimiser (its KKT conditions met), clarabel
/// otherwise ([`box_qp_clarabel`]). Both give the same minimiser of a positive-definite model;
/// the active-set solve is ≈ 50× cheaper for 61 variables (0.025 vs 1.22 ms,
/// docs/PERFORMANCE.md).
pub fn box_qp(b: &DMatrix<f64>, g: &DVector<f64>, lo: &[f64], hi: &[f64]) -> Result<DVector<f64>, Error> {
    match box_qp_active_set(b, g, lo, hi) {
        Some(s) => Ok(s),
        None => box_qp_clarabel(b, g, lo, hi),
    }
}

/// The box QP by a primal active-set method for a positive-definite B (after Nocedal & Wright,
/// Algorithm 16.3, for bounds): start at the unconstrained minimiser clamped into the box, its
/// clamped components at their bounds (the working set W); then repeatedly minimise over the
/// free components F with W held (B_FF s_F = −(g_F + B_FW s_W)) and move towards that point as
/// far as the box allows, adding the bound that blocks; at a minimiser over F, release the
/// bounds whose multipliers have the wrong sign (the model's slope (Bs + g)_i < 0 at a lower
/// bound, > 0 at an upper one), or stop when none has: s is then the QP's minimiser (KKT).
/// The Cholesky factor of B_FF is updated as F changes by one (a row and column removed or
/// inserted, O(|F|²)) and refactored when several bounds are released at once. Components
/// with lo = hi stay held. None when a factor is not positive definite or after 4n
/// iterations.
pub fn box_qp_active_set(b: &DMatrix<f64>, g: &DVector<f64>, lo: &[f64], hi: &[f64]) -> Option<DVector<f64>> {
    let n = g.len();
    let held = |i: usize| lo[i] >= hi[i];
    let newton = b.clone().cholesky()?.solve(&(-g));
    let mut s = DVector::from_iterator(n, (0..n).map(|i| newton[i].clamp(lo[i], hi[i])));
    let mut free: Vec<usize> = (0..n).filter(|&i| !held(i) && s[i] == newton[i]).collect();
    if free.len() == n {
        // The unconstrained minimiser lies in the box.
        return Some(s);
    }
    let factor = |free: &[usize]| DMatrix::from_fn(free.len(), free.len(), |r, c| b[(free[r], free[c])]).cholesky();
    let mut chol = if free.is_empty() { None } else { Some(factor(&free)?) };
    let scale = g.amax().max(1e-300);
    for _ in 0..4 * n {
        // The minimiser over the free components with the others held.
        let target = match &chol {
            Some(c) => {
                let mut held_part = s.clone();
                free.iter().for_each(|&i| held_part[i] = 0.0);
                let rhs = DVector::from_iterator(free.len(), free.iter().map(|&i| -(g[i] + b.row(i).dot(&held_part.transpose()))));
                c.solve(&rhs)
            }
            None => DVector::zeros(0),
        };
        // The longest step towards it inside the box, and the bound that blocks it.
        let (mut alpha, mut block) = (1.0f64, None);
        for (k, &i) in free.iter().enumerate() {
            let d = target[k] - s[i];
            let room = if d > 0.0 { hi[i] - s[i] } else { lo[i] - s[i] };
            if d != 0.0 && room / d < alpha {
                alpha = (room / d).max(0.0);
                block = Some((k, if d > 0.0 { hi[i] } else { lo[i] }));
            }
        }
        for (k, &i) in free.iter().enumerate() {
            s[i] += alpha * (target[k] - s[i]);
        }
        if let Some((k, at)) = block {
            s[free[k]] = at;
            free.remove(k);
            chol = match chol {
                Some(c) if !free.is_empty() => Some(c.remove_column(k)),
                _ => None,
            };
            continue;
        }
        // A minimiser over the free components: release the bounds whose multipliers have the
        // wrong sign, if any.
        let slope = b * &s + g;
        let wrong: Vec<usize> = (0..n)
            .filter(|&i| !held(i) && free.binary_search(&i).is_err())
            .filter(|&i| (if s[i] <= lo[i] { -slope[i] } else { slope[i] }) > 1e-12 * scale)
            .collect();
        match wrong[..] {
            [] => return Some(s),
            [i] => {
                let k = free.partition_point(|&j| j < i);
                free.insert(k, i);
                chol = match chol {
                    Some(c) => {
                        let col = DVector::from_iterator(free.len(), free.iter().map(|&j| b[(j, i)]));
                        let c = c.insert_column(k, col);
                        // A failed update leaves a non-finite or non-positive pivot: refactor.
                        if c.l_dirty().diagonal().iter().all(|&d| d.is_finite() && d > 0.0) {
                            Some(c)
                        } else {
                            Some(factor(&free)?)
                        }
                    }
                    None => Some(factor(&free)?),
                };
            }
            _ => {
                // Several at once (a clamped start often holds many that the minimiser frees):
                // one refactorisation instead of one iteration each. A released component that
                // would move out of the box blocks the next step at once and is held again.
                free.extend(wrong);
                free.sort_unstable();
                chol = Some(factor(&free)?);
            }
        }
    }
    None
}

/// The scaled steepest-descent step to the trust region's edge, clipped to the box [lo, hi]:
/// s_i = clamp(−t·d_i²·g_i), t = Δ / max_i |d_i g_i| (so max_i |s_i| / d_i = Δ before clipping).
pub fn steepest_step(g: &DVector<f64>, scale: &[f64], radius: f64, lo: &[f64], hi: &[f64]) -> DVector<f64> {
    let gmax = g.iter().zip(scale).fold(0.0f64, |m, (gi, d)| m.max((gi * d).abs()));
    let t = if gmax > 0.0 { radius / gmax } else { 0.0 };
    DVector::from_iterator(g.len(), (0..g.len()).map(|i| (-g[i] * scale[i] * scale[i] * t).clamp(lo[i], hi[i])))
}

/// The box QP by clarabel's interior-point method (the fallback of [`box_qp`]).
pub fn box_qp_clarabel(b: &DMatrix<f64>, g: &DVector<f64>, lo: &[f64], hi: &[f64]) -> Result<DVector<f64>, Error> {
    let n = g.len();
    // Upper triangle of B in CSC; components with lo = hi are held by the constraints.
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], vec![], vec![]);
    for c in 0..n {
        for r in 0..=c {
            let v = 0.5 * (b[(r, c)] + b[(c, r)]);
            if v != 0.0 {
                rowval.push(r);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    let p = CscMatrix::new(n, n, colptr, rowval, nzval);
    // A = [I; −I], b = [hi; −lo]: s ≤ hi and −s ≤ −lo.
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], vec![], vec![]);
    for c in 0..n {
        rowval.extend([c, n + c]);
        nzval.extend([1.0, -1.0]);
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(2 * n, n, colptr, rowval, nzval);
    let mut rhs = hi.to_vec();
    rhs.extend(lo.iter().map(|v| -v));
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .build()
        .map_err(|e| Error::msg(format!("clarabel settings: {e:?}")))?;
    let q: Vec<f64> = g.iter().copied().collect();
    let mut solver =
        DefaultSolver::new(&p, &q, &a, &rhs, &[NonnegativeConeT(2 * n)], settings).map_err(|e| Error::msg(format!("clarabel: {e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved | SolverStatus::MaxIterations | SolverStatus::InsufficientProgress => {
            Ok(DVector::from_iterator(n, solver.solution.x.iter().zip(lo.iter().zip(hi)).map(|(s, (l, h))| s.clamp(*l, *h))))
        }
        s => Err(Error::msg(format!("clarabel: step QP {s:?}"))),
    }
}

impl<O> Solver<O, State> for BoxTrustRegion
where
    O: CostFunction<Param = DVector<f64>, Output = f64>
        + Gradient<Param = DVector<f64>, Gradient = DVector<f64>>
        + Hessian<Param = DVector<f64>, Hessian = DMatrix<f64>>
        + Anchor,
{
    fn name(&self) -> &str {
        "BoxTrustRegion"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> Result<(State, Option<KV>), Error> {
        let x = state.take_param().ok_or_else(|| Error::msg("trust region: no initial parameters"))?;
        let x = self.clamp(&x);
        let cost = problem.problem("anchor", |p| p.anchor(&x))?;
        Ok((state.param(x).cost(cost), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> Result<(State, Option<KV>), Error> {
        let x = state.take_param().ok_or_else(|| Error::msg("trust region: no parameters"))?;
        let n = x.len();
        let f = state.get_cost();
        let g = problem.gradient(&x)?;
        let gn = problem.hessian(&x)?;
        let mut c = self.curvature.take().unwrap_or_else(|| {
            let c0 = g.iter().zip(&self.scale).fold(0.0f64, |m, (gi, d)| m.max((gi * d).abs())).max(1e-9);
            DMatrix::from_diagonal(&DVector::from_iterator(n, self.scale.iter().map(|d| c0 / (d * d))))
        });
        let bm = &gn + &c;
        let lo: Vec<f64> = (0..n).map(|i| (self.lower[i] - x[i]).max(-self.radius * self.scale[i]).min(0.0)).collect();
        let hi: Vec<f64> = (0..n).map(|i| (self.upper[i] - x[i]).min(self.radius * self.scale[i]).max(0.0)).collect();
        // A step QP that fails numerically (clarabel's fallback) does not end the fit: the scaled
        // steepest-descent step stands in, judged by the ratio test like any other.
        let s = box_qp(&bm, &g, &lo, &hi).unwrap_or_else(|_| steepest_step(&g, &self.scale, self.radius, &lo, &hi));
        let pred = -(g.dot(&s) + 0.5 * s.dot(&(&bm * &s)));
        let trial = self.clamp(&(&x + &s));
        let f_trial = problem.cost(&trial)?;
        let rho = if pred > 0.0 { (f - f_trial) / pred } else { -1.0 };
        let at_edge = (0..n).any(|i| (s[i].abs() - self.radius * self.scale[i]).abs() < 1e-9 * self.scale[i]);
        if rho < 0.25 {
            self.radius *= 0.25;
        } else if rho > 0.75 && at_edge {
            self.radius = (2.0 * self.radius).min(self.max_radius);
        }
        let accepted = rho > 1e-4 && f_trial < f;
        // Curvature update from the step taken (damped BFGS on y = Δg − G s).
        let g_trial = problem.gradient(&trial)?;
        let step = &trial - &x;
        let y = &g_trial - &g - &gn * &step;
        {
            // Oren–Luenberger scaling: C₀ ← (sᵀy / sᵀC₀s) C₀, C₀'s curvature along the first
            // step made the measured one, before the first update; later C ← τC with
            // τ = min(1, sᵀy / sᵀCs) (self-scaling).
            let cs = &c * &step;
            let (scs, sy) = (step.dot(&cs), step.dot(&y));
            if scs > 1e-300 && sy > 0.0 {
                let ratio = sy / scs;
                c *= match (self.first_update, self.self_scaling) {
                    (true, _) => ratio,
                    (false, true) => ratio.min(1.0),
                    (false, false) => 1.0,
                };
            }
            self.first_update = false;
        }
        let cs = &c * &step;
        let scs = step.dot(&cs);
        if scs > 1e-300 {
            let sy = step.dot(&y);
            let theta = if sy >= 0.2 * scs { 1.0 } else { 0.8 * scs / (scs - sy) };
            let r = &y * theta + &cs * (1.0 - theta);
            let sr = step.dot(&r);
            if sr > 1e-300 {
                c = &c - (&cs * cs.transpose()) / scs + (&r * r.transpose()) / sr;
            }
        }
        self.curvature = Some(c);
        // Converged when the model expects less than the tolerance from a full step, or the
        // region has shrunk away.
        self.converged = (pred >= 0.0 && pred <= self.tol_cost) || self.radius < self.min_radius;
        let mut kv = KV::new();
        kv.insert("radius", argmin::core::KvValue::Float(self.radius));
        kv.insert("rho", argmin::core::KvValue::Float(rho));
        if accepted {
            // New correspondences at the accepted point: its cost under them is the next
            // iteration's reference.
            let f_new = problem.problem("anchor", |p| p.anchor(&trial))?;
            Ok((state.param(trial).cost(f_new).gradient(g_trial).hessian(gn), Some(kv)))
        } else {
            Ok((state.param(x).cost(f).gradient(g), Some(kv)))
        }
    }

    fn terminate(&mut self, _state: &State) -> TerminationStatus {
        if self.converged {
            TerminationStatus::Terminated(TerminationReason::SolverConverged)
        } else {
            TerminationStatus::NotTerminated
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The active-set solve on random positive-definite models of 61 variables with
    /// trust-region-like boxes (some components held, lo = hi = 0): it succeeds on every one,
    /// meets the KKT conditions (checked here), and agrees with clarabel's interior point (whose
    /// model value it matches or beats; clarabel stops within its tolerances, up to 1e-4 of the
    /// box's size on these ill-conditioned models). Releasing a bound of the right sign, or
    /// dropping the held components' B_FW s_W term, makes it fail.
    #[test]
    fn the_active_set_solve_finds_clarabels_minimiser() {
        let mut rng = hand_model::testing::XorShift::new(61);
        let n = 61;
        let mut active_total = 0;
        for trial in 0..40 {
            let a = DMatrix::from_fn(n, n, |_, _| rng.symmetric());
            let b = &a * a.transpose() * (0.1 + rng.uniform()) + DMatrix::identity(n, n) * 1e-2;
            let g = DVector::from_fn(n, |_, _| rng.symmetric() * 10.0 * (1.0 + trial as f64));
            let r = 0.05 + rng.uniform();
            let lo: Vec<f64> = (0..n).map(|i| if i % 17 == 3 { 0.0 } else { -r * (0.2 + rng.uniform()) }).collect();
            let hi: Vec<f64> = (0..n).map(|i| if i % 17 == 3 { 0.0 } else { r * (0.2 + rng.uniform()) }).collect();
            let fast = box_qp_active_set(&b, &g, &lo, &hi).unwrap_or_else(|| panic!("trial {trial}: no active-set solution"));
            let slow = box_qp_clarabel(&b, &g, &lo, &hi).unwrap();
            // The KKT conditions, checked here independently: inside the box, zero slope on
            // the free components, slope pointing out of the box at the bounds.
            let slope = &b * &fast + &g;
            let tol = 1e-9 * g.amax();
            for i in 0..n {
                assert!(fast[i] >= lo[i] && fast[i] <= hi[i], "trial {trial}: component {i} outside the box");
                let ok = if lo[i] == hi[i] {
                    true
                } else if fast[i] == lo[i] {
                    slope[i] >= -tol
                } else if fast[i] == hi[i] {
                    slope[i] <= tol
                } else {
                    slope[i].abs() <= tol
                };
                assert!(ok, "trial {trial}, {i}: slope {:e} at {} in [{}, {}]", slope[i], fast[i], lo[i], hi[i]);
            }
            // Clarabel's interior point stops within its tolerances of the same minimiser.
            let m = |s: &DVector<f64>| g.dot(s) + 0.5 * s.dot(&(&b * s));
            assert!(m(&fast) <= m(&slow) + 1e-12 * m(&slow).abs(), "trial {trial}: {} vs {}", m(&fast), m(&slow));
            assert!((&fast - &slow).amax() < 1e-3 * r, "trial {trial}: {:e}", (&fast - &slow).amax());
            active_total += (0..n).filter(|&i| fast[i] == lo[i] || fast[i] == hi[i]).count();
        }
        assert!(active_total > 40 * 5, "the boxes must bind: {active_total} bound components");
    }

    /// f(x) = Σ_i a_i (ε d_i²/2 + d_i⁴/4), d = x − t, ε = 0.1, over 20 variables with a_i from
    /// 0.02 to 1: a cost whose curvature a_i (ε + 3d_i²) falls on the way from a far start to
    /// the minimiser, and a problem with no least-squares part (G = 0), so the model's
    /// curvature is all C.
    struct Flattening {
        a: Vec<f64>,
        t: Vec<f64>,
    }

    impl CostFunction for Flattening {
        type Param = DVector<f64>;
        type Output = f64;
        fn cost(&self, x: &DVector<f64>) -> Result<f64, Error> {
            Ok(x.iter().zip(&self.a).zip(&self.t).map(|((x, a), t)| a * (0.05 * (x - t).powi(2) + 0.25 * (x - t).powi(4))).sum())
        }
    }

    impl Gradient for Flattening {
        type Param = DVector<f64>;
        type Gradient = DVector<f64>;
        fn gradient(&self, x: &DVector<f64>) -> Result<DVector<f64>, Error> {
            Ok(DVector::from_iterator(x.len(), x.iter().zip(&self.a).zip(&self.t).map(|((x, a), t)| a * (0.1 * (x - t) + (x - t).powi(3)))))
        }
    }

    impl Hessian for Flattening {
        type Param = DVector<f64>;
        type Hessian = DMatrix<f64>;
        fn hessian(&self, x: &DVector<f64>) -> Result<DMatrix<f64>, Error> {
            Ok(DMatrix::zeros(x.len(), x.len()))
        }
    }

    impl Anchor for Flattening {
        fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error> {
            self.cost(x)
        }
    }

    /// Runs the trust region on [`Flattening`] from x = 0 with and without self-scaling:
    /// (iterations, distance of the result from t).
    fn flattening_fit(self_scaling: bool) -> (u64, f64) {
        let n = 20;
        let a: Vec<f64> = (0..n).map(|i| 0.02 + 0.98 * i as f64 / (n - 1) as f64).collect();
        let t: Vec<f64> = (0..n).map(|i| 3.0 + (i % 3) as f64).collect();
        let mut s = BoxTrustRegion::new(&vec![-10.0; n], &vec![10.0; n], &vec![1.0; n]);
        s.self_scaling = self_scaling;
        s.tol_cost = 1e-10;
        let problem = Flattening { a, t: t.clone() };
        let res = argmin::core::Executor::new(problem, s).configure(|st| st.param(DVector::zeros(n)).max_iters(500)).run().unwrap();
        let x = res.state.param.unwrap();
        (res.state.iter, x.iter().zip(&t).map(|(x, t)| (x - t).abs()).fold(0.0, f64::max))
    }

    /// Without a least-squares part the curvature estimate C is the whole model. Near the
    /// minimiser [`Flattening`] is flatter than the curvature the first steps measure, so an
    /// unscaled C holds later steps short; scaled by min(1, sᵀy/sᵀCs) at every update, the
    /// solver reaches the same minimiser in fewer iterations (measured: 32 against 126, and nearer
    /// to it: 2e-5 against 1.5e-3; both runs are checked to end within 1e-2 of it).
    #[test]
    fn self_scaling_takes_fewer_iterations_to_the_same_minimiser() {
        let (with, d_with) = flattening_fit(true);
        let (without, d_without) = flattening_fit(false);
        eprintln!("self-scaling: {with} iterations (max |x - t| {d_with:.1e}); without: {without} ({d_without:.1e})");
        assert!(d_with < 1e-2 && d_without < 1e-2, "both must converge: {d_with:e}, {d_without:e}");
        assert!(with < without, "self-scaling {with} iterations, without {without}");
    }

    /// The fallback step descends, stays in the box and reaches the region's edge in the scaled
    /// norm where no bound clips it.
    #[test]
    fn the_steepest_step_descends_inside_the_box_and_the_region() {
        let g = DVector::from_vec(vec![2.0, -1.0, 0.5, 0.0]);
        let scale = [0.01, 0.1, 0.1, 0.3];
        let (lo, hi) = (vec![-1.0, -1.0, -0.01, -1.0], vec![1.0, 1.0, 1.0, 1.0]);
        let s = steepest_step(&g, &scale, 0.5, &lo, &hi);
        assert!(g.dot(&s) < 0.0);
        assert!((0..4).all(|i| s[i] >= lo[i] && s[i] <= hi[i] && s[i].abs() / scale[i] <= 0.5 + 1e-12), "{s:?}");
        assert!((s[1].abs() / scale[1] - 0.5).abs() < 1e-12, "the largest scaled component reaches the edge: {s:?}");
        assert_eq!((s[2], s[3]), (-0.01, 0.0));
        assert_eq!(steepest_step(&DVector::zeros(4), &scale, 0.5, &lo, &hi), DVector::zeros(4));
    }

    /// The box QP against the closed form for a diagonal B: s_i = clamp(−g_i/B_ii, lo_i, hi_i).
    #[test]
    fn box_qp_matches_the_closed_form_for_a_diagonal_model() {
        let b = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 1.0, 4.0, 0.5]));
        let g = DVector::from_vec(vec![-4.0, 1.0, 0.4, 0.0]);
        let (lo, hi) = ([-1.0, -0.5, -1.0, -1.0], [1.0, 0.5, 0.0, 1.0]);
        let s = box_qp(&b, &g, &lo, &hi).unwrap();
        let expect = [1.0, -0.5, -0.1, 0.0];
        for i in 0..4 {
            assert!((s[i] - expect[i]).abs() < 1e-6, "{i}: {} vs {}", s[i], expect[i]);
            assert!(s[i] >= lo[i] && s[i] <= hi[i]);
        }
    }
}
