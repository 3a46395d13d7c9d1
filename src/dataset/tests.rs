//! `Sequence::load` on folders written by the tests and by the simulator: malformed keys, distortion
//! and left hands, K_new ≠ K, the reference loader's conventions, fast motion, mirrored parameters.

use super::*;

#[test]
fn malformed_annotations_name_the_key() {
    let dir = std::env::temp_dir().join(format!("evhandfit-annot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let s = EventStream::from_columns(vec![5], vec![1], vec![1], vec![true], 346, 260).unwrap();
    eio::write(&dir.join("events.npz"), &s).unwrap();
    let write = |j: &str| std::fs::write(dir.join("annot.json"), j).unwrap();
    write("{");
    assert!(matches!(Sequence::load(&dir), Err(DatasetError::Json { .. })));
    write(r#"{"hand_type": "right"}"#);
    assert!(matches!(Sequence::load(&dir), Err(DatasetError::Missing { key }) if key == "camera_info.event"));
    let cam = r#""camera_info": {"event": {"K": [[300,0,170],[0,300,130],[0,0,1]]}}"#;
    write(&format!(
        r#"{{"hand_type": "right", {cam}, "delta_time": 10, "manos": {{"0": {{"rot": [0,0], "hand_pose": [], "shape": [], "trans": [0,0,0], "root_joint": [0,0,0]}}}}}}"#
    ));
    assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "manos.0.rot"));
    write(&format!(r#"{{"hand_type": "right", {cam}, "delta_time": 10, "3d_joints": {{"3": [[1,2,3]]}}}}"#));
    assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "3d_joints.3"));
    write(&format!(r#"{{"hand_type": "right", {cam}, "delta_time": 10}}"#));
    let seq = Sequence::load(&dir).unwrap();
    assert!(seq.frames.is_empty() && seq.camera.fx == 300.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A folder whose camera has distortion: events come back through the undistortion map
/// (every one inside the K_new image, a few dropped at the border), and a left hand's are
/// mirrored about cx.
#[test]
fn distorted_and_left_hand_folders_are_undistorted_and_mirrored() {
    let dir = std::env::temp_dir().join(format!("evhandfit-annot-dist-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut s = EventStream::new(346, 260);
    for i in 0..2000u32 {
        s.push(i as i64, (i * 7 % 346) as u16, (i * 13 % 260) as u16, i % 2 == 0);
    }
    eio::write(&dir.join("events.npz"), &s).unwrap();
    let cam = r#""camera_info": {"event": {"K_old": [[300,0,173],[0,300,130],[0,0,1]], "K_new": [[280,0,170],[0,280,128],[0,0,1]], "dist": [[-0.3, 0.1, 0.001, -0.002, 0.0]]}}"#;
    for hand in ["right", "left"] {
        std::fs::write(dir.join("annot.json"), format!(r#"{{"hand_type": "{hand}", {cam}, "delta_time": 0}}"#)).unwrap();
        let seq = Sequence::load(&dir).unwrap();
        assert!(!seq.raw_camera.distortion.is_zero() && seq.camera.distortion.is_zero());
        let ev = seq.events().unwrap();
        assert!(ev.len() > 1500 && ev.len() <= 2000, "{} of 2000 kept", ev.len());
        ev.validate().unwrap();
        let un = Undistorter::new(&seq.raw_camera, &seq.camera).unwrap();
        let (x, y) = un.map(s.x[0], s.y[0]).unwrap_or((0, 0));
        if hand == "right" && un.map(s.x[0], s.y[0]).is_some() {
            assert_eq!((ev.x[0], ev.y[0]), (x, y));
        }
        if hand == "left" {
            assert!(seq.is_left());
            let right = Sequence { hand_type: "right".into(), ..seq.clone() }.events().unwrap();
            assert_eq!(ev, right.mirrored_x(seq.camera.cx));
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A simulation written as a left hand through a distorted raw camera with K_new ≠ K reads
/// back as the simulation: K and K_new as written, and the events where the simulator put
/// them in K's image up to the raw sensor's rounding (a few dropped at the border).
#[test]
fn a_simulation_written_with_k_new_distinct_from_k_reads_back_as_simulated() {
    let model = hand_model::builtin::load().unwrap();
    let motion = Motion::new(&model, crate::sim::Gesture::Wave, 1.0, 0.45, 0.3, 5);
    let sim = crate::sim::simulate(&model, &motion, &crate::sim::SimConfig::default(), 0.3, 5);
    let dir = std::env::temp_dir().join(format!("evhandfit-k-new-{}", std::process::id()));
    let c = sim.camera;
    let k_new = davis346_undistorted_camera(&c);
    let style =
        FolderStyle { left: true, raw_camera: Some(davis346_raw_camera(&c)), undistorted_camera: Some(k_new), ..Default::default() };
    write_simulated(&dir, &model, &sim, &motion, &style).unwrap();
    let seq = Sequence::load(&dir).unwrap();
    assert_eq!((seq.camera.fx, seq.camera.cx, seq.camera.cy), (c.fx, c.cx, c.cy));
    assert_eq!((seq.undistorted_camera.fx, seq.undistorted_camera.cx), (k_new.fx, k_new.cx));
    let ev = seq.events().unwrap();
    // One reading of the file gives the same sequence and events.
    let (again, events) = Sequence::load_with_events(&dir).unwrap();
    assert_eq!((again.frames.len(), again.backward_steps, &events), (seq.frames.len(), seq.backward_steps, &ev));
    let n = sim.events.len();
    assert!(ev.len() <= n && ev.len() * 100 >= n * 98, "{} of {n} kept", ev.len());
    // The loaded events are the simulated ones in order, less those dropped at the border:
    // pair them by time and polarity within 2 px, then measure how far each loaded position
    // (pixel + sub-pixel offset) is from its simulated pixel.
    assert!(!ev.sub.is_empty(), "sub-pixel positions kept");
    let (mut j, mut paired, mut sum, mut worst) = (0, 0, 0.0f64, 0.0f64);
    for i in 0..ev.len() {
        let pos = [ev.x[i] as f64 + ev.sub[i][0] as f64, ev.y[i] as f64 + ev.sub[i][1] as f64];
        let err = |j: usize| (pos[0] - sim.events.x[j] as f64).abs().max((pos[1] - sim.events.y[j] as f64).abs());
        while j < n && ((sim.events.t[j], sim.events.p[j]) != (ev.t[i], ev.p[i]) || err(j) > 2.0) {
            j += 1;
        }
        if j == n {
            break;
        }
        (paired, sum, worst) = (paired + 1, sum + err(j), worst.max(err(j)));
        j += 1;
    }
    let mean = sum / paired as f64;
    eprintln!("{paired} of {} paired: position error mean {mean:.3} px, worst {worst:.3} px", ev.len());
    // Half a raw pixel is 0.47 K_new pixels at the centre, more towards the corners where the
    // barrel distortion magnifies; positions rounded to pixels would be 1 px off in places.
    assert!(paired == ev.len() && mean < 0.4 && worst < 0.7, "{paired} paired, mean {mean}, worst {worst}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The reference loader's conventions on one folder: an AEDAT4 file with backward time
/// steps (sorted, counted, time zero at the earliest event), K ≠ K_new (undistortion onto
/// K_new, projection and mirroring with K), 14 distortion coefficients, a left hand with
/// `manos_flip` (read as it is, not mirrored), and ground truth where `manos_flip` and
/// `3d_joints` overlap.
#[test]
fn folders_load_as_the_reference_loader_loads_them() {
    let dir = std::env::temp_dir().join(format!("evhandfit-annot-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Times 1000 + 10·i with every 50th event moved 25 µs back: 39 backward steps.
    let mut s = EventStream::new(346, 260);
    for i in 0..2000u32 {
        let t = 1000 + 10 * i as i64 - if i % 50 == 49 { 25 } else { 0 };
        s.push(t, (i * 7 % 346) as u16, (i * 13 % 260) as u16, i % 2 == 0);
    }
    // The earliest event is the second in the file: one more backward step.
    s.t[1] = 995;
    let steps = (1..s.len()).filter(|&i| s.t[i] < s.t[i - 1]).count();
    assert_eq!(steps, 41);
    eio::write(&dir.join("event.aedat4"), &s).unwrap();
    let mano = |x: f64| json!({ "rot": [0.1 + x, -0.2, 0.3], "hand_pose": vec![x; 45], "shape": vec![0.0; 10], "trans": [x, 0.01, 0.5], "root_joint": [0.0, 0.0, 0.0] });
    let joints = |x: f64| json!((0..21).map(|j| [x + j as f64, 2.0, 500.0]).collect::<Vec<_>>());
    let dist: Vec<f64> = vec![-0.3, 0.1, 0.001, -0.002, 0.0, 0.0, 0.0, 0.0, 1e-3, 0.0, -1e-3, 0.0, 0.0, 0.0];
    let annot = |hand: &str, dist: &[f64]| {
        json!({
            "hand_type": hand, "scene": "flash", "gesture_type": "random", "motion_type": "normal", "delta_time": 100.0,
            "camera_info": { "event": {
                "K": [[290.0, 0.0, 171.0], [0.0, 290.0, 129.0], [0.0, 0.0, 1.0]],
                "K_old": [[300.0, 0.0, 173.0], [0.0, 300.0, 130.0], [0.0, 0.0, 1.0]],
                "K_new": [[280.0, 0.0, 170.0], [0.0, 280.0, 128.0], [0.0, 0.0, 1.0]],
                "dist": dist, "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
            "manos": { "0": mano(0.01), "1": mano(0.02), "2": mano(0.03) },
            "manos_flip": { "1": mano(0.05), "2": mano(0.06), "4": mano(0.07) },
            "3d_joints": { "0": joints(0.0), "2": joints(1.0), "3": joints(2.0), "4": joints(3.0) },
        })
    };
    let write = |v: &Value| std::fs::write(dir.join("annot.json"), v.to_string()).unwrap();
    write(&annot("left", &dist));
    let seq = Sequence::load(&dir).unwrap();
    assert_eq!(seq.backward_steps, steps);
    assert_eq!((seq.camera.fx, seq.camera.cx), (290.0, 171.0), "K projects");
    assert_eq!((seq.undistorted_camera.fx, seq.undistorted_camera.cx), (280.0, 170.0), "K_new is the undistortion's target");
    assert_eq!((seq.raw_camera.distortion.s1, seq.raw_camera.distortion.s3), (1e-3, -1e-3));
    assert_eq!((seq.gesture_type.as_str(), seq.scene.as_str()), ("random", "flash"));
    assert_eq!(seq.left_source, "manos_flip");
    // Ground truth where `manos_flip` and `3d_joints` overlap: 2 and 4 (not 0, 1, 3).
    assert_eq!(seq.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![2, 4]);
    let i = Matrix3::identity();
    let flip4 = mano_to_camera(&mano(0.07), "m", &i, &Vector3::zeros()).unwrap();
    assert_eq!(seq.frames[1].params, Some(flip4), "manos_flip is read as it is");
    assert_eq!(seq.frames[1].joints.unwrap()[5], [-0.008, 0.002, 0.5], "3d_joints mirrored x ← −x, mm → m");
    // Time zero at the earliest event (995 µs), not the first in the file.
    assert_eq!(seq.frames[0].t_us, 995 + (100.0 + 2.0 * 1e6 / ANNOTATION_FPS).round() as i64);
    let ev = seq.events().unwrap();
    ev.validate().unwrap();
    // The same folder as a right hand: the undistorted events, unmirrored; mirrored about K's cx.
    write(&annot("right", &dist));
    let right = Sequence::load(&dir).unwrap();
    assert_eq!(right.left_source, "");
    assert_eq!(ev, right.events().unwrap().mirrored_x(171.0));
    let mut sorted = s.clone();
    sorted.sort_stable();
    assert_eq!(
        right.events().unwrap(),
        Undistorter::new(&right.raw_camera, &right.undistorted_camera).unwrap().apply(&sorted, &right.undistorted_camera)
    );
    // A left hand without `manos_flip` has its `manos` mirrored.
    let mut v = annot("left", &dist);
    v.as_object_mut().unwrap().remove("manos_flip");
    write(&v);
    let mirrored = Sequence::load(&dir).unwrap();
    assert_eq!(mirrored.left_source, "manos, mirrored");
    assert_eq!(mirrored.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![0, 2]);
    let m2 = mano_to_camera(&mano(0.03), "m", &i, &Vector3::zeros()).unwrap();
    assert_eq!(mirrored.frames[1].params, Some(mirror_camera_params(&m2)));
    // 13 coefficients are no OpenCV model.
    write(&annot("right", &dist[..13]));
    assert!(
        matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, what }) if key == "camera_info.event.dist" && what.contains("13 coefficients"))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A fast-motion folder: no 3-D ground truth; its frames are `annotf.json`'s 2-D joints
/// (21 of them, also in its `3d_joints`; `[]` is unannotated), mirrored x ← width − x for a
/// left hand, with `annotf.json`'s K as the evaluation camera.
#[test]
fn fast_motion_folders_are_scored_in_2d_from_annotf() {
    let dir = std::env::temp_dir().join(format!("evhandfit-annot-fast-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let s = EventStream::from_columns(vec![500, 600], vec![1, 2], vec![1, 2], vec![true, false], 346, 260).unwrap();
    eio::write(&dir.join("events.npz"), &s).unwrap();
    let cam = json!({ "event": { "K": [[300.0, 0.0, 170.0], [0.0, 300.0, 130.0], [0.0, 0.0, 1.0]] } });
    let mano = json!({ "rot": [0.1, 0.0, 0.0], "hand_pose": vec![0.0; 45], "shape": vec![0.0; 10], "trans": [0.0, 0.0, 0.5], "root_joint": [0.0, 0.0, 0.0] });
    let j2 = |x: f64| json!((0..21).map(|j| [x + j as f64, 40.0]).collect::<Vec<_>>());
    let j3 = json!((0..21).map(|j| [j as f64, 0.0, 500.0]).collect::<Vec<_>>());
    std::fs::write(
        dir.join("annot.json"),
        json!({ "hand_type": "left", "motion_type": "fast", "delta_time": 0.0, "camera_info": cam, "manos": { "0": mano }, "3d_joints": { "0": j3 } }).to_string(),
    )
    .unwrap();
    let seq = Sequence::load(&dir).unwrap();
    assert!(seq.frames.is_empty() && seq.fast_camera.is_none(), "no annotf.json: no ground truth for a fast sequence");
    let annotf = json!({
        "hand_type": "left",
        "camera_info": { "event": { "K": [[310.0, 0.0, 171.0], [0.0, 310.0, 129.0], [0.0, 0.0, 1.0]], "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
        "2d_joints": { "event": { "3": j2(10.0), "5": [], "7": j2(20.0), "9": j2(30.0) } },
        "3d_joints": { "3": j3, "5": j3, "9": j3 },
    });
    std::fs::write(dir.join("annotf.json"), annotf.to_string()).unwrap();
    let seq = Sequence::load(&dir).unwrap();
    assert_eq!(seq.fast_camera.map(|c| c.fx), Some(310.0));
    assert_eq!(seq.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![3, 9], "5 is unannotated, 7 has no 3-D joints");
    let f = &seq.frames[0];
    assert!(f.params.is_none() && f.joints.is_none());
    assert_eq!(f.joints_2d.unwrap()[2], [346.0 - 12.0, 40.0]);
    assert_eq!(f.t_us, 500 + (3.0 * 1e6 / ANNOTATION_FPS).round() as i64);
    let mut bad = annotf.clone();
    bad["2d_joints"]["event"]["3"] = json!([[1.0, 2.0]]);
    std::fs::write(dir.join("annotf.json"), bad.to_string()).unwrap();
    assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "annotf.json 2d_joints.event.3"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Mirroring camera-frame parameters of a hand equals mirroring its geometry (x ← −x), for
/// the built-in hand and its exact mirror image.
#[test]
fn mirrored_parameters_give_the_mirrored_hand() {
    let right = hand_model::builtin::load().unwrap();
    let left = right.mirrored();
    let mut p = HandParams::zeros();
    p.global_orient = [0.3, -1.2, 0.5];
    p.trans = [0.05, -0.02, 0.5];
    p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.03 * (i % 7) as f64 - 0.1);
    p.betas[0] = 0.7;
    let l = left.forward(&p);
    let r = right.forward(&mirror_camera_params(&p));
    for (a, b) in l.vertices.iter().zip(&r.vertices) {
        assert!((a[0] + b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12 && (a[2] - b[2]).abs() < 1e-12);
    }
}
