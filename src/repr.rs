//! Event representations on a window (REFERENCE.md §3), over the full frame or a crop box
//! resized to N×N:
//! - **ECI**: per-polarity event counts (channels ON, OFF);
//! - **LNES**: per polarity, the normalised time (t − t0)/(t1 − t0) of the latest event;
//! - **voxel grid** (the FlowNet input, B bins): bin b += p·max(0, 1 − |t̃·(B − 1) − b|), p = ±1,
//!   bilinear in space, not normalised;
//! - **time surface**: per polarity exp(−(t_ref − t_last)/τ) of the latest event.
//!
//! Images are `[channel][row][column]` f32 (bulk storage). Pixel centres are integers in both
//! grids; a crop pixel (u, v) of an N×N output covers the sensor area of the box scaled by
//! box/N: sensor x ↦ (x − x0 + ½)·N/w − ½. An event is at its position (its pixel plus its
//! sub-pixel offset, where it has one). ECI, LNES and the time surface take the nearest output
//! pixel; the voxel grid splats bilinearly.

use crate::events::{CropBox, Window};

/// Where a representation is computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Region {
    /// The whole sensor at its resolution.
    Full,
    /// A box of the sensor resized to `size`×`size`.
    Crop {
        /// The box (sensor pixels).
        area: CropBox,
        /// Output side (px).
        size: usize,
    },
}

/// A multi-channel image, `[channel][row][column]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Channels.
    pub channels: usize,
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Values.
    pub data: Vec<f32>,
}

impl Frame {
    /// Zeros.
    pub fn zeros(channels: usize, width: usize, height: usize) -> Self {
        Self { channels, width, height, data: vec![0.0; channels * width * height] }
    }

    /// Value at (c, row, column).
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }

    /// One channel, row-major.
    pub fn channel(&self, c: usize) -> &[f32] {
        &self.data[c * self.width * self.height..][..self.width * self.height]
    }
}

/// Maps sensor pixels into a region's grid.
#[derive(Debug, Clone, Copy)]
struct Grid {
    x0: f64,
    y0: f64,
    sx: f64,
    sy: f64,
    width: usize,
    height: usize,
}

impl Grid {
    fn new(w: &Window<'_>, region: Region) -> Self {
        match region {
            Region::Full => Grid { x0: 0.0, y0: 0.0, sx: 1.0, sy: 1.0, width: w.width as usize, height: w.height as usize },
            Region::Crop { area, size } => Grid {
                x0: area.x0 as f64,
                y0: area.y0 as f64,
                sx: size as f64 / area.width.max(1) as f64,
                sy: size as f64 / area.height.max(1) as f64,
                width: size,
                height: size,
            },
        }
    }

    /// Continuous output coordinates of event i's position.
    #[inline]
    fn map(&self, w: &Window<'_>, i: usize) -> (f64, f64) {
        let d = w.sub.get(i).copied().unwrap_or_default();
        let (x, y) = (w.x[i] as f64 + d[0] as f64, w.y[i] as f64 + d[1] as f64);
        ((x - self.x0 + 0.5) * self.sx - 0.5, (y - self.y0 + 0.5) * self.sy - 0.5)
    }

    /// Nearest output pixel index of event i, if inside.
    #[inline]
    fn nearest(&self, w: &Window<'_>, i: usize) -> Option<usize> {
        let (u, v) = self.map(w, i);
        let (u, v) = (u.round(), v.round());
        (u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64).then(|| v as usize * self.width + u as usize)
    }
}

/// Normalised time t̃ = (t − t0)/(t1 − t0) (0 when the window is empty of duration).
#[inline]
fn normalised(t: i64, t0: i64, t1: i64) -> f64 {
    if t1 > t0 {
        (t - t0) as f64 / (t1 - t0) as f64
    } else {
        0.0
    }
}

/// Event count image: channel 0 ON, channel 1 OFF.
pub fn eci(w: &Window<'_>, region: Region) -> Frame {
    let g = Grid::new(w, region);
    let mut f = Frame::zeros(2, g.width, g.height);
    let plane = g.width * g.height;
    for i in 0..w.len() {
        if let Some(k) = g.nearest(w, i) {
            f.data[if w.p[i] { k } else { plane + k }] += 1.0;
        }
    }
    f
}

/// Latest normalised time per polarity (0 where no event), window [t0, t1].
pub fn lnes(w: &Window<'_>, t0: i64, t1: i64, region: Region) -> Frame {
    let g = Grid::new(w, region);
    let mut f = Frame::zeros(2, g.width, g.height);
    let plane = g.width * g.height;
    for i in 0..w.len() {
        if let Some(k) = g.nearest(w, i) {
            let v = &mut f.data[if w.p[i] { k } else { plane + k }];
            *v = v.max(normalised(w.t[i], t0, t1) as f32);
        }
    }
    f
}

/// Voxel grid with `bins` ≥ 1 temporal bins over [t0, t1], bilinear in time and space.
pub fn voxel_grid(w: &Window<'_>, t0: i64, t1: i64, bins: usize, region: Region) -> Frame {
    let g = Grid::new(w, region);
    let bins = bins.max(1);
    let mut f = Frame::zeros(bins, g.width, g.height);
    let plane = g.width * g.height;
    for i in 0..w.len() {
        let pol = if w.p[i] { 1.0 } else { -1.0 };
        let tb = normalised(w.t[i], t0, t1).clamp(0.0, 1.0) * (bins - 1) as f64;
        let (u, v) = g.map(w, i);
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let b0 = tb.floor() as usize;
        for (b, wt) in [(b0, 1.0 - (tb - b0 as f64)), (b0 + 1, tb - b0 as f64)] {
            if b >= bins || wt <= 0.0 {
                continue;
            }
            for (du, dv, ws) in
                [(0.0, 0.0, (1.0 - fu) * (1.0 - fv)), (1.0, 0.0, fu * (1.0 - fv)), (0.0, 1.0, (1.0 - fu) * fv), (1.0, 1.0, fu * fv)]
            {
                let (x, y) = (u0 + du, v0 + dv);
                if ws > 0.0 && x >= 0.0 && y >= 0.0 && x < g.width as f64 && y < g.height as f64 {
                    f.data[b * plane + y as usize * g.width + x as usize] += (pol * wt * ws) as f32;
                }
            }
        }
    }
    f
}

