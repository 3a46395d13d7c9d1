//! The built-in hand's surface: tubes of elliptical rings along the palm, the four fingers and
//! the thumb, joined by ring splits, so that the whole surface is one open disk whose boundary
//! is the wrist ring.
//!
//! - A *ring* is a closed loop of vertices ordered right-handed about its tube's direction
//!   (side = up × d, angle from side towards up), so a strip between two rings has outward
//!   triangles (a_i, a_{i+1}, b_j) and (a_i, b_{j+1}, b_j).
//! - Rings of different sizes are joined by a greedy loft on normalised arc length.
//! - A *split*: a ring whose vertices are shared by child loops; two adjacent children share a
//!   chord edge (the web between two fingers, or between thumb and palm), used once by each.
//! - Fingertips are closed by a fan to one pole vertex (the fingertip keypoint).
//!
//! Counts: palm rings 16 (wrist, open) + 20 + 28 (thumb split) + 36 + 43 + 42 (knuckles, the
//! four finger base loops); four fingers of 10 rings × 12 + a pole; a thumb of 9 × 12 + a pole:
//! V = 778. A disk with a 16-vertex boundary has F = 2V − 2 − 16 = 1538: MANO's sizes.

use nalgebra::Vector3;

use crate::model::NUM_JOINTS;

/// Vertices per finger/thumb ring.
pub const FINGER_RING: usize = 12;
/// Palm ring sizes from the wrist (open boundary) to the ring before the knuckles.
pub const PALM_RINGS: [usize; 5] = [16, 20, 28, 36, 43];
/// Index of the palm ring the thumb leaves from.
const THUMB_SPLIT_RING: usize = 2;
/// Normalised palm positions t (0 = wrist, 1 = knuckle line) of the palm rings.
const PALM_T: [f64; 5] = [0.0, 0.12, 0.26, 0.55, 0.8];

/// The chains: MANO joints (proximal, middle, distal) of index, middle, pinky, ring, thumb.
pub const CHAINS: [[usize; 3]; 5] = [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12], [13, 14, 15]];
/// Chain number of the thumb in [`CHAINS`].
pub const THUMB: usize = 4;
/// Radial → ulnar order of the four fingers (chain numbers): index, middle, ring, pinky.
const FINGERS_RADIAL_TO_ULNAR: [usize; 4] = [0, 1, 3, 2];
/// Fingertip length beyond the distal joint (m), per chain.
const TIP_LENGTH_M: [f64; 5] = [0.0215, 0.0235, 0.0190, 0.0225, 0.0225];
/// Proximal half-width and half-thickness (m) of each chain's rings.
const CHAIN_RADII_M: [[f64; 2]; 5] = [[0.0092, 0.0082], [0.0096, 0.0085], [0.0075, 0.0069], [0.0089, 0.0080], [0.0118, 0.0102]];
/// Ring stations of a finger, as (segment, fraction): segment 0 = proximal phalanx, 1 = middle,
/// 2 = distal incl. tip. Joint stations (fraction 1.0 of segments 0, 1) are where the PIP and
/// DIP rings sit, centred exactly on the joints.
const FINGER_STATIONS: [(usize, f64); 10] =
    [(0, 0.3), (0, 0.6), (0, 0.85), (0, 1.0), (1, 0.4), (1, 0.75), (1, 1.0), (2, 0.35), (2, 0.65), (2, 0.88)];
const THUMB_STATIONS: [(usize, f64); 9] = [(0, 0.35), (0, 0.7), (0, 1.0), (1, 0.5), (1, 1.0), (2, 0.3), (2, 0.55), (2, 0.75), (2, 0.9)];
/// Fraction of the tip segment where the rounded cap begins.
const CAP_START: f64 = 0.4;

/// What a vertex belongs to, for weights and shape modes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Part {
    /// A palm ring at normalised position t (0 wrist … 1 knuckles).
    Palm {
        /// Palm position.
        t: f64,
    },
    /// A finger base loop vertex at the knuckles (or thumb base loop), shared by `chains`.
    Base {
        /// Chain numbers (one, or two for a web vertex).
        chains: [Option<usize>; 2],
    },
    /// A ring of a chain at arc length `s` (m) from its proximal joint.
    Chain {
        /// Chain number.
        chain: usize,
        /// Arc length along the chain.
        s: f64,
    },
}

