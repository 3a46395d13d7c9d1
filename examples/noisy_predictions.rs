//! Writes a predictions file for a sequence folder: every annotated frame's ground truth
//! perturbed by the paper's noise (`solve::perturb`: N(0, σ) on rotation, articulation and shape,
//! σ/20 m on translation), a stand-in for a network's predictions to track from
//! (`track --init external --predictions OUT`):
//! `cargo run --release --example noisy_predictions SEQ_DIR SIGMA SEED OUT.json`.
//! `RHO=ρ` correlates the errors over frames (a network's errors are not independent from frame
//! to frame): δ_k = ρ·δ_{k−1} + √(1 − ρ²)·ε_k in frame order, ε_k the independent noise, so each
//! frame's error keeps the same spread.
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use std::path::PathBuf;

use evhandfit::dataset::Sequence;
use evhandfit::predictions::{encode, Format, Prediction};
use evhandfit::solve::perturb;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    assert!(args.len() == 4, "usage: noisy_predictions SEQ_DIR SIGMA SEED OUT.json");
    let seq = Sequence::load(&PathBuf::from(&args[0])).expect("sequence folder");
    let (sigma, seed): (f64, u64) = (args[1].parse().expect("SIGMA"), args[2].parse().expect("SEED"));
    let out = PathBuf::from(&args[3]);
    let rho: f64 = std::env::var("RHO").ok().map(|v| v.parse().expect("RHO")).unwrap_or(0.0);
    let mut frames: Vec<_> = seq.frames.iter().filter(|f| f.params.is_some()).collect();
    frames.sort_by_key(|f| f.id);
    let mut delta: Option<Vec<f64>> = None;
    let preds: Vec<Prediction> = frames
        .iter()
        .map(|f| {
            let p = f.params.unwrap().to_vec();
            let eps: Vec<f64> =
                perturb(&f.params.unwrap(), sigma, seed * 100_000 + f.id as u64).to_vec().iter().zip(&p).map(|(a, b)| a - b).collect();
            let d: Vec<f64> = match &delta {
                Some(prev) => prev.iter().zip(&eps).map(|(a, e)| rho * a + (1.0 - rho * rho).sqrt() * e).collect(),
                None => eps,
            };
            let params = hand_model::HandParams::try_from_slice(&p.iter().zip(&d).map(|(a, b)| a + b).collect::<Vec<_>>()).unwrap();
            delta = Some(d);
            Prediction { frame: Some(f.id), t_us: Some(f.t_us), params }
        })
        .collect();
    let bytes = encode(&preds, Format::of(&out).expect("format")).expect("encode");
    std::fs::write(&out, bytes).expect("write");
    println!("{} predictions (σ = {sigma}) → {}", preds.len(), out.display());
}
