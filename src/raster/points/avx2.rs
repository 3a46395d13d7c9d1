//! [`scan_rows`] with AVX2 (detected at run time): a group of [`LANES`] pixels is one 4-wide
//! register, and its cells are blended and stored whole (the compiler would store them with
//! masked stores, slow on AMD cores). The same operations in the same order as
//! [`Setup::cover_lanes`], without FMA: the raster is the baseline build's bit for bit.

use super::*;
use std::arch::x86_64::*;

const _: () = assert!(LANES == 4);

/// Stores the lanes of `new` where `m` is set and those of `old` elsewhere, as one full
/// store. (The empty `asm!` hides the blend from the optimiser, which would otherwise turn
/// it into a masked store.)
///
/// # Safety
/// `p` must be valid for an unaligned 32-byte write.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn blend_store(p: *mut f64, old: __m256d, new: __m256d, m: __m256d) {
    let mut v = _mm256_blendv_pd(old, new, m);
    // SAFETY: an empty instruction sequence that leaves the register as it is.
    unsafe { std::arch::asm!("/* {0} */", inout(ymm_reg) v, options(pure, nomem, nostack, preserves_flags)) };
    // SAFETY: the caller's guarantee.
    unsafe { _mm256_storeu_pd(p, v) }
}

/// [`scan_at`] with [`rows`], the triangle loop compiled with AVX2 as a whole.
pub(super) fn scan(faces: &[[u32; 3]], sides: Sides, set: &PixelSet, out: &mut PointRaster) {
    #[target_feature(enable = "avx2")]
    fn run(faces: &[[u32; 3]], sides: Sides, set: &PixelSet, out: &mut PointRaster) {
        scan_at(faces, sides, set, out, |t, set, c| rows(t, set, c));
    }
    assert!(hand_model::cpu::has_avx2());
    // SAFETY: the CPU has AVX2 (the assert above).
    unsafe { run(faces, sides, set, out) }
}

/// [`scan_rows`] on 4-wide registers.
#[target_feature(enable = "avx2")]
#[inline]
fn rows(tri: &Setup, set: &PixelSet, c: &mut Groups<'_>) {
    let n = c.s.len();
    assert!(c.la.len() == n && c.lb.len() == n && c.tri.len() == n && set.columns.len() == n);
    let (ka0, kb0) = (_mm256_set1_pd(tri.ka[0]), _mm256_set1_pd(tri.kb[0]));
    let iz = tri.iz.map(|v| _mm256_set1_pd(v));
    let (one, zero) = (_mm256_set1_pd(1.0), _mm256_setzero_pd());
    let lane = _mm256_set_pd(3.0, 2.0, 1.0, 0.0);
    let t = _mm256_castsi256_pd(_mm256_set1_epi64x(tri.t as i64));
    for py in tri.y[0] as usize..tri.y[1] as usize + 1 {
        let (mut j, end) = set.span(py, tri.x);
        let (ra, rb) = tri.row(py as isize as f64);
        let (ra, rb) = (_mm256_set1_pd(ra), _mm256_set1_pd(rb));
        while j < end {
            // j < end ≤ n − LANES: the group's LANES entries lie inside every array.
            assert!(j + LANES <= n);
            // SAFETY: in bounds (the assert above); unaligned loads and stores.
            unsafe {
                let x = _mm256_loadu_pd(set.columns.as_ptr().add(j));
                let a = _mm256_add_pd(_mm256_mul_pd(ka0, x), ra);
                let b = _mm256_add_pd(_mm256_mul_pd(kb0, x), rb);
                let cc = _mm256_sub_pd(_mm256_sub_pd(one, a), b);
                let z = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(a, iz[0]), _mm256_mul_pd(b, iz[1])), _mm256_mul_pd(cc, iz[2]));
                let sp = c.s.as_mut_ptr().add(j);
                let s_old = _mm256_loadu_pd(sp);
                let valid = _mm256_cmp_pd::<_CMP_LT_OQ>(lane, _mm256_set1_pd((end - j) as isize as f64));
                let inside = _mm256_and_pd(
                    _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(a, zero), _mm256_cmp_pd::<_CMP_GE_OQ>(b, zero)),
                    _mm256_cmp_pd::<_CMP_GE_OQ>(cc, zero),
                );
                let m = _mm256_and_pd(_mm256_and_pd(valid, inside), _mm256_cmp_pd::<_CMP_GT_OQ>(z, s_old));
                blend_store(sp, s_old, z, m);
                let lap = c.la.as_mut_ptr().add(j);
                blend_store(lap, _mm256_loadu_pd(lap), a, m);
                let lbp = c.lb.as_mut_ptr().add(j);
                blend_store(lbp, _mm256_loadu_pd(lbp), b, m);
                let tp = c.tri.as_mut_ptr().add(j) as *mut f64;
                blend_store(tp, _mm256_loadu_pd(tp), t, m);
            }
            j += LANES;
        }
    }
}
