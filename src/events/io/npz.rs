//! NumPy event files.
//!
//! - `.npz` with 1-D arrays `t`, `x`, `y`, `p` (the fixtures' and most Python tools' form), and
//!   optional scalars `width`, `height`. Integer `t` is µs; floating `t` is seconds.
//!   `p`: bool, or integers/floats where > 0 is ON (covers 0/1 and −1/+1).
//! - `.npy` with one structured array with fields `t, x, y, p` (any numeric field types), or a
//!   plain N×4 array of columns t, x, y, p (float t in seconds).
//!
//! Written `.npz`: `t` int64, `x`/`y` int16, `p` bool, `width`/`height` int64 — what dv-processing
//! users save — deterministic bytes for the same events.

use std::io::{Cursor, Write};
use std::path::Path;

use hand_model::io::{ArrayData, RawArray};
use npyz::npz::NpzWriter;
use npyz::WriterBuilder;

use super::EventIoError;
use crate::events::EventStream;

fn column<'a>(arrays: &'a std::collections::BTreeMap<String, RawArray>, name: &str) -> Result<&'a RawArray, EventIoError> {
    arrays.get(name).ok_or_else(|| EventIoError::MissingArray { name: name.into() })
}

fn bad(name: &str, what: impl Into<String>) -> EventIoError {
    EventIoError::BadArray { name: name.into(), what: what.into() }
}

/// Times in µs from integer µs or float seconds.
fn times(name: &str, d: &ArrayData) -> Result<Vec<i64>, EventIoError> {
    match d {
        ArrayData::Int(v) => Ok(v.clone()),
        ArrayData::Float(v) => {
            v.iter()
                .map(|&s| (s * 1e6).round())
                .map(|us| {
                    if us.is_finite() && us.abs() < 9.2e18 {
                        Ok(us as i64)
                    } else {
                        Err(bad(name, format!("time {us} µs is not finite")))
                    }
                })
                .collect()
        }
    }
}

fn coords(name: &str, d: &ArrayData) -> Result<Vec<u16>, EventIoError> {
    let conv = |v: f64| {
        if (0.0..65536.0).contains(&v) && v.fract() == 0.0 {
            Ok(v as u16)
        } else {
            Err(bad(name, format!("coordinate {v} is not a pixel index")))
        }
    };
    match d {
        ArrayData::Int(v) => v.iter().map(|&x| conv(x as f64)).collect(),
        ArrayData::Float(v) => v.iter().map(|&x| conv(x)).collect(),
    }
}

fn polarities(d: &ArrayData) -> Vec<bool> {
    match d {
        ArrayData::Int(v) => v.iter().map(|&p| p > 0).collect(),
        ArrayData::Float(v) => v.iter().map(|&p| p > 0.0).collect(),
    }
}

/// Builds a stream, not yet validated; the sensor is `size`, else the bounding box of the events.
fn assemble(t: Vec<i64>, x: Vec<u16>, y: Vec<u16>, p: Vec<bool>, size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    let (w, h) =
        size.unwrap_or_else(|| (x.iter().max().map_or(1, |&m| m.saturating_add(1)), y.iter().max().map_or(1, |&m| m.saturating_add(1))));
    let mut s = EventStream::new(w, h);
    (s.t, s.x, s.y, s.p) = (t, x, y, p);
    Ok(s)
}

/// The stream, validated; with `sort`, stably sorted by time first, and the number of backward
/// steps it had.
fn finish(mut s: EventStream, sort: bool) -> Result<(EventStream, usize), EventIoError> {
    let steps = if sort { s.sort_stable() } else { 0 };
    s.validate()?;
    Ok((s, steps))
}

/// Reads an `.npz` event file. `sensor_size` overrides stored `width`/`height`.
pub fn read_npz(path: &Path, sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    Ok(read_npz_sorting(path, sensor_size, false)?.0)
}

/// [`read_npz`], with `sort`: times that go backwards are sorted (stably) instead of refused;
/// also returns the number of backward steps.
pub fn read_npz_sorting(path: &Path, sensor_size: Option<(u16, u16)>, sort: bool) -> Result<(EventStream, usize), EventIoError> {
    let bytes = std::fs::read(path).map_err(|source| EventIoError::Io { path: path.to_path_buf(), source })?;
    finish(decode_npz_columns(&bytes, sensor_size)?, sort)
}

/// Decodes `.npz` bytes.
pub fn decode_npz(bytes: &[u8], sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    Ok(finish(decode_npz_columns(bytes, sensor_size)?, false)?.0)
}

