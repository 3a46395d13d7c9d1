//! # EvHandFit
//!
//! Tracks a hand in an event-camera stream by fitting MANO parameters to each window of events
//! (EvHandPose's Pose-to-IWE objectives, solved with analytic derivatives).
//!
//! Crate map (data flows one way, DESIGN.md):
//! - [`hand_model`] (workspace crate): the hand model, its Jacobians and files;
//! - [`camera`]: pinhole + OpenCV distortion, projection and its Jacobian, undistortion;
//! - [`events`]: event streams (struct of arrays), windows, filters, and the file readers and
//!   writers (AEDAT4, EVT3/EVT2, npz/npy, text);
//! - [`repr`]: ECI, LNES, voxel grid, time surface;
//! - [`raster`]: z-buffer rasteriser (triangle id + perspective-correct barycentrics per pixel);
//! - [`interp`]: parameter interpolation between frames (per-joint slerp) with Jacobians;
//! - [`iwe`]: images of warped events, focus measures, their adjoints;
//! - [`sim`]: the event simulator (renderer, pixel model, gestures);
//! - [`dataset`]: EvRealHands sequence folders (real and simulated);
//! - [`metrics`]: MPJPE, PA-MPJPE, PCK/AUC, 2D-MPJPE;
//! - [`preview`]: a small software renderer for pictures of the hand (PNG);
//! - `cli` (binary): the `evhandfit` commands.

pub mod ascending;
pub mod camera;
pub mod dataset;
pub mod events;
pub mod flow;
pub mod flownet;
pub mod interp;
pub mod iwe;
pub mod metrics;
pub mod objective;
pub mod predictions;
pub mod preview;
pub mod raster;
pub mod repr;
pub mod sim;
pub mod solve;
pub mod study;
pub mod track;
#[cfg(feature = "viz")]
pub mod viz;

pub use hand_model;
