//! Per-frame tracking time of each solver (divan), single thread: one 66.67 ms window of a
//! simulated grab at 0.45 m (half speed), fitted from the ground truth perturbed at σ = 0.16,
//! φ₀ = the previous frame's ground truth, the `fit` preset; `trust-region-fast` is the trust
//! region with `tr_min_radius` 0.05 (the fast setting). Run:
//! `cargo bench --bench track -- --sample-count 10`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window, perturb, FitConfig, SolverKind};

fn main() {
    divan::main();
}

#[divan::bench(args = ["trust-region", "trust-region-fast", "adam", "lbfgs"], sample_count = 10)]
fn fit_one_frame(b: Bencher, solver: &str) {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sc, 0.4, 21);
    let (t0, t1) = (133_333, 200_000);
    let (p0, gt) = (motion.params_at(0.133333), motion.params_at(0.2));
    let init = perturb(&gt, 0.16, 8842);
    let w = sim.events.window(t0, t1);
    let mut cfg = FitConfig { solver: solver.trim_end_matches("-fast").parse::<SolverKind>().unwrap(), ..FitConfig::default() };
    if solver.ends_with("-fast") {
        cfg.tr_min_radius = 0.05;
    }
    b.bench_local(|| black_box(fit_window(&model, &sc.camera, &w, t0, t1, &p0, &init, &cfg).unwrap().iterations));
}
