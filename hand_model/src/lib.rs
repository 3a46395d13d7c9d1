//! # hand_model
//!
//! A MANO-compatible hand model for fitting: forward kinematics (vertices, 16 chain joints,
//! 21 keypoints, normals) with exact, hand-written Jacobians w.r.t. all 61 parameters
//! φ = [trans 3, global_orient 3, pose 45, betas 10]; loaders for the original MANO `.pkl`
//! (read directly, no Python) and `.npz`; a built-in, licence-free open hand on MANO's rest
//! skeleton; rotation utilities; anatomical joint limits; left/right mirroring.
//!
//! ```
//! use hand_model::{builtin, HandParams, KeypointOrder};
//! let model = builtin::load()?;
//! let out = model.forward(&HandParams::zeros());
//! assert_eq!(out.vertices.len(), 778);
//! let kp = out.keypoints(KeypointOrder::OpenPose);
//! assert!((kp[0][0] - 0.09567).abs() < 1e-9); // the wrist of MANO's rest skeleton
//! # Ok::<(), hand_model::ModelError>(())
//! ```

mod blocks;
pub mod builtin;
pub mod cpu;
mod dims;
pub mod error;
pub mod forward;
pub mod io;
mod kernels;
pub mod keypoints;
mod kinematics;
pub mod limits;
pub mod model;
pub mod params;
pub mod rotation;
pub mod testing;
mod vjp;

pub use error::ModelError;
pub use forward::{HandJacobian, HandOutput};
pub use keypoints::{KeypointOrder, NUM_KEYPOINTS};
pub use limits::JointLimits;
pub use model::{HandModel, LoadOptions, Side, NUM_BETAS, NUM_JOINTS, NUM_POSE};
pub use params::{HandParams, NUM_PARAMS};
