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
use crate::raster::floor_i;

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

/// Warped position of event i.
#[inline]
fn warped(x: u16, y: u16, tt: f64, f: [f64; 2], t_ref: f64) -> [f64; 2] {
    [x as f64 + (t_ref - tt) * f[0], y as f64 + (t_ref - tt) * f[1]]
}

/// The IWE at `t_ref` of the events with per-event flow `flow` (px per window) and normalised
/// times `tt`, on a `width`×`height` image.
pub fn warp_and_vote(w: &Window<'_>, tt: &[f64], flow: &[[f64; 2]], t_ref: f64, width: usize, height: usize) -> Iwe {
    let mut s = SparseIwe::default();
    s.vote(w, tt, flow, t_ref, width, height, None);
    s.iwe
}

/// The voting cell (⌊x′⌋, ⌊y′⌋) of every event: what one evaluation freezes.
pub fn voting_cells(w: &Window<'_>, tt: &[f64], flow: &[[f64; 2]], t_ref: f64) -> Vec<[f64; 2]> {
    (0..w.len()).map(|i| warped(w.x[i], w.y[i], tt[i], flow[i], t_ref).map(f64::floor)).collect()
}

/// An IWE voted in place, for evaluations in a loop: the full image is kept across calls and
/// only the pixels events voted into are written (and cleared at the next vote), so a vote, the
/// variance and the voting adjoint cost O(events), not O(pixels). Each event's voting cell and
/// fractional position are kept for the adjoint. [`warp_and_vote`] is a fresh one.
#[derive(Debug, Clone)]
pub struct SparseIwe {
    /// The image (zero outside [`SparseIwe::support`]).
    pub iwe: Iwe,
    support: Vec<u32>,
    seen: Vec<bool>,
    /// Per event: the voting cell (⌊x′⌋, ⌊y′⌋), or `i64::MIN` for a non-finite position.
    cell: Vec<[i64; 2]>,
    /// Per event: x′ − cell.
    frac: Vec<[f64; 2]>,
}

impl Default for SparseIwe {
    fn default() -> Self {
        Self { iwe: Iwe::zeros(0, 0), support: vec![], seen: vec![], cell: vec![], frac: vec![] }
    }
}

