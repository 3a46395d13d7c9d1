//! `HandModel`: the MANO arrays, validated, plus quantities derived once at load time.
//!
//! Arrays keep MANO's names and row-major layouts: `v_template` `[V,3]`, `shapedirs` `[V,3,10]`,
//! `posedirs` `[V,3,135]`, `J_regressor` `[16,V]`, `weights` `[V,16]`, `kintree_table` `[2,16]`,
//! `f` `[F,3]`, `hands_components` `[k,45]`, `hands_mean` `[45]`. REFERENCE.md §1.
//! The model stores no parameters: they are passed to [`HandModel::forward`].

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::blocks::{self, Blocks};
use crate::error::ModelError;
use crate::io::{ArrayData, RawArray, RawModel};

pub use crate::dims::{NUM_BETAS, NUM_JOINTS, NUM_POSE, NUM_POSE_FEATURES};
/// MANO's parents (`kintree_table[0]`, root = none): 0 wrist, 1–3 index, 4–6 middle,
/// 7–9 pinky, 10–12 ring, 13–15 thumb.
pub const MANO_PARENTS: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(0),
    Some(4),
    Some(5),
    Some(0),
    Some(7),
    Some(8),
    Some(0),
    Some(10),
    Some(11),
    Some(0),
    Some(13),
    Some(14),
];
/// Fingertip vertices (thumb, index, middle, ring, pinky) of the smplx set, used by
/// EvRealHands. REFERENCE.md §1.
pub const SMPLX_FINGERTIPS: [usize; 5] = [744, 320, 443, 554, 671];
/// The manopth fingertip set (thumb, index, middle, ring, pinky).
pub const MANOPTH_FINGERTIPS: [usize; 5] = [745, 317, 444, 556, 673];
/// The root's parent as stored in MANO's `kintree_table` (u32 −1).
pub const ROOT_PARENT_MARKER: i64 = 4_294_967_295;

/// Which hand a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// MANO_RIGHT.
    Right,
    /// MANO_LEFT.
    Left,
}

/// Options for turning a file into a model.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// Side; `None`: from the file name (`LEFT` anywhere, any case, means left), else right.
    pub side: Option<Side>,
    /// Fingertip vertex ids (thumb, index, middle, ring, pinky); `None`: the file's
    /// `fingertip_ids` if present, else [`SMPLX_FINGERTIPS`].
    pub fingertip_ids: Option<[usize; 5]>,
    /// Whether poses are full rotations (`true`) or offsets from `hands_mean` (`false`, the
    /// smplx and EvRealHands convention, and the default).
    pub flat_hand_mean: bool,
}

/// A validated MANO-compatible hand model.
#[derive(Debug, Clone)]
pub struct HandModel {
    /// Number of vertices V.
    pub n_vertices: usize,
    /// Rest vertices `[V,3]`, metres.
    pub v_template: Vec<f64>,
    /// Shape blend shapes `[V,3,10]`.
    pub shapedirs: Vec<f64>,
    /// Pose-corrective blend shapes `[V,3,135]`.
    pub posedirs: Vec<f64>,
    /// Joint regressor `[16,V]`, dense.
    pub j_regressor: Vec<f64>,
    /// LBS weights `[V,16]`.
    pub weights: Vec<f64>,
    /// Parent of each joint (`None` for the root, joint 0).
    pub parents: [Option<usize>; NUM_JOINTS],
    /// Triangles (vertex indices), counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// Mean pose (45), the relaxed hand.
    pub hands_mean: [f64; NUM_POSE],
    /// PCA pose basis `[k,45]` (rows are components).
    pub hands_components: Vec<f64>,
    /// Fingertip vertex ids: thumb, index, middle, ring, pinky.
    pub fingertip_ids: [usize; 5],
    /// Right or left.
    pub side: Side,
    /// Pose convention (see [`LoadOptions::flat_hand_mean`]).
    pub flat_hand_mean: bool,
    /// Quantities derived from the arrays by [`HandModel::derive`].
    pub(crate) derived: Derived,
    /// Set when [`HandModel::fix_left_shapedirs`] negated the shapedirs x rows.
    pub(crate) left_fix_applied: bool,
}

