//! The model's dimensions, a leaf module every other one can use (the blocks, the kernels and
//! the model itself).

/// Joints of the kinematic tree (MANO native order).
pub const NUM_JOINTS: usize = 16;
/// Shape coefficients β.
pub const NUM_BETAS: usize = 10;
/// Articulation parameters (15 joints × axis-angle).
pub const NUM_POSE: usize = 45;
/// Pose-corrective features: (R_j − I) for joints 1..15, 9 each.
pub const NUM_POSE_FEATURES: usize = 135;
