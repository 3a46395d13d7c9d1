//! The hand model, its Jacobian and its vector–Jacobian product.
//!
//! ```sh
//! cargo run --release --example hand_jacobian                   # the built-in hand
//! cargo run --release --example hand_jacobian -- MANO_RIGHT.pkl # the licensed MANO file
//! ```
//!
//! φ = [trans 3, global_orient 3, pose 45, betas 10] (`HandParams`, metres and axis-angle,
//! `pose` as offsets from `hands_mean`). The forward pass gives the 778 vertices and the 16
//! chain joints; `forward_with_jacobian` also gives ∂v/∂φ for all 61 columns; `vertex_vjp`
//! gives ∂L/∂φ = Σ_i g_iᵀ ∂v_i/∂φ for g = ∂L/∂v without forming the Jacobian (what the
//! objectives use). The example checks both against central differences, as the tests do.
use anyhow::Result;
use hand_model::{HandModel, HandParams, KeypointOrder, LoadOptions, NUM_PARAMS};

fn main() -> Result<()> {
    let model = match std::env::args().nth(1) {
        Some(path) => HandModel::load(std::path::Path::new(&path), &LoadOptions::default())?,
        None => hand_model::builtin::load()?,
    };
    // A pose: the hand 0.4 m in front of the camera, turned, fingers curled a little.
    let mut p = HandParams::zeros();
    p.trans = [0.02, -0.01, 0.4];
    p.global_orient = [0.3, -0.2, 0.1];
    for k in 0..15 {
        p.pose[3 * k + 2] = 0.3; // flexion of each finger joint, radians
    }
    p.betas[0] = 0.5;

    let (out, jac) = model.forward_with_jacobian(&p);
    let tips = out.keypoints(KeypointOrder::OpenPose);
    println!("{} vertices, {} joints; index fingertip at {:.4?} m", out.vertices.len(), out.joints.len(), tips[8]);

    // ∂v/∂φ against central differences, column by column, for one vertex.
    let (i, h) = (tips_vertex(&out), 1e-6);
    let mut worst: f64 = 0.0;
    for c in 0..NUM_PARAMS {
        let shifted = |s: f64| -> Result<[f64; 3]> {
            let mut v = p.to_vec();
            v[c] += s;
            Ok(model.forward(&HandParams::try_from_slice(&v)?).vertices[i])
        };
        let (a, b) = (shifted(h)?, shifted(-h)?);
        for axis in 0..3 {
            let fd = (a[axis] - b[axis]) / (2.0 * h);
            worst = worst.max((fd - jac.vertex_entry(i, axis, c)).abs());
        }
    }
    println!("vertex {i}: largest |∂v/∂φ − central difference| over 61 columns: {worst:.2e}");

    // The VJP of L = ½ Σ |v_i|² (g_i = v_i) equals gᵀJ, without the 1.14 MB Jacobian.
    let g: Vec<[f64; 3]> = out.vertices.clone();
    let vjp = model.vertex_vjp(&p, &g);
    let dense = jac.vertex_vjp(&g);
    let diff = vjp.iter().zip(&dense).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    println!("∂L/∂trans = {:.4?}; VJP against gᵀJ: largest difference {diff:.2e}", &vjp[..3]);

    // In a loop, reuse the buffers: the Jacobian's structural zeros are written only once.
    let (mut o, mut j) = (hand_model::HandOutput::default(), hand_model::HandJacobian::default());
    let t = std::time::Instant::now();
    let n = 1000;
    for _ in 0..n {
        model.forward_with_jacobian_into(std::hint::black_box(&p), &mut o, &mut j);
    }
    println!("forward + full Jacobian: {:.1} µs per call", t.elapsed().as_secs_f64() * 1e6 / n as f64);
    Ok(())
}

/// The index fingertip's vertex id.
fn tips_vertex(out: &hand_model::HandOutput) -> usize {
    out.fingertip_ids[1]
}
