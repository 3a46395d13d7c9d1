//! A small software renderer for looking at a hand: perspective z-buffer rasterisation of a
//! triangle mesh with two-sided Lambert shading, written to PNG. For pictures in docs and
//! `evhandfit model render`, not for the objectives (that is `raster`, a later stage).

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::flow::FlowField;
use crate::iwe::Iwe;
use hand_model::{HandModel, HandParams, NUM_POSE};

/// Errors of the preview renderer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PreviewError {
    /// Writing the PNG failed.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        message: String,
    },
    /// An image of zero size or a mesh with nothing in front of the camera.
    #[error("nothing to render: {0}")]
    Empty(String),
}

/// An RGB image, row-major.
#[derive(Debug, Clone)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// width·height·3 bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A uniformly coloured image.
    pub fn new(width: usize, height: usize, rgb: [u8; 3]) -> Self {
        Self { width, height, data: rgb.repeat(width * height) }
    }

    /// Copies `other` into this image with its top-left corner at (x0, y0) (clipped).
    pub fn blit(&mut self, other: &RgbImage, x0: usize, y0: usize) {
        for y in 0..other.height.min(self.height.saturating_sub(y0)) {
            for x in 0..other.width.min(self.width.saturating_sub(x0)) {
                let s = (y * other.width + x) * 3;
                let d = ((y + y0) * self.width + x + x0) * 3;
                self.data[d..d + 3].copy_from_slice(&other.data[s..s + 3]);
            }
        }
    }

    /// The image encoded as an 8-bit RGB PNG.
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        let mut out = vec![];
        let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(&self.data).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
        Ok(out)
    }

    /// Writes the image as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PreviewError> {
        let err = |m: String| PreviewError::Write { path: path.to_owned(), message: m };
        std::fs::write(path, self.to_png().map_err(err)?).map_err(|e| err(e.to_string()))
    }
}

/// A look-at camera: `cam_from_world` rotation, camera centre, focal length in pixels.
#[derive(Debug, Clone)]
pub struct View {
    /// Rotation taking world directions to camera (x right, y down, z forward).
    pub cam_from_world: Matrix3<f64>,
    /// Camera centre in world coordinates (m).
    pub eye: Vector3<f64>,
    /// Focal length (px).
    pub focal_px: f64,
}

impl View {
    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image.
    pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>, up: Vector3<f64>, focal_px: f64) -> Self {
        let z = (target - eye).normalize();
        let x = z.cross(&up).normalize();
        let y = z.cross(&x);
        Self { cam_from_world: Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]), eye, focal_px }
    }

    /// A camera framing points seen from direction `from` (unit, target → eye) with `up`.
    pub fn framing(points: &[[f64; 3]], from: Vector3<f64>, up: Vector3<f64>, size_px: usize) -> Self {
        let n = points.len().max(1) as f64;
        let c = points.iter().fold(Vector3::zeros(), |a, p| a + Vector3::from(*p)) / n;
        let r = points.iter().map(|p| (Vector3::from(*p) - c).norm()).fold(0.0, f64::max).max(1e-3);
        let dist = r * 3.2;
        Self::look_at(c + from.normalize() * dist, c, up, size_px as f64 * dist / (2.3 * r))
    }
}

