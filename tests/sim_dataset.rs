//! Simulate → write an EvRealHands-style folder → load it with the dataset loader: the events,
//! the frame times and the ground truth come back, and the loaded MANO parameters reproduce the
//! stored 3-D joints through the model.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::dataset::Sequence;
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use hand_model::{builtin, KeypointOrder};

#[test]
fn a_simulated_folder_round_trips_through_the_dataset_loader() {
    let model = builtin::load().unwrap();
    let motion = Motion::new(&model, Gesture::Pinch, 1.0, 0.45, 0.4, 5);
    let sim = simulate(&model, &motion, &SimConfig::default(), 0.4, 5);
    for aedat4 in [false, true] {
        let dir = std::env::temp_dir().join(format!("evhandfit-sim-{}-{aedat4}", std::process::id()));
        evhandfit::dataset::write_simulated(&dir, &model, &sim, &motion, &evhandfit::dataset::FolderStyle { aedat4, ..Default::default() })
            .unwrap();
        let seq = Sequence::load(&dir).unwrap();
        assert_eq!(seq.events().unwrap(), sim.events);
        assert_eq!(seq.frames.len(), sim.annotations.len());
        assert_eq!(seq.frames.len(), 7, "0.4 s at 15 fps: ids 0..=6");
        for (f, a) in seq.frames.iter().zip(&sim.annotations) {
            assert_eq!(f.id, a.id);
            assert_eq!(f.t_us, a.t_us);
            let p = f.params.as_ref().unwrap();
            let (x, y) = (p.to_vec(), a.params.to_vec());
            assert!(x.iter().zip(&y).all(|(u, v)| (u - v).abs() < 1e-12), "frame {}: parameters differ", f.id);
            // Ground-truth joints equal the model's forward output of the loaded parameters.
            let kp = model.forward(p).keypoints(KeypointOrder::OpenPose);
            let gt = f.joints.unwrap();
            for j in 0..21 {
                for c in 0..3 {
                    assert!((kp[j][c] - gt[j][c]).abs() < 1e-12, "frame {} joint {j}: {} vs {}", f.id, kp[j][c], gt[j][c]);
                }
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// The shipped sample (`data/sample_grab`, made by `evhandfit simulate --gesture grab
/// --seconds 1 --seed 1 --out data/sample_grab`) loads, and its ground truth is consistent.
#[test]
fn the_shipped_sample_sequence_loads_with_consistent_ground_truth() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample_grab");
    let seq = Sequence::load(&dir).unwrap();
    let model = builtin::load().unwrap();
    assert_eq!((seq.camera.width, seq.camera.height), (346, 260));
    assert_eq!(seq.frames.len(), 16);
    assert_eq!(seq.motion_type, "grab");
    let ev = seq.events().unwrap();
    assert!(ev.len() > 20_000, "{} events", ev.len());
    for f in &seq.frames {
        let kp = model.forward(f.params.as_ref().unwrap()).keypoints(KeypointOrder::OpenPose);
        let gt = f.joints.unwrap();
        assert!((0..21).all(|j| (0..3).all(|c| (kp[j][c] - gt[j][c]).abs() < 1e-12)));
        // The hand is 0.3–0.7 m away and in front of the camera.
        assert!((0.3..0.7).contains(&gt[0][2]));
    }
}
