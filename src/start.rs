//! The automatic start: a pose from one window's detected keypoints alone, for a recording with
//! no MANO annotation and no predictions.
//!
//! The 2-D keypoints (and their root-relative depths, when the detector gives them) are lifted
//! to 3-D by fitting the hand model to them (the keypoint term, [`crate::objective::keypoints`])
//! from each of [`CANDIDATES`] global rotations — the palm to the camera with the fingers up,
//! then turned about the optical axis by 0°, 90°, 180° and 270°, each with the palm or the back
//! to the camera — in the mean pose, at the depth where the model's keypoint extent matches the
//! detections' and on their centroid's ray. A quadratic prior of weight `lambda_prior` holds the
//! articulation and the shape near the mean (2-D keypoints leave each finger's bend towards or
//! away from the camera, and the hand's size against its depth, ambiguous; the depths resolve
//! both where the hand is not parallel to the image); translation and global rotation are free.
//! Each candidate is fitted twice, with a wide kernel (τ = `coarse_tau` σ) and then the
//! objective's. The candidate whose fit has the lowest objective is the start.

use hand_model::{rotation, HandModel, HandParams, KeypointOrder};
use nalgebra::Vector3;

use crate::camera::Camera;
use crate::events::Window;
use crate::objective::keypoints::{Detections, KeypointConfig};
use crate::objective::smooth::SmoothForm;
use crate::objective::total::ObjectiveConfig;
use crate::solve::{fit_window, FitConfig, FitWindow};

/// Number of starting rotations tried.
pub const CANDIDATES: usize = 8;

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiftConfig {
    /// λ of the prior holding the articulation near the mean pose.
    pub lambda_prior: f64,
    /// Iterations per candidate and stage.
    pub max_iters: u64,
    /// The keypoint kernel's τ (in σ) of the first stage (the second uses the objective's).
    pub coarse_tau: f64,
    /// Fit the detections' root-relative depths too, when they have them.
    pub depth: bool,
    /// The automatic start's most detections again around the lifted hand (it stops earlier
    /// once the hand's depth moves by less than 1 %).
    pub redetect: usize,
    /// The automatic start's crops over the side of the network's hand crop: the first,
    /// around the events, and the re-detections' before the last, which is in the hand
    /// crop (the network, trained on widened crops too, finds a hand smaller than its crop).
    pub widen: f64,
    /// The automatic start lifts the window with the most events among the first this many
    /// (the first windows of a hand that barely moves show little of it) and starts the track
    /// from that pose at the first window's end.
    pub windows: usize,
}

impl Default for LiftConfig {
    fn default() -> Self {
        Self { lambda_prior: 0.1, max_iters: 60, coarse_tau: 30.0, depth: true, redetect: 6, widen: 1.5, windows: 5 }
    }
}

/// A lifted pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lifted {
    /// φ at the window's end.
    pub params: HandParams,
    /// The objective there (keypoint term + prior).
    pub cost: f64,
    /// The keypoint term alone.
    pub keypoint_loss: f64,
    /// Which candidate it came from.
    pub candidate: usize,
}

/// Candidate `k`'s global rotation (module doc).
pub fn candidate_rotation(k: usize) -> HandParams {
    use std::f64::consts::PI;
    let base = rotation::exp(&(Vector3::z() * (PI / 2.0))) * rotation::exp(&(Vector3::x() * (PI / 2.0)));
    let turn = rotation::exp(&(Vector3::z() * (PI / 2.0 * (k % 4) as f64)));
    let flip = if k >= 4 { rotation::exp(&(Vector3::y() * PI)) } else { nalgebra::Matrix3::identity() };
    let mut p = HandParams::zeros();
    p.global_orient = rotation::log(&(turn * flip * base)).into();
    p
}

/// Candidate `k` placed on the detections: its translation puts the keypoints' centroid on the
/// detections' centroid ray, at the depth where the keypoints' spread (RMS distance from the
/// centroid, across the image) matches the detections'.
pub fn placed_candidate(model: &HandModel, cam: &Camera, det: &Detections, k: usize) -> HandParams {
    let mut p = candidate_rotation(k);
    let kp = model.forward(&p).keypoints(KeypointOrder::Native);
    let n = kp.len() as f64;
    let c3: [f64; 3] = std::array::from_fn(|a| kp.iter().map(|x| x[a]).sum::<f64>() / n);
    let spread3 = (kp.iter().map(|x| (x[0] - c3[0]).powi(2) + (x[1] - c3[1]).powi(2)).sum::<f64>() / n).sqrt();
    let c2: [f64; 2] = std::array::from_fn(|a| det.uv.iter().map(|x| x[a]).sum::<f64>() / n);
    let spread2 = (det.uv.iter().map(|x| (x[0] - c2[0]).powi(2) + (x[1] - c2[1]).powi(2)).sum::<f64>() / n).sqrt();
    let z = (0.5 * (cam.fx + cam.fy) * spread3 / spread2.max(1.0)).clamp(0.1, 3.0);
    let target = [(c2[0] - cam.cx) / cam.fx * z, (c2[1] - cam.cy) / cam.fy * z, z];
    p.trans = std::array::from_fn(|a| target[a] - c3[a]);
    p
}

