//! Z-buffer rasteriser of the hand mesh in the (undistorted) pinhole image.
//!
//! Per pixel centre (integer coordinates, DESIGN.md) inside the projected mesh's bounding box:
//! the front-most triangle, its perspective-correct barycentrics b (Σ b = 1; the 3-D point is
//! Σ b_j X_j) and the depth z. For a triangle with projected vertices p_j and depths z_j, the
//! screen-space edge-function weights λ_j at a pixel give b_j = (λ_j / z_j) / Σ_k (λ_k / z_k) and
//! 1/z = Σ_k λ_k / z_k. No back-face culling: like a camera ray, the raster sees whichever
//! side of the surface comes first (the mesh is open at the wrist). Triangles with a vertex
//! at z ≤ [`NEAR_M`] are skipped.
//!
//! [`reference()`] computes the same quantities by casting the ray through each pixel centre with
//! parry3d (f64), the exact but slow path the rasteriser is tested against.

use parry3d_f64::math::Vector as PVec;
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::TriMesh;

use crate::camera::Camera;

/// Nearest depth rasterised (m).
pub const NEAR_M: f64 = 1e-3;
/// "No triangle" in [`Raster::triangle`].
pub const NONE: u32 = u32::MAX;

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

impl Raster {
    /// Triangle, barycentrics and depth at image pixel (x, y), if the mesh covers it.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> Option<(u32, [f64; 3], f64)> {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return None;
        }
        self.hit((y - self.y0) * self.width + (x - self.x0))
    }

    /// Triangle, perspective-correct barycentrics b_j = λ_j (1/z_j) z and depth z = 1/Σ λ_k/z_k
    /// of box pixel k.
    #[inline]
    fn hit(&self, k: usize) -> Option<(u32, [f64; 3], f64)> {
        let c = self.cells[k];
        if c.tri == NONE {
            return None;
        }
        let [ia, ib, ic] = self.tri_iz[c.tri as usize];
        let z = 1.0 / c.s;
        Some((c.tri, [c.la * ia * z, c.lb * ib * z, (1.0 - c.la - c.lb) * ic * z], z))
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

/// Rasterises `vertices` (camera frame, m) with `faces` into `out` (its buffers are reused).
pub fn rasterize_into(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]], out: &mut Raster) {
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
    for (t, f) in faces.iter().enumerate() {
        let [a, b, c] = f.map(|i| proj[i as usize]);
        if a[2] <= NEAR_M || b[2] <= NEAR_M || c[2] <= NEAR_M {
            continue;
        }
        // Twice the signed area; degenerate triangles cover nothing.
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let inv_area = 1.0 / area;
        let tx0 = ceil_i(a[0].min(b[0]).min(c[0])).max(x0 as isize);
        let tx1 = floor_i(a[0].max(b[0]).max(c[0])).min((x0 + w) as isize - 1);
        let ty0 = ceil_i(a[1].min(b[1]).min(c[1])).max(y0 as isize);
        let ty1 = floor_i(a[1].max(b[1]).max(c[1])).min((y0 + h) as isize - 1);
        if tx0 > tx1 || ty0 > ty1 {
            continue;
        }
        let (iza, izb, izc) = (a[3], b[3], c[3]);
        tri_iz[t] = [iza, izb, izc];
        // λ_a(x, y) = ((b − p) × (c − p)) / area is affine in (x, y): λ_a = ka_x x + ka_y y + ka_0.
        let edge = |p: [f64; 4], q: [f64; 4]| ((p[1] - q[1]) * inv_area, (q[0] - p[0]) * inv_area, (p[0] * q[1] - p[1] * q[0]) * inv_area);
        let (ka_x, ka_y, ka_0) = edge(b, c);
        let (kb_x, kb_y, kb_0) = edge(c, a);
        let (sx0, sx1) = (tx0 as usize - x0, tx1 as usize - x0 + 1);
        for py in ty0 as usize..ty1 as usize + 1 {
            let y = py as f64;
            let row = (py - y0) * w;
            let x = tx0 as f64;
            let mut la = ka_x * x + ka_y * y + ka_0;
            let mut lb = kb_x * x + kb_y * y + kb_0;
            // A row crosses a triangle in one run: stop at its end.
            let mut entered = false;
            for cell in &mut cells[row + sx0..row + sx1] {
                let lc = 1.0 - la - lb;
                if la >= 0.0 && lb >= 0.0 && lc >= 0.0 {
                    entered = true;
                    let s = la * iza + lb * izb + lc * izc;
                    if s > cell.s {
                        *cell = Cell { s, la, lb, tri: t as u32 };
                    }
                } else if entered {
                    break;
                }
                la += ka_x;
                lb += kb_x;
            }
        }
    }
    out.cells = cells;
    out.tri_iz = tri_iz;
    out.proj = proj;
}

/// Rasterises into a new [`Raster`].
pub fn rasterize(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Raster {
    let mut r = Raster::default();
    rasterize_into(cam, vertices, faces, &mut r);
    r
}

/// What [`reference`] found at one pixel: (triangle, barycentrics, depth), as [`Raster::at`].
pub type Hit = (u32, [f64; 3], f64);

/// The exact reference: for each pixel centre of `box_like`'s box (row-major), parry3d's first
/// hit of the camera ray through it (triangle = `subshape`), the barycentrics of the hit point
/// in that triangle and its depth. Errors when parry cannot build the mesh.
pub fn reference(cam: &Camera, vertices: &[[f64; 3]], faces: &[[u32; 3]], box_like: &Raster) -> Result<Vec<Option<Hit>>, String> {
    let mesh =
        TriMesh::new(vertices.iter().map(|v| PVec::new(v[0], v[1], v[2])).collect(), faces.to_vec()).map_err(|e| format!("{e:?}"))?;
    let (w, h) = (box_like.width, box_like.height);
    let hit = |k: usize| -> Option<Hit> {
        let (x, y) = ((box_like.x0 + k % w) as f64, (box_like.y0 + k / w) as f64);
        let dir = PVec::new((x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0);
        let ray = Ray::new(PVec::ZERO, dir);
        let hit = mesh.cast_local_ray_and_get_normal(&ray, f64::MAX, false)?;
        let t = hit.subshape;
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
        let r = rasterize(&cam(), &v, &f);
        let (t, b, z) = r.at(20, 15).unwrap();
        assert_eq!(t, 1);
        let p: Vec<f64> = (0..3).map(|d| b[0] * v[3][d] + b[1] * v[4][d] + b[2] * v[5][d]).collect();
        assert!((p[2] - z).abs() < 1e-12);
        // The ray through the pixel centre passes through p.
        assert!((p[0] / p[2] * 300.0 + 20.0 - 20.0).abs() < 1e-9 && (p[1] / p[2] * 300.0 + 15.0 - 15.0).abs() < 1e-9);
        assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let reference = reference(&cam(), &v, &f, &r).unwrap();
        assert_eq!(reference[(15 - r.y0) * r.width + (20 - r.x0)].unwrap().0, 1);
    }

    #[test]
    fn meshes_behind_the_camera_or_outside_the_image_cover_nothing() {
        let f = [[0u32, 1, 2]];
        let behind = [[-0.05, -0.05, -1.0], [0.05, -0.05, -1.0], [0.0, 0.05, -1.0]];
        assert_eq!(rasterize(&cam(), &behind, &f).coverage(), 0);
        let aside = [[5.0, 5.0, 1.0], [5.1, 5.0, 1.0], [5.0, 5.1, 1.0]];
        assert_eq!(rasterize(&cam(), &aside, &f).coverage(), 0);
    }
}
