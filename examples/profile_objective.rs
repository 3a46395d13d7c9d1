//! Runs the full objective + gradient (paper preset, 4 meshes, 10 000 events) N times on one
//! simulated window (φ₁ alternating, φ₀ held; `PRESET=fit` for the fitting preset, `EVENTS=n`
//! for another event cap, `SAMPLES=0,0.5,1` for other mesh-flow samples), for profilers:
//! `cargo run --release --example profile_objective [N]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::events::filters;
use evhandfit::interp::samples_reference;
use evhandfit::objective::total::{objective_with_gradient_in, ObjectiveConfig, ObjectiveScratch};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let model = hand_model::builtin::load().unwrap();
    let cfg = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.35, 0.4, 1);
    let sim = simulate(&model, &motion, &cfg, 0.4, 1);
    let (t0, t1) = (200_000, 266_667);
    let cap = std::env::var("EVENTS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let ev = filters::subsample(&sim.events.window(t0, t1).to_stream(), cap, 0);
    let (p0, p1) = (motion.params_at(0.2), motion.params_at(0.266667));
    // PRESET=fit|paper (default paper, with the reference code's 4 samples).
    let preset = std::env::var("PRESET").unwrap_or_else(|_| "paper".into());
    let mut ocfg = ObjectiveConfig::preset(&preset).expect("PRESET: paper, fit or reference-code");
    ocfg.samples = samples_reference();
    // SAMPLES=0,0.5,1: other mesh-flow samples.
    if let Ok(v) = std::env::var("SAMPLES") {
        ocfg.samples = v.split(',').map(|x| x.parse().expect("SAMPLES")).collect();
    }
    // φ₁ alternates between two nearby values with φ₀ held, as a solver evaluates.
    let mut q = p1;
    q.trans[0] += 1e-4;
    q.pose[3] += 1e-3;
    let ends = [p1, q];
    let mut scratch = ObjectiveScratch::default();
    let t = std::time::Instant::now();
    let mut total = 0.0;
    for k in 0..n {
        total += objective_with_gradient_in(&mut scratch, &model, &cfg.camera, &ev.as_window(), t0, t1, &p0, &ends[k % 2], &ocfg).0.total;
    }
    println!(
        "{:.3} ms per objective + gradient ({} events), checksum {total:.6}",
        t.elapsed().as_secs_f64() * 1e3 / n.max(1) as f64,
        ev.len()
    );
}
