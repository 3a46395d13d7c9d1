//! Training and evaluation of the FlowNet on simulated sets ([`super::data`]).
//!
//! Loss per batch: the mean endpoint error ‖F̂ − F‖ over the hand pixels plus `off_weight` times
//! the mean over the others (whose target is zero), in units of [`FLOW_SCALE`] crop px, with
//! ‖·‖ smoothed as √(d² + 10⁻⁶). AdamW. Batches are drawn from the training set by a
//! permutation per epoch seeded with (seed, epoch): a run resumed from a checkpoint at step s
//! sees the same batches as an uninterrupted one (the optimiser's moments restart).

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::SeedableRng;

use super::data::{Sample, BINS};
use super::net::{UNet, FLOW_SCALE};

/// Training settings (the network's width and crop side are part of it: they shape the weights).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Base width c of the U-Net.
    pub width: usize,
    /// Crop side N.
    pub size: usize,
    /// Samples per batch.
    pub batch: usize,
    /// Optimiser steps.
    pub steps: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// Weight of the off-hand term.
    pub off_weight: f64,
    /// Seed of the initial weights and of the batch order.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self { width: 16, size: 64, batch: 8, steps: 2000, lr: 2e-3, off_weight: 0.1, seed: 0 }
    }
}

/// Errors of loading and saving weights.
#[derive(Debug, thiserror::Error)]
pub enum FlowNetError {
    /// The safetensors data could not be read into the network.
    #[error("FlowNet weights: {0}")]
    Weights(String),
    /// A sample's size does not match the network's.
    #[error("FlowNet input: {0}")]
    Shape(String),
}

/// Stacks samples into (input [b, BINS, N, N], target / FLOW_SCALE [b, 2, N, N], mask [b, 1, N, N]).
fn batch_tensors(samples: &[&Sample], n: usize, device: &Device) -> Result<(Tensor<4>, Tensor<4>, Tensor<4>), FlowNetError> {
    let b = samples.len();
    let (mut x, mut y, mut m) = (Vec::with_capacity(b * BINS * n * n), Vec::with_capacity(b * 2 * n * n), Vec::with_capacity(b * n * n));
    for s in samples {
        if s.input.len() != BINS * n * n || s.target.len() != 2 * n * n || s.mask.len() != n * n {
            return Err(FlowNetError::Shape(format!("a sample of {} input values for a {n}×{n} network", s.input.len())));
        }
        x.extend_from_slice(&s.input);
        y.extend(s.target.iter().map(|v| v / FLOW_SCALE));
        m.extend_from_slice(&s.mask);
    }
    Ok((
        Tensor::from_data(TensorData::new(x, [b, BINS, n, n]), device),
        Tensor::from_data(TensorData::new(y, [b, 2, n, n]), device),
        Tensor::from_data(TensorData::new(m, [b, 1, n, n]), device),
    ))
}

/// The loss of a prediction (see the module doc), as a 1-element tensor.
pub fn loss(pred: Tensor<4>, target: Tensor<4>, mask: Tensor<4>, off_weight: f64) -> Tensor<1> {
    let epe = (pred - target).powf_scalar(2.0).sum_dim(1).add_scalar(1e-6).sqrt();
    let off = mask.clone().neg().add_scalar(1.0);
    let on_mean = (epe.clone() * mask.clone()).sum() / mask.sum().add_scalar(1e-6);
    let off_mean = (epe * off.clone()).sum() / off.sum().add_scalar(1e-6);
    on_mean + off_mean * off_weight
}

/// A training run in progress.
pub struct Trainer {
    /// The network (on an autodiff device).
    pub model: UNet,
    optim: burn::optim::ModuleOptimizer,
    /// Settings.
    pub cfg: TrainConfig,
    /// Steps done.
    pub step: usize,
    device: Device,
}

impl Trainer {
    /// A fresh FlowNet seeded with `cfg.seed`.
    pub fn new(cfg: TrainConfig) -> Self {
        Self::with_outputs(cfg, 2)
    }

    /// A fresh U-Net of `outputs` channels out seeded with `cfg.seed` (the keypoint network).
    pub fn with_outputs(cfg: TrainConfig, outputs: usize) -> Self {
        // burn's initialisers draw from one process-wide generator: seeding and drawing are one
        // critical section, so that networks made on other threads cannot interleave.
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let device = Device::flex().autodiff();
        let model = {
            let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
            device.seed(cfg.seed);
            let m = UNet::with_outputs(BINS, cfg.width, outputs, &device);
            // Parameters are initialised lazily, at first use: one forward pass draws them all
            // now, in the network's order.
            let _ = m.forward(Tensor::zeros([1, BINS, 4, 4], &device));
            m
        };
        Self { model, optim: AdamWConfig::new().init(), cfg, step: 0, device }
    }

    /// Continues from saved weights at step `step`.
    pub fn resume(cfg: TrainConfig, weights: &[u8], step: usize) -> Result<Self, FlowNetError> {
        Self::resume_with_outputs(cfg, 2, weights, step)
    }

