//! Model files: the original MANO pickle, `.npz` (the smplx-style converted form, also the
//! built-in hand's format), and the raw arrays both decode to before validation.

pub mod mano_pkl;
pub mod npz;
pub mod pickle;

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::ModelError;

/// Element values of a raw array, widened: floats to f64, integers (and bools) to i64.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// f2/f4/f8 values.
    Float(Vec<f64>),
    /// i1…i8, u1…u8 and bool values.
    Int(Vec<i64>),
}

/// A dense, C-ordered array as found in a file, with the file's dtype name (e.g. `<f8`).
#[derive(Debug, Clone, PartialEq)]
pub struct RawArray {
    /// Shape.
    pub shape: Vec<usize>,
    /// The file's dtype, for messages.
    pub dtype: String,
    /// Values in C order.
    pub data: ArrayData,
}

impl RawArray {
    /// Number of elements implied by the shape.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the array holds no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The arrays of a model file by key (sorted, so listings are stable), plus string entries
/// such as `bs_style`.
#[derive(Debug, Clone, Default)]
pub struct RawModel {
    /// Numeric arrays.
    pub arrays: BTreeMap<String, RawArray>,
    /// String entries.
    pub strings: BTreeMap<String, String>,
}

/// Reads a model file, choosing the decoder by magic bytes (pickle `\x80`, zip `PK`), then by
/// extension.
pub fn read_raw(path: &Path) -> Result<RawModel, ModelError> {
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io { path: path.to_owned(), source })?;
    decode_raw(&bytes).map_err(|e| match e {
        ModelError::UnknownFormat { .. } => ModelError::UnknownFormat { path: path.to_owned() },
        e => e,
    })
}

/// Decodes model bytes (pickle or npz) by their magic bytes.
pub fn decode_raw(bytes: &[u8]) -> Result<RawModel, ModelError> {
    if bytes.starts_with(b"PK") {
        npz::decode(bytes)
    } else if bytes.first() == Some(&0x80) || bytes.first() == Some(&b'(') || bytes.first() == Some(&b'}') {
        mano_pkl::decode(bytes)
    } else {
        Err(ModelError::UnknownFormat { path: Default::default() })
    }
}

/// Reorders Fortran-ordered (column-major) values of `shape` into C order.
pub(crate) fn fortran_to_c(data: &ArrayData, shape: &[usize]) -> ArrayData {
    let n: usize = shape.iter().product();
    // Fortran strides: s_0 = 1, s_k = s_{k−1}·shape_{k−1}.
    let mut f_strides = vec![1usize; shape.len()];
    for k in 1..shape.len() {
        f_strides[k] = f_strides[k - 1] * shape[k - 1];
    }
    let src_index = |mut c: usize| {
        let mut idx = 0;
        for k in (0..shape.len()).rev() {
            idx += (c % shape[k]) * f_strides[k];
            c /= shape[k];
        }
        idx
    };
    match data {
        ArrayData::Float(v) => ArrayData::Float((0..n).map(|c| v[src_index(c)]).collect()),
        ArrayData::Int(v) => ArrayData::Int((0..n).map(|c| v[src_index(c)]).collect()),
    }
}
