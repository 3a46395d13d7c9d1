//! # EvHandFit
//!
//! Tracks a hand in an event-camera stream by fitting MANO parameters to each window of events
//! (EvHandPose's Pose-to-IWE objectives, solved with analytic derivatives).
//!
//! Crate map (data flows one way, DESIGN.md):
//! - [`hand_model`] (workspace crate): the hand model, its Jacobians and files;
//! - [`camera`]: pinhole + OpenCV distortion, projection and its Jacobian, undistortion;
//! - [`metrics`]: MPJPE, PA-MPJPE, PCK/AUC, 2D-MPJPE;
//! - [`preview`]: a small software renderer for pictures of the hand (PNG);
//! - `cli` (binary): the `evhandfit` commands.

pub mod camera;
pub mod dataset;
pub mod events;
pub mod interp;
pub mod metrics;
pub mod preview;
pub mod raster;
pub mod repr;
pub mod sim;

pub use hand_model;
