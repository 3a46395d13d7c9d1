//! The Pose-to-IWE objectives (REFERENCE.md §5–8) with gradients w.r.t. both frames'
//! parameters: contrast maximisation ([`cm`]), the hand-edge terms ([`edge`]), smoothness
//! ([`smooth`]) and their weighted total with the paper's and the reference code's presets
//! ([`total`]).

pub mod cm;
pub mod edge;
pub mod smooth;
pub mod total;
