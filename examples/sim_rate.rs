//! Simulator figures: real-time factor and event rate per gesture at 0.5 m, DAVIS346, default
//! (v2e-clean) noise. `cargo run --release --example sim_rate [SECONDS]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};

fn main() {
    let secs: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let model = hand_model::builtin::load().unwrap();
    let cfg = SimConfig::default();
    println!("| gesture | speed | simulated s | wall s | real-time factor | events | rate (Mev/s) | ON % | render steps |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let (mut wall, mut sim_s) = (0.0, 0.0);
    for (g, speed) in Gesture::FIXED.iter().map(|&g| (g, 1.0)).chain([(Gesture::Random, 1.0), (Gesture::Random, 3.0)]) {
        let motion = Motion::new(&model, g, speed, 0.5, secs, 7);
        let t = std::time::Instant::now();
        let s = simulate(&model, &motion, &cfg, secs, 7);
        let dt = t.elapsed().as_secs_f64();
        wall += dt;
        sim_s += secs;
        let on = s.events.p.iter().filter(|&&p| p).count() as f64 / s.events.len().max(1) as f64;
        println!(
            "| {g:?} | {speed} | {secs} | {dt:.2} | {:.2}× | {} | {:.2} | {:.0} | {} |",
            secs / dt,
            s.events.len(),
            s.events.len() as f64 / secs * 1e-6,
            100.0 * on,
            s.steps
        );
    }
    println!("all: {sim_s} s simulated in {wall:.2} s wall: real-time factor {:.2}×", sim_s / wall);
}
