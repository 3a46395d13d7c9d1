//! The `.rrd` a fit writes decodes with Rerun's own decoder and holds the entities and
//! timelines `docs/RERUN.md` documents.
#![cfg(feature = "viz")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::objective::total::{objective_with_gradient_in, ObjectiveScratch};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::{fit_window, perturb, FitConfig};
use evhandfit::viz::{paths, FrameContext, Recorder};
use evhandfit::window::FitWindow;

#[path = "common/rrd.rs"]
mod rrd;

#[test]
fn a_fit_log_decodes_with_the_documented_entities_and_timelines() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.2, 5);
    let sim = simulate(&model, &motion, &sc, 0.2, 5);
    let (t0, t1) = (66_667, 133_333);
    let (p0, gt) = (motion.params_at(0.066667), motion.params_at(0.133333));
    let init = perturb(&gt, 0.16, 3);
    let w = sim.events.window(t0, t1);
    let cfg = FitConfig { max_iters: 3, ..FitConfig::default() };
    let win = FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg.objective);
    let r = fit_window(&win, &init, &cfg).unwrap();
    let path = std::env::temp_dir().join(format!("evhandfit_{}.rrd", std::process::id()));
    {
        let rec = Recorder::save(&path, &model, &sc.camera).unwrap();
        let ctx = FrameContext { win: &win, gt: Some(&gt), objective: &cfg.objective, frame: 1 };
        rec.log_events(&ctx).unwrap();
        let mut scratch = ObjectiveScratch::with_dense_flow();
        rec.log_iterate(&ctx, 0, &init, &r.initial, &[(10, [100.0, 100.0])], None).unwrap();
        for e in &r.trace {
            let p = hand_model::HandParams::try_from_slice(&e.params).unwrap();
            // Images from an objective evaluation at the iterate (as the CLI logs them).
            let terms = objective_with_gradient_in(&mut scratch, &win, &p, &cfg.objective).0;
            assert!(scratch.images().is_some());
            rec.log_iterate(&ctx, e.iter as i64, &p, &terms, &[], scratch.images()).unwrap();
        }
        // The contour term at the result (the CLI logs it at every iterate when λ_contour > 0).
        let with_contour = evhandfit::objective::total::ObjectiveConfig { lambda_contour: 0.01, ..cfg.objective.clone() };
        let terms = objective_with_gradient_in(&mut scratch, &win, &r.params, &with_contour).0;
        assert!(!scratch.contour_pairs().contour.is_empty());
        rec.log_contour(&ctx, r.iterations as i64, &r.params, scratch.contour_pairs(), terms.contour).unwrap();
        // The keypoint network's detections (here the truth's, as a perfect detector gives them).
        let det = evhandfit::objective::keypoints::exact_detections(&model, &sc.camera, &gt, 2.0);
        let with_det = FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg.objective).with_detections(Some(det));
        let terms = objective_with_gradient_in(&mut scratch, &with_det, &r.params, &cfg.objective).0;
        assert!(terms.keypoints > 0.0);
        let ctx = FrameContext { win: &with_det, gt: Some(&gt), objective: &cfg.objective, frame: 1 };
        rec.log_detections(&ctx, r.iterations as i64, terms.keypoints).unwrap();
        rec.flush().unwrap();
    }
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).ok();
    let (entities, timelines, chunks) = rrd::entities_and_timelines(&bytes);
    assert!(chunks > 10, "{chunks} chunks");
    for e in [
        paths::CAMERA,
        paths::EVENTS,
        paths::MESH,
        paths::MESH_2D,
        paths::KEYPOINTS,
        paths::KEYPOINTS_GT,
        paths::KEYPOINTS_2D,
        paths::KEYPOINTS_2D_GT,
        paths::CORRESPONDENCES,
        paths::CONTOUR,
        paths::EDGE_MAP,
        paths::KEYPOINTS_DETECTED,
        paths::IWE_FW,
        paths::IWE_BW,
        paths::FLOW,
        "loss/total",
        "loss/cm",
        "loss/edge",
        "loss/smooth",
        "loss/contour",
        "loss/keypoints",
        paths::MPJPE,
    ] {
        assert!(entities.contains(e), "missing entity {e}; found {entities:?}");
    }
    for t in ["frame", "iteration", "time_us"] {
        assert!(timelines.contains(t), "missing timeline {t}; found {timelines:?}");
    }
}

/// `--rerun-connect` to an address where no viewer listens warns within seconds and the fit
/// still runs to its end (a viewer's absence is not an error, and nothing waits for it).
#[test]
fn a_viewer_that_does_not_answer_is_a_warning_and_the_command_finishes() {
    let start = std::time::Instant::now();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_evhandfit"))
        .args(["fit", "--sequence", "data/sample_grab", "--frame", "5", "--max-iters", "2"])
        .args(["--rerun-connect", "rerun+http://127.0.0.1:9/proxy"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > std::time::Duration::from_secs(30) {
            child.kill().ok();
            panic!("still running after 30 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("no Rerun viewer answers"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("iterations"), "the fit did not run");
}
