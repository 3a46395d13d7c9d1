//! Point rasters: the mesh rasterised at a set of pixels only (the events' pixels), each
//! triangle row testing the set's pixels inside its box four at a time; the same raster bit for
//! bit as [`super::rasterize_into`] at those pixels.

use super::*;

/// A set of image pixels (for [`rasterize_at_into`]), sorted by flat index y·W + x, with for
/// every pixel of the set's bounding box the position of the first set pixel at or after it: a
/// triangle row finds its first set pixel in one lookup.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PixelSet {
    /// Image width.
    width: usize,
    /// The bounding box [x0, x0 + bw) × [y0, y0 + bh) of the set (empty set: all 0).
    x0: usize,
    y0: usize,
    bw: usize,
    bh: usize,
    /// Flat indices y·W + x, ascending, each once.
    pixels: Vec<u32>,
    /// Their columns x, as the scan's f64.
    columns: Vec<f64>,
    /// `next[j]`: the number of set pixels before box pixel j = (y − y0)·bw + (x − x0) in the
    /// box's row-major order (bw·bh + 1 entries).
    next: Vec<u32>,
    /// Summed-area table of a sparse set (empty otherwise): `area[r·(bw + 1) + c]`, the number
    /// of set pixels in the box's rows < r and columns < c ((bw + 1)·(bh + 1) entries), for an
    /// O(1) emptiness test of a box.
    area: Vec<u32>,
}

impl PixelSet {
    /// The pixels (flat y·W + x) of a `width`×`height` image among `pixels`, each once; those
    /// outside the image are left out. O(pixels + the set's bounding box): built once per set.
    /// A sparse set (under one pixel in 8 of its box, e.g. the events of a short window) also
    /// gets a summed-area table, so that a triangle without set pixels is recognised in O(1)
    /// instead of by a walk over its box's rows; a dense set's walk stops at its first row.
    pub fn new(width: usize, height: usize, pixels: &[u32]) -> Self {
        let mut set = Self::default();
        set.rebuild_with_table(width, height, pixels);
        set
    }

    /// [`PixelSet::new`] into this set's buffers (a set built once per window, e.g. the events'
    /// pixels, which a solver rebuilds for each window of a sequence).
    pub fn rebuild_with_table(&mut self, width: usize, height: usize, pixels: &[u32]) {
        self.rebuild(width, height, pixels);
        if self.pixels.len() * 8 < self.bw * self.bh {
            // Per cell (r + 1, c + 1) its pixel's membership, then the 2-D prefix sums.
            let (bw, x0, y0) = (self.bw, self.x0, self.y0);
            let area = &mut self.area;
            area.resize((bw + 1) * (self.bh + 1), 0);
            for (x, y) in coords(&self.pixels, width) {
                area[(y - y0 + 1) * (bw + 1) + x - x0 + 1] = 1;
            }
            for r in 1..=self.bh {
                let mut in_row = 0;
                for c in 1..=bw {
                    in_row += area[r * (bw + 1) + c];
                    area[r * (bw + 1) + c] = area[(r - 1) * (bw + 1) + c] + in_row;
                }
            }
        }
    }

    /// [`PixelSet::new`] into this set's buffers, for a set built at every evaluation; without
    /// the summed-area table, whose building would cost more than it saves there. O(pixels +
    /// W·H/64) for the sorted list (a bitset), plus one fill of the box's `next` entries.
    pub fn rebuild(&mut self, width: usize, height: usize, pixels: &[u32]) {
        let n = width * height;
        self.width = width;
        self.pixels.clear();
        let out = &mut self.pixels;
        for_each_ascending_unique(pixels.iter().map(|&k| k as usize).filter(|&k| k < n), n, |k| out.push(k as u32));
        self.columns.clear();
        self.next.clear();
        self.area.clear();
        let (Some(&first), Some(&last)) = (self.pixels.first(), self.pixels.last()) else {
            (self.x0, self.y0, self.bw, self.bh) = (0, 0, 0, 0);
            self.next.push(0);
            return;
        };
        let (y0, y1) = (first as usize / width, last as usize / width);
        let (mut x0, mut x1) = (usize::MAX, 0);
        for (x, _) in coords(&self.pixels, width) {
            (x0, x1) = (x0.min(x), x1.max(x));
            self.columns.push(x as f64);
        }
        let (bw, bh) = (x1 + 1 - x0, y1 + 1 - y0);
        (self.x0, self.y0, self.bw, self.bh) = (x0, y0, bw, bh);
        // next[j] = the number of set pixels before box pixel j: filled run by run between
        // consecutive set pixels (the flat order is the box's row-major order).
        self.next.reserve(bw * bh + 1);
        for (i, (x, y)) in coords(&self.pixels, width).enumerate() {
            self.next.resize((y - y0) * bw + (x - x0) + 1, i as u32);
        }
        self.next.resize(bw * bh + 1, self.pixels.len() as u32);
        // Padding for the scan's last group of set pixels (never covered).
        self.columns.extend([0.0; LANES]);
    }

