//! Tests of the IWEs: the sparse vote against the dense one, the AVX2 kernels against the
//! scalar code, the adjoints against central differences.

use super::*;
use crate::events::EventStream;
use crate::iwe::*;
use hand_model::testing::central;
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
    sp.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, 1.0, (32, 24), None);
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
        SparseIwe::vote_pair(&mut pair, &Warp { events: w, tt: &tt, flow: &flow, offset: None }, (32, 24), given, 1);
        for (k, (img, t_ref)) in pair.iter().zip([1.0, 0.0]).enumerate() {
            let mut single = SparseIwe::default();
            single.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, t_ref, (32, 24), given.map(|c| c[k]));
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
            img.variance_adjoint_at_slots(&tt, t_ref, VarianceGradient { mu, scale: 0.37 }, &slots, &covered, &mut got);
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
            fresh.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, t_ref, (32, 24), None);
            sp.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, t_ref, (32, 24), None);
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
    let d: Vec<[f64; 2]> = (0..20_000).map(|i| dither(1_000 + 37 * i as i64, (i % 346) as u16, (i % 260) as u16, i % 3 == 0, 5)).collect();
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
    iwe.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, 1.0, (32, 24), None);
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
            sp.vote(&Warp { events: w, tt: &tt, flow: &flow, offset: None }, t_ref, (32, 24), None);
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
                    let fd = central(f, H);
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