impl SparseIwe {
    /// Votes the events, replacing the previous image. `cells` gives each event's voting cell
    /// (`None`: the cell its warped position falls in). With given cells the weights are the
    /// cells' bilinear functions extended linearly, the function whose derivative
    /// [`SparseIwe::adjoint_with`] is; events warped onto a cell boundary (e.g. those with
    /// t̃ = t_ref, which do not move) make the IWE's derivative one-sided there.
    #[allow(clippy::too_many_arguments)]
    pub fn vote(
        &mut self,
        w: &Window<'_>,
        tt: &[f64],
        flow: &[[f64; 2]],
        t_ref: f64,
        width: usize,
        height: usize,
        cells: Option<&[[f64; 2]]>,
    ) {
        if self.iwe.width != width || self.iwe.height != height {
            self.iwe = Iwe::zeros(width, height);
            self.seen = vec![false; 2 * width * height];
            self.support.clear();
        }
        for &k in &self.support {
            self.iwe.data[k as usize] = 0.0;
            self.seen[k as usize] = false;
        }
        self.support.clear();
        // Every event gets its cell and fraction written below.
        self.cell.resize(w.len(), [0; 2]);
        self.frac.resize(w.len(), [0.0; 2]);
        let plane = width * height;
        let (wi, hi) = (width as i64, height as i64);
        let (data, seen, support) = (&mut self.iwe.data, &mut self.seen, &mut self.support);
        let mut add = |k: usize, wt: f64| {
            data[k] += wt;
            if !seen[k] {
                seen[k] = true;
                support.push(k as u32);
            }
        };
        for (i, (cell, frac)) in self.cell.iter_mut().zip(self.frac.iter_mut()).enumerate() {
            let [u, v] = warped(w.x[i], w.y[i], tt[i], flow[i], t_ref);
            if !(u.is_finite() && v.is_finite()) {
                *cell = [i64::MIN; 2];
                *frac = [0.0; 2];
                continue;
            }
            let [u0, v0] = cells.map_or([floor_i(u) as i64, floor_i(v) as i64], |c| [c[i][0] as i64, c[i][1] as i64]);
            let (fu, fv) = (u - u0 as f64, v - v0 as f64);
            *cell = [u0, v0];
            *frac = [fu, fv];
            let base = if w.p[i] { 0 } else { plane };
            if fu == 0.0 && fv == 0.0 {
                // On the cell's corner (an event that does not move): all the weight on one
                // pixel, the other three weights are exactly 0.
                if u0 >= 0 && v0 >= 0 && u0 < wi && v0 < hi {
                    add(base + v0 as usize * width + u0 as usize, 1.0);
                }
                continue;
            }
            let weights = [(1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv];
            if u0 >= 0 && v0 >= 0 && u0 + 1 < wi && v0 + 1 < hi {
                // All four neighbours inside.
                let k = base + v0 as usize * width + u0 as usize;
                for (off, wt) in [0, 1, width, width + 1].into_iter().zip(weights) {
                    add(k + off, wt);
                }
                continue;
            }
            for ((du, dv), wt) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().zip(weights) {
                let (x, y) = (u0 + du, v0 + dv);
                if x >= 0 && y >= 0 && x < wi && y < hi {
                    add(base + y as usize * width + x as usize, wt);
                }
            }
        }
    }

    /// Flat indices `channel·W·H + y·W + x` that received votes, each once (every non-zero
    /// pixel is among them).
    pub fn support(&self) -> &[u32] {
        &self.support
    }

    /// Pixel indices `y·W + x` that received votes in either channel, each once.
    pub fn pixels(&self) -> impl Iterator<Item = usize> + '_ {
        let plane = self.iwe.width * self.iwe.height;
        self.support.iter().map(|&k| k as usize).filter(move |&k| k < plane || !self.seen[k - plane]).map(move |k| k % plane)
    }

    /// Variance focus and channel means ([`variance_and_means`]) from the support only.
    pub fn variance_and_means(&self) -> (f64, [f64; 2]) {
        let plane = self.iwe.width * self.iwe.height;
        let n = plane as f64;
        let (mut s, mut s2) = ([0.0; 2], [0.0; 2]);
        for &k in &self.support {
            let x = self.iwe.data[k as usize];
            let c = (k as usize >= plane) as usize;
            s[c] += x;
            s2[c] += x * x;
        }
        let mu = [s[0] / n, s[1] / n];
        let var = (0..2).map(|c| (s2[c] - n * mu[c] * mu[c]) / (2.0 * n)).sum();
        (var, mu)
    }

    /// ∂L/∂F_i for every event of the last vote, for G = ∂L/∂I given as a function of the flat
    /// index `channel·W·H + y·W + x` (a gradient that is cheap to evaluate, like the variance's
    /// (I − μ_c)/N, need not be stored as an image: only the ≤ 4 pixels each event voted into
    /// are read), with the voting cells of the vote.
    pub fn adjoint_with(&self, w: &Window<'_>, tt: &[f64], t_ref: f64, grad: impl Fn(usize) -> f64, out: &mut Vec<[f64; 2]>) {
        out.clear();
        out.extend((0..w.len()).map(|i| self.event_adjoint(i, w.p[i], tt[i], t_ref, &grad)));
    }

