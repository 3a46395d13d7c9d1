//! Adam (Kingma & Ba) as an argmin `Solver`, with projection onto box bounds — the paper's
//! fitting protocol: lr 0.005, at most 100 iterations, stop when |ΔL| ≤ 8e−5.
//!
//! m ← β₁m + (1 − β₁)g, v ← β₂v + (1 − β₂)g², x ← P(x − lr·m̂/(√v̂ + ε)) with m̂ = m/(1 − β₁ᵗ),
//! v̂ = v/(1 − β₂ᵗ), P the projection onto the box.

use argmin::core::{CostFunction, Error, Gradient, IterState, Problem, Solver, TerminationReason, TerminationStatus, KV};
use nalgebra::DVector;

/// The state argmin keeps for this solver.
pub type State = IterState<DVector<f64>, DVector<f64>, (), (), (), f64>;

/// Adam with box projection.
#[derive(Debug, Clone)]
pub struct Adam {
    /// Step size.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Stop when |L_k − L_{k−1}| ≤ this.
    pub tol_cost: f64,
    lower: Vec<f64>,
    upper: Vec<f64>,
    m: Vec<f64>,
    v: Vec<f64>,
    t: i32,
    last_change: f64,
}

impl Adam {
    /// The paper's settings (lr 0.005, β 0.9/0.999, ε 1e−8, |ΔL| ≤ 8e−5) inside `lower..upper`.
    pub fn new(lower: &[f64], upper: &[f64]) -> Self {
        Self {
            lr: 0.005,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            tol_cost: 8e-5,
            lower: lower.to_vec(),
            upper: upper.to_vec(),
            m: vec![0.0; lower.len()],
            v: vec![0.0; lower.len()],
            t: 0,
            last_change: f64::INFINITY,
        }
    }
}

impl<O> Solver<O, State> for Adam
where
    O: CostFunction<Param = DVector<f64>, Output = f64> + Gradient<Param = DVector<f64>, Gradient = DVector<f64>>,
{
    fn name(&self) -> &str {
        "Adam"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> Result<(State, Option<KV>), Error> {
        let x = state.take_param().ok_or_else(|| Error::msg("Adam: no initial parameters"))?;
        let x = DVector::from_iterator(x.len(), x.iter().zip(self.lower.iter().zip(&self.upper)).map(|(v, (l, u))| v.clamp(*l, *u)));
        let cost = problem.cost(&x)?;
        Ok((state.param(x).cost(cost), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> Result<(State, Option<KV>), Error> {
        let x = state.take_param().ok_or_else(|| Error::msg("Adam: no parameters"))?;
        let cost = state.get_cost();
        let g = problem.gradient(&x)?;
        self.t += 1;
        let (b1t, b2t) = (1.0 - self.beta1.powi(self.t), 1.0 - self.beta2.powi(self.t));
        let mut next = x.clone();
        for i in 0..x.len() {
            self.m[i] = self.beta1 * self.m[i] + (1.0 - self.beta1) * g[i];
            self.v[i] = self.beta2 * self.v[i] + (1.0 - self.beta2) * g[i] * g[i];
            let step = self.lr * (self.m[i] / b1t) / ((self.v[i] / b2t).sqrt() + self.eps);
            next[i] = (x[i] - step).clamp(self.lower[i], self.upper[i]);
        }
        let new_cost = problem.cost(&next)?;
        self.last_change = (new_cost - cost).abs();
        Ok((state.param(next).cost(new_cost).gradient(g), None))
    }

    fn terminate(&mut self, _state: &State) -> TerminationStatus {
        if self.last_change <= self.tol_cost {
            TerminationStatus::Terminated(TerminationReason::SolverConverged)
        } else {
            TerminationStatus::NotTerminated
        }
    }
}
