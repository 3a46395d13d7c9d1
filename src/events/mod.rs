//! Event streams: a struct of arrays sorted by time, windows, geometric transforms and filters,
//! and the readers and writers of the files event cameras and datasets produce ([`io`]).
//!
//! Conventions: time `t` in µs (i64, as AEDAT4 stores it), pixel coordinates `x`, `y` with
//! integer centres, polarity `true` = ON (brightness increase). A stream knows its sensor size;
//! every event lies inside it. Positions that are not whole pixels (undistorted events, and
//! mirrored ones about a cx that is not a whole or half pixel) keep their sub-pixel part
//! beside the pixel: position = (x + δx, y + δy), |δ| ≤ ½ (`EventStream::sub`).

pub mod filters;
pub mod io;
mod transform;

use std::ops::Range;

pub use transform::{reversed, CropBox, Undistorter};

/// Event-stream errors (construction and transforms; file errors are [`io::EventIoError`]).
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum EventError {
    /// Columns of different lengths.
    #[error("event columns have different lengths: t {t}, x {x}, y {y}, p {p}")]
    LengthMismatch {
        /// Length of t.
        t: usize,
        /// Length of x.
        x: usize,
        /// Length of y.
        y: usize,
        /// Length of p.
        p: usize,
    },
    /// Timestamps must not decrease.
    #[error("event {index}: timestamp {t} µs is before the previous one ({previous} µs)")]
    NotSorted {
        /// Index of the offending event.
        index: usize,
        /// Its time.
        t: i64,
        /// The previous event's time.
        previous: i64,
    },
    /// Sub-pixel offsets that are not one per event, or not in [−½, ½].
    #[error("sub-pixel offsets: {what}")]
    BadSubPixel {
        /// What is wrong.
        what: String,
    },
    /// An event outside the sensor.
    #[error("event {index} at ({x}, {y}) lies outside the {width}×{height} sensor")]
    OutOfBounds {
        /// Index of the offending event.
        index: usize,
        /// x.
        x: i64,
        /// y.
        y: i64,
        /// Sensor width.
        width: u16,
        /// Sensor height.
        height: u16,
    },
    /// A sensor or crop of zero size.
    #[error("empty geometry: {what}")]
    EmptyGeometry {
        /// What was empty.
        what: String,
    },
}

/// Events as a struct of arrays, sorted by time, with the sensor size.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EventStream {
    /// Timestamps (µs), non-decreasing.
    pub t: Vec<i64>,
    /// Column (px).
    pub x: Vec<u16>,
    /// Row (px).
    pub y: Vec<u16>,
    /// Polarity, `true` = ON.
    pub p: Vec<bool>,
    /// Sub-pixel offsets (δx, δy) of the positions from the pixels, |δ| ≤ ½: one per event, or
    /// none where every position is a whole pixel (sensor files, the simulator). Event files
    /// store the pixels.
    pub sub: Vec<[f32; 2]>,
    /// Sensor width (px).
    pub width: u16,
    /// Sensor height (px).
    pub height: u16,
}

impl EventStream {
    /// An empty stream for a sensor.
    pub fn new(width: u16, height: u16) -> Self {
        Self { width, height, ..Default::default() }
    }

    /// A validated stream: equal lengths, sorted times, every event inside the sensor.
    pub fn from_columns(t: Vec<i64>, x: Vec<u16>, y: Vec<u16>, p: Vec<bool>, width: u16, height: u16) -> Result<Self, EventError> {
        let s = Self { t, x, y, p, width, height, sub: vec![] };
        s.validate()?;
        Ok(s)
    }

    /// Sorts the events by time, stably (events with equal times keep their order), and returns
    /// the number of backward steps t_i < t_{i−1} there were (0: already sorted, untouched).
    pub fn sort_stable(&mut self) -> usize {
        let steps = (1..self.t.len()).filter(|&i| self.t[i] < self.t[i - 1]).count();
        if steps > 0 {
            let mut order: Vec<u32> = (0..self.t.len() as u32).collect();
            order.sort_by_key(|&i| self.t[i as usize]);
            let pick = |v: &[u16]| order.iter().map(|&i| v[i as usize]).collect::<Vec<u16>>();
            let (x, y) = (pick(&self.x), pick(&self.y));
            if !self.sub.is_empty() {
                self.sub = order.iter().map(|&i| self.sub[i as usize]).collect();
            }
            self.p = order.iter().map(|&i| self.p[i as usize]).collect();
            self.t = order.iter().map(|&i| self.t[i as usize]).collect();
            (self.x, self.y) = (x, y);
        }
        steps
    }