/// Renders a mesh (world coordinates) into a `width`×`height` image with a light from the
/// camera, skin-coloured, on a light grey background.
pub fn render_mesh(vertices: &[[f64; 3]], faces: &[[u32; 3]], view: &View, width: usize, height: usize) -> Result<RgbImage, PreviewError> {
    if width == 0 || height == 0 {
        return Err(PreviewError::Empty("zero-sized image".into()));
    }
    let mut img = RgbImage::new(width, height, [236, 238, 242]);
    let mut depth = vec![f64::INFINITY; width * height];
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let cam: Vec<Vector3<f64>> = vertices.iter().map(|p| view.cam_from_world * (Vector3::from(*p) - view.eye)).collect();
    let proj: Vec<[f64; 2]> = cam.iter().map(|p| [view.focal_px * p.x / p.z + cx, view.focal_px * p.y / p.z + cy]).collect();
    let light = Vector3::new(-0.3, -0.5, -1.0).normalize();
    let mut drawn = 0usize;
    for f in faces {
        let [a, b, c] = f.map(|i| i as usize);
        if cam[a].z <= 1e-6 || cam[b].z <= 1e-6 || cam[c].z <= 1e-6 {
            continue;
        }
        let normal = (cam[b] - cam[a]).cross(&(cam[c] - cam[a])).normalize();
        let shade = 0.25 + 0.75 * normal.dot(&light).abs();
        let front = normal.dot(&cam[a]) < 0.0;
        let base = if front { [232.0, 180.0, 150.0] } else { [150.0, 110.0, 100.0] };
        let color = base.map(|x: f64| (x * shade).min(255.0) as u8);
        let (pa, pb, pc) = (proj[a], proj[b], proj[c]);
        let area = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = pa[0].min(pb[0]).min(pc[0]).floor().max(0.0) as usize;
        let x1 = (pa[0].max(pb[0]).max(pc[0]).ceil() as usize).min(width - 1);
        let y0 = pa[1].min(pb[1]).min(pc[1]).floor().max(0.0) as usize;
        let y1 = (pa[1].max(pb[1]).max(pc[1]).ceil() as usize).min(height - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let w0 = ((pb[0] - px) * (pc[1] - py) - (pb[1] - py) * (pc[0] - px)) / area;
                let w1 = ((pc[0] - px) * (pa[1] - py) - (pc[1] - py) * (pa[0] - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                // Perspective-correct depth: 1/z is affine in screen space.
                let inv_z = w0 / cam[a].z + w1 / cam[b].z + w2 / cam[c].z;
                let z = 1.0 / inv_z;
                let k = y * width + x;
                if z < depth[k] {
                    depth[k] = z;
                    img.data[3 * k..3 * k + 3].copy_from_slice(&color);
                    drawn += 1;
                }
            }
        }
    }
    if drawn == 0 {
        return Err(PreviewError::Empty("no triangle in view".into()));
    }
    Ok(img)
}

/// Red = positive (ON), green = negative (OFF), as in the paper's figures.
pub fn iwe_image(img: &Iwe) -> RgbImage {
    let plane = img.width * img.height;
    let max = img.data.iter().fold(0.0f64, |m, &x| m.max(x)).max(1e-9);
    let gain = 255.0 / (0.5 * max).max(1e-9);
    let mut out = RgbImage::new(img.width, img.height, [0, 0, 0]);
    for (k, p) in out.data.chunks_exact_mut(3).enumerate() {
        p[0] = (img.data[k] * gain).min(255.0) as u8;
        p[1] = (img.data[plane + k] * gain).min(255.0) as u8;
    }
    out
}

/// The usual optical-flow colour wheel: hue = direction, saturation = magnitude / max.
pub fn flow_image(f: &FlowField) -> RgbImage {
    let max = f.flow.iter().map(|v| (v[0] * v[0] + v[1] * v[1]).sqrt()).fold(0.0f64, f64::max).max(1e-9);
    let mut out = RgbImage::new(f.width, f.height, [255, 255, 255]);
    for (k, p) in out.data.chunks_exact_mut(3).enumerate() {
        if !f.covered[k] {
            continue;
        }
        let [u, v] = f.flow[k];
        let hue = (v.atan2(u) / std::f64::consts::TAU).rem_euclid(1.0) * 6.0;
        let sat = ((u * u + v * v).sqrt() / max).min(1.0);
        let (i, fr) = (hue.floor() as i32, hue - hue.floor());
        let (a, b, c) = (1.0 - sat, 1.0 - sat * fr, 1.0 - sat * (1.0 - fr));
        let rgb = match i {
            0 => [1.0, c, a],
            1 => [b, 1.0, a],
            2 => [a, 1.0, c],
            3 => [a, b, 1.0],
            4 => [c, a, 1.0],
            _ => [1.0, a, b],
        };
        for d in 0..3 {
            p[d] = (255.0 * rgb[d]) as u8;
        }
    }
    out
}

/// Named poses for pictures of the hand (`model render`, `demo --poses`) as full (not offset) axis-angle poses, MANO joint order 1..15.
pub fn demo_poses() -> Vec<(&'static str, [f64; NUM_POSE])> {
    let finger_joints = [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]];
    // finger_joints is in chain order (index, middle, pinky, ring), as the axes are.
    let axes = hand_model::builtin::finger_flexion_axes();
    let flex = |amount: [f64; 3], fingers: &[usize]| {
        let mut p = [0.0; NUM_POSE];
        for &f in fingers {
            for (k, &j) in finger_joints[f].iter().enumerate() {
                for a in 0..3 {
                    p[3 * (j - 1) + a] = amount[k] * axes[f][a];
                }
            }
        }
        p
    };
    let mut fist = flex([1.45, 1.7, 1.0], &[0, 1, 2, 3]);
    // Thumb folded over the fingers: about its flexion axis ≈ (0.77, 0, 0.64).
    for (j, t) in [(13, 0.35), (14, 0.6), (15, 0.7)] {
        for (a, x) in [0.769, 0.0, 0.639].iter().enumerate() {
            fist[3 * (j - 1) + a] = t * x;
        }
    }
    let mut point = fist;
    point[..9].copy_from_slice(&[0.0; 9]);
    let mut spread = [0.0; NUM_POSE];
    // Abduction about the palm normal (y): index towards +z, ring and pinky towards −z.
    for (f, a) in [(0usize, 0.3), (2, -0.45), (3, -0.22)] {
        spread[3 * (finger_joints[f][0] - 1) + 1] = a;
    }
    let mut relaxed = [0.0; NUM_POSE];
    if let Ok(m) = hand_model::builtin::load() {
        relaxed = m.hands_mean;
    }
    vec![("flat", [0.0; NUM_POSE]), ("relaxed (mean)", relaxed), ("spread", spread), ("point", point), ("fist", fist)]
}

