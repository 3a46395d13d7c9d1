//! Errors of the hand-model crate: one enum, one variant per problem a file or a caller can
//! have, with the offending values in named fields.

use std::path::PathBuf;

/// Everything that can go wrong loading, validating or evaluating a hand model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The file could not be read or written.
    #[error("cannot access {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The extension / magic bytes name no supported model format.
    #[error("unknown model format (expected a MANO .pkl or an .npz): {path}")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The pickle stream is malformed, truncated or uses something the reader does not allow.
    #[error("invalid pickle")]
    Pickle(#[from] crate::io::pickle::PickleError),
    /// The `.npz` archive or one of its `.npy` members is malformed.
    #[error("npz: member {member:?}: {message}")]
    Npz {
        /// The array name (empty when the archive itself is bad).
        member: String,
        /// What the decoder said.
        message: String,
    },
    /// A pickled object does not have the structure its class should have.
    #[error("key {key:?}: {why}")]
    BadObject {
        /// The MANO key whose value is bad.
        key: String,
        /// What is wrong.
        why: String,
    },
    /// A required array is absent.
    #[error("missing key {key:?}")]
    MissingKey {
        /// The MANO key, e.g. `v_template`.
        key: String,
    },
    /// An array has the wrong shape.
    #[error("key {key:?}: shape {found:?}, expected {expected}")]
    WrongShape {
        /// The MANO key.
        key: String,
        /// What the file has.
        found: Vec<usize>,
        /// What is required, in words (e.g. "`[V, 3]`").
        expected: String,
    },
    /// An array has an element type that cannot hold this key's values.
    #[error("key {key:?}: dtype {found}, expected {expected}")]
    WrongDtype {
        /// The MANO key.
        key: String,
        /// The file's dtype (numpy notation).
        found: String,
        /// What is accepted.
        expected: String,
    },
    /// A value is NaN or infinite.
    #[error("key {key:?}: non-finite value {value} at flat index {index}")]
    NonFinite {
        /// The MANO key.
        key: String,
        /// Flat (row-major) index of the first bad value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The kinematic tree is not MANO's 16-joint tree rooted at joint 0.
    #[error("bad kinematic tree: joint {joint} has parent {parent} ({why})")]
    BadParents {
        /// The joint.
        joint: usize,
        /// Its parent as stored.
        parent: i64,
        /// What is wrong.
        why: &'static str,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {index}, but the model has {n_vertices} vertices")]
    FaceIndexOutOfRange {
        /// Face number.
        face: usize,
        /// The bad vertex index.
        index: u64,
        /// Number of vertices.
        n_vertices: usize,
    },
    /// A fingertip vertex id is out of range.
    #[error("fingertip vertex {index} out of range (model has {n_vertices} vertices)")]
    FingertipOutOfRange {
        /// The bad id.
        index: usize,
        /// Number of vertices.
        n_vertices: usize,
    },
    /// A parameter vector has the wrong length or a non-finite entry.
    #[error("parameters: {0}")]
    BadParams(String),
}