    /// Checks the invariants (see [`EventStream::from_columns`]).
    pub fn validate(&self) -> Result<(), EventError> {
        let (t, x, y, p) = (self.t.len(), self.x.len(), self.y.len(), self.p.len());
        if x != t || y != t || p != t {
            return Err(EventError::LengthMismatch { t, x, y, p });
        }
        if self.width == 0 || self.height == 0 {
            return Err(EventError::EmptyGeometry { what: format!("sensor {}×{}", self.width, self.height) });
        }
        if !self.sub.is_empty() && self.sub.len() != t {
            return Err(EventError::BadSubPixel { what: format!("{} offsets for {t} events", self.sub.len()) });
        }
        if let Some(i) = self.sub.iter().position(|d| !d.iter().all(|v| v.abs() <= 0.5)) {
            return Err(EventError::BadSubPixel {
                what: format!("event {i}: ({}, {}) is not in [−½, ½]", self.sub[i][0], self.sub[i][1])
            });
        }
        if let Some(i) = (1..t).find(|&i| self.t[i] < self.t[i - 1]) {
            return Err(EventError::NotSorted { index: i, t: self.t[i], previous: self.t[i - 1] });
        }
        if let Some(i) = (0..t).find(|&i| self.x[i] >= self.width || self.y[i] >= self.height) {
            return Err(EventError::OutOfBounds {
                index: i,
                x: self.x[i] as i64,
                y: self.y[i] as i64,
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// Number of events.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether there are no events.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Appends one event at a whole pixel (the caller keeps the invariants;
    /// [`EventStream::validate`] checks).
    #[inline]
    pub fn push(&mut self, t: i64, x: u16, y: u16, p: bool) {
        self.t.push(t);
        self.x.push(x);
        self.y.push(y);
        self.p.push(p);
        if !self.sub.is_empty() {
            self.sub.push([0.0; 2]);
        }
    }

    /// Appends one event at pixel (x, y) with sub-pixel offset δ (|δ| ≤ ½).
    #[inline]
    pub fn push_sub(&mut self, t: i64, x: u16, y: u16, p: bool, d: [f32; 2]) {
        if !self.sub.is_empty() || d != [0.0; 2] {
            // Whole pixels (zero offsets) for the events before the first offset.
            self.sub.resize(self.t.len(), [0.0; 2]);
            self.sub.push(d);
        }
        self.t.push(t);
        self.x.push(x);
        self.y.push(y);
        self.p.push(p);
    }

    /// Appends one event at position `pos` (px): the nearest pixel and the remainder as its
    /// sub-pixel offset. The caller keeps the pixel inside the sensor.
    #[inline]
    pub fn push_at(&mut self, t: i64, pos: [f64; 2], p: bool) {
        let (u, v) = (pos[0].round(), pos[1].round());
        self.push_sub(t, u as u16, v as u16, p, [(pos[0] - u) as f32, (pos[1] - v) as f32]);
    }

    /// Appends another stream of the same sensor (its events must not be earlier than ours).
    pub fn extend_from(&mut self, other: &EventStream) {
        if !self.sub.is_empty() || !other.sub.is_empty() {
            self.sub.resize(self.t.len(), [0.0; 2]);
            if other.sub.is_empty() {
                self.sub.resize(self.t.len() + other.len(), [0.0; 2]);
            } else {
                self.sub.extend_from_slice(&other.sub);
            }
        }
        self.t.extend_from_slice(&other.t);
        self.x.extend_from_slice(&other.x);
        self.y.extend_from_slice(&other.y);
        self.p.extend_from_slice(&other.p);
    }

    /// Index range of the events with t0 ≤ t < t1 (binary search).
    pub fn window_range(&self, t0: i64, t1: i64) -> Range<usize> {
        let a = self.t.partition_point(|&t| t < t0);
        let b = self.t.partition_point(|&t| t < t1).max(a);
        a..b
    }

    /// The events with t0 ≤ t < t1, borrowed.
    pub fn window(&self, t0: i64, t1: i64) -> Window<'_> {
        self.slice(self.window_range(t0, t1))
    }

    /// A borrowed index range.
    pub fn slice(&self, r: Range<usize>) -> Window<'_> {
        Window {
            t: &self.t[r.clone()],
            x: &self.x[r.clone()],
            y: &self.y[r.clone()],
            sub: if self.sub.is_empty() { &[] } else { &self.sub[r.clone()] },
            p: &self.p[r],
            width: self.width,
            height: self.height,
        }
    }

    /// The whole stream, borrowed.
    pub fn as_window(&self) -> Window<'_> {
        self.slice(0..self.len())
    }

    /// The events at the given (increasing) indices.
    pub fn select(&self, idx: impl IntoIterator<Item = usize>) -> EventStream {
        let mut out = EventStream::new(self.width, self.height);
        for i in idx {
            out.push_sub(self.t[i], self.x[i], self.y[i], self.p[i], self.sub.get(i).copied().unwrap_or_default());
        }
        out
    }

    /// First and last timestamps, if any.
    pub fn time_span(&self) -> Option<(i64, i64)> {
        Some((*self.t.first()?, *self.t.last()?))
    }
}

/// A borrowed run of events (a time window or an index range).
#[derive(Debug, Clone, Copy)]
pub struct Window<'a> {
    /// Timestamps (µs).
    pub t: &'a [i64],
    /// Column (px).
    pub x: &'a [u16],
    /// Row (px).
    pub y: &'a [u16],
    /// Polarity.
    pub p: &'a [bool],
    /// Sub-pixel offsets, one per event or none ([`EventStream::sub`]).
    pub sub: &'a [[f32; 2]],
    /// Sensor width (px).
    pub width: u16,
    /// Sensor height (px).
    pub height: u16,
}

