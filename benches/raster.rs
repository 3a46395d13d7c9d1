//! Rasteriser benchmark (divan): the built-in hand (1538 triangles) at 0.5 m, a generic pose,
//! in a 346×260 DAVIS346-like image, buffers reused. Run: `cargo bench --bench raster`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::camera::{Camera, Distortion};
use evhandfit::raster::{rasterize_into, Raster, Sides};
use hand_model::{builtin, HandParams};

fn main() {
    divan::main();
}

#[divan::bench(args = [0.3, 0.5, 0.7])]
fn rasterize_hand(b: Bencher, distance_m: f64) {
    bench_sides(b, distance_m, Sides::Both);
}

/// The same with the front faces only, as the objectives rasterise.
#[divan::bench(args = [0.3, 0.5, 0.7])]
fn rasterize_hand_front_faces(b: Bencher, distance_m: f64) {
    bench_sides(b, distance_m, Sides::Front);
}

fn bench_sides(b: Bencher, distance_m: f64, sides: Sides) {
    let model = builtin::load().unwrap();
    let cam = Camera::new(320.0, 320.0, 173.0, 130.0, 346, 260, Distortion::default()).unwrap();
    let mut p = HandParams::zeros();
    p.global_orient = [1.2, 0.3, -0.4];
    p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.05 * ((i % 5) as f64 - 2.0));
    let wrist = model.forward(&p).joints[0];
    p.trans = [-wrist[0], -wrist[1], distance_m - wrist[2]];
    let v = model.forward(&p).vertices;
    let mut r = Raster::default();
    b.bench_local(|| {
        rasterize_into(&cam, black_box(&v), &model.faces, sides, &mut r);
        black_box(r.coverage())
    });
}