    /// ∂L/∂F_i of event i alone (polarity `p`, normalised time `tt`), as [`Self::adjoint_with`]
    /// computes it: for callers that need it only for some events.
    #[inline]
    pub fn event_adjoint(&self, i: usize, p: bool, tt: f64, t_ref: f64, grad: &impl Fn(usize) -> f64) -> [f64; 2] {
        let (width, height) = (self.iwe.width, self.iwe.height);
        let (wi, hi) = (width as i64, height as i64);
        let [u0, v0] = self.cell[i];
        if u0 == i64::MIN {
            return [0.0; 2];
        }
        let [fu, fv] = self.frac[i];
        let base = if p { 0 } else { width * height };
        let [g00, g10, g01, g11] = if u0 >= 0 && v0 >= 0 && u0 + 1 < wi && v0 + 1 < hi {
            let k = base + v0 as usize * width + u0 as usize;
            [grad(k), grad(k + 1), grad(k + width), grad(k + width + 1)]
        } else {
            [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(du, dv)| {
                let (x, y) = (u0 + du, v0 + dv);
                if x >= 0 && y >= 0 && x < wi && y < hi {
                    grad(base + y as usize * width + x as usize)
                } else {
                    0.0
                }
            })
        };
        // ∂w/∂u and ∂w/∂v of the four bilinear weights.
        let du = (1.0 - fv) * (g10 - g00) + fv * (g11 - g01);
        let dv = (1.0 - fu) * (g01 - g00) + fu * (g11 - g10);
        let s = t_ref - tt;
        [s * du, s * dv]
    }
}

/// Variance focus and its channel means, without the gradient image (∂Var/∂I_c(p) =
/// (I_c(p) − μ_c)/N, see [`focus_with_gradient`]).
pub fn variance_and_means(img: &Iwe) -> (f64, [f64; 2]) {
    let plane = img.width * img.height;
    let n = plane as f64;
    let mut var = 0.0;
    let mut mu = [0.0; 2];
    for c in 0..2 {
        let ch = &img.data[c * plane..(c + 1) * plane];
        let (s, s2) = ch.iter().fold((0.0, 0.0), |(a, b), &x| (a + x, b + x * x));
        mu[c] = s / n;
        // Σ (I − μ)² = Σ I² − N μ².
        var += (s2 - n * mu[c] * mu[c]) / (2.0 * n);
    }
    (var, mu)
}

/// Focus measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Focus {
    /// Variance per channel, averaged (the paper's).
    #[default]
    Variance,
    /// Variance over the squared mean.
    NormalizedVariance,
    /// Mean squared image gradient.
    GradientMagnitude,
}

