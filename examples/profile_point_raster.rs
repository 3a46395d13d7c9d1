//! The point raster of the objective bench's φ₁ mesh at its window's event pixels, N times, for
//! profilers: `cargo run --release --example profile_point_raster [N]` (`EVENTS=n`: the event
//! cap whose pixels form the set, default 2 500; `MESHES=k`: k different meshes in turn, k ≥ 10
//! for the cost a raster has in a fit, where no two meshes are alike).
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::events::filters;
use evhandfit::raster::{rasterize_at_into, PixelSet, PointRaster, Sides};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let model = hand_model::builtin::load().unwrap();
    let cfg = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.35, 0.4, 1);
    let sim = simulate(&model, &motion, &cfg, 0.4, 1);
    let cap = std::env::var("EVENTS").ok().and_then(|s| s.parse().ok()).unwrap_or(2500);
    let ev = filters::subsample(&sim.events.window(200_000, 266_667).to_stream(), cap, 0);
    let w = cfg.camera.width;
    let px: Vec<u32> = (0..ev.len()).map(|i| ev.y[i] as u32 * w + ev.x[i] as u32).collect();
    let set = PixelSet::new(cfg.camera.width as usize, cfg.camera.height as usize, &px);
    // MESHES=k: k meshes of the window's motion in turn (φ at k times in its last 66.7 ms),
    // so that the branch predictor cannot learn one mesh's branches, as it cannot in a fit.
    let k = std::env::var("MESHES").ok().and_then(|s| s.parse().ok()).unwrap_or(1usize).max(1);
    let vs: Vec<_> = (0..k).map(|j| model.forward(&motion.params_at(0.266667 - 0.0667 * j as f64 / k as f64)).vertices).collect();
    let mut out = PointRaster::default();
    let t = std::time::Instant::now();
    let mut c = 0;
    for i in 0..n {
        rasterize_at_into(&cfg.camera, &vs[i % k], &model.faces, Sides::Front, &set, &mut out);
        c += out.coverage();
    }
    println!("{:.1} µs per point raster, {} set pixels, {} covered", t.elapsed().as_secs_f64() * 1e6 / n as f64, set.pixels().len(), c / n);
}