/// What the forward pass precomputes from the arrays (recomputed by [`HandModel::derive`]).
#[derive(Debug, Clone, Default)]
pub(crate) struct Derived {
    /// non-zero regressor entries (joint, vertex, weight).
    pub(crate) j_regressor_sparse: Vec<(usize, usize, f64)>,
    /// rest joints J_regressor·v_template `[16,3]`.
    pub(crate) j_template: [[f64; 3]; NUM_JOINTS],
    /// ∂J/∂β = J_regressor·shapedirs `[16,3,10]`.
    pub(crate) joint_shapedirs: Vec<f64>,
    /// The vertices in blocks of four, structure-of-arrays (see [`crate::blocks`]).
    pub(crate) blocks: Blocks,
    /// Identifies this derivation: a [`crate::forward::HandJacobian`] filled for one pattern id
    /// keeps its structural zeros, so later evaluations write only the non-zero entries.
    pub(crate) pattern_id: u64,
}

fn float_array(raw: &RawModel, key: &str) -> Result<(Vec<usize>, Vec<f64>), ModelError> {
    let a = raw.arrays.get(key).ok_or_else(|| ModelError::MissingKey { key: key.into() })?;
    let data = match &a.data {
        ArrayData::Float(v) => v.clone(),
        ArrayData::Int(_) => {
            return Err(ModelError::WrongDtype { key: key.into(), found: a.dtype.clone(), expected: "float (f4/f8)".into() })
        }
    };
    if let Some((index, &value)) = data.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(ModelError::NonFinite { key: key.into(), index, value });
    }
    Ok((a.shape.clone(), data))
}

fn int_array(raw: &RawModel, key: &str) -> Result<(Vec<usize>, Vec<i64>), ModelError> {
    let a = raw.arrays.get(key).ok_or_else(|| ModelError::MissingKey { key: key.into() })?;
    match &a.data {
        ArrayData::Int(v) => Ok((a.shape.clone(), v.clone())),
        ArrayData::Float(_) => Err(ModelError::WrongDtype { key: key.into(), found: a.dtype.clone(), expected: "integer".into() }),
    }
}

fn expect_shape(key: &str, found: &[usize], expected: &[usize], words: &str) -> Result<(), ModelError> {
    if found == expected {
        Ok(())
    } else {
        Err(ModelError::WrongShape { key: key.into(), found: found.to_vec(), expected: words.into() })
    }
}

/// `kintree_table` `[2,16]` of a tree: row 0 parents (root 2³²−1, as MANO stores it), row 1 ids.
pub(crate) fn kintree_table(parents: &[Option<usize>; NUM_JOINTS]) -> Vec<i64> {
    let row0 = parents.iter().map(|p| p.map_or(ROOT_PARENT_MARKER, |p| p as i64));
    row0.chain(0..NUM_JOINTS as i64).collect()
}

/// Parents from `kintree_table` `[2,16]`: row 0 parents (root = 2³²−1 or −1), row 1 joint ids.
fn parents_from_kintree(shape: &[usize], k: &[i64]) -> Result<[Option<usize>; NUM_JOINTS], ModelError> {
    expect_shape("kintree_table", shape, &[2, NUM_JOINTS], "[2, 16]")?;
    let mut parents = [None; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        if k[NUM_JOINTS + j] != j as i64 {
            return Err(ModelError::BadParents { joint: j, parent: k[j], why: "joint ids in row 1 are not 0..15 in order" });
        }
        let p = k[j];
        if j == 0 {
            if p != ROOT_PARENT_MARKER && p != -1 {
                return Err(ModelError::BadParents { joint: 0, parent: p, why: "the root must have no parent" });
            }
            continue;
        }
        if p < 0 || p >= j as i64 {
            return Err(ModelError::BadParents { joint: j, parent: p, why: "a parent must be an earlier joint" });
        }
        parents[j] = Some(p as usize);
    }
    Ok(parents)
}

