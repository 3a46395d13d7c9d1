//! The two windows around a frame k fitted as one problem under constant velocity: with φ_k held,
//! φ_{k+1} = φ_k + v and φ_{k−1} = φ_k − v (the shape β shared), v minimising
//!
//!   L(v) = L_after(φ_k + v) + L_before(φ_k − v),
//!
//! each term the window objective with φ₀ = φ_k, the before-window's events reversed in time (so
//! that it, too, warps from φ_k). The parameter is x = φ_{k+1}; the before-fit sees M(x) with
//! M(x)_i = 2φ_k,i − x_i off the shape and x_i on it, so ∇L = ∇L_a(x) + D∇L_b(M(x)) and the
//! Gauss–Newton matrix is H_a + D H_b D, D = diag(∂M/∂x) = diag(−1 … −1, +1 … +1).
//!
//! One velocity estimated from both windows' events, rather than two fits averaged afterwards:
//! each window's contrast constrains the directions it sees, and the trust region weighs them by
//! their curvature.

use argmin::core::{CostFunction, Error, Executor, Gradient, Hessian, State};
use hand_model::params::BETAS;
use hand_model::{HandModel, HandParams, NUM_PARAMS};
use nalgebra::{DMatrix, DVector};

use super::problem::{Anchor, Bounds, FitProblem};
use super::{parameter_scales, trust_region, FitConfig};
use crate::camera::Camera;
use crate::events::{reversed, Window};
use crate::window::FitWindow;

/// D's diagonal: −1 off the shape, +1 on it.
fn sign(i: usize) -> f64 {
    if i < BETAS {
        -1.0
    } else {
        1.0
    }
}

/// M(x): the before-frame the after-frame x implies through φ_k.
fn mirror(centre: &[f64; NUM_PARAMS], x: &[f64]) -> Vec<f64> {
    (0..NUM_PARAMS).map(|i| if i < BETAS { 2.0 * centre[i] - x[i] } else { x[i] }).collect()
}

/// The two windows' problems tied by one velocity.
#[derive(Debug, Clone, Copy)]
pub struct ConstantVelocity<'p, 'a> {
    /// The window [t_k, t_{k+1}), fitting φ_{k+1} = x.
    pub after: &'p FitProblem<'a>,
    /// The reversed window [t_{k−1}, t_k), fitting φ_{k−1} = M(x).
    pub before: &'p FitProblem<'a>,
    /// φ_k.
    pub centre: [f64; NUM_PARAMS],
}

impl ConstantVelocity<'_, '_> {
    /// The box on x: the after-problem's, intersected with M⁻¹ of the before-problem's.
    pub fn bounds(&self) -> Bounds {
        let (a, b) = (&self.after.bounds, &self.before.bounds);
        let mut out = a.clone();
        for i in 0..NUM_PARAMS {
            let (lo, hi) =
                if i < BETAS { (2.0 * self.centre[i] - b.upper[i], 2.0 * self.centre[i] - b.lower[i]) } else { (b.lower[i], b.upper[i]) };
            out.lower[i] = out.lower[i].max(lo);
            out.upper[i] = out.upper[i].min(hi);
            if out.lower[i] > out.upper[i] {
                // Disjoint where φ_k lies outside a joint's limits (the simulator's truth may):
                // keep the after-box; the before-frame then lies outside its own box there.
                out.lower[i] = a.lower[i];
                out.upper[i] = a.upper[i];
            }
        }
        out
    }
}

impl CostFunction for ConstantVelocity<'_, '_> {
    type Param = DVector<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, Error> {
        Ok(self.after.evaluate(x.as_slice())?.terms.total + self.before.evaluate(&mirror(&self.centre, x.as_slice()))?.terms.total)
    }
}

impl Gradient for ConstantVelocity<'_, '_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;

    fn gradient(&self, x: &Self::Param) -> Result<Self::Gradient, Error> {
        let ga = self.after.evaluate(x.as_slice())?.grad;
        let gb = self.before.evaluate(&mirror(&self.centre, x.as_slice()))?.grad;
        Ok(DVector::from_iterator(NUM_PARAMS, (0..NUM_PARAMS).map(|i| ga[i] + sign(i) * gb[i])))
    }
}

impl Hessian for ConstantVelocity<'_, '_> {
    type Param = DVector<f64>;
    type Hessian = DMatrix<f64>;