/// One vertex with its construction metadata.
#[derive(Debug, Clone, Copy)]
pub struct VertexInfo {
    /// Rest position (m).
    pub pos: Vector3<f64>,
    /// Centre of its ring (m).
    pub center: Vector3<f64>,
    /// What it belongs to.
    pub part: Part,
}

/// The surface and what the rest of the builder needs to know about it.
#[derive(Debug, Clone)]
pub struct Surface {
    /// Vertices.
    pub verts: Vec<VertexInfo>,
    /// Outward triangles.
    pub faces: Vec<[u32; 3]>,
    /// Vertex ids of each palm ring.
    pub palm_rings: Vec<Vec<usize>>,
    /// Base loop of each chain (its first 12-vertex loop, shared with the palm).
    pub base_loops: [Vec<usize>; 5],
    /// Rings of each chain, proximal to distal (base loop excluded).
    pub chain_rings: [Vec<Vec<usize>>; 5],
    /// Fingertip pole vertex of each chain.
    pub poles: [usize; 5],
    /// Chain lengths (proximal, middle, tip) in m.
    pub lengths: [[f64; 3]; 5],
}

struct Builder {
    verts: Vec<VertexInfo>,
    faces: Vec<[u32; 3]>,
}

impl Builder {
    fn add(&mut self, pos: Vector3<f64>, center: Vector3<f64>, part: Part) -> usize {
        self.verts.push(VertexInfo { pos, center, part });
        self.verts.len() - 1
    }

    fn tri(&mut self, a: usize, b: usize, c: usize) {
        self.faces.push([a as u32, b as u32, c as u32]);
    }

    /// Normalised cumulative arc length of a closed loop, starting at 0 at its first vertex.
    fn arc(&self, ring: &[usize]) -> Vec<f64> {
        let p = |i: usize| self.verts[ring[i % ring.len()]].pos;
        let mut acc = vec![0.0];
        for i in 1..ring.len() {
            let last = acc[i - 1];
            acc.push(last + (p(i) - p(i - 1)).norm());
        }
        let total = acc[ring.len() - 1] + (p(0) - p(ring.len() - 1)).norm();
        acc.iter().map(|a| a / total).collect()
    }

    /// Strip between loop `a` (proximal) and loop `b` (distal), both ordered right-handed about
    /// the tube direction, starting at roughly corresponding vertices.
    fn loft(&mut self, a: &[usize], b: &[usize]) {
        let (sa, sb) = (self.arc(a), self.arc(b));
        let (na, nb) = (a.len(), b.len());
        let (mut i, mut j) = (0, 0);
        while i < na || j < nb {
            let next_a = if i + 1 < na { sa[i + 1] } else { 1.0 };
            let next_b = if j + 1 < nb { sb[j + 1] } else { 1.0 };
            if j == nb || (i < na && next_a <= next_b) {
                self.tri(a[i % na], a[(i + 1) % na], b[j % nb]);
                i += 1;
            } else {
                self.tri(a[i % na], b[(j + 1) % nb], b[j % nb]);
                j += 1;
            }
        }
    }

    fn cap(&mut self, ring: &[usize], pole: usize) {
        for i in 0..ring.len() {
            self.tri(ring[i], ring[(i + 1) % ring.len()], pole);
        }
    }
}

/// Point, unit tangent and arc length along a chain polyline at (segment, fraction).
struct Chain {
    pts: [Vector3<f64>; 4],
    len: [f64; 3],
}

impl Chain {
    fn new(joints: &[[f64; 3]; NUM_JOINTS], c: usize) -> Self {
        let [a, b, d] = CHAINS[c].map(|j| Vector3::from(joints[j]));
        let tip = d + (d - b).normalize() * TIP_LENGTH_M[c];
        let pts = [a, b, d, tip];
        let len = [(b - a).norm(), (d - b).norm(), TIP_LENGTH_M[c]];
        Chain { pts, len }
    }

