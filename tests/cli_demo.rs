//! `evhandfit demo`, the README's main command, end to end: it prints the MPJPE before
//! and after the fits, lower after, and writes the IWE picture and a `.rrd` that Rerun's own
//! decoder reads, with the fitted mesh and the `frame` and `iteration` timelines.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::process::Command;

#[cfg(feature = "viz")]
#[path = "common/rrd.rs"]
mod rrd;

/// The two figures of the summary line `MPJPE A mm → B mm (mean over …`.
fn before_after(stdout: &str) -> (f64, f64) {
    let line = stdout.lines().find(|l| l.starts_with("MPJPE ")).unwrap_or_else(|| panic!("no summary line in:\n{stdout}"));
    let mm: Vec<f64> = line.split(" mm").take(2).map(|s| s.rsplit(' ').next().unwrap().parse().unwrap()).collect();
    (mm[0], mm[1])
}

#[test]
fn the_demo_prints_mpjpe_before_and_after_and_writes_its_files() {
    let dir = std::env::temp_dir().join(format!("evhandfit_demo_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (rrd, png) = (dir.join("demo.rrd"), dir.join("demo_iwe.png"));
    let o = Command::new(env!("CARGO_BIN_EXE_evhandfit"))
        .args(["demo", "--rrd", rrd.to_str().unwrap(), "--iwe-png", png.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "demo failed:\n{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let (before, after) = before_after(&stdout);
    assert!(after < before, "the fits made it worse: {before} -> {after} mm");
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", png.display());
    #[cfg(feature = "viz")]
    {
        let (entities, timelines, _) = rrd::entities_and_timelines(&std::fs::read(&rrd).unwrap());
        assert!(entities.contains(evhandfit::viz::paths::MESH), "no fitted mesh; found {entities:?}");
        for t in ["frame", "iteration"] {
            assert!(timelines.contains(t), "missing timeline {t}; found {timelines:?}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn empty_requests_are_refused_with_the_flag_named() {
    let mut cases = vec![(vec!["demo", "--frames", "0", "--no-rrd"], "--frames")];
    if cfg!(feature = "flownet") {
        cases.push((vec!["flownet", "eval", "--samples", "0"], "--samples"));
    }
    for (args, flag) in cases {
        let o = Command::new(env!("CARGO_BIN_EXE_evhandfit")).args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(flag), "{args:?}: the error does not name {flag}: {stderr}");
    }
}