/// Time surface at `t_ref`: per polarity exp(−(t_ref − t_last)/τ) of the latest event at or
/// before `t_ref` (0 where none).
pub fn time_surface(w: &Window<'_>, t_ref: i64, tau_us: f64, region: Region) -> Frame {
    let g = Grid::new(w, region);
    let mut last = vec![i64::MIN; 2 * g.width * g.height];
    let plane = g.width * g.height;
    for i in 0..w.len() {
        if w.t[i] > t_ref {
            break;
        }
        if let Some(k) = g.nearest(w, i) {
            last[if w.p[i] { k } else { plane + k }] = w.t[i];
        }
    }
    let mut f = Frame::zeros(2, g.width, g.height);
    for (v, &t) in f.data.iter_mut().zip(&last) {
        if t != i64::MIN {
            *v = (-((t_ref - t) as f64) / tau_us.max(1e-9)).exp() as f32;
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::EventStream;

    fn stream() -> EventStream {
        EventStream::from_columns(vec![0, 25, 50, 100], vec![1, 1, 2, 3], vec![1, 1, 0, 2], vec![true, true, false, true], 4, 3).unwrap()
    }

    #[test]
    fn eci_counts_and_lnes_keeps_the_latest_time() {
        let s = stream();
        let e = eci(&s.as_window(), Region::Full);
        assert_eq!((e.at(0, 1, 1), e.at(1, 0, 2), e.at(0, 2, 3)), (2.0, 1.0, 1.0));
        assert_eq!(e.data.iter().sum::<f32>(), 4.0);
        let l = lnes(&s.as_window(), 0, 100, Region::Full);
        assert_eq!((l.at(0, 1, 1), l.at(1, 0, 2), l.at(0, 2, 3)), (0.25, 0.5, 1.0));
    }

    /// Each event contributes exactly ±1 to the voxel grid when it lands inside (bilinear weights
    /// sum to one), and its time splits between the two nearest bins.
    #[test]
    fn voxel_grid_conserves_signed_mass_and_splits_time() {
        let s = stream();
        let v = voxel_grid(&s.as_window(), 0, 100, 5, Region::Full);
        let total: f32 = v.data.iter().sum();
        assert!((total - 2.0).abs() < 1e-6, "3 ON − 1 OFF, got {total}");
        // t = 25 → t̃·4 = 1.0: all in bin 1 at pixel (1, 1), plus t = 0 in bin 0.
        assert!((v.at(0, 1, 1) - 1.0).abs() < 1e-6 && (v.at(1, 1, 1) - 1.0).abs() < 1e-6);
        // t = 50 → bin 2, OFF.
        assert!((v.at(2, 0, 2) + 1.0).abs() < 1e-6);
    }

    /// An event with a sub-pixel offset is binned at its position: nearest pixel for the ECI,
    /// bilinear weights from the offset for the voxel grid.
    #[test]
    fn sub_pixel_positions_are_binned_where_they_are() {
        let mut s = EventStream::new(6, 4);
        s.push_sub(0, 2, 1, true, [0.25, 0.0]);
        s.push_sub(0, 4, 2, true, [-0.5, 0.5]);
        let v = voxel_grid(&s.as_window(), 0, 1, 1, Region::Full);
        assert_eq!((v.at(0, 1, 2), v.at(0, 1, 3)), (0.75, 0.25));
        // (4, 2) + (−½, ½) = (3.5, 2.5): a quarter at each of its four pixels.
        assert_eq!((v.at(0, 2, 3), v.at(0, 2, 4), v.at(0, 3, 3), v.at(0, 3, 4)), (0.25, 0.25, 0.25, 0.25));
        let e = eci(&s.as_window(), Region::Full);
        assert_eq!((e.at(0, 1, 2), e.at(0, 3, 4), e.data.iter().sum::<f32>()), (1.0, 1.0, 2.0));
    }

    #[test]
    fn crops_resize_with_pixel_centres_and_time_surface_decays() {
        let mut s = EventStream::new(100, 100);
        s.push(0, 10, 10, true);
        s.push(10, 19, 19, true);
        s.push(20, 50, 50, false); // outside the crop
        let r = Region::Crop { area: CropBox { x0: 10, y0: 10, width: 10, height: 10 }, size: 5 };
        let e = eci(&s.as_window(), r);
        assert_eq!((e.width, e.height), (5, 5));
        // Sensor 10 → (0.5)·0.5 − 0.5 = −0.25 → 0; 19 → 9.5·0.5 − 0.5 = 4.25 → 4.
        assert_eq!((e.at(0, 0, 0), e.at(0, 4, 4), e.data.iter().sum::<f32>()), (1.0, 1.0, 2.0));
        let ts = time_surface(&s.as_window(), 10, 10.0, Region::Full);
        assert!((ts.at(0, 10, 10) - (-1.0f32).exp()).abs() < 1e-6 && ts.at(0, 19, 19) == 1.0 && ts.at(1, 50, 50) == 0.0);
    }
}
