//! The keypoint network: the FlowNet's U-Net ([`super::net`]) with 64 channels out on the same
//! voxel grid of the hand crop: 21 keypoint heatmaps, the hand's mask, 21 depth maps and 21
//! depth log-variance maps; its training loss and its inference.
//!
//! **Keypoints by soft-argmax.** Each heatmap's logits h_j are a distribution p_j = softmax(h_j)
//! over the crop's pixels; the keypoint is its mean k̂_j = Σ p_j(u, v)·(u, v) and its spread
//! s_j² = ½ Σ p_j ‖(u, v) − k̂_j‖² + s₀² (s₀ = ½ px) is the keypoint's σ², the confidence the fit
//! weights it by.
//!
//! **Root-relative depths** are read where the keypoint is: ẑ_j = Σ p_j d_j and
//! ln σ_{z,j}² = Σ p_j l_j from the depth map d_j and log-variance map l_j (p_j held fixed, so the
//! depth does not move the keypoints), in units of [`DEPTH_SCALE`]. The 2-D keypoints fix where
//! each joint is on its ray; the depths z_j − z₀ fix how far along the ray, which the bending of a
//! finger towards the camera otherwise leaves free.
//!
//! **Loss** per batch: the mean L1 keypoint error (crop px) plus `nll_weight` times the Gaussian
//! negative log-likelihood of the true keypoint, ‖k̂ − k‖²/(2s²) + ln s² (which makes the spread
//! match the error), plus `depth_weight` times the mean L1 depth error (units of DEPTH_SCALE)
//! plus `nll_weight` times its negative log-likelihood, plus `mask_weight` times the mask's mean
//! binary cross-entropy (softplus(x) − y·x on its logit x).

use burn::tensor::activation::{sigmoid, softmax, softplus};
use burn::tensor::{Device, Tensor, TensorData};
use hand_model::NUM_KEYPOINTS;

use super::data::{input_of, Crop, BINS};
use super::keypoints::KeySample;
use super::net::UNet;
use super::train::{load_into, FlowNetError, TrainConfig, Trainer};
use crate::camera::Camera;
use crate::events::Window;
use crate::objective::keypoints::Detections;

/// Channels out: the 21 heatmaps, the mask, the 21 depth maps, the 21 depth log-variances.
pub const OUTPUTS: usize = 3 * NUM_KEYPOINTS + 1;

/// s₀² (crop px²): the spread's floor.
const S0_SQ: f32 = 0.25;

/// The depth maps' unit (m): the network predicts (z_j − z₀) / DEPTH_SCALE.
pub const DEPTH_SCALE: f32 = 0.01;

/// The depth variance's floor (units of DEPTH_SCALE²).
const Z0_SQ: f32 = 0.01;

/// Weights of the loss's parts besides the L1 keypoint error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyLossWeights {
    /// Of the keypoints' and the depths' negative log-likelihoods.
    pub nll_weight: f64,
    /// Of the mask's cross-entropy.
    pub mask_weight: f64,
    /// Of the depths' L1 error.
    pub depth_weight: f64,
}

impl Default for KeyLossWeights {
    fn default() -> Self {
        Self { nll_weight: 0.1, mask_weight: 1.0, depth_weight: 1.0 }
    }
}

/// The heads of a prediction `[b, 64, N, N]`.
pub struct Heads {
    /// k̂ `[b, 21, 2]` (crop px).
    pub keypoints: Tensor<3>,
    /// s² `[b, 21]` (crop px²).
    pub var: Tensor<2>,
    /// ẑ `[b, 21]` (units of [`DEPTH_SCALE`]).
    pub depth: Tensor<2>,
    /// σ_z² `[b, 21]` (units of DEPTH_SCALE²).
    pub depth_var: Tensor<2>,
    /// Mask logits `[b, 1, N, N]`.
    pub mask: Tensor<4>,
}

