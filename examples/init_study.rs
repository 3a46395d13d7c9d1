//! Initialisers compared on held-out simulated sequences (the FlowNet's held-out gestures, seeds
//! not used in training): for each window φ₀ = the previous frame's ground truth, the start from
//! the previous frame, constant velocity (from the two previous ground-truth frames) or the
//! FlowNet, then the default trust-region fit. Prints MPJPE after initialisation and after the
//! fit, and the time of each:
//! `cargo run --release --example init_study [windows per sequence] [weights]` (env SPEED,
//! INIT_ITERS, INIT_PIXELS, INIT_PRIOR, SEED_BASE (default 7000), VERBOSE).
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use std::time::Instant;

use evhandfit::flownet::data::HELD_OUT;
use evhandfit::flownet::infer::FlowNet;
use evhandfit::metrics::{mpjpe_mm, RootInMean};
use evhandfit::sim::{simulate, Motion, SimConfig};
use evhandfit::solve::{fit_window, FitConfig};
use hand_model::{HandParams, KeypointOrder};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(6);
    let net = match std::env::args().nth(2) {
        Some(p) => FlowNet::load(std::path::Path::new(&p)).unwrap(),
        None => FlowNet::shipped().unwrap(),
    };
    let speed: f64 = std::env::var("SPEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0.5);
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let cfg = FitConfig::default();
    let flow_cfg = cfg.objective.flow_config();
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let mut init_cfg = evhandfit::flownet::init::FlowInitConfig::default();
    if let Some(v) = env("INIT_ITERS") {
        init_cfg.iterations = v as usize;
    }
    if let Some(v) = env("INIT_PIXELS") {
        init_cfg.max_pixels = v as usize;
    }
    if let Some(v) = env("INIT_PRIOR") {
        init_cfg.prior = v;
    }
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::OpenPose);
    let err = |p: &HandParams, gt: &HandParams| mpjpe_mm(&kp(p), &kp(gt), 0, RootInMean::Exclude).unwrap();
    // Mean 3-D keypoint distance without root alignment (translation errors count).
    let abs_err = |p: &HandParams, gt: &HandParams| {
        let (a, b) = (kp(p), kp(gt));
        a.iter().zip(&b).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()).sum::<f64>() * 1e3
            / 21.0
    };
    let names = ["previous frame", "constant velocity", "FlowNet"];
    // [init mpjpe, init abs, fit mpjpe, fit abs, init s, fit s]
    let mut acc = [[0.0f64; 6]; 3];
    let mut count = 0usize;
    for (g, gesture) in HELD_OUT.iter().enumerate() {
        let seed = env("SEED_BASE").map_or(7000, |v| v as u64) + g as u64;
        let motion = Motion::new(&model, *gesture, speed, 0.45, 1.0, seed);
        let sim = simulate(&model, &motion, &sc, 1.0, seed);
        for k in 0..n {
            let t = |j: usize| 66_667 * (j as i64 + 1);
            let (tm, t0, t1) = (t(k), t(k + 1), t(k + 2));
            let at = |us: i64| motion.params_at(us as f64 * 1e-6);
            let (pm, p0, gt) = (at(tm), at(t0), at(t1));
            let w = sim.events.window(t0, t1);
            for (i, name) in names.iter().enumerate() {
                let start = Instant::now();
                let init = match i {
                    0 => p0,
                    1 => evhandfit::track::constant_velocity(&pm, &p0),
                    _ => net.initialise(&model, &sc.camera, &w, t0, t1, &p0, &flow_cfg, &init_cfg).unwrap().params,
                };
                let init_s = start.elapsed().as_secs_f64();
                let r = fit_window(&model, &sc.camera, &w, t0, t1, &p0, &init, &cfg).unwrap();
                let row = [err(&init, &gt), abs_err(&init, &gt), err(&r.params, &gt), abs_err(&r.params, &gt), init_s, r.seconds];
                if std::env::var("VERBOSE").is_ok() {
                    println!(
                        "{gesture:?} {k} {name}: MPJPE {:.2} → {:.2} mm (abs {:.2} → {:.2}), init {:.1} ms, fit {:.1} ms",
                        row[0],
                        row[2],
                        row[1],
                        row[3],
                        row[4] * 1e3,
                        row[5] * 1e3
                    );
                }
                for (a, v) in acc[i].iter_mut().zip(row) {
                    *a += v;
                }
            }
            count += 1;
        }
    }
    let c = count as f64;
    println!("{count} windows ({} held-out gestures × {n}), speed {speed}, 0.45 m", HELD_OUT.len());
    println!("| initialiser | MPJPE after init (mm) | after fit (mm) | 3-D error after init (mm) | after fit (mm) | init time (ms) | fit time (ms) |");
    println!("|---|---|---|---|---|---|---|");
    for (name, a) in names.iter().zip(acc) {
        println!(
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {:.1} |",
            a[0] / c,
            a[2] / c,
            a[1] / c,
            a[3] / c,
            a[4] * 1e3 / c,
            a[5] * 1e3 / c
        );
    }
}
