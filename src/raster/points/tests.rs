//! Tests of the rasterisers: against parry3d's ray casting, the point raster against the dense
//! one, the AVX2 groups against the portable ones.

use super::*;
use crate::camera::Distortion;

fn cam() -> Camera {
    Camera::new(300.0, 300.0, 20.0, 15.0, 40, 30, Distortion::default()).unwrap()
}

/// A square of two triangles in front of another one: the nearer wins, barycentrics
/// reproduce the 3-D point and its depth.
#[test]
fn nearer_triangles_win_and_barycentrics_reproduce_the_point() {
    let v = [[-0.05, -0.05, 1.0], [0.05, -0.05, 1.0], [0.0, 0.05, 1.0], [-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.0, 0.05, 0.7]];
    let f = [[0, 1, 2], [3, 4, 5]];
    let r = rasterize(&cam(), &v, &f, Sides::Both);
    let (t, b, z) = r.at(20, 15).unwrap();
    assert_eq!(t, 1);
    let p: Vec<f64> = (0..3).map(|d| b[0] * v[3][d] + b[1] * v[4][d] + b[2] * v[5][d]).collect();
    assert!((p[2] - z).abs() < 1e-12);
    // The ray through the pixel centre passes through p.
    assert!((p[0] / p[2] * 300.0 + 20.0 - 20.0).abs() < 1e-9 && (p[1] / p[2] * 300.0 + 15.0 - 15.0).abs() < 1e-9);
    assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let reference = reference(&cam(), &v, &f, Sides::Both, &r).unwrap();
    assert_eq!(reference[(15 - r.y0) * r.width + (20 - r.x0)].unwrap().0, 1);
}

/// Both triangles above turn their outward normal (b − a) × (c − a) away from the camera:
/// a front-face raster sees neither, and once the far one is turned round, only it.
#[test]
fn a_front_face_raster_drops_the_triangles_facing_away() {
    let v = [[-0.05, -0.05, 1.0], [0.05, -0.05, 1.0], [0.0, 0.05, 1.0], [-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.0, 0.05, 0.7]];
    assert_eq!(rasterize(&cam(), &v, &[[0, 1, 2], [3, 4, 5]], Sides::Front).coverage(), 0);
    let f = [[0, 2, 1], [3, 4, 5]];
    let (front, both) = (rasterize(&cam(), &v, &f, Sides::Front), rasterize(&cam(), &v, &f, Sides::Both));
    assert_eq!((front.at(20, 15).unwrap().0, both.at(20, 15).unwrap().0), (0, 1));
    let reference = reference(&cam(), &v, &f, Sides::Front, &front).unwrap();
    assert_eq!(reference[(15 - front.y0) * front.width + (20 - front.x0)].unwrap().0, 0);
    assert!(front.covered().all(|(_, _, t, _)| t == 0));
}

/// The point rasteriser gives the dense one's triangle, barycentrics and depth bit for bit
/// at every pixel of random sets (on and off the hand, duplicates and out-of-image indices
/// given), for both [`Sides`], and a pixel set finds each of its pixels' slots. The front
/// faces' raster equals both sides' at every pixel whose hit faces the camera, and is
/// uncovered or farther elsewhere.
#[test]
fn the_point_raster_equals_the_dense_raster_at_its_pixels() {
    for sides in [Sides::Both, Sides::Front] {
        point_raster_equals_dense_raster(sides);
    }
}

