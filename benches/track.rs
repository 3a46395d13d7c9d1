//! Per-frame tracking time of each solver (divan), single thread: one 66.67 ms window of a
//! simulated grab at 0.45 m (half speed), fitted from the ground truth perturbed at σ = 0.16,
//! φ₀ = the previous frame's ground truth, the `fit` preset; `trust-region-fast` is the trust
//! region with `tr_min_radius` 0.05, `fast-setting` the trust region's fast setting
//! (`FitConfig::fast`: that, 3 mesh-flow samples, ≤ 1 500 events, the dither).
//! `fixed_lag_frame`: one frame of `track --init external --fast --lag N` — the last N windows
//! ending at 200 ms fitted together ([`evhandfit::solve::lag`]) from σ = 0.16 perturbations of
//! their ground truth, each the prediction its motion prior is split towards (w = ½). Run:
//! `cargo bench --bench track -- --sample-count 10`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::solve::lag::fit_fixed_lag;
use evhandfit::solve::{fit_window, perturb, FitConfig};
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

#[divan::bench(args = [2, 3], sample_count = 10)]
fn fixed_lag_frame(b: Bencher, n: usize) {
    let s = track_window::track_window();
    let cfg = FitConfig::default().fast();
    let ends: Vec<i64> = (0..n).map(|k| s.t1 - (n - 1 - k) as i64 * 66_667).collect();
    let gt: Vec<_> = ends.iter().map(|&t| s.motion.params_at(t as f64 * 1e-6)).collect();
    let starts: Vec<_> = gt.iter().enumerate().map(|(k, g)| perturb(g, 0.16, 8842 + k as u64)).collect();
    let before = ends[0] - 66_667;
    let held = [s.motion.params_at((before - 66_667).max(0) as f64 * 1e-6), s.motion.params_at(before as f64 * 1e-6)];
    b.bench_local(|| {
        let mut wins: Vec<FitWindow> = ends
            .iter()
            .map(|&t| {
                FitWindow::new(&s.model, &s.sim_cfg.camera, s.sim.events.window(t - 66_667, t), (t - 66_667, t), &held[1], &cfg.objective)
            })
            .collect();
        let towards = starts.iter().map(|p| Some((*p, 0.5))).collect();
        black_box(fit_fixed_lag(wins.iter_mut().collect(), held, (&starts, towards), &cfg, 10.0).unwrap().iterations)
    });
}