/// The heads of a prediction (module doc).
pub fn decode(pred: Tensor<4>) -> Heads {
    let [b, _, n, _] = pred.dims();
    let device = pred.device();
    let maps = |c: usize| pred.clone().narrow(1, c, NUM_KEYPOINTS).reshape([b, NUM_KEYPOINTS, n * n]);
    let (heat, dmap, lmap) = (maps(0), maps(NUM_KEYPOINTS + 1), maps(2 * NUM_KEYPOINTS + 1));
    let mask = pred.narrow(1, NUM_KEYPOINTS, 1);
    let p = softmax(heat, 2);
    let u: Vec<f32> = (0..n * n).map(|k| (k % n) as f32).collect();
    let v: Vec<f32> = (0..n * n).map(|k| (k / n) as f32).collect();
    let gu = Tensor::<3>::from_data(TensorData::new(u, [1, 1, n * n]), &device);
    let gv = Tensor::<3>::from_data(TensorData::new(v, [1, 1, n * n]), &device);
    let mu = (p.clone() * gu.clone()).sum_dim(2);
    let mv = (p.clone() * gv.clone()).sum_dim(2);
    let eu2 = (p.clone() * gu.powf_scalar(2.0)).sum_dim(2);
    let ev2 = (p.clone() * gv.powf_scalar(2.0)).sum_dim(2);
    let var = (eu2 - mu.clone().powf_scalar(2.0) + ev2 - mv.clone().powf_scalar(2.0)).mul_scalar(0.5).add_scalar(S0_SQ);
    let fixed = p.detach();
    let depth = (fixed.clone() * dmap).sum_dim(2).reshape([b, NUM_KEYPOINTS]);
    let depth_var = (fixed * lmap).sum_dim(2).reshape([b, NUM_KEYPOINTS]).exp().add_scalar(Z0_SQ);
    Heads { keypoints: Tensor::cat(vec![mu, mv], 2), var: var.reshape([b, NUM_KEYPOINTS]), depth, depth_var, mask }
}

/// The loss (module doc) of a prediction against keypoints `[b, 21, 2]`, masks `[b, 1, N, N]`
/// and root-relative depths `[b, 21]` (m).
pub fn key_loss(pred: Tensor<4>, keypoints: Tensor<3>, mask: Tensor<4>, depth: Tensor<2>, w: &KeyLossWeights) -> Tensor<1> {
    let h = decode(pred);
    let d = h.keypoints - keypoints;
    let l1 = d.clone().abs().mean();
    let sq = d.powf_scalar(2.0).sum_dim(2).squeeze_dim::<2>(2);
    let nll = (sq / h.var.clone().mul_scalar(2.0) + h.var.log()).mean();
    let dz = h.depth - depth.div_scalar(DEPTH_SCALE);
    let z1 = dz.clone().abs().mean();
    let znll = (dz.powf_scalar(2.0) / h.depth_var.clone().mul_scalar(2.0) + h.depth_var.log()).mean();
    let bce = (softplus(h.mask.clone(), 1.0) - mask * h.mask).mean();
    l1 + (nll + znll).mul_scalar(w.nll_weight) + z1.mul_scalar(w.depth_weight) + bce.mul_scalar(w.mask_weight)
}

/// The tensors of a batch: input `[b, BINS, N, N]`, keypoints `[b, 21, 2]`, mask `[b, 1, N, N]`,
/// depths `[b, 21]`.
pub type KeyBatch = (Tensor<4>, Tensor<3>, Tensor<4>, Tensor<2>);

/// Stacks samples into a [`KeyBatch`].
pub fn key_batch(samples: &[&KeySample], n: usize, device: &Device) -> Result<KeyBatch, FlowNetError> {
    let b = samples.len();
    let (mut x, mut k, mut m, mut z) = (vec![], vec![], vec![], vec![]);
    for s in samples {
        for (what, got, want) in [
            ("input values", s.input.len(), BINS * n * n),
            ("keypoint coordinates", s.keypoints.len(), 2 * NUM_KEYPOINTS),
            ("mask values", s.mask.len(), n * n),
            ("depths", s.depth.len(), NUM_KEYPOINTS),
        ] {
            if got != want {
                return Err(FlowNetError::Shape(format!("a sample with {got} {what} for a {n}×{n} network (needs {want})")));
            }
        }
        x.extend_from_slice(&s.input);
        k.extend_from_slice(&s.keypoints);
        m.extend_from_slice(&s.mask);
        z.extend_from_slice(&s.depth);
    }
    Ok((
        Tensor::from_data(TensorData::new(x, [b, BINS, n, n]), device),
        Tensor::from_data(TensorData::new(k, [b, NUM_KEYPOINTS, 2]), device),
        Tensor::from_data(TensorData::new(m, [b, 1, n, n]), device),
        Tensor::from_data(TensorData::new(z, [b, NUM_KEYPOINTS]), device),
    ))
}

/// A training run of the keypoint network: [`Trainer`] with [`OUTPUTS`] channels out and [`key_loss`].
pub struct KeyTrainer {
    /// The run.
    pub inner: Trainer,
    /// The loss's weights.
    pub weights: KeyLossWeights,
}

impl KeyTrainer {
    /// A fresh network seeded with `cfg.seed`.
    pub fn new(cfg: TrainConfig, weights: KeyLossWeights) -> Self {
        Self { inner: Trainer::with_outputs(cfg, OUTPUTS), weights }
    }

