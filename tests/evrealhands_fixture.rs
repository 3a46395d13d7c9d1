//! The committed EvRealHands fixture folders (`tests/fixtures/evrealhands`) load as EvHandPose's
//! loader loads them — checked against `expected.json`, which `make_expected.py` worked out with
//! iniVation's reader and OpenCV — and `track` and `refine` run on them end to end.
//!
//! `left_distorted/`: a left hand through a distorted lens (14 coefficients, K ≠ K_new), AEDAT4
//! events with backward time steps, `manos_flip` without frame 1 (which `3d_joints` has).
//! `fast_left/`: a fast-motion sequence with `annotf.json` and no 3-D ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::path::{Path, PathBuf};
use std::process::Command;

use evhandfit::dataset::Sequence;
use evhandfit::predictions::{self, Format, Prediction};
use serde_json::Value;

fn folder(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/evrealhands").join(name)
}

fn expected(name: &str) -> Value {
    let v: Value = serde_json::from_slice(&std::fs::read(folder("expected.json")).unwrap()).unwrap();
    v[name].clone()
}

fn int(v: &Value) -> i64 {
    v.as_i64().unwrap()
}

/// The events after loading against the expected count, sums and first events (sorted,
/// undistorted onto K_new, mirrored about K's cx).
fn check_events(seq: &Sequence, e: &Value) {
    assert_eq!(seq.backward_steps as i64, int(&e["backward_steps"]));
    let ev = seq.events().unwrap();
    ev.validate().unwrap();
    assert_eq!(ev.len() as i64, int(&e["events"]));
    let sum = |f: &dyn Fn(usize) -> i64| (0..ev.len()).map(f).sum::<i64>();
    assert_eq!(sum(&|i| ev.t[i]), int(&e["sum_t"]));
    assert_eq!(sum(&|i| ev.x[i] as i64), int(&e["sum_x"]));
    assert_eq!(sum(&|i| ev.y[i] as i64), int(&e["sum_y"]));
    assert_eq!(sum(&|i| ev.p[i] as i64), int(&e["sum_on"]));
    assert_eq!(sum(&|i| i as i64 * ev.x[i] as i64), int(&e["sum_index_x"]), "the order (a stable sort)");
    assert_eq!(sum(&|i| i as i64 * ev.y[i] as i64), int(&e["sum_index_y"]));
    for (i, f) in e["first"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            (ev.t[i], ev.x[i] as i64, ev.y[i] as i64, ev.p[i]),
            (int(&f[0]), int(&f[1]), int(&f[2]), f[3].as_bool().unwrap()),
            "event {i}"
        );
    }
}

#[test]
fn the_left_distorted_folder_loads_as_the_reference_loads_it() {
    let e = expected("left_distorted");
    let seq = Sequence::load(&folder("left_distorted")).unwrap();
    check_events(&seq, &e);
    assert_eq!(seq.camera.fx, e["K"][0][0].as_f64().unwrap(), "K projects");
    assert_eq!(seq.undistorted_camera.fx, e["K_new"][0][0].as_f64().unwrap(), "the events land on K_new's pixels");
    assert_eq!(seq.raw_camera.distortion.to_opencv()[12], 0.002, "all 14 coefficients read");
    assert_eq!(seq.left_source, "manos_flip");
    let ids: Vec<i64> = seq.frames.iter().map(|f| f.id as i64).collect();
    assert_eq!(ids, e["frame_ids"].as_array().unwrap().iter().map(int).collect::<Vec<_>>(), "manos_flip ∩ 3d_joints");
    let times: Vec<i64> = seq.frames.iter().map(|f| f.t_us).collect();
    assert_eq!(times, e["frame_t_us"].as_array().unwrap().iter().map(int).collect::<Vec<_>>(), "time zero at the earliest event");
    let f2 = seq.frames.iter().find(|f| f.id == 2).unwrap();
    let p = f2.params.unwrap();
    let m = &e["frame_2_params"];
    let close = |a: &[f64], b: &Value| a.iter().zip(b.as_array().unwrap()).all(|(x, y)| (x - y.as_f64().unwrap()).abs() < 1e-12);
    assert!(
        close(&p.global_orient, &m["rot"])
            && close(&p.pose, &m["hand_pose"])
            && close(&p.betas, &m["shape"])
            && close(&p.trans, &m["trans"])
    );
    let j = f2.joints.unwrap();
    for (a, b) in j.iter().zip(e["frame_2_joints_m"].as_array().unwrap()) {
        assert!(close(a, b), "{a:?} vs {b}");
    }
}

