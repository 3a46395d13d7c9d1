//! The rasteriser against parry3d ray casting (the first hit of the ray through each pixel
//! centre) on 200 random hand poses in front of a DAVIS346-like camera, for both sides and
//! for the front faces only (parry casting on the mesh of the faces that face the camera):
//! the same triangle and barycentrics to 1e-6 at every pixel whose hit is not on an edge.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::camera::{Camera, Distortion};
use evhandfit::raster::{rasterize, reference, Sides, NONE};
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
        for sides in [Sides::Both, Sides::Front] {
            let r = rasterize(&cam, &v, faces, sides);
            let exact = reference(&cam, &v, faces, sides, &r).unwrap();
            assert!(r.coverage() > 200, "pose {pose}: the hand covers {} px", r.coverage());
            for (k, exact) in exact.iter().enumerate() {
                let (x, y) = (r.x0 + k % r.width, r.y0 + k / r.width);
                let ours = r.at(x, y);
                let near_edge = |h: &Option<(u32, [f64; 3], f64)>| h.is_some_and(|(_, b, _)| b.iter().any(|&x| x < EDGE));
                if near_edge(&ours) || near_edge(exact) {
                    edge_pixels += 1;
                    continue;
                }
                let tri = |h: &Option<(u32, [f64; 3], f64)>| h.map_or(NONE, |h| h.0);
                assert_eq!(tri(&ours), tri(exact), "{sides:?}, pose {pose}, pixel ({x}, {y}): raster {}, ray {}", tri(&ours), tri(exact));
                let (Some((_, b, z)), Some((_, be, ze))) = (ours, exact) else { continue };
                compared += 1;
                for j in 0..3 {
                    let d = (b[j] - be[j]).abs();
                    worst_bary = worst_bary.max(d);
                    assert!(d < 1e-6, "pose {pose}: barycentric {j} differs by {d:e}");
                }
                assert!((z - ze).abs() < 1e-9);
            }
        }
    }
    eprintln!("{compared} covered pixels compared, {edge_pixels} edge pixels skipped, worst barycentric difference {worst_bary:.2e}");
    assert!(edge_pixels * 100 < compared, "edge pixels must be rare: {edge_pixels} of {compared}");
}
