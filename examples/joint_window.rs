//! What L_CM says about an error shared by both ends of a window (the drift of a track, where
//! φ₀ is the previous estimate): `cargo run --release --example joint_window [sigma] [windows]`
//! on the windows of `fit_study` (a wave at 0.4 m and a grab at 0.45 m, half speed).
//!
//! 1. Visibility: per window and 5 perturbations δ (the paper's noise at σ), L_CM at
//!    (φ₀ + δ, φ₁ + δ), (φ₀, φ₁ + δ) and (φ₀ + δ, φ₁) against the ground truth (φ₀, φ₁), λ_smooth 0.
//! 2. A joint fit of both ends by the box trust region (122 parameters): φ₀ starts at a wrong
//!    estimate φ̂₀ (σ = `P0_SIGMA`, default 0.08) and is pulled back to it by λ_a·S(φ̂₀, φ₀)
//!    (`ANCHOR`, default 1; S the motion prior's quadratic form); φ₁ starts at
//!    φ̂₀ + (φ₁ − φ₀) with `COMMON=1` (the error shared, as in a track), else at φ₁ perturbed.
//!    Against the φ₁-only fit from φ̂₀ (`fit_window`). `EVENT_CAP`, `MIN_RADIUS` as in fit_study.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use std::cell::RefCell;

use argmin::core::{CostFunction, Error, Executor, Gradient, Hessian};
use evhandfit::camera::Camera;
use evhandfit::events::{filters, EventStream};
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::objective::smooth::smooth_with_gradient;
use evhandfit::objective::total::{objective_with_gradient, objective_with_gradient_in, ObjectiveConfig, ObjectiveScratch};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::problem::{Anchor, Bounds};
use evhandfit::solve::trust_region::BoxTrustRegion;
use evhandfit::solve::{fit_window, parameter_scales, perturb, FitConfig};
use hand_model::{HandModel, HandParams, KeypointOrder, NUM_PARAMS};
use nalgebra::{DMatrix, DVector};

const N: usize = NUM_PARAMS;

/// One evaluation: (x, f, ∇f).
type Evaluated = (Vec<f64>, f64, Vec<f64>);

/// The joint problem: x = (φ₀, φ₁), f = L(φ₀, φ₁) + λ_a·S(φ̂₀, φ₀).
struct Joint<'a> {
    model: &'a HandModel,
    cam: Camera,
    events: EventStream,
    t0: i64,
    t1: i64,
    hat0: HandParams,
    cfg: ObjectiveConfig,
    lambda_anchor: f64,
    scratch: RefCell<ObjectiveScratch>,
    /// The last evaluations: (x, f, ∇f).
    cache: RefCell<Vec<Evaluated>>,
}

impl Joint<'_> {
    fn eval(&self, x: &[f64]) -> (f64, Vec<f64>) {
        if let Some(e) = self.cache.borrow().iter().find(|e| e.0 == x) {
            return (e.1, e.2.clone());
        }
        let p0 = HandParams::try_from_slice(&x[..N]).unwrap();
        let p1 = HandParams::try_from_slice(&x[N..]).unwrap();
        let (t, g0, g1) = objective_with_gradient_in(
            &mut self.scratch.borrow_mut(),
            self.model,
            &self.cam,
            &self.events.as_window(),
            self.t0,
            self.t1,
            &p0,
            &p1,
            &self.cfg,
        );
        let (a, _, ga) = smooth_with_gradient(&self.hat0, &p0, self.cfg.smooth, &self.cfg.smooth_scale);
        let f = t.total + self.lambda_anchor * a;
        let mut g: Vec<f64> = g0.iter().zip(&ga).map(|(x, y)| x + self.lambda_anchor * y).collect();
        g.extend_from_slice(&g1);
        let mut c = self.cache.borrow_mut();
        if c.len() > 6 {
            c.remove(0);
        }
        c.push((x.to_vec(), f, g.clone()));
        (f, g)
    }
}