    /// Whether the box x[0]..=x[1] × y[0]..=y[1] (inside the set's box) holds a set pixel: from
    /// the summed-area table when the set has one, else row by row.
    #[inline(always)]
    fn holds_any(&self, x: [isize; 2], y: [isize; 2]) -> bool {
        if self.area.is_empty() {
            return (y[0] as usize..y[1] as usize + 1).any(|py| {
                let (first, end) = self.span(py, x);
                first < end
            });
        }
        let (c0, c1) = (x[0] as usize - self.x0, x[1] as usize - self.x0 + 1);
        let (r0, r1) = (y[0] as usize - self.y0, y[1] as usize - self.y0 + 1);
        let s = |r: usize, c: usize| self.area[r * (self.bw + 1) + c];
        s(r1, c1) + s(r0, c0) > s(r0, c1) + s(r1, c0)
    }

    /// The pixels, ascending; position i is slot i of a [`PointRaster`].
    pub fn pixels(&self) -> &[u32] {
        &self.pixels
    }

    /// The slot of pixel k (flat y·W + x), if the set holds it, for ascending pixels in turn:
    /// `cursor` (start at 0) walks the set along with them, so that a slot costs no division;
    /// a pixel before the cursor is looked up as by [`PixelSet::slot`].
    #[inline]
    pub fn slot_walking(&self, cursor: &mut usize, k: u32) -> Option<usize> {
        let px = &self.pixels;
        while *cursor < px.len() && px[*cursor] < k {
            *cursor += 1;
        }
        match px.get(*cursor) {
            Some(&q) if q == k => Some(*cursor),
            _ if *cursor > 0 && px[*cursor - 1] >= k => self.slot(k),
            _ => None,
        }
    }

    /// The slot of pixel k (flat y·W + x), if the set holds it.
    #[inline]
    pub fn slot(&self, k: u32) -> Option<usize> {
        let (x, y) = (k as usize % self.width.max(1), k as usize / self.width.max(1));
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.bw || y >= self.y0 + self.bh {
            return None;
        }
        let i = self.next[(y - self.y0) * self.bw + (x - self.x0)] as usize;
        (self.pixels.get(i) == Some(&k)).then_some(i)
    }

    /// The positions of row y's set pixels in the columns x[0]..=x[1] (inside the box).
    #[inline]
    fn span(&self, y: usize, x: [isize; 2]) -> (usize, usize) {
        let r = (y - self.y0) * self.bw;
        (self.next[r + x[0] as usize - self.x0] as usize, self.next[r + x[1] as usize - self.x0 + 1] as usize)
    }
}

/// (x, y) of ascending flat indices y·W + x: one division per row the indices enter, not one
/// per index (a 64-bit division costs ≈ 8 ns here, as much as a raster's pixel test).
fn coords(pixels: &[u32], width: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
    let (mut y, mut row0) = (0, 0);
    pixels.iter().map(move |&k| {
        let k = k as usize;
        if k < row0 || k >= row0 + width {
            y = k / width;
            row0 = y * width;
        }
        (k - row0, y)
    })
}

/// Set pixels one triangle row tests at a time in [`rasterize_at_into`]: fixed-width groups
/// tested without branches, so that a row costs the same work whatever its pixels' outcomes.
const LANES: usize = 4;