fn decode_npz_columns(bytes: &[u8], sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    let raw = hand_model::io::npz::decode(bytes).map_err(|e| EventIoError::Npy(e.to_string()))?;
    let a = &raw.arrays;
    let (t, x, y, p) = (column(a, "t")?, column(a, "x")?, column(a, "y")?, column(a, "p")?);
    for (name, arr) in [("t", t), ("x", x), ("y", y), ("p", p)] {
        if arr.shape.len() != 1 {
            return Err(bad(name, format!("shape {:?}, expected 1-D", arr.shape)));
        }
    }
    let n = t.len();
    for (name, arr) in [("x", x), ("y", y), ("p", p)] {
        if arr.len() != n {
            return Err(bad(name, format!("{} values for {n} timestamps", arr.len())));
        }
    }
    let scalar = |name: &str| -> Result<Option<u16>, EventIoError> {
        match a.get(name).map(|r| &r.data) {
            None => Ok(None),
            Some(ArrayData::Int(v)) if v.len() == 1 && v[0] > 0 && v[0] <= u16::MAX as i64 => Ok(Some(v[0] as u16)),
            Some(_) => Err(bad(name, "expected one positive integer")),
        }
    };
    let stored = match (scalar("width")?, scalar("height")?) {
        (Some(w), Some(h)) => Some((w, h)),
        _ => None,
    };
    assemble(times("t", &t.data)?, coords("x", &x.data)?, coords("y", &y.data)?, polarities(&p.data), sensor_size.or(stored))
}

/// Writes an `.npz` event file.
pub fn write_npz(w: &mut impl Write, s: &EventStream) -> Result<(), EventIoError> {
    w.write_all(&encode_npz(s)?)?;
    Ok(())
}

/// Encodes a stream as `.npz` bytes (deterministic).
pub fn encode_npz(s: &EventStream) -> Result<Vec<u8>, EventIoError> {
    let e = |e: std::io::Error| EventIoError::Npy(e.to_string());
    let mut cursor = Cursor::new(Vec::new());
    {
        let mut z = NpzWriter::new(&mut cursor);
        let opts = zip::write::FileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default());
        let n = [s.len() as u64];
        let mut a = z.array::<i64>("t", opts).map_err(e)?.default_dtype().shape(&n).begin_nd().map_err(e)?;
        a.extend(s.t.iter().copied()).map_err(e)?;
        a.finish().map_err(e)?;
        for (name, col) in [("x", &s.x), ("y", &s.y)] {
            let mut a = z.array::<i16>(name, opts).map_err(e)?.default_dtype().shape(&n).begin_nd().map_err(e)?;
            a.extend(col.iter().map(|&v| v as i16)).map_err(e)?;
            a.finish().map_err(e)?;
        }
        let mut a = z.array::<bool>("p", opts).map_err(e)?.default_dtype().shape(&n).begin_nd().map_err(e)?;
        a.extend(s.p.iter().copied()).map_err(e)?;
        a.finish().map_err(e)?;
        for (name, v) in [("width", s.width), ("height", s.height)] {
            let mut a = z.array::<i64>(name, opts).map_err(e)?.default_dtype().shape(&[1]).begin_nd().map_err(e)?;
            a.extend([v as i64]).map_err(e)?;
            a.finish().map_err(e)?;
        }
        z.zip_writer().finish().map_err(|x| EventIoError::Npy(x.to_string()))?;
    }
    Ok(cursor.into_inner())
}

/// One field of a `.npy` record: name, byte offset in the record, type.
#[derive(Debug, Clone)]
struct Field {
    name: String,
    offset: usize,
    kind: char,
    size: usize,
}

/// Parses a dtype string such as `<i8`, `|b1`, `<f4`.
fn parse_type(s: &str) -> Option<(char, usize)> {
    let s = s.trim_matches(|c| c == '\'' || c == '"' || c == ' ');
    if s.starts_with('>') && !s.ends_with('1') {
        return None; // big-endian multi-byte: not produced by any tool we know
    }
    let mut chars = s.trim_start_matches(['<', '|', '=', '>']).chars();
    let kind = chars.next()?;
    let size: usize = chars.as_str().parse().ok()?;
    matches!((kind, size), ('i' | 'u', 1 | 2 | 4 | 8) | ('f', 4 | 8) | ('b', 1)).then_some((kind, size))
}