impl CostFunction for &Joint<'_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, x: &DVector<f64>) -> Result<f64, Error> {
        Ok(self.eval(x.as_slice()).0)
    }
}
impl Gradient for &Joint<'_> {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, x: &DVector<f64>) -> Result<DVector<f64>, Error> {
        Ok(DVector::from_vec(self.eval(x.as_slice()).1))
    }
}
impl Hessian for &Joint<'_> {
    type Param = DVector<f64>;
    type Hessian = DMatrix<f64>;
    fn hessian(&self, _x: &DVector<f64>) -> Result<DMatrix<f64>, Error> {
        // Gauss–Newton of the quadratic prior λ Σ w (φ₁ − φ₀)² and the anchor λ_a Σ w (φ₀ − φ̂₀)²
        // (the CM term's curvature is the trust region's own estimate); w_i = S(0, e_i).
        let mut unit = HandParams::zeros().to_vec();
        let mut w = [0.0; N];
        for i in 0..N {
            unit[i] = 1.0;
            w[i] = smooth_with_gradient(
                &HandParams::zeros(),
                &HandParams::try_from_slice(&unit).unwrap(),
                self.cfg.smooth,
                &self.cfg.smooth_scale,
            )
            .0;
            unit[i] = 0.0;
        }
        let mut h = DMatrix::zeros(2 * N, 2 * N);
        for i in 0..N {
            let s = 2.0 * self.cfg.lambda_smooth * w[i];
            h[(i, i)] += s + 2.0 * self.lambda_anchor * w[i];
            h[(N + i, N + i)] += s;
            h[(i, N + i)] -= s;
            h[(N + i, i)] -= s;
        }
        Ok(h)
    }
}

impl Anchor for &Joint<'_> {
    fn anchor(&self, x: &DVector<f64>) -> Result<f64, Error> {
        Ok(self.eval(x.as_slice()).0)
    }
}

/// Part 1 (module doc).
fn visibility(model: &HandModel, sc: &SimConfig, scenes: &[(Motion, evhandfit::sim::Simulation)], sigma: f64, n: usize) {
    let mut cfg = ObjectiveConfig::fit();
    cfg.lambda_smooth = 0.0;
    let add = |p: &HandParams, d: &[f64]| {
        let v: Vec<f64> = p.to_vec().iter().zip(d).map(|(a, b)| a + b).collect();
        HandParams::try_from_slice(&v).unwrap()
    };
    let (mut wins_c, mut wins_e, mut wins_0, mut tot) = (0, 0, 0, 0);
    let (mut dc, mut de, mut d0) = (0.0, 0.0, 0.0);
    for k in 0..n {
        let (motion, sim) = &scenes[k % 2];
        let k = k / 2;
        let (t0, t1) = (100_000 + k as i64 * 66_667, 166_667 + k as i64 * 66_667);
        let (p0, p1) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
        let w = sim.events.window(t0, t1);
        let l = |a: &HandParams, b: &HandParams| objective_with_gradient(model, &sc.camera, &w, t0, t1, a, b, &cfg).0.cm;
        let l_gt = l(&p0, &p1);
        for s in 0..5u64 {
            let q = perturb(&p1, sigma, 9000 + 10 * k as u64 + s);
            let d: Vec<f64> = q.to_vec().iter().zip(p1.to_vec()).map(|(a, b)| a - b).collect();
            let lc = l(&add(&p0, &d), &add(&p1, &d));
            let le = l(&p0, &add(&p1, &d));
            let l0 = l(&add(&p0, &d), &p1);
            wins_c += (lc > l_gt) as usize;
            wins_e += (le > l_gt) as usize;
            wins_0 += (l0 > l_gt) as usize;
            dc += (lc - l_gt) / l_gt.abs();
            de += (le - l_gt) / l_gt.abs();
            d0 += (l0 - l_gt) / l_gt.abs();
            tot += 1;
        }
    }
    let t = tot as f64;
    println!("σ {sigma}: L_CM above ground truth: common {wins_c}/{tot} (mean +{:.1} %), φ₁ only {wins_e}/{tot} (+{:.1} %), φ₀ only {wins_0}/{tot} (+{:.1} %)", 100.0 * dc / t, 100.0 * de / t, 100.0 * d0 / t);
}

