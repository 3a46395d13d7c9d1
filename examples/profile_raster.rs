//! Rasterises the built-in hand at 0.5 m N times, for profilers and instruction counts:
//! `cargo run --release --example profile_raster [N]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::camera::{Camera, Distortion};
use evhandfit::raster::{rasterize_into, Raster, Sides};
use hand_model::{builtin, HandParams};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let model = builtin::load().unwrap();
    let cam = Camera::new(320.0, 320.0, 173.0, 130.0, 346, 260, Distortion::default()).unwrap();
    let mut p = HandParams::zeros();
    p.global_orient = [1.2, 0.3, -0.4];
    p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.05 * ((i % 5) as f64 - 2.0));
    let wrist = model.forward(&p).joints[0];
    p.trans = [-wrist[0], -wrist[1], 0.5 - wrist[2]];
    let v = model.forward(&p).vertices;
    let mut r = Raster::default();
    let t = std::time::Instant::now();
    let mut covered = 0;
    for _ in 0..n {
        rasterize_into(&cam, &v, &model.faces, Sides::Both, &mut r);
        covered += r.coverage();
    }
    println!("{:.1} µs per raster, {} px covered", t.elapsed().as_secs_f64() * 1e6 / n.max(1) as f64, covered / n.max(1));
}