impl<'a> Window<'a> {
    /// The events from index `start` on.
    pub fn slice_from(&self, start: usize) -> Window<'a> {
        let s = start.min(self.len());
        let sub = if self.sub.is_empty() { self.sub } else { &self.sub[s..] };
        Window { t: &self.t[s..], x: &self.x[s..], y: &self.y[s..], p: &self.p[s..], sub, width: self.width, height: self.height }
    }

    /// Number of events.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether there are no events.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// An owned copy.
    pub fn to_stream(&self) -> EventStream {
        EventStream {
            t: self.t.to_vec(),
            x: self.x.to_vec(),
            y: self.y.to_vec(),
            p: self.p.to_vec(),
            sub: self.sub.to_vec(),
            width: self.width,
            height: self.height,
        }
    }

    /// The sub-pixel offsets as the IWE's per-event offsets δ, written into `out` (reused
    /// across calls); `None` at whole pixels.
    pub fn subpixel_offsets<'o>(&self, out: &'o mut Vec<[f64; 2]>) -> Option<&'o [[f64; 2]]> {
        out.clear();
        out.extend(self.sub.iter().map(|d| [d[0] as f64, d[1] as f64]));
        (!self.sub.is_empty()).then_some(&out[..])
    }
}

/// Summary statistics of a stream (`evhandfit events info`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EventStats {
    /// Number of events.
    pub count: usize,
    /// First timestamp (µs).
    pub t_first_us: Option<i64>,
    /// Last timestamp (µs).
    pub t_last_us: Option<i64>,
    /// Duration (s).
    pub duration_s: f64,
    /// Mean rate (events/s; 0 for fewer than two distinct times).
    pub rate_ev_per_s: f64,
    /// Sensor width (px).
    pub width: u16,
    /// Sensor height (px).
    pub height: u16,
    /// ON events.
    pub on: usize,
    /// OFF events.
    pub off: usize,
    /// ON / (ON + OFF).
    pub on_fraction: f64,
}

/// Accumulates [`EventStats`] chunk by chunk (for streamed files).
#[derive(Debug, Clone, Default)]
pub struct StatsAccumulator {
    count: usize,
    on: usize,
    first: Option<i64>,
    last: Option<i64>,
    width: u16,
    height: u16,
}

impl StatsAccumulator {
    /// Adds a chunk.
    pub fn add(&mut self, w: &Window<'_>) {
        self.count += w.len();
        self.on += w.p.iter().filter(|&&p| p).count();
        if let (Some(&a), Some(&b)) = (w.t.first(), w.t.last()) {
            self.first = Some(self.first.map_or(a, |f| f.min(a)));
            self.last = Some(self.last.map_or(b, |l| l.max(b)));
        }
        self.width = w.width;
        self.height = w.height;
    }

