//! Contrast maximisation (REFERENCE.md §5): L_CM = −[f(IWE_fw) + f(IWE_bw)] for a window's
//! events warped by the mesh flow to its end (t_ref = 1) and its start (t_ref = 0), f a focus
//! measure (variance by default), with the gradient w.r.t. both frames' parameters.
//!
//! Per-event flow: the mesh flow at the event's pixel (events sit on integer pixels, so the
//! reference code's floor lookup and a bilinear lookup coincide). Off the hand the flow is 0:
//! those events are not moved. Chain: ∂L/∂F_i from the voting adjoint ([`crate::iwe`]), summed
//! per pixel into ∂L/∂F(x), then the mesh-flow adjoint ([`crate::flow::mesh`]).

use hand_model::HandParams;

use crate::ascending::for_each_ascending_unique;
use crate::events::Window;
use crate::flow::mesh::{MeshFlow, MeshFlowConfig, SetFlow};
use crate::flow::FlowField;
use crate::iwe::{dither, focus_with_gradient, Focus, Iwe, SparseIwe, VarianceGradient, Warp};
use crate::window::FitWindow;

use super::Term;

/// The CM term's value and parts.
#[derive(Debug, Clone, PartialEq)]
pub struct CmValue {
    /// L_CM = −(f_fw + f_bw).
    pub loss: f64,
    /// Focus of the forward IWE (t_ref = 1).
    pub focus_fw: f64,
    /// Focus of the backward IWE (t_ref = 0).
    pub focus_bw: f64,
}

/// How the CM term votes and scores: the focus measure, the seed of the events' sub-pixel
/// dither ([`dither`]; `None`: warped from their pixel centres), and the side of the IWE grid's
/// cells in pixels (1: the pixel grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Voting {
    /// The focus measure f.
    pub focus: Focus,
    /// The dither's seed, if any.
    pub dither_seed: Option<u64>,
    /// Cell side s.
    pub scale: usize,
}

impl Voting {
    /// The variance on the pixel grid, events at their pixel centres (the paper's).
    pub const fn variance() -> Self {
        Self { focus: Focus::Variance, dither_seed: None, scale: 1 }
    }
}

/// L_CM of the events under a given flow field, and ∂L/∂F(x) per pixel.
pub fn cm_from_field(w: &Window<'_>, t0: i64, t1: i64, field: &FlowField, focus: Focus) -> (CmValue, Vec<[f64; 2]>) {
    cm_from_field_in(w, (t0, t1), field, Voting { focus, ..Voting::variance() }, None)
}

/// The per-event flow: the field at each event's pixel.
pub fn event_flow(w: &Window<'_>, field: &FlowField) -> Vec<[f64; 2]> {
    (0..w.len()).map(|i| field.at(w.x[i] as usize, w.y[i] as usize)).collect()
}

/// [`cm_from_field`] with the voting cells of the forward and backward IWE given (see
/// [`crate::iwe::SparseIwe::vote`]), the events dithered with this seed ([`dither`]) or
/// not, on an IWE grid of `scale` × `scale` pixel cells ([`cm_in`]).
pub fn cm_from_field_in(
    w: &Window<'_>,
    span: (i64, i64),
    field: &FlowField,
    voting: Voting,
    cells: Option<&[Vec<[f64; 2]>; 2]>,
) -> (CmValue, Vec<[f64; 2]>) {
    let mut sc = CmScratch::default();
    let v = cm_in(w, span, field.into(), voting, cells, &mut sc);
    let mut grad = vec![[0.0f64; 2]; field.flow.len()];
    for &(k, g) in sc.grad() {
        grad[k as usize] = g;
    }
    (v, grad)
}

/// What a [`CmScratch`]'s per-window buffers were built for: (t0, t1), the image size, the
/// dither seed, and the events' t, x, y.
#[derive(Debug, Clone, Default, PartialEq)]
struct WindowKey {
    span: (i64, i64),
    image: (usize, usize),
    dither: Option<u64>,
    t: Vec<i64>,
    x: Vec<u16>,
    y: Vec<u16>,
    sub: Vec<[f32; 2]>,
}

