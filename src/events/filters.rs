//! Noise filters and subsampling.
//!
//! - Background activity (Delbruck 2008, the filter of jAER/DV "BackgroundActivityFilter"): an
//!   event is kept when one of its 8 neighbours fired within `support_us` before it — real edges
//!   excite neighbouring pixels together, shot noise does not.
//! - Hot pixels: pixels whose event count exceeds `factor` × the mean count of the active pixels
//!   (and `min_count`) are removed entirely, as DV's hot-pixel filter does after calibration.
//! - Capped uniform subsampling (the reference code caps a window at 10 000 events): a seeded
//!   uniform choice of `cap` events, time order kept.

use rand::SeedableRng;

use super::{EventStream, Window};
use crate::ascending::for_each_ascending_unique;

/// Background-activity filter settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BackgroundActivity {
    /// Time within which a neighbour must have fired (µs). DV's default is 2 ms.
    pub support_us: i64,
}

impl Default for BackgroundActivity {
    fn default() -> Self {
        Self { support_us: 2000 }
    }
}

impl BackgroundActivity {
    /// The events supported by a recent neighbour (order kept).
    pub fn apply(&self, s: &EventStream) -> EventStream {
        let (w, h) = (s.width as usize, s.height as usize);
        // Last time each pixel fired; padded by one pixel so neighbours need no bounds checks.
        let pw = w + 2;
        let mut last = vec![i64::MIN / 2; pw * (h + 2)];
        let mut out = EventStream::new(s.width, s.height);
        for i in 0..s.len() {
            let (x, y, t) = (s.x[i] as usize + 1, s.y[i] as usize + 1, s.t[i]);
            let c = y * pw + x;
            let supported = [c - pw - 1, c - pw, c - pw + 1, c - 1, c + 1, c + pw - 1, c + pw, c + pw + 1]
                .iter()
                .any(|&k| t - last[k] <= self.support_us);
            last[c] = t;
            if supported {
                out.push_sub(t, s.x[i], s.y[i], s.p[i], s.sub.get(i).copied().unwrap_or_default());
            }
        }
        out
    }
}

/// Hot-pixel filter settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HotPixels {
    /// A pixel is hot above this multiple of the mean count of the active pixels.
    pub factor: f64,
    /// … and above this many events.
    pub min_count: u32,
}

impl Default for HotPixels {
    fn default() -> Self {
        Self { factor: 20.0, min_count: 20 }
    }
}

impl HotPixels {
    /// The hot pixels of a stream, as row-major indices y·W + x, ascending.
    pub fn find(&self, s: &EventStream) -> Vec<usize> {
        let mut count = vec![0u32; s.width as usize * s.height as usize];
        for i in 0..s.len() {
            count[s.y[i] as usize * s.width as usize + s.x[i] as usize] += 1;
        }
        let active = count.iter().filter(|&&c| c > 0).count();
        if active == 0 {
            return vec![];
        }
        let mean = s.len() as f64 / active as f64;
        let limit = (self.factor * mean).max(self.min_count as f64);
        (0..count.len()).filter(|&k| count[k] as f64 > limit).collect()
    }

    /// The stream without the events of its hot pixels.
    pub fn apply(&self, s: &EventStream) -> EventStream {
        let hot = self.find(s);
        let mut is_hot = vec![false; s.width as usize * s.height as usize];
        for k in hot {
            is_hot[k] = true;
        }
        s.select((0..s.len()).filter(|&i| !is_hot[s.y[i] as usize * s.width as usize + s.x[i] as usize]))
    }
}

/// At most `cap` events chosen uniformly at random (seeded), in time order. The whole stream
/// when it has no more than `cap`.
pub fn subsample(s: &EventStream, cap: usize, seed: u64) -> EventStream {
    subsample_window(&s.as_window(), cap, seed)
}

/// [`subsample`] of a borrowed window: only the chosen events are copied.
pub fn subsample_window(w: &Window<'_>, cap: usize, seed: u64) -> EventStream {
    if w.len() <= cap {
        return w.to_stream();
    }
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut idx = Vec::with_capacity(cap);
    for_each_ascending_unique(rand::seq::index::sample(&mut rng, w.len(), cap), w.len(), |i| idx.push(i));
    EventStream {
        t: idx.iter().map(|&i| w.t[i]).collect(),
        x: idx.iter().map(|&i| w.x[i]).collect(),
        y: idx.iter().map(|&i| w.y[i]).collect(),
        p: idx.iter().map(|&i| w.p[i]).collect(),
        sub: if w.sub.is_empty() { vec![] } else { idx.iter().map(|&i| w.sub[i]).collect() },
        width: w.width,
        height: w.height,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// A moving vertical edge (neighbours fire together) plus uniform shot noise: the filter
    /// keeps most of the edge and removes most of the noise.
    #[test]
    fn background_activity_keeps_edges_and_drops_isolated_noise() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut ev: Vec<(i64, u16, u16, bool, bool)> = vec![]; // (t, x, y, p, is_signal)
        for step in 0..100i64 {
            let x = 20 + step as u16;
            for y in 40..80u16 {
                ev.push((step * 1000 + (y as i64 % 7) * 10, x, y, true, true));
            }
        }
        for _ in 0..2000 {
            ev.push((rng.random_range(0..100_000), rng.random_range(0..346), rng.random_range(0..260), rng.random(), false));
        }
        ev.sort_by_key(|e| e.0);
        let mut s = EventStream::new(346, 260);
        for e in &ev {
            s.push(e.0, e.1, e.2, e.3);
        }
        let f = BackgroundActivity::default().apply(&s);
        let signal_kept = f.t.iter().zip(&f.x).zip(&f.y).filter(|((_, &x), &y)| (40..80).contains(&y) && (20..120).contains(&x)).count();
        let noise_kept = f.len() - signal_kept;
        assert!(signal_kept as f64 > 0.95 * 4000.0, "signal kept {signal_kept} of 4000");
        assert!((noise_kept as f64) < 0.1 * 2000.0, "noise kept {noise_kept} of 2000");
    }

    #[test]
    fn hot_pixels_are_found_and_removed() {
        let mut s = EventStream::new(10, 10);
        for t in 0..1000 {
            s.push(t, 3, 4, t % 2 == 0); // hot
            if t % 50 == 0 {
                s.push(t, (t / 50 % 10) as u16, (t / 500) as u16, true);
            }
        }
        let hp = HotPixels::default();
        assert_eq!(hp.find(&s), vec![4 * 10 + 3]);
        let f = hp.apply(&s);
        assert_eq!(f.len(), 20);
        assert!(f.x.iter().zip(&f.y).all(|(&x, &y)| (x, y) != (3, 4)));
    }

    #[test]
    fn subsampling_is_seeded_sorted_and_capped() {
        let mut s = EventStream::new(4, 4);
        for t in 0..1000 {
            s.push(t, (t % 4) as u16, (t / 4 % 4) as u16, t % 3 == 0);
        }
        let a = subsample(&s, 100, 7);
        assert_eq!(a.len(), 100);
        assert!(a.t.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(a, subsample(&s, 100, 7));
        assert_ne!(a, subsample(&s, 100, 8));
        assert_eq!(subsample(&s, 5000, 7), s);
    }
}