/// What the rasteriser saw at the pixels of a [`PixelSet`] (slot i: the set's i-th pixel): the
/// same triangle, barycentrics and depth as a [`Raster`] of the mesh has there, bit for bit,
/// for the cost of testing those pixels only. The cells' fields are kept in separate arrays
/// ([`LANES`] entries longer than the set), which the scan reads and writes a group at a time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointRaster {
    /// Per slot: 1/z of the nearest hit (0: none), its screen weights λ_a, λ_b and triangle
    /// (64 bits wide like the others, so that a group's selects are one kind of lane).
    s: Vec<f64>,
    la: Vec<f64>,
    lb: Vec<f64>,
    tri: Vec<u64>,
    tri_iz: Vec<[f64; 3]>,
    proj: Vec<[f64; 4]>,
    /// The covered slots, ascending (listed after the scan).
    covered: Vec<u32>,
}

impl PointRaster {
    /// Triangle, barycentrics and depth at slot i, if the mesh covers that pixel.
    #[inline]
    pub fn hit(&self, i: usize) -> Option<(u32, [f64; 3], f64)> {
        let tri = *self.tri.get(i)? as u32;
        Cell { s: self.s[i], la: self.la[i], lb: self.lb[i], tri }.resolve(&self.tri_iz)
    }

    /// [`PointRaster::hit`] at a slot of [`PointRaster::covered`]: the same values, without
    /// the test for an empty cell.
    #[inline]
    pub fn covered_hit(&self, i: usize) -> (u32, [f64; 3], f64) {
        Cell { s: self.s[i], la: self.la[i], lb: self.lb[i], tri: self.tri[i] as u32 }.resolve_covered(&self.tri_iz)
    }

    /// The slots the mesh covers, ascending: a reader that visits only those (the splat, the
    /// adjoint) has no test per slot whose outcome follows the hand's outline.
    pub fn covered(&self) -> &[u32] {
        &self.covered
    }

    /// Number of covered pixels of the set.
    pub fn coverage(&self) -> usize {
        self.covered.len()
    }

    /// Lists the covered slots of a set of n pixels, without a branch per slot: every slot is
    /// written at the list's end, which advances past it if the slot is covered.
    fn list_covered(&mut self, n: usize) {
        self.covered.clear();
        self.covered.resize(n + 1, 0);
        let mut m = 0;
        for (i, &t) in self.tri[..n].iter().enumerate() {
            self.covered[m] = i as u32;
            m += (t != NONE as u64) as usize;
        }
        self.covered.truncate(m);
    }

    /// Empties the cells for a set of n pixels (plus the [`LANES`] padding). A scan writes a
    /// hit (1/z > 0, a triangle) only at the slots it then lists as covered, so for a set of
    /// the same size only those are emptied; λ_a, λ_b are read only where a hit wrote them.
    fn reset(&mut self, n: usize) {
        let len = if n == 0 { 0 } else { n + LANES };
        if self.s.len() == len && self.tri.len() == len {
            for &i in &self.covered {
                self.s[i as usize] = 0.0;
                self.tri[i as usize] = NONE as u64;
            }
        } else {
            self.s.clear();
            self.s.resize(len, 0.0);
            self.tri.clear();
            self.tri.resize(len, NONE as u64);
        }
        self.la.resize(len, 0.0);
        self.lb.resize(len, 0.0);
        self.covered.clear();
    }
}

impl Setup {
    /// [`Setup::cover`] for the group of [`LANES`] set pixels at columns `xs` of a row whose
    /// weights at x = 0 are (ra, rb), of which the first `n` are the row's: each lane is covered
    /// if its centre lies inside (edges included) and nearer than its hit, selected without a
    /// branch. The same arithmetic as [`Setup::cover`], so the two agree bit for bit.
    #[inline(always)]
    fn cover_lanes(&self, xs: &[f64; LANES], (ra, rb): (f64, f64), n: usize, cells: Lanes<'_>) {
        let Lanes { s, la, lb, tri } = cells;
        // Lane l is the row's if l < n, tested in f64 like the rest of the mask.
        let n = n as f64;
        for l in 0..LANES {
            let a = self.ka[0] * xs[l] + ra;
            let b = self.kb[0] * xs[l] + rb;
            let c = 1.0 - a - b;
            let z = a * self.iz[0] + b * self.iz[1] + c * self.iz[2];
            let m = ((l as f64) < n) & (a >= 0.0) & (b >= 0.0) & (c >= 0.0) & (z > s[l]);
            s[l] = select_unpredictable(m, z, s[l]);
            la[l] = select_unpredictable(m, a, la[l]);
            lb[l] = select_unpredictable(m, b, lb[l]);
            tri[l] = select_unpredictable(m, self.t as u64, tri[l]);
        }
    }
}