/// Buffers of the CM term, reused across evaluations (see [`cm_in`]).
///
/// The per-event buffers hold the window's events in pixel order (ascending y·W + x, in time
/// order within a pixel; `order[i]`: the window's index of event i), so that the votes, the
/// voting adjoints and the sums per pixel walk the image row by row instead of at random.
#[derive(Debug, Clone, Default)]
pub struct CmScratch {
    /// The window the per-window buffers below were built for.
    window: WindowKey,
    /// Per event (pixel order): its index in the window.
    order: Vec<u32>,
    /// Per event (pixel order): t, x, y, p.
    ev_t: Vec<i64>,
    ev_x: Vec<u16>,
    ev_y: Vec<u16>,
    ev_p: Vec<bool>,
    /// Per event: t̃ = (t − t0)/(t1 − t0).
    tt: Vec<f64>,
    /// Per event: its dither δ (empty without).
    offset: Vec<[f64; 2]>,
    /// Per image pixel (and one for outside): its slot while the slots are built, otherwise
    /// `u32::MAX`.
    slot_map: Vec<u32>,
    /// Per event: the index of its pixel among the window's distinct event pixels.
    event_slot: Vec<u32>,
    /// The distinct event pixels (y·W + x, `u32::MAX` outside the image), ascending.
    slot_pixel: Vec<u32>,
    /// Per distinct pixel: the flow there, whether the flow covers it, and ∂L/∂F there.
    slot_flow: Vec<[f64; 2]>,
    slot_covered: Vec<bool>,
    slot_grad: Vec<[f64; 2]>,
    /// Per event: the flow at its pixel.
    flow: Vec<[f64; 2]>,
    /// The forward (t_ref = 1) and backward (t_ref = 0) IWE of the last evaluation.
    pub iwe: [SparseIwe; 2],
    /// ∂L/∂F of the last evaluation as (pixel, value) pairs ([`CmScratch::grad`]), built when
    /// first asked for.
    grad: std::cell::OnceCell<Vec<(u32, [f64; 2])>>,
}

impl CmScratch {
    /// ∂L/∂F of the last evaluation per distinct event pixel: the pixels (y·W + x, ascending,
    /// `u32::MAX` for events outside the image) and ∂L/∂F there (zero where the flow covers
    /// nothing), for [`MeshFlow::adjoint_listed_with`].
    pub fn slot_gradient(&self) -> (&[u32], &[[f64; 2]]) {
        (&self.slot_pixel, &self.slot_grad)
    }

    /// ∂L/∂F of the last evaluation at the covered pixels that hold events, each once:
    /// (y·W + x, ∂L/∂F(x)), ascending (zero elsewhere). Built from the per-slot gradient on
    /// first use after an evaluation (a caller that takes [`Self::slot_gradient`] never pays
    /// for it).
    pub fn grad(&self) -> &[(u32, [f64; 2])] {
        self.grad.get_or_init(|| {
            let slots = self.slot_pixel.iter().zip(&self.slot_covered).zip(&self.slot_grad);
            slots.filter(|((_, &c), _)| c).map(|((&k, _), &g)| (k, g)).collect()
        })
    }