    fn dir(&self, seg: usize) -> Vector3<f64> {
        (self.pts[seg + 1] - self.pts[seg]).normalize()
    }

    /// (centre, tangent, arc length). At a joint the tangent is the mean of its two bones.
    fn at(&self, seg: usize, frac: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
        let c = self.pts[seg] + (self.pts[seg + 1] - self.pts[seg]) * frac;
        let mut d = self.dir(seg);
        if frac >= 1.0 && seg < 2 {
            d = (d + self.dir(seg + 1)).normalize();
        }
        let s = self.len[..seg].iter().sum::<f64>() + frac * self.len[seg];
        (c, d, s)
    }

    fn total(&self) -> f64 {
        self.len.iter().sum()
    }
}

/// Ring frame: side = up × d, up = +y made orthogonal to d (the dorsal direction at rest).
fn frame(d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let y = Vector3::y();
    let up = (y - d * d.dot(&y)).normalize();
    (up.cross(d), up)
}

/// Angle of the k-th of n vertices of a finger ring (half-step offset: the two vertices on each
/// side at ±15° form the web chords).
fn ring_angle(k: usize, n: usize) -> f64 {
    std::f64::consts::TAU * (k as f64 + 0.5) / n as f64
}

/// x of the knuckle line (MCP joints of index, middle, ring, pinky) at lateral position z,
/// linearly interpolated, a little proximal of the joints.
fn knuckle_x(joints: &[[f64; 3]; NUM_JOINTS], z: f64) -> f64 {
    let pts: Vec<[f64; 2]> = FINGERS_RADIAL_TO_ULNAR.iter().map(|&c| joints[CHAINS[c][0]]).map(|j| [j[2], j[0]]).collect();
    // pts are ordered by decreasing z (radial → ulnar).
    let x = if z >= pts[0][0] {
        pts[0][1]
    } else if z <= pts[3][0] {
        pts[3][1]
    } else {
        let i = (0..3).find(|&i| z <= pts[i][0] && z >= pts[i + 1][0]).unwrap_or(0);
        let f = (pts[i][0] - z) / (pts[i][0] - pts[i + 1][0]);
        pts[i][1] + f * (pts[i + 1][1] - pts[i][1])
    };
    x + 0.004
}

/// Palm cross-section at normalised position t: centre (y, z), half-width (z), half-thickness (y).
fn palm_section(joints: &[[f64; 3]; NUM_JOINTS], t: f64) -> (f64, f64, f64, f64) {
    let w = joints[0];
    let lerp = |a: f64, b: f64| a + (b - a) * t;
    // The thenar eminence makes the radial-palmar side fuller in the middle of the palm.
    (lerp(w[1], 0.0035), lerp(w[2], -0.0045), lerp(0.0255, 0.0425), lerp(0.0110, 0.0128) + 0.0015 * (std::f64::consts::PI * t).sin())
}

