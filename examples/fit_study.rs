//! Fits perturbed windows of a simulated sequence with each solver and prints MPJPE before and
//! after, iterations and time: `cargo run --release --example fit_study [sigma] [windows]`
//! (windows alternate between a wave at 0.4 m and a grab at 0.45 m, half the default speed;
//! `INIT=previous` starts each fit at φ₀ instead of the perturbed ground truth; `DITHER=1`
//! dithers the events; `P0_SIGMA=s` perturbs φ₀ as well; `PRIOR=phi0|start` centres the
//! motion prior, `PRIOR_WEIGHT=w` gives its start weight; `SAMPLES=0,0.5,1` sets the mesh-flow
//! samples; `GESTURES=wave,grab,pinch,…` the scenes, at 0.4 and 0.45 m in turn;
//! `IWE_SCALE=s` the CM term's IWE grid (s × s-pixel cells); `PERTURB_SEED` the starts'
//! noise; `SCENE_SEED` the scenes' motion and events (default 20: scene g is seeded
//! SCENE_SEED + g); `NO_SELF_SCALING=1` the trust region without its
//! curvature's self-scaling).
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window, perturb, FitConfig, SolverKind};
use hand_model::KeypointOrder;

fn main() {
    let sigma: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0.16);
    let n: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(6);
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let speed: f64 = std::env::var("SPEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0.5);
    // GESTURES=a,b,…: the scenes (default wave at 0.4 m and grab at 0.45 m), windows taken from
    // them in turn; each simulated long enough for its share of the windows.
    let gestures: Vec<Gesture> = std::env::var("GESTURES")
        .map(|v| v.split(',').map(|g| <Gesture as clap::ValueEnum>::from_str(g, true).expect("GESTURES")).collect())
        .unwrap_or(vec![Gesture::Wave, Gesture::Grab]);
    let per_scene = n.div_ceil(gestures.len());
    // PERTURB_SEED=s: the starts' noise seeds s + window (default 8840).
    let perturb_seed: u64 = std::env::var("PERTURB_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(8840);
    // SCENE_SEED=s: scene g's motion and simulation seeded s + g (default 20).
    let scene_seed: u64 = std::env::var("SCENE_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(20);
    let seconds = (0.15 + (per_scene + 1) as f64 * 0.066_667).max(1.0);
    let scenes: Vec<(Motion, evhandfit::sim::Simulation)> = gestures
        .iter()
        .enumerate()
        .map(|(g, &gesture)| {
            let dist = if g % 2 == 0 { 0.4 } else { 0.45 };
            let motion = Motion::new(&model, gesture, speed, dist, seconds, scene_seed + g as u64);
            let sim = simulate(&model, &motion, &sc, seconds, scene_seed + g as u64);
            (motion, sim)
        })
        .collect();
    let kp = |p: &hand_model::HandParams| model.forward(p).keypoints(KeypointOrder::Native);
    let solvers: Vec<SolverKind> = std::env::var("SOLVERS").map(|s| s.split(',').map(|x| x.parse().unwrap()).collect()).unwrap_or(vec![
        SolverKind::TrustRegion,
        SolverKind::Lbfgs,
        SolverKind::Adam,
    ]);
    for solver in solvers {
        let mut cfg = FitConfig { solver, ..FitConfig::default() };
        let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
        if let Ok(name) = std::env::var("PRESET") {
            cfg.objective = evhandfit::objective::total::ObjectiveConfig::preset(&name).expect("preset");
        }
        if let Some(v) = env("LAMBDA_EDGE") {
            cfg.objective.lambda_edge = v;
        }
        if let Some(v) = env("LAMBDA_CM") {
            cfg.objective.lambda_cm = v;
        }
        if let Some(v) = env("LAMBDA_SMOOTH") {
            cfg.objective.lambda_smooth = v;
        }
        if let Some(v) = env("TRANS_PRIOR_SCALE") {
            cfg.objective.smooth_scale[0] = v;
        }
        if let Some(v) = env("TOL") {
            cfg.tol_cost = v;
        }
        if let Some(v) = env("EVENT_CAP") {
            cfg.objective.event_cap = v as usize;
        }
        cfg.objective.dither = std::env::var("DITHER").is_ok();
        if let Some(v) = env("MIN_RADIUS") {
            cfg.tr_min_radius = v;
        }
        if std::env::var("REF_SAMPLES").is_ok() {
            cfg.objective.samples = evhandfit::interp::samples_reference();
        }
        if let Some(v) = env("IWE_SCALE") {
            cfg.objective.iwe_scale = v as usize;
        }
        if let Ok(v) = std::env::var("SAMPLES") {
            cfg.objective.samples = v.split(',').map(|x| x.parse().unwrap()).collect();
        }
        if let Ok(v) = std::env::var("PRIOR") {
            cfg.prior_centre = v.parse().unwrap();
        }
        if let Some(v) = env("PRIOR_WEIGHT") {
            cfg.prior_start_weight = v;
        }
        // NO_SELF_SCALING=1: the trust region's curvature estimate unscaled (stop 21's fits).
        cfg.tr_self_scaling = std::env::var("NO_SELF_SCALING").is_err();
        if let Some(v) = env("MAX_ITERS") {
            cfg.max_iters = v as u64;
        }
        let (mut before, mut after, mut iters, mut secs, mut better, mut prev) = (0.0, 0.0, 0, 0.0, 0, 0.0);
        let mut per_eval = vec![];
        let mut per_window = vec![];
        for k in 0..n {
            let (motion, sim) = &scenes[k % scenes.len()];
            let k = k / scenes.len();
            let (t0, t1) = (100_000 + k as i64 * 66_667, 166_667 + k as i64 * 66_667);
            let (mut p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
            // P0_SIGMA=s: φ₀ perturbed too (an estimated previous frame).
            if let Some(s0) = env("P0_SIGMA") {
                p0 = perturb(&p0, s0, 7331 + k as u64);
            }
            // INIT=previous starts at φ₀ (zero motion, as `track --init previous` does).
            let init = if std::env::var("INIT").is_ok_and(|v| v == "previous") { p0 } else { perturb(&gt, sigma, perturb_seed + k as u64) };
            prev += mpjpe_mm(&kp(&p0), &kp(&gt), 0, RootInMean::Exclude).unwrap();
            let w = sim.events.window(t0, t1);
            let r = fit_window(&model, &sc.camera, &w, t0, t1, &p0, &init, &cfg).unwrap();
            let b = mpjpe_mm(&kp(&init), &kp(&gt), 0, RootInMean::Exclude).unwrap();
            let a = mpjpe_mm(&kp(&r.params), &kp(&gt), 0, RootInMean::Exclude).unwrap();
            before += b;
            after += a;
            iters += r.iterations;
            secs += r.seconds;
            better += (a < b) as usize;
            per_eval.push(r.seconds / r.evaluations as f64);
            per_window.push(r.seconds);
            if std::env::var("VERBOSE").is_ok() {
                let at_gt =
                    evhandfit::objective::total::objective_with_gradient(&model, &sc.camera, &w, t0, t1, &p0, &gt, &cfg.objective).0;
                println!(
                    "  gt   cm {:.4} edge {:.3} ({} pairs) smooth {:.3} total {:.4}",
                    at_gt.cm, at_gt.edge, at_gt.edge_pairs, at_gt.smooth, at_gt.total
                );
                let i = &r.initial;
                println!("  init cm {:.4} edge {:.3} ({} pairs) smooth {:.3} total {:.4}", i.cm, i.edge, i.edge_pairs, i.smooth, i.total);
                let i = &r.terms;
                println!("  fit  cm {:.4} edge {:.3} ({} pairs) smooth {:.3} total {:.4}", i.cm, i.edge, i.edge_pairs, i.smooth, i.total);
            }
            println!(
                "{solver:?} window {k}: MPJPE {b:.2} -> {a:.2} mm, {} it, {} evals, {:.1} ms, L {:.4} -> {:.4} ({})",
                r.iterations,
                r.evaluations,
                r.seconds * 1e3,
                r.initial.total,
                r.terms.total,
                r.termination
            );
        }
        let nf = n as f64;
        per_eval.sort_by(f64::total_cmp);
        per_window.sort_by(f64::total_cmp);
        println!(
            "== {solver:?}: MPJPE {:.2} -> {:.2} mm (previous frame {:.2}), improved {better}/{n}, {:.1} it, {:.1} ms per window (median {:.1}), {:.2} ms per evaluation (median)",
            before / nf,
            after / nf,
            prev / nf,
            iters as f64 / nf,
            secs * 1e3 / nf,
            per_window[per_window.len() / 2] * 1e3,
            per_eval[per_eval.len() / 2] * 1e3
        );
    }
}
