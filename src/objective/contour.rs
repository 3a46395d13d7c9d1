//! The occluding-contour term: absolute evidence of where the hand is at t₁, from the window's
//! latest events alone (no warp, so it does not depend on φ₀ or on the motion).
//!
//! Edge map E: the pixels of the events in the latest `recent` share of the window's span (each
//! at its position rounded to a pixel). D: E's Euclidean distance transform, capped at
//! `cap_px`. Contour C(φ₁): the visible vertices (not occluded, n̂·X̂ < 0.1, as the edge term's)
//! that graze the view ray, n̂·X̂ > −`cos_max`, and lie on the silhouette (2.5 px along the
//! image of their normal is off the hand's raster). Both directions, with the Cauchy kernel
//! ρ(s) = τ² ln(1 + s/τ²) on squared distances:
//!
//! L = (1/|C|) Σ_{j∈C} ρ(D(π₁(v_j))²) + w_d (1/|P|) Σ_{(e, j)∈P} ρ(‖π₁(v_j) − e‖²),
//!
//! P pairing each edge pixel e off the silhouette and within `reach_px` of the projected contour
//! with its nearest contour vertex (the events the silhouette does not explain; edges inside it
//! are the hand's own creases and shading). The contour and the pairs are frozen within one evaluation, so the gradient
//! flows through π₁(v) alone: ∂L/∂φ₀ = 0, and
//! ∂L/∂π₁(v_j) = (2/|C|) ρ′ D ∇D for the model→data part, (2 w_d/|P|) ρ′ (π₁(v_j) − e) for the
//! data→model part, ρ′(s) = 1 / (1 + s/τ²).

use hand_model::{HandJacobian, HandModel, HandOutput, HandParams, NUM_PARAMS};

use super::edge::{projection_rows, visible, DepthAt};
use super::Term;
use crate::camera::Camera;
use crate::events::Window;
use crate::raster::{DistanceMap, Raster};

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContourConfig {
    /// The latest share of the window's span whose events make the edge map (0.1: with 0.25
    /// or more the edges lag t₁ and the best fit along the motion falls short of it).
    pub recent: f64,
    /// τ of the Cauchy kernel (px).
    pub tau_px: f64,
    /// The distance transform's cap (px).
    pub cap_px: f64,
    /// A visible vertex is on the contour when n̂·X̂ > −cos_max.
    pub cos_max: f64,
    /// Edge pixels farther than this from every contour vertex are not paired (px).
    pub reach_px: f64,
    /// w_d, the weight of the data→model direction (0 by default: on simulated windows the
    /// events off the silhouette are mostly background the hand uncovered, and with them the
    /// truth beats fewer of its neighbours; docs/RESULTS.md).
    pub data_weight: f64,
}

impl Default for ContourConfig {
    fn default() -> Self {
        Self { recent: 0.1, tau_px: 3.0, cap_px: 30.0, cos_max: 0.3, reach_px: 12.0, data_weight: 0.0 }
    }
}

/// The edge evidence of one window: its edge pixels and their distance transform.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EdgeMap {
    /// D.
    pub distance: DistanceMap,
    /// The edge pixels (x, y), row-major order.
    pub edges: Vec<[f64; 2]>,
}

impl EdgeMap {
    /// The edge map of the events of `w` at or after t₁ − recent·(t₁ − t₀).
    pub fn of_window(w: &Window<'_>, (t0, t1): (i64, i64), cfg: &ContourConfig) -> Self {
        let (width, height) = (w.width as usize, w.height as usize);
        let from = t1 - ((t1 - t0) as f64 * cfg.recent.clamp(0.0, 1.0)).round() as i64;
        let start = w.t.partition_point(|&t| t < from);
        let mut pixels: Vec<u32> = (start..w.len())
            .filter_map(|i| {
                let d = w.sub.get(i).map_or([0.0, 0.0], |d| [d[0] as f64, d[1] as f64]);
                let (x, y) = ((w.x[i] as f64 + d[0]).round(), (w.y[i] as f64 + d[1]).round());
                (x >= 0.0 && y >= 0.0 && x < width as f64 && y < height as f64).then(|| (y as usize * width + x as usize) as u32)
            })
            .collect();
        pixels.sort_unstable();
        pixels.dedup();
        let edges = pixels.iter().map(|&p| [(p as usize % width) as f64, (p as usize / width) as f64]).collect();
        Self { distance: DistanceMap::of_pixels(width, height, pixels, cfg.cap_px), edges }
    }
}