impl HandModel {
    /// Loads and validates a model file (original MANO `.pkl` or `.npz`).
    ///
    /// A left model whose file name contains `LEFT` (any case) gets MANO_LEFT's shapedirs fix
    /// ([`HandModel::fix_left_shapedirs`]) when the right model sits beside it under the same
    /// name with `RIGHT` (as the MANO download unpacks: `MANO_LEFT.pkl`, `MANO_RIGHT.pkl`);
    /// [`HandModel::left_fix_applied`] tells whether it was.
    pub fn load(path: &Path, opts: &LoadOptions) -> Result<Self, ModelError> {
        let raw = crate::io::read_raw(path)?;
        let mut opts = opts.clone();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if opts.side.is_none() {
            opts.side = Some(if name.to_lowercase().contains("left") { Side::Left } else { Side::Right });
        }
        let mut model = Self::from_raw(&raw, &opts)?;
        if model.side == Side::Left {
            let sibling = [("LEFT", "RIGHT"), ("left", "right"), ("Left", "Right")]
                .iter()
                .find(|(l, _)| name.contains(l))
                .map(|(l, r)| name.replace(l, r));
            if let Some(right_path) = sibling.map(|n| path.with_file_name(n)).filter(|p| p.is_file()) {
                let right = Self::load(&right_path, &LoadOptions { side: Some(Side::Right), ..opts.clone() })?;
                model.fix_left_shapedirs(&right);
            }
        }
        Ok(model)
    }

    /// Whether MANO_LEFT's shapedirs fix was applied to this model.
    pub fn left_fix_applied(&self) -> bool {
        self.left_fix_applied
    }

    /// Validates raw arrays and builds the model (see [`ModelError`] for every check).
    pub fn from_raw(raw: &RawModel, opts: &LoadOptions) -> Result<Self, ModelError> {
        let (s, v_template) = float_array(raw, "v_template")?;
        let n = *s.first().unwrap_or(&0);
        expect_shape("v_template", &s, &[n, 3], "[V, 3]")?;
        if n == 0 {
            return Err(ModelError::WrongShape { key: "v_template".into(), found: s, expected: "[V, 3] with V > 0".into() });
        }
        let (s, shapedirs) = float_array(raw, "shapedirs")?;
        expect_shape("shapedirs", &s, &[n, 3, NUM_BETAS], "[V, 3, 10]")?;
        let (s, posedirs) = float_array(raw, "posedirs")?;
        expect_shape("posedirs", &s, &[n, 3, NUM_POSE_FEATURES], "[V, 3, 135]")?;
        let (s, j_regressor) = float_array(raw, "J_regressor")?;
        expect_shape("J_regressor", &s, &[NUM_JOINTS, n], "[16, V]")?;
        let (s, weights) = float_array(raw, "weights")?;
        expect_shape("weights", &s, &[n, NUM_JOINTS], "[V, 16]")?;
        let (s, k) = int_array(raw, "kintree_table")?;
        let parents = parents_from_kintree(&s, &k)?;
        let (s, f) = int_array(raw, "f")?;
        let nf = *s.first().unwrap_or(&0);
        expect_shape("f", &s, &[nf, 3], "[F, 3]")?;
        let mut faces = Vec::with_capacity(nf);
        for (face, tri) in f.chunks_exact(3).enumerate() {
            let mut t = [0u32; 3];
            for (c, &idx) in tri.iter().enumerate() {
                if idx < 0 || idx as u64 >= n as u64 {
                    return Err(ModelError::FaceIndexOutOfRange { face, index: idx as u64, n_vertices: n });
                }
                t[c] = idx as u32;
            }
            faces.push(t);
        }
        let (s, hm) = float_array(raw, "hands_mean")?;
        expect_shape("hands_mean", &s, &[NUM_POSE], "[45]")?;
        let mut hands_mean = [0.0; NUM_POSE];
        hands_mean.copy_from_slice(&hm);
        let (s, hands_components) = float_array(raw, "hands_components")?;
        let kc = *s.first().unwrap_or(&0);
        if s.len() != 2 || s[1] != NUM_POSE || kc > NUM_POSE {
            return Err(ModelError::WrongShape { key: "hands_components".into(), found: s, expected: "[k, 45], k ≤ 45".into() });
        }
        let fingertip_ids = match (opts.fingertip_ids, raw.arrays.get("fingertip_ids")) {
            (Some(ids), _) => ids,
            (None, Some(RawArray { data: ArrayData::Int(v), shape, .. })) if shape == &[5] => {
                let mut ids = [0usize; 5];
                for (d, &x) in ids.iter_mut().zip(v) {
                    *d = usize::try_from(x).map_err(|_| ModelError::FingertipOutOfRange { index: usize::MAX, n_vertices: n })?;
                }
                ids
            }
            (None, Some(a)) => {
                return Err(ModelError::WrongShape { key: "fingertip_ids".into(), found: a.shape.clone(), expected: "[5] integers".into() })
            }
            (None, None) => SMPLX_FINGERTIPS,
        };
        if let Some(&index) = fingertip_ids.iter().find(|&&i| i >= n) {
            return Err(ModelError::FingertipOutOfRange { index, n_vertices: n });
        }
        let mut m = HandModel {
            n_vertices: n,
            v_template,
            shapedirs,
            posedirs,
            j_regressor,
            weights,
            parents,
            faces,
            hands_mean,
            hands_components,
            fingertip_ids,
            side: opts.side.unwrap_or(Side::Right),
            flat_hand_mean: opts.flat_hand_mean,
            derived: Derived::default(),
            left_fix_applied: false,
        };
        m.derive();
        Ok(m)
    }

