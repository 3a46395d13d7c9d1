//! One window of tests/fit.rs in detail: `cargo run --release --example fit_debug [gesture_idx] [k]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::objective::total::objective_with_gradient;
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window, perturb, FitConfig, SolverKind};
use hand_model::{HandParams, KeypointOrder};

fn main() {
    let g: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let k: i64 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(2);
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let (gesture, dist) = [(Gesture::Wave, 0.4), (Gesture::Grab, 0.45)][g];
    let speed: f64 = std::env::var("SPEED").ok().and_then(|v| v.parse().ok()).unwrap_or(1.0);
    let motion = Motion::new(&model, gesture, speed, dist, 0.5, 20 + g as u64);
    let sim = simulate(&model, &motion, &sc, 0.5, 20 + g as u64);
    let (t0, t1) = (66_667 + k * 66_667, 133_334 + k * 66_667);
    let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
    let sigma: f64 = std::env::var("SIGMA").ok().and_then(|v| v.parse().ok()).unwrap_or(0.16);
    let init = perturb(&gt, sigma, 8840 + 10 * g as u64 + k as u64);
    let mut cfg = FitConfig { solver: SolverKind::TrustRegion, max_iters: 40, ..FitConfig::default() };
    if let Ok(v) = std::env::var("T_SMOOTH") {
        cfg.objective.lambda_smooth = v.parse().unwrap();
    }
    if std::env::var("T_QUAD").is_ok() {
        cfg.objective.smooth = evhandfit::objective::smooth::SmoothForm::Quadratic;
    }
    let w = sim.events.window(t0, t1);
    println!("{} events", w.len());
    let r = fit_window(&model, &sc.camera, &w, t0, t1, &p0, &init, &cfg).unwrap();
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::Native);
    let groups = |p: &HandParams| {
        let d: Vec<f64> = p.to_vec().iter().zip(gt.to_vec()).map(|(a, b)| a - b).collect();
        let rms = |s: &[f64]| (s.iter().map(|x| x * x).sum::<f64>() / s.len() as f64).sqrt();
        format!(
            "trans {:.1} mm, rot {:.3}, pose rms {:.3}, betas rms {:.3}",
            1e3 * rms(&d[0..3]) * 3f64.sqrt(),
            rms(&d[3..6]) * 3f64.sqrt(),
            rms(&d[6..51]),
            rms(&d[51..])
        )
    };
    for (name, p) in [("gt", gt), ("prev", p0), ("init", init), ("fit", r.params)] {
        let t = objective_with_gradient(&model, &sc.camera, &w, t0, t1, &p0, &p, &cfg.objective).0;
        println!(
            "{name:5} MPJPE {:6.2}  cm {:.4} (fw {:.4} bw {:.4}) smooth {:.4} total {:.4} | {}",
            mpjpe_mm(&kp(&p), &kp(&gt), 0, RootInMean::Exclude).unwrap(),
            t.cm,
            t.focus_fw,
            t.focus_bw,
            t.smooth,
            t.total,
            groups(&p)
        );
    }
    for e in r.trace.iter().step_by(4) {
        println!("  it {} cost {:.4}", e.iter, e.cost);
    }
}
