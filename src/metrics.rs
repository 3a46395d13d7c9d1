//! Pose metrics (REFERENCE.md §10). Inputs in metres (3-D) or pixels (2-D); outputs in mm or px.
//!
//! - MPJPE: root-aligned mean Euclidean joint error, (1/N) Σ ‖(p_i − p_r) − (g_i − g_r)‖.
//!   [`RootInMean::Exclude`] averages the N − 1 non-root joints (the paper's wording);
//!   [`RootInMean::Include`] averages all N, the root contributing 0 (the reference code).
//! - PA-MPJPE: MPJPE after the similarity (s, R, t) minimising Σ ‖s R p_i + t − g_i‖²
//!   (Umeyama 1991, with the reflection fix det R = +1).
//! - PCK(τ): fraction of non-root joint errors ≤ τ; AUC = mean PCK over the thresholds.
//! - 2D-MPJPE: wrist-aligned pixel error; the normalised variant first divides each skeleton by
//!   its own palm length (wrist to middle MCP).
//! - Camera-frame error: the unaligned mean (1/N) Σ ‖p_i − g_i‖ over all N joints, in 3-D (mm)
//!   or in the image (px): what a tracker gets wrong in the hand's position as well as its pose.
//! - Palm rotation error: the angle of R_p R_gᵀ, R the palm's frame from the wrist and the index,
//!   middle and pinky knuckles (x to the middle knuckle, z ⟂ x and the pinky→index line): how
//!   far the hand is turned from the truth, which the root-aligned MPJPE mixes with the fingers.

use nalgebra::{Matrix3, Vector3};

/// Metric errors.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum MetricsError {
    /// Predicted and ground-truth skeletons differ in size, or are empty.
    #[error("skeletons have {pred} and {gt} joints")]
    SizeMismatch {
        /// Predicted joints.
        pred: usize,
        /// Ground-truth joints.
        gt: usize,
    },
    /// A joint index is out of range.
    #[error("joint index {index} out of range for {n} joints")]
    BadIndex {
        /// The index.
        index: usize,
        /// Joints.
        n: usize,
    },
    /// A palm of zero length cannot normalise.
    #[error("palm length is zero")]
    ZeroPalm,
    /// The knuckles and the wrist are collinear: the palm has no frame.
    #[error("the palm's joints are collinear")]
    FlatPalm,
}

/// Whether the (zero-error) root joint counts in the MPJPE mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RootInMean {
    /// Mean over the N − 1 other joints.
    Exclude,
    /// Mean over all N joints (the reference code's convention: (N−1)/N of the other).
    Include,
}

fn check<const D: usize>(pred: &[[f64; D]], gt: &[[f64; D]], idx: &[usize]) -> Result<(), MetricsError> {
    if pred.len() != gt.len() || pred.is_empty() {
        return Err(MetricsError::SizeMismatch { pred: pred.len(), gt: gt.len() });
    }
    match idx.iter().find(|&&i| i >= pred.len()) {
        Some(&index) => Err(MetricsError::BadIndex { index, n: pred.len() }),
        None => Ok(()),
    }
}

/// The camera-frame (unaligned) mean joint error (1/N) Σ ‖p_i − g_i‖, in the inputs' unit × `scale`
/// (1000: metres → mm; 1: pixels).
pub fn camera_error<const D: usize>(pred: &[[f64; D]], gt: &[[f64; D]], scale: f64) -> Result<f64, MetricsError> {
    check(pred, gt, &[])?;
    let sum: f64 = pred.iter().zip(gt).map(|(p, g)| (0..D).map(|a| (p[a] - g[a]).powi(2)).sum::<f64>().sqrt()).sum();
    Ok(scale * sum / pred.len() as f64)
}

