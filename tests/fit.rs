//! Fitting on simulated sequences: from perturbed starts at the paper's smallest σ,
//! the trust-region solver lowers the root-aligned MPJPE on ≥ 90 % of windows and never leaves
//! the joint limits; Adam follows the paper's stopping rule.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::problem::Bounds;
use evhandfit::solve::{fit_window, perturb, FitConfig, SolverKind};
use evhandfit::window::FitWindow;
use hand_model::{HandModel, HandParams, JointLimits, KeypointOrder};

fn mpjpe(model: &HandModel, a: &HandParams, b: &HandParams) -> f64 {
    let k = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::Native);
    mpjpe_mm(&k(a), &k(b), 0, RootInMean::Exclude).unwrap()
}

/// Windows of two gestures at two distances, half the simulator's default speed (the mesh flow
/// interpolates φ₀ → φ₁ linearly; at full speed the wave turns ≈ 0.45 rad within a window and
/// the flow is no longer straight), σ = 0.16 (REFERENCE.md §9), φ₀ = the previous frame's
/// ground truth, the `fit` objective preset; the trust region at its defaults and at the fast
/// setting (`FitConfig::fast`: 3 mesh-flow samples, ≤ 1 500 events, radius ≥ 0.05, dither),
/// and at the fast setting without the self-scaling of the curvature estimate.
#[test]
fn trust_region_lowers_mpjpe_on_at_least_90_percent_of_windows_inside_the_limits() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let limits = JointLimits::anatomical();
    let default = FitConfig { solver: SolverKind::TrustRegion, max_iters: 40, ..FitConfig::default() };
    let fast = FitConfig::default().fast();
    let scenes: Vec<_> = [(Gesture::Wave, 0.4), (Gesture::Grab, 0.45)]
        .into_iter()
        .enumerate()
        .map(|(g, (gesture, dist))| {
            let motion = Motion::new(&model, gesture, 0.5, dist, 0.5, 20 + g as u64);
            let sim = simulate(&model, &motion, &sc, 0.5, 20 + g as u64);
            (gesture, motion, sim)
        })
        .collect();
    let unscaled = FitConfig { tr_self_scaling: false, ..fast.clone() };
    let mut iterations = vec![];
    for (name, cfg) in [("defaults", default), ("fast setting", fast), ("fast setting, unscaled curvature", unscaled)] {
        let (mut better, mut total, mut before, mut after, mut prev_total, mut iters) = (0, 0, 0.0, 0.0, 0.0, 0);
        for (g, (gesture, motion, sim)) in scenes.iter().enumerate() {
            for k in 0..5 {
                let (t0, t1) = (66_667 + k * 66_667, 133_334 + k * 66_667);
                let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
                let init = perturb(&gt, 0.16, 8840 + 10 * g as u64 + k as u64);
                let r =
                    fit_window(&FitWindow::new(&model, &sc.camera, sim.events.window(t0, t1), (t0, t1), &p0, &cfg.objective), &init, &cfg)
                        .unwrap();
                let bounds = Bounds::anatomical(&model, &init, cfg.trans_bound_m, cfg.shape_bound, cfg.fix_shape);
                assert!(bounds.contains(&r.params.to_vec()), "{name}: the result left the bounds");
                let mut full = r.params.pose;
                if !model.flat_hand_mean {
                    full.iter_mut().zip(&model.hands_mean).for_each(|(p, m)| *p += m);
                }
                assert!(limits.contains(&full), "{name}: joint limits violated");
                let (b, a) = (mpjpe(&model, &init, &gt), mpjpe(&model, &r.params, &gt));
                let prev = mpjpe(&model, &p0, &gt);
                eprintln!(
                    "{name}, {gesture:?} window {k}: MPJPE {b:.2} -> {a:.2} mm in {} iterations (previous frame: {prev:.2})",
                    r.iterations
                );
                prev_total += prev;
                iters += r.iterations;
                better += (a < b) as usize;
                total += 1;
                before += b;
                after += a;
            }
        }
        eprintln!(
            "{name}: improved {better}/{total}, mean MPJPE {:.2} -> {:.2} mm (previous frame {:.2}), {iters} iterations",
            before / total as f64,
            after / total as f64,
            prev_total / total as f64
        );
        iterations.push(iters);
        assert!(better * 10 >= total * 9, "{name}: improved {better}/{total}");
        // The events carry information beyond the motion prior: the fits also beat holding
        // the previous frame (what the prior alone would give).
        assert!(after < prev_total, "{name}: fits {after:.1} vs previous frame {prev_total:.1} (sums, mm)");
    }
    // The self-scaled curvature estimate (`tr_self_scaling`, the default) takes fewer
    // iterations than the unscaled one over these windows.
    assert!(iterations[1] < iterations[2], "iterations: self-scaled {}, unscaled {}", iterations[1], iterations[2]);
}