/// Rasterises `vertices` with `faces` (the triangles `sides` draws) at the pixels of `set`
/// only, into `out` (buffers reused): each triangle's rows test the set's pixels inside its
/// box, [`LANES`] at a time, instead of every pixel of it. On x86-64 CPUs with AVX2 (detected
/// at run time) a group is one 4-wide register; the raster is the same bit for bit.
pub fn rasterize_at_into(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]], sides: Sides, set: &PixelSet, out: &mut PointRaster) {
    rasterize_at_with(cam, vertices, faces, sides, set, out, hand_model::cpu::has_avx2());
}

/// [`rasterize_at_into`], with the AVX2 groups if `simd` (which the CPU must have) or the
/// baseline build's.
fn rasterize_at_with(
    cam: &Camera,
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    sides: Sides,
    set: &PixelSet,
    out: &mut PointRaster,
    simd: bool,
) {
    out.proj.clear();
    out.proj.extend(vertices.iter().map(|p| project(cam, p)));
    out.reset(set.pixels.len());
    out.tri_iz.resize(faces.len(), [0.0; 3]);
    if set.pixels.is_empty() {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if simd {
        avx2::scan(faces, sides, set, out);
        out.list_covered(set.pixels.len());
        return;
    }
    let _ = simd;
    scan_at(faces, sides, set, out, scan_rows);
    out.list_covered(set.pixels.len());
}

/// The triangle loop of [`rasterize_at_with`] (vertices projected into `out`, its cells reset),
/// each triangle's rows scanned by `rows`.
#[inline(always)]
fn scan_at(
    faces: &[[u32; 3]],
    sides: Sides,
    set: &PixelSet,
    out: &mut PointRaster,
    mut rows: impl FnMut(&Setup, &PixelSet, &mut Groups<'_>),
) {
    let clip = [set.x0 as isize, (set.x0 + set.bw) as isize - 1, set.y0 as isize, (set.y0 + set.bh) as isize - 1];
    let PointRaster { s, la, lb, tri, tri_iz, proj, .. } = out;
    let mut cells = Groups { s, la, lb, tri };
    // Triangles whose box holds no set pixel are skipped before their edge functions.
    let wants = |x: [isize; 2], y: [isize; 2]| set.holds_any(x, y);
    for_each_triangle(proj, faces, sides, clip, tri_iz, wants, |t| rows(t, set, &mut cells));
}

/// The cell arrays of a [`PointRaster`], for the scan.
struct Groups<'a> {
    s: &'a mut [f64],
    la: &'a mut [f64],
    lb: &'a mut [f64],
    tri: &'a mut [u64],
}

/// One group of [`LANES`] cells of a [`PointRaster`]: 1/z, the two screen weights, the triangle.
struct Lanes<'a> {
    s: &'a mut [f64; LANES],
    la: &'a mut [f64; LANES],
    lb: &'a mut [f64; LANES],
    tri: &'a mut [u64; LANES],
}

/// The rows of triangle `tri` at the pixels of `set`, [`LANES`] set pixels at a time.
#[inline(always)]
fn scan_rows(tri: &Setup, set: &PixelSet, c: &mut Groups<'_>) {
    for py in tri.y[0] as usize..tri.y[1] as usize + 1 {
        let (mut j, end) = set.span(py, tri.x);
        let (ra, rb) = tri.row(py as isize as f64);
        while j < end {
            // (The arrays hold LANES entries of padding after the set's pixels.)
            let (Some(xs), Some(s), Some(la), Some(lb), Some(t)) = (
                set.columns[j..].first_chunk::<LANES>(),
                c.s[j..].first_chunk_mut::<LANES>(),
                c.la[j..].first_chunk_mut::<LANES>(),
                c.lb[j..].first_chunk_mut::<LANES>(),
                c.tri[j..].first_chunk_mut::<LANES>(),
            ) else {
                break;
            };
            tri.cover_lanes(xs, (ra, rb), end - j, Lanes { s, la, lb, tri: t });
            j += LANES;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2;

#[cfg(test)]
mod tests;
