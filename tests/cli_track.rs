//! The fitting commands end to end on a simulated folder: `fit`, `track` (outputs, refusing to
//! overwrite, resuming an interrupted run, `--shard`), `merge`, `refine` (the 61-value layout
//! round-trips exactly in every format), and one-line errors for bad inputs.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::path::{Path, PathBuf};
use std::process::Command;

use evhandfit::predictions::{self, Format, Prediction};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_evhandfit"))
}

fn run(args: &[&str]) -> (bool, String, String) {
    let o = bin().args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn sequence(root: &Path, name: &str, seed: u64) -> PathBuf {
    let model = hand_model::builtin::load().unwrap();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.35, seed);
    let sim = simulate(&model, &motion, &SimConfig::default(), 0.35, seed);
    let dir = root.join(name);
    evhandfit::dataset::write_simulated(&dir, &model, &sim, &motion, &Default::default()).unwrap();
    dir
}

#[test]
fn fit_track_merge_and_refine_on_a_simulated_folder() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-track-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let (a, b) = (sequence(&root, "seq_a", 1), sequence(&root, "seq_b", 2));
    let (sa, sb) = (a.to_str().unwrap(), b.to_str().unwrap());
    // (With the events' dither, which the written config records. Six iterations: at four, the
    // self-scaled trust region's backward refine below moved these frames 13.67 -> 13.68
    // mm, while on the six 2-s sequences of docs/RESULTS.md its backward pass improves on
    // the unscaled one's; at six it gives 10.56 mm.)
    let fast = ["--max-iters", "6", "--dither"];

    // fit: one window, JSON result with MPJPE before and after.
    let res = root.join("fit.json");
    let (ok, out, err) = run(&[&["fit", "--sequence", sa, "--frame", "2", "--out", res.to_str().unwrap()][..], &fast].concat());
    assert!(ok, "{err}");
    assert!(out.contains("MPJPE"), "{out}");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&res).unwrap()).unwrap();
    assert_eq!(doc["params"].as_array().unwrap().len(), 61);
    assert!(doc["mpjpe_after_mm"].as_f64().is_some());
    // An existing output is not overwritten without --force.
    let (ok, _, err) = run(&[&["fit", "--sequence", sa, "--frame", "2", "--out", res.to_str().unwrap()][..], &fast].concat());
    assert!(!ok && err.contains("--force"), "{err}");

    // track, two sequences split over two shards, then merged.
    let out_dir = root.join("track");
    let od = out_dir.to_str().unwrap();
    for shard in ["0/2", "1/2"] {
        let (ok, out, err) =
            run(&[&["track", "--sequence", sa, "--sequence", sb, "--out", od, "--shard", shard, "--max-frames", "3"][..], &fast].concat());
        assert!(ok, "{err}");
        assert!(out.contains("MPJPE"), "{out}");
    }
    for n in ["seq_a", "seq_b"] {
        assert!(out_dir.join(format!("{n}.json")).is_file() && out_dir.join(format!("{n}.csv")).is_file());
        assert!(!out_dir.join(format!("{n}.partial.jsonl")).exists());
    }
    let track_a: serde_json::Value = serde_json::from_slice(&std::fs::read(out_dir.join("seq_a.json")).unwrap()).unwrap();
    assert_eq!(track_a["frames"].as_array().unwrap().len(), 3);
    assert_eq!(track_a["config"]["fit"]["objective"]["dither"], serde_json::Value::Bool(true));
    let merged = root.join("merged.json");
    let (ok, out, err) = run(&["merge", od, "--out", merged.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("2 sequences"), "{out}");

    // An interrupted run resumes: keep the first frame as a partial file, drop the output.
    let frames = track_a["frames"].as_array().unwrap();
    std::fs::remove_file(out_dir.join("seq_a.json")).unwrap();
    std::fs::write(out_dir.join("seq_a.partial.jsonl"), format!("{}\n{{\"torn", serde_json::to_string(&frames[0]).unwrap())).unwrap();
    let (ok, _, err) = run(&[&["track", "--sequence", sa, "--out", od, "--max-frames", "3"][..], &fast].concat());
    assert!(ok, "{err}");
    assert!(err.contains("resuming after 1 finished frames"), "{err}");
    let resumed: serde_json::Value = serde_json::from_slice(&std::fs::read(out_dir.join("seq_a.json")).unwrap()).unwrap();
    assert_eq!(resumed["frames"].as_array().unwrap().len(), 3);
    assert_eq!(resumed["frames"][0], frames[0], "the finished frame is kept as it was");
    // A finished sequence is skipped without --force.
    let (ok, _, err) = run(&[&["track", "--sequence", sa, "--out", od, "--max-frames", "3"][..], &fast].concat());
    assert!(ok && err.contains("skipped"), "{err}");

    // refine with no iterations writes the predictions back exactly, in every format.
    let model = hand_model::builtin::load().unwrap();
    let seq = evhandfit::dataset::Sequence::load(&a).unwrap();
    let preds: Vec<Prediction> = seq
        .frames
        .iter()
        .skip(1)
        .map(|f| Prediction { frame: Some(f.id), t_us: None, params: evhandfit::solve::perturb(&f.params.unwrap(), 0.1, f.id as u64) })
        .collect();
    for ext in ["json", "csv", "npz"] {
        let (input, output) = (root.join(format!("pred.{ext}")), root.join(format!("refined.{ext}")));
        std::fs::write(&input, predictions::encode(&preds, Format::of(&input).unwrap()).unwrap()).unwrap();
        let (ok, _, err) = run(&[
            "refine",
            "--sequence",
            sa,
            "--predictions",
            input.to_str().unwrap(),
            "--out",
            output.to_str().unwrap(),
            "--max-iters",
            "0",
        ]);
        assert!(ok, "{ext}: {err}");
        let back = predictions::read(&output).unwrap();
        for (p, q) in preds.iter().zip(&back) {
            assert_eq!(p.frame, q.frame);
            assert!(
                p.params.to_evhandpose_layout().iter().zip(q.params.to_evhandpose_layout()).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{ext}"
            );
        }
    }
    // … and with iterations, the report has before/after MPJPE, for each way of passing.
    let input = root.join("pred.json");
    let refine = |passes: &str| {
        let (output, report) = (root.join(format!("refined_{passes}.json")), root.join(format!("report_{passes}.json")));
        let args = ["refine", "--sequence", sa, "--predictions", input.to_str().unwrap(), "--out", output.to_str().unwrap()];
        let (ok, out, err) = run(&[&args[..], &["--report", report.to_str().unwrap(), "--passes", passes][..], &fast].concat());
        assert!(ok, "{passes}: {err}");
        assert!(out.contains("MPJPE") && out.contains(&format!("{passes} passes")), "{out}");
        let rep: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
        let mpjpe = |k: &str| rep["summary"][k].as_f64().unwrap();
        (predictions::read(&output).unwrap(), mpjpe("before_mpjpe_mm"), mpjpe("after_mpjpe_mm"))
    };
    let (fw, before, after_fw) = refine("forward");
    let (bw, _, after_bw) = refine("backward");
    let (both, _, after_both) = refine("both");
    eprintln!("refine: MPJPE {before:.2} -> forward {after_fw:.2}, backward {after_bw:.2}, both {after_both:.2} mm");
    // From σ = 0.1 predictions, the refined frames are closer to the truth (the motion prior
    // pulls halfway between the previous refined frame and the prediction, `--prior-centre
    // auto`), whichever way the fits run.
    for (name, after) in [("forward", after_fw), ("backward", after_bw), ("both", after_both)] {
        assert!(after < before, "refine ({name}) made the predictions worse: {before} -> {after} mm");
    }
    // `both` is the per-frame midpoint of the other two, which are different fits.
    assert!(fw.iter().zip(&bw).any(|(f, b)| f.params != b.params));
    for ((f, b), m) in fw.iter().zip(&bw).zip(&both) {
        let mid = evhandfit::interp::interpolate(&model, &f.params, &b.params, 0.5, evhandfit::interp::RotationSpace::Full);
        assert_eq!(m.frame, f.frame);
        assert!(mid.to_vec().iter().zip(m.params.to_vec()).all(|(x, y)| (x - y).abs() <= 1e-12), "frame {:?}", f.frame);
    }
    // The input is never the output.
    let (ok, _, err) =
        run(&["refine", "--sequence", sa, "--predictions", input.to_str().unwrap(), "--out", input.to_str().unwrap(), "--force"]);
    assert!(!ok && err.contains("is an input"), "{err}");
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn bad_inputs_answer_with_one_line_errors() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let a = sequence(&root, "seq", 3);
    let sa = a.to_str().unwrap();
    let cfg = root.join("bad.toml");
    std::fs::write(&cfg, "windw_us = 5000\n").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["track", "--sequence", "/nonexistent/seq", "--out", "/tmp/x"], "not a sequence folder"),
        (vec!["fit", "--sequence", sa, "--frame", "0"], "--frame must be"),
        (vec!["fit", "--sequence", sa, "--frame", "99"], "no annotation 98"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--config", cfg.to_str().unwrap()], "bad config"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--preset", "nope"], "unknown preset"),
        (vec!["track", "--sequence", sa, "--out", "/tmp/x", "--shard", "3/2"], "--shard"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--solver", "newton"], "unknown solver"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--smooth-scale", "1,2"], "takes 4 values"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--smooth-scale", "1,1,inf,1"], "finite and ≥ 0"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--tr-min-radius", "0"], "--tr-min-radius must be"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--prior-start-weight", "1.5"], "start weight must be in [0, 1]"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--prior-centre", "middle"], "unknown prior centre"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--samples", "0,0.6,0.3,1"], "strictly ascending (sample 2: 0.3 after 0.6)"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--samples", "0,0.5"], "the last sample must be 1"),
        (vec!["track", "--sequence", sa, "--out", "/tmp/x", "--lag", "0"], "--lag counts windows"),
        (vec!["track", "--sequence", sa, "--out", "/tmp/x", "--lambda-cv=-1"], "--lambda-cv must be"),
        (vec!["track", "--sequence", sa, "--out", "/tmp/x", "--lag", "3", "--rerun-save", "/tmp/x.rrd"], "not with --lag 3"),
        (vec!["fit", "--sequence", sa, "--frame", "2", "--keypoints"], "are `track` settings: `fit`"),
        (vec!["refine", "--sequence", sa, "--predictions", "/tmp/p.json", "--out", "/tmp/r.json", "--lag", "3"], "are `track` settings"),
        (
            vec!["refine", "--sequence", sa, "--predictions", "/tmp/p.json", "--out", "/tmp/r.json", "--passes", "sideways"],
            "possible values: forward, backward, both",
        ),
    ];
    for (args, expect) in cases {
        let (ok, _, err) = run(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// `simulate --left` records the hand as EvRealHands records a left hand (events mirrored about
/// cx, `manos` the left hand, `manos_flip` the right one the loader reads): `track` on it gives
/// the right-hand twin's result exactly. With `--distorted --distinct-k-new` as well (raw
/// events, `K_old` + `dist`, `K_new` ≠ `K`) the loader undistorts to sub-pixel positions, which
/// differ from the twin's whole pixels by the raw sensor's rounding (checked event by event in
/// `dataset::tests`); `track` runs on it and scores against the same ground truth.
#[test]
fn left_and_distorted_folders_track_as_their_right_undistorted_twin() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-twin-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let mut mpjpe = vec![];
    for (name, extra) in
        [("right", &[][..]), ("left", &["--left"][..]), ("left-distorted", &["--left", "--distorted", "--distinct-k-new"][..])]
    {
        let dir = root.join(name);
        let d = dir.to_str().unwrap();
        let (ok, _, err) = run(&[&["simulate", "--gesture", "grab", "--seconds", "0.5", "--seed", "3", "--out", d][..], extra].concat());
        assert!(ok, "{err}");
        let annot: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("annot.json")).unwrap()).unwrap();
        assert_eq!(annot["hand_type"], if name == "right" { "right" } else { "left" });
        assert_eq!(annot.get("manos_flip").is_some(), name != "right");
        let cam = &annot["camera_info"]["event"];
        assert_eq!(cam["K"] != cam["K_new"], name == "left-distorted", "K ≠ K_new in the distorted folder only");
        let out = root.join(format!("track-{name}"));
        let (ok, stdout, err) = run(&["track", "--sequence", d, "--out", out.to_str().unwrap(), "--max-frames", "6", "--json"]);
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        assert_eq!(v[0][1]["frames"].as_u64(), Some(6), "{name}: {stdout}");
        mpjpe.push(v[0][1]["mpjpe_mm"].as_f64().unwrap());
    }
    assert_eq!(mpjpe[0], mpjpe[1], "right {:.2} mm, left {:.2} mm", mpjpe[0], mpjpe[1]);
    assert!(mpjpe[2].is_finite() && mpjpe[2] > 0.0, "left distorted {}", mpjpe[2]);
    eprintln!("right {:.2} mm, left {:.2} mm, left distorted {:.2} mm", mpjpe[0], mpjpe[1], mpjpe[2]);
    std::fs::remove_dir_all(&root).unwrap();
}

