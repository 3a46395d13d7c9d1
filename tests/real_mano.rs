//! Checks against the real, licensed MANO file. Set `EVHANDFIT_MANO=/path/to/MANO_RIGHT.pkl`;
//! without it the test says so and passes (the weights cannot be shipped or fetched).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test and bench scaffolding

use hand_model::builtin::MANO_REST_JOINTS;
use hand_model::model::LoadOptions;
use hand_model::{HandModel, HandParams, KeypointOrder};

#[test]
fn real_mano_right_loads_with_its_rest_skeleton_and_exact_jacobian() {
    let Ok(path) = std::env::var("EVHANDFIT_MANO") else {
        eprintln!("skipped: set EVHANDFIT_MANO to the original MANO_RIGHT.pkl to run this test");
        return;
    };
    let m = HandModel::load(std::path::Path::new(&path), &LoadOptions::default()).expect("MANO file loads");
    assert_eq!((m.n_vertices, m.faces.len()), (778, 1538));
    let j = m.rest_joints();
    for k in 0..16 {
        for c in 0..3 {
            assert!((j[k][c] - MANO_REST_JOINTS[k][c]).abs() < 1e-4, "joint {k}: {:?}", j[k]);
        }
    }
    let phi: Vec<f64> = (0..61).map(|i| ((i * 17 % 7) as f64 - 3.0) * 0.1).collect();
    let p = HandParams::try_from_slice(&phi).unwrap();
    let (_, jac) = m.forward_with_jacobian(&p);
    let jk = jac.keypoints(&m.fingertip_ids, KeypointOrder::Native);
    let mut worst = 0.0f64;
    for col in 0..61 {
        let (mut a, mut b) = (phi.clone(), phi.clone());
        a[col] += 1e-6;
        b[col] -= 1e-6;
        let ka = m.forward(&HandParams::try_from_slice(&a).unwrap()).keypoints(KeypointOrder::Native);
        let kb = m.forward(&HandParams::try_from_slice(&b).unwrap()).keypoints(KeypointOrder::Native);
        for k in 0..21 {
            for c in 0..3 {
                worst = worst.max(((ka[k][c] - kb[k][c]) / 2e-6 - jk[(3 * k + c) * 61 + col]).abs());
            }
        }
    }
    eprintln!("real MANO keypoint Jacobian: max abs error {worst:.2e}");
    assert!(worst < 1e-8);
}