    /// [`Trainer::resume`] for a U-Net of `outputs` channels out.
    pub fn resume_with_outputs(cfg: TrainConfig, outputs: usize, weights: &[u8], step: usize) -> Result<Self, FlowNetError> {
        let mut t = Self::with_outputs(cfg, outputs);
        load_into(&mut t.model, weights)?;
        t.step = step;
        Ok(t)
    }

    /// The batch indices of step `step` (a seeded permutation per epoch).
    pub fn batch_indices(&self, n_train: usize, step: usize) -> Vec<usize> {
        let b = self.cfg.batch.max(1).min(n_train.max(1));
        let per_epoch = (n_train / b).max(1);
        let (epoch, k) = (step / per_epoch, step % per_epoch);
        let mut perm: Vec<usize> = (0..n_train).collect();
        perm.shuffle(&mut rand_pcg::Pcg64Mcg::seed_from_u64(self.cfg.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        perm[k * b..(k + 1) * b].to_vec()
    }

    /// One optimiser step on the next batch of `train`; returns the batch's loss.
    pub fn step(&mut self, train: &[Sample]) -> Result<f64, FlowNetError> {
        let idx = self.batch_indices(train.len(), self.step);
        let batch: Vec<&Sample> = idx.iter().map(|&i| &train[i]).collect();
        let (x, y, m) = batch_tensors(&batch, self.cfg.size, &self.device)?;
        let off_weight = self.cfg.off_weight;
        Ok(self.step_on(x, |pred| loss(pred, y, m, off_weight)))
    }

    /// The device the network lives on (for the input tensors of [`Trainer::step_on`]).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// One optimiser step on the batch `x` with the loss `loss(prediction)`; returns its value.
    pub fn step_on(&mut self, x: Tensor<4>, loss: impl FnOnce(Tensor<4>) -> Tensor<1>) -> f64 {
        let l = loss(self.model.forward(x));
        let value = l.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(l.backward(), &self.model);
        self.model = self.optim.step(self.cfg.lr, self.model.clone(), grads);
        self.step += 1;
        value
    }

    /// The mean loss over `set` (batches of 8, no update).
    pub fn loss_on(&self, set: &[Sample]) -> Result<f64, FlowNetError> {
        let (mut sum, mut n) = (0.0, 0);
        for chunk in set.chunks(8) {
            let refs: Vec<&Sample> = chunk.iter().collect();
            let (x, y, m) = batch_tensors(&refs, self.cfg.size, &self.device)?;
            sum += loss(self.model.forward(x), y, m, self.cfg.off_weight).into_scalar::<f32>() as f64 * chunk.len() as f64;
            n += chunk.len();
        }
        Ok(sum / n.max(1) as f64)
    }

    /// The weights as safetensors bytes.
    pub fn weights(&self) -> Result<Vec<u8>, FlowNetError> {
        save(&self.model)
    }
}

/// A network's weights as safetensors bytes.
pub fn save(model: &UNet) -> Result<Vec<u8>, FlowNetError> {
    // No metadata: burn keeps it in a HashMap, whose order would make the bytes differ run to run.
    let mut store = SafetensorsStore::from_bytes(None).clear_metadata();
    model.valid().save_into(&mut store).map_err(|e| FlowNetError::Weights(e.to_string()))?;
    store.get_bytes().map_err(|e| FlowNetError::Weights(e.to_string()))
}

/// Loads safetensors bytes into `model` (every tensor must be present and of its shape).
pub fn load_into(model: &mut UNet, bytes: &[u8]) -> Result<(), FlowNetError> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes.to_vec()));
    let r = model.load_from(&mut store).map_err(|e| FlowNetError::Weights(e.to_string()))?;
    if !r.errors.is_empty() || !r.missing.is_empty() {
        return Err(FlowNetError::Weights(format!("{} errors, missing {:?}", r.errors.len(), r.missing)));
    }
    Ok(())
}

/// Endpoint errors on a set, crop px per window: (mean over hand pixels of the prediction's,
/// the same for a zero prediction).
pub fn evaluate(model: &UNet, set: &[Sample], size: usize, device: &Device) -> Result<(f64, f64), FlowNetError> {
    let (mut sum, mut zero, mut n) = (0.0, 0.0, 0.0);
    for chunk in set.chunks(8) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let (x, _, _) = batch_tensors(&refs, size, device)?;
        let pred = model.forward(x).into_data().try_to_vec::<f32>().map_err(|e| FlowNetError::Shape(format!("{e:?}")))?;
        let plane = size * size;
        for (b, s) in chunk.iter().enumerate() {
            for k in 0..plane {
                if s.mask[k] > 0.0 {
                    let (px, py) = (pred[(2 * b) * plane + k] * FLOW_SCALE, pred[(2 * b + 1) * plane + k] * FLOW_SCALE);
                    let (tx, ty) = (s.target[k], s.target[plane + k]);
                    sum += (((px - tx).powi(2) + (py - ty).powi(2)) as f64).sqrt();
                    zero += ((tx * tx + ty * ty) as f64).sqrt();
                    n += 1.0;
                }
            }
        }
    }
    Ok(if n > 0.0 { (sum / n, zero / n) } else { (0.0, 0.0) })
}

/// Number of trainable values.
pub fn parameter_count(model: &UNet) -> usize {
    model.num_params()
}