    /// Builds the per-window buffers (normalised times, each event's pixel slot) unless they
    /// are for this window already (a solver evaluates one window many times).
    fn prepare_window(&mut self, w: &Window<'_>, t0: i64, t1: i64, width: usize, height: usize, seed: Option<u64>) {
        let k = &self.window;
        if (k.span, k.image, k.dither) == ((t0, t1), (width, height), seed)
            && k.t[..] == w.t[..]
            && k.x[..] == w.x[..]
            && k.y[..] == w.y[..]
            && k.sub[..] == w.sub[..]
        {
            return;
        }
        // Slots in ascending pixel order (the order of the gradient list, and of the mesh
        // flow's pixel set, whose rasters the adjoint then reads front to back): the distinct
        // pixels read off a bitset, then a per-pixel map to their slots (entry W·H for the
        // pixels outside the image), reset afterwards.
        let plane = width * height;
        self.slot_map.resize(plane + 1, u32::MAX);
        self.slot_pixel.clear();
        self.event_slot.clear();
        let pixel = |i: usize| {
            let (x, y) = (w.x[i] as usize, w.y[i] as usize);
            if x < width && y < height {
                y * width + x
            } else {
                plane
            }
        };
        let slot_pixel = &mut self.slot_pixel;
        for_each_ascending_unique((0..w.len()).map(pixel), plane + 1, |k| slot_pixel.push(if k < plane { k as u32 } else { u32::MAX }));
        for (j, &k) in self.slot_pixel.iter().enumerate() {
            self.slot_map[if k == u32::MAX { plane } else { k as usize }] = j as u32;
        }
        // The events in slot order, by a counting sort (stable: time order within a pixel):
        // `start` counts the events per slot, then holds each slot's next position.
        let n_slots = self.slot_pixel.len();
        let slot_of: Vec<u32> = (0..w.len()).map(|i| self.slot_map[pixel(i)]).collect();
        for &k in &self.slot_pixel {
            self.slot_map[if k == u32::MAX { plane } else { k as usize }] = u32::MAX;
        }
        let mut start = vec![0u32; n_slots + 1];
        slot_of.iter().for_each(|&j| start[j as usize + 1] += 1);
        for j in 0..n_slots {
            start[j + 1] += start[j];
        }
        self.order.clear();
        self.order.resize(w.len(), 0);
        for (i, &j) in slot_of.iter().enumerate() {
            let q = &mut start[j as usize];
            self.order[*q as usize] = i as u32;
            *q += 1;
        }
        let order = &self.order;
        self.event_slot.extend(order.iter().map(|&i| slot_of[i as usize]));
        gather(&mut self.ev_t, w.t, order);
        gather(&mut self.ev_x, w.x, order);
        gather(&mut self.ev_y, w.y, order);
        gather(&mut self.ev_p, w.p, order);
        let span = (t1 - t0).max(1) as f64;
        self.tt.clear();
        self.tt.extend(self.ev_t.iter().map(|&t| (t - t0) as f64 / span));
        // Each event's offset from its pixel centre: its sub-pixel position, plus the dither.
        self.offset.clear();
        if seed.is_some() || !w.sub.is_empty() {
            let (t, x, y, p) = (&self.ev_t, &self.ev_x, &self.ev_y, &self.ev_p);
            self.offset.extend((0..t.len()).map(|j| {
                let mut d = seed.map_or([0.0; 2], |s| dither(t[j], x[j], y[j], p[j], s));
                if let Some(s) = w.sub.get(order[j] as usize) {
                    d = [d[0] + s[0] as f64, d[1] + s[1] as f64];
                }
                d
            }));
        }
        let k = &mut self.window;
        (k.span, k.image, k.dither) = ((t0, t1), (width, height), seed);
        k.t.clear();
        k.t.extend_from_slice(w.t);
        k.x.clear();
        k.x.extend_from_slice(w.x);
        k.y.clear();
        k.y.extend_from_slice(w.y);
        k.sub.clear();
        k.sub.extend_from_slice(w.sub);
    }
}

/// `out[i] = src[order[i]]`.
fn gather<T: Copy>(out: &mut Vec<T>, src: &[T], order: &[u32]) {
    out.clear();
    out.extend(order.iter().map(|&i| src[i as usize]));
}

/// Where the CM term reads the flow: a field over the image, or a mesh flow's values at the
/// slots of its pixel set ([`MeshFlow::at_set`]; zero at pixels the set lacks).
#[derive(Debug, Clone, Copy)]
pub enum FlowAt<'a> {
    /// A dense field.
    Field(&'a FlowField),
    /// Per pixel of a set.
    Set(SetFlow<'a>),
}

impl<'a> From<&'a FlowField> for FlowAt<'a> {
    fn from(f: &'a FlowField) -> Self {
        FlowAt::Field(f)
    }
}