/// `track` scores every frame beside the no-event baseline of holding its start pose, in the
/// root-aligned MPJPE and in the camera frame (unaligned): the baseline equals what `track`
/// gives when it does not fit (`--max-iters 0` keeps each frame's initialiser, the previous
/// frame, so the start is held); the camera-frame errors, the thirds of the sequence and, with
/// `--uncertainty`, the calibration of the keypoint σ (of each window's fit, or of the fixed
/// lag's) are reported beside them.
#[test]
fn tracking_is_scored_beside_the_start_held() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-hold-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let d = sequence(&root, "seq_h", 3);
    let summary = |extra: &[&str], out: &str| -> serde_json::Value {
        let out = root.join(out);
        let (ok, stdout, err) =
            run(&[&["track", "--sequence", d.to_str().unwrap(), "--out", out.to_str().unwrap(), "--max-frames", "4", "--json"][..], extra]
                .concat());
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        v[0][1].clone()
    };
    // (With the events' dither: without it the fits at zero motion do not move on this slow grab.)
    let (fitted, held) = (summary(&["--dither", "--uncertainty"], "fitted"), summary(&["--max-iters", "0"], "held"));
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {v}"));
    assert_eq!(f(&fitted, "frames"), 4.0);
    assert!((f(&fitted, "hold_mpjpe_mm") - f(&held, "mpjpe_mm")).abs() < 1e-9, "{fitted} vs {held}");
    assert!((f(&fitted, "hold_camera_mm") - f(&held, "camera_mm")).abs() < 1e-9, "{fitted} vs {held}");
    assert!((f(&fitted, "hold_palm_deg") - f(&held, "palm_deg")).abs() < 1e-9, "{fitted} vs {held}");
    assert!(f(&fitted, "palm_deg") > 0.0 && f(&fitted, "palm_deg") < 90.0, "{fitted}");
    assert_eq!(f(&held, "hold_mpjpe_mm"), f(&held, "mpjpe_mm"));
    assert!(f(&fitted, "camera_mm") > 0.0 && f(&fitted, "camera_2d_px") > 0.0);
    assert!(f(&fitted, "mpjpe_mm") != f(&held, "mpjpe_mm"), "the fit moved the hand");
    // With `--uncertainty`, the σ's calibration over the 4 × 21 keypoints (none without).
    let c = &fitted["calibration"];
    assert_eq!(c["keypoints"].as_u64(), Some(84), "{fitted}");
    let (w1, w2) = (f(c, "within_1sigma"), f(c, "within_2sigma"));
    assert!((0.0..=1.0).contains(&w1) && w1 <= w2 && w2 <= 1.0, "{c}");
    assert!(held["calibration"].is_null());
    // The smoother's σ (`--lag 3`): every frame has one.
    let lagged = summary(&["--lag", "3", "--fast", "--uncertainty"], "lagged");
    assert_eq!(lagged["calibration"]["keypoints"].as_u64(), Some(84), "{lagged}");
    let thirds = fitted["thirds_mpjpe_mm"].as_array().unwrap();
    assert_eq!(thirds.len(), 3);
    assert!(thirds.iter().all(|t| t.as_f64().unwrap() > 0.0));
    std::fs::remove_dir_all(&root).unwrap();
}

