//! # EvHandFit
//!
//! Tracks a hand in an event-camera stream by fitting MANO parameters to each window of events
//! (EvHandPose's Pose-to-IWE objectives, solved with analytic derivatives).
//!
//! Crate map, in the order data flows (docs/ARCHITECTURE.md):
//! - [`hand_model`] (workspace crate): the hand model, its Jacobians and files;
//! - [`camera`]: pinhole + OpenCV distortion, projection and its Jacobian, undistortion;
//! - [`events`]: event streams (struct of arrays), windows, filters, transforms, and the file
//!   readers and writers (AEDAT4, EVT3/EVT2, npz/npy, text);
//! - [`repr`]: ECI, LNES, voxel grid, time surface;
//! - [`raster`]: z-buffer rasteriser (triangle id + perspective-correct barycentrics per pixel),
//!   dense and at a set of pixels;
//! - [`interp`]: parameter interpolation between frames (per-joint slerp) with Jacobians;
//! - [`flow`]: the mesh flow and its adjoint; linear and vertex flow;
//! - [`iwe`]: images of warped events, focus measures, their adjoints;
//! - [`window`]: [`window::FitWindow`], one window of a fit as every stage takes it;
//! - [`objective`]: the contrast, hand-edge and smoothness terms and their weighted sum;
//! - [`solve`]: the fit of one window (trust region, Adam, L-BFGS inside the joint limits),
//!   uncertainty, the two windows of a triple under one velocity;
//! - [`track`], [`refine`], [`predictions`]: sequences window by window; a network's
//!   predictions refined both ways in time; prediction files;
//! - [`flownet`]: the learned initialiser;
//! - [`sim`]: the event simulator (renderer, pixel model, gestures);
//! - [`dataset`]: EvRealHands sequence folders (real and simulated);
//! - [`metrics`]: MPJPE, PA-MPJPE, PCK/AUC, 2-D errors;
//! - [`study`]: the paper's fitting studies;
//! - [`viz`] (feature `viz`): the Rerun log of every iteration;
//! - [`preview`]: a small software renderer for pictures of the hand (PNG);
//! - [`ascending`]: sorting by marking (the subsample's indices, pixel sets);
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
pub mod refine;
pub mod repr;
pub mod sim;
pub mod solve;
pub mod start;
pub mod study;
pub mod track;
#[cfg(feature = "viz")]
pub mod viz;
pub mod window;

pub use hand_model;
