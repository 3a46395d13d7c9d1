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
/// "Why fits started at zero motion stay there").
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

/// The IWE at `t_ref` of the events with per-event flow `flow` (px per window) and normalised
/// times `tt`, on a `width`×`height` image.
pub fn warp_and_vote(w: &Window<'_>, tt: &[f64], flow: &[[f64; 2]], t_ref: f64, width: usize, height: usize) -> Iwe {
    let mut s = SparseIwe::default();
    s.vote(w, tt, flow, t_ref, width, height, None, None);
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

/// How an event voted (see [`SparseIwe`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Voted {
    /// Non-finite warped position, or a corner outside the image: no vote (`k` holds the
    /// channel's offset).
    Nothing,
    /// On its cell's corner (fraction 0, 0): weight 1 at `k`.
    One,
    /// All four neighbours inside: `k`, `k + 1`, `k + W`, `k + W + 1`.
    Four,
    /// Some neighbours outside the image: each tested (`k` holds the channel's offset).
    Border,
}

/// An IWE voted in place, for evaluations in a loop: the full image is kept across calls and
/// only the pixels events voted into are written (and cleared at the next vote), so a vote, the
/// variance and the voting adjoint cost O(events), not O(pixels). Σ I and Σ I² per channel are
/// accumulated while voting (adding w to a pixel holding a adds w(2a + w) to Σ I²), so the
/// variance needs no pass over the voted pixels. The vote also lists each pixel it writes
/// while that pixel holds 0 (a store and a counter per write, no branch), which clearing, the
/// support ([`SparseIwe::support`], deduplicated when first asked for) and the pixel list
/// walk. Each event's voting cell and fractional position are kept for the adjoint.
/// [`warp_and_vote`] is a fresh one.
#[derive(Debug, Clone)]
pub struct SparseIwe {
    /// The image (zero outside [`SparseIwe::support`]).
    pub iwe: Iwe,
    /// Per event: how it voted and the flat index (channel·W·H + y·W + x) of its cell's
    /// top-left pixel (when inside the image).
    voted: Vec<(Voted, u32)>,
    /// Per event: the voting cell (⌊x′⌋, ⌊y′⌋), or `i64::MIN` for a non-finite position.
    cell: Vec<[i64; 2]>,
    /// Per event: x′ − cell.
    frac: Vec<[f64; 2]>,
    /// Per channel: Σ I, Σ I² of the last vote.
    sums: [[f64; 2]; 2],
    /// 1/s of the last vote: positions voted at x′/s on a grid s times coarser.
    inv_scale: f64,
    /// `touched[..n_touched]`: the flat index of every pixel the last vote wrote while it held
    /// 0, in the order of the writes: each pixel it wrote is there (a pixel written a 0
    /// weight, or back at 0 after a write, may be there more than once), so clearing, the
    /// support and the pixel list walk it instead of the events' votes. `touched` is kept at
    /// ≥ 4 entries per event, so the vote appends without a branch.
    touched: Vec<u32>,
    n_touched: usize,
    /// The voted pixels, built on first use after a vote.
    support: std::cell::OnceCell<Vec<u32>>,
    /// Scratch of [`SparseIwe::support`]: one flag per pixel and channel, all false between
    /// calls.
    seen: std::cell::RefCell<Vec<bool>>,
}

impl Default for SparseIwe {
    fn default() -> Self {
        Self {
            iwe: Iwe::zeros(0, 0),
            voted: vec![],
            cell: vec![],
            frac: vec![],
            sums: [[0.0; 2]; 2],
            inv_scale: 1.0,
            touched: vec![],
            n_touched: 0,
            support: Default::default(),
            seen: Default::default(),
        }
    }
}

/// One image's vote in progress ([`SparseIwe::begin`]): its buffers, the written-pixel count
/// and the running Σ I, Σ I² per channel.
struct Voter<'a> {
    data: &'a mut [f64],
    cell: &'a mut [[i64; 2]],
    frac: &'a mut [[f64; 2]],
    voted: &'a mut [(Voted, u32)],
    touched: &'a mut [u32],
    nt: usize,
    /// Per channel: [Σ I, Σ I²].
    sums: [[f64; 2]; 2],
    width: usize,
    plane: usize,
    wi: i64,
    hi: i64,
}