fn main() {
    let sigma: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0.16);
    let n: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let p0_sigma = env("P0_SIGMA").unwrap_or(0.08);
    let lambda_anchor = env("ANCHOR").unwrap_or(1.0);
    let common = std::env::var("COMMON").is_ok();
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let scenes: Vec<_> = [(Gesture::Wave, 0.4), (Gesture::Grab, 0.45)]
        .into_iter()
        .enumerate()
        .map(|(g, (gesture, dist))| {
            let motion = Motion::new(&model, gesture, 0.5, dist, 1.0, 20 + g as u64);
            let sim = simulate(&model, &motion, &sc, 1.0, 20 + g as u64);
            (motion, sim)
        })
        .collect();
    visibility(&model, &sc, &scenes, sigma, n);
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::Native);
    let err = |p: &HandParams, g: &HandParams| mpjpe_mm(&kp(p), &kp(g), 0, RootInMean::Exclude).unwrap();
    let mut cfg = FitConfig::default();
    if let Some(v) = env("EVENT_CAP") {
        cfg.objective.event_cap = v as usize;
    }
    cfg.tr_min_radius = env("MIN_RADIUS").unwrap_or(1e-3);
    let (mut s_hat, mut s_start, mut s_one, mut s_j1, mut s_j0, mut it1, mut itj, mut ms1, mut msj) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0);
    for k in 0..n {
        let (motion, sim) = &scenes[k % 2];
        let k = k / 2;
        let (t0, t1) = (100_000 + k as i64 * 66_667, 166_667 + k as i64 * 66_667);
        let (g0, g1) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
        let hat0 = perturb(&g0, p0_sigma, 7331 + k as u64);
        let start = if common {
            let v: Vec<f64> = hat0.to_vec().iter().zip(g1.to_vec().iter().zip(g0.to_vec())).map(|(h, (b, a))| h + b - a).collect();
            HandParams::try_from_slice(&v).unwrap()
        } else {
            perturb(&g1, sigma, 8840 + k as u64)
        };
        let w = sim.events.window(t0, t1);
        let one = fit_window(&model, &sc.camera, &w, t0, t1, &hat0, &start, &cfg).unwrap();
        let clock = std::time::Instant::now();
        let b0 = Bounds::anatomical(&model, &hat0, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape);
        let b1 = Bounds::anatomical(&model, &start, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape);
        let lower: Vec<f64> = b0.lower.iter().chain(&b1.lower).copied().collect();
        let upper: Vec<f64> = b0.upper.iter().chain(&b1.upper).copied().collect();
        let scales: Vec<f64> = parameter_scales().iter().chain(&parameter_scales()).copied().collect();
        let mut x0: Vec<f64> = hat0.to_vec();
        x0.extend(start.to_vec());
        let x0: Vec<f64> = x0.iter().zip(lower.iter().zip(&upper)).map(|(v, (l, u))| v.clamp(*l, *u)).collect();
        let mut ocfg = cfg.objective.clone();
        ocfg.event_cap = usize::MAX;
        let problem = Joint {
            model: &model,
            cam: sc.camera,
            events: filters::subsample_window(&w, cfg.objective.event_cap, cfg.objective.seed),
            t0,
            t1,
            hat0,
            cfg: ocfg,
            lambda_anchor,
            scratch: RefCell::new(ObjectiveScratch::default()),
            cache: RefCell::new(vec![]),
        };
        let mut s = BoxTrustRegion::new(&lower, &upper, &scales);
        s.tol_cost = cfg.tol_cost;
        s.min_radius = cfg.tr_min_radius;
        let res = Executor::new(&problem, s).configure(|st| st.param(DVector::from_vec(x0)).max_iters(cfg.max_iters)).run().unwrap();
        let x = res.state.param.clone().unwrap();
        let (j0, j1) = (HandParams::try_from_slice(&x.as_slice()[..N]).unwrap(), HandParams::try_from_slice(&x.as_slice()[N..]).unwrap());
        let sec = clock.elapsed().as_secs_f64();
        let (eh, es, e1, ej1, ej0) = (err(&hat0, &g0), err(&start, &g1), err(&one.params, &g1), err(&j1, &g1), err(&j0, &g0));
        println!(
            "window {k}: φ̂₀ {eh:.2}, start {es:.2} | φ₁-only {e1:.2} ({} it) | joint φ₁ {ej1:.2} φ₀ {ej0:.2} ({} it, {:.0} ms)",
            one.iterations,
            res.state.iter,
            sec * 1e3
        );
        s_hat += eh;
        s_start += es;
        s_one += e1;
        s_j1 += ej1;
        s_j0 += ej0;
        it1 += one.iterations;
        itj += res.state.iter;
        ms1 += one.seconds * 1e3;
        msj += sec * 1e3;
    }
    let f = n as f64;
    println!(
        "== φ̂₀ {:.2} start {:.2} | φ₁-only {:.2} ({:.1} it, {:.0} ms) | joint φ₁ {:.2} φ₀ {:.2} ({:.1} it, {:.0} ms)",
        s_hat / f,
        s_start / f,
        s_one / f,
        it1 as f64 / f,
        ms1 / f,
        s_j1 / f,
        s_j0 / f,
        itj as f64 / f,
        msj / f
    );
}
