//! Tests of the mesh flow: cached sample meshes, the flow at a pixel set, the adjoint and the
//! Jacobian against central differences, the flow against the surface point under each pixel.

use super::*;
use crate::sim::{davis346, Gesture, Motion};
use hand_model::testing::XorShift;
use hand_model::testing::{central, central_each};

/// Reusing the held φ₀ mesh across calls gives what a fresh computation gives, and a
/// different model (or camera) is not mistaken for the cached one.
#[test]
fn cached_sample_meshes_equal_fresh_ones() {
    let (model, cam, p0, p1) = setup(0.05);
    let cfg = MeshFlowConfig { samples: crate::interp::samples_reference(), ..MeshFlowConfig::default() };
    let mut mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
    let mut q1 = p1;
    q1.trans[0] += 0.004;
    q1.pose[7] += 0.1;
    mf.compute_into(&model, &cam, &p0, &q1, &cfg);
    let fresh = MeshFlow::compute(&model, &cam, &p0, &q1, &cfg);
    assert_eq!(mf.field(), fresh.field());
    let grad: Vec<[f64; 2]> = (0..fresh.field().flow.len()).map(|i| [(i % 7) as f64 - 3.0, (i % 5) as f64 - 2.0]).collect();
    assert_eq!(mf.adjoint(&model, &grad), fresh.adjoint(&model, &grad));
    // Another model with the same parameters: recomputed (a scaled template).
    let mut other = model.clone();
    other.v_template.iter_mut().for_each(|x| *x *= 1.1);
    other.derive();
    mf.compute_into(&other, &cam, &p0, &q1, &cfg);
    assert_eq!(mf.field(), MeshFlow::compute(&other, &cam, &p0, &q1, &cfg).field());
    let mut cam2 = cam;
    cam2.fx *= 1.2;
    mf.compute_into(&other, &cam2, &p0, &q1, &cfg);
    assert_eq!(mf.field(), MeshFlow::compute(&other, &cam2, &p0, &q1, &cfg).field());
}

/// The flow at a pixel set (point rasters) equals the dense flow at those pixels, and the
/// adjoint of a gradient on them equals the dense adjoint, bit for bit, for three sets in
/// the same buffers; the held φ₀ mesh is not reused across different pixel sets
/// (nor between the dense and point rasters), and the Jacobian rows agree too.
#[test]
fn the_flow_at_a_pixel_set_equals_the_dense_flow_there() {
    let (model, cam, p0, p1) = setup(0.05);
    let cfg = MeshFlowConfig { samples: crate::interp::samples_reference(), ..MeshFlowConfig::default() };
    let dense = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
    let n = dense.field().flow.len();
    let mut g = XorShift::new(17);
    let mut mf = MeshFlow::default();
    for trial in 0..3 {
        let pixels: Vec<u32> = (0..5000).map(|_| (g.uniform() * n as f64) as u32).collect();
        mf.compute_at_into(&model, &cam, (&p0, &p1), &cfg, &pixels);
        let listed: std::collections::HashSet<u32> = pixels.iter().copied().collect();
        let mut covered = 0;
        for k in 0..n {
            let want = if listed.contains(&(k as u32)) { (dense.field().flow[k], dense.field().covered[k]) } else { ([0.0; 2], false) };
            assert!((mf.field().flow[k], mf.field().covered[k]) == want, "trial {trial}, pixel {k}");
            assert_eq!(mf.flow_at(k % cam.width as usize, k / cam.width as usize), want.0, "trial {trial}, pixel {k}");
            covered += (want.1 && listed.contains(&(k as u32))) as usize;
        }
        assert!(covered > 100, "{covered}");
        assert_eq!((mf.flow_at(cam.width as usize, 0), mf.flow_at(0, cam.height as usize)), ([0.0; 2], [0.0; 2]));
        let grad: Vec<[f64; 2]> =
            (0..n).map(|i| if listed.contains(&(i as u32)) { [(i % 7) as f64 - 3.0, (i % 5) as f64 - 2.0] } else { [0.0; 2] }).collect();
        assert_eq!(mf.adjoint(&model, &grad), dense.adjoint(&model, &grad), "trial {trial}");
        // The slots' values are the field's at the set's pixels, and ∂L/∂F handed over per
        // slot (the set's own pixel list, with an outside entry at its end) or per pixel
        // of another ascending list (every other pixel) gives the same adjoint.
        let set = mf.at_set().unwrap();
        for (i, &k) in set.pixels.iter().enumerate() {
            assert_eq!((set.flow[i], set.count[i] > 0), (dense.field().flow[k as usize], dense.field().covered[k as usize]));
        }
        let mut px = set.pixels.to_vec();
        px.push(u32::MAX);
        let per_slot: Vec<[f64; 2]> = px.iter().map(|&k| grad.get(k as usize).copied().unwrap_or([5.0; 2])).collect();
        assert_eq!(mf.adjoint_listed_with(&model, &px, &per_slot, true), dense.adjoint(&model, &grad), "trial {trial}");
        let (half, half_grad): (Vec<u32>, Vec<[f64; 2]>) = px.iter().zip(&per_slot).step_by(2).map(|(&k, &g)| (k, g)).unzip();
        let mut dense_half = vec![[0.0; 2]; n];
        half.iter().zip(&half_grad).filter(|(&k, _)| k != u32::MAX).for_each(|(&k, &g)| dense_half[k as usize] = g);
        assert_eq!(mf.adjoint_listed_with(&model, &half, &half_grad, true), dense.adjoint(&model, &dense_half), "trial {trial}");
        let some: Vec<u32> = pixels.iter().copied().filter(|&k| dense.field().covered[k as usize]).take(20).collect();
        assert_eq!(mf.jacobian_phi1(&model, &some), dense.jacobian_phi1(&model, &some));
    }
    // Back to the dense flow in the same buffers.
    mf.compute_into(&model, &cam, &p0, &p1, &cfg);
    let differ = (0..n).find(|&k| (mf.field().flow[k], mf.field().covered[k]) != (dense.field().flow[k], dense.field().covered[k]));
    assert_eq!(differ, None, "{:?}", differ.map(|k| (mf.field().flow[k], dense.field().flow[k])));
}

