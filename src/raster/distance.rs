//! The exact Euclidean distance transform of a pixel set (Felzenszwalb & Huttenlocher, "Distance
//! Transforms of Sampled Functions", 2012): D(u) = min_{e ∈ E} ‖u − e‖ over pixel centres, by the
//! lower envelope of parabolas f(q) + (p − q)² along the columns and then the rows, O(W·H).
//! Written here (≈ 40 lines) rather than taken from `imageproc`, whose transform is the same
//! algorithm but brings the `image` crate and its codecs into the build.

/// Distances to the nearest pixel of a set, with bilinear lookups.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DistanceMap {
    /// Image width (px).
    pub width: usize,
    /// Image height (px).
    pub height: usize,
    /// D at each pixel centre, row-major (px), at most `cap`.
    pub d: Vec<f32>,
}

/// Stands for "no pixel of the set in this line yet" in the squared transform.
const FAR: f64 = 1e20;

/// The 1-D squared transform d(p) = min_q f(q) + (p − q)² of `f` into `out` (`v`, `z`: the
/// envelope's parabolas and their boundaries, len ≥ n and n + 1).
fn squared_1d(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let qf = q as f64;
        let meet = |r: usize| ((f[q] + qf * qf) - (f[r] + (r * r) as f64)) / (2.0 * (qf - r as f64));
        let mut s = meet(v[k]);
        // z[0] = −∞ ends the loop at k = 0.
        while s <= z[k] {
            k -= 1;
            s = meet(v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (p, o) in out.iter_mut().enumerate() {
        while z[k + 1] < p as f64 {
            k += 1;
        }
        let d = p as f64 - v[k] as f64;
        *o = d * d + f[v[k]];
    }
}

impl DistanceMap {
    /// The transform of the set `pixels` (y·W + x) on a W × H grid, capped at `cap` px (the
    /// distance of every pixel when the set is empty).
    pub fn of_pixels(width: usize, height: usize, pixels: impl IntoIterator<Item = u32>, cap: f64) -> Self {
        let n = width * height;
        let mut g = vec![FAR; n];
        for p in pixels {
            if (p as usize) < n {
                g[p as usize] = 0.0;
            }
        }
        let m = width.max(height);
        let (mut f, mut out, mut v, mut z) = (vec![0.0; m], vec![0.0; m], vec![0usize; m], vec![0.0; m + 1]);
        for x in 0..width {
            for y in 0..height {
                f[y] = g[y * width + x];
            }
            squared_1d(&f[..height], &mut out[..height], &mut v, &mut z);
            for y in 0..height {
                g[y * width + x] = out[y];
            }
        }
        for y in 0..height {
            let row = &mut g[y * width..(y + 1) * width];
            f[..width].copy_from_slice(row);
            squared_1d(&f[..width], &mut out[..width], &mut v, &mut z);
            row.copy_from_slice(&out[..width]);
        }
        let d = g.iter().map(|&s| s.sqrt().min(cap) as f32).collect();
        Self { width, height, d }
    }

    /// D at (x, y) by bilinear interpolation between pixel centres, and its gradient (∂D/∂x,
    /// ∂D/∂y); positions outside the image read its border (zero gradient across it).
    pub fn sample(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        if self.width == 0 || self.height == 0 {
            return (0.0, [0.0; 2]);
        }
        let (wm, hm) = ((self.width - 1) as f64, (self.height - 1) as f64);
        let (cx, cy) = (x.clamp(0.0, wm), y.clamp(0.0, hm));
        let (x0, y0) = ((cx.floor() as usize).min(self.width.saturating_sub(2)), (cy.floor() as usize).min(self.height.saturating_sub(2)));
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (cx - x0 as f64, cy - y0 as f64);
        let at = |x: usize, y: usize| self.d[y * self.width + x] as f64;
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        let value = a * (1.0 - fx) * (1.0 - fy) + b * fx * (1.0 - fy) + c * (1.0 - fx) * fy + d * fx * fy;
        let inside = |v: f64, hi: f64| (0.0..=hi).contains(&v);
        let gx = if inside(x, wm) && x1 > x0 { (b - a) * (1.0 - fy) + (d - c) * fy } else { 0.0 };
        let gy = if inside(y, hm) && y1 > y0 { (c - a) * (1.0 - fx) + (d - b) * fx } else { 0.0 };
        (value, [gx, gy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The transform equals the brute-force minimum over the set, for random sets (dense,
    /// sparse, a single pixel) on a non-square grid.
    #[test]
    fn the_transform_is_the_nearest_pixels_distance() {
        let (w, h) = (37, 23);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        for density in [0.3, 0.02, 0.0] {
            let mut set: Vec<u32> = (0..(w * h) as u32).filter(|_| rng.random::<f64>() < density).collect();
            if set.is_empty() {
                set.push((11 * w + 30) as u32);
            }
            let map = DistanceMap::of_pixels(w, h, set.iter().copied(), 1e9);
            for y in 0..h {
                for x in 0..w {
                    let brute = set
                        .iter()
                        .map(|&p| (((p as usize % w) as f64 - x as f64).powi(2) + ((p as usize / w) as f64 - y as f64).powi(2)).sqrt())
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        (map.d[y * w + x] as f64 - brute).abs() < 1e-4,
                        "({x}, {y}) density {density}: {} vs {brute}",
                        map.d[y * w + x]
                    );
                }
            }
        }
        // Empty: everything at the cap.
        assert!(DistanceMap::of_pixels(w, h, [], 25.0).d.iter().all(|&d| d == 25.0));
    }

    /// The bilinear lookup's gradient is the derivative of its value (central differences,
    /// inside cells), and pixel centres read the map itself.
    #[test]
    fn lookups_interpolate_and_differentiate() {
        let map = DistanceMap::of_pixels(20, 15, [7 * 20 + 5, 3 * 20 + 14], 1e9);
        assert_eq!(map.sample(5.0, 7.0).0, 0.0);
        assert!((map.sample(14.0, 7.0).0 - 4.0).abs() < 1e-6);
        for (x, y) in [(3.3, 2.7), (10.6, 9.2), (16.1, 4.45)] {
            let (_, g) = map.sample(x, y);
            let e = 1e-6;
            let dx = (map.sample(x + e, y).0 - map.sample(x - e, y).0) / (2.0 * e);
            let dy = (map.sample(x, y + e).0 - map.sample(x, y - e).0) / (2.0 * e);
            assert!((g[0] - dx).abs() < 1e-6 && (g[1] - dy).abs() < 1e-6, "({x}, {y}): {g:?} vs [{dx}, {dy}]");
        }
        // Outside the image: the border's value, no gradient across it.
        assert_eq!(map.sample(-3.0, 7.0).0, map.sample(0.0, 7.0).0);
        assert_eq!(map.sample(-3.0, 7.0).1[0], 0.0);
    }
}