#[test]
fn the_fast_folder_has_2d_ground_truth_only() {
    let e = expected("fast_left");
    let seq = Sequence::load(&folder("fast_left")).unwrap();
    check_events(&seq, &e);
    assert_eq!(seq.fast_camera.map(|c| c.fx), Some(e["K"][0][0].as_f64().unwrap()));
    let ids: Vec<i64> = seq.frames.iter().map(|f| f.id as i64).collect();
    assert_eq!(ids, e["frame_ids"].as_array().unwrap().iter().map(int).collect::<Vec<_>>());
    assert!(seq.frames.iter().all(|f| f.params.is_none() && f.joints.is_none()));
    let j = seq.frames[0].joints_2d.unwrap();
    for (a, b) in j.iter().zip(e["frame_0_joints_2d"].as_array().unwrap()) {
        assert_eq!(a[0], b[0].as_f64().unwrap());
        assert_eq!(a[1], b[1].as_f64().unwrap());
    }
}

fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// `track` from the ground truth and `refine` of perturbed predictions on the left, distorted
/// folder; `track` from predictions on the fast folder, scored in 2-D.
#[test]
fn track_and_refine_run_on_the_fixture_folders() {
    let root = std::env::temp_dir().join(format!("evhandfit-fixture-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let left = folder("left_distorted");
    let (ok, out, err) = run(&[
        "track",
        "--sequence",
        left.to_str().unwrap(),
        "--out",
        root.join("t").to_str().unwrap(),
        "--max-frames",
        "3",
        "--max-iters",
        "4",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert!(v[0][1]["frames"].as_u64().unwrap() >= 1 && v[0][1]["mpjpe_mm"].as_f64().unwrap().is_finite(), "{out}");

    // Predictions: the ground truth perturbed, by time (the fast folder shares the recording's clock).
    let seq = Sequence::load(&left).unwrap();
    let preds: Vec<Prediction> = seq
        .frames
        .iter()
        .map(|f| Prediction { frame: None, t_us: Some(f.t_us), params: evhandfit::solve::perturb(&f.params.unwrap(), 0.05, f.id as u64) })
        .collect();
    let pred_path = root.join("pred.json");
    std::fs::write(&pred_path, predictions::encode(&preds, Format::Json).unwrap()).unwrap();
    let refined = root.join("refined.json");
    let (ok, _, err) = run(&[
        "refine",
        "--sequence",
        left.to_str().unwrap(),
        "--predictions",
        pred_path.to_str().unwrap(),
        "--out",
        refined.to_str().unwrap(),
        "--max-iters",
        "4",
    ]);
    assert!(ok, "{err}");
    assert_eq!(predictions::read(&refined).unwrap().len(), preds.len());

    let fast = folder("fast_left");
    let (ok, out, err) = run(&[
        "track",
        "--sequence",
        fast.to_str().unwrap(),
        "--out",
        root.join("f").to_str().unwrap(),
        "--init",
        "external",
        "--predictions",
        pred_path.to_str().unwrap(),
        "--max-iters",
        "4",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let s = &v[0][1];
    assert_eq!(s["frames"].as_u64(), Some(0), "no 3-D ground truth: {out}");
    assert!(s["fast_frames"].as_u64().unwrap() >= 1 && s["fast_mpjpe_2d_px"].as_f64().unwrap().is_finite(), "{out}");
    std::fs::remove_dir_all(&root).unwrap();
}