fn setup(gap_s: f64) -> (HandModel, Camera, HandParams, HandParams) {
    let model = hand_model::builtin::load().unwrap();
    let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.4, 1.0, 3);
    (model.clone(), davis346(), motion.params_at(0.3), motion.params_at(0.3 + gap_s))
}

/// The adjoint is the exact derivative of the frozen-raster flow: a random linear functional
/// L = Σ_x G(x)·F(x), central differences (h = 1e-6) in random directions of φ₀ and φ₁ and along
/// single coordinates. Bound: 1e-6 relative to |∂L/∂φ|.
#[test]
fn adjoint_matches_central_differences_of_the_frozen_flow() {
    let (model, cam, p0, p1) = setup(0.0667);
    let cfg = MeshFlowConfig::default();
    let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
    assert!(mf.field().covered.iter().filter(|&&c| c).count() > 1000);
    let mut g = XorShift::new(5);
    let grad: Vec<[f64; 2]> = (0..mf.field().flow.len()).map(|_| [g.symmetric(), g.symmetric()]).collect();
    let functional = |f: &FlowField| f.flow.iter().zip(&grad).map(|(a, b)| a[0] * b[0] + a[1] * b[1]).sum::<f64>();
    // The frozen flow at the same parameters is the flow itself.
    assert!((functional(&mf.frozen(&model, &p0, &p1, &cfg)) - functional(mf.field())).abs() < 1e-9);
    let (g0, g1) = mf.adjoint(&model, &grad);
    let scale = g0.iter().chain(&g1).fold(0.0f64, |m, x| m.max(x.abs()));
    const H: f64 = 1e-6;
    let mut worst = 0.0f64;
    for trial in 0..12 {
        let dir: Vec<f64> = (0..2 * NUM_PARAMS)
            .map(|i| {
                if trial < 10 {
                    g.symmetric()
                } else if i == (trial - 10) * 61 + 20 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        let shifted = |s: f64| {
            let a: Vec<f64> = p0.to_vec().iter().zip(&dir[..NUM_PARAMS]).map(|(x, d)| x + s * d).collect();
            let b: Vec<f64> = p1.to_vec().iter().zip(&dir[NUM_PARAMS..]).map(|(x, d)| x + s * d).collect();
            functional(&mf.frozen(&model, &HandParams::try_from_slice(&a).unwrap(), &HandParams::try_from_slice(&b).unwrap(), &cfg))
        };
        let fd = central(shifted, H);
        let an: f64 = g0.iter().chain(&g1).zip(&dir).map(|(a, b)| a * b).sum();
        let err = (fd - an).abs() / scale;
        worst = worst.max(err);
        assert!(err < 1e-6, "trial {trial}: analytic {an} fd {fd}");
    }
    eprintln!("mesh-flow adjoint: worst error {worst:.2e} relative to max |∂L/∂φ| = {scale:.3e}");
}

/// For a small motion, the mesh flow at a pixel is the image motion of the surface point the
/// camera sees there: track the point under each pixel (its triangle and barycentrics at c = 0)
/// to c = 1 and compare displacements.
/// ∂F(x)/∂φ₁ against central differences of the frozen flow (h = 1e-6) at 200 covered
/// pixels, in 6 random directions of φ₁. Bound: 1e-6 relative to the largest entry.
#[test]
fn phi1_jacobian_matches_central_differences_of_the_frozen_flow() {
    let (model, cam, p0, p1) = setup(0.0667);
    let cfg = MeshFlowConfig::default();
    let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
    let pixels: Vec<u32> = mf.field().covered.iter().enumerate().filter(|(_, &c)| c).map(|(k, _)| k as u32).step_by(7).take(200).collect();
    assert_eq!(pixels.len(), 200);
    let jac = mf.jacobian_phi1(&model, &pixels);
    let scale = jac.iter().flatten().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(scale > 0.0);
    let mut g = XorShift::new(11);
    const H: f64 = 1e-6;
    let mut worst = 0.0f64;
    for _ in 0..6 {
        let dir: Vec<f64> = (0..NUM_PARAMS).map(|_| g.symmetric()).collect();
        let shifted = |s: f64| {
            let mut v = p1.to_vec();
            v.iter_mut().zip(&dir).for_each(|(x, d)| *x += s * d);
            mf.frozen(&model, &p0, &HandParams::try_from_slice(&v).unwrap(), &cfg)
        };
        let fd = central_each(|s| shifted(s).flow.iter().flatten().copied().collect(), H);
        for (j, &p) in jac.iter().zip(&pixels) {
            for a in 0..2 {
                let fd = fd[2 * p as usize + a];
                let an: f64 = (0..NUM_PARAMS).map(|c| j[a][c] * dir[c]).sum();
                worst = worst.max((fd - an).abs() / scale);
            }
        }
    }
    assert!(worst < 1e-6, "worst relative error {worst:e}");
}

#[test]
fn mesh_flow_follows_the_surface_point_under_each_pixel() {
    let (model, cam, p0, p1) = setup(0.01);
    let cfg = MeshFlowConfig::default();
    let mf = MeshFlow::compute(&model, &cam, &p0, &p1, &cfg);
    let v1 = model.forward(&p1).vertices;
    let r0 = mf.raster(0);
    let (mut errs, mut mags) = (vec![], vec![]);
    for (x, y, t, b) in r0.covered() {
        let f = model.faces[t as usize];
        let point1: [f64; 3] = std::array::from_fn(|a| (0..3).map(|j| b[j] * v1[f[j] as usize][a]).sum());
        let u1 = cam.pinhole_project(&point1);
        let d = [u1[0] - x as f64, u1[1] - y as f64];
        let fl = mf.field().at(x, y);
        errs.push(((fl[0] - d[0]).powi(2) + (fl[1] - d[1]).powi(2)).sqrt());
        mags.push((d[0] * d[0] + d[1] * d[1]).sqrt());
    }
    errs.sort_by(f64::total_cmp);
    mags.sort_by(f64::total_cmp);
    let (median_err, median_mag) = (errs[errs.len() / 2], mags[mags.len() / 2]);
    eprintln!("{} pixels: median motion {median_mag:.3} px, median |mesh flow − point motion| {median_err:.4} px", errs.len());
    assert!(median_mag > 0.2, "the test needs visible motion");
    assert!(median_err < 0.05 * median_mag, "median error {median_err} vs motion {median_mag}");
}
