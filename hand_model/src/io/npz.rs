//! `.npz` model files: the MANO keys as NumPy arrays (the smplx-style converted form). The
//! `J_regressor` may be dense, or sparse in scipy's CSC arrays stored as the members
//! `J_regressor_data`, `J_regressor_indices`, `J_regressor_indptr`, `J_regressor_shape` (what a
//! converter gets by saving `csc.data`, `csc.indices`, … under those names). Writing is
//! deterministic: fixed member order, fixed timestamps, deflate — the same arrays give the same
//! bytes.

use std::io::{Cursor, Write};

use npyz::npz::{NpzArchive, NpzWriter};
use npyz::{DType, TypeChar, WriterBuilder};

use super::{ArrayData, RawArray, RawModel};
use crate::error::ModelError;

fn npz_err(member: &str, e: impl std::fmt::Display) -> ModelError {
    ModelError::Npz { member: member.to_owned(), message: e.to_string() }
}

/// Decodes npz bytes to raw arrays.
pub fn decode(bytes: &[u8]) -> Result<RawModel, ModelError> {
    let mut npz = NpzArchive::new(Cursor::new(bytes)).map_err(|e| npz_err("", e))?;
    let names: Vec<String> = npz.array_names().map(str::to_owned).collect();
    let mut out = RawModel::default();
    for name in &names {
        // Inflate the member in one go (npyz would otherwise pull it through the zip reader a
        // few bytes at a time), then parse the .npy from memory.
        let mut member = Vec::new();
        {
            use std::io::Read;
            let mut zf = npz.zip_archive().by_name(&npyz::npz::file_name_from_array_name(name)).map_err(|e| npz_err(name, e))?;
            zf.read_to_end(&mut member).map_err(|e| npz_err(name, e))?;
        }
        let file = npyz::NpyFile::new(&member[..]).map_err(|e| npz_err(name, e))?;
        let shape: Vec<usize> = file.shape().iter().map(|&d| d as usize).collect();
        let fortran = file.order() == npyz::Order::Fortran;
        let DType::Plain(ts) = file.dtype() else {
            return Err(npz_err(name, "structured dtype"));
        };
        let dtype = ts.to_string();
        let data = match (ts.type_char(), ts.size_field()) {
            (TypeChar::Float, 8) => ArrayData::Float(file.into_vec::<f64>().map_err(|e| npz_err(name, e))?),
            (TypeChar::Float, 4) => {
                ArrayData::Float(file.into_vec::<f32>().map_err(|e| npz_err(name, e))?.into_iter().map(f64::from).collect())
            }
            (TypeChar::Int, 8) => ArrayData::Int(file.into_vec::<i64>().map_err(|e| npz_err(name, e))?),
            (TypeChar::Int, 4) => {
                ArrayData::Int(file.into_vec::<i32>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::Int, 2) => {
                ArrayData::Int(file.into_vec::<i16>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::Int, 1) => ArrayData::Int(file.into_vec::<i8>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect()),
            (TypeChar::Uint, 8) => {
                ArrayData::Int(file.into_vec::<u64>().map_err(|e| npz_err(name, e))?.into_iter().map(|x| x as i64).collect())
            }
            (TypeChar::Uint, 4) => {
                ArrayData::Int(file.into_vec::<u32>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::Uint, 2) => {
                ArrayData::Int(file.into_vec::<u16>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::Uint, 1) => {
                ArrayData::Int(file.into_vec::<u8>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::Bool, 1) => {
                ArrayData::Int(file.into_vec::<bool>().map_err(|e| npz_err(name, e))?.into_iter().map(i64::from).collect())
            }
            (TypeChar::ByteStr | TypeChar::UnicodeStr, _) => continue, // e.g. bs_style stored as a string array
            _ => return Err(ModelError::WrongDtype { key: name.clone(), found: dtype, expected: "a numeric dtype".into() }),
        };
        let mut a = RawArray { shape, dtype, data };
        if a.data_len() != a.len() {
            return Err(npz_err(name, format!("{} values for shape {:?}", a.data_len(), a.shape)));
        }
        if fortran && a.shape.len() > 1 {
            a.data = super::fortran_to_c(&a.data, &a.shape);
        }
        out.arrays.insert(name.clone(), a);
    }
    densify_sparse_regressor(&mut out)?;
    Ok(out)
}

impl RawArray {
    fn data_len(&self) -> usize {
        match &self.data {
            ArrayData::Float(v) => v.len(),
            ArrayData::Int(v) => v.len(),
        }
    }
}

/// `J_regressor` saved sparsely (members `J_regressor_data`/`_indices`/`_indptr`/`_shape`, CSC as
/// scipy stores it) becomes the dense `J_regressor`.
fn densify_sparse_regressor(m: &mut RawModel) -> Result<(), ModelError> {
    const KEY: &str = "J_regressor";
    if m.arrays.contains_key(KEY) {
        return Ok(());
    }
    let get = |s: &str| m.arrays.get(&format!("{KEY}_{s}"));
    let (Some(data), Some(indices), Some(indptr), Some(shape)) = (get("data"), get("indices"), get("indptr"), get("shape")) else {
        return Ok(());
    };
    let bad = |why: &str| ModelError::BadObject { key: KEY.into(), why: why.into() };
    let (ArrayData::Float(vals), ArrayData::Int(idx), ArrayData::Int(ptr), ArrayData::Int(sh)) =
        (&data.data, &indices.data, &indptr.data, &shape.data)
    else {
        return Err(bad("sparse J_regressor members have wrong dtypes"));
    };
    let [rows, cols] = sh[..] else {
        return Err(bad("sparse J_regressor shape is not 2-D"));
    };
    let (rows, cols) = (rows.max(0) as usize, cols.max(0) as usize);
    if ptr.len() != cols + 1
        || ptr[0] != 0
        || ptr.windows(2).any(|w| w[1] < w[0])
        || ptr[cols] as usize != idx.len()
        || idx.len() != vals.len()
    {
        return Err(bad("sparse J_regressor indptr/indices/data are inconsistent"));
    }
    let mut dense = vec![0.0; rows * cols];
    for c in 0..cols {
        for k in ptr[c] as usize..ptr[c + 1] as usize {
            let r = usize::try_from(idx[k]).ok().filter(|&r| r < rows).ok_or_else(|| bad("sparse J_regressor row index out of range"))?;
            dense[r * cols + c] += vals[k];
        }
    }
    m.arrays.insert(KEY.into(), RawArray { shape: vec![rows, cols], dtype: data.dtype.clone(), data: ArrayData::Float(dense) });
    Ok(())
}

/// Writes arrays as an npz, in the given order, deterministically (deflate, fixed timestamp).
/// Floats are written as `<f8`, integers as the dtype named in `RawArray::dtype` when it is
/// `<u4` or `<i8`, else `<i8`.
pub fn encode(arrays: &[(&str, &RawArray)]) -> Result<Vec<u8>, ModelError> {
    let mut cursor = Cursor::new(Vec::new());
    {
        let mut w = NpzWriter::new(&mut cursor);
        let opts = zip::write::FileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default());
        for (name, a) in arrays {
            let shape: Vec<u64> = a.shape.iter().map(|&d| d as u64).collect();
            let e = |e: std::io::Error| npz_err(name, e);
            match &a.data {
                ArrayData::Float(v) => {
                    let mut out = w.array::<f64>(name, opts).map_err(e)?.default_dtype().shape(&shape).begin_nd().map_err(e)?;
                    out.extend(v.iter().copied()).map_err(e)?;
                    out.finish().map_err(e)?;
                }
                ArrayData::Int(v) if a.dtype.ends_with("u4") => {
                    let mut out = w.array::<u32>(name, opts).map_err(e)?.default_dtype().shape(&shape).begin_nd().map_err(e)?;
                    out.extend(v.iter().map(|&x| x as u32)).map_err(e)?;
                    out.finish().map_err(e)?;
                }
                ArrayData::Int(v) => {
                    let mut out = w.array::<i64>(name, opts).map_err(e)?.default_dtype().shape(&shape).begin_nd().map_err(e)?;
                    out.extend(v.iter().copied()).map_err(e)?;
                    out.finish().map_err(e)?;
                }
            }
        }
        w.zip_writer().finish().map_err(|e| npz_err("", e))?;
    }
    let mut bytes = cursor.into_inner();
    bytes.flush().map_err(|e| npz_err("", e))?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_is_deterministic() {
        let a = RawArray { shape: vec![2, 3], dtype: "<f8".into(), data: ArrayData::Float(vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5]) };
        let f = RawArray { shape: vec![1, 3], dtype: "<u4".into(), data: ArrayData::Int(vec![0, 1, 2]) };
        let b1 = encode(&[("x", &a), ("f", &f)]).unwrap();
        let b2 = encode(&[("x", &a), ("f", &f)]).unwrap();
        assert_eq!(b1, b2);
        let m = decode(&b1).unwrap();
        assert_eq!(m.arrays["x"], a);
        assert_eq!(m.arrays["f"].data, f.data);
        assert_eq!(m.arrays["f"].dtype, "<u4");
    }

    #[test]
    fn sparse_j_regressor_members_become_the_dense_matrix() {
        // 2×3 CSC: column 0 has (row 1, 0.5), column 2 has (row 0, 2.0) and (row 1, 1.5).
        let f = |v: Vec<f64>| RawArray { shape: vec![v.len()], dtype: "<f8".into(), data: ArrayData::Float(v) };
        let i = |v: Vec<i64>| RawArray { shape: vec![v.len()], dtype: "<i8".into(), data: ArrayData::Int(v) };
        let (data, idx, ptr, shape) = (f(vec![0.5, 2.0, 1.5]), i(vec![1, 0, 1]), i(vec![0, 1, 1, 3]), i(vec![2, 3]));
        let b = encode(&[
            ("J_regressor_data", &data),
            ("J_regressor_indices", &idx),
            ("J_regressor_indptr", &ptr),
            ("J_regressor_shape", &shape),
        ])
        .unwrap();
        let m = decode(&b).unwrap();
        let j = &m.arrays["J_regressor"];
        assert_eq!(j.shape, vec![2, 3]);
        assert_eq!(j.data, ArrayData::Float(vec![0.0, 0.0, 2.0, 0.5, 0.0, 1.5]));
        let bad = i(vec![0, 1, 1, 4]);
        let b = encode(&[
            ("J_regressor_data", &data),
            ("J_regressor_indices", &idx),
            ("J_regressor_indptr", &bad),
            ("J_regressor_shape", &shape),
        ])
        .unwrap();
        assert!(matches!(decode(&b), Err(ModelError::BadObject { .. })));
    }

    #[test]
    fn garbage_and_truncation_are_typed_errors() {
        assert!(matches!(decode(b"PK\x03\x04garbage"), Err(ModelError::Npz { .. })));
        let a = RawArray { shape: vec![4], dtype: "<f8".into(), data: ArrayData::Float(vec![1.0; 4]) };
        let b = encode(&[("x", &a)]).unwrap();
        for cut in [b.len() / 2, b.len() - 10] {
            assert!(matches!(decode(&b[..cut]), Err(ModelError::Npz { .. })), "cut {cut}");
        }
    }
}
