//! The Pose-to-IWE objectives (REFERENCE.md §5–8) with gradients w.r.t. both frames'
//! parameters. So far: contrast maximisation ([`cm`]); the hand-edge and smoothness terms and
//! the weighted total follow.

pub mod cm;
pub mod edge;
pub mod smooth;