    /// The statistics so far.
    pub fn finish(&self) -> EventStats {
        let duration_s = match (self.first, self.last) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
            _ => 0.0,
        };
        EventStats {
            count: self.count,
            t_first_us: self.first,
            t_last_us: self.last,
            duration_s,
            rate_ev_per_s: if duration_s > 0.0 { self.count as f64 / duration_s } else { 0.0 },
            width: self.width,
            height: self.height,
            on: self.on,
            off: self.count - self.on,
            on_fraction: if self.count > 0 { self.on as f64 / self.count as f64 } else { 0.0 },
        }
    }
}

/// Fixed-length windows over any chunked source, read as needed (a recording is never held
/// in memory whole): windows `[t_start + k·stride, t_start + k·stride + length)`.
pub struct Windows<S> {
    source: S,
    buffer: EventStream,
    next_t0: Option<i64>,
    length_us: i64,
    stride_us: i64,
    exhausted: bool,
}

impl<S: io::EventSource> Windows<S> {
    /// Windows of `length_us` every `stride_us` (both > 0) starting at `t_start` (default: the
    /// first event).
    pub fn new(source: S, length_us: i64, stride_us: i64, t_start: Option<i64>) -> Self {
        let (w, h) = source.sensor_size();
        Self {
            source,
            buffer: EventStream::new(w, h),
            next_t0: t_start,
            length_us: length_us.max(1),
            stride_us: stride_us.max(1),
            exhausted: false,
        }
    }

    /// Reads chunks until the buffer reaches `t`, or the source ends.
    fn fill_to(&mut self, t: i64) -> Result<(), io::EventIoError> {
        while !self.exhausted && self.buffer.t.last().is_none_or(|&last| last < t) {
            match self.source.next_chunk()? {
                Some(chunk) => self.buffer.extend_from(&chunk),
                None => self.exhausted = true,
            }
        }
        Ok(())
    }
}

impl<S: io::EventSource> Iterator for Windows<S> {
    type Item = Result<(i64, EventStream), io::EventIoError>;

