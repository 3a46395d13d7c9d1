//! Focus measures of a two-channel IWE and their gradients ∂f/∂I (the module doc of
//! [`super`] gives the formulas).

use super::Iwe;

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
