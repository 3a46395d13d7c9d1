//! Contrast maximisation (REFERENCE.md §5): L_CM = −[f(IWE_fw) + f(IWE_bw)] for a window's
//! events warped by the mesh flow to its end (t_ref = 1) and its start (t_ref = 0), f a focus
//! measure (variance by default), with the gradient w.r.t. both frames' parameters.
//!
//! Per-event flow: the mesh flow at the event's pixel (events sit on integer pixels, so the
//! reference code's floor lookup and a bilinear lookup coincide). Off the hand the flow is 0:
//! those events are not moved. Chain: ∂L/∂F_i from the voting adjoint ([`crate::iwe`]), summed
//! per pixel into ∂L/∂F(x), then the mesh-flow adjoint ([`crate::flow::mesh`]).

use hand_model::{HandModel, HandParams, NUM_PARAMS};

use crate::camera::Camera;
use crate::events::Window;
use crate::flow::mesh::{MeshFlow, MeshFlowConfig};
use crate::flow::FlowField;
use crate::iwe::{focus_with_gradient, Focus, Iwe, SparseIwe};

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

/// L_CM of the events under a given flow field, and ∂L/∂F(x) per pixel.
pub fn cm_from_field(w: &Window<'_>, t0: i64, t1: i64, field: &FlowField, focus: Focus) -> (CmValue, Vec<[f64; 2]>) {
    cm_from_field_in(w, t0, t1, field, focus, None)
}

/// The per-event flow: the field at each event's pixel.
pub fn event_flow(w: &Window<'_>, field: &FlowField) -> Vec<[f64; 2]> {
    (0..w.len()).map(|i| field.at(w.x[i] as usize, w.y[i] as usize)).collect()
}

/// [`cm_from_field`] with the voting cells of the forward and backward IWE given (see
/// [`crate::iwe::SparseIwe::vote`]).
pub fn cm_from_field_in(
    w: &Window<'_>,
    t0: i64,
    t1: i64,
    field: &FlowField,
    focus: Focus,
    cells: Option<&[Vec<[f64; 2]>; 2]>,
) -> (CmValue, Vec<[f64; 2]>) {
    let mut sc = CmScratch::default();
    let v = cm_in(w, t0, t1, field, focus, cells, &mut sc);
    let mut grad = vec![[0.0f64; 2]; field.flow.len()];
    for &(k, g) in &sc.grad {
        grad[k as usize] = g;
    }
    (v, grad)
}

/// Buffers of the CM term, reused across evaluations (see [`cm_in`]).
#[derive(Debug, Clone, Default)]
pub struct CmScratch {
    tt: Vec<f64>,
    flow: Vec<[f64; 2]>,
    /// The forward (t_ref = 1) and backward (t_ref = 0) IWE of the last evaluation.
    pub iwe: [SparseIwe; 2],
    grad_img: Vec<[f64; 2]>,
    listed: Vec<bool>,
    /// ∂L/∂F of the last evaluation at the covered pixels that hold events, each once:
    /// (y·W + x, ∂L/∂F(x)). Zero elsewhere.
    pub grad: Vec<(u32, [f64; 2])>,
}

/// A focus measure's gradient ∂f/∂I: the variance's from its channel means, or an image.
enum FocusGradient {
    Variance([f64; 2]),
    Image(Iwe),
}

/// L_CM of the events under a given flow field, with ∂L/∂F left in `sc.grad` (sparse) and the
/// two IWEs in `sc.iwe`. O(events) for the variance; the other focus measures sweep the image.
pub fn cm_in(
    w: &Window<'_>,
    t0: i64,
    t1: i64,
    field: &FlowField,
    focus: Focus,
    cells: Option<&[Vec<[f64; 2]>; 2]>,
    sc: &mut CmScratch,
) -> CmValue {
    let (width, height) = (field.width, field.height);
    let plane = width * height;
    let span = (t1 - t0).max(1) as f64;
    sc.tt.clear();
    sc.tt.extend(w.t.iter().map(|&t| (t - t0) as f64 / span));
    sc.flow.clear();
    sc.flow.extend((0..w.len()).map(|i| field.at(w.x[i] as usize, w.y[i] as usize)));
    if sc.grad_img.len() != plane {
        sc.grad_img = vec![[0.0; 2]; plane];
        sc.listed = vec![false; plane];
    }
    sc.grad.clear();
    let mut f = [0.0; 2];
    for (slot, t_ref) in [(0usize, 1.0), (1, 0.0)] {
        let CmScratch { tt, flow, iwe, grad_img, listed, grad, .. } = &mut *sc;
        let img = &mut iwe[slot];
        img.vote(w, tt, flow, t_ref, width, height, cells.map(|c| &c[slot][..]));
        // ∂f/∂I: the variance's (I − μ_c)/N is evaluated where events voted, the other
        // measures give an image.
        let (value, gradient) = if focus == Focus::Variance {
            let (value, mu) = img.variance_and_means();
            (value, FocusGradient::Variance(mu))
        } else {
            let (value, gi) = focus_with_gradient(&img.iwe, focus);
            (value, FocusGradient::Image(gi))
        };
        f[slot] = value;
        let (data, n) = (&img.iwe.data, plane as f64);
        let grad_at = |k: usize| match &gradient {
            FocusGradient::Variance(mu) => (data[k] - mu[(k >= plane) as usize]) / n,
            FocusGradient::Image(gi) => gi.data[k],
        };
        // L = −f: ∂L/∂F_i = −∂f/∂F_i, accumulated at the event's pixel; only events on the
        // hand (where the flow has a derivative) need the voting adjoint.
        for i in 0..w.len() {
            let k = w.y[i] as usize * width + w.x[i] as usize;
            if k < plane && field.covered[k] {
                let g = img.event_adjoint(i, w.p[i], tt[i], t_ref, &grad_at);
                grad_img[k][0] -= g[0];
                grad_img[k][1] -= g[1];
                if !listed[k] {
                    listed[k] = true;
                    grad.push((k as u32, [0.0; 2]));
                }
            }
        }
    }
    for (k, g) in sc.grad.iter_mut() {
        *g = std::mem::take(&mut sc.grad_img[*k as usize]);
        sc.listed[*k as usize] = false;
    }
    CmValue { loss: -(f[0] + f[1]), focus_fw: f[0], focus_bw: f[1] }
}

