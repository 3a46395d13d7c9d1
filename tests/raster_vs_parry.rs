//! The rasteriser against parry3d ray casting (the first hit of the ray through each pixel
//! centre) on 200 random hand poses in front of a DAVIS346-like camera: the same triangle and
//! barycentrics to 1e-6 at every pixel whose hit is not on an edge.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::camera::{Camera, Distortion};
use evhandfit::raster::{rasterize, reference, NONE};
use hand_model::testing::XorShift;
use hand_model::{builtin, HandParams, JointLimits};

/// A pixel is "on an edge" when its hit point lies within this barycentric distance of a
/// triangle edge (in either path): there a ray and an edge function may honestly disagree.
const EDGE: f64 = 1e-6;

#[test]
fn rasteriser_matches_ray_casting_on_200_random_poses() {
    let model = builtin::load().unwrap();
    let cam = Camera::new(320.0, 320.0, 173.0, 130.0, 346, 260, Distortion::default()).unwrap();
    let (lo, hi) = JointLimits::anatomical().pose_bounds(&model);
    let mut g = XorShift::new(20261213);
    let faces = &model.faces;
    let (mut compared, mut edge_pixels, mut worst_bary) = (0usize, 0usize, 0.0f64);
    for pose in 0..200 {
        let mut p = HandParams::zeros();
        for i in 0..45 {
            p.pose[i] = lo[i] + (hi[i] - lo[i]) * g.uniform();
        }
        p.global_orient = [g.symmetric() * 3.0, g.symmetric() * 3.0, g.symmetric() * 3.0];
        for b in 0..10 {
            p.betas[b] = g.symmetric() * 1.5;
        }
        // The wrist 0.3–0.7 m in front of the camera, within ±5 cm of the optical axis.
        let wrist = model.forward(&p).joints[0];
        let target = [g.symmetric() * 0.05, g.symmetric() * 0.05, 0.3 + 0.4 * g.uniform()];
        p.trans = [target[0] - wrist[0], target[1] - wrist[1], target[2] - wrist[2]];
        let v = model.forward(&p).vertices;
        let r = rasterize(&cam, &v, faces);
        let exact = reference(&cam, &v, faces, &r).unwrap();
        assert!(r.coverage() > 200, "pose {pose}: the hand covers {} px", r.coverage());
        for k in 0..r.triangle.len() {
            let (ta, tb) = (r.triangle[k], exact.triangle[k]);
            let near_edge = |t: u32, b: &[f64; 3]| t != NONE && b.iter().any(|&x| x < EDGE);
            if near_edge(ta, &r.bary[k]) || near_edge(tb, &exact.bary[k]) {
                edge_pixels += 1;
                continue;
            }
            assert_eq!(ta, tb, "pose {pose}, pixel ({}, {}): raster {ta}, ray {tb}", r.x0 + k % r.width, r.y0 + k / r.width);
            if ta == NONE {
                continue;
            }
            compared += 1;
            for j in 0..3 {
                let d = (r.bary[k][j] - exact.bary[k][j]).abs();
                worst_bary = worst_bary.max(d);
                assert!(d < 1e-6, "pose {pose}: barycentric {j} differs by {d:e}");
            }
            assert!((r.depth[k] - exact.depth[k]).abs() < 1e-9);
        }
    }
    eprintln!("{compared} covered pixels compared, {edge_pixels} edge pixels skipped, worst barycentric difference {worst_bary:.2e}");
    assert!(edge_pixels * 100 < compared, "edge pixels must be rare: {edge_pixels} of {compared}");
}