impl Voter<'_> {
    /// Writes every event's voting cell (⌊x′⌋, ⌊y′⌋ of its warped position `pos(i)`, or the
    /// cell `given`) and its fraction x′ − cell, in a loop without branches (which the compiler
    /// vectorises) before the votes' scattered writes.
    #[inline(always)]
    fn place(&mut self, given: Option<&[[f64; 2]]>, pos: impl Fn(usize) -> [f64; 2]) {
        let cells = self.cell.iter_mut().zip(self.frac.iter_mut()).enumerate();
        match given {
            None => cells.for_each(|(i, (c, f))| {
                let [u, v] = pos(i);
                let ((u0, fu), (v0, fv)) = (floor_cell(u), floor_cell(v));
                *c = [u0, v0];
                *f = [u - fu, v - fv];
            }),
            Some(g) => cells.zip(g).for_each(|((i, (c, f)), g)| {
                let [u, v] = pos(i);
                let (u0, v0) = (g[0] as i64, g[1] as i64);
                *c = [u0, v0];
                *f = [u - u0 as f64, v - v0 as f64];
            }),
        }
    }

    /// Votes event i, whose cell and fraction [`Voter::place`] wrote, into channel ON (`on`)
    /// or OFF; keeps its vote kind. A non-finite position (fraction) votes nothing.
    #[inline(always)]
    fn event(&mut self, i: usize, on: bool) {
        let (width, wi, hi) = (self.width, self.wi, self.hi);
        let [fu, fv] = self.frac[i];
        if !(fu.is_finite() && fv.is_finite()) {
            self.cell[i] = [i64::MIN; 2];
            self.frac[i] = [0.0; 2];
            self.voted[i] = (Voted::Nothing, 0);
            return;
        }
        let [u0, v0] = self.cell[i];
        let base = if on { 0 } else { self.plane };
        let data = &mut *self.data;
        let touched = &mut *self.touched;
        let nt = &mut self.nt;
        // Appends pixel k if it holds 0 (before its write): a store and an add, no branch.
        let mut touch = |k: usize, a: f64| {
            touched[*nt] = k as u32;
            *nt += (a == 0.0) as usize;
        };
        let (e1, e2);
        if fu == 0.0 && fv == 0.0 {
            // On the cell's corner (an event that does not move): all the weight on one
            // pixel, the other three weights are exactly 0.
            if u0 >= 0 && v0 >= 0 && u0 < wi && v0 < hi {
                let k = base + v0 as usize * width + u0 as usize;
                let a = &mut data[k];
                touch(k, *a);
                (e1, e2) = (1.0, 2.0 * *a + 1.0);
                *a += 1.0;
                self.voted[i] = (Voted::One, k as u32);
            } else {
                // Outside: no vote, but its neighbours inside still get the adjoint's reads.
                self.voted[i] = (Voted::Nothing, base as u32);
                return;
            }
        } else {
            let weights = [(1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv];
            if u0 >= 0 && v0 >= 0 && u0 < wi - 1 && v0 < hi - 1 {
                // All four neighbours inside.
                let k = base + v0 as usize * width + u0 as usize;
                let ks = [k, k + 1, k + width, k + width + 1];
                let [w00, w10, w01, w11] = weights;
                let [a00, a10, a01, a11] = ks.map(|k| data[k]);
                // The four appends into a window of four entries (one bounds check): entry j
                // takes pixel j, and the end advances past it if the pixel held 0.
                let t = &mut touched[*nt..*nt + 4];
                let mut o = 0;
                for (&k, a) in ks.iter().zip([a00, a10, a01, a11]) {
                    t[o] = k as u32;
                    o += (a == 0.0) as usize;
                }
                *nt += o;
                e1 = (w00 + w10) + (w01 + w11);
                e2 = (w00 * (2.0 * a00 + w00) + w10 * (2.0 * a10 + w10)) + (w01 * (2.0 * a01 + w01) + w11 * (2.0 * a11 + w11));
                for (k, v) in ks.into_iter().zip([a00 + w00, a10 + w10, a01 + w01, a11 + w11]) {
                    data[k] = v;
                }
                self.voted[i] = (Voted::Four, k as u32);
            } else {
                self.voted[i] = (Voted::Border, base as u32);
                let (mut a1, mut a2) = (0.0, 0.0);
                for ((du, dv), wt) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().zip(weights) {
                    let (x, y) = (u0.saturating_add(du), v0.saturating_add(dv));
                    if x >= 0 && y >= 0 && x < wi && y < hi {
                        let k = base + y as usize * width + x as usize;
                        let a = &mut data[k];
                        touch(k, *a);
                        a1 += wt;
                        a2 += wt * (2.0 * *a + wt);
                        *a += wt;
                    }
                }
                (e1, e2) = (a1, a2);
            }
        }
        // Σ I and Σ I² per channel, accumulated without branching on the channel: the event's
        // contributions e₁ = Σ w, e₂ = Σ w(2a + w) go to the ON sums times m and to the OFF sums
        // times 1 − m (m = 1 for ON).
        let m = on as u8 as f64;
        self.sums[0][0] += m * e1;
        self.sums[0][1] += m * e2;
        self.sums[1][0] += (1.0 - m) * e1;
        self.sums[1][1] += (1.0 - m) * e2;
    }

    /// Whether event i votes into four pixels inside the image (the common case, which
    /// [`avx2`] votes on 4-wide registers); its cell's top-left pixel in channel ON (`on`) or
    /// OFF then.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn four(&self, i: usize, on: bool) -> Option<usize> {
        let ([fu, fv], [u0, v0]) = (self.frac[i], self.cell[i]);
        let inside = u0 >= 0 && v0 >= 0 && u0 < self.wi - 1 && v0 < self.hi - 1;
        (fu.is_finite() && fv.is_finite() && !(fu == 0.0 && fv == 0.0) && inside)
            .then(|| if on { 0 } else { self.plane } + v0 as usize * self.width + u0 as usize)
    }

    /// The vote's per-channel [Σ I, Σ I²] and its written-pixel count.
    fn result(&self) -> ([[f64; 2]; 2], usize) {
        (self.sums, self.nt)
    }
}

/// Votes every event into the two images `a` and `b` in turn (the events' flags `ps`), with
/// the AVX2 kernels where the CPU has them (detected at run time): the same images, sums and
/// lists bit for bit.
fn vote_events(a: &mut Voter<'_>, b: &mut Voter<'_>, ps: &[bool]) {
    #[cfg(target_arch = "x86_64")]
    if crate::raster::has_avx2() {
        // SAFETY: the CPU has AVX2 (tested just above).
        #[allow(unsafe_code)]
        unsafe {
            avx2::vote_events(a, b, ps)
        };
        return;
    }
    for (i, &on) in ps.iter().enumerate() {
        a.event(i, on);
        b.event(i, on);
    }
}

