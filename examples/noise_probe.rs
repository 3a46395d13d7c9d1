//! Prints the objective's terms along a small random direction from a perturbed start, to see
//! how smooth each term is at small scales: `cargo run --release --example noise_probe`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use evhandfit::objective::total::{objective_with_gradient, ObjectiveConfig};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::solve::perturb;
use hand_model::HandParams;

fn main() {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.4, 1.0, 3);
    let sim = simulate(&model, &motion, &sc, 1.0, 3);
    let (t0, t1) = (166_667, 233_334);
    let (p0, gt) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
    let init = perturb(&gt, 0.16, 8841);
    let dir = perturb(&HandParams::zeros(), 1.0, 5).to_vec();
    let w = sim.events.window(t0, t1);
    let cfg = ObjectiveConfig::paper();
    for k in 0..=10 {
        let s = k as f64 * 1e-4;
        let v: Vec<f64> = init.to_vec().iter().zip(&dir).map(|(a, d)| a + s * d).collect();
        let t = objective_with_gradient(&model, &sc.camera, &w, t0, t1, &p0, &HandParams::try_from_slice(&v).unwrap(), &cfg).0;
        println!(
            "s {s:.4}: cm {:.5} (fw {:.5} bw {:.5}) edge {:.4} ({} pairs) smooth {:.5} total {:.5}",
            t.cm, t.focus_fw, t.focus_bw, t.edge, t.edge_pairs, t.smooth, t.total
        );
    }
}