    /// Recomputes the derived quantities after the arrays changed.
    pub fn derive(&mut self) {
        let n = self.n_vertices;
        self.derived.j_regressor_sparse = (0..NUM_JOINTS)
            .flat_map(|j| (0..n).map(move |v| (j, v)))
            .filter_map(|(j, v)| {
                let w = self.j_regressor[j * n + v];
                (w != 0.0).then_some((j, v, w))
            })
            .collect();
        self.derived.j_template = [[0.0; 3]; NUM_JOINTS];
        self.derived.joint_shapedirs = vec![0.0; NUM_JOINTS * 3 * NUM_BETAS];
        for &(j, v, w) in &self.derived.j_regressor_sparse {
            for c in 0..3 {
                self.derived.j_template[j][c] += w * self.v_template[v * 3 + c];
                for b in 0..NUM_BETAS {
                    self.derived.joint_shapedirs[(j * 3 + c) * NUM_BETAS + b] += w * self.shapedirs[(v * 3 + c) * NUM_BETAS + b];
                }
            }
        }
        self.derived.blocks = blocks::build(&self.weights, &self.v_template, &self.shapedirs, &self.posedirs, &self.parents);
        static NEXT_ID: AtomicU64 = AtomicU64::new(1);
        self.derived.pattern_id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
    }

    /// An id of this model's derived data, new each time it is built (a load, a rebuild): a
    /// cache key for results of the forward pass (clones share it, as they share the data).
    pub fn id(&self) -> u64 {
        self.derived.pattern_id
    }

    /// Rest joints J_regressor·v_template `[16][3]` (β = 0), metres.
    pub fn rest_joints(&self) -> [[f64; 3]; NUM_JOINTS] {
        self.derived.j_template
    }

    /// Rest joints for shape β: J(β) = J_regressor·(v_template + shapedirs·β).
    pub fn joints_for_shape(&self, betas: &[f64; NUM_BETAS]) -> [[f64; 3]; NUM_JOINTS] {
        let mut j = self.derived.j_template;
        for (k, jk) in j.iter_mut().enumerate() {
            for (c, x) in jk.iter_mut().enumerate() {
                let row = &self.derived.joint_shapedirs[(k * 3 + c) * NUM_BETAS..][..NUM_BETAS];
                *x += row.iter().zip(betas).map(|(a, b)| a * b).sum::<f64>();
            }
        }
        j
    }