/// The vote and the variance adjoint of an event whose four pixels lie inside the image, on
/// 4-wide registers (detected at run time): the four pixels (k, k + 1, k + W, k + W + 1) are
/// one register, with the same operations in the same order as the scalar code, so the
/// results are the same bit for bit. Every other event takes the scalar code.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::*;
    use std::arch::x86_64::*;

    /// Per 4-bit mask of the pixels that held 0: the byte shuffle that moves those pixels'
    /// 32-bit indices, in order, to the front of the register.
    const COMPACT: [[u8; 16]; 16] = {
        let mut t = [[0x80u8; 16]; 16];
        let mut m = 0;
        while m < 16 {
            let (mut o, mut j) = (0, 0);
            while j < 4 {
                if m & (1 << j) != 0 {
                    let mut b = 0;
                    while b < 4 {
                        t[m][4 * o + b] = (4 * j + b) as u8;
                        b += 1;
                    }
                    o += 1;
                }
                j += 1;
            }
            m += 1;
        }
        t
    };

    /// [`super::vote_events`] with the four-pixel votes on 4-wide registers (the CPU must have
    /// AVX2).
    #[target_feature(enable = "avx2")]
    pub(super) fn vote_events(a: &mut Voter<'_>, b: &mut Voter<'_>, ps: &[bool]) {
        for (i, &on) in ps.iter().enumerate() {
            event(a, i, on);
            event(b, i, on);
        }
    }

    /// [`Voter::event`]: weights w = [(1 − f_u)(1 − f_v), f_u(1 − f_v), (1 − f_u) f_v, f_u f_v],
    /// I += w at the four pixels, e₁ = (w₀ + w₁) + (w₂ + w₃), e₂ likewise of w(2a + w), and the
    /// pixels that held 0 appended to the written list. (Inlined into the AVX2 loop only,
    /// which compiles its intrinsics.)
    #[inline(always)]
    fn event(v: &mut Voter<'_>, i: usize, on: bool) {
        let Some(k) = v.four(i, on) else {
            return v.event(i, on);
        };
        let (width, nt) = (v.width, v.nt);
        // The four pixels and four list entries lie inside their buffers (checked here once).
        assert!(k + width + 2 <= v.data.len() && nt + 4 <= v.touched.len());
        let [fu, fv] = v.frac[i];
        // SAFETY: in bounds (the assert above); unaligned loads and stores.
        unsafe {
            let f = _mm_set_pd(fv, fu);
            let g = _mm_sub_pd(_mm_set1_pd(1.0), f);
            let xu = _mm_unpacklo_pd(g, f);
            let w = _mm256_mul_pd(_mm256_set_m128d(xu, xu), _mm256_set_m128d(_mm_unpackhi_pd(f, f), _mm_unpackhi_pd(g, g)));
            let p = v.data.as_mut_ptr().add(k);
            let a = _mm256_set_m128d(_mm_loadu_pd(p.add(width)), _mm_loadu_pd(p));
            let new = _mm256_add_pd(a, w);
            _mm_storeu_pd(p, _mm256_castpd256_pd128(new));
            _mm_storeu_pd(p.add(width), _mm256_extractf128_pd::<1>(new));
            let zero = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(a, _mm256_setzero_pd())) as usize;
            let ks = _mm_set_epi32((k + width + 1) as i32, (k + width) as i32, (k + 1) as i32, k as i32);
            let kept = _mm_shuffle_epi8(ks, _mm_loadu_si128(COMPACT[zero].as_ptr() as *const __m128i));
            _mm_storeu_si128(v.touched.as_mut_ptr().add(nt) as *mut __m128i, kept);
            v.nt = nt + zero.count_ones() as usize;
            let q = _mm256_mul_pd(w, _mm256_add_pd(_mm256_add_pd(a, a), w));
            let h = _mm256_hadd_pd(w, q);
            let e = _mm_add_pd(_mm256_castpd256_pd128(h), _mm256_extractf128_pd::<1>(h));
            let m = on as u8 as f64;
            let (s_on, s_off) = (v.sums[0].as_mut_ptr(), v.sums[1].as_mut_ptr());
            _mm_storeu_pd(s_on, _mm_add_pd(_mm_loadu_pd(s_on), _mm_mul_pd(_mm_set1_pd(m), e)));
            _mm_storeu_pd(s_off, _mm_add_pd(_mm_loadu_pd(s_off), _mm_mul_pd(_mm_set1_pd(1.0 - m), e)));
        }
        v.voted[i] = (Voted::Four, k as u32);
    }

    /// [`SparseIwe::variance_adjoint_at_slots`] with the four-pixel events on 4-wide
    /// registers (the CPU must have AVX2).
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn variance_adjoint_at_slots(
        img: &SparseIwe,
        tt: &[f64],
        t_ref: f64,
        mu: [f64; 2],
        scale: f64,
        event_slot: &[u32],
        covered: &[bool],
        slot_grad: &mut [[f64; 2]],
    ) {
        let (d, width) = (&img.iwe.data, img.iwe.width);
        let n = event_slot.len();
        let events = event_slot.iter().zip(&img.voted[..n]).zip(&img.frac[..n]).zip(&tt[..n]);
        for (i, (((&j, &(voted, k)), &[fu, fv]), &t)) in events.enumerate() {
            let j = j as usize;
            if !covered[j] {
                continue;
            }
            if voted != Voted::Four {
                let g = img.variance_event_adjoint(i, t, t_ref, mu, scale);
                slot_grad[j][0] -= g[0];
                slot_grad[j][1] -= g[1];
                continue;
            }
            let k = k as usize;
            assert!(k + width + 2 <= d.len());
            let s = (t_ref - t) * img.inv_scale;
            let out = &mut slot_grad[j];
            // SAFETY: in bounds (the assert above); unaligned loads and stores.
            unsafe {
                // [I₀₀, I₁₀], [I₀₁, I₁₁]; D = scale·[I₁₀ − I₀₀, I₁₁ − I₀₁, I₀₁ − I₀₀, I₁₁ − I₁₀].
                let (lo, hi) = (_mm_loadu_pd(d.as_ptr().add(k)), _mm_loadu_pd(d.as_ptr().add(k + width)));
                let p = _mm256_set_m128d(hi, _mm_unpackhi_pd(lo, hi));
                let q = _mm256_set_m128d(lo, _mm_unpacklo_pd(lo, hi));
                let dd = _mm256_mul_pd(_mm256_set1_pd(scale), _mm256_sub_pd(p, q));
                // [∂L/∂u, ∂L/∂v] = [(1 − f_v) D₀ + f_v D₁, (1 − f_u) D₂ + f_u D₃], times s.
                let f = _mm_set_pd(fv, fu);
                let g = _mm_sub_pd(_mm_set1_pd(1.0), f);
                let x = _mm256_mul_pd(_mm256_set_m128d(_mm_unpacklo_pd(g, f), _mm_unpackhi_pd(g, f)), dd);
                let h = _mm256_hadd_pd(x, x);
                let r = _mm_unpacklo_pd(_mm256_castpd256_pd128(h), _mm256_extractf128_pd::<1>(h));
                let o = out.as_mut_ptr();
                _mm_storeu_pd(o, _mm_sub_pd(_mm_loadu_pd(o), _mm_mul_pd(_mm_set1_pd(s), r)));
            }
        }
    }
}

