//! The track bench's window (benches/common/track_window.rs: a grab at 0.45 m, half speed,
//! 133.3–200 ms, from the ground truth perturbed at σ = 0.16, φ₀ = the previous frame's ground
//! truth, the `fit` preset) fitted once by each solver, with what the bench does not print:
//! iterations, evaluations and MPJPE. `cargo run --release --example track_window`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::solve::fit_window;
use hand_model::KeypointOrder;

#[path = "../benches/common/track_window.rs"]
mod track_window;

fn main() {
    let s = track_window::track_window();
    let w = s.sim.events.window(s.t0, s.t1);
    let kp = |p: &hand_model::HandParams| s.model.forward(p).keypoints(KeypointOrder::Native);
    let start = mpjpe_mm(&kp(&s.init), &kp(&s.gt), 0, RootInMean::Exclude).unwrap();
    println!("{} events, MPJPE at the start {start:.2} mm", w.len());
    for solver in ["trust-region", "trust-region-fast", "fast-setting", "adam", "lbfgs"] {
        let cfg = track_window::solver_config(solver);
        let r = fit_window(&s.model, &s.sim_cfg.camera, &w, s.t0, s.t1, &s.p0, &s.init, &cfg).unwrap();
        let after = mpjpe_mm(&kp(&r.params), &kp(&s.gt), 0, RootInMean::Exclude).unwrap();
        println!(
            "{solver:>18}: MPJPE {after:.2} mm, {} iterations, {} evaluations, {:.2} ms ({})",
            r.iterations,
            r.evaluations,
            r.seconds * 1e3,
            r.termination
        );
    }
}
