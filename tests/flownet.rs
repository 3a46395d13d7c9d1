//! The FlowNet: training lowers the loss, the shipped weights load and reach their recorded
//! held-out endpoint error, bad weights are refused with a typed error.
#![cfg(feature = "flownet")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::flownet::data::{generate, held_out_config, training_gestures, DataConfig, EVAL_SEED};
use evhandfit::flownet::infer::{FlowNet, NetInfo};
use evhandfit::flownet::train::{FlowNetError, TrainConfig, Trainer};

/// 40 steps of batch 4 on 8 windows (32 px, width 8) lower the loss on those windows by ≥ 20 %.
#[test]
fn a_few_training_steps_reduce_the_loss() {
    let model = hand_model::builtin::load().unwrap();
    let data = DataConfig { size: 32, gestures: training_gestures(), ..DataConfig::default() };
    let set = generate(&model, &data, 3, 0..8);
    assert!(set.len() >= 6, "{} windows", set.len());
    let mut t = Trainer::new(TrainConfig { width: 8, size: 32, batch: 4, steps: 40, lr: 3e-3, seed: 1, ..TrainConfig::default() });
    let before = t.loss_on(&set).unwrap();
    for _ in 0..40 {
        t.step(&set).unwrap();
    }
    let after = t.loss_on(&set).unwrap();
    eprintln!("loss {before:.4} → {after:.4}");
    assert!(after < 0.8 * before, "loss {before} → {after}");
}

/// Training is seeded: the same settings give the same weights.
#[test]
fn training_is_deterministic() {
    let model = hand_model::builtin::load().unwrap();
    let data = DataConfig { size: 16, gestures: training_gestures(), ..DataConfig::default() };
    let set = generate(&model, &data, 4, 0..4);
    let run = || {
        let mut t = Trainer::new(TrainConfig { width: 4, size: 16, batch: 2, steps: 3, seed: 7, ..TrainConfig::default() });
        for _ in 0..3 {
            t.step(&set).unwrap();
        }
        t.weights().unwrap()
    };
    let fresh = || Trainer::new(TrainConfig { width: 4, size: 16, seed: 7, ..TrainConfig::default() }).weights().unwrap();
    assert_eq!(fresh(), fresh(), "initial weights differ");
    assert_eq!(run(), run());
}

/// The held-out EPE of the shipped weights on the first 40 windows of the held-out set (seed
/// `EVAL_SEED`), recorded in docs/RESULTS.md (`evhandfit flownet eval --samples 40`: 1.8413 in
/// both the test and the release build); margin 3 % (f32 sums may differ between machines).
const SHIPPED_EPE_40: f64 = 1.8413;

#[test]
fn shipped_weights_load_and_reach_the_recorded_epe() {
    let net = FlowNet::shipped().unwrap();
    let model = hand_model::builtin::load().unwrap();
    let held = generate(&model, &held_out_config(net.info.size), EVAL_SEED, 0..40);
    assert!(held.len() >= 35);
    let (epe, zero) = net.evaluate(&held).unwrap();
    eprintln!("held-out EPE {epe:.4} (zero flow {zero:.4}) over {} windows", held.len());
    assert!((epe - SHIPPED_EPE_40).abs() <= 0.03 * SHIPPED_EPE_40, "EPE {epe} vs recorded {SHIPPED_EPE_40}");
    assert!(epe < 0.5 * zero, "the network must beat predicting no motion by 2×: {epe} vs {zero}");
}

#[test]
fn bad_weights_are_refused_with_a_typed_error() {
    let info = NetInfo { width: 8, size: 32, margin: 1.3 };
    assert!(matches!(FlowNet::from_bytes(b"not safetensors", info), Err(FlowNetError::Weights(_))));
    // Weights of another width.
    let other = Trainer::new(TrainConfig { width: 4, size: 32, ..TrainConfig::default() }).weights().unwrap();
    assert!(matches!(FlowNet::from_bytes(&other, info), Err(FlowNetError::Weights(_))));
    // Truncated.
    let good = Trainer::new(TrainConfig { width: 8, size: 32, ..TrainConfig::default() }).weights().unwrap();
    assert!(FlowNet::from_bytes(&good, info).is_ok());
    assert!(matches!(FlowNet::from_bytes(&good[..good.len() / 2], info), Err(FlowNetError::Weights(_))));
    // A missing file names it.
    let e = FlowNet::load(std::path::Path::new("/nonexistent/flownet.safetensors")).err().unwrap();
    assert!(e.to_string().contains("/nonexistent/flownet.safetensors"), "{e}");
}

#[test]
fn inputs_of_the_wrong_size_are_refused() {
    let info = NetInfo { width: 4, size: 16, margin: 1.3 };
    let w = Trainer::new(TrainConfig { width: 4, size: 16, ..TrainConfig::default() }).weights().unwrap();
    let net = FlowNet::from_bytes(&w, info).unwrap();
    assert!(matches!(net.predict_input(&[0.0; 10]), Err(FlowNetError::Shape(_))));
    assert_eq!(net.predict_input(&vec![0.0; 5 * 16 * 16]).unwrap().len(), 2 * 16 * 16);
}
