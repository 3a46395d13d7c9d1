//! The original MANO `.pkl` (`MANO_RIGHT.pkl`, `MANO_LEFT.pkl`): a Python 2 protocol-2 pickle of
//! a dict whose values are numpy arrays (`_reconstruct` + BUILD state
//! `(version, shape, dtype, is_fortran, raw bytes)`), chumpy `Ch` (state dict, array under `x`),
//! chumpy `Select` (value = `a.ravel()[idxs].reshape(preferred_shape)`), scipy `csc_matrix`
//! (state `data`, `indices`, `indptr`, `_shape`) and strings. REFERENCE.md §1.
//!
//! Decoded with the data-only interpreter in [`super::pickle`]; no Python, no conversion step.

use super::pickle::{self, Global, Object, Value};
use super::{ArrayData, RawArray, RawModel};
use crate::error::ModelError;

/// Decodes MANO pickle bytes into raw arrays (dense, C order) and strings.
pub fn decode(bytes: &[u8]) -> Result<RawModel, ModelError> {
    let root = pickle::parse(bytes)?;
    let Value::Dict(entries) = root else {
        return Err(ModelError::BadObject { key: String::new(), why: "top level is not a dict".into() });
    };
    let mut out = RawModel::default();
    for (k, v) in entries.borrow().iter() {
        let key = match k.as_bytes() {
            Some(b) => String::from_utf8_lossy(b).into_owned(),
            None => return Err(ModelError::BadObject { key: format!("{k:?}"), why: "non-string key".into() }),
        };
        match v {
            Value::Bytes(_) | Value::Str(_) => {
                let s = String::from_utf8_lossy(v.as_bytes().unwrap_or_default()).into_owned();
                out.strings.insert(key, s);
            }
            _ => {
                let a = to_array(&key, v)?;
                out.arrays.insert(key, a);
            }
        }
    }
    Ok(out)
}

/// Largest sparse matrix densified (elements): MANO's J_regressor has 16 × 778.
const MAX_DENSE_ELEMENTS: usize = 1 << 26;

/// Product of the dimensions, or an error when it overflows.
fn element_count(key: &str, shape: &[usize]) -> Result<usize, ModelError> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).ok_or_else(|| bad(key, format!("shape {shape:?} overflows")))
}

fn bad(key: &str, why: impl Into<String>) -> ModelError {
    ModelError::BadObject { key: key.to_owned(), why: why.into() }
}

/// Any array-valued entry → dense C-ordered array.
fn to_array(key: &str, v: &Value) -> Result<RawArray, ModelError> {
    let Value::Object(o) = v else {
        return Err(bad(key, format!("unsupported value {}", kind(v))));
    };
    let o = o.borrow();
    match o.class {
        Global::Ndarray => ndarray(key, &o),
        Global::ChumpyCh => {
            let x = state_field(key, &o, "x")?;
            to_array(key, &x)
        }
        Global::ChumpySelect => select(key, &o),
        Global::CscMatrix => csc(key, &o),
        other => Err(bad(key, format!("object of class {other:?} is not an array"))),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::None => "None",
        Value::Bool(_) => "bool",
        Value::Int(_) => "int",
        Value::Float(_) => "float",
        Value::Bytes(_) | Value::Str(_) => "string",
        Value::Tuple(_) => "tuple",
        Value::List(_) => "list",
        Value::Dict(_) => "dict",
        Value::Global(_) => "class",
        Value::Object(_) => "object",
    }
}

/// The value stored under `name` in an object's state dict.
fn state_field(key: &str, o: &Object, name: &str) -> Result<Value, ModelError> {
    let Some(Value::Dict(d)) = &o.state else {
        return Err(bad(key, format!("{:?} object has no state dict", o.class)));
    };
    let found = d.borrow().iter().find(|(k, _)| k.as_bytes() == Some(name.as_bytes())).map(|(_, v)| v.clone());
    found.ok_or_else(|| bad(key, format!("{:?} state has no {name:?}", o.class)))
}

fn int(key: &str, v: &Value, what: &str) -> Result<i64, ModelError> {
    match v {
        Value::Int(i) => Ok(*i),
        Value::Bool(b) => Ok(*b as i64),
        _ => Err(bad(key, format!("{what} is a {}, expected an integer", kind(v)))),
    }
}

