//! Writes a predictions file for a sequence folder: every annotated frame's ground truth
//! perturbed by the paper's noise (`solve::perturb`: N(0, σ) on rotation, articulation and shape,
//! σ/20 m on translation), a stand-in for a network's predictions to track from
//! (`track --init external --predictions OUT`):
//! `cargo run --release --example noisy_predictions SEQ_DIR SIGMA SEED OUT.json`.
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
    let preds: Vec<Prediction> = seq
        .frames
        .iter()
        .filter_map(|f| {
            let p = f.params?;
            Some(Prediction { frame: Some(f.id), t_us: Some(f.t_us), params: perturb(&p, sigma, seed * 100_000 + f.id as u64) })
        })
        .collect();
    let bytes = encode(&preds, Format::of(&out).expect("format")).expect("encode");
    std::fs::write(&out, bytes).expect("write");
    println!("{} predictions (σ = {sigma}) → {}", preds.len(), out.display());
}