/// Views per picture row.
pub const VIEWS: usize = 3;

/// Dorsal, palmar and side views of the posed hand, side by side.
pub fn render_views(model: &HandModel, p: &HandParams, size: usize) -> Result<RgbImage, PreviewError> {
    let out = model.forward(p);
    let mut img = RgbImage::new(VIEWS * size, size, [255, 255, 255]);
    // Dorsal (from +y, fingers up), palmar (from −y) and thumb-side (from +z) views.
    let views = [(Vector3::y(), -Vector3::x()), (-Vector3::y(), -Vector3::x()), (Vector3::new(0.3, -0.35, 1.0), -Vector3::x())];
    for (i, (from, up)) in views.iter().enumerate() {
        let view = View::framing(&out.vertices, *from, *up, size);
        let tile = render_mesh(&out.vertices, &model.faces, &view, size, size)?;
        img.blit(&tile, i * size, 0);
    }
    Ok(img)
}

/// The parameters of the hand at the origin in the full pose `full` (as `demo_poses` gives them),
/// in the model's `pose` convention (offsets from `hands_mean` unless `flat_hand_mean`).
pub fn pose_offsets(model: &HandModel, full: &[f64; NUM_POSE]) -> HandParams {
    let mut p = HandParams::zeros();
    for i in 0..NUM_POSE {
        p.pose[i] = full[i] - if model.flat_hand_mean { 0.0 } else { model.hands_mean[i] };
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_triangle_in_front_covers_the_centre_and_nothing_behind_is_drawn() {
        let v = [[-1.0, -1.0, 5.0], [1.0, -1.0, 5.0], [0.0, 1.0, 5.0]];
        let view = View::look_at(Vector3::zeros(), Vector3::z(), -Vector3::y(), 50.0);
        let img = render_mesh(&v, &[[0, 1, 2]], &view, 64, 64).unwrap();
        let centre = (32 * 64 + 32) * 3;
        assert_ne!(&img.data[centre..centre + 3], &[236, 238, 242]);
        let corner = 0;
        assert_eq!(&img.data[corner..corner + 3], &[236, 238, 242]);
        let behind = [[-1.0, -1.0, -5.0], [1.0, -1.0, -5.0], [0.0, 1.0, -5.0]];
        assert!(matches!(render_mesh(&behind, &[[0, 1, 2]], &view, 64, 64), Err(PreviewError::Empty(_))));
    }
}
