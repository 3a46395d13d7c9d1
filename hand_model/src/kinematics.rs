//! What the forward pass computes once per evaluation, before the per-vertex loops: the
//! world transforms, axes and pose features of the 16 joints ([`Kinematics`]), and the same as
//! plain arrays for the four-vertex kernels ([`Flat`]). A leaf module: `forward` fills it,
//! `kernels` and `vjp` read it.

use nalgebra::{Matrix3, Vector3};

use crate::dims::{NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES};

/// Everything that depends on φ but not on the vertex: computed once per evaluation.
pub(crate) struct Kinematics {
    /// World rotations R^w_k.
    pub(crate) rw: [Matrix3<f64>; NUM_JOINTS],
    /// World joint positions t^w_k (without trans).
    pub(crate) tw: [Vector3<f64>; NUM_JOINTS],
    /// T_k = t^w_k − R^w_k J_k, so y_ik = R^w_k v_p + T_k.
    pub(crate) tk: [Vector3<f64>; NUM_JOINTS],
    /// Pose feature vec(R_k − I), k = 1..15, row-major 3×3 each.
    pub(crate) feat: [f64; NUM_POSE_FEATURES],
    /// ω_kp: world axes of the 48 rotation parameters.
    pub(crate) omega: [[Vector3<f64>; 3]; NUM_JOINTS],
    /// [D_k | f_k] per joint k ≥ 1 (index k − 1), row e = 3a + b: columns 0..3 = vec(∂R_k/∂θ_kq),
    /// column 3 = vec(R_k − I), so one 9×4 product per posedirs block gives the corrective and
    /// its derivatives.
    pub(crate) df: [[[f64; 4]; 9]; NUM_JOINTS - 1],
    /// ∂t^w_k/∂β_b [k][b].
    pub(crate) dtw: [[Vector3<f64>; NUM_BETAS]; NUM_JOINTS],
    /// ∂T_k/∂β as [k][a][b] (betas contiguous).
    pub(crate) dtk: [[[f64; NUM_BETAS]; 3]; NUM_JOINTS],
}

/// The nalgebra parts of [`Kinematics`] as plain arrays for the per-vertex loops.
pub(crate) struct Flat<'a> {
    /// R^w_j row-major.
    pub(crate) rw: [[f64; 9]; NUM_JOINTS],
    /// T_j.
    pub(crate) tk: [[f64; 3]; NUM_JOINTS],
    /// t^w_k.
    pub(crate) tw: [[f64; 3]; NUM_JOINTS],
    /// ω_kq.
    pub(crate) omega: [[[f64; 3]; 3]; NUM_JOINTS],
    /// The rest of the kinematics (`df`, `dtk`, `feat`).
    pub(crate) kin: &'a Kinematics,
    /// The model's kinematic tree.
    pub(crate) parents: &'a [Option<usize>; NUM_JOINTS],
}

impl<'a> Flat<'a> {
    pub(crate) fn new(kin: &'a Kinematics, parents: &'a [Option<usize>; NUM_JOINTS]) -> Self {
        Flat {
            rw: kin.rw.map(|m| [m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)], m[(2, 0)], m[(2, 1)], m[(2, 2)]]),
            tk: kin.tk.map(Into::into),
            tw: kin.tw.map(Into::into),
            omega: kin.omega.map(|o| o.map(Into::into)),
            kin,
            parents,
        }
    }
}
