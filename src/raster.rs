//! Z-buffer rasteriser of the hand mesh in the (undistorted) pinhole image.
//!
//! Per pixel centre (integer coordinates, DESIGN.md) inside the projected mesh's bounding box:
//! the front-most triangle, its perspective-correct barycentrics b (Σ b = 1; the 3-D point is
//! Σ b_j X_j) and the depth z. For a triangle with projected vertices p_j and depths z_j, the
//! screen-space edge-function weights λ_j at a pixel give b_j = (λ_j / z_j) / Σ_k (λ_k / z_k) and
//! 1/z = Σ_k λ_k / z_k. Triangles with a vertex at z ≤ [`NEAR_M`] are skipped.
//!
//! [`Sides`] chooses what the raster sees. [`Sides::Both`]: like a camera ray, whichever side
//! of the surface comes first — through the open wrist of the MANO mesh, the inside of the
//! far wall. [`Sides::Front`]: only the triangles that face the camera, n·X < 0 for the
//! outward normal n = (b − a) × (c − a) (the same test as the edge term's vertices); the rest
//! are dropped before their setup. On a closed surface the first hit of a ray is always a
//! front face, so the two agree bit for bit at every pixel whose [`Sides::Both`] hit faces
//! the camera; they differ only where the wrist opening (or an interpenetration) shows a
//! back face, which `Front` leaves uncovered. The objectives rasterise front faces (half the
//! triangles); the simulator renders both sides, as it always has, so its events are
//! unchanged.
//!
//! [`reference()`] computes the same quantities by casting the ray through each pixel centre with
//! parry3d (f64), the exact but slow path the rasteriser is tested against.

use std::hint::select_unpredictable;

use parry3d_f64::math::Vector as PVec;
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh;

use crate::ascending::for_each_ascending_unique;
use crate::camera::Camera;

/// Nearest depth rasterised (m).
pub const NEAR_M: f64 = 1e-3;
/// "No triangle" in [`Raster::triangle`].
pub const NONE: u32 = u32::MAX;

/// Which triangles a raster sees (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sides {
    /// Every triangle: the first surface along the ray, whichever way it faces.
    Both,
    /// Only the triangles facing the camera (n·X < 0).
    Front,
}

impl Sides {
    /// Whether a triangle of twice-signed screen area `area` (see [`for_each_triangle`]) is
    /// drawn. The screen area is fx·fy·(a·n)/(z_a z_b z_c), so facing the camera ⇔ area < 0.
    #[inline(always)]
    fn draws(self, area: f64) -> bool {
        // −|area| or area, chosen without a branch.
        let signed = if self == Sides::Front { area } else { -area.abs() };
        signed <= -1e-12
    }
}

/// What the rasteriser saw, over the box `[x0, x0 + width) × [y0, y0 + height)` of the image.
/// Per pixel it keeps the scan's result (the winner's 1/z and screen weights); the
/// barycentrics and depth are computed when a pixel is read ([`Raster::at`],
/// [`Raster::covered`]), so a caller that reads a few pixels pays only for those.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Raster {
    /// Left column of the box.
    pub x0: usize,
    /// Top row of the box.
    pub y0: usize,
    /// Box width (px).
    pub width: usize,
    /// Box height (px).
    pub height: usize,
    /// Image width and height (px).
    pub image: (usize, usize),
    /// One cell per box pixel (row-major).
    cells: Vec<Cell>,
    /// Per face, the 1/z of its three vertices (valid for the faces that won a pixel).
    tri_iz: Vec<[f64; 3]>,
    /// Projected vertices, kept for reuse.
    proj: Vec<[f64; 4]>,
}

/// One pixel of the scan.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Cell {
    /// 1/z of the nearest hit so far (0: none).
    s: f64,
    /// Screen-space weight of vertex a.
    la: f64,
    /// … of vertex b.
    lb: f64,
    /// Its triangle ([`NONE`]: none).
    tri: u32,
}

impl Cell {
    /// The hit's triangle, perspective-correct barycentrics b_j = λ_j (1/z_j) z and depth
    /// z = 1/Σ λ_k/z_k, given each triangle's vertex 1/z; None for an empty cell.
    #[inline]
    fn resolve(&self, tri_iz: &[[f64; 3]]) -> Option<(u32, [f64; 3], f64)> {
        if self.tri == NONE {
            return None;
        }
        Some(self.resolve_covered(tri_iz))
    }

