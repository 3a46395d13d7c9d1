//! Transforms of event streams: crop, undistortion, left-hand mirroring, time reversal.

use nalgebra::Vector2;

use super::{EventError, EventStream, Window};
use crate::camera::Camera;

/// The window reversed in time: event times t ↦ t0 + t1 − t (in increasing order again) and
/// polarities flipped (a brightening seen backwards is a darkening).
pub fn reversed(w: &Window<'_>, t0: i64, t1: i64) -> EventStream {
    let mut s = EventStream::new(w.width, w.height);
    for i in (0..w.len()).rev() {
        s.push_sub(t0 + t1 - w.t[i], w.x[i], w.y[i], !w.p[i], w.sub.get(i).copied().unwrap_or_default());
    }
    s
}

/// A pixel box `[x0, x0 + width) × [y0, y0 + height)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CropBox {
    /// Left column.
    pub x0: u16,
    /// Top row.
    pub y0: u16,
    /// Width.
    pub width: u16,
    /// Height.
    pub height: u16,
}

impl EventStream {
    /// The events inside `b`, shifted so that `(b.x0, b.y0)` becomes `(0, 0)`; the sensor becomes
    /// the box (clipped to the sensor).
    pub fn crop(&self, b: CropBox) -> Result<EventStream, EventError> {
        let x1 = (b.x0 as u32 + b.width as u32).min(self.width as u32);
        let y1 = (b.y0 as u32 + b.height as u32).min(self.height as u32);
        if x1 <= b.x0 as u32 || y1 <= b.y0 as u32 {
            return Err(EventError::EmptyGeometry { what: format!("crop {b:?} of a {}×{} sensor", self.width, self.height) });
        }
        let mut out = EventStream::new((x1 - b.x0 as u32) as u16, (y1 - b.y0 as u32) as u16);
        for i in 0..self.len() {
            let (x, y) = (self.x[i] as u32, self.y[i] as u32);
            if x >= b.x0 as u32 && x < x1 && y >= b.y0 as u32 && y < y1 {
                let d = self.sub.get(i).copied().unwrap_or_default();
                out.push_sub(self.t[i], (x - b.x0 as u32) as u16, (y - b.y0 as u32) as u16, self.p[i], d);
            }
        }
        Ok(out)
    }

    /// Left-hand mirroring about the principal point's column: position x ← 2·cx − x, the
    /// sub-pixel part kept (EvRealHands' left-hand convention, REFERENCE.md §2); events whose
    /// pixel leaves the sensor are dropped.
    pub fn mirrored_x(&self, cx: f64) -> EventStream {
        let mut out = EventStream::new(self.width, self.height);
        for i in 0..self.len() {
            let d = self.sub.get(i).copied().unwrap_or_default();
            let x = 2.0 * cx - (self.x[i] as f64 + d[0] as f64);
            let u = x.round();
            if u >= 0.0 && u < self.width as f64 {
                out.push_sub(self.t[i], u as u16, self.y[i], self.p[i], [(x - u) as f32, d[1]]);
            }
        }
        out
    }
}

/// Undistortion as a per-pixel lookup table: raw pixel (camera with distortion, e.g.
/// EvRealHands' `K_old` + `dist`) → its position in the undistorted pinhole camera (`K_new`),
/// kept to the sub-pixel (as `cv2.undistortPoints` returns it), or none when its nearest pixel
/// leaves the image.
#[derive(Debug, Clone)]
pub struct Undistorter {
    /// Per raw pixel (row-major): the undistorted position, or NaN for none.
    lut: Vec<[f64; 2]>,
    width: u16,
    height: u16,
}