    /// The model as raw arrays with MANO's keys (f64, dense J_regressor, `f` as u32,
    /// `kintree_table` as i64 with root 2³²−1), plus `fingertip_ids`. The order is fixed.
    pub fn to_raw(&self) -> Vec<(&'static str, RawArray)> {
        let n = self.n_vertices;
        let fl = |shape: Vec<usize>, v: &[f64]| RawArray { shape, dtype: "<f8".into(), data: ArrayData::Float(v.to_vec()) };
        let kt = kintree_table(&self.parents);
        let f: Vec<i64> = self.faces.iter().flat_map(|t| t.iter().map(|&i| i as i64)).collect();
        let k = self.hands_components.len() / NUM_POSE;
        vec![
            ("v_template", fl(vec![n, 3], &self.v_template)),
            ("shapedirs", fl(vec![n, 3, NUM_BETAS], &self.shapedirs)),
            ("posedirs", fl(vec![n, 3, NUM_POSE_FEATURES], &self.posedirs)),
            ("J_regressor", fl(vec![NUM_JOINTS, n], &self.j_regressor)),
            ("weights", fl(vec![n, NUM_JOINTS], &self.weights)),
            ("kintree_table", RawArray { shape: vec![2, NUM_JOINTS], dtype: "<i8".into(), data: ArrayData::Int(kt) }),
            ("f", RawArray { shape: vec![self.faces.len(), 3], dtype: "<u4".into(), data: ArrayData::Int(f) }),
            ("hands_components", fl(vec![k, NUM_POSE], &self.hands_components)),
            ("hands_mean", fl(vec![NUM_POSE], &self.hands_mean)),
            (
                "fingertip_ids",
                RawArray {
                    shape: vec![5],
                    dtype: "<i8".into(),
                    data: ArrayData::Int(self.fingertip_ids.iter().map(|&i| i as i64).collect()),
                },
            ),
        ]
    }

    /// Writes the model as `.npz` with the standard keys (see [`HandModel::to_raw`]).
    pub fn to_npz_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let raw = self.to_raw();
        let refs: Vec<(&str, &RawArray)> = raw.iter().map(|(k, a)| (*k, a)).collect();
        crate::io::npz::encode(&refs)
    }

    /// The mirror image of this model in the plane x = 0 (right ↔ left): S = diag(−1, 1, 1)
    /// applied to v_template and the x rows of shapedirs; posedirs follow R' = S R S, i.e.
    /// P'[v, c, (a, b)] = s_c s_a s_b P[v, c, (a, b)]; hands_mean and hands_components map each
    /// rotation vector (a, b, c) to (a, −b, −c); faces are reversed to stay outward.
    /// With [`crate::HandParams::mirrored`] parameters it gives the mirrored mesh exactly.
    pub fn mirrored(&self) -> HandModel {
        let mut m = self.clone();
        let s = [-1.0, 1.0, 1.0];
        for v in 0..m.n_vertices {
            m.v_template[3 * v] = -m.v_template[3 * v];
            for b in 0..NUM_BETAS {
                m.shapedirs[v * 3 * NUM_BETAS + b] = -m.shapedirs[v * 3 * NUM_BETAS + b];
            }
            for c in 0..3 {
                for f in 0..NUM_POSE_FEATURES {
                    let (a, b) = ((f % 9) / 3, f % 3);
                    m.posedirs[(v * 3 + c) * NUM_POSE_FEATURES + f] *= s[c] * s[a] * s[b];
                }
            }
        }
        let flip = |x: &mut [f64]| {
            for r in x.chunks_exact_mut(3) {
                r[1] = -r[1];
                r[2] = -r[2];
            }
        };
        flip(&mut m.hands_mean);
        flip(&mut m.hands_components);
        for f in &mut m.faces {
            f.swap(1, 2);
        }
        m.side = match self.side {
            Side::Right => Side::Left,
            Side::Left => Side::Right,
        };
        m.derive();
        m
    }

    /// MANO_LEFT's shapedirs x-sign fix (as smplx applies it): the x rows `shapedirs[:,0,:]` of
    /// a mirrored model must be the negated right ones, but MANO_LEFT ships them equal to the
    /// right's. When Σ|left − right| over the x rows is below 1, negate them. Returns whether
    /// it did.
    pub fn fix_left_shapedirs(&mut self, right: &HandModel) -> bool {
        if self.side != Side::Left || right.n_vertices != self.n_vertices {
            return false;
        }
        let x_rows = |m: &HandModel| -> Vec<f64> {
            (0..m.n_vertices).flat_map(|v| m.shapedirs[v * 3 * NUM_BETAS..][..NUM_BETAS].to_vec()).collect()
        };
        let (l, r) = (x_rows(self), x_rows(right));
        let same: f64 = l.iter().zip(&r).map(|(a, b)| (a - b).abs()).sum();
        if same < 1.0 {
            for v in 0..self.n_vertices {
                for x in &mut self.shapedirs[v * 3 * NUM_BETAS..][..NUM_BETAS] {
                    *x = -*x;
                }
            }
            self.derive();
            self.left_fix_applied = true;
            return true;
        }
        false
    }
}