/// The pose at window `span`'s end from its detections `det` (module doc); `None` when no
/// candidate's fit succeeds.
pub fn lift(model: &HandModel, cam: &Camera, w: Window<'_>, span: (i64, i64), det: &Detections, cfg: &LiftConfig) -> Option<Lifted> {
    let objective = ObjectiveConfig {
        lambda_cm: 0.0,
        lambda_edge: 0.0,
        lambda_contour: 0.0,
        lambda_keypoints: 1.0,
        lambda_smooth: cfg.lambda_prior,
        smooth: SmoothForm::Quadratic,
        smooth_scale: [0.0, 0.0, 1.0, 1.0],
        keypoints: KeypointConfig { depth: cfg.depth, ..KeypointConfig::default() },
        ..ObjectiveConfig::fit()
    };
    let fine = FitConfig { objective, max_iters: cfg.max_iters, fix_shape: false, trans_bound_m: 1.0, ..FitConfig::default() };
    // A wide kernel first: a placed candidate is tens of σ off, in the fine kernel's flat tail.
    let mut coarse = fine.clone();
    coarse.objective.keypoints.tau = cfg.coarse_tau;
    (0..CANDIDATES)
        .filter_map(|k| {
            let start = placed_candidate(model, cam, det, k);
            let win = FitWindow::new(model, cam, w, span, &start, &coarse.objective).with_detections(Some(*det));
            let r = fit_window(&win, &start, &coarse).ok()?;
            let r = fit_window(&win, &r.params, &fine).ok()?;
            Some(Lifted { params: r.params, cost: r.terms.total, keypoint_loss: r.terms.keypoints, candidate: k })
        })
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
}