impl<'a> From<SetFlow<'a>> for FlowAt<'a> {
    fn from(s: SetFlow<'a>) -> Self {
        FlowAt::Set(s)
    }
}

/// A focus measure's gradient ∂f/∂I: the variance's from its channel means, or an image.
enum FocusGradient {
    Variance([f64; 2]),
    Image(Iwe),
}

/// L_CM of the events under a given flow (a field, or values at a pixel set: [`FlowAt`]), with
/// ∂L/∂F left in `sc` (per slot: [`CmScratch::slot_gradient`]; as pairs: [`CmScratch::grad`]) and the two
/// IWEs in `sc.iwe`; the events warped from their pixel centres, or from their dithered
/// positions with `dither_seed` ([`dither`]), voted on a grid of `scale` × `scale` pixel cells
/// (1: the pixels; x′ votes at x′/s, and the focus f_s of the coarse image enters as
/// f_s·N_s/N, N_s its cells, N the image's pixels). O(events) for the variance; the other
/// focus measures sweep the image.
pub fn cm_in(
    w: &Window<'_>,
    (t0, t1): (i64, i64),
    flow: FlowAt<'_>,
    voting: Voting,
    cells: Option<&[Vec<[f64; 2]>; 2]>,
    sc: &mut CmScratch,
) -> CmValue {
    let Voting { focus, dither_seed, scale } = voting;
    let (width, height) = match flow {
        FlowAt::Field(f) => (f.width, f.height),
        FlowAt::Set(s) => (s.width, s.height),
    };
    let plane = width * height;
    sc.prepare_window(w, t0, t1, width, height, dither_seed);
    // The flow at each distinct event pixel, then at each event.
    sc.slot_flow.clear();
    sc.slot_covered.clear();
    match flow {
        FlowAt::Field(field) => {
            for &k in &sc.slot_pixel {
                let (f, c) = if k == u32::MAX { ([0.0; 2], false) } else { (field.flow[k as usize], field.covered[k as usize]) };
                sc.slot_flow.push(f);
                sc.slot_covered.push(c);
            }
        }
        FlowAt::Set(set) if sc.slot_pixel.starts_with(set.pixels) && sc.slot_pixel[set.pixels.len()..].iter().all(|&k| k == u32::MAX) => {
            // The set is the events' pixels (as the objective builds it): a copy.
            let n = sc.slot_pixel.len();
            sc.slot_flow.extend_from_slice(set.flow);
            sc.slot_flow.resize(n, [0.0; 2]);
            sc.slot_covered.extend(set.count.iter().map(|&m| m > 0));
            sc.slot_covered.resize(n, false);
        }
        FlowAt::Set(set) => {
            // Both pixel lists ascend: one merge.
            let mut j = 0;
            for &k in &sc.slot_pixel {
                while j < set.pixels.len() && set.pixels[j] < k {
                    j += 1;
                }
                let (f, c) = if set.pixels.get(j) == Some(&k) { (set.flow[j], set.count[j] > 0) } else { ([0.0; 2], false) };
                sc.slot_flow.push(f);
                sc.slot_covered.push(c);
            }
        }
    }
    sc.slot_grad.clear();
    sc.slot_grad.resize(sc.slot_pixel.len(), [0.0; 2]);
    sc.flow.clear();
    sc.flow.extend(sc.event_slot.iter().map(|&j| sc.slot_flow[j as usize]));
    // Given voting cells are per window event: in pixel order like the events.
    let cells: Option<[Vec<[f64; 2]>; 2]> = cells.map(|c| {
        c.each_ref().map(|c| {
            let mut v = vec![];
            gather(&mut v, c, &sc.order);
            v
        })
    });
    {
        // Both IWEs, their writes interleaved event by event.
        let CmScratch { ev_t, ev_x, ev_y, ev_p, tt, offset, flow, iwe, .. } = &mut *sc;
        // Sub-pixel positions are in the offsets.
        let ordered = Window { t: ev_t, x: ev_x, y: ev_y, p: ev_p, sub: &[], width: w.width, height: w.height };
        let offset = (!offset.is_empty()).then_some(&offset[..]);
        let warp = Warp { events: ordered, tt, flow, offset };
        SparseIwe::vote_pair(iwe, &warp, (width, height), cells.as_ref().map(|c| [&c[0][..], &c[1][..]]), scale);
    }
    let mut f = [0.0; 2];
    for (slot, t_ref) in [(0usize, 1.0), (1, 0.0)] {
        let CmScratch { tt, iwe, event_slot, slot_covered, slot_grad, .. } = &mut *sc;
        let img = &mut iwe[slot];
        // ∂f/∂I: the variance's (I − μ_c)/N is evaluated where events voted, the other
        // measures give an image.
        let (value, gradient) = if focus == Focus::Variance {
            let (value, mu) = img.variance_and_means();
            (value, FocusGradient::Variance(mu))
        } else {
            let (value, gi) = focus_with_gradient(&img.iwe, focus);
            (value, FocusGradient::Image(gi))
        };
        // A coarser grid's focus is weighted by r = N_s/N, so that its balance with the prior
        // stays that of the pixel grid's (for the variance, r·∂Var_s/∂I = (I − μ)/N).
        let r = (img.iwe.width * img.iwe.height) as f64 / plane as f64;
        f[slot] = value * r;
        let inv_n = 1.0 / plane as f64;
        // L = −f: ∂L/∂F_i = −∂f/∂F_i, accumulated at the event's pixel; only events on the
        // hand (where the flow has a derivative) need the voting adjoint.
        match &gradient {
            FocusGradient::Variance(mu) => {
                img.variance_adjoint_at_slots(tt, t_ref, VarianceGradient { mu: *mu, scale: inv_n }, event_slot, slot_covered, slot_grad)
            }
            FocusGradient::Image(gi) => {
                for (i, &j) in event_slot.iter().enumerate() {
                    let j = j as usize;
                    if slot_covered[j] {
                        let g = img.event_adjoint(i, tt[i], t_ref, &|q| r * gi.data[q]);
                        slot_grad[j][0] -= g[0];
                        slot_grad[j][1] -= g[1];
                    }
                }
            }
        }
    }
    sc.grad.take();
    CmValue { loss: -(f[0] + f[1]), focus_fw: f[0], focus_bw: f[1] }
}