    /// [`Cell::resolve`] of a cell known to hold a hit.
    #[inline]
    fn resolve_covered(&self, tri_iz: &[[f64; 3]]) -> (u32, [f64; 3], f64) {
        let [ia, ib, ic] = tri_iz[self.tri as usize];
        let z = 1.0 / self.s;
        (self.tri, [self.la * ia * z, self.lb * ib * z, (1.0 - self.la - self.lb) * ic * z], z)
    }
}

impl Raster {
    /// Triangle, barycentrics and depth at image pixel (x, y), if the mesh covers it.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> Option<(u32, [f64; 3], f64)> {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return None;
        }
        self.hit((y - self.y0) * self.width + (x - self.x0))
    }

    /// Triangle, barycentrics and depth of box pixel k.
    #[inline]
    fn hit(&self, k: usize) -> Option<(u32, [f64; 3], f64)> {
        self.cells[k].resolve(&self.tri_iz)
    }

    /// Number of covered pixels.
    pub fn coverage(&self) -> usize {
        self.cells.iter().filter(|c| c.tri != NONE).count()
    }

    /// Covered pixels as (x, y, triangle, barycentrics), row by row.
    pub fn covered(&self) -> impl Iterator<Item = (usize, usize, u32, [f64; 3])> + '_ {
        let w = self.width.max(1);
        (0..self.cells.len()).filter_map(move |k| self.hit(k).map(|(t, b, _)| (self.x0 + k % w, self.y0 + k / w, t, b)))
    }
}

/// ⌈x⌉ as an integer without the library call that `f64::ceil` is on baseline x86-64 (no
/// SSE4.1 `roundsd`). Exact for |x| < 2⁵².
#[inline(always)]
fn ceil_i(x: f64) -> isize {
    let i = x as isize;
    if (i as f64) < x {
        i + 1
    } else {
        i
    }
}

/// ⌊x⌋ as an integer (see [`ceil_i`]); saturates for |x| beyond isize, which lands outside any
/// image.
#[inline(always)]
pub(crate) fn floor_i(x: f64) -> isize {
    let i = x as isize;
    if (i as f64) > x {
        i - 1
    } else {
        i
    }
}

/// Projected vertex: pixel (u, v), depth z and 1/z (z ≤ NEAR_M marks it unusable).
#[inline]
fn project(cam: &Camera, p: &[f64; 3]) -> [f64; 4] {
    let z = p[2];
    if z <= NEAR_M {
        return [f64::NAN, f64::NAN, z, 0.0];
    }
    let iz = 1.0 / z;
    [cam.fx * p[0] * iz + cam.cx, cam.fy * p[1] * iz + cam.cy, z, iz]
}

/// One triangle set up for the scan: its pixel box (inclusive, clipped) and the affine screen
/// weights λ_a = ka·(x, y, 1), λ_b = kb·(x, y, 1) (λ_c = 1 − λ_a − λ_b).
#[derive(Clone, Copy)]
struct Setup {
    t: u32,
    x: [isize; 2],
    y: [isize; 2],
    ka: [f64; 3],
    kb: [f64; 3],
    iz: [f64; 3],
}

/// Calls `scan` for every usable triangle (all vertices beyond [`NEAR_M`], not degenerate,
/// drawn by `sides`) whose pixel box meets `clip` = [x0, x1, y0, y1] (inclusive) and for which
/// `wants(x, y)` holds for its clipped box; records each such triangle's vertex 1/z in `tri_iz`.
#[inline(always)]
fn for_each_triangle(
    proj: &[[f64; 4]],
    faces: &[[u32; 3]],
    sides: Sides,
    clip: [isize; 4],
    tri_iz: &mut [[f64; 3]],
    wants: impl Fn([isize; 2], [isize; 2]) -> bool,
    mut scan: impl FnMut(&Setup),
) {
    for (t, f) in faces.iter().enumerate() {
        let [a, b, c] = f.map(|i| proj[i as usize]);
        if a[2] <= NEAR_M || b[2] <= NEAR_M || c[2] <= NEAR_M {
            continue;
        }
        // Twice the signed area; degenerate triangles cover nothing.
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if !sides.draws(area) {
            continue;
        }
        let inv_area = 1.0 / area;
        let x = [ceil_i(a[0].min(b[0]).min(c[0])).max(clip[0]), floor_i(a[0].max(b[0]).max(c[0])).min(clip[1])];
        let y = [ceil_i(a[1].min(b[1]).min(c[1])).max(clip[2]), floor_i(a[1].max(b[1]).max(c[1])).min(clip[3])];
        if x[0] > x[1] || y[0] > y[1] || !wants(x, y) {
            continue;
        }
        tri_iz[t] = [a[3], b[3], c[3]];
        // λ_a(x, y) = ((b − p) × (c − p)) / area is affine in (x, y).
        let edge = |p: [f64; 4], q: [f64; 4]| [(p[1] - q[1]) * inv_area, (q[0] - p[0]) * inv_area, (p[0] * q[1] - p[1] * q[0]) * inv_area];
        scan(&Setup { t: t as u32, x, y, ka: edge(b, c), kb: edge(c, a), iz: tri_iz[t] });
    }
}