/// The focus value and its gradient ∂f/∂I.
pub fn focus_with_gradient(img: &Iwe, kind: Focus) -> (f64, Iwe) {
    let plane = img.width * img.height;
    let n = plane as f64;
    let mut g = Iwe::zeros(img.width, img.height);
    match kind {
        Focus::Variance | Focus::NormalizedVariance => {
            let mut var = 0.0;
            let mut mu = [0.0; 2];
            for c in 0..2 {
                mu[c] = img.data[c * plane..(c + 1) * plane].iter().sum::<f64>() / n;
                for k in 0..plane {
                    let d = img.data[c * plane + k] - mu[c];
                    var += d * d / (2.0 * n);
                    g.data[c * plane + k] = d / n;
                }
            }
            if kind == Focus::Variance {
                return (var, g);
            }
            // f = Var / m², m = (μ₀ + μ₁)/2: ∂f/∂I = (∂Var/∂I)/m² − 2 Var/m³ · ∂m/∂I, ∂m/∂I = 1/(2N).
            let m = 0.5 * (mu[0] + mu[1]);
            if m <= 0.0 {
                return (0.0, Iwe::zeros(img.width, img.height));
            }
            for x in g.data.iter_mut() {
                *x = *x / (m * m) - 2.0 * var / (m * m * m) / (2.0 * n);
            }
            (var / (m * m), g)
        }
        Focus::GradientMagnitude => {
            let (w, h) = (img.width, img.height);
            let mut f = 0.0;
            for c in 0..2 {
                let o = c * plane;
                for y in 0..h {
                    for x in 0..w {
                        let k = o + y * w + x;
                        if x + 1 < w {
                            let d = img.data[k + 1] - img.data[k];
                            f += d * d / (2.0 * n);
                            g.data[k + 1] += d / n;
                            g.data[k] -= d / n;
                        }
                        if y + 1 < h {
                            let d = img.data[k + w] - img.data[k];
                            f += d * d / (2.0 * n);
                            g.data[k + w] += d / n;
                            g.data[k] -= d / n;
                        }
                    }
                }
            }
            (f, g)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::EventStream;
    use hand_model::testing::XorShift;

    fn events(g: &mut XorShift, n: usize) -> (EventStream, Vec<[f64; 2]>) {
        let mut s = EventStream::new(32, 24);
        let mut flow = vec![];
        for i in 0..n {
            s.push(i as i64 * 10, (2.0 + g.uniform() * 27.0) as u16, (2.0 + g.uniform() * 19.0) as u16, g.uniform() < 0.5);
            // Flows that keep warped positions ≥ 1e-3 from integers at t_ref = 0 and 1 would be
            // fiddly to arrange; instead the FD step is tiny and crossings are counted.
            flow.push([3.0 * g.symmetric() + 0.123, 3.0 * g.symmetric() - 0.377]);
        }
        (s, flow)
    }

    #[test]
    fn variance_without_the_gradient_image_equals_the_full_computation() {
        let mut g = XorShift::new(5);
        let (s, flow) = events(&mut g, 400);
        let w = s.as_window();
        let tt = normalised_times(&w, 0, 4000);
        let mut sp = SparseIwe::default();
        sp.vote(&w, &tt, &flow, 1.0, 32, 24, None);
        let (v, gi) = focus_with_gradient(&sp.iwe, Focus::Variance);
        let (v2, mu) = variance_and_means(&sp.iwe);
        let (v3, mu3) = sp.variance_and_means();
        assert!((v - v2).abs() < 1e-12 * v.max(1.0) && (v - v3).abs() < 1e-12 * v.max(1.0));
        assert!((mu[0] - mu3[0]).abs() < 1e-14 && (mu[1] - mu3[1]).abs() < 1e-14);
        let plane = 32 * 24;
        let (mut a, mut b) = (vec![], vec![]);
        sp.adjoint_with(&w, &tt, 1.0, |k| gi.data[k], &mut a);
        sp.adjoint_with(&w, &tt, 1.0, |k| (sp.iwe.data[k] - mu[k / plane]) / plane as f64, &mut b);
        assert!(a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() < 1e-15));
    }

    /// An in-place IWE reused for different votes equals a fresh one (values, support and
    /// adjoint): the previous vote's pixels are cleared.
    #[test]
    fn a_reused_sparse_iwe_equals_a_fresh_one() {
        let mut g = XorShift::new(11);
        let mut sp = SparseIwe::default();
        for round in 0..3 {
            let (s, mut flow) = events(&mut g, 300);
            flow.iter_mut().for_each(|f| f[0] *= 4.0 * round as f64 + 1.0);
            let w = s.as_window();
            let tt = normalised_times(&w, 0, 3000);
            for t_ref in [0.0, 1.0] {
                let mut fresh = SparseIwe::default();
                fresh.vote(&w, &tt, &flow, t_ref, 32, 24, None);
                sp.vote(&w, &tt, &flow, t_ref, 32, 24, None);
                assert_eq!(fresh.iwe, sp.iwe, "round {round}");
                assert_eq!(fresh.support(), sp.support());
                let (mut a, mut b) = (vec![], vec![]);
                fresh.adjoint_with(&w, &tt, t_ref, |k| fresh.iwe.data[k], &mut a);
                sp.adjoint_with(&w, &tt, t_ref, |k| sp.iwe.data[k], &mut b);
                assert_eq!(a, b);
                // Every non-zero pixel is in the support (which may also hold pixels voted a 0 weight).
                let mut in_support = vec![false; sp.iwe.data.len()];
                sp.support().iter().for_each(|&k| in_support[k as usize] = true);
                assert!(sp.iwe.data.iter().zip(&in_support).all(|(&x, &s)| x == 0.0 || s));
            }
        }
    }

    #[test]
    fn voting_conserves_mass_inside_the_image() {
        let mut g = XorShift::new(1);
        let (s, flow) = events(&mut g, 500);
        let w = s.as_window();
        let tt = normalised_times(&w, 0, 5000);
        let img = warp_and_vote(&w, &tt, &flow, 1.0, 32, 24);
        let total: f64 = img.data.iter().sum();
        assert!(total <= 500.0 + 1e-9 && total > 450.0, "{total}");
        // Zero flow: each event lands exactly on its pixel.
        let still = warp_and_vote(&w, &tt, &vec![[0.0; 2]; 500], 1.0, 32, 24);
        assert!((still.data.iter().sum::<f64>() - 500.0).abs() < 1e-9);
    }

    /// d/dF of each focus measure of the IWE by central differences (h = 1e-7 px per window),
    /// for both reference times. Bilinear voting is piecewise linear in the warped position: a
    /// perturbation that moves an event across a pixel boundary breaks the comparison, so such
    /// events (within 1e-6 of a boundary) are skipped. Bound: 1e-6 relative to the largest entry.
    #[test]
    fn adjoint_gradients_match_central_differences() {
        let mut g = XorShift::new(2);
        let (s, flow) = events(&mut g, 300);
        let w = s.as_window();
        let tt = normalised_times(&w, 0, 3000);
        const H: f64 = 1e-7;
        for kind in [Focus::Variance, Focus::NormalizedVariance, Focus::GradientMagnitude] {
            for t_ref in [0.0, 1.0] {
                let mut sp = SparseIwe::default();
                sp.vote(&w, &tt, &flow, t_ref, 32, 24, None);
                let (_, gi) = focus_with_gradient(&sp.iwe, kind);
                let mut an = vec![];
                sp.adjoint_with(&w, &tt, t_ref, |k| gi.data[k], &mut an);
                let scale = an.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
                let mut checked = 0;
                for i in (0..w.len()).step_by(7) {
                    for d in 0..2 {
                        let pos = warped(w.x[i], w.y[i], tt[i], flow[i], t_ref)[d];
                        if (pos - pos.round()).abs() < 1e-6 {
                            continue;
                        }
                        let f = |delta: f64| {
                            let mut fl = flow.clone();
                            fl[i][d] += delta;
                            focus_with_gradient(&warp_and_vote(&w, &tt, &fl, t_ref, 32, 24), kind).0
                        };
                        let fd = (f(H) - f(-H)) / (2.0 * H);
                        assert!(
                            (fd - an[i][d]).abs() <= 1e-6 * scale.max(1e-12),
                            "{kind:?} t_ref {t_ref} event {i} dim {d}: analytic {} fd {fd}",
                            an[i][d]
                        );
                        checked += 1;
                    }
                }
                assert!(checked > 60);
            }
        }
    }

    #[test]
    fn sharper_images_have_higher_focus() {
        // Events of an edge moving 6 px per window to the right: the right flow focuses them.
        let mut s = EventStream::new(40, 20);
        for k in 0..60 {
            let t = k as i64 * 100;
            let x = 10 + (k as f64 * 6.0 / 60.0) as u16;
            for y in 5..15 {
                s.push(t, x, y, true);
            }
        }
        let w = s.as_window();
        let tt = normalised_times(&w, 0, 6000);
        let f = |v: f64| {
            let flow = vec![[v, 0.0]; w.len()];
            focus_with_gradient(&warp_and_vote(&w, &tt, &flow, 1.0, 40, 20), Focus::Variance).0
        };
        assert!(f(6.0) > f(3.0) && f(6.0) > f(0.0) && f(6.0) > f(9.0), "{} {} {} {}", f(0.0), f(3.0), f(6.0), f(9.0));
    }
}
