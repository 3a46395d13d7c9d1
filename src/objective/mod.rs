//! The Pose-to-IWE objectives (REFERENCE.md §5–8) with gradients w.r.t. both frames'
//! parameters: contrast maximisation ([`cm`]), the hand-edge terms ([`edge`]), the occluding contour
//! against the latest events ([`contour`]), the detected keypoints ([`keypoints`]), smoothness
//! ([`smooth`]) and their weighted total with the paper's and the reference code's presets
//! ([`total`]).

use hand_model::NUM_PARAMS;

pub mod cm;
pub mod contour;
pub mod edge;
pub mod keypoints;
pub mod smooth;
pub mod total;

/// What every loss term returns: its value L at the window's ends (φ₀, φ₁) and the gradients
/// ∂L/∂φ₀, ∂L/∂φ₁ (zero for an end the term does not read). The terms that are sums of squares
/// also give their residuals and rows (`edge::edge_residuals`, `smooth::smooth_residuals`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Term {
    /// L.
    pub loss: f64,
    /// ∂L/∂φ₀.
    pub d_phi0: [f64; NUM_PARAMS],
    /// ∂L/∂φ₁.
    pub d_phi1: [f64; NUM_PARAMS],
}

impl Term {
    /// A term of φ₁ alone.
    pub fn of_phi1(loss: f64, d_phi1: [f64; NUM_PARAMS]) -> Self {
        Self { loss, d_phi0: [0.0; NUM_PARAMS], d_phi1 }
    }
}