/// The palm's frame [x, y, z] (rows) from OpenPose-order joints: x = (J₉ − J₀)/‖·‖, z ∥ x × (J₅ − J₁₇),
/// y = z × x.
fn palm_frame(j: &[[f64; 3]]) -> Result<Matrix3<f64>, MetricsError> {
    let v = |i: usize| Vector3::from(j[i]);
    let x = (v(9) - v(0)).try_normalize(1e-12).ok_or(MetricsError::ZeroPalm)?;
    let z = x.cross(&(v(5) - v(17))).try_normalize(1e-12).ok_or(MetricsError::FlatPalm)?;
    Ok(Matrix3::from_rows(&[x.transpose(), z.cross(&x).transpose(), z.transpose()]))
}

/// The palm rotation error (degrees): the angle of R_p R_gᵀ between the palms' frames of two
/// 21-joint OpenPose-order skeletons (module doc).
pub fn palm_rotation_deg(pred: &[[f64; 3]], gt: &[[f64; 3]]) -> Result<f64, MetricsError> {
    check(pred, gt, &[0, 5, 9, 17])?;
    let r = palm_frame(pred)?.transpose() * palm_frame(gt)?;
    Ok(((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees())
}

/// Per-joint root-aligned errors (mm), root included (its error is 0).
pub fn joint_errors_mm(pred: &[[f64; 3]], gt: &[[f64; 3]], root: usize) -> Result<Vec<f64>, MetricsError> {
    check(pred, gt, &[root])?;
    let (pr, gr) = (Vector3::from(pred[root]), Vector3::from(gt[root]));
    Ok(pred.iter().zip(gt).map(|(p, g)| ((Vector3::from(*p) - pr) - (Vector3::from(*g) - gr)).norm() * 1000.0).collect())
}

/// Root-aligned MPJPE (mm).
pub fn mpjpe_mm(pred: &[[f64; 3]], gt: &[[f64; 3]], root: usize, root_in_mean: RootInMean) -> Result<f64, MetricsError> {
    let e = joint_errors_mm(pred, gt, root)?;
    let sum: f64 = e.iter().sum();
    let n = match root_in_mean {
        RootInMean::Include => e.len(),
        RootInMean::Exclude => (e.len() - 1).max(1),
    };
    Ok(sum / n as f64)
}

/// The similarity (s, R, t) aligning `pred` to `gt` in least squares, det R = +1.
pub fn procrustes(pred: &[[f64; 3]], gt: &[[f64; 3]]) -> Result<(f64, Matrix3<f64>, Vector3<f64>), MetricsError> {
    check(pred, gt, &[])?;
    let n = pred.len() as f64;
    let mp = pred.iter().fold(Vector3::zeros(), |a, p| a + Vector3::from(*p)) / n;
    let mg = gt.iter().fold(Vector3::zeros(), |a, g| a + Vector3::from(*g)) / n;
    let mut cov = Matrix3::zeros();
    let mut var_p = 0.0;
    for (p, g) in pred.iter().zip(gt) {
        let (dp, dg) = (Vector3::from(*p) - mp, Vector3::from(*g) - mg);
        cov += dg * dp.transpose();
        var_p += dp.norm_squared();
    }
    cov /= n;
    var_p /= n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Ok((1.0, Matrix3::identity(), mg - mp));
    };
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let sv = svd.singular_values;
    let trace = sv[0] * d[(0, 0)] + sv[1] * d[(1, 1)] + sv[2] * d[(2, 2)];
    let s = if var_p > 0.0 { trace / var_p } else { 1.0 };
    Ok((s, r, mg - r * mp * s))
}

/// PA-MPJPE (mm): mean error over all joints after Procrustes alignment.
pub fn pa_mpjpe_mm(pred: &[[f64; 3]], gt: &[[f64; 3]]) -> Result<f64, MetricsError> {
    let (s, r, t) = procrustes(pred, gt)?;
    let sum: f64 = pred.iter().zip(gt).map(|(p, g)| (r * Vector3::from(*p) * s + t - Vector3::from(*g)).norm()).sum();
    Ok(sum / pred.len() as f64 * 1000.0)
}

/// Thresholds 0, 1, …, 100 mm (the PCK curve of the paper's tables).
pub fn default_thresholds_mm() -> Vec<f64> {
    (0..=100).map(f64::from).collect()
}

/// PCK at each threshold from per-joint errors (mm) with the root removed by the caller.
pub fn pck_curve(errors_mm: &[f64], thresholds_mm: &[f64]) -> Vec<f64> {
    let n = errors_mm.len().max(1) as f64;
    thresholds_mm.iter().map(|&t| errors_mm.iter().filter(|&&e| e <= t).count() as f64 / n).collect()
}

/// AUC of a PCK curve: the mean PCK over its (evenly spaced) thresholds.
pub fn auc(pck: &[f64]) -> f64 {
    if pck.is_empty() {
        0.0
    } else {
        pck.iter().sum::<f64>() / pck.len() as f64
    }
}

/// Wrist-aligned 2-D MPJPE (px) over the non-root joints.
pub fn mpjpe_2d_px(pred: &[[f64; 2]], gt: &[[f64; 2]], root: usize) -> Result<f64, MetricsError> {
    check(pred, gt, &[root])?;
    let d = |a: &[f64; 2], r: &[f64; 2]| [a[0] - r[0], a[1] - r[1]];
    let sum: f64 = pred
        .iter()
        .zip(gt)
        .enumerate()
        .filter(|(i, _)| *i != root)
        .map(|(_, (p, g))| {
            let (a, b) = (d(p, &pred[root]), d(g, &gt[root]));
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum();
    Ok(sum / (pred.len() - 1).max(1) as f64)
}

/// 2-D MPJPE with each skeleton scaled by 1/its palm length ‖middle_mcp − wrist‖ (unitless).
pub fn mpjpe_2d_palm_normalised(pred: &[[f64; 2]], gt: &[[f64; 2]], wrist: usize, middle_mcp: usize) -> Result<f64, MetricsError> {
    check(pred, gt, &[wrist, middle_mcp])?;
    let scale = |s: &[[f64; 2]]| -> Result<Vec<[f64; 2]>, MetricsError> {
        let l = ((s[middle_mcp][0] - s[wrist][0]).powi(2) + (s[middle_mcp][1] - s[wrist][1]).powi(2)).sqrt();
        if l <= 0.0 || !l.is_finite() {
            return Err(MetricsError::ZeroPalm);
        }
        Ok(s.iter().map(|p| [p[0] / l, p[1] / l]).collect())
    };
    mpjpe_2d_px(&scale(pred)?, &scale(gt)?, wrist)
}

/// EvHandPose's fast-motion 2-D errors (`compute_2d_error` with `is_align`): the prediction
/// moved so that its root lies on the ground truth's, p' = p − p_r + g_r; then
/// - px: (1/N) Σ ‖p'_i − g_i‖ over all N joints (the root's zero included);
/// - scaled: (1/N) Σ ‖p'_i/l(p') − g_i/l(g)‖ with l(s) = √(‖s_m − s_r‖² + 10⁻³) each skeleton's
///   palm length (`middle_mcp` m), dividing the absolute pixel positions as the reference does.
pub fn reference_2d_errors(pred: &[[f64; 2]], gt: &[[f64; 2]], root: usize, middle_mcp: usize) -> Result<(f64, f64), MetricsError> {
    check(pred, gt, &[root, middle_mcp])?;
    let aligned: Vec<[f64; 2]> = pred.iter().map(|p| [p[0] - pred[root][0] + gt[root][0], p[1] - pred[root][1] + gt[root][1]]).collect();
    let dist = |a: &[f64; 2], b: &[f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let n = pred.len() as f64;
    let px = aligned.iter().zip(gt).map(|(a, g)| dist(a, g)).sum::<f64>() / n;
    let palm = |s: &[[f64; 2]]| ((s[middle_mcp][0] - s[root][0]).powi(2) + (s[middle_mcp][1] - s[root][1]).powi(2) + 1e-3).sqrt();
    let (lp, lg) = (palm(&aligned), palm(gt));
    let scaled = aligned.iter().zip(gt).map(|(a, g)| dist(&[a[0] / lp, a[1] / lp], &[g[0] / lg, g[1] / lg])).sum::<f64>() / n;
    Ok((px, scaled))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference's 2-D errors by hand: a prediction shifted by (5, −3) px (removed by the
    /// root alignment) with one joint 4 px off gives 4/21 px; scaled, with both palms 10 px long
    /// (√(100 + 10⁻³)), the positions are compared after dividing by their palm lengths.
    #[test]
    fn reference_2d_errors_by_hand() {
        let gt: Vec<[f64; 2]> = (0..21).map(|i| [100.0 + i as f64, 50.0 + if i == 9 { 10.0 } else { 0.0 }]).collect();
        let gt: Vec<[f64; 2]> = gt.iter().enumerate().map(|(i, g)| if i == 9 { [100.0, 60.0] } else { *g }).collect();
        let mut pred: Vec<[f64; 2]> = gt.iter().map(|g| [g[0] + 5.0, g[1] - 3.0]).collect();
        pred[4][0] += 4.0;
        let (px, scaled) = reference_2d_errors(&pred, &gt, 0, 9).unwrap();
        assert!((px - 4.0 / 21.0).abs() < 1e-12, "{px}");
        let l = (100.0f64 + 1e-3).sqrt();
        assert!((scaled - 4.0 / l / 21.0).abs() < 1e-12, "{scaled}");
        assert!(matches!(reference_2d_errors(&pred[..20], &gt, 0, 9), Err(MetricsError::SizeMismatch { .. })));
    }

    /// Camera-frame errors keep what root alignment removes: a 5 cm shift is 50 mm at every
    /// joint (0 root-aligned), in 3-D and in pixels alike.
    #[test]
    fn camera_frame_errors_by_hand() {
        let gt = skeleton();
        let shifted: Vec<[f64; 3]> = gt.iter().map(|g| [g[0] + 0.03, g[1] - 0.04, g[2]]).collect();
        assert!((camera_error(&shifted, &gt, 1000.0).unwrap() - 50.0).abs() < 1e-9);
        assert!(mpjpe_mm(&shifted, &gt, 0, RootInMean::Include).unwrap() < 1e-9);
        let mut one = gt.clone();
        one[7][2] += 0.021;
        assert!((camera_error(&one, &gt, 1000.0).unwrap() - 1.0).abs() < 1e-9);
        let px: Vec<[f64; 2]> = (0..21).map(|i| [i as f64, 2.0 * i as f64]).collect();
        let moved: Vec<[f64; 2]> = px.iter().map(|p| [p[0] + 3.0, p[1] + 4.0]).collect();
        assert!((camera_error(&moved, &px, 1.0).unwrap() - 5.0).abs() < 1e-12);
        assert!(matches!(camera_error(&moved[..3], &px, 1.0), Err(MetricsError::SizeMismatch { .. })));
    }

    fn skeleton() -> Vec<[f64; 3]> {
        (0..21).map(|i| [0.01 * i as f64, 0.02 * ((i * 7) % 5) as f64, -0.015 * ((i * 3) % 4) as f64]).collect()
    }

    #[test]
    fn mpjpe_by_hand() {
        let gt = skeleton();
        let mut pred = gt.clone();
        // Shift everything by 5 cm (removed by root alignment) and move joint 3 by 6 mm.
        for p in &mut pred {
            p[0] += 0.05;
        }
        pred[3][1] += 0.006;
        assert!((mpjpe_mm(&pred, &gt, 0, RootInMean::Exclude).unwrap() - 6.0 / 20.0).abs() < 1e-9);
        assert!((mpjpe_mm(&pred, &gt, 0, RootInMean::Include).unwrap() - 6.0 / 21.0).abs() < 1e-9);
    }

    #[test]
    fn procrustes_removes_a_similarity_and_fixes_reflections() {
        let gt = skeleton();
        let r = hand_model::rotation::exp(&Vector3::new(0.4, -1.1, 0.7));
        let pred: Vec<[f64; 3]> = gt.iter().map(|g| (r * Vector3::from(*g) * 1.3 + Vector3::new(0.2, -0.1, 0.5)).into()).collect();
        assert!(pa_mpjpe_mm(&pred, &gt).unwrap() < 1e-9);
        assert!(mpjpe_mm(&pred, &gt, 0, RootInMean::Exclude).unwrap() > 1.0);
        // A mirrored skeleton cannot be aligned by a rotation: PA-MPJPE stays positive.
        let mirrored: Vec<[f64; 3]> = gt.iter().map(|g| [-g[0], g[1], g[2]]).collect();
        let (_, rm, _) = procrustes(&mirrored, &gt).unwrap();
        assert!((rm.determinant() - 1.0).abs() < 1e-12);
        assert!(pa_mpjpe_mm(&mirrored, &gt).unwrap() > 1.0);
    }

    #[test]
    fn pck_auc_and_2d() {
        let pck = pck_curve(&[0.0, 10.0, 50.0, 150.0], &default_thresholds_mm());
        assert_eq!(pck[0], 0.25);
        assert_eq!(pck[10], 0.5);
        assert_eq!(pck[100], 0.75);
        // AUC of errors {0, 10, 50, 150} over 0..100: (101 + 91 + 51 + 0) / (4·101).
        assert!((auc(&pck) - 243.0 / 404.0).abs() < 1e-12);
        let gt = [[0.0, 0.0], [0.0, 10.0], [3.0, 4.0]];
        let pred = [[100.0, 100.0], [100.0, 110.0], [103.0, 108.0]];
        assert!((mpjpe_2d_px(&pred, &gt, 0).unwrap() - 2.0).abs() < 1e-12);
        assert!((mpjpe_2d_palm_normalised(&pred, &gt, 0, 1).unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(mpjpe_2d_px(&pred[..2], &gt, 0), Err(MetricsError::SizeMismatch { pred: 2, gt: 3 }));
        assert_eq!(mpjpe_mm(&skeleton(), &skeleton(), 21, RootInMean::Include), Err(MetricsError::BadIndex { index: 21, n: 21 }));
    }

    /// A skeleton turned by a known rotation about its wrist (and moved) is that many degrees
    /// off; the finger joints do not matter; a collinear palm is refused by name.
    #[test]
    fn the_palm_rotation_error_is_the_angle_turned() {
        let gt: Vec<[f64; 3]> =
            (0..21).map(|i| [0.01 * i as f64, 0.02 * ((i * 7) % 5) as f64, 0.5 + 0.003 * ((i * 3) % 4) as f64]).collect();
        assert!(palm_rotation_deg(&gt, &gt).unwrap() < 1e-6);
        let axis = nalgebra::Unit::new_normalize(Vector3::new(0.3, -0.5, 0.2));
        let r = nalgebra::Rotation3::from_axis_angle(&axis, 25f64.to_radians()).into_inner();
        let w = Vector3::from(gt[0]);
        let mut turned: Vec<[f64; 3]> =
            gt.iter().map(|p| (r * (Vector3::from(*p) - w) + w + Vector3::new(0.1, 0.0, 0.05)).into()).collect();
        assert!((palm_rotation_deg(&turned, &gt).unwrap() - 25.0).abs() < 1e-9);
        turned[20] = [9.0, 9.0, 9.0];
        assert!((palm_rotation_deg(&turned, &gt).unwrap() - 25.0).abs() < 1e-9);
        let mut flat = gt.clone();
        flat[5] = flat[17];
        assert_eq!(palm_rotation_deg(&flat, &gt), Err(MetricsError::FlatPalm));
        assert!(matches!(palm_rotation_deg(&gt[..4], &gt[..4]), Err(MetricsError::BadIndex { .. })));
    }
}