/// The automatic start from window `span` of `w`: a lift from `first`, the detections in the
/// crop around the window's events, then lifts from the detections `redetect(φ, k)` finds in the
/// crop k times the network's hand crop around the last lift's hand (k = `cfg.widen`), each
/// replacing the last, until the hand's depth moves by less than 1 % or `cfg.redetect` times,
/// and a last one in the hand crop (k = 1). The crop around the events misjudges the hand's
/// size where few parts move; the network sees the hand's size in a crop of the wrong one, so
/// each detection again brings the lift nearer.
pub fn auto_start(
    model: &HandModel,
    cam: &Camera,
    (w, span): (Window<'_>, (i64, i64)),
    first: &Detections,
    redetect: &dyn Fn(&HandParams, f64) -> Option<Detections>,
    cfg: &LiftConfig,
) -> Option<Lifted> {
    let again = |p: &HandParams, widen: f64| redetect(p, widen).and_then(|det| lift(model, cam, w, span, &det, cfg));
    let mut last = lift(model, cam, w, span, first, cfg)?;
    for _ in 0..cfg.redetect {
        let Some(next) = again(&last.params, cfg.widen) else { break };
        let moved = (next.params.trans[2] - last.params.trans[2]).abs() / last.params.trans[2].abs().max(1e-3);
        last = next;
        if moved < 0.01 {
            break;
        }
    }
    if cfg.widen != 1.0 {
        last = again(&last.params, 1.0).unwrap_or(last);
    }
    Some(last)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{camera_error, mpjpe_mm, RootInMean};
    use crate::objective::keypoints::exact_detections;
    use crate::sim::{davis346, Gesture, Motion};

    /// From exact 2-D keypoints of simulated hands (three gestures, two turned away from the
    /// candidates' rotations) the lift lands within 15 mm root-aligned, where the best candidate
    /// merely placed on the detections is much farther off.
    #[test]
    fn the_lift_recovers_a_hand_from_its_keypoints() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let events = crate::events::EventStream::default();
        for (g, seed, t) in [(Gesture::Grab, 1, 0.2), (Gesture::Wave, 2, 0.3), (Gesture::Count, 3, 0.9)] {
            let truth = Motion::new(&model, g, 1.0, 0.45, 1.0, seed).params_at(t);
            let det = exact_detections(&model, &cam, &truth, 2.0);
            let gt = model.forward(&truth).keypoints(KeypointOrder::OpenPose);
            let err = |p: &HandParams| mpjpe_mm(&model.forward(p).keypoints(KeypointOrder::OpenPose), &gt, 0, RootInMean::Include).unwrap();
            let lifted = lift(&model, &cam, events.window(0, 1), (0, 1), &det, &LiftConfig::default()).unwrap();
            let placed = (0..CANDIDATES).map(|k| err(&placed_candidate(&model, &cam, &det, k))).fold(f64::INFINITY, f64::min);
            let e = err(&lifted.params);
            let depth = (lifted.params.trans[2] - truth.trans[2]).abs();
            assert!(e < 15.0 && e < 0.7 * placed, "{g:?}: lifted {e:.1} mm, best placed candidate {placed:.1} mm");
            assert!(depth < 0.05, "{g:?}: depth off by {depth:.3} m");
        }
    }

    /// With exact root-relative depths too, the lift fixes the hand's size and so its distance:
    /// within 10 mm root-aligned and 20 mm in the camera frame, under 0.6× the camera-frame error
    /// from the 2-D keypoints alone.
    #[test]
    fn root_relative_depths_fix_the_lifted_hand_in_the_camera_frame() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let events = crate::events::EventStream::default();
        for (g, seed, t) in [(Gesture::Grab, 1, 0.2), (Gesture::Wave, 2, 0.3), (Gesture::Count, 3, 0.9)] {
            let truth = Motion::new(&model, g, 1.0, 0.45, 1.0, seed).params_at(t);
            let gt = model.forward(&truth).keypoints(KeypointOrder::OpenPose);
            let native = model.forward(&truth).keypoints(KeypointOrder::Native);
            let mut det = exact_detections(&model, &cam, &truth, 2.0);
            let flat = det;
            det.depth = Some((std::array::from_fn(|j| native[j][2] - native[0][2]), [0.005; 21]));
            let errs = |d: &Detections| {
                let p = lift(&model, &cam, events.window(0, 1), (0, 1), d, &LiftConfig::default()).unwrap().params;
                let k = model.forward(&p).keypoints(KeypointOrder::OpenPose);
                (mpjpe_mm(&k, &gt, 0, RootInMean::Include).unwrap(), camera_error(&k, &gt, 1000.0).unwrap())
            };
            let ((e, c), (_, c_flat)) = (errs(&det), errs(&flat));
            assert!(e < 10.0 && c < 20.0, "{g:?}: with depths {e:.1} mm root-aligned, {c:.1} mm in the camera frame");
            assert!(c < 0.6 * c_flat, "{g:?}: camera frame {c:.1} mm with depths, {c_flat:.1} without");
        }
    }

    /// The start's detections again: with a detector that sees each time only halfway from the
    /// hand it is given to the true one (as a network half-believing its crop) and a first
    /// detection of a hand 0.6 times too small, the loop ends far nearer the truth than the
    /// first lift, which is where it stays without re-detections.
    #[test]
    fn detecting_again_corrects_a_first_lift_at_the_wrong_size() {
        let model = hand_model::builtin::load().unwrap();
        let cam = davis346();
        let events = crate::events::EventStream::default();
        let truth = Motion::new(&model, Gesture::Grab, 1.0, 0.45, 1.0, 1).params_at(0.2);
        let exact = exact_detections(&model, &cam, &truth, 2.0);
        let c: [f64; 2] = std::array::from_fn(|a| exact.uv.iter().map(|k| k[a]).sum::<f64>() / 21.0);
        let mut first = exact;
        first.uv = exact.uv.map(|k| std::array::from_fn(|a| c[a] + 0.6 * (k[a] - c[a])));
        let halfway = |p: &HandParams, _widen: f64| {
            let seen = exact_detections(&model, &cam, p, 2.0);
            let mut d = exact;
            d.uv = std::array::from_fn(|j| std::array::from_fn(|a| 0.5 * (seen.uv[j][a] + exact.uv[j][a])));
            Some(d)
        };
        let gt = model.forward(&truth).keypoints(KeypointOrder::OpenPose);
        let err = |cfg: &LiftConfig| {
            let p = auto_start(&model, &cam, (events.window(0, 1), (0, 1)), &first, &halfway, cfg).unwrap().params;
            camera_error(&model.forward(&p).keypoints(KeypointOrder::OpenPose), &gt, 1000.0).unwrap()
        };
        let (once, looped) = (err(&LiftConfig { redetect: 0, ..LiftConfig::default() }), err(&LiftConfig::default()));
        assert!(once > 50.0, "the first lift is only {once:.1} mm off");
        assert!(looped < 0.2 * once, "after detecting again {looped:.1} mm, first lift {once:.1} mm");
    }
}