/// L_CM of the window `win` between its φ₀ and `p1` under the mesh flow, and its gradients
/// (∂L/∂φ₀, ∂L/∂φ₁).
pub fn cm_with_gradient(win: &FitWindow<'_>, p1: &HandParams, flow_cfg: &MeshFlowConfig, focus: Focus) -> Term {
    let model = win.model;
    let mf = MeshFlow::compute(model, &win.camera, &win.p0, p1, flow_cfg);
    let (value, grad_field) = cm_from_field(&win.events(), win.t0, win.t1, mf.field(), focus);
    let (d_phi0, d_phi1) = mf.adjoint(model, &grad_field);
    Term { loss: value.loss, d_phi0, d_phi1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::EventStream;
    use crate::iwe::normalised_times;
    use crate::sim::{simulate, Gesture, Motion, SimConfig};
    use hand_model::testing::central;
    use hand_model::testing::XorShift;
    use hand_model::NUM_PARAMS;

    /// The 66.67 ms window the tests read, µs.
    const WINDOW: (i64, i64) = (100_000, 166_667);

    /// 0.3 s of a gesture simulated with the built-in hand at 0.4 m (seed 4).
    fn simulated(gesture: Gesture) -> (hand_model::HandModel, Motion, SimConfig, crate::sim::Simulation) {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, gesture, 1.0, 0.4, 0.3, 4);
        let cfg = SimConfig::default();
        let sim = simulate(&model, &motion, &cfg, 0.3, 4);
        (model, motion, cfg, sim)
    }

    /// Events with sub-pixel positions (undistorted ones) are warped from those positions: the
    /// CM term of such a window is −(Var(IWE₁) + Var(IWE₀)) of the images `warp_and_vote`
    /// votes from the positions, equal to the votes of the whole-pixel events with the offsets
    /// given as the warp's δ, and not the CM term of the whole-pixel events.
    #[test]
    fn sub_pixel_positions_are_warped_from_where_they_are() {
        let mut g = XorShift::new(31);
        let (mut at, mut whole) = (EventStream::new(40, 30), EventStream::new(40, 30));
        for i in 0..400 {
            let pos = [5.0 + 30.0 * g.uniform(), 5.0 + 20.0 * g.uniform()];
            let on = g.uniform() < 0.5;
            at.push_at(i, pos, on);
            whole.push(i, pos[0].round() as u16, pos[1].round() as u16, on);
        }
        assert_eq!(at.sub.len(), 400);
        let (wa, ww) = (at.as_window(), whole.as_window());
        let mut field = FlowField::zeros(40, 30);
        field.flow.iter_mut().for_each(|f| *f = [1.3, -0.7]);
        field.covered.iter_mut().for_each(|c| *c = true);
        let tt = normalised_times(&wa, 0, 400);
        let flow = vec![[1.3, -0.7]; 400];
        let mut buffer = vec![];
        let offsets = wa.subpixel_offsets(&mut buffer).unwrap();
        let mut manual = 0.0;
        for t_ref in [1.0, 0.0] {
            let img = crate::iwe::warp_and_vote(&wa, &tt, &flow, t_ref, 40, 30);
            let mut s = SparseIwe::default();
            s.vote(&Warp { events: ww, tt: &tt, flow: &flow, offset: Some(offsets) }, t_ref, (40, 30), None);
            assert_eq!(img.data, s.iwe.data, "t_ref {t_ref}");
            manual -= focus_with_gradient(&img, Focus::Variance).0;
        }
        let voting = Voting { focus: Focus::Variance, dither_seed: None, scale: 1 };
        let (got, _) = cm_from_field_in(&wa, (0, 400), &field, voting, None);
        let (pixels, _) = cm_from_field_in(&ww, (0, 400), &field, voting, None);
        assert!((got.loss - manual).abs() < 1e-12 * manual.abs(), "{} vs {manual}", got.loss);
        assert!((pixels.loss - manual).abs() > 1e-6 * manual.abs(), "the offsets change the term");
    }

    /// The gradient of L_CM (frozen rasters and voting cells, as documented) against central
    /// differences (h = 1e-7) in random directions of (φ₀, φ₁). Bound: 1e-6 relative to
    /// |∇L|·|direction|. (Without frozen cells the comparison fails for motions with a zero
    /// flow component: every event then sits on a cell boundary in that axis, where the
    /// IWE's derivative is one-sided.) With and without the events' dither, on the pixel grid
    /// and on a grid of 3 × 3 pixel cells.
    #[test]
    fn cm_gradient_matches_central_differences() {
        for (seed, scale) in [(None, 1), (Some(7), 1), (None, 3), (Some(7), 3)] {
            cm_gradient_matches_central_differences_with(seed, scale);
        }
    }

    /// The cusp at zero motion and what the dither does to it: for a uniform flow ε·(1, ½)
    /// over the image, L_CM(ε) has a kink at ε = 0 with the events on their pixel centres (it
    /// rises on both sides, by an amount proportional to |ε|), and is smooth there with the
    /// events dithered (its second difference ≪ its first).
    #[test]
    fn zero_motion_is_a_cusp_of_the_contrast_unless_the_events_are_dithered() {
        let (_, _, cfg, sim) = simulated(Gesture::Grab);
        let (t0, t1) = WINDOW;
        let w = sim.events.window(t0, t1);
        assert!(w.len() > 1000, "{}", w.len());
        let (width, height) = (cfg.camera.width as usize, cfg.camera.height as usize);
        let loss = |eps: f64, seed: Option<u64>| {
            let mut field = FlowField::zeros(width, height);
            field.flow.iter_mut().for_each(|f| *f = [eps, 0.5 * eps]);
            field.covered.iter_mut().for_each(|c| *c = true);
            cm_from_field_in(&w, (t0, t1), &field, Voting { focus: Focus::Variance, dither_seed: seed, scale: 1 }, None).0.loss
        };
        const H: f64 = 1e-3;
        for seed in [None, Some(3)] {
            let (lm, l0, lp) = (loss(-H, seed), loss(0.0, seed), loss(H, seed));
            let (first, second) = ((lp - lm).abs() / 2.0, lp + lm - 2.0 * l0);
            eprintln!("{seed:?}: L(−h) − L(0) = {:e}, L(h) − L(0) = {:e}", lm - l0, lp - l0);
            match seed {
                None => assert!(lm > l0 && lp > l0 && second > 10.0 * first, "{seed:?}: first {first:e}, second {second:e}"),
                Some(_) => assert!(second.abs() < 0.1 * first, "{seed:?}: first {first:e}, second {second:e}"),
            }
        }
    }

    /// The CM term reads a mesh flow at a pixel set as it reads the same flow as a field, bit
    /// for bit: at the events' own pixels (the slots copied), and at a superset and a subset of
    /// them (merged; the pixels the subset lacks have no flow); the first two also give the
    /// dense flow's loss and ∂L/∂F.
    #[test]
    fn the_flow_at_a_pixel_set_reads_as_the_field() {
        let (model, motion, cfg, sim) = simulated(Gesture::Wave);
        let (t0, t1) = WINDOW;
        let w = sim.events.window(t0, t1);
        let (p0, p1) = (motion.params_at(0.1), motion.params_at(0.166667));
        let fcfg = MeshFlowConfig::default();
        let dense = MeshFlow::compute(&model, &cfg.camera, &p0, &p1, &fcfg);
        let width = cfg.camera.width;
        let events: Vec<u32> = (0..w.len()).map(|i| w.y[i] as u32 * width + w.x[i] as u32).collect();
        let superset: Vec<u32> = events.iter().copied().chain((0..2000).map(|k| k * 37)).collect();
        let subset: Vec<u32> = events.iter().copied().filter(|k| k % 3 != 0).collect();
        let mut sd = CmScratch::default();
        let vd = cm_in(&w, (t0, t1), dense.field().into(), Voting::variance(), None, &mut sd);
        let mut mf = MeshFlow::default();
        for (name, pixels) in [("events", &events), ("superset", &superset), ("subset", &subset)] {
            mf.compute_at_into(&model, &cfg.camera, (&p0, &p1), &fcfg, pixels);
            let (mut a, mut b) = (CmScratch::default(), CmScratch::default());
            let va = cm_in(&w, (t0, t1), mf.at_set().unwrap().into(), Voting::variance(), None, &mut a);
            let vb = cm_in(&w, (t0, t1), mf.field().into(), Voting::variance(), None, &mut b);
            assert_eq!((&va, a.grad()), (&vb, b.grad()), "{name}");
            assert!(a.grad().len() > 1000, "{name}: {}", a.grad().len());
            if name == "subset" {
                assert!(a.grad().len() < sd.grad().len() && va != vd);
            } else {
                assert_eq!((&va, a.grad()), (&vd, sd.grad()), "{name}");
            }
        }
    }

    /// The CM term sorts the events by pixel itself: the same events in another order (here
    /// reversed) give the same loss and ∂L/∂F, to rounding (the sums run in another order).
    #[test]
    fn the_order_of_the_events_does_not_matter() {
        let (model, motion, cfg, sim) = simulated(Gesture::SwipeRight);
        let (t0, t1) = WINDOW;
        let w = sim.events.window(t0, t1);
        let reversed = w.to_stream().select((0..w.len()).rev());
        let mf = MeshFlow::compute(&model, &cfg.camera, &motion.params_at(0.1), &motion.params_at(0.166667), &MeshFlowConfig::default());
        for seed in [None, Some(5)] {
            let (a, ga) = cm_from_field_in(&w, (t0, t1), mf.field(), Voting { focus: Focus::Variance, dither_seed: seed, scale: 1 }, None);
            let (b, gb) = cm_from_field_in(
                &reversed.as_window(),
                (t0, t1),
                mf.field(),
                Voting { focus: Focus::Variance, dither_seed: seed, scale: 1 },
                None,
            );
            assert!((a.loss - b.loss).abs() <= 1e-12 * a.loss.abs(), "{seed:?}: {} vs {}", a.loss, b.loss);
            let scale = ga.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(scale > 0.0);
            assert!(ga.iter().flatten().zip(gb.iter().flatten()).all(|(x, y)| (x - y).abs() <= 1e-12 * scale), "{seed:?}");
        }
    }

    fn cm_gradient_matches_central_differences_with(seed: Option<u64>, scale: usize) {
        let (model, motion, cfg, sim) = simulated(Gesture::SwipeRight);
        let (t0, t1) = WINDOW;
        let w = sim.events.window(t0, t1);
        assert!(w.len() > 2000);
        let (p0, p1) = (motion.params_at(0.1), motion.params_at(0.166667));
        let fcfg = MeshFlowConfig::default();
        let mf = MeshFlow::compute(&model, &cfg.camera, &p0, &p1, &fcfg);
        let (value, gf) = cm_from_field_in(&w, (t0, t1), mf.field(), Voting { focus: Focus::Variance, dither_seed: seed, scale }, None);
        let (g0, g1) = mf.adjoint(&model, &gf);
        let norm = g0.iter().chain(&g1).map(|x| x * x).sum::<f64>().sqrt();
        assert!(value.loss < 0.0 && norm > 0.0);
        // Voting cells frozen at the base point (documented): the derivative is then two-sided.
        let tt = normalised_times(&w, t0, t1);
        let flow = event_flow(&w, mf.field());
        let offset: Option<Vec<[f64; 2]>> = seed.map(|s| (0..w.len()).map(|i| dither(w.t[i], w.x[i], w.y[i], w.p[i], s)).collect());
        let cells = [1.0, 0.0].map(|t_ref| crate::iwe::voting_cells_scaled(&w, &tt, &flow, t_ref, offset.as_deref(), scale));
        let mut g = XorShift::new(9);
        const H: f64 = 1e-7;
        for trial in 0..6 {
            let dir: Vec<f64> = (0..2 * NUM_PARAMS).map(|_| g.symmetric()).collect();
            let dn = dir.iter().map(|x| x * x).sum::<f64>().sqrt();
            let at = |s: f64| {
                let a: Vec<f64> = p0.to_vec().iter().zip(&dir[..NUM_PARAMS]).map(|(x, d)| x + s * d).collect();
                let b: Vec<f64> = p1.to_vec().iter().zip(&dir[NUM_PARAMS..]).map(|(x, d)| x + s * d).collect();
                let field = mf.frozen(&model, &HandParams::try_from_slice(&a).unwrap(), &HandParams::try_from_slice(&b).unwrap(), &fcfg);
                cm_from_field_in(&w, (t0, t1), &field, Voting { focus: Focus::Variance, dither_seed: seed, scale }, Some(&cells)).0.loss
            };
            let fd = central(at, H);
            let an: f64 = g0.iter().chain(&g1).zip(&dir).map(|(a, b)| a * b).sum();
            assert!(
                (fd - an).abs() < 1e-6 * norm * dn,
                "{seed:?}, scale {scale}, trial {trial}: analytic {an:e} fd {fd:e} (|∇L| {norm:e})"
            );
        }
    }
}