    /// The next window: its start time and its events.
    fn next(&mut self) -> Option<Self::Item> {
        if self.next_t0.is_none() {
            if let Err(e) = self.fill_to(i64::MIN + 1) {
                return Some(Err(e));
            }
            self.next_t0 = Some(*self.buffer.t.first()?);
        }
        let t0 = self.next_t0?;
        let t1 = t0.saturating_add(self.length_us);
        if let Err(e) = self.fill_to(t1) {
            return Some(Err(e));
        }
        if self.exhausted && self.buffer.t.last().is_none_or(|&l| l < t0) {
            return None;
        }
        let w = self.buffer.window(t0, t1).to_stream();
        // Drop what no later window needs.
        let next = t0.saturating_add(self.stride_us);
        let keep = self.buffer.window_range(next, i64::MAX).start;
        if keep > 0 {
            let b = &mut self.buffer;
            b.t.drain(..keep);
            b.x.drain(..keep);
            b.y.drain(..keep);
            b.p.drain(..keep);
            if !b.sub.is_empty() {
                b.sub.drain(..keep);
            }
        }
        self.next_t0 = Some(next);
        Some(Ok((t0, w)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream() -> EventStream {
        EventStream::from_columns(
            vec![0, 5, 5, 10, 20, 31],
            vec![1, 2, 3, 4, 5, 6],
            vec![0, 1, 2, 3, 4, 5],
            vec![true, false, true, true, false, true],
            8,
            8,
        )
        .unwrap()
    }

    #[test]
    fn windows_are_half_open_binary_searched_ranges() {
        let s = stream();
        assert_eq!(s.window_range(5, 10), 1..3);
        assert_eq!(s.window_range(5, 11), 1..4);
        assert_eq!(s.window_range(-5, 0), 0..0);
        assert_eq!(s.window_range(32, 40), 6..6);
        assert_eq!(s.window_range(10, 5), 3..3);
        assert_eq!(s.window(0, 100).len(), 6);
    }

    #[test]
    fn invalid_columns_give_typed_errors() {
        let e = EventStream::from_columns(vec![0, 1], vec![0], vec![0, 0], vec![true, true], 4, 4).unwrap_err();
        assert!(matches!(e, EventError::LengthMismatch { t: 2, x: 1, .. }));
        let e = EventStream::from_columns(vec![3, 1], vec![0, 0], vec![0, 0], vec![true, true], 4, 4).unwrap_err();
        assert_eq!(e, EventError::NotSorted { index: 1, t: 1, previous: 3 });
        let e = EventStream::from_columns(vec![0], vec![4], vec![0], vec![true], 4, 4).unwrap_err();
        assert!(matches!(e, EventError::OutOfBounds { index: 0, x: 4, .. }));
        assert!(matches!(EventStream::from_columns(vec![], vec![], vec![], vec![], 0, 4), Err(EventError::EmptyGeometry { .. })));
    }

    #[test]
    fn streamed_windows_equal_windows_of_the_whole_stream() {
        // A source that hands out the stream in chunks of 2.
        let s = stream();
        let src = io::ChunkedStream::new(s.clone(), 2);
        let got: Vec<(i64, EventStream)> = Windows::new(src, 10, 5, None).collect::<Result<_, _>>().unwrap();
        let starts: Vec<i64> = got.iter().map(|(t, _)| *t).collect();
        assert_eq!(starts, vec![0, 5, 10, 15, 20, 25, 30]);
        for (t0, w) in &got {
            assert_eq!(*w, s.window(*t0, t0 + 10).to_stream(), "window at {t0}");
        }
    }

    /// Sub-pixel offsets stay with their events through every operation that moves, picks or
    /// drops events (a stream that starts at whole pixels gains zero offsets for its earlier
    /// events), and `validate` refuses offsets that are not one per event or not in [−½, ½].
    #[test]
    fn sub_pixel_offsets_travel_with_their_events() {
        let mut s = EventStream::new(8, 8);
        s.push(4, 1, 1, true);
        s.push_at(2, [2.25, 3.0], false);
        s.push_at(6, [4.0, 4.6], true);
        s.push(1, 5, 5, false);
        assert_eq!(s.sub, vec![[0.0; 2], [0.25, 0.0], [0.0, -0.4], [0.0; 2]]);
        assert_eq!(s.sort_stable(), 2);
        assert_eq!((s.t.clone(), s.x.clone()), (vec![1, 2, 4, 6], vec![5, 2, 1, 4]));
        assert_eq!(s.sub, vec![[0.0; 2], [0.25, 0.0], [0.0; 2], [0.0, -0.4]]);
        s.validate().unwrap();
        assert_eq!(s.window(2, 7).sub, &s.sub[1..]);
        assert_eq!(s.window(2, 7).slice_from(2).sub, &s.sub[3..]);
        assert_eq!(s.select([1, 3]).sub, vec![[0.25, 0.0], [0.0, -0.4]]);
        assert_eq!(s.window(2, 7).to_stream().sub, s.sub[1..].to_vec());
        let mut whole = EventStream::new(8, 8);
        whole.push(0, 0, 0, true);
        whole.extend_from(&s);
        assert_eq!(whole.sub.len(), 5);
        assert_eq!(whole.sub[2], [0.25, 0.0]);
        whole.extend_from(&EventStream::from_columns(vec![9], vec![1], vec![1], vec![true], 8, 8).unwrap());
        assert_eq!(whole.sub.len(), 6);
        whole.validate().unwrap();
        // Streamed windows (the buffer drops what no later window needs).
        let got: Vec<(i64, EventStream)> =
            Windows::new(io::ChunkedStream::new(whole.clone(), 2), 3, 2, None).collect::<Result<_, _>>().unwrap();
        for (t0, w) in &got {
            assert_eq!(*w, whole.window(*t0, t0 + 3).to_stream(), "window at {t0}");
        }
        let mut bad = s.clone();
        bad.sub.pop();
        assert!(matches!(bad.validate(), Err(EventError::BadSubPixel { .. })));
        bad = s.clone();
        bad.sub[0] = [0.7, 0.0];
        assert!(matches!(bad.validate(), Err(EventError::BadSubPixel { .. })));
    }

    #[test]
    fn stats_count_polarities_and_rate() {
        let mut acc = StatsAccumulator::default();
        acc.add(&stream().as_window());
        let st = acc.finish();
        assert_eq!((st.count, st.on, st.off), (6, 4, 2));
        assert!((st.duration_s - 31e-6).abs() < 1e-15);
        assert!((st.rate_ev_per_s - 6.0 / 31e-6).abs() < 1e-6);
    }
}
