//! The point raster of the objective bench's φ₁ mesh at its window's event pixels, N times, for
//! profilers: `cargo run --release --example profile_point_raster [N]` (`EVENTS=n`: the event
//! cap whose pixels form the set, default 2 500).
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
    let v = model.forward(&motion.params_at(0.266667)).vertices;
    let mut out = PointRaster::default();
    let t = std::time::Instant::now();
    let mut c = 0;
    for _ in 0..n {
        rasterize_at_into(&cfg.camera, &v, &model.faces, Sides::Front, &set, &mut out);
        c += out.coverage();
    }
    println!("{:.1} µs per point raster, {} set pixels, {} covered", t.elapsed().as_secs_f64() * 1e6 / n as f64, set.pixels().len(), c / n);
}