impl Undistorter {
    /// The table for a raw camera and the pinhole camera of the undistorted image: each raw
    /// pixel through OpenCV's `undistortPoints` ([`crate::camera::Distortion::undistort_opencv`],
    /// as EvHandPose's loader calls it); pixels whose nearest undistorted pixel is outside the
    /// undistorted image are dropped.
    pub fn new(raw: &Camera, undistorted: &Camera) -> Result<Self, EventError> {
        let (w, h) = (raw.width, raw.height);
        if w == 0 || h == 0 || w > u16::MAX as u32 || h > u16::MAX as u32 {
            return Err(EventError::EmptyGeometry { what: format!("camera {w}×{h}") });
        }
        let (ow, oh) = (undistorted.width.min(u16::MAX as u32), undistorted.height.min(u16::MAX as u32));
        let mut lut = vec![[f64::NAN; 2]; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let xd = Vector2::new((u as f64 - raw.cx) / raw.fx, (v as f64 - raw.cy) / raw.fy);
                let x = raw.distortion.undistort_opencv(xd);
                let uv = Vector2::new(undistorted.fx * x.x + undistorted.cx, undistorted.fy * x.y + undistorted.cy);
                let (ur, vr) = (uv.x.round(), uv.y.round());
                if ur >= 0.0 && vr >= 0.0 && ur < ow as f64 && vr < oh as f64 {
                    lut[(v * w + u) as usize] = [uv.x, uv.y];
                }
            }
        }
        Ok(Self { lut, width: w as u16, height: h as u16 })
    }

    /// The undistorted position of raw pixel (x, y), if its nearest pixel stays in the image.
    #[inline]
    pub fn position(&self, x: u16, y: u16) -> Option<[f64; 2]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let q = self.lut[y as usize * self.width as usize + x as usize];
        (!q[0].is_nan()).then_some(q)
    }

    /// The undistorted pixel of raw pixel (x, y) (the nearest to its position), if it stays in
    /// the image.
    #[inline]
    pub fn map(&self, x: u16, y: u16) -> Option<(u16, u16)> {
        self.position(x, y).map(|q| (q[0].round() as u16, q[1].round() as u16))
    }

    /// The stream undistorted, positions to the sub-pixel (order kept; dropped events removed).
    pub fn apply(&self, s: &EventStream, undistorted: &Camera) -> EventStream {
        let mut out = EventStream::new(undistorted.width as u16, undistorted.height as u16);
        for i in 0..s.len() {
            if let Some(q) = self.position(s.x[i], s.y[i]) {
                out.push_at(s.t[i], q, s.p[i]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Distortion;
    use nalgebra::Vector3;

    #[test]
    fn reversing_twice_gives_the_window_back() {
        let mut s = EventStream::new(10, 10);
        for (t, x, p) in [(5, 1, true), (7, 2, false), (9, 3, true)] {
            s.push(t, x, 4, p);
        }
        let r = reversed(&s.as_window(), 0, 10);
        assert_eq!(r.t, vec![1, 3, 5]);
        assert_eq!(r.p, vec![false, true, false]);
        let back = reversed(&r.as_window(), 0, 10);
        assert_eq!((back.t, back.x, back.p), (s.t.clone(), s.x.clone(), s.p.clone()));
    }

    #[test]
    fn crop_shifts_and_clips() {
        let s = EventStream::from_columns(vec![0, 1, 2, 3], vec![0, 5, 9, 7], vec![0, 5, 9, 2], vec![true; 4], 10, 10).unwrap();
        let c = s.crop(CropBox { x0: 4, y0: 2, width: 10, height: 5 }).unwrap();
        assert_eq!((c.width, c.height), (6, 5));
        assert_eq!((c.t.clone(), c.x.clone(), c.y.clone()), (vec![1, 3], vec![1, 3], vec![3, 0]));
        assert!(s.crop(CropBox { x0: 10, y0: 0, width: 3, height: 3 }).is_err());
    }

    #[test]
    fn mirroring_twice_is_the_identity_where_it_stays_inside() {
        let s = EventStream::from_columns(vec![0, 1, 2], vec![0, 100, 345], vec![3, 4, 5], vec![true, false, true], 346, 260).unwrap();
        let m = s.mirrored_x(172.5);
        assert_eq!(m.x, vec![345, 245, 0]);
        assert_eq!(m.mirrored_x(172.5), s);
        // cx off-centre: events mapped outside are dropped.
        assert_eq!(s.mirrored_x(100.0).x, vec![200, 100]);
    }

    /// A raw pixel produced by projecting a point through the distorted camera maps to the
    /// pinhole projection of the same point (within the 0.5 px rounding).
    #[test]
    fn undistortion_maps_distorted_projections_to_pinhole_ones() {
        let d = Distortion::from_opencv(&[-0.3, 0.1, 0.001, -0.002, 0.0]).unwrap();
        let raw = Camera::new(300.0, 300.0, 173.0, 130.0, 346, 260, d).unwrap();
        let new = Camera::new(280.0, 280.0, 170.0, 128.0, 346, 260, Distortion::default()).unwrap();
        let un = Undistorter::new(&raw, &new).unwrap();
        let mut checked = 0;
        for i in 0..200 {
            let p = Vector3::new((i % 20) as f64 * 0.03 - 0.3, (i / 20) as f64 * 0.04 - 0.2, 1.0);
            let d_uv = raw.project(&p).unwrap();
            let (u, v) = (d_uv.x.round(), d_uv.y.round());
            if u < 0.0 || v < 0.0 || u >= 346.0 || v >= 260.0 {
                continue;
            }
            // The raw pixel centre is up to 0.5 px from the projection: compare against the
            // pinhole image of the undistorted pixel centre instead of the point itself.
            let exact = new.project(&{
                let x = raw.undistort_normalised(Vector2::new((u - raw.cx) / raw.fx, (v - raw.cy) / raw.fy)).unwrap();
                Vector3::new(x.x, x.y, 1.0)
            });
            let exact = exact.unwrap();
            if let Some((x, y)) = un.map(u as u16, v as u16) {
                assert!((x as f64 - exact.x).abs() <= 0.5 + 1e-9 && (y as f64 - exact.y).abs() <= 0.5 + 1e-9);
                let pin = new.project(&p).unwrap();
                assert!((x as f64 - pin.x).abs() < 1.5 && (y as f64 - pin.y).abs() < 1.5, "{x},{y} vs {pin:?}");
                checked += 1;
            } else {
                assert!(!new.contains(&exact), "dropped a pixel that stays inside: {exact:?}");
            }
        }
        assert!(checked > 100, "{checked}");
    }
}