/// Builds the surface on a rest skeleton (MANO native joint order, metres).
pub fn build(joints: &[[f64; 3]; NUM_JOINTS]) -> Surface {
    let mut b = Builder { verts: Vec::new(), faces: Vec::new() };
    let chains: Vec<Chain> = (0..5).map(|c| Chain::new(joints, c)).collect();

    // --- palm rings (wrist → knuckles), angle 0 = radial (+z), π/2 = dorsal (+y).
    let mut palm_rings: Vec<Vec<usize>> = Vec::new();
    for (r, (&n, &t)) in PALM_RINGS.iter().zip(&PALM_T).enumerate() {
        let (cy, cz, hw, hh) = palm_section(joints, t);
        // The thumb ring starts 70° palmar of radial, so its thumb arc is vertices 0..12.
        let start = if r == THUMB_SPLIT_RING { -70f64.to_radians() } else { 0.0 };
        let x_wrist = joints[0][0];
        let ring: Vec<usize> = (0..n)
            .map(|k| {
                let phi = start + std::f64::consts::TAU * k as f64 / n as f64;
                let z = cz + hw * phi.cos();
                let y = cy + hh * phi.sin();
                let x = x_wrist + (knuckle_x(joints, z) - x_wrist) * t;
                let x_mid = x_wrist + (knuckle_x(joints, cz) - x_wrist) * t;
                b.add(Vector3::new(x, y, z), Vector3::new(x_mid, cy, cz), Part::Palm { t })
            })
            .collect();
        palm_rings.push(ring);
    }
    // Thumb-index web: the chord ends of the split ring move distally to the web.
    let split = palm_rings[THUMB_SPLIT_RING].clone();
    let thumb_arc = FINGER_RING; // vertices 0..12 of the split ring
    let (web_p, web_d) = (split[0], split[thumb_arc - 1]);
    b.verts[web_p].pos = Vector3::new(0.0535, -0.0105, 0.0335);
    b.verts[web_d].pos = Vector3::new(0.0525, 0.0050, 0.0365);
    for v in [web_p, web_d] {
        b.verts[v].part = Part::Base { chains: [Some(THUMB), None] };
    }

    // --- knuckle ring: the four finger base loops (12 each, sharing web vertices).
    let mut base_loops: [Vec<usize>; 5] = Default::default();
    let mut prev_ulnar: Option<(usize, usize)> = None; // (dorsal web, palmar web) of the radial neighbour
    for (slot, &c) in FINGERS_RADIAL_TO_ULNAR.iter().enumerate() {
        let (center, d, _) = chains[c].at(0, 0.0);
        let (side, up) = frame(&d);
        let next = FINGERS_RADIAL_TO_ULNAR.get(slot + 1).map(|&g| Vector3::from(joints[CHAINS[g][0]]));
        let prev = slot.checked_sub(1).map(|s| Vector3::from(joints[CHAINS[FINGERS_RADIAL_TO_ULNAR[s]][0]]));
        let half_w = |other: Option<Vector3<f64>>| other.map_or(CHAIN_RADII_M[c][0] * 1.25, |o| 0.5 * (o - center).norm());
        let (w_rad, w_uln, h) = (half_w(prev), half_w(next), 0.0118);
        let mut loop_ids = vec![usize::MAX; FINGER_RING];
        for (k, id) in loop_ids.iter_mut().enumerate() {
            let phi = ring_angle(k, FINGER_RING);
            let w = if phi.cos() >= 0.0 { w_rad } else { w_uln };
            let pos = center + side * (w * phi.cos()) + up * (h * phi.sin());
            let shared = match (k, prev_ulnar) {
                (0, Some((wd, _))) => Some(wd),
                (k, Some((_, wp))) if k == FINGER_RING - 1 => Some(wp),
                _ => None,
            };
            *id = match shared {
                Some(v) => {
                    b.verts[v].part = Part::Base { chains: [b.base_chain(v), Some(c)] };
                    v
                }
                None => b.add(pos, center, Part::Base { chains: [Some(c), None] }),
            };
        }
        // Web vertices of this finger's ulnar side: angles 165° (k = 5) and 195° (k = 6).
        prev_ulnar = Some((loop_ids[FINGER_RING / 2 - 1], loop_ids[FINGER_RING / 2]));
        base_loops[c] = loop_ids;
    }
    // Knuckle ring in palm order: dorsal side radial → ulnar, then palmar side ulnar → radial.
    let mut knuckles: Vec<usize> = Vec::new();
    let push = |ring: &mut Vec<usize>, v: usize| {
        if !ring.contains(&v) {
            ring.push(v);
        }
    };
    for &c in &FINGERS_RADIAL_TO_ULNAR {
        for &v in &base_loops[c][0..FINGER_RING / 2] {
            push(&mut knuckles, v);
        }
    }
    let pinky = FINGERS_RADIAL_TO_ULNAR[3];
    push(&mut knuckles, base_loops[pinky][FINGER_RING / 2]);
    for &c in FINGERS_RADIAL_TO_ULNAR.iter().rev() {
        for &v in &base_loops[c][FINGER_RING / 2..] {
            push(&mut knuckles, v);
        }
    }

    // --- palm strips.
    for r in 0..PALM_RINGS.len() - 1 {
        let (lo, hi) = (palm_rings[r].clone(), palm_rings[r + 1].clone());
        if r == THUMB_SPLIT_RING {
            // Continuation loop: chord (web_d → … → web_p) closes the palm around the thumb.
            let cont: Vec<usize> = lo[thumb_arc - 1..].iter().copied().chain(std::iter::once(lo[0])).collect();
            b.loft(&cont, &rotate_to_nearest(&b, &hi, lo[thumb_arc - 1]));
        } else {
            b.loft(&lo, &hi);
        }
    }
    let last = palm_rings[PALM_RINGS.len() - 1].clone();
    let knuckles = rotate_to_nearest(&b, &knuckles, last[0]);
    b.loft(&last, &knuckles);
    base_loops[THUMB] = split[..thumb_arc].to_vec();

    // --- chains: rings along the bones, then the tip cap.
    let mut chain_rings: [Vec<Vec<usize>>; 5] = Default::default();
    let mut poles = [0usize; 5];
    for c in 0..5 {
        let ch = &chains[c];
        let stations: &[(usize, f64)] = if c == THUMB { &THUMB_STATIONS } else { &FINGER_STATIONS };
        let mut prev = base_loops[c].clone();
        // Ring vertex 0 sits in the direction of base-loop vertex 0 (for the thumb, whose base
        // loop is irregular, measured in its first ring's plane); the loft then follows arc length.
        let phase = if c == THUMB {
            let (c0, d0, _) = ch.at(stations[0].0, stations[0].1);
            let (side, up) = frame(&d0);
            let o = b.verts[prev[0]].pos - c0;
            o.dot(&up).atan2(o.dot(&side))
        } else {
            ring_angle(0, FINGER_RING)
        };
        let total = ch.total();
        for &(seg, frac) in stations {
            let (center, d, s) = ch.at(seg, frac);
            let (side, up) = frame(&d);
            let taper = 1.0 - 0.2 * s / total;
            let joint_bulge = if frac >= 1.0 { 1.04 } else { 1.0 };
            let cap = if seg == 2 && frac > CAP_START { (1.0 - ((frac - CAP_START) / (1.0 - CAP_START)).powi(2)).sqrt() } else { 1.0 };
            let [rw, rh] = CHAIN_RADII_M[c].map(|x| x * taper * joint_bulge * cap);
            let ring: Vec<usize> = (0..FINGER_RING)
                .map(|k| {
                    let phi = phase + std::f64::consts::TAU * k as f64 / FINGER_RING as f64;
                    let pos = center + side * (rw * phi.cos()) + up * (rh * phi.sin());
                    b.add(pos, center, Part::Chain { chain: c, s })
                })
                .collect();
            b.loft(&prev, &ring);
            prev = ring.clone();
            chain_rings[c].push(ring);
        }
        let tip = ch.pts[3];
        // The pole sits slightly palmar of the axis end, where a fingertip's pad is.
        let (_, up) = frame(&ch.dir(2));
        let pole = b.add(tip - up * 0.0015, tip, Part::Chain { chain: c, s: total });
        b.cap(&prev, pole);
        poles[c] = pole;
    }
    let lengths = std::array::from_fn(|c| chains[c].len);
    Surface { verts: b.verts, faces: b.faces, palm_rings, base_loops, chain_rings, poles, lengths }
}

impl Builder {
    fn base_chain(&self, v: usize) -> Option<usize> {
        match self.verts[v].part {
            Part::Base { chains } => chains[0],
            _ => None,
        }
    }
}

/// The ring rotated so that it starts at its vertex nearest to vertex `anchor`.
fn rotate_to_nearest(b: &Builder, ring: &[usize], anchor: usize) -> Vec<usize> {
    let p = b.verts[anchor].pos;
    let start =
        (0..ring.len()).min_by(|&i, &j| (b.verts[ring[i]].pos - p).norm().total_cmp(&(b.verts[ring[j]].pos - p).norm())).unwrap_or(0);
    ring[start..].iter().chain(&ring[..start]).copied().collect()
}
