//! Helpers shared by the tests and benchmarks of the workspace: a seeded generator for
//! reproducible inputs (same seed, same sequence, on every machine). Not for the maths.

use crate::model::{HandModel, NUM_JOINTS};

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
