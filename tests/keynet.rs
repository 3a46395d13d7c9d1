//! The keypoint network: training lowers the loss, the shipped weights load and reach their
//! recorded held-out keypoint and depth errors, bad weights are refused with a typed error.
#![cfg(feature = "flownet")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::flownet::data::{training_gestures, EVAL_SEED};
use evhandfit::flownet::infer::NetInfo;
use evhandfit::flownet::keynet::{key_batch, KeyLossWeights, KeyTrainer, KeypointNet};
use evhandfit::flownet::keypoints::{generate_keys, held_out_ranges, held_out_wide_ranges, SceneRanges};
use evhandfit::flownet::train::{FlowNetError, TrainConfig};

/// 60 steps of batch 4 on 8 windows (32 px, width 8) lower the loss on those windows by ≥ 20 %.
#[test]
fn a_few_keypoint_training_steps_reduce_the_loss() {
    let model = hand_model::builtin::load().unwrap();
    let ranges = SceneRanges { size: 32, gestures: training_gestures(), ..SceneRanges::default() };
    let set = generate_keys(&model, &ranges, 3, 0..8);
    assert!(set.len() >= 6, "{} windows", set.len());
    let cfg = TrainConfig { width: 8, size: 32, batch: 4, steps: 60, lr: 3e-3, seed: 1, ..TrainConfig::default() };
    let mut t = KeyTrainer::new(cfg, KeyLossWeights::default());
    let first: f64 = (0..2).map(|_| t.step(&set).unwrap()).sum::<f64>() / 2.0;
    let mut last = 0.0;
    for k in 2..60 {
        let l = t.step(&set).unwrap();
        if k >= 58 {
            last += l / 2.0;
        }
    }
    eprintln!("loss {first:.4} → {last:.4}");
    assert!(last < 0.8 * first, "loss {first} → {last}");
}

/// The held-out keypoint and root-relative depth errors of the shipped weights on the first 40
/// windows of the held-out set (seed `EVAL_SEED`), recorded in docs/RESULTS.md (`evhandfit
/// keynet eval --samples 40 --json`: 4.8655 crop px, 12.024 mm; 3.6239 crop px in crops widened
/// up to 3×); margin 3 % (f32 sums may differ between machines).
const SHIPPED_ERROR_40: f64 = 4.8655;
const SHIPPED_DEPTH_MM_40: f64 = 12.024;
const SHIPPED_WIDE_ERROR_40: f64 = 3.6239;

#[test]
fn shipped_keypoint_weights_load_and_reach_the_recorded_error() {
    let net = KeypointNet::shipped().unwrap();
    let model = hand_model::builtin::load().unwrap();
    let held = generate_keys(&model, &held_out_ranges(net.info.size), EVAL_SEED, 0..40);
    assert!(held.len() >= 35);
    let s = net.evaluate(&held).unwrap();
    eprintln!("held-out keypoint error {:.4} (centre {:.4}) over {} windows", s.error_px, s.centre_px, held.len());
    assert!((s.error_px - SHIPPED_ERROR_40).abs() <= 0.03 * SHIPPED_ERROR_40, "error {} vs recorded {SHIPPED_ERROR_40}", s.error_px);
    assert!(s.error_px < 0.5 * s.centre_px, "the network must beat the crop's centre by 2×: {} vs {}", s.error_px, s.centre_px);
    assert!(s.mask_iou > 0.5, "mask IoU {}", s.mask_iou);
    eprintln!("held-out depth error {:.4} mm (all at the wrist's depth {:.4})", s.depth_mm, s.zero_depth_mm);
    assert!(
        (s.depth_mm - SHIPPED_DEPTH_MM_40).abs() <= 0.03 * SHIPPED_DEPTH_MM_40,
        "depth {} vs recorded {SHIPPED_DEPTH_MM_40}",
        s.depth_mm
    );
    assert!(s.depth_mm < 0.8 * s.zero_depth_mm, "the depths must beat the wrist's depth by 20 %: {} vs {}", s.depth_mm, s.zero_depth_mm);
    // In crops up to 3× wider than the tracking crop the hand is found as well (its error in
    // crop px shrinks with the hand).
    let wide = net.evaluate(&generate_keys(&model, &held_out_wide_ranges(net.info.size), EVAL_SEED, 0..40)).unwrap();
    eprintln!("widened crops: keypoint error {:.4} (centre {:.4})", wide.error_px, wide.centre_px);
    assert!(
        (wide.error_px - SHIPPED_WIDE_ERROR_40).abs() <= 0.03 * SHIPPED_WIDE_ERROR_40,
        "widened: error {} vs recorded {SHIPPED_WIDE_ERROR_40}",
        wide.error_px
    );
    assert!(wide.error_px < 0.3 * wide.centre_px, "widened: {} vs the centre's {}", wide.error_px, wide.centre_px);
}

#[test]
fn bad_keypoint_weights_are_refused() {
    let info = NetInfo { width: 16, size: 64, margin: 1.3 };
    assert!(matches!(KeypointNet::from_bytes(b"not safetensors", info), Err(FlowNetError::Weights(_))));
    // The FlowNet's weights have 2 channels out, not 64.
    let flow = std::fs::read(evhandfit::flownet::infer::SHIPPED_WEIGHTS).unwrap();
    assert!(matches!(KeypointNet::from_bytes(&flow, info), Err(FlowNetError::Weights(_))));
    let missing = KeypointNet::load(std::path::Path::new("/nonexistent/keynet.safetensors"));
    assert!(matches!(missing, Err(FlowNetError::Weights(m)) if m.contains("/nonexistent")));
    // Fine-tuning (`keynet train --init-weights`) starts from the shipped weights, and refuses
    // the FlowNet's.
    let cfg = TrainConfig { width: 16, size: 64, batch: 1, steps: 1, ..TrainConfig::default() };
    let shipped = std::fs::read(evhandfit::flownet::keynet::SHIPPED_KEYNET).unwrap();
    let t = KeyTrainer::resume(cfg.clone(), KeyLossWeights::default(), &shipped, 0).unwrap();
    assert_eq!(t.inner.step, 0);
    assert!(matches!(KeyTrainer::resume(cfg, KeyLossWeights::default(), &flow, 0), Err(FlowNetError::Weights(_))));
}

/// A sample of the wrong shape is refused with an error naming the part that is wrong.
#[test]
fn a_malformed_key_sample_is_refused_by_name() {
    let model = hand_model::builtin::load().unwrap();
    let ranges = SceneRanges { size: 32, gestures: training_gestures(), ..SceneRanges::default() };
    let mut s = generate_keys(&model, &ranges, 3, 0..1).pop().unwrap();
    let device = burn::tensor::Device::flex();
    assert!(key_batch(&[&s], 32, &device).is_ok());
    s.depth.pop();
    assert!(matches!(key_batch(&[&s], 32, &device), Err(FlowNetError::Shape(m)) if m.contains("20 depths")));
    assert!(matches!(key_batch(&[&s], 16, &device), Err(FlowNetError::Shape(m)) if m.contains("input values")));
}
