//! `evhandfit model …` as a user runs it: info on the built-in hand and on the fixture pickle,
//! convert, forward with a parameters file, and the errors a bad file or flag gives.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test and bench scaffolding

use std::path::PathBuf;
use std::process::Command;

fn evhandfit(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(args).output().expect("run evhandfit")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("evhandfit-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn info_on_the_builtin_hand() {
    let out = evhandfit(&["model", "info", "builtin", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["n_vertices"], 778);
    assert_eq!(v["n_faces"], 1538);
    assert_eq!(v["side"], "right");
    assert_eq!(v["valid"], true);
    let keys: Vec<&str> = v["keys"].as_array().unwrap().iter().map(|k| k["key"].as_str().unwrap()).collect();
    for k in [
        "v_template",
        "shapedirs",
        "posedirs",
        "J_regressor",
        "weights",
        "kintree_table",
        "f",
        "hands_mean",
        "hands_components",
        "fingertip_ids",
    ] {
        assert!(keys.contains(&k), "{k}");
    }
}

#[test]
fn info_on_the_original_format_pickle() {
    let out = evhandfit(&["model", "info", "tests/fixtures/mano_format_small_right.pkl"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("J_regressor") && text.contains("[16, 24]"), "{text}");
    assert!(text.contains("bs_type") && text.contains("lrotmin"));
    // 24 random vertices cannot hold the default fingertip ids: said, not hidden.
    assert!(text.contains("fingertip vertex 744 out of range"), "{text}");
    let out = evhandfit(&["model", "info", "tests/fixtures/mano_format_small_right.pkl", "--tips", "1,2,3,4,5", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["valid"], true);
    assert_eq!(v["n_vertices"], 24);
}

#[test]
fn convert_then_forward() {
    let npz = tmp("fixture.npz");
    let out = evhandfit(&["model", "convert", "tests/fixtures/mano_format_small_right.pkl", npz.to_str().unwrap(), "--tips", "1,2,3,4,5"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let params = tmp("p.json");
    let pose: Vec<f64> = vec![0.0; 45];
    std::fs::write(
        &params,
        serde_json::json!({"trans": [0.0, 0.0, 0.5], "global_orient": [0.0, 0.0, 0.0], "pose": pose, "betas": vec![0.0; 10]}).to_string(),
    )
    .unwrap();
    let o = tmp("o.json");
    for model in ["builtin", npz.to_str().unwrap()] {
        let out = evhandfit(&["model", "forward", "--model", model, "--params", params.to_str().unwrap(), "--out", o.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&o).unwrap()).unwrap();
        assert_eq!(v["joints"].as_array().unwrap().len(), 16);
        assert_eq!(v["keypoints_openpose"].as_array().unwrap().len(), 21);
        if model == "builtin" {
            assert_eq!(v["vertices"].as_array().unwrap().len(), 778);
            // Rest wrist of MANO's skeleton, translated by 0.5 m in z.
            let w: Vec<f64> = v["keypoints_openpose"][0].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
            assert!((w[0] - 0.09567).abs() < 1e-9 && (w[2] - 0.50619).abs() < 1e-9, "{w:?}");
        }
    }
}

#[test]
fn bad_inputs_fail_with_a_message() {
    let bad = tmp("bad.json");
    std::fs::write(&bad, r#"{"pose": [0.1, 0.2]}"#).unwrap();
    let out = evhandfit(&["model", "forward", "--params", bad.to_str().unwrap(), "--out", "/dev/null"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected 45"));
    let junk = tmp("junk.pkl");
    std::fs::write(&junk, b"\x80\x02}q\x00(U\x01a").unwrap();
    let out = evhandfit(&["model", "info", junk.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("truncated"));
}