fn shape_of(key: &str, v: &Value) -> Result<Vec<usize>, ModelError> {
    let Value::Tuple(t) = v else {
        return Err(bad(key, format!("shape is a {}", kind(v))));
    };
    t.iter()
        .map(|d| {
            let n = int(key, d, "shape entry")?;
            usize::try_from(n).map_err(|_| bad(key, format!("negative dimension {n}")))
        })
        .collect()
}

/// numpy dtype: (kind char, bytes per element, byte order char) from `dtype('f8', 0, 1)` + state.
fn dtype(key: &str, v: &Value) -> Result<(char, usize, char), ModelError> {
    let Value::Object(o) = v else {
        return Err(bad(key, format!("dtype is a {}", kind(v))));
    };
    let o = o.borrow();
    if o.class != Global::Dtype {
        return Err(bad(key, "dtype field is not a numpy.dtype"));
    }
    let name = o.args.first().and_then(|a| a.as_bytes()).ok_or_else(|| bad(key, "dtype without a name"))?;
    let name = String::from_utf8_lossy(name).into_owned();
    let mut chars = name.chars();
    let kind_char = chars.next().ok_or_else(|| bad(key, "empty dtype name"))?;
    let size: usize = chars.as_str().parse().map_err(|_| ModelError::WrongDtype {
        key: key.to_owned(),
        found: name.clone(),
        expected: "a numeric dtype (f4, f8, i4, i8, u4, …)".into(),
    })?;
    let order = match &o.state {
        Some(Value::Tuple(t)) => t.get(1).and_then(|b| b.as_bytes()).and_then(|b| b.first().copied()).unwrap_or(b'<') as char,
        _ => '<',
    };
    Ok((kind_char, size, order))
}

/// Element bytes → widened values.
fn convert(key: &str, raw: &[u8], (kind_char, size, order): (char, usize, char), n: usize) -> Result<ArrayData, ModelError> {
    let dtype_name = format!("{order}{kind_char}{size}");
    if n.checked_mul(size) != Some(raw.len()) {
        return Err(bad(key, format!("{} data bytes for {n} elements of {dtype_name}", raw.len())));
    }
    let big = order == '>';
    let word = |c: &[u8]| -> [u8; 8] {
        let mut b = [0u8; 8];
        if big {
            for (i, x) in c.iter().rev().enumerate() {
                b[i] = *x;
            }
        } else {
            b[..c.len()].copy_from_slice(c);
        }
        b
    };
    let chunks = raw.chunks_exact(size.max(1));
    Ok(match (kind_char, size) {
        ('f', 8) => ArrayData::Float(chunks.map(|c| f64::from_le_bytes(word(c))).collect()),
        ('f', 4) => ArrayData::Float(chunks.map(|c| f32::from_le_bytes(word(c)[..4].try_into().unwrap_or([0; 4])) as f64).collect()),
        ('i', 1 | 2 | 4 | 8) => ArrayData::Int(
            chunks
                .map(|c| {
                    let w = word(c);
                    let shift = 64 - 8 * size as u32;
                    (i64::from_le_bytes(w) << shift) >> shift
                })
                .collect(),
        ),
        ('u' | 'b', 1 | 2 | 4 | 8) => {
            let vals: Vec<u64> = chunks.map(|c| u64::from_le_bytes(word(c))).collect();
            // u8 values above i64::MAX do not occur in model files except as the root marker
            // 2³²−1, which fits.
            ArrayData::Int(vals.into_iter().map(|x| x as i64).collect())
        }
        _ => {
            return Err(ModelError::WrongDtype {
                key: key.to_owned(), found: dtype_name, expected: "f4, f8, i1–i8, u1–u8 or bool".into()
            })
        }
    })
}