/// The frozen choices of one evaluation: the contour vertices and the data→model pairs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContourPairs {
    /// C: contour vertex ids.
    pub contour: Vec<usize>,
    /// P: (vertex, edge pixel).
    pub data: Vec<(usize, [f64; 2])>,
}

impl ContourPairs {
    /// |C| + |P|.
    pub fn len(&self) -> usize {
        self.contour.len() + self.data.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The outer contour of the mesh `out1` (its vertex `normals`, its front-face `raster`) and
/// the data→model pairs with the edges of `map` that lie off the silhouette.
pub fn contour_pairs(
    cam: &Camera,
    out1: &HandOutput,
    normals: &[[f64; 3]],
    raster: &Raster,
    map: &EdgeMap,
    cfg: &ContourConfig,
) -> ContourPairs {
    let vis = visible(cam, out1, normals, &DepthAt::Raster(raster));
    let (w, h) = (cam.width as f64, cam.height as f64);
    let off_hand = |q: [f64; 2]| {
        let (x, y) = (q[0].round(), q[1].round());
        x < 0.0 || y < 0.0 || x >= w || y >= h || raster.at(x as usize, y as usize).is_none()
    };
    let contour: Vec<usize> = (0..out1.vertices.len())
        .filter(|&j| {
            let (x, n) = (&out1.vertices[j], &normals[j]);
            let dot = n[0] * x[0] + n[1] * x[1] + n[2] * x[2];
            let norm = ((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2])).sqrt();
            if !vis[j] || norm <= 0.0 || dot <= -cfg.cos_max * norm {
                return false;
            }
            // On the silhouette: `OUTSIDE_PX` along the image of the normal is off the hand.
            let (p, jac) = cam.pinhole_project_with_jacobian(x);
            let d = [0, 1].map(|r| jac[r][0] * n[0] + jac[r][1] * n[1] + jac[r][2] * n[2]);
            let len = d[0].hypot(d[1]);
            len > 0.0 && off_hand([p[0] + OUTSIDE_PX * d[0] / len, p[1] + OUTSIDE_PX * d[1] / len])
        })
        .collect();
    let proj: Vec<[f64; 2]> = contour.iter().map(|&j| cam.pinhole_project(&out1.vertices[j])).collect();
    let mut data = vec![];
    if !proj.is_empty() && cfg.data_weight != 0.0 {
        let r = cfg.reach_px;
        let (lo, hi) = proj.iter().fold(([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]), |(lo, hi), p| {
            ([lo[0].min(p[0]), lo[1].min(p[1])], [hi[0].max(p[0]), hi[1].max(p[1])])
        });
        for e in &map.edges {
            if e[0] < lo[0] - r || e[0] > hi[0] + r || e[1] < lo[1] - r || e[1] > hi[1] + r || !off_hand(*e) {
                continue;
            }
            let (mut best, mut bd) = (usize::MAX, r * r);
            for (k, p) in proj.iter().enumerate() {
                let d = (p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2);
                if d < bd {
                    (best, bd) = (k, d);
                }
            }
            if best != usize::MAX {
                data.push((contour[best], *e));
            }
        }
    }
    ContourPairs { contour, data }
}

/// How far along the image of its normal a silhouette vertex's neighbour is off the hand (px).
const OUTSIDE_PX: f64 = 2.5;

/// ρ(s) = τ² ln(1 + s/τ²) and ρ′(s).
#[inline]
fn cauchy(s: f64, tau: f64) -> (f64, f64) {
    let t2 = tau * tau;
    (t2 * (s / t2).ln_1p(), 1.0 / (1.0 + s / t2))
}

/// The two parts' normalisers 1/|C| and w_d/|P| (0 for an empty part).
fn normalisers(pairs: &ContourPairs, cfg: &ContourConfig) -> (f64, f64) {
    let inv = |n: usize| if n == 0 { 0.0 } else { 1.0 / n as f64 };
    (inv(pairs.contour.len()), cfg.data_weight * inv(pairs.data.len()))
}

/// L for the frozen `pairs` at φ₁ (its forward pass `out1`), and ∂L/∂φ₁.
pub fn contour_loss_from(
    model: &HandModel,
    cam: &Camera,
    (out1, p1): (&HandOutput, &HandParams),
    pairs: &ContourPairs,
    map: &EdgeMap,
    cfg: &ContourConfig,
) -> Term {
    if pairs.is_empty() {
        return Term::of_phi1(0.0, [0.0; NUM_PARAMS]);
    }
    let (wc, wd) = normalisers(pairs, cfg);
    let mut gx = vec![[0.0f64; 3]; out1.vertices.len()];
    let mut loss = 0.0;
    let push = |j: usize, dl: [f64; 2], gx: &mut Vec<[f64; 3]>| {
        let (_, jac) = cam.pinhole_project_with_jacobian(&out1.vertices[j]);
        for a in 0..3 {
            gx[j][a] += dl[0] * jac[0][a] + dl[1] * jac[1][a];
        }
    };
    for &j in &pairs.contour {
        let p = cam.pinhole_project(&out1.vertices[j]);
        let (d, grad) = map.distance.sample(p[0], p[1]);
        let (r, dr) = cauchy(d * d, cfg.tau_px);
        loss += wc * r;
        push(j, [wc * dr * 2.0 * d * grad[0], wc * dr * 2.0 * d * grad[1]], &mut gx);
    }
    for &(j, e) in &pairs.data {
        let p = cam.pinhole_project(&out1.vertices[j]);
        let d = [p[0] - e[0], p[1] - e[1]];
        let (r, dr) = cauchy(d[0] * d[0] + d[1] * d[1], cfg.tau_px);
        loss += wd * r;
        push(j, [wd * dr * 2.0 * d[0], wd * dr * 2.0 * d[1]], &mut gx);
    }
    Term::of_phi1(loss, model.vertex_vjp_at(out1, p1, &gx))
}

/// The Gauss–Newton rows of L at φ₁ (pairs frozen, ρ″ dropped, the iteratively reweighted form):
/// ∂²L/∂φ₁² ≈ 2 Σ rowᵀrow, with row = sqrt(ρ′/|C|) ∇D·∂π/∂φ₁ per contour vertex and
/// sqrt(w_d ρ′/|P|) ∂π_a/∂φ₁ per data pair and axis a.
pub fn contour_rows(
    cam: &Camera,
    vertices: &[[f64; 3]],
    jac: &HandJacobian,
    pairs: &ContourPairs,
    map: &EdgeMap,
    cfg: &ContourConfig,
) -> Vec<[f64; NUM_PARAMS]> {
    let (wc, wd) = normalisers(pairs, cfg);
    let dpi = |j: usize| projection_rows(cam, vertices, jac, j);
    let mut rows = Vec::with_capacity(pairs.contour.len() + 2 * pairs.data.len());
    for &j in &pairs.contour {
        let (p, dp) = dpi(j);
        let (d, g) = map.distance.sample(p[0], p[1]);
        let s = (wc * cauchy(d * d, cfg.tau_px).1).sqrt();
        rows.push(std::array::from_fn(|k| s * (g[0] * dp[0][k] + g[1] * dp[1][k])));
    }
    for &(j, e) in &pairs.data {
        let (p, dp) = dpi(j);
        let s = (wd * cauchy((p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2), cfg.tau_px).1).sqrt();
        rows.extend(dp.iter().map(|r| r.map(|x| s * x)));
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{simulate, Gesture, Motion, SimConfig};
    use hand_model::testing::central;

    fn setup() -> (HandModel, Camera, crate::events::EventStream, Motion) {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.4, 0.2, 3);
        let sim = simulate(&model, &motion, &SimConfig::default(), 0.2, 3);
        (model, SimConfig::default().camera, sim.events, motion)
    }

    fn pairs_at(model: &HandModel, cam: &Camera, p1: &HandParams, map: &EdgeMap, cfg: &ContourConfig) -> (HandOutput, ContourPairs) {
        let out = model.forward(p1);
        let raster = crate::raster::rasterize(cam, &out.vertices, &model.faces, crate::flow::mesh::SIDES);
        let pairs = contour_pairs(cam, &out, &out.vertex_normals(&model.faces), &raster, map, cfg);
        (out, pairs)
    }

    /// The edge map holds the latest events' pixels, D is zero on them, and the term's
    /// gradient matches central differences of its loss with the pairs held (both directions,
    /// each alone and together) to 1e-6 of its largest component (measured: 3.5e-10).
    #[test]
    fn the_contour_gradient_is_the_derivative_of_its_loss() {
        let (model, cam, events, motion) = setup();
        let (t0, t1) = (66_667, 133_333);
        let w = events.window(t0, t1);
        let cfg = ContourConfig::default();
        let map = EdgeMap::of_window(&w, (t0, t1), &cfg);
        let late = w.t.iter().filter(|&&t| t >= t1 - (t1 - t0) / 4).count();
        assert!(!map.edges.is_empty() && map.edges.len() <= late, "{} edge pixels of {late} events", map.edges.len());
        for e in &map.edges {
            assert_eq!(map.distance.sample(e[0], e[1]).0, 0.0);
        }
        let mut p1 = motion.params_at(0.133333);
        p1.trans[0] += 0.004;
        p1.pose[4] += 0.1;
        for data_weight in [0.0, 1.0, 5.0] {
            let c = ContourConfig { data_weight, ..cfg };
            let (out, pairs) = pairs_at(&model, &cam, &p1, &map, &c);
            assert!(
                pairs.contour.len() > 20 && (data_weight == 0.0 || pairs.data.len() > 20),
                "{:?}",
                (pairs.contour.len(), pairs.data.len())
            );
            let t = contour_loss_from(&model, &cam, (&out, &p1), &pairs, &map, &c);
            let f = |x: &[f64]| {
                let p = HandParams::try_from_slice(x).unwrap();
                contour_loss_from(&model, &cam, (&model.forward(&p), &p), &pairs, &map, &c).loss
            };
            let x = p1.to_vec();
            let fd: Vec<f64> = (0..NUM_PARAMS)
                .map(|k| {
                    central(
                        |h| {
                            let mut y = x.clone();
                            y[k] += h;
                            f(&y)
                        },
                        1e-7,
                    )
                })
                .collect();
            let scale = t.d_phi1.iter().map(|g| g.abs()).fold(0.0, f64::max);
            for k in 0..NUM_PARAMS {
                assert!((t.d_phi1[k] - fd[k]).abs() <= 1e-6 * scale, "w_d {data_weight}, ∂L/∂φ[{k}]: {} vs {}", t.d_phi1[k], fd[k]);
            }
        }
    }

    /// The term is smaller at the true φ₁ than with the hand shifted by 5 mm in the image
    /// plane, in each of four directions and two windows, and a Gauss–Newton step on the
    /// translation from a shifted hand lowers it (its pairs held).
    #[test]
    fn the_truth_fits_the_edges_better_than_a_shifted_hand() {
        let (model, cam, events, motion) = setup();
        let cfg = ContourConfig::default();
        let loss = |p: &HandParams, map: &EdgeMap| {
            let (out, pairs) = pairs_at(&model, &cam, p, map, &cfg);
            contour_loss_from(&model, &cam, (&out, p), &pairs, map, &cfg)
        };
        for k in [1i64, 2] {
            let (t0, t1) = (k * 66_667, (k + 1) * 66_667);
            let map = EdgeMap::of_window(&events.window(t0, t1), (t0, t1), &cfg);
            let truth = motion.params_at(t1 as f64 * 1e-6);
            let at_truth = loss(&truth, &map).loss;
            for (axis, delta) in [(0, 0.005), (0, -0.005), (1, 0.005), (1, -0.005)] {
                let mut p = truth;
                p.trans[axis] += delta;
                let l = loss(&p, &map).loss;
                assert!(l > at_truth, "window {k}, translation {axis} by {delta}: {l} vs {at_truth} at the truth");
            }
            // Gauss–Newton on the image-plane translation (φ's first two entries) from a shifted
            // hand.
            let mut p = truth;
            p.trans[0] += 0.004;
            let (out, jac) = model.forward_with_jacobian(&p);
            let (_, pairs) = pairs_at(&model, &cam, &p, &map, &cfg);
            let rows = contour_rows(&cam, &out.vertices, &jac, &pairs, &map, &cfg);
            let t = contour_loss_from(&model, &cam, (&out, &p), &pairs, &map, &cfg);
            let h = nalgebra::Matrix2::from_fn(|a, b| 2.0 * rows.iter().map(|r| r[a] * r[b]).sum::<f64>());
            let step = -(h.lu().solve(&nalgebra::Vector2::from_fn(|a, _| t.d_phi1[a])).unwrap());
            let mut q = p;
            for a in 0..2 {
                q.trans[a] += 0.5 * step[a];
            }
            // With the pairs held, as between a solver's anchors.
            let held = contour_loss_from(&model, &cam, (&model.forward(&q), &q), &pairs, &map, &cfg).loss;
            assert!(held < t.loss, "window {k}: {} → {held}", t.loss);
        }
    }
}
