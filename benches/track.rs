//! Per-frame tracking time of each solver (divan), single thread: one 66.67 ms window of a
//! simulated grab at 0.45 m (half speed), fitted from the ground truth perturbed at σ = 0.16,
//! φ₀ = the previous frame's ground truth, the `fit` preset; `trust-region-fast` is the trust
//! region with `tr_min_radius` 0.05, `fast-setting` the trust region's fast setting
//! (`FitConfig::fast`: that, 3 mesh-flow samples, ≤ 1 500 events, the dither). Run:
//! `cargo bench --bench track -- --sample-count 10`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::solve::fit_window;
use evhandfit::window::FitWindow;

#[path = "common/track_window.rs"]
#[allow(dead_code)] // the ground truth is the example's
mod track_window;

fn main() {
    divan::main();
}

#[divan::bench(args = ["trust-region", "trust-region-fast", "fast-setting", "adam", "lbfgs"], sample_count = 10)]
fn fit_one_frame(b: Bencher, solver: &str) {
    let s = track_window::track_window();
    let w = s.sim.events.window(s.t0, s.t1);
    let cfg = track_window::solver_config(solver);
    b.bench_local(|| {
        black_box(
            fit_window(&FitWindow::new(&s.model, &s.sim_cfg.camera, w, (s.t0, s.t1), &s.p0, &cfg.objective), &s.init, &cfg)
                .unwrap()
                .iterations,
        )
    });
}
