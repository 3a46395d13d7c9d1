//! The vote and the variance adjoint of an event whose four pixels lie inside the image, on
//! 4-wide registers (detected at run time): the four pixels (k, k + 1, k + W, k + W + 1) are
//! one register, with the same operations in the same order as the scalar code, so the
//! results are the same bit for bit. Every other event takes the scalar code.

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
pub(super) fn variance_adjoint_at_slots(
    img: &SparseIwe,
    tt: &[f64],
    t_ref: f64,
    g: VarianceGradient,
    event_slot: &[u32],
    covered: &[bool],
    slot_grad: &mut [[f64; 2]],
) {
    let VarianceGradient { mu, scale } = g;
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
