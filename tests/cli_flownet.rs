//! `evhandfit flownet train` end to end at tiny size: it writes the weights and the report, an
//! interrupted run resumes from its checkpoint (the batches continue where they stopped; the
//! optimiser's moments restart); `track --init flownet` runs with the trained weights; bad flags and files give one-line
//! errors.
#![cfg(feature = "flownet")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::process::Command;

fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn train_resume_and_use_the_weights() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-flownet-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let (full, part) = (root.join("full"), root.join("part"));
    let tiny = ["--train-samples", "6", "--size", "16", "--width", "4", "--batch", "2", "--eval-samples", "4", "--checkpoint-every", "2"];
    let train = |dir: &std::path::Path, steps: &str, extra: &[&str]| {
        run(&[&["flownet", "train", "--out", dir.to_str().unwrap(), "--steps", steps][..], &tiny, extra].concat())
    };
    let (ok, out, err) = train(&full, "6", &[]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("held out"), "{out}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(full.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["steps"], 6);
    // A run stopped after its checkpoint at step 4 (the final weights not written yet) resumes
    // there: only the remaining steps run.
    let (ok, out, err) = train(&part, "4", &[]);
    assert!(ok, "{out}{err}");
    std::fs::remove_file(part.join("flownet.safetensors")).unwrap();
    let (ok, out, err) = train(&part, "6", &[]);
    assert!(ok, "{out}{err}");
    assert!(err.contains("resuming at step 4"), "{err}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(part.join("report.json")).unwrap()).unwrap();
    assert_eq!((report["steps"].as_u64(), report["steps_this_run"].as_u64()), (Some(6), Some(2)));
    // Other settings are refused, not silently mixed in.
    std::fs::remove_file(part.join("flownet.safetensors")).unwrap();
    let (ok, _, err) = train(&part, "8", &["--lr", "0.01"]);
    assert!(!ok && err.contains("other settings"), "{err}");
    // The final weights exist: without --force they are not overwritten.
    let (ok, _, err) = train(&full, "6", &[]);
    assert!(!ok && err.contains("exists"), "{err}");

    // Evaluation of the trained weights.
    let w = full.join("flownet.safetensors");
    let (ok, out, err) = run(&["flownet", "eval", "--weights", w.to_str().unwrap(), "--samples", "3", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["epe_px"].as_f64().unwrap().is_finite());

    // track --init flownet with those weights.
    let model = hand_model::builtin::load().unwrap();
    let motion = evhandfit::sim::Motion::new(&model, evhandfit::sim::Gesture::Grab, 0.5, 0.45, 0.3, 3);
    let sim = evhandfit::sim::simulate(&model, &motion, &evhandfit::sim::SimConfig::default(), 0.3, 3);
    let seq = root.join("seq");
    evhandfit::dataset::write_simulated(&seq, &model, &sim, &motion, &Default::default()).unwrap();
    let tr = root.join("track");
    let (ok, out, err) = run(&[
        "track",
        "--sequence",
        seq.to_str().unwrap(),
        "--out",
        tr.to_str().unwrap(),
        "--init",
        "flownet",
        "--flownet-weights",
        w.to_str().unwrap(),
        "--max-frames",
        "2",
        "--max-iters",
        "3",
        "--json",
    ]);
    assert!(ok, "{out}{err}");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(tr.join("seq.json")).unwrap()).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    for f in frames {
        assert!(f["init_seconds"].as_f64().unwrap() > 0.0, "{f}");
        assert!(!f["status"].as_str().unwrap().contains("failed"), "{f}");
    }

    // Bad inputs: one line naming the problem.
    let (ok, _, err) = run(&["flownet", "eval", "--weights", root.join("missing.safetensors").to_str().unwrap()]);
    assert!(!ok && err.contains("missing.safetensors"), "{err}");
    let (ok, _, err) = run(&["flownet", "train", "--out", root.join("bad").to_str().unwrap(), "--size", "18"]);
    assert!(!ok && err.contains("multiple of 4"), "{err}");
    let (ok, _, err) = run(&["keynet", "train", "--out", root.join("bad").to_str().unwrap(), "--mask-weight=-1"]);
    assert!(!ok && err.contains("--mask-weight"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

/// `evhandfit keynet train` at tiny size resumes from its checkpoint like the FlowNet's, its
/// weights evaluate and drive `track --keypoints`, and bad flags give one-line errors.
#[test]
fn keypoint_network_train_resume_and_use_the_weights() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-keynet-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let part = root.join("part");
    let tiny = ["--train-samples", "6", "--size", "16", "--width", "4", "--batch", "2", "--eval-samples", "4", "--checkpoint-every", "2"];
    let train = |steps: &str| run(&[&["keynet", "train", "--out", part.to_str().unwrap(), "--steps", steps][..], &tiny].concat());
    let (ok, out, err) = train("4");
    assert!(ok, "{out}{err}");
    std::fs::remove_file(part.join("keynet.safetensors")).unwrap();
    // Another loss weight is another run: resuming with it is refused.
    let (ok, _, err) =
        run(&[&["keynet", "train", "--out", part.to_str().unwrap(), "--steps", "6", "--mask-weight", "2"][..], &tiny].concat());
    assert!(!ok && err.contains("other settings"), "{err}");
    let (ok, out, err) = train("6");
    assert!(ok && err.contains("resuming at step 4"), "{out}{err}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(part.join("report.json")).unwrap()).unwrap();
    assert_eq!((report["steps"].as_u64(), report["steps_this_run"].as_u64()), (Some(6), Some(2)));
    let w = part.join("keynet.safetensors");
    let (ok, out, err) = run(&["keynet", "eval", "--weights", w.to_str().unwrap(), "--samples", "3", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["scores"]["error_px"].as_f64().unwrap().is_finite());
    // A 16-px network in `track --keypoints`: every fit reads its keypoints.
    let model = hand_model::builtin::load().unwrap();
    let motion = evhandfit::sim::Motion::new(&model, evhandfit::sim::Gesture::Wave, 1.0, 0.45, 0.3, 3);
    let sim = evhandfit::sim::simulate(&model, &motion, &evhandfit::sim::SimConfig::default(), 0.3, 3);
    let seq = root.join("seq");
    evhandfit::dataset::write_simulated(&seq, &model, &sim, &motion, &Default::default()).unwrap();
    let tr = root.join("track");
    let args = ["track", "--sequence", seq.to_str().unwrap(), "--out", tr.to_str().unwrap(), "--max-frames", "2", "--max-iters", "3"];
    let (ok, out, err) = run(&[&args[..], &["--keynet-weights", w.to_str().unwrap()]].concat());
    assert!(ok, "{out}{err}");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(tr.join("seq.json")).unwrap()).unwrap();
    for f in doc["frames"].as_array().unwrap() {
        assert!(f["terms"]["keypoints"].as_f64().unwrap() > 0.0, "{f}");
    }
    let (ok, _, err) = run(&["keynet", "eval", "--weights", root.join("missing.safetensors").to_str().unwrap()]);
    assert!(!ok && err.contains("missing.safetensors"), "{err}");
    let (ok, _, err) = run(&["keynet", "train", "--out", root.join("bad").to_str().unwrap(), "--size", "18"]);
    assert!(!ok && err.contains("multiple of 4"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}