/// numpy ndarray state: (version, shape, dtype, is_fortran, raw).
fn ndarray(key: &str, o: &Object) -> Result<RawArray, ModelError> {
    let Some(Value::Tuple(st)) = &o.state else {
        return Err(bad(key, "ndarray without a state tuple"));
    };
    let (shape_v, dtype_v, fortran_v, raw_v) = match st.len() {
        5 => (&st[1], &st[2], &st[3], &st[4]),
        4 => (&st[0], &st[1], &st[2], &st[3]),
        n => return Err(bad(key, format!("ndarray state of {n} items"))),
    };
    let shape = shape_of(key, shape_v)?;
    let dt = dtype(key, dtype_v)?;
    let fortran = int(key, fortran_v, "is_fortran")? != 0;
    let raw = raw_v.as_bytes().ok_or_else(|| bad(key, "ndarray data is not raw bytes (object arrays are not supported)"))?;
    let n = element_count(key, &shape)?;
    let mut data = convert(key, raw, dt, n)?;
    if fortran && shape.len() > 1 {
        data = super::fortran_to_c(&data, &shape);
    }
    Ok(RawArray { shape, dtype: format!("{}{}{}", dt.2, dt.0, dt.1), data })
}

/// chumpy Select: a.ravel()[idxs].reshape(preferred_shape).
fn select(key: &str, o: &Object) -> Result<RawArray, ModelError> {
    let a = to_array(key, &state_field(key, o, "a")?)?;
    let idxs = to_array(key, &state_field(key, o, "idxs")?)?;
    let shape = shape_of(key, &state_field(key, o, "preferred_shape")?)?;
    let ArrayData::Int(idxs) = idxs.data else {
        return Err(bad(key, "Select idxs are not integers"));
    };
    if idxs.len() != element_count(key, &shape)? {
        return Err(bad(key, format!("Select of {} indices into shape {shape:?}", idxs.len())));
    }
    let n = a.len();
    let pick = |i: i64| usize::try_from(i).ok().filter(|&i| i < n).ok_or_else(|| bad(key, format!("Select index {i} out of range {n}")));
    let data = match &a.data {
        ArrayData::Float(v) => ArrayData::Float(idxs.iter().map(|&i| pick(i).map(|i| v[i])).collect::<Result<_, _>>()?),
        ArrayData::Int(v) => ArrayData::Int(idxs.iter().map(|&i| pick(i).map(|i| v[i])).collect::<Result<_, _>>()?),
    };
    Ok(RawArray { shape, dtype: a.dtype, data })
}

/// scipy csc_matrix → dense (m × n), C order.
fn csc(key: &str, o: &Object) -> Result<RawArray, ModelError> {
    let shape = shape_of(key, &state_field(key, o, "_shape")?)?;
    let [m, n] = shape[..] else {
        return Err(bad(key, format!("csc_matrix of shape {shape:?}")));
    };
    if element_count(key, &shape)? > MAX_DENSE_ELEMENTS {
        return Err(bad(key, format!("csc_matrix of shape {shape:?} is too large to densify")));
    }
    let data = to_array(key, &state_field(key, o, "data")?)?;
    let indices = to_array(key, &state_field(key, o, "indices")?)?;
    let indptr = to_array(key, &state_field(key, o, "indptr")?)?;
    let (ArrayData::Int(indices), ArrayData::Int(indptr)) = (&indices.data, &indptr.data) else {
        return Err(bad(key, "csc_matrix indices/indptr are not integers"));
    };
    let vals: Vec<f64> = match &data.data {
        ArrayData::Float(v) => v.clone(),
        ArrayData::Int(v) => v.iter().map(|&x| x as f64).collect(),
    };
    if indptr.len() != n + 1 || indptr[0] != 0 || indptr.windows(2).any(|w| w[1] < w[0]) {
        return Err(bad(key, "csc_matrix indptr is not a non-decreasing list of n+1 offsets from 0"));
    }
    let nnz = indptr[n] as usize;
    if indices.len() != nnz || vals.len() != nnz {
        return Err(bad(key, format!("csc_matrix has {nnz} entries by indptr, {} indices, {} values", indices.len(), vals.len())));
    }
    let mut dense = vec![0.0; m * n];
    for col in 0..n {
        for k in indptr[col] as usize..indptr[col + 1] as usize {
            let row = usize::try_from(indices[k])
                .ok()
                .filter(|&r| r < m)
                .ok_or_else(|| bad(key, format!("csc row index {} out of range {m}", indices[k])))?;
            dense[row * n + col] += vals[k];
        }
    }
    Ok(RawArray { shape: vec![m, n], dtype: data.dtype, data: ArrayData::Float(dense) })
}
