//! Helpers shared by the tests and benchmarks of the workspace: a seeded generator for
//! reproducible inputs (same seed, same sequence, on every machine) and the central
//! differences every derivative test checks its analytic derivative against. Not for the maths.

use std::ops::{Div, Sub};

use crate::model::{HandModel, NUM_JOINTS};

/// The derivative along a direction by central differences, (f(h) − f(−h)) / 2h, where f(s) is
/// the function at the point moved by s along the direction (error O(h²)): for anything with −
/// and ÷ f64 (a number, an nalgebra vector, matrix or quaternion).
pub fn central<T: Sub<Output = T> + Div<f64, Output = T>>(mut f: impl FnMut(f64) -> T, h: f64) -> T {
    let plus = f(h);
    let minus = f(-h);
    (plus - minus) / (2.0 * h)
}

/// [`central`] of a function with several outputs, output by output.
pub fn central_each(mut f: impl FnMut(f64) -> Vec<f64>, h: f64) -> Vec<f64> {
    let (plus, minus) = (f(h), f(-h));
    assert_eq!(plus.len(), minus.len(), "the outputs at ±h differ in length");
    plus.iter().zip(&minus).map(|(a, b)| (a - b) / (2.0 * h)).collect()
}

/// x + s·d.
pub fn moved(x: &[f64], d: &[f64], s: f64) -> Vec<f64> {
    x.iter().zip(d).map(|(a, b)| a + s * b).collect()
}

/// f(x) and ∇f(x) of a scalar function under test.
pub type ValueAndGradient<'a> = dyn Fn(&[f64]) -> (f64, Vec<f64>) + 'a;

/// The largest |∂f/∂d by [`central`] differences (h = 1e-6) − ∇f·d| / (|∇f|·|d|) over 8
/// pseudo-random directions d at x (components in [−1, 1], the same directions on every run),
/// f and ∇f as `eval` gives them: the check of a total gradient.
pub fn worst_relative_error(x: &[f64], eval: &ValueAndGradient<'_>) -> f64 {
    const H: f64 = 1e-6;
    let (_, g) = eval(x);
    let gn = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(gn > 0.0, "the gradient under test is zero");
    let mut rng = XorShift::new(12345);
    (0..8)
        .map(|_| {
            let d: Vec<f64> = (0..x.len()).map(|_| rng.symmetric()).collect();
            let dn = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            let fd = central(|s| eval(&moved(x, &d, s)).0, H);
            let an: f64 = g.iter().zip(&d).map(|(a, b)| a * b).sum();
            (fd - an).abs() / (gn * dn)
        })
        .fold(0.0, f64::max)
}

/// The cost profile of the real MANO file on any model: every LBS weight and every posedirs
/// entry made non-zero (weights + 1e-3·U(0,1) + 1e-6, renormalised; posedirs + 1e-4·U(−½,½)),
/// seeded. For benchmarks and profiles, not for fitting.
pub fn densified(mut m: HandModel, seed: u64) -> HandModel {
    let mut g = XorShift::new(seed);
    m.posedirs.iter_mut().for_each(|x| *x += 1e-4 * (g.uniform() - 0.5));
    for row in m.weights.chunks_exact_mut(NUM_JOINTS) {
        row.iter_mut().for_each(|w| *w += 1e-3 * g.uniform() + 1e-6);
        let t: f64 = row.iter().sum();
        row.iter_mut().for_each(|w| *w /= t);
    }
    m.derive();
    m
}

/// xorshift64 (Marsaglia 2003): fast, deterministic, good enough for test inputs.
#[derive(Debug, Clone)]
pub struct XorShift(u64);

impl XorShift {
    /// A generator from a seed (0 is replaced, xorshift has no zero state).
    pub fn new(seed: u64) -> Self {
        Self(if seed == 0 { 0x9e37_79b9_7f4a_7c15 } else { seed })
    }

    /// Next raw value.
    pub fn next_u64(&mut self) -> u64 {
        let mut s = self.0;
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        self.0 = s;
        s
    }

    /// Uniform in [0, 1) (53 random bits).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [−1, 1).
    pub fn symmetric(&mut self) -> f64 {
        self.uniform() * 2.0 - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences are exact for quadratics (up to rounding) and the relative-error check
    /// tells a right gradient from a wrong one.
    #[test]
    fn central_differences_recover_known_derivatives() {
        let d = central(|s| (1.5 + s) * (1.5 + s), 1e-3);
        assert!((d - 3.0).abs() < 1e-9, "{d}");
        let each = central_each(|s| vec![s.sin(), 2.0 * s], 1e-6);
        assert!((each[0] - 1.0).abs() < 1e-9 && (each[1] - 2.0).abs() < 1e-9, "{each:?}");
        let f = |x: &[f64]| x.iter().map(|v| v * v * v).sum::<f64>();
        let x = [0.3, -0.7, 1.1];
        let right = worst_relative_error(&x, &|y| (f(y), y.iter().map(|v| 3.0 * v * v).collect()));
        let wrong = worst_relative_error(&x, &|y| (f(y), y.iter().map(|v| 2.0 * v * v).collect()));
        assert!(right < 1e-8 && wrong > 1e-2, "right {right:e}, wrong {wrong:e}");
    }
}