/// Adam with the paper's protocol stops at the first iteration whose |ΔL| ≤ 8e−5 (or at 100):
/// every earlier iteration changed the objective by more than that.
#[test]
fn adam_follows_the_papers_stopping_rule() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Pinch, 1.0, 0.4, 0.3, 31);
    let sim = simulate(&model, &motion, &sc, 0.3, 31);
    let (t0, t1) = (100_000, 166_667);
    let (p0, gt) = (motion.params_at(0.1), motion.params_at(0.166667));
    let init = perturb(&gt, 0.16, 1);
    let cfg = FitConfig { solver: SolverKind::Adam, ..FitConfig::default() };
    assert_eq!((cfg.adam_lr, cfg.max_iters, cfg.tol_cost), (0.005, 100, 8e-5));
    let r = fit_window(&FitWindow::new(&model, &sc.camera, sim.events.window(t0, t1), (t0, t1), &p0, &cfg.objective), &init, &cfg).unwrap();
    let costs: Vec<f64> = std::iter::once(r.initial.total).chain(r.trace.iter().map(|e| e.cost)).collect();
    assert_eq!(r.trace.len() as u64, r.iterations);
    let changes: Vec<f64> = costs.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let n = changes.len();
    assert!(changes[..n - 1].iter().all(|&c| c > 8e-5), "stopped late: {changes:?}");
    assert!(n == 100 || changes[n - 1] <= 8e-5, "stopped early: last change {}", changes[n - 1]);
    assert!(r.terms.total < r.initial.total);
}

/// The uncertainty at an optimum: finite, positive keypoint standard deviations; zero for
/// held parameters; and tighter with more events (a window subsampled to a tenth is looser).
#[test]
fn uncertainty_is_finite_zero_for_held_parameters_and_shrinks_with_events() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.35, 40);
    let sim = simulate(&model, &motion, &sc, 0.35, 40);
    let (t0, t1) = (200_000, 266_667);
    let (p0, gt) = (motion.params_at(0.2), motion.params_at(0.266667));
    let cfg = FitConfig { max_iters: 10, fix_shape: true, uncertainty: true, ..FitConfig::default() };
    let all = sim.events.window(t0, t1).to_stream();
    let few = evhandfit::events::filters::subsample(&all, all.len() / 10, 1);
    let std_of = |ev: &evhandfit::events::EventStream| {
        let r = fit_window(&FitWindow::new(&model, &sc.camera, ev.as_window(), (t0, t1), &p0, &cfg.objective), &gt, &cfg).unwrap();
        r.uncertainty.unwrap()
    };
    let (u_all, u_few) = (std_of(&all), std_of(&few));
    assert!(u_all.keypoint_std_mm.iter().all(|s| s.is_finite() && *s > 0.0), "{:?}", u_all.keypoint_std_mm);
    assert!(u_all.param_std[51..].iter().all(|&s| s == 0.0), "held shape has no spread");
    let (m_all, m_few) = (u_all.keypoint_std_mm.iter().sum::<f64>(), u_few.keypoint_std_mm.iter().sum::<f64>());
    eprintln!("keypoint σ: {:.2} mm mean with {} events, {:.2} mm with {}", m_all / 21.0, all.len(), m_few / 21.0, few.len());
    assert!(m_few > m_all, "fewer events should pin the joints less");
}

/// A thread's fits reuse the buffers of its previous fit (`FitProblem` keeps them): a window
/// fitted after another one gives exactly what it gives on a fresh thread.
#[test]
fn a_fit_after_another_equals_a_fit_on_a_fresh_thread() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sc, 0.4, 21);
    let cfg = FitConfig { max_iters: 6, ..FitConfig::default() };
    let fit = |k: i64| {
        let (t0, t1) = (66_667 * k, 66_667 * (k + 1));
        let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
        fit_window(
            &FitWindow::new(&model, &sc.camera, sim.events.window(t0, t1), (t0, t1), &p0, &cfg.objective),
            &perturb(&gt, 0.16, 7 + k as u64),
            &cfg,
        )
        .unwrap()
    };
    let fresh = std::thread::scope(|s| s.spawn(|| fit(3)).join().unwrap());
    let _ = fit(1);
    let _ = fit(2);
    let after = fit(3);
    assert_eq!(after.params, fresh.params);
    assert_eq!(after.terms, fresh.terms);
    assert_eq!(after.iterations, fresh.iterations);
}

/// The motion prior's centre: with the start's weight 0 it is φ₀ and the fit is the φ₀-centred
/// one bit for bit; a weight outside [0, 1] is refused with an error naming it; and the prior
/// pulled towards a start far from φ₀ ends elsewhere than the φ₀-centred fit.
#[test]
fn the_prior_centre_between_phi0_and_the_start() {
    use evhandfit::solve::PriorCentre;
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sc, 0.4, 21);
    let (t0, t1) = (133_334, 200_001);
    let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
    let start = perturb(&gt, 0.16, 9);
    let w = sim.events.window(t0, t1);
    let fit = |centre: PriorCentre, weight: f64| {
        let cfg = FitConfig { max_iters: 6, prior_centre: centre, prior_start_weight: weight, ..FitConfig::default() };
        fit_window(&FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg.objective), &start, &cfg)
    };
    let at_phi0 = fit(PriorCentre::Phi0, 0.5).unwrap();
    let weight0 = fit(PriorCentre::Start, 0.0).unwrap();
    assert_eq!((weight0.params, weight0.terms.clone()), (at_phi0.params, at_phi0.terms.clone()));
    let halfway = fit(PriorCentre::Start, 0.5).unwrap();
    assert_ne!(halfway.params, at_phi0.params);
    // At the start the halfway prior is λ S(c, start) with c halfway: a quarter of the φ₀-centred one.
    let q = halfway.initial.smooth / at_phi0.initial.smooth;
    assert!((q - 0.25).abs() < 1e-9, "{q}");
    for bad in [1.5, -0.1, f64::NAN] {
        let e = fit(PriorCentre::Start, bad).unwrap_err().to_string();
        assert!(e.contains("start weight must be in [0, 1]"), "{e}");
    }
}
