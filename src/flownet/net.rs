//! The FlowNet: a three-level U-Net from the B-bin voxel grid of the hand crop (B × N × N) to
//! the hand's flow over the window (2 × N × N, crop px per window, divided by [`FLOW_SCALE`]).
//!
//! Level 1 (N): two conv3×3 of width c; level 2 (N/2): a stride-2 conv3×3 to 2c, a conv3×3;
//! level 3 (N/4): stride-2 to 4c, a conv3×3; then two ConvTranspose k2 s2 up-steps, each
//! concatenated with the skip of its level and fused by a conv3×3; a 1×1 conv to 2 channels.
//! ReLU after every conv but the last. c = 16 gives 105 k parameters.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::PaddingConfig2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// The network predicts flow / FLOW_SCALE (keeps its outputs of order 1).
pub const FLOW_SCALE: f32 = 8.0;

/// The U-Net.
#[derive(Module, Debug)]
pub struct UNet {
    e1a: Conv2d,
    e1b: Conv2d,
    d1: Conv2d,
    e2: Conv2d,
    d2: Conv2d,
    e3: Conv2d,
    u2: ConvTranspose2d,
    f2: Conv2d,
    u1: ConvTranspose2d,
    f1: Conv2d,
    out: Conv2d,
}

fn conv3(cin: usize, cout: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3]).with_stride([stride, stride]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device)
}

fn up(cin: usize, cout: usize, device: &Device) -> ConvTranspose2d {
    ConvTranspose2dConfig::new([cin, cout], [2, 2]).with_stride([2, 2]).init(device)
}

impl UNet {
    /// A freshly initialised network of base width `c` on `bins` input channels. Burn's
    /// initialisers draw from its global generator: seed it first (`Device::seed`) for a
    /// reproducible start.
    pub fn new(bins: usize, c: usize, device: &Device) -> Self {
        Self::with_outputs(bins, c, 2, device)
    }

    /// The same U-Net with `outputs` channels out (the keypoint network's heads,
    /// [`super::keynet`]).
    pub fn with_outputs(bins: usize, c: usize, outputs: usize, device: &Device) -> Self {
        Self {
            e1a: conv3(bins, c, 1, device),
            e1b: conv3(c, c, 1, device),
            d1: conv3(c, 2 * c, 2, device),
            e2: conv3(2 * c, 2 * c, 1, device),
            d2: conv3(2 * c, 4 * c, 2, device),
            e3: conv3(4 * c, 4 * c, 1, device),
            u2: up(4 * c, 2 * c, device),
            f2: conv3(4 * c, 2 * c, 1, device),
            u1: up(2 * c, c, device),
            f1: conv3(2 * c, c, 1, device),
            out: Conv2dConfig::new([c, outputs], [1, 1]).init(device),
        }
    }

    /// [batch, bins, N, N] → [batch, outputs, N, N] (N divisible by 4).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s1 = relu(self.e1b.forward(relu(self.e1a.forward(x))));
        let s2 = relu(self.e2.forward(relu(self.d1.forward(s1.clone()))));
        let s3 = relu(self.e3.forward(relu(self.d2.forward(s2.clone()))));
        let u2 = relu(self.u2.forward(s3));
        let f2 = relu(self.f2.forward(Tensor::cat(vec![u2, s2], 1)));
        let u1 = relu(self.u1.forward(f2));
        let f1 = relu(self.f1.forward(Tensor::cat(vec![u1, s1], 1)));
        self.out.forward(f1)
    }
}
