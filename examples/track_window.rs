//! The track bench's window (benches/track.rs: a grab at 0.45 m, half speed, 133.3–200 ms,
//! from the ground truth perturbed at σ = 0.16, φ₀ = the previous frame's ground truth, the
//! `fit` preset) fitted once by each solver, with what the bench does not print: iterations,
//! evaluations and MPJPE. `cargo run --release --example track_window`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window, perturb, FitConfig, SolverKind};
use hand_model::KeypointOrder;

fn main() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sc, 0.4, 21);
    let (t0, t1) = (133_333, 200_000);
    let (p0, gt) = (motion.params_at(0.133333), motion.params_at(0.2));
    let init = perturb(&gt, 0.16, 8842);
    let w = sim.events.window(t0, t1);
    let kp = |p: &hand_model::HandParams| model.forward(p).keypoints(KeypointOrder::Native);
    let start = mpjpe_mm(&kp(&init), &kp(&gt), 0, RootInMean::Exclude).unwrap();
    println!("{} events, MPJPE at the start {start:.2} mm", w.len());
    for solver in ["trust-region", "trust-region-fast", "adam", "lbfgs"] {
        let mut cfg = FitConfig { solver: solver.trim_end_matches("-fast").parse::<SolverKind>().unwrap(), ..FitConfig::default() };
        if solver.ends_with("-fast") {
            cfg.tr_min_radius = 0.05;
        }
        let r = fit_window(&model, &sc.camera, &w, t0, t1, &p0, &init, &cfg).unwrap();
        let after = mpjpe_mm(&kp(&r.params), &kp(&gt), 0, RootInMean::Exclude).unwrap();
        println!(
            "{solver:>18}: MPJPE {after:.2} mm, {} iterations, {} evaluations, {:.2} ms ({})",
            r.iterations,
            r.evaluations,
            r.seconds * 1e3,
            r.termination
        );
    }
}
