//! The learned FlowNet: a small U-Net that predicts the hand's optical flow over a
//! window from the voxel grid of the hand crop, trained here on simulated events against the
//! mesh flow at ground truth, and the flow→pose initialiser that turns a predicted flow into a
//! starting point for the objective solver.
//!
//! - [`data`]: the crop, the network's input and target, simulated training sets;
//! - [`net`], [`train`], [`infer`]: the network in burn (CPU "flex" backend), its training and
//!   inference (feature `flownet`);
//! - [`init`]: flow → pose by Levenberg–Marquardt on the mesh flow (no network needed);
//! - [`keypoints`], [`keynet`]: the keypoint network (the same U-Net with 21 keypoint heatmaps,
//!   the hand's mask and 21 root-relative depths out), its randomised simulated training sets,
//!   its training and inference.

pub mod data;
#[cfg(feature = "flownet")]
pub mod infer;
pub mod init;
#[cfg(feature = "flownet")]
pub mod keynet;
pub mod keypoints;
#[cfg(feature = "flownet")]
pub mod net;
#[cfg(feature = "flownet")]
pub mod train;