fn point_raster_equals_dense_raster(sides: Sides) {
    let model = hand_model::builtin::load().unwrap();
    let cam = Camera::new(320.0, 320.0, 173.0, 130.0, 346, 260, Distortion::default()).unwrap();
    let mut g = hand_model::testing::XorShift::new(5);
    let mut out = PointRaster::default();
    for (trial, dist) in [0.3, 0.5, 0.7].into_iter().enumerate() {
        let mut p = hand_model::HandParams::zeros();
        p.global_orient = [g.symmetric(), g.symmetric(), g.symmetric()];
        (0..45).for_each(|i| p.pose[i] = 0.3 * g.symmetric());
        let wrist = model.forward(&p).joints[0];
        p.trans = [-wrist[0], -wrist[1], dist - wrist[2]];
        let v = model.forward(&p).vertices;
        let dense = rasterize(&cam, &v, &model.faces, sides);
        let both = rasterize(&cam, &v, &model.faces, Sides::Both);
        let facing = |t: u32| {
            let [a, b, c] = model.faces[t as usize].map(|i| v[i as usize]);
            let (e1, e2) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
            let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
            a[0] * n[0] + a[1] * n[1] + a[2] * n[2] < 0.0
        };
        // Pixels where both sides' raster sees a back face: those the front faces' raster
        // leaves uncovered.
        let (mut back, mut uncovered) = (0, 0);
        for (x, y, t, _) in both.covered() {
            let (hit, seen) = (both.at(x, y), dense.at(x, y));
            if sides == Sides::Both || facing(t) {
                assert_eq!(seen, hit, "{sides:?}, trial {trial}, pixel ({x}, {y})");
            } else {
                back += 1;
                uncovered += seen.is_none() as usize;
                assert!(seen.is_none_or(|s| facing(s.0) && s.2 > hit.unwrap().2), "trial {trial}, pixel ({x}, {y})");
            }
        }
        assert!(dense.covered().all(|(_, _, t, _)| sides == Sides::Both || facing(t)));
        assert_eq!(dense.coverage() + uncovered, both.coverage(), "{sides:?}, trial {trial}");
        if sides == Sides::Front {
            eprintln!("trial {trial}: {back} of {} covered pixels see a back face, {uncovered} left uncovered", both.coverage());
        }
        let n = 346 * 260;
        let mut pixels: Vec<u32> = (0..4000).map(|_| (g.uniform() * n as f64) as u32).collect();
        // Duplicates and out-of-image indices are dropped.
        pixels.extend_from_slice(&[pixels[0], pixels[1], n as u32, n as u32 + 7]);
        let set = PixelSet::new(346, 260, &pixels);
        assert!(set.pixels().windows(2).all(|w| w[0] < w[1]) && set.pixels().len() < 4000);
        rasterize_at_into(&cam, &v, &model.faces, sides, &set, &mut out);
        // The sparse set culls triangles with its summed-area table; the same set without
        // it (rebuilt: row by row) rasterises the same.
        let mut by_rows = set.clone();
        by_rows.rebuild(346, 260, &pixels);
        assert!(!set.area.is_empty() && by_rows.area.is_empty() && by_rows.pixels() == set.pixels());
        let mut rows_out = PointRaster::default();
        rasterize_at_into(&cam, &v, &model.faces, sides, &by_rows, &mut rows_out);
        assert!((0..set.pixels().len()).all(|i| rows_out.hit(i) == out.hit(i)), "trial {trial}");
        let mut covered = 0;
        for (i, &k) in set.pixels().iter().enumerate() {
            assert_eq!(set.slot(k), Some(i));
            let want = dense.at(k as usize % 346, k as usize / 346);
            assert_eq!(out.hit(i), want, "trial {trial}, pixel {k}");
            covered += want.is_some() as usize;
        }
        assert!(covered > 50, "trial {trial}: {covered} covered pixels in the set");
        assert_eq!(out.coverage(), covered);
        // The covered list holds exactly the slots with a hit, ascending, with their hits.
        let listed: Vec<usize> = (0..set.pixels().len()).filter(|&i| out.hit(i).is_some()).collect();
        assert_eq!(out.covered().iter().map(|&i| i as usize).collect::<Vec<_>>(), listed, "trial {trial}");
        assert!(listed.iter().all(|&i| out.hit(i) == Some(out.covered_hit(i))), "trial {trial}");
        // The raster reused for another mesh at the same set (which empties only the slots
        // the last scan covered) equals a fresh one.
        let moved: Vec<[f64; 3]> = v.iter().map(|p| [p[0] + 0.01, p[1] - 0.006, p[2] + 0.02]).collect();
        let (mut reused, mut fresh) = (out.clone(), PointRaster::default());
        rasterize_at_into(&cam, &moved, &model.faces, sides, &set, &mut reused);
        rasterize_at_into(&cam, &moved, &model.faces, sides, &set, &mut fresh);
        assert!((0..set.pixels().len()).all(|i| reused.hit(i) == fresh.hit(i)), "trial {trial}");
        assert_eq!(reused.covered(), fresh.covered(), "trial {trial}");
        assert!(reused.covered() != out.covered(), "trial {trial}: the moved mesh covers the same slots");
        // Every pixel of the image: rows of many set pixels, several groups per triangle
        // row; the baseline build's groups rasterise the same as the dispatched ones.
        let all: Vec<u32> = (0..n as u32).collect();
        let full = PixelSet::new(346, 260, &all);
        for simd in [false, hand_model::cpu::has_avx2()] {
            let mut full_out = PointRaster::default();
            rasterize_at_with(&cam, &v, &model.faces, sides, &full, &mut full_out, simd);
            assert!((0..n).all(|k| full_out.hit(k) == dense.at(k % 346, k / 346)), "trial {trial}, simd {simd}");
            assert_eq!(full_out.coverage(), dense.coverage(), "trial {trial}, simd {simd}");
            let mut set_out = PointRaster::default();
            rasterize_at_with(&cam, &v, &model.faces, sides, &set, &mut set_out, simd);
            assert!((0..set.pixels().len()).all(|i| set_out.hit(i) == out.hit(i)), "trial {trial}, simd {simd}");
        }
        assert_eq!(set.slot(n as u32 + 7), None);
        // Walking the slots gives the lookups' answers, in ascending order (every pixel of
        // the image, in and out of the set) and out of it (from the end backwards, and a
        // pixel repeated).
        let mut cursor = 0;
        assert!((0..n as u32 + 3).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
        let mut cursor = 0;
        assert!((0..n as u32).rev().step_by(13).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
        let mut cursor = 0;
        assert!(set.pixels().iter().flat_map(|&k| [k, k, k / 2]).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
        // A small clustered set (the vertices' own pixels, as the edge term's visibility
        // reads them): its table covers only its bounding box.
        let at_vertices: Vec<u32> = v
            .iter()
            .map(|x| cam.pinhole_project(x))
            .filter(|q| q[0] >= 0.0 && q[1] >= 0.0 && q[0] < 345.5 && q[1] < 259.5)
            .map(|q| q[1].round() as u32 * 346 + q[0].round() as u32)
            .collect();
        let small = PixelSet::new(346, 260, &at_vertices);
        // Rebuilt in the buffers of a larger set it holds the same pixels and rasterises
        // the same.
        let mut reused = set.clone();
        reused.rebuild(346, 260, &at_vertices);
        assert_eq!(reused.pixels(), small.pixels());
        let mut again = PointRaster::default();
        rasterize_at_into(&cam, &v, &model.faces, sides, &reused, &mut again);
        rasterize_at_into(&cam, &v, &model.faces, sides, &small, &mut out);
        assert!(small.pixels().len() > 100);
        for (i, &k) in small.pixels().iter().enumerate() {
            assert_eq!(small.slot(k), Some(i));
            assert_eq!(out.hit(i), dense.at(k as usize % 346, k as usize / 346), "trial {trial}, vertex pixel {k}");
            assert_eq!(again.hit(i), out.hit(i));
        }
        // Pixels outside its box, or in it but not in the set, have no slot.
        assert_eq!(small.slot(0), None);
        // Rebuilt from nothing inside the image: empty, and rasterises nothing.
        reused.rebuild(346, 260, &[n as u32, n as u32 + 1]);
        assert!(reused.pixels().is_empty() && reused.slot(0).is_none());
        rasterize_at_into(&cam, &v, &model.faces, sides, &reused, &mut again);
        assert_eq!(again.coverage(), 0);
        assert!((0..n as u32).filter(|k| !small.pixels().contains(k)).step_by(97).all(|k| small.slot(k).is_none()));
    }
}

#[test]
fn meshes_behind_the_camera_or_outside_the_image_cover_nothing() {
    let f = [[0u32, 1, 2]];
    let behind = [[-0.05, -0.05, -1.0], [0.05, -0.05, -1.0], [0.0, 0.05, -1.0]];
    assert_eq!(rasterize(&cam(), &behind, &f, Sides::Both).coverage(), 0);
    let aside = [[5.0, 5.0, 1.0], [5.1, 5.0, 1.0], [5.0, 5.1, 1.0]];
    assert_eq!(rasterize(&cam(), &aside, &f, Sides::Both).coverage(), 0);
}
