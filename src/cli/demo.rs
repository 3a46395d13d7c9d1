//! `evhandfit demo`: the built-in hand in a few poses — forward kinematics, the full Jacobian,
//! timings, and a picture (`--out`, PNG).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use evhandfit::preview::{render_mesh, RgbImage, View};
use hand_model::{builtin, HandJacobian, HandModel, HandOutput, HandParams, KeypointOrder, NUM_POSE};
use nalgebra::Vector3;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Picture of the poses (PNG).
    #[arg(long, default_value = "demo_hand.png")]
    pub out: PathBuf,
    /// Size of each view (px).
    #[arg(long, default_value_t = 320)]
    pub size: usize,
}

/// Named demo poses as full (not offset) axis-angle poses, MANO joint order 1..15.
pub fn demo_poses() -> Vec<(&'static str, [f64; NUM_POSE])> {
    let finger_joints = [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]];
    // finger_joints is in chain order (index, middle, pinky, ring), as the axes are.
    let axes = builtin::finger_flexion_axes();
    let flex = |amount: [f64; 3], fingers: &[usize]| {
        let mut p = [0.0; NUM_POSE];
        for &f in fingers {
            for (k, &j) in finger_joints[f].iter().enumerate() {
                for a in 0..3 {
                    p[3 * (j - 1) + a] = amount[k] * axes[f][a];
                }
            }
        }
        p
    };
    let mut fist = flex([1.45, 1.7, 1.0], &[0, 1, 2, 3]);
    // Thumb folded over the fingers: about its flexion axis ≈ (0.77, 0, 0.64).
    for (j, t) in [(13, 0.35), (14, 0.6), (15, 0.7)] {
        for (a, x) in [0.769, 0.0, 0.639].iter().enumerate() {
            fist[3 * (j - 1) + a] = t * x;
        }
    }
    let mut point = fist;
    point[..9].copy_from_slice(&[0.0; 9]);
    let mut spread = [0.0; NUM_POSE];
    // Abduction about the palm normal (y): index towards +z, ring and pinky towards −z.
    for (f, a) in [(0usize, 0.3), (2, -0.45), (3, -0.22)] {
        spread[3 * (finger_joints[f][0] - 1) + 1] = a;
    }
    let mut relaxed = [0.0; NUM_POSE];
    if let Ok(m) = builtin::load() {
        relaxed = m.hands_mean;
    }
    vec![("flat", [0.0; NUM_POSE]), ("relaxed (mean)", relaxed), ("spread", spread), ("point", point), ("fist", fist)]
}

/// Views per picture row.
const VIEWS: usize = 3;

/// Dorsal, palmar and side views of the posed hand, side by side.
pub fn render_views(model: &HandModel, p: &HandParams, size: usize) -> Result<RgbImage> {
    let out = model.forward(p);
    let mut img = RgbImage::new(VIEWS * size, size, [255, 255, 255]);
    // Dorsal (from +y, fingers up), palmar (from −y) and thumb-side (from +z) views.
    let views = [(Vector3::y(), -Vector3::x()), (-Vector3::y(), -Vector3::x()), (Vector3::new(0.3, -0.35, 1.0), -Vector3::x())];
    for (i, (from, up)) in views.iter().enumerate() {
        let view = View::framing(&out.vertices, *from, *up, size);
        let tile = render_mesh(&out.vertices, &model.faces, &view, size, size)?;
        img.blit(&tile, i * size, 0);
    }
    Ok(img)
}

fn full_to_offsets(model: &HandModel, full: &[f64; NUM_POSE]) -> HandParams {
    let mut p = HandParams::zeros();
    for i in 0..NUM_POSE {
        p.pose[i] = full[i] - if model.flat_hand_mean { 0.0 } else { model.hands_mean[i] };
    }
    p
}

pub fn run(a: &DemoArgs) -> Result<()> {
    let model = builtin::load().context("loading the built-in hand")?;
    println!("built-in hand: {} vertices, {} faces, fingertips {:?}", model.n_vertices, model.faces.len(), model.fingertip_ids);
    let poses = demo_poses();
    let mut sheet = RgbImage::new(VIEWS * a.size, a.size * poses.len(), [255, 255, 255]);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    for (row, (name, full)) in poses.iter().enumerate() {
        let p = full_to_offsets(&model, full);
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps {
            model.forward_with_jacobian_into(&p, &mut out, &mut jac);
        }
        let us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
        let kp = out.keypoints(KeypointOrder::OpenPose);
        let span = (Vector3::from(kp[12]) - Vector3::from(kp[0])).norm() * 1000.0;
        println!("{name:>15}: wrist→middle tip {span:6.1} mm, forward + 61-column Jacobian {us:7.1} µs");
        let tile = render_views(&model, &p, a.size)?;
        sheet.blit(&tile, 0, row * a.size);
    }
    sheet.write_png(&a.out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
