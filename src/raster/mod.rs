//! Z-buffer rasteriser of the hand mesh in the (undistorted) pinhole image.
//!
//! Per pixel centre (integer coordinates, docs/ARCHITECTURE.md) inside the projected mesh's bounding box:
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

pub mod distance;
mod points;

pub use distance::DistanceMap;
pub use points::{rasterize_at_into, PixelSet, PointRaster};
