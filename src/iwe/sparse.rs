//! The IWE voted in place ([`SparseIwe`]): only the pixels events vote into are written and
//! cleared, so a vote, the variance and its adjoint cost O(events), not O(pixels).

use super::{floor_cell, warped, Iwe, Warp};
use crate::events::Window;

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
    if hand_model::cpu::has_avx2() {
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

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2;

/// ∂Var/∂I_c(p) = (I_c(p) − μ_c)·`scale` (the variance's gradient is (I − μ_c)/N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarianceGradient {
    /// The channel means μ_c.
    pub mu: [f64; 2],
    /// The factor (1/N for the variance).
    pub scale: f64,
}

impl SparseIwe {
    /// Votes the events, replacing the previous image. `cells` gives each event's voting cell
    /// (`None`: the cell its warped position falls in). With given cells the weights are the
    /// cells' bilinear functions extended linearly, the function whose derivative
    /// [`SparseIwe::adjoint_with`] is; events warped onto a cell boundary (e.g. those with
    /// t̃ = t_ref, which do not move) make the IWE's derivative one-sided there. The warp's `offset`:
    /// each event's sub-pixel dither δ ([`dither`]), or `None` to warp from the pixel centres.
    pub fn vote(&mut self, warp: &Warp<'_>, t_ref: f64, (width, height): (usize, usize), cells: Option<&[[f64; 2]]>) {
        // One loop per case, so that the loop without a dither has no per-event test for it.
        match warp.offset {
            Some(o) => self.vote_with(warp, t_ref, (width, height), cells, |i| o[i]),
            None => self.vote_with(warp, t_ref, (width, height), cells, |_| [0.0; 2]),
        }
    }

    /// Votes the events into two images: the forward IWE (t_ref = 1) into `imgs[0]` and the
    /// backward one (t_ref = 0) into `imgs[1]`, as two calls of [`SparseIwe::vote`] would (the
    /// same sums in the same order), with the two images' writes interleaved event by event;
    /// `cells`: each image's given voting cells, as in [`SparseIwe::vote`]. With `scale` s > 1
    /// the grid is s times coarser: each warped position x′ votes at x′/s into a ⌈W/s⌉×⌈H/s⌉
    /// image (s = 1: the pixel grid).
    pub fn vote_pair(
        imgs: &mut [SparseIwe; 2],
        warp: &Warp<'_>,
        (width, height): (usize, usize),
        cells: Option<[&[[f64; 2]]; 2]>,
        scale: usize,
    ) {
        let Warp { events: w, tt, flow, offset } = *warp;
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
    #[inline(always)]
    fn vote_with(
        &mut self,
        warp: &Warp<'_>,
        t_ref: f64,
        (width, height): (usize, usize),
        cells: Option<&[[f64; 2]]>,
        delta: impl Fn(usize) -> [f64; 2],
    ) {
        let Warp { events: w, tt, flow, .. } = *warp;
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
    pub fn variance_adjoint_at_slots(
        &self,
        tt: &[f64],
        t_ref: f64,
        g: VarianceGradient,
        event_slot: &[u32],
        covered: &[bool],
        slot_grad: &mut [[f64; 2]],
    ) {
        let VarianceGradient { mu, scale } = g;
        // With AVX2 (detected at run time) the four-pixel events' adjoint on 4-wide registers,
        // the same bit for bit.
        #[cfg(target_arch = "x86_64")]
        if hand_model::cpu::has_avx2() {
            // SAFETY: the CPU has AVX2 (tested just above).
            #[allow(unsafe_code)]
            unsafe {
                avx2::variance_adjoint_at_slots(self, tt, t_ref, g, event_slot, covered, slot_grad)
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

#[cfg(test)]
mod tests;