impl Setup {
    /// Covers `cell` at the pixel column `x` of a row whose weights at x = 0 are (ra, rb), if
    /// the pixel centre lies inside (edges included) and nearer than the cell's hit; returns
    /// whether it lies inside. The dense and the point rasteriser share it, so they agree bit
    /// for bit.
    #[inline(always)]
    fn cover(&self, cell: &mut Cell, x: f64, ra: f64, rb: f64) -> bool {
        let la = self.ka[0] * x + ra;
        let lb = self.kb[0] * x + rb;
        let lc = 1.0 - la - lb;
        if la >= 0.0 && lb >= 0.0 && lc >= 0.0 {
            let s = la * self.iz[0] + lb * self.iz[1] + lc * self.iz[2];
            if s > cell.s {
                *cell = Cell { s, la, lb, tri: self.t };
            }
            true
        } else {
            false
        }
    }

    /// The row weights at x = 0: (ka_y y + ka_0, kb_y y + kb_0). (Callers convert the row
    /// index through `isize`: a signed conversion is one instruction, an unsigned one on
    /// baseline x86-64 a sequence of them.)
    #[inline(always)]
    fn row(&self, y: f64) -> (f64, f64) {
        (self.ka[1] * y + self.ka[2], self.kb[1] * y + self.kb[2])
    }
}

/// Rasterises `vertices` (camera frame, m) with `faces`, the triangles `sides` draws, into
/// `out` (its buffers are reused).
pub fn rasterize_into(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]], sides: Sides, out: &mut Raster) {
    let mut proj = std::mem::take(&mut out.proj);
    proj.clear();
    proj.extend(vertices.iter().map(|p| project(cam, p)));
    let (iw, ih) = (cam.width as usize, cam.height as usize);
    // Bounding box of the usable projected vertices, in pixel centres, clipped to the image.
    let (mut umin, mut vmin, mut umax, mut vmax) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for q in proj.iter().filter(|q| q[2] > NEAR_M) {
        umin = umin.min(q[0]);
        umax = umax.max(q[0]);
        vmin = vmin.min(q[1]);
        vmax = vmax.max(q[1]);
    }
    let x0 = umin.ceil().max(0.0);
    let y0 = vmin.ceil().max(0.0);
    let x1 = umax.floor().min(iw as f64 - 1.0);
    let y1 = vmax.floor().min(ih as f64 - 1.0);
    out.image = (iw, ih);
    if !(x0 <= x1 && y0 <= y1) {
        let (mut cells, tri_iz) = (std::mem::take(&mut out.cells), std::mem::take(&mut out.tri_iz));
        cells.clear();
        *out = Raster { image: (iw, ih), cells, tri_iz, proj, ..Default::default() };
        return;
    }
    let (x0, y0) = (x0 as usize, y0 as usize);
    let (w, h) = (x1 as usize + 1 - x0, y1 as usize + 1 - y0);
    out.x0 = x0;
    out.y0 = y0;
    out.width = w;
    out.height = h;
    // The scan keeps one cell per pixel — 1/z (larger = nearer), the winner's screen weights
    // (λ_a, λ_b) and its triangle — in one array (one memory stream in the inner loop); the
    // perspective-correct barycentrics and depth are computed when a pixel is read.
    let mut cells = std::mem::take(&mut out.cells);
    cells.clear();
    cells.resize(w * h, Cell { s: 0.0, la: 0.0, lb: 0.0, tri: NONE });
    let mut tri_iz = std::mem::take(&mut out.tri_iz);
    tri_iz.resize(faces.len(), [0.0; 3]);
    let clip = [x0 as isize, (x0 + w) as isize - 1, y0 as isize, (y0 + h) as isize - 1];
    for_each_triangle(
        &proj,
        faces,
        sides,
        clip,
        &mut tri_iz,
        |_, _| true,
        |tri| {
            let tri = *tri;
            let (sx0, sx1) = (tri.x[0] as usize - x0, tri.x[1] as usize - x0 + 1);
            for py in tri.y[0] as usize..tri.y[1] as usize + 1 {
                let (ra, rb) = tri.row(py as isize as f64);
                let row = (py - y0) * w;
                let mut x = tri.x[0] as f64;
                // A row crosses a triangle in one run: stop at its end.
                let mut entered = false;
                for cell in &mut cells[row + sx0..row + sx1] {
                    if tri.cover(cell, x, ra, rb) {
                        entered = true;
                    } else if entered {
                        break;
                    }
                    x += 1.0;
                }
            }
        },
    );
    out.cells = cells;
    out.tri_iz = tri_iz;
    out.proj = proj;
}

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
    #[allow(clippy::too_many_arguments)]
    fn cover_lanes(
        &self,
        xs: &[f64; LANES],
        ra: f64,
        rb: f64,
        n: usize,
        s: &mut [f64; LANES],
        la: &mut [f64; LANES],
        lb: &mut [f64; LANES],
        tri: &mut [u64; LANES],
    ) {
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
    rasterize_at_with(cam, vertices, faces, sides, set, out, has_avx2());
}