    /// Continues from saved weights at step `step`.
    pub fn resume(cfg: TrainConfig, weights: KeyLossWeights, bytes: &[u8], step: usize) -> Result<Self, FlowNetError> {
        Ok(Self { inner: Trainer::resume_with_outputs(cfg, OUTPUTS, bytes, step)?, weights })
    }

    /// One optimiser step on the next batch of `train`; returns the batch's loss.
    pub fn step(&mut self, train: &[KeySample]) -> Result<f64, FlowNetError> {
        let idx = self.inner.batch_indices(train.len(), self.inner.step);
        let batch: Vec<&KeySample> = idx.iter().map(|&i| &train[i]).collect();
        let (x, k, m, z) = key_batch(&batch, self.inner.cfg.size, self.inner.device())?;
        let w = self.weights;
        Ok(self.inner.step_on(x, |pred| key_loss(pred, k, m, z, &w)))
    }
}

/// Errors of a keypoint network on a set ([`KeyScores`]).
pub fn key_evaluate(model: &UNet, set: &[KeySample], size: usize, device: &Device) -> Result<KeyScores, FlowNetError> {
    let mut sc = KeyScores::default();
    let (mut inter, mut union) = (0.0, 0.0);
    let c = 0.5 * (size as f64 - 1.0);
    for chunk in set.chunks(8) {
        let refs: Vec<&KeySample> = chunk.iter().collect();
        let (x, _, _, _) = key_batch(&refs, size, device)?;
        let h = decode(model.forward(x));
        let to_vec = |t: TensorData| t.try_to_vec::<f32>().map_err(|e| FlowNetError::Shape(format!("{e:?}")));
        let (k, var, mask) = (to_vec(h.keypoints.into_data())?, to_vec(h.var.into_data())?, to_vec(sigmoid(h.mask).into_data())?);
        let (z, zvar) = (to_vec(h.depth.into_data())?, to_vec(h.depth_var.into_data())?);
        for (b, s) in chunk.iter().enumerate() {
            for j in 0..NUM_KEYPOINTS {
                let (du, dv) = (
                    (k[(b * NUM_KEYPOINTS + j) * 2] - s.keypoints[2 * j]) as f64,
                    (k[(b * NUM_KEYPOINTS + j) * 2 + 1] - s.keypoints[2 * j + 1]) as f64,
                );
                let e = du.hypot(dv);
                // A 2-D isotropic Gaussian of per-axis σ: ‖d‖ ≤ rσ with probability 1 − exp(−r²/2).
                let sigma = (var[b * NUM_KEYPOINTS + j] as f64).sqrt();
                sc.error_px += e;
                sc.centre_px += (s.keypoints[2 * j] as f64 - c).hypot(s.keypoints[2 * j + 1] as f64 - c);
                sc.within_1s += f64::from(u8::from(e <= sigma));
                sc.within_2s += f64::from(u8::from(e <= 2.0 * sigma));
                sc.n += 1;
                if j > 0 {
                    let i = b * NUM_KEYPOINTS + j;
                    let ez = ((z[i] * DEPTH_SCALE - s.depth[j]) as f64).abs();
                    let sz = (zvar[i] as f64).sqrt() * DEPTH_SCALE as f64;
                    sc.depth_mm += 1e3 * ez;
                    sc.zero_depth_mm += 1e3 * (s.depth[j] as f64).abs();
                    sc.depth_within_1s += f64::from(u8::from(ez <= sz));
                    sc.depth_within_2s += f64::from(u8::from(ez <= 2.0 * sz));
                    sc.n_depth += 1;
                }
            }
            let plane = size * size;
            for q in 0..plane {
                let (p, t) = (mask[b * plane + q] > 0.5, s.mask[q] > 0.5);
                inter += f64::from(u8::from(p && t));
                union += f64::from(u8::from(p || t));
            }
        }
    }
    let n = sc.n.max(1) as f64;
    sc.error_px /= n;
    sc.centre_px /= n;
    sc.within_1s /= n;
    sc.within_2s /= n;
    let nz = sc.n_depth.max(1) as f64;
    sc.depth_mm /= nz;
    sc.zero_depth_mm /= nz;
    sc.depth_within_1s /= nz;
    sc.depth_within_2s /= nz;
    sc.mask_iou = if union > 0.0 { inter / union } else { 0.0 };
    Ok(sc)
}

