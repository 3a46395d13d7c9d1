//! The study commands end to end at tiny sizes: `study noise` sharded, merged and resumed
//! after an interruption (only the missing fits run again, the table is the same), refusing
//! other settings in the same folder, the plot; `study losses` and `study flow` tables.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::path::Path;
use std::process::Command;

fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(args).output().unwrap();
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The table's first block (ΔMPJPE), without the timing line.
fn delta_table(md: &str) -> String {
    md.split("\n\n").next().unwrap().to_string()
}

#[test]
fn noise_study_shards_merge_and_resume() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-study-{}", std::process::id()));
    std::fs::remove_dir_all(&root).ok();
    let (a, b, m, full) = (root.join("a"), root.join("b"), root.join("m"), root.join("full"));
    let common = ["--samples", "2", "--sigmas", "0.2", "--no-flownet"];
    for (dir, shard) in [(&a, "0/2"), (&b, "1/2")] {
        let mut args = vec!["study", "noise", "--out", s(dir), "--shard", shard];
        args.extend(common);
        let (ok, out, err) = run(&args);
        assert!(ok, "{err}");
        assert!(out.contains("partial") && out.contains(&format!("shard {shard}")), "{out}");
    }
    let (ok, out, err) = run(&["study", "merge", s(&a), s(&b), "--out", s(&m)]);
    assert!(ok, "{err}");
    assert!(out.contains("| 0.20 |") && !out.contains("partial"), "{out}");
    for f in ["noise.md", "noise.csv", "noise.json", "noise.png", "noise.jsonl", "noise.settings.json"] {
        assert!(m.join(f).exists(), "{f}");
    }
    assert!(std::fs::read(m.join("noise.png")).unwrap().starts_with(b"\x89PNG"));
    // One shard alone does not merge into a full table.
    let (ok, _, err) = run(&["study", "merge", s(&a), "--out", s(&root.join("m1"))]);
    assert!(!ok && err.contains("missing"), "{err}");

    // The whole study in one folder, interrupted: drop the last two records and tear the next.
    let mut args = vec!["study", "noise", "--out", s(&full)];
    args.extend(common);
    let (ok, first, err) = run(&args);
    assert!(ok, "{err}");
    assert_eq!(delta_table(&first), delta_table(&std::fs::read_to_string(m.join("noise.md")).unwrap()));
    let log = full.join("noise.jsonl");
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 20, "2 samples × 10 rows");
    std::fs::write(&log, format!("{}\n{}", lines[..3].join("\n"), &lines[3][..lines[3].len() / 2])).unwrap();
    let (ok, again, err) = run(&args);
    assert!(ok, "{err}");
    assert!(again.contains("for 17 samples") && again.contains("3 finished samples kept"), "{again}");
    assert_eq!(delta_table(&again), delta_table(&first));
    // Other settings in the same folder are refused; --force starts over.
    let (ok, _, err) = run(&["study", "noise", "--out", s(&full), "--samples", "2", "--sigmas", "0.24", "--no-flownet"]);
    assert!(!ok && err.contains("other settings") && err.lines().count() == 1, "{err}");
    let (ok, _, err) = run(&["study", "noise", "--out", s(&full), "--shard", "2/2", "--no-flownet"]);
    assert!(!ok && err.contains("shard"), "{err}");
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn losses_and_flow_studies_write_their_tables() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-study2-{}", std::process::id()));
    std::fs::remove_dir_all(&root).ok();
    let (ok, out, err) = run(&["study", "losses", "--out", s(&root.join("l")), "--samples", "1", "--sigmas", "0.2"]);
    assert!(ok, "{err}");
    let header = out.lines().next().unwrap();
    for r in ["paper weights, Adam: all", "without CM", "without edge", "without smooth", "ours, trust region: all"] {
        assert!(header.contains(r), "{r}: {header}");
    }
    // The FlowNet row (in by default): its own start, reported beside the table.
    let (ok, out, err) = run(&["study", "noise", "--out", s(&root.join("n")), "--samples", "1", "--sigmas", "0.2"]);
    assert!(ok, "{err}");
    assert!(out.lines().next().unwrap().contains("FlowNet start") && out.contains("start MPJPE"), "{out}");
    // Every cell says what its row is.
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(root.join("n/noise.json")).unwrap()).unwrap();
    let kinds: Vec<&str> = json["cells"].as_array().unwrap().iter().map(|c| c["kind"].as_str().unwrap()).collect();
    for k in ["baseline", "paper", "ours"] {
        assert!(kinds.contains(&k), "{k}: {kinds:?}");
    }
    let (ok, out, err) = run(&["study", "flow", "--out", s(&root.join("f")), "--samples", "1", "--scenes", "fixed,rotation"]);
    assert!(ok, "{err}");
    for r in ["mesh flow", "linear flow", "vertex flow", "| fixed |", "| rotation |", "| all |"] {
        assert!(out.contains(r), "{r}: {out}");
    }
    let (ok, _, err) = run(&["study", "flow", "--out", s(&root.join("g")), "--scenes", "underwater"]);
    assert!(!ok && err.contains("unknown scene type"), "{err}");
    let (ok, _, err) = run(&["study", "flow", "--out", s(&root.join("h")), "--lambda-smooth=-1"]);
    assert!(!ok && err.contains("--lambda-smooth"), "{err}");
    let (ok, _, err) = run(&["study", "flow", "--out", s(&root.join("i")), "--tr-min-radius=-1"]);
    assert!(!ok && err.contains("--tr-min-radius"), "{err}");
    let (ok, _, err) = run(&["study", "noise", "--out", s(&root.join("j")), "--event-cap", "0"]);
    assert!(!ok && err.contains("--event-cap"), "{err}");
    // Our rows carry the settings in their names (and so in the journal's settings).
    let (ok, out, err) = run(&[
        "study",
        "noise",
        "--out",
        s(&root.join("k")),
        "--samples",
        "1",
        "--sigmas",
        "0.2",
        "--no-flownet",
        "--tr-min-radius",
        "0.05",
        "--event-cap",
        "2000",
        "--dither",
    ]);
    assert!(ok, "{err}");
    assert!(out.lines().next().unwrap().contains("[radius ≥ 0.05] [≤ 2000 events] [dither]"), "{out}");
    std::fs::remove_dir_all(&root).ok();
}