/// Whether AVX2 kernels can run here (std caches the detection).
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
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
            tri.cover_lanes(xs, ra, rb, end - j, s, la, lb, t);
            j += LANES;
        }
    }
}

/// [`scan_rows`] with AVX2 (detected at run time): a group of [`LANES`] pixels is one 4-wide
/// register, and its cells are blended and stored whole (the compiler would store them with
/// masked stores, slow on AMD cores). The same operations in the same order as
/// [`Setup::cover_lanes`], without FMA: the raster is the baseline build's bit for bit.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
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
        assert!(has_avx2());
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
}

/// Rasterises into a new [`Raster`].
pub fn rasterize(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]], sides: Sides) -> Raster {
    let mut r = Raster::default();
    rasterize_into(cam, vertices, faces, sides, &mut r);
    r
}

/// What [`reference`] found at one pixel: (triangle, barycentrics, depth), as [`Raster::at`].
pub type Hit = (u32, [f64; 3], f64);

/// The exact reference: for each pixel centre of `box_like`'s box (row-major), parry3d's first
/// hit of the camera ray through it on the triangles `sides` draws (for [`Sides::Front`], the
/// mesh of the faces with a·((b − a) × (c − a)) < 0 in 3-D), the hit's triangle, the
/// barycentrics of the hit point in it and its depth. Errors when parry cannot build the mesh.
pub fn reference(
    cam: &Camera,
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    sides: Sides,
    box_like: &Raster,
) -> Result<Vec<Option<Hit>>, String> {
    let facing = |f: &[u32; 3]| {
        let [a, b, c] = f.map(|i| PVec::from(vertices[i as usize]));
        a.dot((b - a).cross(c - a)) < 0.0
    };
    // Face ids of the mesh parry sees, in `faces`' numbering.
    let ids: Vec<u32> = (0..faces.len() as u32).filter(|&t| sides == Sides::Both || facing(&faces[t as usize])).collect();
    let kept = ids.iter().map(|&t| faces[t as usize]).collect();
    let mesh = TriMesh::new(vertices.iter().map(|v| PVec::new(v[0], v[1], v[2])).collect(), kept).map_err(|e| format!("{e:?}"))?;
    let (w, h) = (box_like.width, box_like.height);
    let hit = |k: usize| -> Option<Hit> {
        let (x, y) = ((box_like.x0 + k % w) as f64, (box_like.y0 + k / w) as f64);
        let dir = PVec::new((x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0);
        let ray = Ray::new(PVec::ZERO, dir);
        let hit = mesh.cast_local_ray_and_get_normal(&ray, f64::MAX, false)?;
        let t = ids[hit.subshape as usize];
        let p = dir * hit.time_of_impact;
        let [a, b, c] = faces[t as usize].map(|i| PVec::from(vertices[i as usize]));
        // Barycentrics of p in (a, b, c): areas of the sub-triangles along the normal.
        let n = (b - a).cross(c - a);
        let nn = n.dot(n);
        let ba = (b - p).cross(c - p).dot(n) / nn;
        let bb = (c - p).cross(a - p).dot(n) / nn;
        Some((t, [ba, bb, 1.0 - ba - bb], p.z))
    };
    Ok((0..w * h).map(hit).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Distortion;

    fn cam() -> Camera {
        Camera::new(300.0, 300.0, 20.0, 15.0, 40, 30, Distortion::default()).unwrap()
    }

    /// A square of two triangles in front of another one: the nearer wins, barycentrics
    /// reproduce the 3-D point and its depth.
    #[test]
    fn nearer_triangles_win_and_barycentrics_reproduce_the_point() {
        let v = [[-0.05, -0.05, 1.0], [0.05, -0.05, 1.0], [0.0, 0.05, 1.0], [-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.0, 0.05, 0.7]];
        let f = [[0, 1, 2], [3, 4, 5]];
        let r = rasterize(&cam(), &v, &f, Sides::Both);
        let (t, b, z) = r.at(20, 15).unwrap();
        assert_eq!(t, 1);
        let p: Vec<f64> = (0..3).map(|d| b[0] * v[3][d] + b[1] * v[4][d] + b[2] * v[5][d]).collect();
        assert!((p[2] - z).abs() < 1e-12);
        // The ray through the pixel centre passes through p.
        assert!((p[0] / p[2] * 300.0 + 20.0 - 20.0).abs() < 1e-9 && (p[1] / p[2] * 300.0 + 15.0 - 15.0).abs() < 1e-9);
        assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let reference = reference(&cam(), &v, &f, Sides::Both, &r).unwrap();
        assert_eq!(reference[(15 - r.y0) * r.width + (20 - r.x0)].unwrap().0, 1);
    }

    /// Both triangles above turn their outward normal (b − a) × (c − a) away from the camera:
    /// a front-face raster sees neither, and once the far one is turned round, only it.
    #[test]
    fn a_front_face_raster_drops_the_triangles_facing_away() {
        let v = [[-0.05, -0.05, 1.0], [0.05, -0.05, 1.0], [0.0, 0.05, 1.0], [-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.0, 0.05, 0.7]];
        assert_eq!(rasterize(&cam(), &v, &[[0, 1, 2], [3, 4, 5]], Sides::Front).coverage(), 0);
        let f = [[0, 2, 1], [3, 4, 5]];
        let (front, both) = (rasterize(&cam(), &v, &f, Sides::Front), rasterize(&cam(), &v, &f, Sides::Both));
        assert_eq!((front.at(20, 15).unwrap().0, both.at(20, 15).unwrap().0), (0, 1));
        let reference = reference(&cam(), &v, &f, Sides::Front, &front).unwrap();
        assert_eq!(reference[(15 - front.y0) * front.width + (20 - front.x0)].unwrap().0, 0);
        assert!(front.covered().all(|(_, _, t, _)| t == 0));
    }

    /// The point rasteriser gives the dense one's triangle, barycentrics and depth bit for bit
    /// at every pixel of random sets (on and off the hand, duplicates and out-of-image indices
    /// given), for both [`Sides`], and a pixel set finds each of its pixels' slots. The front
    /// faces' raster equals both sides' at every pixel whose hit faces the camera, and is
    /// uncovered or farther elsewhere.
    #[test]
    fn the_point_raster_equals_the_dense_raster_at_its_pixels() {
        for sides in [Sides::Both, Sides::Front] {
            point_raster_equals_dense_raster(sides);
        }
    }

    fn point_raster_equals_dense_raster(sides: Sides) {
        let model = hand_model::builtin::load().unwrap();
        let cam = Camera::new(320.0, 320.0, 173.0, 130.0, 346, 260, Distortion::default()).unwrap();
        let mut g = hand_model::testing::XorShift::new(5);
        let mut out = PointRaster::default();
        for (trial, dist) in [0.3, 0.5, 0.7].into_iter().enumerate() {
            let mut p = hand_model::HandParams::zeros();
            p.global_orient = [g.symmetric(), g.symmetric(), g.symmetric()];
            (0..45).for_each(|i| p.pose[i] = 0.3 * g.symmetric());
            let wrist = model.forward(&p).joints[0];
            p.trans = [-wrist[0], -wrist[1], dist - wrist[2]];
            let v = model.forward(&p).vertices;
            let dense = rasterize(&cam, &v, &model.faces, sides);
            let both = rasterize(&cam, &v, &model.faces, Sides::Both);
            let facing = |t: u32| {
                let [a, b, c] = model.faces[t as usize].map(|i| v[i as usize]);
                let (e1, e2) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
                let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
                a[0] * n[0] + a[1] * n[1] + a[2] * n[2] < 0.0
            };
            // Pixels where both sides' raster sees a back face: those the front faces' raster
            // leaves uncovered.
            let (mut back, mut uncovered) = (0, 0);
            for (x, y, t, _) in both.covered() {
                let (hit, seen) = (both.at(x, y), dense.at(x, y));
                if sides == Sides::Both || facing(t) {
                    assert_eq!(seen, hit, "{sides:?}, trial {trial}, pixel ({x}, {y})");
                } else {
                    back += 1;
                    uncovered += seen.is_none() as usize;
                    assert!(seen.is_none_or(|s| facing(s.0) && s.2 > hit.unwrap().2), "trial {trial}, pixel ({x}, {y})");
                }
            }
            assert!(dense.covered().all(|(_, _, t, _)| sides == Sides::Both || facing(t)));
            assert_eq!(dense.coverage() + uncovered, both.coverage(), "{sides:?}, trial {trial}");
            if sides == Sides::Front {
                eprintln!("trial {trial}: {back} of {} covered pixels see a back face, {uncovered} left uncovered", both.coverage());
            }
            let n = 346 * 260;
            let mut pixels: Vec<u32> = (0..4000).map(|_| (g.uniform() * n as f64) as u32).collect();
            // Duplicates and out-of-image indices are dropped.
            pixels.extend_from_slice(&[pixels[0], pixels[1], n as u32, n as u32 + 7]);
            let set = PixelSet::new(346, 260, &pixels);
            assert!(set.pixels().windows(2).all(|w| w[0] < w[1]) && set.pixels().len() < 4000);
            rasterize_at_into(&cam, &v, &model.faces, sides, &set, &mut out);
            // The sparse set culls triangles with its summed-area table; the same set without
            // it (rebuilt: row by row) rasterises the same.
            let mut by_rows = set.clone();
            by_rows.rebuild(346, 260, &pixels);
            assert!(!set.area.is_empty() && by_rows.area.is_empty() && by_rows.pixels() == set.pixels());
            let mut rows_out = PointRaster::default();
            rasterize_at_into(&cam, &v, &model.faces, sides, &by_rows, &mut rows_out);
            assert!((0..set.pixels().len()).all(|i| rows_out.hit(i) == out.hit(i)), "trial {trial}");
            let mut covered = 0;
            for (i, &k) in set.pixels().iter().enumerate() {
                assert_eq!(set.slot(k), Some(i));
                let want = dense.at(k as usize % 346, k as usize / 346);
                assert_eq!(out.hit(i), want, "trial {trial}, pixel {k}");
                covered += want.is_some() as usize;
            }
            assert!(covered > 50, "trial {trial}: {covered} covered pixels in the set");
            assert_eq!(out.coverage(), covered);
            // The covered list holds exactly the slots with a hit, ascending, with their hits.
            let listed: Vec<usize> = (0..set.pixels().len()).filter(|&i| out.hit(i).is_some()).collect();
            assert_eq!(out.covered().iter().map(|&i| i as usize).collect::<Vec<_>>(), listed, "trial {trial}");
            assert!(listed.iter().all(|&i| out.hit(i) == Some(out.covered_hit(i))), "trial {trial}");
            // The raster reused for another mesh at the same set (which empties only the slots
            // the last scan covered) equals a fresh one.
            let moved: Vec<[f64; 3]> = v.iter().map(|p| [p[0] + 0.01, p[1] - 0.006, p[2] + 0.02]).collect();
            let (mut reused, mut fresh) = (out.clone(), PointRaster::default());
            rasterize_at_into(&cam, &moved, &model.faces, sides, &set, &mut reused);
            rasterize_at_into(&cam, &moved, &model.faces, sides, &set, &mut fresh);
            assert!((0..set.pixels().len()).all(|i| reused.hit(i) == fresh.hit(i)), "trial {trial}");
            assert_eq!(reused.covered(), fresh.covered(), "trial {trial}");
            assert!(reused.covered() != out.covered(), "trial {trial}: the moved mesh covers the same slots");
            // Every pixel of the image: rows of many set pixels, several groups per triangle
            // row; the baseline build's groups rasterise the same as the dispatched ones.
            let all: Vec<u32> = (0..n as u32).collect();
            let full = PixelSet::new(346, 260, &all);
            for simd in [false, has_avx2()] {
                let mut full_out = PointRaster::default();
                rasterize_at_with(&cam, &v, &model.faces, sides, &full, &mut full_out, simd);
                assert!((0..n).all(|k| full_out.hit(k) == dense.at(k % 346, k / 346)), "trial {trial}, simd {simd}");
                assert_eq!(full_out.coverage(), dense.coverage(), "trial {trial}, simd {simd}");
                let mut set_out = PointRaster::default();
                rasterize_at_with(&cam, &v, &model.faces, sides, &set, &mut set_out, simd);
                assert!((0..set.pixels().len()).all(|i| set_out.hit(i) == out.hit(i)), "trial {trial}, simd {simd}");
            }
            assert_eq!(set.slot(n as u32 + 7), None);
            // Walking the slots gives the lookups' answers, in ascending order (every pixel of
            // the image, in and out of the set) and out of it (from the end backwards, and a
            // pixel repeated).
            let mut cursor = 0;
            assert!((0..n as u32 + 3).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
            let mut cursor = 0;
            assert!((0..n as u32).rev().step_by(13).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
            let mut cursor = 0;
            assert!(set.pixels().iter().flat_map(|&k| [k, k, k / 2]).all(|k| set.slot_walking(&mut cursor, k) == set.slot(k)));
            // A small clustered set (the vertices' own pixels, as the edge term's visibility
            // reads them): its table covers only its bounding box.
            let at_vertices: Vec<u32> = v
                .iter()
                .map(|x| cam.pinhole_project(x))
                .filter(|q| q[0] >= 0.0 && q[1] >= 0.0 && q[0] < 345.5 && q[1] < 259.5)
                .map(|q| q[1].round() as u32 * 346 + q[0].round() as u32)
                .collect();
            let small = PixelSet::new(346, 260, &at_vertices);
            // Rebuilt in the buffers of a larger set it holds the same pixels and rasterises
            // the same.
            let mut reused = set.clone();
            reused.rebuild(346, 260, &at_vertices);
            assert_eq!(reused.pixels(), small.pixels());
            let mut again = PointRaster::default();
            rasterize_at_into(&cam, &v, &model.faces, sides, &reused, &mut again);
            rasterize_at_into(&cam, &v, &model.faces, sides, &small, &mut out);
            assert!(small.pixels().len() > 100);
            for (i, &k) in small.pixels().iter().enumerate() {
                assert_eq!(small.slot(k), Some(i));
                assert_eq!(out.hit(i), dense.at(k as usize % 346, k as usize / 346), "trial {trial}, vertex pixel {k}");
                assert_eq!(again.hit(i), out.hit(i));
            }
            // Pixels outside its box, or in it but not in the set, have no slot.
            assert_eq!(small.slot(0), None);
            // Rebuilt from nothing inside the image: empty, and rasterises nothing.
            reused.rebuild(346, 260, &[n as u32, n as u32 + 1]);
            assert!(reused.pixels().is_empty() && reused.slot(0).is_none());
            rasterize_at_into(&cam, &v, &model.faces, sides, &reused, &mut again);
            assert_eq!(again.coverage(), 0);
            assert!((0..n as u32).filter(|k| !small.pixels().contains(k)).step_by(97).all(|k| small.slot(k).is_none()));
        }
    }

    #[test]
    fn meshes_behind_the_camera_or_outside_the_image_cover_nothing() {
        let f = [[0u32, 1, 2]];
        let behind = [[-0.05, -0.05, -1.0], [0.05, -0.05, -1.0], [0.0, 0.05, -1.0]];
        assert_eq!(rasterize(&cam(), &behind, &f, Sides::Both).coverage(), 0);
        let aside = [[5.0, 5.0, 1.0], [5.1, 5.0, 1.0], [5.0, 5.1, 1.0]];
        assert_eq!(rasterize(&cam(), &aside, &f, Sides::Both).coverage(), 0);
    }
}
