//! Smoothness between consecutive frames (REFERENCE.md §7), with gradients.
//!
//! - Paper: L = sigmoid(max(0, λ_β‖Δβ‖² + λ_θ‖Δθ‖² − b)), λ_β 0.2, λ_θ 1.0, b 0.5, Δ = φ₁ − φ₀,
//!   θ MANO's 48-D pose: the global rotation and the 45-D articulation.
//! - Reference code: S = 1000·mse(Δtrans) + 0.1·mse(Δrot) + 1·mse(Δpose) + 0.2·mse(Δshape)
//!   (mse = mean of squared components), L = sigmoid(max(0, S − 0.5)).
//!
//! Below the margin both are the constant sigmoid(0) = ½ with zero gradient. ∂L/∂φ₀ = −∂L/∂φ₁.

use hand_model::params::{BETAS, GLOBAL_ORIENT, POSE, TRANS};
use hand_model::{HandParams, NUM_PARAMS};

use super::Term;

/// Which smoothness term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SmoothForm {
    /// The paper's (shape, global rotation and articulation).
    #[default]
    Paper,
    /// The reference code's (translation, rotation, articulation, shape).
    ReferenceCode,
    /// The reference code's weighted sum S itself, without the margin and the sigmoid: an
    /// unbounded Gaussian motion prior (L = S), for fitting.
    Quadratic,
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Per-group multipliers of the weights w_i: translation, global rotation, articulation, shape
/// (all 1: the forms as published).
pub type GroupScale = [f64; 4];

/// Per-component weights w_i of S = Σ_i w_i (φ₁ − φ₀)_i², times the group multipliers.
fn weights(form: SmoothForm, scale: &GroupScale) -> [f64; NUM_PARAMS] {
    let mut w = [0.0; NUM_PARAMS];
    match form {
        SmoothForm::Paper => {
            w[GLOBAL_ORIENT..POSE + 45].iter_mut().for_each(|x| *x = 1.0);
            w[BETAS..].iter_mut().for_each(|x| *x = 0.2);
        }
        SmoothForm::ReferenceCode | SmoothForm::Quadratic => {
            w[TRANS..TRANS + 3].iter_mut().for_each(|x| *x = 1000.0 / 3.0);
            w[GLOBAL_ORIENT..GLOBAL_ORIENT + 3].iter_mut().for_each(|x| *x = 0.1 / 3.0);
            w[POSE..POSE + 45].iter_mut().for_each(|x| *x = 1.0 / 45.0);
            w[BETAS..].iter_mut().for_each(|x| *x = 0.2 / 10.0);
        }
    }
    for (range, k) in [(TRANS..GLOBAL_ORIENT, 0), (GLOBAL_ORIENT..POSE, 1), (POSE..BETAS, 2), (BETAS..NUM_PARAMS, 3)] {
        w[range].iter_mut().for_each(|x| *x *= scale[k]);
    }
    w
}

/// The margin b of sigmoid(max(0, S − b)).
const MARGIN: f64 = 0.5;

/// The smoothness term in residual form: L = sigmoid(max(0, ‖r‖² − b)) with r_i = sqrt(w_i)·Δ_i
/// (Δ = φ₁ − φ₀, ∂r_i/∂φ₁,i = sqrt(w_i) = −∂r_i/∂φ₀,i: a diagonal Jacobian, returned as its
/// diagonal) and the outer factor σ′(z) (0 below the margin; 1 for [`SmoothForm::Quadratic`],
/// L = ‖r‖²), so that the Gauss–Newton Hessian w.r.t. φ₁ is 2·outer·diag(w).
pub fn smooth_residuals(
    p0: &HandParams,
    p1: &HandParams,
    form: SmoothForm,
    scale: &GroupScale,
) -> ([f64; NUM_PARAMS], [f64; NUM_PARAMS], f64) {
    let w = weights(form, scale);
    let (a, b) = (p0.to_vec(), p1.to_vec());
    let r: [f64; NUM_PARAMS] = std::array::from_fn(|i| w[i].sqrt() * (b[i] - a[i]));
    if form == SmoothForm::Quadratic {
        return (r, w.map(f64::sqrt), 1.0);
    }
    let z = r.iter().map(|x| x * x).sum::<f64>() - MARGIN;
    let outer = if z > 0.0 {
        let s = sigmoid(z);
        s * (1.0 - s)
    } else {
        0.0
    };
    (r, w.map(f64::sqrt), outer)
}