fn value(bytes: &[u8], kind: char, size: usize) -> f64 {
    let mut b = [0u8; 8];
    b[..size].copy_from_slice(&bytes[..size]);
    match (kind, size) {
        ('i', 1) => b[0] as i8 as f64,
        ('i', 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
        ('i', 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        ('i', _) => i64::from_le_bytes(b) as f64,
        ('u', _) | ('b', _) => u64::from_le_bytes(b) as f64,
        ('f', 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        _ => f64::from_le_bytes(b),
    }
}

/// Reads an `.npy` event file.
pub fn read_npy(path: &Path, sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    Ok(read_npy_sorting(path, sensor_size, false)?.0)
}

/// [`read_npy`], with `sort` as in [`read_npz_sorting`].
pub fn read_npy_sorting(path: &Path, sensor_size: Option<(u16, u16)>, sort: bool) -> Result<(EventStream, usize), EventIoError> {
    let bytes = std::fs::read(path).map_err(|source| EventIoError::Io { path: path.to_path_buf(), source })?;
    finish(decode_npy_columns(&bytes, sensor_size)?, sort)
}

/// Decodes `.npy` bytes (structured `t, x, y, p` or N×4; C order).
pub fn decode_npy(bytes: &[u8], sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    Ok(finish(decode_npy_columns(bytes, sensor_size)?, false)?.0)
}

fn decode_npy_columns(bytes: &[u8], sensor_size: Option<(u16, u16)>) -> Result<EventStream, EventIoError> {
    let err = |m: &str| EventIoError::Npy(m.to_owned());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(err("not an .npy file"));
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        v => return Err(EventIoError::Npy(format!("unsupported .npy version {v}"))),
    };
    let header = bytes.get(start..start.saturating_add(hlen)).ok_or_else(|| err("header truncated"))?;
    let header = std::str::from_utf8(header).map_err(|_| err("header is not text"))?;
    let data = &bytes[start + hlen..];
    if header.contains("'fortran_order': True") {
        return Err(err("Fortran-ordered arrays are not supported"));
    }
    let shape_txt = header.split("'shape':").nth(1).and_then(|s| s.split(')').next()).ok_or_else(|| err("no shape"))?;
    let shape: Vec<usize> = shape_txt
        .trim()
        .trim_start_matches('(')
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse().map_err(|_| err("bad shape")))
        .collect::<Result<_, _>>()?;
    let descr = header.split("'descr':").nth(1).ok_or_else(|| err("no descr"))?.trim_start();
    // Records: [('t', '<i8'), ('x', '<u2'), …]; plain: '<f8'.
    let (fields, record): (Vec<Field>, usize) = if descr.starts_with('[') {
        let body = descr.strip_prefix('[').unwrap_or(descr).split(']').next().ok_or_else(|| err("bad descr"))?;
        let mut fields = vec![];
        let mut offset = 0;
        for item in body.split('(').skip(1) {
            let mut parts = item.split(',');
            let name = parts.next().ok_or_else(|| err("bad field"))?.trim().trim_matches(|c| c == '\'' || c == '"').to_owned();
            let ty = parts.next().ok_or_else(|| err("bad field"))?.trim().trim_end_matches(')');
            let (kind, size) = parse_type(ty)
                .ok_or_else(|| EventIoError::BadArray { name: name.clone(), what: format!("unsupported field type {ty}") })?;
            fields.push(Field { name, offset, kind, size });
            offset += size;
        }
        (fields, offset)
    } else {
        let ty = descr.split(',').next().ok_or_else(|| err("bad descr"))?;
        let (kind, size) = parse_type(ty).ok_or_else(|| EventIoError::Npy(format!("unsupported dtype {ty}")))?;
        if shape.len() != 2 || shape[1] != 4 {
            return Err(EventIoError::Npy(format!("plain array of shape {shape:?}; expected N×4 (t, x, y, p)")));
        }
        (
            ["t", "x", "y", "p"].iter().enumerate().map(|(i, n)| Field { name: (*n).into(), offset: i * size, kind, size }).collect(),
            4 * size,
        )
    };
    let n = shape.first().copied().unwrap_or(0);
    if n.checked_mul(record).is_none_or(|len| len > data.len()) {
        return Err(EventIoError::Truncated {
            format: "npy",
            offset: (start + hlen + data.len()) as u64,
            what: format!("{n} records of {record} bytes"),
        });
    }
    let get = |name: &str| fields.iter().find(|f| f.name == name).cloned().ok_or_else(|| EventIoError::MissingArray { name: name.into() });
    let (ft, fx, fy, fp) = (get("t")?, get("x")?, get("y")?, get("p")?);
    let col = |f: &Field| (0..n).map(|i| value(&data[i * record + f.offset..], f.kind, f.size)).collect::<Vec<f64>>();
    let t = if ft.kind == 'f' { times("t", &ArrayData::Float(col(&ft)))? } else { col(&ft).into_iter().map(|v| v as i64).collect() };
    let x = coords("x", &ArrayData::Float(col(&fx)))?;
    let y = coords("y", &ArrayData::Float(col(&fy)))?;
    let p = polarities(&ArrayData::Float(col(&fp)));
    assemble(t, x, y, p, sensor_size)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream() -> EventStream {
        EventStream::from_columns(vec![10, 20, 20, 35], vec![0, 5, 345, 7], vec![1, 259, 0, 3], vec![true, false, true, false], 346, 260)
            .unwrap()
    }

    #[test]
    fn npz_round_trips_and_is_deterministic() {
        let s = stream();
        let b = encode_npz(&s).unwrap();
        assert_eq!(b, encode_npz(&s).unwrap());
        assert_eq!(decode_npz(&b, None).unwrap(), s);
    }

    #[test]
    fn malformed_npz_gives_typed_errors() {
        let b = encode_npz(&stream()).unwrap();
        assert!(matches!(decode_npz(&b[..b.len() / 2], None), Err(EventIoError::Npy(_))));
        assert!(matches!(decode_npz(b"PK\x03\x04garbage", None), Err(EventIoError::Npy(_))));
        // Missing p; mismatched lengths; unsorted.
        let arr = |v: Vec<i64>| RawArray { shape: vec![v.len()], dtype: "<i8".into(), data: ArrayData::Int(v) };
        let enc =
            |items: &[(&str, RawArray)]| hand_model::io::npz::encode(&items.iter().map(|(n, a)| (*n, a)).collect::<Vec<_>>()).unwrap();
        let b = enc(&[("t", arr(vec![1, 2])), ("x", arr(vec![0, 1])), ("y", arr(vec![0, 1]))]);
        assert!(matches!(decode_npz(&b, None), Err(EventIoError::MissingArray { name }) if name == "p"));
        let b = enc(&[("t", arr(vec![1, 2])), ("x", arr(vec![0])), ("y", arr(vec![0, 1])), ("p", arr(vec![1, 0]))]);
        assert!(matches!(decode_npz(&b, None), Err(EventIoError::BadArray { name, .. }) if name == "x"));
        let b = enc(&[("t", arr(vec![2, 1])), ("x", arr(vec![0, 1])), ("y", arr(vec![0, 1])), ("p", arr(vec![1, 0]))]);
        assert!(matches!(decode_npz(&b, None), Err(EventIoError::Stream(crate::events::EventError::NotSorted { index: 1, .. }))));
        let b = enc(&[("t", arr(vec![1, 2])), ("x", arr(vec![0, -1])), ("y", arr(vec![0, 1])), ("p", arr(vec![1, 0]))]);
        assert!(matches!(decode_npz(&b, None), Err(EventIoError::BadArray { name, .. }) if name == "x"));
    }

    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': {shape}, }}");
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(data);
        b
    }

    #[test]
    fn npy_structured_and_plain_arrays_decode() {
        let mut d = vec![];
        for (t, x, y, p) in [(5i64, 3u16, 4u16, 1u8), (9, 1, 2, 0)] {
            d.extend_from_slice(&t.to_le_bytes());
            d.extend_from_slice(&x.to_le_bytes());
            d.extend_from_slice(&y.to_le_bytes());
            d.push(p);
        }
        let s = decode_npy(&npy("[('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|b1')]", "(2,)", &d), Some((10, 10))).unwrap();
        assert_eq!((s.t.clone(), s.x.clone(), s.y.clone(), s.p.clone()), (vec![5, 9], vec![3, 1], vec![4, 2], vec![true, false]));
        let mut d = vec![];
        for v in [0.5f64, 3.0, 4.0, 1.0, 0.75, 1.0, 2.0, -1.0] {
            d.extend_from_slice(&v.to_le_bytes());
        }
        let s = decode_npy(&npy("'<f8'", "(2, 4)", &d), None).unwrap();
        assert_eq!((s.t, s.p, s.width, s.height), (vec![500_000, 750_000], vec![true, false], 4, 5));
        // Truncated data, missing field, wrong shape.
        assert!(matches!(decode_npy(&npy("'<f8'", "(3, 4)", &d), None), Err(EventIoError::Truncated { .. })));
        assert!(matches!(
            decode_npy(&npy("[('t', '<i8'), ('x', '<u2'), ('y', '<u2')]", "(0,)", &[]), None),
            Err(EventIoError::MissingArray { .. })
        ));
        assert!(matches!(decode_npy(&npy("'<f8'", "(2, 3)", &d), None), Err(EventIoError::Npy(_))));
        assert!(matches!(decode_npy(b"\x93NUMPY", None), Err(EventIoError::Npy(_))));
        // Found by the fuzzer: a multi-byte character where the type code belongs.
        let e = decode_npy(&npy("[('t', '<i8'), ('x', '\u{2a3}<u2')]", "(0,)", &[]), None).unwrap_err();
        assert!(matches!(e, EventIoError::BadArray { ref name, .. } if name == "x"), "{e:?}");
    }
}
