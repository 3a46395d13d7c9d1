//! `evhandfit events …`, `simulate` and `inspect …` as a user runs them.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::path::PathBuf;
use std::process::Command;

fn evhandfit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(args).output().expect("run evhandfit")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("evhandfit-cli-events-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn fixture(name: &str) -> String {
    format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn events_info_reports_the_fixture_and_convert_round_trips() {
    let out = evhandfit(&["events", "info", &fixture("davis346_random_lz4.aedat4"), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["format"], "Aedat4");
    assert_eq!(v["stats"]["count"], 20_000);
    assert_eq!((v["stats"]["width"].as_u64(), v["stats"]["height"].as_u64()), (Some(346), Some(260)));
    let npz = tmp("fixture.npz");
    assert!(evhandfit(&["events", "convert", &fixture("davis346_random_lz4.aedat4"), npz.to_str().unwrap()]).status.success());
    let out = evhandfit(&["events", "info", npz.to_str().unwrap(), "--json"]);
    let w: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(w["stats"], v["stats"]);
    // A bad file is an error naming the problem, not a panic.
    let bad = tmp("bad.aedat4");
    std::fs::write(&bad, b"#!AER-DAT4.0\r\n\x10\x00").unwrap();
    let out = evhandfit(&["events", "info", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("truncated"), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn simulate_then_inspect_a_window() {
    let dir = tmp("sim");
    let out = evhandfit(&["simulate", "--gesture", "wave", "--seconds", "0.3", "--seed", "2", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.join("annot.json").exists() && dir.join("events.npz").exists());
    let insp = tmp("inspect");
    let out = evhandfit(&["inspect", "iwe", "--sequence", dir.to_str().unwrap(), "--frame", "3", "--out", insp.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["terms"]["total"].as_f64().unwrap().is_finite() && v["events"].as_u64().unwrap() > 500);
    // The same window at frame-3 parameters moved by 1.5 cm: the forward IWE is less sharp.
    let annot: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("annot.json")).unwrap()).unwrap();
    let m = &annot["manos"]["3"];
    let mut trans: Vec<f64> = serde_json::from_value(m["trans"].clone()).unwrap();
    trans[0] += 0.015;
    let p = serde_json::json!({ "trans": trans, "global_orient": m["rot"], "pose": m["hand_pose"], "betas": m["shape"] });
    let pfile = tmp("moved.json");
    std::fs::write(&pfile, p.to_string()).unwrap();
    let moved = tmp("inspect-moved");
    let out2 = evhandfit(&[
        "inspect",
        "iwe",
        "--sequence",
        dir.to_str().unwrap(),
        "--frame",
        "3",
        "--params",
        pfile.to_str().unwrap(),
        "--out",
        moved.to_str().unwrap(),
    ]);
    assert!(out2.status.success(), "{}", String::from_utf8_lossy(&out2.stderr));
    let w: serde_json::Value = serde_json::from_slice(&out2.stdout).unwrap();
    let (gt, off) = (v["terms"]["cm"].as_f64().unwrap(), w["terms"]["cm"].as_f64().unwrap());
    assert!(gt < off, "L_CM at the ground truth {gt} should be below the moved hand's {off}");
    for f in ["iwe_fw.png", "iwe_bw.png", "flow.png", "iwe.npz", "flow.npz", "terms.json"] {
        assert!(insp.join(f).exists(), "{f}");
    }
    let out = evhandfit(&["inspect", "iwe", "--sequence", dir.to_str().unwrap(), "--frame", "0", "--out", insp.to_str().unwrap()]);
    assert!(!out.status.success());
}
