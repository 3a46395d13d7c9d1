//! The simulator's renderer: log intensity L = ln(ε + I) of the hand over a background.
//!
//! Hand pixels (from [`crate::raster`]): I = albedo·(a + (1 − a)·|n·l|), n the interpolated vertex
//! normal, l the direction to a light near the camera (up-left of it), a the ambient fraction;
//! two-sided because the mesh is open at the wrist. Background: a smooth procedural texture
//! (a 512×512 periodic tile of a few sinusoids, contrast about 3:1), static or drifting at a
//! constant image velocity (bilinear lookups). With a static background only the pixels in the
//! union of the hand's previous and current bounding boxes can change, so only those are
//! recomputed.

use hand_model::{HandModel, HandOutput, HandParams};

use super::SimConfig;
use crate::raster::{rasterize_into, Raster, Sides};

/// The scene behind the hand.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Background {
    /// A fixed texture.
    Static,
    /// The texture drifting at (vx, vy) px/s (camera or scene motion).
    Moving {
        /// px/s.
        vx: f64,
        /// px/s.
        vy: f64,
    },
}

impl Background {
    /// Whether it never changes.
    pub fn is_static(&self) -> bool {
        matches!(self, Background::Static)
    }
}

/// Texture tile side (px).
const TILE: usize = 512;

/// A pixel box (x0, y0, x1, y1), exclusive ends.
pub type PixelBox = (usize, usize, usize, usize);

/// Renders log-intensity images of the hand.
pub struct Renderer<'m> {
    model: &'m HandModel,
    cfg: SimConfig,
    tile: Vec<f64>,
    image: Vec<f64>,
    raster: Raster,
    out: HandOutput,
    last_box: PixelBox,
    to_light: [f64; 3],
    /// The static background's log intensity, computed once (empty for a moving background).
    static_log: Vec<f64>,
}

impl<'m> Renderer<'m> {
    /// A renderer whose image starts as the background at t = 0.
    pub fn new(model: &'m HandModel, cfg: &SimConfig) -> Self {
        let tile: Vec<f64> = (0..TILE * TILE)
            .map(|k| {
                let (x, y) = ((k % TILE) as f64, (k / TILE) as f64);
                let tau = std::f64::consts::TAU / TILE as f64;
                0.35 + 0.12 * (3.0 * tau * x + 0.7).sin() * (2.0 * tau * y + 1.3).sin()
                    + 0.08 * (7.0 * tau * x + 5.0 * tau * y).sin()
                    + 0.05 * (13.0 * tau * y).cos()
            })
            .collect();
        let l = [-0.3f64, -0.4, -1.0];
        let norm = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let mut r = Self {
            model,
            cfg: cfg.clone(),
            tile,
            image: vec![0.0; cfg.camera.width as usize * cfg.camera.height as usize],
            raster: Raster::default(),
            out: HandOutput::default(),
            last_box: (0, 0, 0, 0),
            to_light: l.map(|v| v / norm),
            static_log: vec![],
        };
        let full = (0, 0, cfg.camera.width as usize, cfg.camera.height as usize);
        r.fill_background(full, 0.0);
        if cfg.background.is_static() {
            r.static_log = r.image.clone();
        }
        r
    }

    /// Background intensity at pixel (x, y) and time t.
    fn background(&self, x: usize, y: usize, t_s: f64) -> f64 {
        let (ox, oy) = match self.cfg.background {
            Background::Static => (0.0, 0.0),
            Background::Moving { vx, vy } => (vx * t_s, vy * t_s),
        };
        let (u, v) = (x as f64 - ox, y as f64 - oy);
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let at = |a: f64, b: f64| self.tile[(b.rem_euclid(TILE as f64) as usize) * TILE + a.rem_euclid(TILE as f64) as usize];
        (1.0 - fv) * ((1.0 - fu) * at(u0, v0) + fu * at(u0 + 1.0, v0)) + fv * ((1.0 - fu) * at(u0, v0 + 1.0) + fu * at(u0 + 1.0, v0 + 1.0))
    }

    fn fill_background(&mut self, b: PixelBox, t_s: f64) {
        let w = self.cfg.camera.width as usize;
        if self.cfg.background.is_static() && !self.static_log.is_empty() {
            for y in b.1..b.3 {
                self.image[y * w + b.0..y * w + b.2].copy_from_slice(&self.static_log[y * w + b.0..y * w + b.2]);
            }
            return;
        }
        for y in b.1..b.3 {
            for x in b.0..b.2 {
                self.image[y * w + x] = (self.cfg.log_eps + self.background(x, y, t_s)).ln();
            }
        }
    }

    /// Renders the hand at `p` and time `t_s`; returns the box of pixels that may have changed
    /// since the previous render (the whole image for a moving background).
    pub fn render(&mut self, p: &HandParams, t_s: f64) -> PixelBox {
        let cam = self.cfg.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        self.model.forward_into(p, &mut self.out);
        rasterize_into(&cam, &self.out.vertices, &self.model.faces, Sides::Both, &mut self.raster);
        let r = &self.raster;
        let now = (r.x0, r.y0, r.x0 + r.width, r.y0 + r.height);
        let region = if self.cfg.background.is_static() { super::union(self.last_box, now, w, h) } else { (0, 0, w, h) };
        self.fill_background(region, t_s);
        let normals = self.out.vertex_normals(&self.model.faces);
        let (albedo, ambient, eps) = (self.cfg.albedo, self.cfg.ambient, self.cfg.log_eps);
        let l = self.to_light;
        for (x, y, t, b) in self.raster.covered() {
            let f = self.model.faces[t as usize];
            let mut n = [0.0; 3];
            for (j, &v) in f.iter().enumerate() {
                for c in 0..3 {
                    n[c] += b[j] * normals[v as usize][c];
                }
            }
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
            let cos = ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).abs();
            self.image[y * w + x] = (eps + albedo * (ambient + (1.0 - ambient) * cos)).ln();
        }
        self.last_box = now;
        region
    }

    /// The current log-intensity image (row-major).
    pub fn image(&self) -> &[f64] {
        &self.image
    }

    /// The latest raster.
    pub fn raster(&self) -> &Raster {
        &self.raster
    }

    /// Projected vertices at `p` (pixels; NaN behind the camera).
    pub fn projected(&mut self, p: &HandParams) -> Vec<[f64; 2]> {
        self.model.forward_into(p, &mut self.out);
        let c = self.cfg.camera;
        self.out.vertices.iter().map(|v| if v[2] > 1e-3 { c.pinhole_project(v) } else { [f64::NAN; 2] }).collect()
    }
}