/// The centre φ₀ + w·(s − φ₀) of a motion prior that pulls towards both φ₀ and a prediction s
/// of φ₁, with weights 1 − w and w: for the quadratic form,
/// (1 − w)·S(φ₀, φ₁) + w·S(s, φ₁) = S(c, φ₁) + w(1 − w)·S(φ₀, s), so centring on c is the
/// weighted pair up to a constant (w = 0: φ₀, w = 1: s).
pub fn blended_centre(p0: &HandParams, s: &HandParams, w: f64) -> HandParams {
    // The ends exactly (a + 1·(b − a) need not round to b).
    if w == 0.0 {
        return *p0;
    }
    if w == 1.0 {
        return *s;
    }
    let (a, b) = (p0.to_vec(), s.to_vec());
    let c: Vec<f64> = a.iter().zip(&b).map(|(a, b)| a + w * (b - a)).collect();
    HandParams::try_from_slice(&c).unwrap_or(*s)
}

/// L_smooth(φ₀, φ₁) and (∂L/∂φ₀, ∂L/∂φ₁).
pub fn smooth_with_gradient(p0: &HandParams, p1: &HandParams, form: SmoothForm, scale: &GroupScale) -> Term {
    let (a, b) = (p0.to_vec(), p1.to_vec());
    let d: Vec<f64> = b.iter().zip(&a).map(|(x, y)| x - y).collect();
    // z = Σ_i w_i d_i² − margin, with per-component weights w_i.
    let w = weights(form, scale);
    if form == SmoothForm::Quadratic {
        let v: f64 = w.iter().zip(&d).map(|(wi, di)| wi * di * di).sum();
        let g1: [f64; NUM_PARAMS] = std::array::from_fn(|i| 2.0 * w[i] * d[i]);
        return Term { loss: v, d_phi0: g1.map(|x| -x), d_phi1: g1 };
    }
    let margin = MARGIN;
    let z: f64 = w.iter().zip(&d).map(|(wi, di)| wi * di * di).sum::<f64>() - margin;
    let (mut g0, mut g1) = ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
    if z <= 0.0 {
        return Term { loss: 0.5, d_phi0: g0, d_phi1: g1 };
    }
    let s = sigmoid(z);
    let ds = s * (1.0 - s);
    for i in 0..NUM_PARAMS {
        g1[i] = ds * 2.0 * w[i] * d[i];
        g0[i] = -g1[i];
    }
    Term { loss: s, d_phi0: g0, d_phi1: g1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hand_model::testing::central;
    use hand_model::testing::XorShift;

    #[test]
    fn gradients_match_central_differences_above_the_margin_and_vanish_below() {
        let mut g = XorShift::new(12);
        for form in [SmoothForm::Paper, SmoothForm::ReferenceCode, SmoothForm::Quadratic] {
            for scale in [0.02, 0.5] {
                let p0 = HandParams::try_from_slice(&(0..NUM_PARAMS).map(|_| g.symmetric()).collect::<Vec<_>>()).unwrap();
                let p1 = HandParams::try_from_slice(&p0.to_vec().iter().map(|x| x + scale * g.symmetric()).collect::<Vec<_>>()).unwrap();
                // Unit group multipliers, and uneven ones.
                let gs: GroupScale = if scale < 0.1 { [1.0; 4] } else { [0.05, 2.0, 0.5, 3.0] };
                let Term { loss: v, d_phi0: g0, d_phi1: g1 } = smooth_with_gradient(&p0, &p1, form, &gs);
                if scale < 0.1 && form == SmoothForm::Paper {
                    assert_eq!(v, 0.5);
                    assert!(g1.iter().all(|&x| x == 0.0));
                }
                const H: f64 = 1e-6;
                for end in 0..2 {
                    for i in 0..NUM_PARAMS {
                        let at = |s: f64| {
                            let (mut a, mut b) = (p0.to_vec(), p1.to_vec());
                            if end == 0 {
                                a[i] += s
                            } else {
                                b[i] += s
                            }
                            smooth_with_gradient(
                                &HandParams::try_from_slice(&a).unwrap(),
                                &HandParams::try_from_slice(&b).unwrap(),
                                form,
                                &gs,
                            )
                            .loss
                        };
                        let fd = central(at, H);
                        let an = if end == 0 { g0[i] } else { g1[i] };
                        assert!((fd - an).abs() < 1e-7, "{form:?} scale {scale} end {end} component {i}: {an} vs {fd}");
                    }
                }
            }
        }
    }

    /// A group multiplier scales that group's part of the quadratic prior only.
    #[test]
    fn group_multipliers_scale_their_group() {
        let p0 = HandParams::zeros();
        let mut p1 = HandParams::zeros();
        p1.trans[0] = 0.01;
        p1.pose[4] = 0.2;
        let at = |gs: GroupScale| smooth_with_gradient(&p0, &p1, SmoothForm::Quadratic, &gs).loss;
        let (t, a) = (at([1.0, 0.0, 0.0, 0.0]), at([0.0, 0.0, 1.0, 0.0]));
        assert!((t - 1000.0 / 3.0 * 1e-4).abs() < 1e-12 && (a - 0.04 / 45.0).abs() < 1e-12);
        assert!((at([0.1, 1.0, 1.0, 1.0]) - (0.1 * t + a)).abs() < 1e-12);
    }

    /// The residual form reproduces the value and the gradient: L = σ(max(0, ‖r‖² − b)),
    /// ∂L/∂φ₁ = 2σ′·diag(J)·r.
    #[test]
    fn residual_form_reproduces_the_value_and_gradient() {
        let mut g = XorShift::new(13);
        for form in [SmoothForm::Paper, SmoothForm::ReferenceCode, SmoothForm::Quadratic] {
            let p0 = HandParams::try_from_slice(&(0..NUM_PARAMS).map(|_| g.symmetric()).collect::<Vec<_>>()).unwrap();
            let p1 = HandParams::try_from_slice(&p0.to_vec().iter().map(|x| x + 0.5 * g.symmetric()).collect::<Vec<_>>()).unwrap();
            let gs: GroupScale = [0.1, 1.0, 2.0, 1.0];
            let Term { loss: v, d_phi1: g1, .. } = smooth_with_gradient(&p0, &p1, form, &gs);
            let (r, jd, outer) = smooth_residuals(&p0, &p1, form, &gs);
            let z = r.iter().map(|x| x * x).sum::<f64>() - 0.5;
            let value = if form == SmoothForm::Quadratic { z + 0.5 } else { sigmoid(z) };
            assert!(z > 0.0 && (value - v).abs() < 1e-12);
            assert!((0..NUM_PARAMS).all(|i| (2.0 * outer * jd[i] * r[i] - g1[i]).abs() < 1e-12));
        }
    }

    /// The blended centre is the weighted pair of quadratic priors up to a constant, in value
    /// and in ∂/∂φ₁, and its ends are φ₀ and the prediction.
    #[test]
    fn the_blended_centre_is_the_weighted_pair_of_priors() {
        let mut g = XorShift::new(14);
        let mut random =
            |scale: f64| HandParams::try_from_slice(&(0..NUM_PARAMS).map(|_| scale * g.symmetric()).collect::<Vec<_>>()).unwrap();
        let (p0, s, p1) = (random(0.5), random(0.5), random(0.5));
        let gs: GroupScale = [0.1, 1.0, 2.0, 1.0];
        let q = |a: &HandParams, b: &HandParams| smooth_with_gradient(a, b, SmoothForm::Quadratic, &gs);
        assert_eq!(blended_centre(&p0, &s, 0.0), p0);
        assert_eq!(blended_centre(&p0, &s, 1.0), s);
        for w in [0.25, 0.5, 0.8] {
            let c = blended_centre(&p0, &s, w);
            let (a, b, centred) = (q(&p0, &p1), q(&s, &p1), q(&c, &p1));
            let pair = (1.0 - w) * a.loss + w * b.loss;
            assert!((pair - (centred.loss + w * (1.0 - w) * q(&p0, &s).loss)).abs() < 1e-12 * pair.max(1.0), "w {w}");
            let gc = centred.d_phi1;
            assert!((0..NUM_PARAMS).all(|i| ((1.0 - w) * a.d_phi1[i] + w * b.d_phi1[i] - gc[i]).abs() < 1e-12 * (1.0 + gc[i].abs())));
        }
    }
}