#[cfg(feature = "flownet")]
#[test]
fn noise_study_adds_the_keypoint_rows_on_request() {
    let root = std::env::temp_dir().join(format!("evhandfit-cli-study-kp-{}", std::process::id()));
    std::fs::remove_dir_all(&root).ok();
    let (ok, _, err) = run(&["study", "noise", "--out", s(&root.join("a")), "--keypoints", "--lambda-keypoints=-1"]);
    assert!(!ok && err.contains("--lambda-keypoints"), "{err}");
    let args = ["--samples", "1", "--sigmas", "0.2", "--no-flownet", "--rows", "keypoints"];
    let (ok, out, err) = run(&[&["study", "noise", "--out", s(&root.join("b")), "--lambda-keypoints", "0.1"][..], &args].concat());
    assert!(ok, "{err}");
    let header = out.lines().next().unwrap();
    assert!(header.contains("ours + keypoints: CM + keypoint term") && header.contains("[λ_kp 0.1]"), "{out}");
    assert!(header.contains("velocities averaged through φ₀ [λ_kp 0.1]"), "{out}");
    // `--lambda-keypoints` implies `--keypoints`; without either the rows are not there.
    let (ok, out, err) = run(&[&["study", "noise", "--out", s(&root.join("c"))][..], &args].concat());
    assert!(ok, "{err}");
    assert!(!out.contains("keypoint"), "{out}");
    std::fs::remove_dir_all(&root).ok();
}
