//! Parameter and keypoint uncertainty at a fit's optimum (a Laplace approximation):
//! Σ_φ = H⁻¹ with H = G + H_CM, G the Gauss–Newton matrix of the least-squares terms (edge,
//! smoothness) and H_CM the CM term's Hessian by central differences of its analytic gradient
//! (step 0.02 parameter scales; symmetrised), restricted to the parameters the bounds leave free
//! and made positive definite by raising its eigenvalues to 10⁻⁶ of the largest. Keypoints:
//! Σ_k = J_k Σ_φ J_kᵀ (J_k the 3×61 keypoint Jacobian), reported as sqrt(trace Σ_k) in mm, in
//! OpenPose order.
//!
//! The objective is not a calibrated negative log-likelihood, so these are relative figures:
//! which joints and parameters the window's events pin down, and which they leave loose.

use argmin::core::Error;
use hand_model::{HandModel, HandParams, NUM_PARAMS};
use nalgebra::DMatrix;

use super::parameter_scales;
use super::problem::FitProblem;

/// Standard deviations at an optimum.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Uncertainty {
    /// Per parameter (the `HandParams` layout; 0 for held ones).
    pub param_std: Vec<f64>,
    /// Per keypoint (OpenPose order, as the keypoints `track` writes), mm.
    pub keypoint_std_mm: Vec<f64>,
}

/// The uncertainty of `problem` at x (2·(free parameters) extra objective evaluations).
pub fn uncertainty(model: &HandModel, problem: &FitProblem<'_>, x: &[f64]) -> Result<Uncertainty, Error> {
    let n = NUM_PARAMS;
    let scales = parameter_scales();
    let free: Vec<usize> = (0..n).filter(|&i| problem.bounds.upper[i] > problem.bounds.lower[i]).collect();
    let gn = problem.gauss_newton(x)?;
    let mut h = DMatrix::<f64>::zeros(free.len(), free.len());
    for (b, &j) in free.iter().enumerate() {
        let step = 0.02 * scales[j];
        let at = |s: f64| -> Result<[f64; NUM_PARAMS], Error> {
            let mut v = x.to_vec();
            v[j] += s;
            Ok(problem.evaluate(&v)?.cm_grad)
        };
        let (gp, gm) = (at(step)?, at(-step)?);
        for (a, &i) in free.iter().enumerate() {
            h[(a, b)] = (gp[i] - gm[i]) / (2.0 * step) + gn[(i, j)];
        }
    }
    let cov = laplace_covariance(&h);
    let mut param_std = vec![0.0; n];
    for (a, &i) in free.iter().enumerate() {
        param_std[i] = cov[(a, a)].max(0.0).sqrt();
    }
    let p = HandParams::try_from_slice(x).map_err(|e| Error::msg(e.to_string()))?;
    let keypoint_std_mm = keypoint_std_mm(model, &p, &cov, &free);
    Ok(Uncertainty { param_std, keypoint_std_mm })
}

/// H⁻¹ of a Hessian estimate: symmetrised, its eigenvalues raised to 10⁻⁶ of the largest.
pub fn laplace_covariance(h: &DMatrix<f64>) -> DMatrix<f64> {
    let h = (h + h.transpose()) * 0.5;
    let eig = h.symmetric_eigen();
    let top = eig.eigenvalues.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    let inv_vals = eig.eigenvalues.map(|v| 1.0 / v.max(1e-6 * top));
    &eig.eigenvectors * DMatrix::from_diagonal(&inv_vals) * eig.eigenvectors.transpose()
}

/// Per keypoint (OpenPose order), sqrt(trace J_k Σ J_kᵀ) in mm at φ = `p`, where `cov` is the
/// covariance of the parameters `free` (indices into φ; the others held).
pub fn keypoint_std_mm(model: &HandModel, p: &HandParams, cov: &DMatrix<f64>, free: &[usize]) -> Vec<f64> {
    let n = NUM_PARAMS;
    // Keypoint Jacobian rows (native order: 16 joints, then the 5 fingertip vertices).
    let (out, jac) = model.forward_with_jacobian(p);
    let mut rows: Vec<[f64; NUM_PARAMS]> = (0..16 * 3).map(|r| std::array::from_fn(|c| jac.joints()[r * n + c])).collect();
    for &v in &out.fingertip_ids {
        rows.extend(jac.vertex_rows(v));
    }
    let native: [f64; 21] = std::array::from_fn(|k| {
        let var: f64 = (0..3)
            .map(|c| {
                let row = &rows[3 * k + c];
                free.iter()
                    .enumerate()
                    .map(|(a, &i)| free.iter().enumerate().map(|(b, &j)| row[i] * cov[(a, b)] * row[j]).sum::<f64>())
                    .sum::<f64>()
            })
            .sum();
        1e3 * var.max(0.0).sqrt()
    });
    hand_model::keypoints::native_to_openpose(&native).to_vec()
}