impl SparseIwe {
    /// Votes the events, replacing the previous image. `cells` gives each event's voting cell
    /// (`None`: the cell its warped position falls in). With given cells the weights are the
    /// cells' bilinear functions extended linearly, the function whose derivative
    /// [`SparseIwe::adjoint_with`] is; events warped onto a cell boundary (e.g. those with
    /// t̃ = t_ref, which do not move) make the IWE's derivative one-sided there. `offset`:
    /// each event's sub-pixel dither δ ([`dither`]), or `None` to warp from the pixel centres.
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
        offset: Option<&[[f64; 2]]>,
    ) {
        // One loop per case, so that the loop without a dither has no per-event test for it.
        match offset {
            Some(o) => self.vote_with(w, tt, flow, t_ref, width, height, cells, |i| o[i]),
            None => self.vote_with(w, tt, flow, t_ref, width, height, cells, |_| [0.0; 2]),
        }
    }

    /// Votes the events into two images: the forward IWE (t_ref = 1) into `imgs[0]` and the
    /// backward one (t_ref = 0) into `imgs[1]`, as two calls of [`SparseIwe::vote`] would (the
    /// same sums in the same order), with the two images' writes interleaved event by event;
    /// `cells`: each image's given voting cells, as in [`SparseIwe::vote`]. With `scale` s > 1
    /// the grid is s times coarser: each warped position x′ votes at x′/s into a ⌈W/s⌉×⌈H/s⌉
    /// image (s = 1: the pixel grid).
    #[allow(clippy::too_many_arguments)]
    pub fn vote_pair(
        imgs: &mut [SparseIwe; 2],
        w: &Window<'_>,
        tt: &[f64],
        flow: &[[f64; 2]],
        width: usize,
        height: usize,
        cells: Option<[&[[f64; 2]]; 2]>,
        offset: Option<&[[f64; 2]]>,
        scale: usize,
    ) {
        let n = w.len();
        let [fw, bw] = imgs;
        let s = scale.max(1);
        let (gw, gh) = (width.div_ceil(s), height.div_ceil(s));
        let k = 1.0 / s as f64;
        fw.inv_scale = k;
        bw.inv_scale = k;
        let (mut a, mut b) = (fw.begin(n, gw, gh), bw.begin(n, gw, gh));
        let (xs, ys, ps, tt, flow) = (&w.x[..n], &w.y[..n], &w.p[..n], &tt[..n], &flow[..n]);
        let (c0, c1) = (cells.map(|c| c[0]), cells.map(|c| c[1]));
        let sc = |p: [f64; 2]| [p[0] * k, p[1] * k];
        // One loop per case, so that the loop without a dither has no per-event test for it.
        match offset {
            Some(o) => {
                a.place(c0, |i| sc(warped(xs[i], ys[i], o[i], tt[i], flow[i], 1.0)));
                b.place(c1, |i| sc(warped(xs[i], ys[i], o[i], tt[i], flow[i], 0.0)));
            }
            None => {
                a.place(c0, |i| sc(warped(xs[i], ys[i], [0.0; 2], tt[i], flow[i], 1.0)));
                b.place(c1, |i| sc(warped(xs[i], ys[i], [0.0; 2], tt[i], flow[i], 0.0)));
            }
        }
        vote_events(&mut a, &mut b, ps);
        let (ra, rb) = (a.result(), b.result());
        fw.finish(ra);
        bw.finish(rb);
    }

    /// [`SparseIwe::vote`] with event i's dither δ = `delta(i)`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn vote_with(
        &mut self,
        w: &Window<'_>,
        tt: &[f64],
        flow: &[[f64; 2]],
        t_ref: f64,
        width: usize,
        height: usize,
        cells: Option<&[[f64; 2]]>,
        delta: impl Fn(usize) -> [f64; 2],
    ) {
        let n = w.len();
        self.inv_scale = 1.0;
        let mut voter = self.begin(n, width, height);
        let (xs, ys, ps, tt, flow) = (&w.x[..n], &w.y[..n], &w.p[..n], &tt[..n], &flow[..n]);
        voter.place(cells, |i| warped(xs[i], ys[i], delta(i), tt[i], flow[i], t_ref));
        for (i, &on) in ps.iter().enumerate() {
            voter.event(i, on);
        }
        let r = voter.result();
        self.finish(r);
    }

    /// Clears the last vote and sizes the buffers for `n` events on a `width`×`height` image.
    fn begin(&mut self, n: usize, width: usize, height: usize) -> Voter<'_> {
        if self.iwe.width != width || self.iwe.height != height {
            self.iwe = Iwe::zeros(width, height);
            self.voted.clear();
            self.n_touched = 0;
        }
        self.clear();
        // Every event gets its cell and fraction written by `Voter::place`, its vote by
        // `Voter::event`.
        self.cell.resize(n, [0; 2]);
        self.frac.resize(n, [0.0; 2]);
        self.voted.resize(n, (Voted::Nothing, 0));
        if self.touched.len() < 4 * n {
            self.touched.resize(4 * n, 0);
        }
        Voter {
            data: &mut self.iwe.data[..],
            cell: &mut self.cell[..n],
            frac: &mut self.frac[..n],
            voted: &mut self.voted[..n],
            touched: &mut self.touched[..4 * n],
            nt: 0,
            sums: [[0.0; 2]; 2],
            width,
            plane: width * height,
            wi: width as i64,
            hi: height as i64,
        }
    }

    /// Keeps a finished vote's sums and written-pixel count.
    fn finish(&mut self, (sums, n_touched): ([[f64; 2]; 2], usize)) {
        self.sums = sums;
        self.n_touched = n_touched;
    }

    /// Zeroes the pixels the last vote wrote.
    fn clear(&mut self) {
        let data = &mut self.iwe.data;
        self.touched[..self.n_touched].iter().for_each(|&k| data[k as usize] = 0.0);
        self.n_touched = 0;
        self.voted.clear();
        self.sums = [[0.0; 2]; 2];
        self.support.take();
    }

    /// Flat indices `channel·W·H + y·W + x` that received votes, each once, in the order the
    /// events first voted into them (every non-zero pixel is among them, and maybe pixels voted
    /// a zero weight). Built on first use after a vote, O(events).
    pub fn support(&self) -> &[u32] {
        self.support.get_or_init(|| {
            let mut seen = self.seen.borrow_mut();
            seen.resize(self.iwe.data.len(), false);
            let mut out = Vec::new();
            for &k in &self.touched[..self.n_touched] {
                if !seen[k as usize] {
                    seen[k as usize] = true;
                    out.push(k);
                }
            }
            out.iter().for_each(|&k| seen[k as usize] = false);
            out
        })
    }

    /// Pixel indices `y·W + x` that received votes in either channel, each once (in the
    /// order the events first voted into them): one pass over the events' votes with a flag
    /// per pixel, without building the per-channel [`SparseIwe::support`].
    pub fn pixels(&self) -> Vec<usize> {
        let plane = self.iwe.width * self.iwe.height;
        let mut seen = self.seen.borrow_mut();
        seen.resize(self.iwe.data.len(), false);
        // Every written pixel goes to the list's end, which advances past it if it is new: no
        // branch on whether it was seen.
        let mut out = vec![0; self.n_touched];
        let mut n = 0;
        for &k in &self.touched[..self.n_touched] {
            let k = k as usize;
            let p = if k >= plane { k - plane } else { k };
            out[n] = p;
            n += !seen[p] as usize;
            seen[p] = true;
        }
        out.truncate(n);
        out.iter().for_each(|&p| seen[p] = false);
        out
    }

    /// Variance focus and channel means ([`variance_and_means`]) from the sums kept by the vote:
    /// Var = Σ_c (Σ I_c² − N μ_c²) / 2N, μ_c = Σ I_c / N.
    pub fn variance_and_means(&self) -> (f64, [f64; 2]) {
        let n = (self.iwe.width * self.iwe.height) as f64;
        let mu = self.sums.map(|[s, _]| s / n);
        let var = (0..2).map(|c| (self.sums[c][1] - n * mu[c] * mu[c]) / (2.0 * n)).sum();
        (var, mu)
    }

    /// ∂L/∂F_i for every event of the last vote, for G = ∂L/∂I given as a function of the flat
    /// index `channel·W·H + y·W + x` (a gradient that is cheap to evaluate, like the variance's
    /// (I − μ_c)/N, need not be stored as an image: only the ≤ 4 pixels each event voted into
    /// are read), with the voting cells of the vote.
    pub fn adjoint_with(&self, w: &Window<'_>, tt: &[f64], t_ref: f64, grad: impl Fn(usize) -> f64, out: &mut Vec<[f64; 2]>) {
        out.clear();
        out.extend((0..w.len()).map(|i| self.event_adjoint(i, tt[i], t_ref, &grad)));
    }

    /// ∂L/∂F_i of event i alone (normalised time `tt`), as [`Self::adjoint_with`] computes it:
    /// for callers that need it only for some events.
    #[inline]
    pub fn event_adjoint(&self, i: usize, tt: f64, t_ref: f64, grad: &impl Fn(usize) -> f64) -> [f64; 2] {
        let [g00, g10, g01, g11] = match self.voted[i] {
            (Voted::Four, k) => {
                let (k, width) = (k as usize, self.iwe.width);
                [grad(k), grad(k + 1), grad(k + width), grad(k + width + 1)]
            }
            _ => match self.neighbours(i) {
                Some(ks) => ks.map(|k| k.map_or(0.0, grad)),
                None => return [0.0; 2],
            },
        };
        self.chain(i, tt, t_ref, [g10 - g00, g11 - g01, g01 - g00, g11 - g10])
    }

    /// [`Self::event_adjoint`] for G = ∂Var/∂I = (I − μ_c)/N scaled by `scale`: inside the image
    /// the means cancel in the differences the bilinear derivative takes, so only the four
    /// pixels are read.
    #[inline]
    pub fn variance_event_adjoint(&self, i: usize, tt: f64, t_ref: f64, mu: [f64; 2], scale: f64) -> [f64; 2] {
        let d = &self.iwe.data;
        match self.voted[i] {
            (Voted::Four, k) => {
                let (k, width) = (k as usize, self.iwe.width);
                let (i00, i10, i01, i11) = (d[k], d[k + 1], d[k + width], d[k + width + 1]);
                self.chain(i, tt, t_ref, [scale * (i10 - i00), scale * (i11 - i01), scale * (i01 - i00), scale * (i11 - i10)])
            }
            _ => {
                let plane = self.iwe.width * self.iwe.height;
                self.event_adjoint(i, tt, t_ref, &|k: usize| scale * (d[k] - mu[(k >= plane) as usize]))
            }
        }
    }

    /// For G = ∂Var/∂I = (I − μ_c)/N scaled by `scale`: subtracts each event's ∂L/∂F_i
    /// ([`Self::variance_event_adjoint`], normalised times `tt`) from `slot_grad` at its slot
    /// `event_slot[i]`, for the events whose slot is `covered`, in event order (the loss is −f).
    #[allow(clippy::too_many_arguments)]
    pub fn variance_adjoint_at_slots(
        &self,
        tt: &[f64],
        t_ref: f64,
        mu: [f64; 2],
        scale: f64,
        event_slot: &[u32],
        covered: &[bool],
        slot_grad: &mut [[f64; 2]],
    ) {
        // With AVX2 (detected at run time) the four-pixel events' adjoint on 4-wide registers,
        // the same bit for bit.
        #[cfg(target_arch = "x86_64")]
        if crate::raster::has_avx2() {
            // SAFETY: the CPU has AVX2 (tested just above).
            #[allow(unsafe_code)]
            unsafe {
                avx2::variance_adjoint_at_slots(self, tt, t_ref, mu, scale, event_slot, covered, slot_grad)
            };
            return;
        }
        for (i, &j) in event_slot.iter().enumerate() {
            let j = j as usize;
            if covered[j] {
                let g = self.variance_event_adjoint(i, tt[i], t_ref, mu, scale);
                slot_grad[j][0] -= g[0];
                slot_grad[j][1] -= g[1];
            }
        }
    }

    /// The flat indices of event i's four bilinear neighbours (`None` outside the image), or
    /// `None` for an event without a vote.
    fn neighbours(&self, i: usize) -> Option<[Option<usize>; 4]> {
        let (width, height) = (self.iwe.width, self.iwe.height);
        let [u0, v0] = self.cell[i];
        if u0 == i64::MIN {
            return None;
        }
        let base = match self.voted[i] {
            // A vote inside the image: the channel from the cell's index.
            (Voted::Four | Voted::One, k) => (k as usize / (width * height)) * width * height,
            // Border votes and corners outside the image keep the channel's offset.
            (Voted::Border | Voted::Nothing, base) => base as usize,
        };
        Some([(0, 0), (1, 0), (0, 1), (1, 1)].map(|(du, dv)| {
            let (x, y) = (u0.saturating_add(du), v0.saturating_add(dv));
            (x >= 0 && y >= 0 && x < width as i64 && y < height as i64).then(|| base + y as usize * width + x as usize)
        }))
    }

    /// ∂L/∂F_i from the differences [g10 − g00, g11 − g01, g01 − g00, g11 − g10] of ∂L/∂I at
    /// event i's neighbours: ∂L/∂u = (1 − f_v)(g10 − g00) + f_v (g11 − g01), ∂L/∂v likewise,
    /// times ∂x′/∂F = t_ref − t̃.
    #[inline]
    fn chain(&self, i: usize, tt: f64, t_ref: f64, d: [f64; 4]) -> [f64; 2] {
        let [fu, fv] = self.frac[i];
        let du = (1.0 - fv) * d[0] + fv * d[1];
        let dv = (1.0 - fu) * d[2] + fu * d[3];
        let s = (t_ref - tt) * self.inv_scale;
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
        sp.vote(&w, &tt, &flow, 1.0, 32, 24, None, None);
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
        // The variance's own adjoint (the means cancel inside the image) gives the same.
        let scale = a.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
        for (i, ai) in a.iter().enumerate() {
            let c = sp.variance_event_adjoint(i, tt[i], 1.0, mu, 1.0 / plane as f64);
            assert!((c[0] - ai[0]).abs() <= 1e-13 * scale && (c[1] - ai[1]).abs() <= 1e-13 * scale, "event {i}: {c:?} vs {ai:?}");
        }
    }

    /// The pair vote (with AVX2, where the CPU has it) equals two single votes (the scalar
    /// per-event code) bit for bit (images, sums, written lists, votes), and the per-slot
    /// variance adjoint equals the scalar per-event adjoint summed per slot, with events on the
    /// border, on cell corners (no motion), far outside and at non-finite positions, with their
    /// own cells and with given cells that differ from them (fractions outside [0, 1)).
    #[test]
    fn the_pair_vote_and_the_slot_adjoint_equal_the_per_event_code_bit_for_bit() {
        let mut g = XorShift::new(23);
        let (s, mut flow) = events(&mut g, 700);
        for f in flow.iter_mut().step_by(7) {
            *f = [0.0; 2];
        }
        (flow[3], flow[5], flow[8], flow[11]) = ([f64::NAN, 0.0], [1e3, 0.0], [-40.0, 2.0], [f64::INFINITY, 1.0]);
        let w = s.as_window();
        let tt = normalised_times(&w, 0, 7000);
        let mut cells = [voting_cells(&w, &tt, &flow, 1.0, None), voting_cells(&w, &tt, &flow, 0.0, None)];
        for c in cells.iter_mut().flat_map(|c| c.iter_mut().step_by(5)) {
            c[0] += 1.0;
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (slots, n_slots) = ((0..w.len()).map(|i| (i % 37) as u32).collect::<Vec<_>>(), 37);
        let covered: Vec<bool> = (0..n_slots).map(|j| j % 4 != 1).collect();
        for given in [None, Some([&cells[0][..], &cells[1][..]])] {
            let mut pair: [SparseIwe; 2] = Default::default();
            SparseIwe::vote_pair(&mut pair, &w, &tt, &flow, 32, 24, given, None, 1);
            for (k, (img, t_ref)) in pair.iter().zip([1.0, 0.0]).enumerate() {
                let mut single = SparseIwe::default();
                single.vote(&w, &tt, &flow, t_ref, 32, 24, given.map(|c| c[k]), None);
                assert_eq!(bits(&single.iwe.data), bits(&img.iwe.data));
                assert_eq!(single.sums.map(|s| s.map(f64::to_bits)), img.sums.map(|s| s.map(f64::to_bits)));
                assert_eq!(single.touched[..single.n_touched], img.touched[..img.n_touched]);
                assert_eq!((&single.voted, &single.cell), (&img.voted, &img.cell));
                assert_eq!(bits(single.frac.as_flattened()), bits(img.frac.as_flattened()));
                // The four-pixel votes (which the AVX2 kernels take) are most of them.
                let fours = img.voted.iter().filter(|v| v.0 == Voted::Four).count();
                assert!(fours > w.len() / 2, "{fours} four-pixel votes");
                let (_, mu) = img.variance_and_means();
                let mut want = vec![[0.0; 2]; n_slots];
                for (i, &j) in slots.iter().enumerate() {
                    if covered[j as usize] {
                        let d = img.variance_event_adjoint(i, tt[i], t_ref, mu, 0.37);
                        want[j as usize] = [want[j as usize][0] - d[0], want[j as usize][1] - d[1]];
                    }
                }
                let mut got = vec![[0.0; 2]; n_slots];
                img.variance_adjoint_at_slots(&tt, t_ref, mu, 0.37, &slots, &covered, &mut got);
                assert_eq!(bits(want.as_flattened()), bits(got.as_flattened()));
                assert!(got.iter().flatten().any(|&x| x != 0.0));
            }
        }
    }

    /// An in-place IWE reused for different votes equals a fresh one (values, support and
    /// adjoint): the previous vote's pixels are cleared; its pixel list is the support's.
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
                fresh.vote(&w, &tt, &flow, t_ref, 32, 24, None, None);
                sp.vote(&w, &tt, &flow, t_ref, 32, 24, None, None);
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
                // The pixels: the support's, both channels merged, each once.
                let plane = 32 * 24;
                let mut want: Vec<usize> = sp.support().iter().map(|&k| k as usize % plane).collect();
                want.sort_unstable();
                want.dedup();
                let mut got = sp.pixels();
                let n = got.len();
                got.sort_unstable();
                got.dedup();
                assert_eq!((got.len(), &got), (n, &want), "round {round}");
                // Called twice (its flag buffer is left clean), the same.
                assert_eq!(sp.pixels().len(), n);
            }
        }
    }

    /// The dither is uniform in [−½, ½)² (moments of 20 000 events), the same for the same
    /// event and seed, and different for another seed or another event.
    #[test]
    fn the_dither_is_uniform_within_the_pixel_and_repeatable() {
        let d: Vec<[f64; 2]> =
            (0..20_000).map(|i| dither(1_000 + 37 * i as i64, (i % 346) as u16, (i % 260) as u16, i % 3 == 0, 5)).collect();
        for a in 0..2 {
            let n = d.len() as f64;
            let mean = d.iter().map(|x| x[a]).sum::<f64>() / n;
            let var = d.iter().map(|x| (x[a] - mean).powi(2)).sum::<f64>() / n;
            assert!(d.iter().all(|x| (-0.5..0.5).contains(&x[a])));
            assert!(mean.abs() < 0.01 && (var - 1.0 / 12.0).abs() < 0.003, "axis {a}: mean {mean}, variance {var}");
        }
        let corr = d.iter().map(|x| x[0] * x[1]).sum::<f64>() / d.len() as f64;
        assert!(corr.abs() < 0.003, "{corr}");
        assert_eq!(dither(5, 1, 2, true, 5), dither(5, 1, 2, true, 5));
        assert_ne!(dither(5, 1, 2, true, 5), dither(5, 1, 2, true, 6));
        assert_ne!(dither(5, 1, 2, true, 5), dither(5, 1, 2, false, 5));
        assert_ne!(dither(5, 1, 2, true, 5), dither(6, 1, 2, true, 5));
    }

    /// The voting cell is ⌊x⌋ (as an integer and as the f64 of that integer) wherever it is
    /// exact: at and around integers and half-integers of either sign, near ±2⁵¹ and at random
    /// positions of every magnitude; beyond, a cell outside any image, and no finite fraction
    /// for non-finite positions.
    #[test]
    fn voting_cells_are_the_floor() {
        let mut g = XorShift::new(8);
        let mut xs: Vec<f64> = vec![0.0, -0.0, 0.5, -0.5, 1.5, -1.5, 2.5, -2.5, 1e-300, -1e-300, 345.999_999_999_999_9];
        for e in [1.0, 1e3, 1e9, 1e15, 2f64.powi(51) - 1.0] {
            for k in [e, -e, e + 0.5, -e - 0.5] {
                xs.extend([k, k.next_up(), k.next_down()]);
            }
        }
        xs.extend((0..5000).map(|_| (g.uniform() - 0.5) * 2f64.powi((g.uniform() * 70.0) as i32 - 20)));
        for x in xs.into_iter().filter(|x| x.abs() < 2f64.powi(51)) {
            let (c, f) = floor_cell(x);
            // (⌊−0⌋ as the integer's f64, +0, as the vote's x − ⌊x⌋ always took it.)
            assert_eq!((c, f.to_bits()), (x.floor() as i64, (x.floor() as i64 as f64).to_bits()), "x = {x:e}");
        }
        // Beyond: far outside, with room for the neighbours' +1 (no overflow).
        let far = |c: i64| (1 << 50..=1 << 61).contains(&c.unsigned_abs());
        let mut big: Vec<f64> = vec![2f64.powi(51), 1e300, f64::MAX, f64::MIN, f64::INFINITY, f64::NEG_INFINITY, f64::NAN];
        big.extend((51..1024).flat_map(|e| [2f64.powi(e), -2f64.powi(e), -3.0 * 2f64.powi(e.min(1022)), 1.5 * 2f64.powi(e.min(1022))]));
        for x in big {
            let (c, f) = floor_cell(x);
            assert!(far(c), "x = {x:e}: {c}");
            if !x.is_finite() {
                assert!(!(x - f).is_finite(), "x = {x}");
            }
        }
    }

    #[test]
    fn positions_that_are_not_finite_or_far_outside_vote_nothing() {
        let mut s = EventStream::new(32, 24);
        for i in 0..8 {
            s.push(100 * i, 10 + i as u16, 12, i % 2 == 0);
        }
        let w = s.as_window();
        let tt = vec![0.5; 8];
        // The last two move inside the image; the others land nowhere (non-finite, or far
        // outside, on either side).
        let flow = [
            [f64::NAN, 0.0],
            [0.0, f64::INFINITY],
            [f64::NEG_INFINITY, 1.0],
            [1e12, 0.0],
            [0.0, -6e9],
            [-5e9, 3e9],
            [1.5, -2.25],
            [-0.5, 0.75],
        ];
        let mut iwe = SparseIwe::default();
        iwe.vote(&w, &tt, &flow, 1.0, 32, 24, None, None);
        assert!((iwe.iwe.data.iter().sum::<f64>() - 2.0).abs() < 1e-12, "only the last two vote");
        assert_eq!(iwe.iwe, warp_and_vote(&w.slice_from(6), &tt[6..], &flow[6..], 1.0, 32, 24));
        let mut out = vec![];
        iwe.adjoint_with(&w, &tt, 1.0, |k| k as f64, &mut out);
        assert!(out[..6].iter().all(|g| *g == [0.0; 2]), "{out:?}");
        assert!(out[6..].iter().all(|g| g[0].is_finite() && g[1].is_finite() && *g != [0.0; 2]), "{out:?}");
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
                sp.vote(&w, &tt, &flow, t_ref, 32, 24, None, None);
                let (_, gi) = focus_with_gradient(&sp.iwe, kind);
                let mut an = vec![];
                sp.adjoint_with(&w, &tt, t_ref, |k| gi.data[k], &mut an);
                let scale = an.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
                let mut checked = 0;
                for i in (0..w.len()).step_by(7) {
                    for d in 0..2 {
                        let pos = warped(w.x[i], w.y[i], [0.0; 2], tt[i], flow[i], t_ref)[d];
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
