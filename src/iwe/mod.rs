//! Images of warped events (IWE) and focus measures (REFERENCE.md §5), with adjoints.
//!
//! Each event i at pixel x_i, normalised time t̃_i = (t_i − t0)/(t1 − t0), with flow F_i (px per
//! window), is warped to the reference time t_ref (1 = window end: forward IWE; 0 = start:
//! backward IWE): x′_i = x_i + (t_ref − t̃_i)·F_i, and voted bilinearly into channel 0 (ON) or
//! 1 (OFF): I_c(p) += Π_d max(0, 1 − |x′_d − p_d|). Neighbours outside the image are dropped;
//! counts are not normalised.
//!
//! Adjoint: for an image gradient G = ∂L/∂I, ∂L/∂x′_i = Σ_p G(p) ∂w_p/∂x′_i (the bilinear
//! weights are piecewise linear: the derivative is taken inside the cell, and the cell an event
//! falls in is frozen within one evaluation), and ∂L/∂F_i = (t_ref − t̃_i)·∂L/∂x′_i.
//!
//! Focus measures of a 2-channel image of N pixels per channel, with their gradients ∂f/∂I:
//! - variance (the paper's): Var = (1/2N) Σ_c Σ_p (I_c(p) − μ_c)², ∂Var/∂I_c(p) = (I_c(p) − μ_c)/N;
//! - normalised variance Var/μ², μ the mean over both channels;
//! - gradient magnitude (1/2N) Σ_c Σ_p |∇I_c(p)|², forward differences inside the image.

use crate::events::Window;

/// A two-channel image `[channel][row][column]`, f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Iwe {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Values, channel 0 ON, channel 1 OFF.
    pub data: Vec<f64>,
}

impl Iwe {
    /// Zeros.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0.0; 2 * width * height] }
    }

    /// Value at (channel, row, column).
    pub fn at(&self, c: usize, y: usize, x: usize) -> f64 {
        self.data[(c * self.height + y) * self.width + x]
    }
}

/// Normalised event times t̃ = (t − t0)/(t1 − t0).
pub fn normalised_times(w: &Window<'_>, t0: i64, t1: i64) -> Vec<f64> {
    let span = (t1 - t0).max(1) as f64;
    w.t.iter().map(|&t| (t - t0) as f64 / span).collect()
}

/// Warped position x′ = x + δ + (t_ref − t̃)·F of an event at pixel (x, y) with sub-pixel
/// offset δ ([`dither`]; 0 without).
#[inline]
fn warped(x: u16, y: u16, d: [f64; 2], tt: f64, f: [f64; 2], t_ref: f64) -> [f64; 2] {
    [x as f64 + d[0] + (t_ref - tt) * f[0], y as f64 + d[1] + (t_ref - tt) * f[1]]
}

/// ⌊x⌋ of a voting position as a cell and as an f64, without a float-to-integer conversion
/// (which baseline x86-64 cannot vectorise at 64 bits, and which Rust's saturating `as` pads
/// with fix-ups): adding M = 1.5·2⁵² rounds x to the nearest integer r and leaves r in the low
/// bits of the sum, read off by an integer subtraction of the bit patterns; ⌊x⌋ = r − [r > x].
/// Exact for |x| < 2⁵¹; beyond (and for NaN), the cell 2⁶⁰, outside any image, and for a
/// non-finite x a non-finite fraction x − ⌊x⌋ (no vote).
#[inline(always)]
fn floor_cell(x: f64) -> (i64, f64) {
    const M: f64 = 6_755_399_441_055_744.0;
    const EXACT: f64 = 2_251_799_813_685_248.0;
    let t = x + M;
    let r = t - M;
    let down = (r > x) as i64;
    let cell = (t.to_bits() as i64).wrapping_sub(M.to_bits() as i64).wrapping_sub(down);
    (if x.abs() < EXACT { cell } else { 1 << 60 }, r - down as f64)
}

/// The sub-pixel dither of an event: an offset δ uniform in [−½, ½)² drawn from a hash of
/// (t, x, y, p, seed), so the same event gets the same offset in every window, subsample and
/// evaluation. An event camera reports the pixel an edge crossed, not where in it: warping
/// from a uniform position in the pixel instead of its centre removes the lattice the events
/// otherwise share. Without it, at zero flow (φ₁ = φ₀, the start of `track --init previous`)
/// every event sits on a pixel centre, and any motion spreads its bilinear vote: the
/// contrast falls linearly in every direction, a cusp that holds the solvers (docs/RESULTS.md,
/// "Why the presets are what they are").
pub fn dither(t: i64, x: u16, y: u16, p: bool, seed: u64) -> [f64; 2] {
    let mix = |mut h: u64| {
        // splitmix64's finaliser.
        h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        h ^ (h >> 31)
    };
    let h = mix(mix(t as u64 ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)) ^ ((x as u64) << 32 | (y as u64) << 1 | p as u64));
    let unit = |b: u64| (b >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
    [unit(h), unit(mix(h))]
}

/// A window's events and how they are warped: each event's normalised time t̃_i, flow F_i (px
/// per window) and, optionally, sub-pixel offset δ_i ([`dither`]; `None`: from the pixel
/// centres), all indexed like the events.
#[derive(Debug, Clone, Copy)]
pub struct Warp<'a> {
    /// The events.
    pub events: Window<'a>,
    /// Normalised times t̃ ([`normalised_times`]).
    pub tt: &'a [f64],
    /// Per-event flow.
    pub flow: &'a [[f64; 2]],
    /// Per-event offsets, or none.
    pub offset: Option<&'a [[f64; 2]]>,
}

/// The IWE at `t_ref` of the events with per-event flow `flow` (px per window) and normalised
/// times `tt`, on a `width`×`height` image, each event warped from its position (its pixel
/// and sub-pixel offset).
pub fn warp_and_vote(w: &Window<'_>, tt: &[f64], flow: &[[f64; 2]], t_ref: f64, width: usize, height: usize) -> Iwe {
    let mut s = SparseIwe::default();
    let mut offsets = vec![];
    s.vote(&Warp { events: *w, tt, flow, offset: w.subpixel_offsets(&mut offsets) }, t_ref, (width, height), None);
    s.iwe
}

/// The voting cell (⌊x′⌋, ⌊y′⌋) of every event: what one evaluation freezes.
/// `offset`: each event's dither δ ([`dither`]), or `None`.
pub fn voting_cells(w: &Window<'_>, tt: &[f64], flow: &[[f64; 2]], t_ref: f64, offset: Option<&[[f64; 2]]>) -> Vec<[f64; 2]> {
    voting_cells_scaled(w, tt, flow, t_ref, offset, 1)
}

/// [`voting_cells`] on a grid of `scale` × `scale` pixel cells ([`SparseIwe::vote_pair`]):
/// (⌊x′/s⌋, ⌊y′/s⌋).
pub fn voting_cells_scaled(
    w: &Window<'_>,
    tt: &[f64],
    flow: &[[f64; 2]],
    t_ref: f64,
    offset: Option<&[[f64; 2]]>,
    scale: usize,
) -> Vec<[f64; 2]> {
    let d = |i: usize| offset.map_or([0.0; 2], |o| o[i]);
    let k = 1.0 / scale.max(1) as f64;
    (0..w.len()).map(|i| warped(w.x[i], w.y[i], d(i), tt[i], flow[i], t_ref).map(|u| (u * k).floor())).collect()
}

mod focus;
mod sparse;

pub use focus::{focus_with_gradient, variance_and_means, Focus};
pub use sparse::{SparseIwe, VarianceGradient};