/// See [`key_evaluate`].
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KeyScores {
    /// Mean keypoint error (crop px).
    pub error_px: f64,
    /// The same for every keypoint at the crop's centre (the no-learning baseline).
    pub centre_px: f64,
    /// Share of keypoint errors within the predicted σ (a calibrated 2-D Gaussian: 0.39).
    pub within_1s: f64,
    /// Within 2σ (calibrated: 0.86).
    pub within_2s: f64,
    /// Mask intersection over union.
    pub mask_iou: f64,
    /// Keypoints scored.
    pub n: usize,
    /// Mean root-relative depth error of keypoints 1–20 (mm).
    pub depth_mm: f64,
    /// The same for every keypoint at the wrist's depth (the no-learning baseline).
    pub zero_depth_mm: f64,
    /// Share of depth errors within the predicted σ_z (a calibrated 1-D Gaussian: 0.68).
    pub depth_within_1s: f64,
    /// Within 2σ_z (calibrated: 0.95).
    pub depth_within_2s: f64,
    /// Depths scored.
    pub n_depth: usize,
}

/// Where the shipped keypoint network lives (in the source tree).
pub const SHIPPED_KEYNET: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/keynet.safetensors");

/// A loaded keypoint network.
pub struct KeypointNet {
    model: UNet,
    /// Its shape.
    pub info: super::infer::NetInfo,
    device: Device,
}

impl KeypointNet {
    /// From safetensors bytes and the network's shape.
    pub fn from_bytes(bytes: &[u8], info: super::infer::NetInfo) -> Result<Self, FlowNetError> {
        let device = Device::flex();
        let mut model = UNet::with_outputs(BINS, info.width, OUTPUTS, &device);
        load_into(&mut model, bytes)?;
        Ok(Self { model, info, device })
    }

    /// From a weights file and its `.json` settings beside it (same stem).
    pub fn load(weights: &std::path::Path) -> Result<Self, FlowNetError> {
        let (bytes, info) = super::infer::read_weights(weights)?;
        Self::from_bytes(&bytes, info)
    }

    /// The weights shipped in `data/`.
    pub fn shipped() -> Result<Self, FlowNetError> {
        Self::load(std::path::Path::new(SHIPPED_KEYNET))
    }

    /// Scores on a set (see [`key_evaluate`]).
    pub fn evaluate(&self, set: &[KeySample]) -> Result<KeyScores, FlowNetError> {
        key_evaluate(&self.model, set, self.info.size, &self.device)
    }

    /// The keypoints of window [t0, t1] seen in `crop`, in sensor px with their σ (sensor px) and
    /// their root-relative depths with their σ (m), and the mask's probability per crop pixel
    /// `[N][N]`.
    pub fn detect(&self, w: &Window<'_>, (t0, t1): (i64, i64), crop: &Crop) -> Result<(Detections, Vec<f32>), FlowNetError> {
        let n = self.info.size;
        if crop.size != n {
            return Err(FlowNetError::Shape(format!("a {} px crop for a {n} px network", crop.size)));
        }
        let x = Tensor::<4>::from_data(TensorData::new(input_of(w, t0, t1, crop), [1, BINS, n, n]), &self.device);
        let h = decode(self.model.forward(x));
        let to_vec = |t: TensorData| t.try_to_vec::<f32>().map_err(|e| FlowNetError::Shape(format!("{e:?}")));
        let (k, var, mask) = (to_vec(h.keypoints.into_data())?, to_vec(h.var.into_data())?, to_vec(sigmoid(h.mask).into_data())?);
        let (z, zvar) = (to_vec(h.depth.into_data())?, to_vec(h.depth_var.into_data())?);
        let s = crop.scale();
        let uv = std::array::from_fn(|j| crop.to_sensor(k[2 * j] as f64, k[2 * j + 1] as f64));
        let sigma = std::array::from_fn(|j| (var[j] as f64).sqrt() * s);
        let scale = DEPTH_SCALE as f64;
        let depth = (std::array::from_fn(|j| z[j] as f64 * scale), std::array::from_fn(|j| (zvar[j] as f64).sqrt() * scale));
        Ok((Detections { uv, sigma, depth: Some(depth) }, mask))
    }

    /// [`KeypointNet::detect`] in the crop around φ's projected hand (at tracking time the
    /// previous frame's estimate): the hand crop the network was trained on (its margin around
    /// the hand's box) times `widen`.
    pub fn detect_around(
        &self,
        model: &hand_model::HandModel,
        cam: &Camera,
        w: &Window<'_>,
        span: (i64, i64),
        p: &hand_model::HandParams,
        widen: f64,
    ) -> Result<Detections, FlowNetError> {
        let crop = Crop::around_hand(model, cam, p, self.info.size, self.info.margin * widen)
            .ok_or_else(|| FlowNetError::Shape("the hand projects outside the image".into()))?;
        Ok(self.detect(w, span, &crop)?.0)
    }
}