    fn hessian(&self, x: &Self::Param) -> Result<Self::Hessian, Error> {
        let ha = self.after.gauss_newton(x.as_slice())?;
        let hb = self.before.gauss_newton(&mirror(&self.centre, x.as_slice()))?;
        Ok(DMatrix::from_fn(NUM_PARAMS, NUM_PARAMS, |i, j| ha[(i, j)] + sign(i) * sign(j) * hb[(i, j)]))
    }
}

impl Anchor for ConstantVelocity<'_, '_> {
    fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error> {
        Ok(self.after.anchor(x.as_slice())?.terms.total + self.before.anchor(&mirror(&self.centre, x.as_slice()))?.terms.total)
    }
}

/// The frames on either side of k: [φ_{k−1}, φ_{k+1}].
#[derive(Debug, Clone, Copy)]
pub struct Neighbours {
    /// [φ_{k−1}, φ_{k+1}]: φ_{k+1} inside [`ConstantVelocity::bounds`].
    pub params: [HandParams; 2],
    /// Trust-region iterations.
    pub iterations: u64,
    /// Wall time (s).
    pub seconds: f64,
}

/// φ_{k−1} and φ_{k+1} from the windows `before` = [t[0], t[1]) and `after` = [t[1], t[2]) with
/// φ_k held, by the trust region on [`ConstantVelocity`] started at v = 0 (φ_k clamped into the
/// box), with `cfg`'s objective,
/// box and stopping rules (its solver setting is not read: the trust region is the one solver
/// that uses the Gauss–Newton matrix this problem assembles).
pub fn fit_constant_velocity(
    model: &HandModel,
    cam: &Camera,
    before: &Window<'_>,
    after: &Window<'_>,
    t: [i64; 3],
    phi_k: &HandParams,
    cfg: &FitConfig,
) -> Result<Neighbours, Error> {
    crate::interp::check_samples(&cfg.objective.samples).map_err(|e| Error::msg(e.to_string()))?;
    let clock = std::time::Instant::now();
    let bounds = || Bounds::anatomical(model, phi_k, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape);
    let rev = reversed(before, t[0], t[1]);
    let o = &cfg.objective;
    let (wa, wb) =
        (FitWindow::new(model, cam, *after, (t[1], t[2]), phi_k, o), FitWindow::new(model, cam, rev.as_window(), (t[0], t[1]), phi_k, o));
    let (pa, pb) = (FitProblem::new(&wa, o, bounds()), FitProblem::new(&wb, o, bounds()));
    let problem = ConstantVelocity { after: &pa, before: &pb, centre: phi_k.to_vec().try_into().map_err(|_| Error::msg("φ_k"))? };
    let b = problem.bounds();
    let x0 = DVector::from_vec(b.clamp(&phi_k.to_vec()));
    let mut s = trust_region::BoxTrustRegion::new(&b.lower, &b.upper, &parameter_scales());
    s.tol_cost = cfg.tol_cost;
    s.min_radius = cfg.tr_min_radius;
    s.self_scaling = cfg.tr_self_scaling;
    let res = Executor::new(problem, s).configure(|st| st.param(x0.clone()).max_iters(cfg.max_iters)).run()?;
    let iterations = res.state.get_iter();
    let x = b.clamp(res.state.param.clone().unwrap_or(x0).as_slice());
    let after = HandParams::try_from_slice(&x).map_err(|e| Error::msg(e.to_string()))?;
    let before = HandParams::try_from_slice(&mirror(&problem.centre, &x)).map_err(|e| Error::msg(e.to_string()))?;
    Ok(Neighbours { params: [before, after], iterations, seconds: clock.elapsed().as_secs_f64() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objective::smooth::SmoothForm;
    use crate::objective::total::ObjectiveConfig;
    use crate::sim::{simulate, Gesture, Motion, SimConfig, Simulation};
    use hand_model::testing::central;
    use hand_model::testing::worst_relative_error;

    /// A simulated grab at half speed around its middle frame: the model, the camera, the
    /// simulation, the times [t_{k−1}, t_k, t_{k+1}] and φ_k.
    fn triple() -> (HandModel, Camera, Simulation, [i64; 3], HandParams) {
        let model = hand_model::builtin::load().unwrap();
        let sc = SimConfig::default();
        let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.5, 4);
        let sim = simulate(&model, &motion, &sc, 0.3, 4);
        let t = [66_667i64, 133_334, 200_000];
        let phi_k = motion.params_at(t[1] as f64 * 1e-6);
        (model, sc.camera, sim, t, phi_k)
    }

    /// The smooth terms only: the edge term at weight `lambda_edge` (held correspondences) and
    /// the quadratic prior λ 10.
    fn smooth_terms(lambda_edge: f64) -> ObjectiveConfig {
        let mut cfg = ObjectiveConfig::fit();
        (cfg.lambda_cm, cfg.lambda_edge, cfg.lambda_smooth, cfg.smooth) = (0.0, lambda_edge, 10.0, SmoothForm::Quadratic);
        cfg
    }

    /// The assembled cost and gradient against central differences along 8 pseudo-random
    /// directions (`hand_model::testing::worst_relative_error`), at a point off φ_k, with the
    /// smooth terms of both windows: agreement to 1e-7 of |∇L|·|d|. The same check with the
    /// before-window's gradient added unmirrored (D = I) fails.
    #[test]
    fn the_joint_gradient_matches_central_differences() {
        let (model, cam, sim, t, phi_k) = triple();
        let cfg = smooth_terms(0.2);
        let rev = reversed(&sim.events.window(t[0], t[1]), t[0], t[1]);
        let wa = FitWindow::new(&model, &cam, sim.events.window(t[1], t[2]), (t[1], t[2]), &phi_k, &cfg);
        let wb = FitWindow::new(&model, &cam, rev.as_window(), (t[0], t[1]), &phi_k, &cfg);
        let (pa, pb) = (FitProblem::new(&wa, &cfg, Bounds::none()), FitProblem::new(&wb, &cfg, Bounds::none()));
        let problem = ConstantVelocity { after: &pa, before: &pb, centre: phi_k.to_vec().try_into().unwrap() };
        let mut x = phi_k.to_vec();
        for (i, v) in x.iter_mut().enumerate() {
            *v += if i < 3 { 0.003 } else { 0.04 } * ((i * 7 % 5) as f64 - 2.0) / 2.0;
        }
        assert!(problem.anchor(&DVector::from_row_slice(&x)).unwrap() > 0.0);
        assert!(pa.evaluate(&x).unwrap().terms.edge_pairs > 10 && pb.evaluate(&mirror(&problem.centre, &x)).unwrap().terms.edge_pairs > 10);
        let cost = |y: &[f64]| problem.cost(&DVector::from_row_slice(y)).unwrap();
        let right = worst_relative_error(&x, &|y| (cost(y), problem.gradient(&DVector::from_row_slice(y)).unwrap().as_slice().to_vec()));
        let unmirrored = |y: &[f64]| {
            let (ga, gb) = (pa.evaluate(y).unwrap().grad, pb.evaluate(&mirror(&problem.centre, y)).unwrap().grad);
            (cost(y), (0..NUM_PARAMS).map(|i| ga[i] + gb[i]).collect())
        };
        let wrong = worst_relative_error(&x, &unmirrored);
        assert!(right < 1e-7, "relative error {right:e}");
        assert!(wrong > 1e-3, "the unmirrored gradient passes too ({wrong:e})");
    }

    /// The Gauss–Newton matrix is H_a + D H_b D: its action on a direction matches the
    /// gradient's change along it (the smoothness term alone, where Gauss–Newton is exact).
    #[test]
    fn the_joint_gauss_newton_matrix_is_the_mirrored_sum() {
        let (model, cam, sim, t, phi_k) = triple();
        let cfg = smooth_terms(0.0);
        let rev = reversed(&sim.events.window(t[0], t[1]), t[0], t[1]);
        let wa = FitWindow::new(&model, &cam, sim.events.window(t[1], t[2]), (t[1], t[2]), &phi_k, &cfg);
        let wb = FitWindow::new(&model, &cam, rev.as_window(), (t[0], t[1]), &phi_k, &cfg);
        let (pa, pb) = (FitProblem::new(&wa, &cfg, Bounds::none()), FitProblem::new(&wb, &cfg, Bounds::none()));
        let problem = ConstantVelocity { after: &pa, before: &pb, centre: phi_k.to_vec().try_into().unwrap() };
        let x = DVector::from_vec(phi_k.to_vec()).add_scalar(0.01);
        let h = problem.hessian(&x).unwrap();
        let d = DVector::from_iterator(NUM_PARAMS, (0..NUM_PARAMS).map(|i| ((i * 13 % 7) as f64 - 3.0) / 3.0));
        const E: f64 = 1e-6;
        let dg = central(|s| problem.gradient(&(&x + s * &d)).unwrap(), E);
        let err = (&h * &d - &dg).norm() / dg.norm();
        assert!(err < 1e-5, "relative error {err:e}");
    }
}