/// L_CM of a window between φ₀ and φ₁ and its gradients (∂L/∂φ₀, ∂L/∂φ₁).
#[allow(clippy::too_many_arguments)]
pub fn cm_with_gradient(
    model: &HandModel,
    cam: &Camera,
    w: &Window<'_>,
    t0: i64,
    t1: i64,
    p0: &HandParams,
    p1: &HandParams,
    flow_cfg: &MeshFlowConfig,
    focus: Focus,
) -> (CmValue, [f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
    let mf = MeshFlow::compute(model, cam, p0, p1, flow_cfg);
    let (value, grad_field) = cm_from_field(w, t0, t1, &mf.field, focus);
    let (g0, g1) = mf.adjoint(model, &grad_field);
    (value, g0, g1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::iwe::normalised_times;
    use crate::sim::{simulate, Gesture, Motion, SimConfig};
    use hand_model::testing::XorShift;

    /// The gradient of L_CM (frozen rasters and voting cells, as documented) against central
    /// differences (h = 1e-7) in random directions of (φ₀, φ₁). Bound: 1e-6 relative to
    /// |∇L|·|direction|. (Without frozen cells the comparison fails for motions with a zero
    /// flow component: every event then sits on a cell boundary in that axis, where the
    /// IWE's derivative is one-sided.)
    #[test]
    fn cm_gradient_matches_central_differences() {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::SwipeRight, 1.0, 0.4, 0.3, 4);
        let cfg = SimConfig::default();
        let sim = simulate(&model, &motion, &cfg, 0.3, 4);
        let (t0, t1) = (100_000, 166_667);
        let w = sim.events.window(t0, t1);
        assert!(w.len() > 2000);
        let (p0, p1) = (motion.params_at(0.1), motion.params_at(0.166667));
        let fcfg = MeshFlowConfig::default();
        let mf = MeshFlow::compute(&model, &cfg.camera, &p0, &p1, &fcfg);
        let (value, gf) = cm_from_field(&w, t0, t1, &mf.field, Focus::Variance);
        let (g0, g1) = mf.adjoint(&model, &gf);
        let norm = g0.iter().chain(&g1).map(|x| x * x).sum::<f64>().sqrt();
        assert!(value.loss < 0.0 && norm > 0.0);
        // Voting cells frozen at the base point (documented): the derivative is then two-sided.
        let tt = normalised_times(&w, t0, t1);
        let flow = event_flow(&w, &mf.field);
        let cells = [crate::iwe::voting_cells(&w, &tt, &flow, 1.0), crate::iwe::voting_cells(&w, &tt, &flow, 0.0)];
        let mut g = XorShift::new(9);
        const H: f64 = 1e-7;
        for trial in 0..6 {
            let dir: Vec<f64> = (0..2 * NUM_PARAMS).map(|_| g.symmetric()).collect();
            let dn = dir.iter().map(|x| x * x).sum::<f64>().sqrt();
            let at = |s: f64| {
                let a: Vec<f64> = p0.to_vec().iter().zip(&dir[..NUM_PARAMS]).map(|(x, d)| x + s * d).collect();
                let b: Vec<f64> = p1.to_vec().iter().zip(&dir[NUM_PARAMS..]).map(|(x, d)| x + s * d).collect();
                let field = mf.frozen(&model, &HandParams::try_from_slice(&a).unwrap(), &HandParams::try_from_slice(&b).unwrap(), &fcfg);
                cm_from_field_in(&w, t0, t1, &field, Focus::Variance, Some(&cells)).0.loss
            };
            let fd = (at(H) - at(-H)) / (2.0 * H);
            let an: f64 = g0.iter().chain(&g1).zip(&dir).map(|(a, b)| a * b).sum();
            assert!((fd - an).abs() < 1e-6 * norm * dn, "trial {trial}: analytic {an:e} fd {fd:e} (|∇L| {norm:e})");
        }
    }
}