/// `--lag N` fits the last N windows together: every frame is scored once, when it leaves the
/// lag, and says so; the past frames are re-estimated (the result differs from fitting each
/// window alone), `--lag 1` is fitting each window alone exactly, and with no iterations the
/// start is held as without the lag.
#[test]
fn fixed_lag_tracking_re_estimates_the_past_frames() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-lag-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let d = sequence(&root, "seq_l", 4);
    let frames = |extra: &[&str], out: &str| -> Vec<serde_json::Value> {
        let dir = root.join(out);
        let (ok, _, err) = run(&[
            &["track", "--sequence", d.to_str().unwrap(), "--out", dir.to_str().unwrap(), "--max-frames", "5", "--dither"][..],
            extra,
        ]
        .concat());
        assert!(ok, "{err}");
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("seq_l.json")).unwrap()).unwrap();
        v["frames"].as_array().unwrap().clone()
    };
    let params = |f: &[serde_json::Value]| -> Vec<Vec<f64>> {
        f.iter().map(|x| x["params"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()).collect()
    };
    let (alone, one, lag) = (frames(&[], "alone"), frames(&["--lag", "1"], "one"), frames(&["--lag", "3"], "lag"));
    assert_eq!(params(&one), params(&alone));
    assert_eq!(lag.len(), 5);
    assert!(lag.iter().all(|f| f["status"].as_str().unwrap().contains("fixed lag")), "{lag:?}");
    assert!(lag.iter().all(|f| f["metrics"]["mpjpe_mm"].as_f64().unwrap().is_finite()));
    assert_ne!(params(&lag), params(&alone));
    let held = frames(&["--lag", "3", "--max-iters", "0"], "held");
    for f in &held {
        let m = &f["metrics"];
        assert!((m["mpjpe_mm"].as_f64().unwrap() - m["hold_mpjpe_mm"].as_f64().unwrap()).abs() < 1e-9, "{m}");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// From σ = 0.16 predictions, fitting three windows at a time tracks better than fitting each
/// window alone and better than the same smoother without the events (`--lambda-cm 0`), over a
/// grab and a wave (docs/RESULTS.md has the six-sequence figures: 7.27 against 12.48 and 9.78).
#[test]
fn fixed_lag_tracking_from_predictions_beats_single_windows_and_no_events() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-lag-pred-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let mut means = [0.0; 3];
    for (gesture, seed) in [("grab", "3"), ("wave", "5")] {
        let d = root.join(gesture);
        let ds = d.to_str().unwrap();
        let (ok, _, err) =
            run(&["simulate", "--gesture", gesture, "--seconds", "1", "--seed", seed, "--out", ds, "--predictions-sigma", "0.16"]);
        assert!(ok, "{err}");
        let preds = d.join("predictions.json");
        for (k, extra) in [&["--lag", "1"][..], &["--lag", "3"], &["--lag", "3", "--lambda-cm", "0"]].iter().enumerate() {
            let out = root.join(format!("{gesture}-{k}"));
            let args = ["track", "--sequence", ds, "--out", out.to_str().unwrap(), "--max-frames", "10", "--json", "--fast"];
            let (ok, stdout, err) = run(&[&args[..], &["--init", "external", "--predictions", preds.to_str().unwrap()], extra].concat());
            assert!(ok, "{err}");
            let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
            means[k] += v[0][1]["mpjpe_mm"].as_f64().unwrap() / 2.0;
        }
    }
    let [alone, lag, no_events] = means;
    assert!(lag < 0.85 * alone && lag < 0.85 * no_events, "lag 3: {lag:.2} mm; alone {alone:.2}; without events {no_events:.2}");
    std::fs::remove_dir_all(&root).ok();
}

/// A folder with 3-D joints and no MANO annotation (nor predictions) is tracked from the
/// automatic start, and scored on the joints; `--keypoints` adds the keypoint term; a lost-track
/// threshold of 0 restarts every frame from a fresh lift, and the frames say so.
#[cfg(feature = "flownet")]
#[test]
fn a_folder_without_a_start_pose_is_tracked_from_the_keypoint_network() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-auto-{}", std::process::id()));
    let d = root.join("seq");
    let ds = d.to_str().unwrap();
    let (ok, _, err) = run(&["simulate", "--gesture", "wave", "--seconds", "0.6", "--seed", "5", "--out", ds]);
    assert!(ok, "{err}");
    // Only `3d_joints` left: no MANO parameters anywhere.
    let annot = d.join("annot.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&annot).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("manos");
    std::fs::write(&annot, serde_json::to_string(&v).unwrap()).unwrap();
    let out = root.join("out");
    let args = ["track", "--sequence", ds, "--out", out.to_str().unwrap(), "--json", "--fast", "--force"];
    let (ok, stdout, err) = run(&args);
    assert!(ok, "{err}");
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let mpjpe = s[0][1]["mpjpe_mm"].as_f64().unwrap();
    assert!(mpjpe.is_finite() && s[0][1]["frames"].as_u64().unwrap() >= 5, "{stdout}");
    // Without the network there is no start.
    let (ok, _, err) = run(&[&args[..], &["--keynet-weights", "/nonexistent/keynet.safetensors"]].concat());
    assert!(!ok && err.contains("/nonexistent"), "{err}");
    // Every frame lost: each restarts.
    let cfg = root.join("lost.toml");
    std::fs::write(&cfg, "[lost]\nkeypoint_loss = 0.0\nframes = 1\n").unwrap();
    let (ok, _, err) = run(&[&args[..], &["--keypoints", "--config", cfg.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let frames: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("seq.json")).unwrap()).unwrap();
    let statuses: Vec<&str> = frames["frames"].as_array().unwrap().iter().map(|f| f["status"].as_str().unwrap()).collect();
    assert!(statuses.iter().skip(1).all(|s| s.contains("restarted")), "{statuses:?}");
    assert!(frames["frames"].as_array().unwrap().iter().all(|f| f["terms"]["keypoints"].as_f64().unwrap() > 0.0));
    std::fs::remove_dir_all(&root).ok();
}
