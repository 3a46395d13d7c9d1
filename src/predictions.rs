//! Prediction files for `refine` (and `--init external`): per frame, the 61 MANO values in the
//! EvHandPose network layout `[pose 45, trans 3, betas 10, rot 3]`, camera frame, read and
//! written in the same format — JSON (named fields), CSV, or `.npz`.
//!
//! - JSON: `[{"frame": 12, "t_us": 800000, "pose": [45], "trans": [3], "betas": [10],
//!   "rot": [3]}, …]` (`shape` is accepted for `betas`; `frame` and `t_us` are each optional,
//!   one of them is needed), or the same objects with `"params": [61]` in the layout.
//! - CSV: a header `frame,t_us,p0,…,p60`, then one row per frame (empty `frame` or `t_us`
//!   allowed), values in the layout.
//! - NPZ: `params` `[N, 61]` in the layout, with `frame` `[N]` (integers) and/or `t_us` `[N]`.
//!
//! Values round-trip exactly: JSON and CSV print the shortest representation that reads back
//! to the same f64, NPZ stores `<f8`.
//!
//! EvHandPose's network predicts the translation relative to its input crop (`mano_trans_tmp`).
//! A JSON object with `"bbox": [s, x₀, y₀]` (the crop's scale and top-left corner, the
//! reference dataset's `bbox`), or an NPZ with `bbox` `[N, 3]`, holds that translation in
//! `trans`, and [`read_with_camera`] decodes it with the camera K as the reference's model does:
//! x = t₀ + t₂·x₀/fx, y = t₁ + t₂·y₀/fy, z = t₂·s.

use std::path::Path;

use hand_model::io::{ArrayData, RawArray};

use crate::camera::Camera;
use hand_model::{HandParams, NUM_PARAMS};
use serde_json::{json, Value};

/// One predicted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Annotation id, when given.
    pub frame: Option<usize>,
    /// Event time of the frame (µs), when given.
    pub t_us: Option<i64>,
    /// The parameters (camera frame).
    pub params: HandParams,
}

/// The file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `.json`
    Json,
    /// `.csv`
    Csv,
    /// `.npz`
    Npz,
}

/// What went wrong reading or writing a predictions file.
#[derive(Debug, thiserror::Error)]
pub enum PredictionsError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Unknown extension.
    #[error("{0}: unknown predictions format (expected .json, .csv or .npz)")]
    Format(std::path::PathBuf),
    /// A malformed entry.
    #[error("{path}: entry {entry}: {what}")]
    Bad {
        /// The file.
        path: std::path::PathBuf,
        /// Entry (row, object) index.
        entry: usize,
        /// What is wrong.
        what: String,
    },
    /// A malformed file.
    #[error("{path}: {what}")]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        what: String,
    },
}

impl Format {
    /// The format of a path, by extension.
    pub fn of(path: &Path) -> Result<Self, PredictionsError> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("json") => Ok(Self::Json),
            Some("csv") => Ok(Self::Csv),
            Some("npz") => Ok(Self::Npz),
            _ => Err(PredictionsError::Format(path.into())),
        }
    }
}

fn numbers(v: &Value, n: usize) -> Option<Vec<f64>> {
    let a = v.as_array()?;
    let x: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
    (x.len() == n && a.len() == n).then_some(x)
}

/// Reads a predictions file.
pub fn read(path: &Path) -> Result<Vec<Prediction>, PredictionsError> {
    read_with_camera(path, None)
}

/// The camera-frame translation from EvHandPose's crop-relative one `t` and the crop
/// `bbox` = [s, x₀, y₀]: (t₀ + t₂·x₀/fx, t₁ + t₂·y₀/fy, t₂·s).
pub fn decode_crop_translation(t: [f64; 3], bbox: [f64; 3], cam: &Camera) -> [f64; 3] {
    [t[0] + t[2] * bbox[1] / cam.fx, t[1] + t[2] * bbox[2] / cam.fy, t[2] * bbox[0]]
}

/// [`read`], decoding crop-relative translations (entries with a `bbox`) with `cam`'s K; an
/// entry with a `bbox` and no camera is an error.
pub fn read_with_camera(path: &Path, cam: Option<&Camera>) -> Result<Vec<Prediction>, PredictionsError> {
    let format = Format::of(path)?;
    let bytes = std::fs::read(path).map_err(|source| PredictionsError::Io { path: path.into(), source })?;
    let bad = |entry: usize, what: String| PredictionsError::Bad { path: path.into(), entry, what };
    let file = |what: String| PredictionsError::File { path: path.into(), what };
    let layout = |entry: usize, v: &[f64]| HandParams::try_from_evhandpose_layout(v).map_err(|e| bad(entry, e.to_string()));
    // Layout indices 45..48 hold the translation.
    let decode = |entry: usize, v: &mut [f64], bbox: Option<Vec<f64>>| -> Result<(), PredictionsError> {
        let Some(b) = bbox else { return Ok(()) };
        let b: [f64; 3] = b.try_into().map_err(|_| bad(entry, "`bbox` must hold 3 numbers [scale, x0, y0]".into()))?;
        let cam = cam.ok_or_else(|| bad(entry, "a crop-relative translation (`bbox`) needs the sequence's camera to decode".into()))?;
        if !(b[0].is_finite() && b[0] > 0.0 && b[1].is_finite() && b[2].is_finite()) {
            return Err(bad(entry, format!("`bbox` {b:?}: the scale must be positive and finite")));
        }
        let t = decode_crop_translation([v[45], v[46], v[47]], b, cam);
        v[45..48].copy_from_slice(&t);
        Ok(())
    };
    let out = match format {
        Format::Json => {
            let v: Value = serde_json::from_slice(&bytes).map_err(|e| file(format!("not JSON: {e}")))?;
            let items = v.as_array().ok_or_else(|| file("expected a JSON array of frames".into()))?;
            items
                .iter()
                .enumerate()
                .map(|(i, o)| {
                    let frame = match o.get("frame") {
                        None | Some(Value::Null) => None,
                        Some(f) => Some(f.as_u64().ok_or_else(|| bad(i, "`frame` is not a non-negative integer".into()))? as usize),
                    };
                    let t_us = match o.get("t_us") {
                        None | Some(Value::Null) => None,
                        Some(t) => Some(t.as_i64().ok_or_else(|| bad(i, "`t_us` is not an integer".into()))?),
                    };
                    if frame.is_none() && t_us.is_none() {
                        return Err(bad(i, "needs `frame` or `t_us`".into()));
                    }
                    let v = if let Some(p) = o.get("params") {
                        numbers(p, NUM_PARAMS).ok_or_else(|| bad(i, "`params` must hold 61 numbers".into()))?
                    } else {
                        let field = |k: &str, alt: &str, n: usize| {
                            o.get(k)
                                .or_else(|| o.get(alt))
                                .and_then(|x| numbers(x, n))
                                .ok_or_else(|| bad(i, format!("`{k}` must hold {n} numbers")))
                        };
                        let mut v = field("pose", "hand_pose", 45)?;
                        v.extend(field("trans", "trans", 3)?);
                        v.extend(field("betas", "shape", 10)?);
                        v.extend(field("rot", "global_orient", 3)?);
                        v
                    };
                    let mut v = v;
                    let bbox = match o.get("bbox") {
                        None | Some(Value::Null) => None,
                        Some(b) => Some(numbers(b, 3).ok_or_else(|| bad(i, "`bbox` must hold 3 numbers [scale, x0, y0]".into()))?),
                    };
                    decode(i, &mut v, bbox)?;
                    Ok(Prediction { frame, t_us, params: layout(i, &v)? })
                })
                .collect::<Result<Vec<_>, _>>()?
        }
        Format::Csv => {
            let text = String::from_utf8(bytes).map_err(|_| file("not UTF-8 text".into()))?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            let header = lines.next().ok_or_else(|| file("empty file".into()))?;
            let cols: Vec<&str> = header.split(',').map(str::trim).collect();
            if cols.len() != 2 + NUM_PARAMS || cols[0] != "frame" || cols[1] != "t_us" {
                return Err(file(format!("header must be `frame,t_us,p0,…,p60` ({} columns found)", cols.len())));
            }
            lines
                .enumerate()
                .map(|(i, l)| {
                    let f: Vec<&str> = l.split(',').map(str::trim).collect();
                    if f.len() != 2 + NUM_PARAMS {
                        return Err(bad(i, format!("{} columns, expected {}", f.len(), 2 + NUM_PARAMS)));
                    }
                    let frame =
                        if f[0].is_empty() { None } else { Some(f[0].parse::<usize>().map_err(|_| bad(i, format!("frame {:?}", f[0])))?) };
                    let t_us =
                        if f[1].is_empty() { None } else { Some(f[1].parse::<i64>().map_err(|_| bad(i, format!("t_us {:?}", f[1])))?) };
                    if frame.is_none() && t_us.is_none() {
                        return Err(bad(i, "needs `frame` or `t_us`".into()));
                    }
                    let v = f[2..]
                        .iter()
                        .map(|x| x.parse::<f64>().map_err(|_| bad(i, format!("value {x:?}"))))
                        .collect::<Result<Vec<_>, _>>()?;
                    Ok(Prediction { frame, t_us, params: layout(i, &v)? })
                })
                .collect::<Result<Vec<_>, _>>()?
        }
        Format::Npz => {
            let raw = hand_model::io::npz::decode(&bytes).map_err(|e| file(e.to_string()))?;
            let params = raw.arrays.get("params").ok_or_else(|| file("no `params` array".into()))?;
            let ArrayData::Float(values) = &params.data else { return Err(file("`params` is not a float array".into())) };
            if params.shape.len() != 2 || params.shape[1] != NUM_PARAMS {
                return Err(file(format!("`params` has shape {:?}, expected [N, 61]", params.shape)));
            }
            let n = params.shape[0];
            let ints = |name: &str| -> Result<Option<Vec<i64>>, PredictionsError> {
                match raw.arrays.get(name) {
                    None => Ok(None),
                    Some(a) if a.shape != [n] => Err(file(format!("`{name}` has shape {:?}, expected [{n}]", a.shape))),
                    Some(RawArray { data: ArrayData::Int(v), .. }) => Ok(Some(v.clone())),
                    Some(RawArray { data: ArrayData::Float(v), .. }) if v.iter().all(|x| x.fract() == 0.0) => {
                        Ok(Some(v.iter().map(|&x| x as i64).collect()))
                    }
                    Some(_) => Err(file(format!("`{name}` is not an integer array"))),
                }
            };
            let (frames, times) = (ints("frame")?, ints("t_us")?);
            if frames.is_none() && times.is_none() {
                return Err(file("needs a `frame` or a `t_us` array".into()));
            }
            let bbox = match raw.arrays.get("bbox") {
                None => None,
                Some(RawArray { data: ArrayData::Float(v), shape, .. }) if shape == &[n, 3] => Some(v.clone()),
                Some(a) => return Err(file(format!("`bbox` has shape {:?}, expected [{n}, 3] floats", a.shape))),
            };
            (0..n)
                .map(|i| {
                    let frame = match &frames {
                        Some(f) if f[i] < 0 => return Err(bad(i, format!("frame {}", f[i]))),
                        Some(f) => Some(f[i] as usize),
                        None => None,
                    };
                    let mut v = values[i * NUM_PARAMS..(i + 1) * NUM_PARAMS].to_vec();
                    decode(i, &mut v, bbox.as_ref().map(|b| b[3 * i..3 * i + 3].to_vec()))?;
                    Ok(Prediction { frame, t_us: times.as_ref().map(|t| t[i]), params: layout(i, &v)? })
                })
                .collect::<Result<Vec<_>, _>>()?
        }
    };
    Ok(out)
}

/// The file's bytes for `preds` in `format`.
pub fn encode(preds: &[Prediction], format: Format) -> Result<Vec<u8>, PredictionsError> {
    match format {
        Format::Json => {
            let items: Vec<Value> = preds
                .iter()
                .map(|p| {
                    let v = p.params.to_evhandpose_layout();
                    json!({"frame": p.frame, "t_us": p.t_us, "pose": &v[0..45], "trans": &v[45..48], "betas": &v[48..58], "rot": &v[58..61]})
                })
                .collect();
            serde_json::to_vec_pretty(&items).map_err(|e| PredictionsError::File { path: "<json>".into(), what: e.to_string() })
        }
        Format::Csv => {
            let mut s = String::from("frame,t_us");
            for k in 0..NUM_PARAMS {
                s.push_str(&format!(",p{k}"));
            }
            s.push('\n');
            for p in preds {
                s.push_str(&p.frame.map(|f| f.to_string()).unwrap_or_default());
                s.push(',');
                s.push_str(&p.t_us.map(|t| t.to_string()).unwrap_or_default());
                for x in p.params.to_evhandpose_layout() {
                    s.push_str(&format!(",{x:?}"));
                }
                s.push('\n');
            }
            Ok(s.into_bytes())
        }
        Format::Npz => {
            let n = preds.len();
            let params = RawArray {
                shape: vec![n, NUM_PARAMS],
                dtype: "<f8".into(),
                data: ArrayData::Float(preds.iter().flat_map(|p| p.params.to_evhandpose_layout()).collect()),
            };
            let mut arrays: Vec<(&str, RawArray)> = vec![("params", params)];
            if preds.iter().all(|p| p.frame.is_some()) {
                arrays.push((
                    "frame",
                    RawArray {
                        shape: vec![n],
                        dtype: "<i8".into(),
                        data: ArrayData::Int(preds.iter().map(|p| p.frame.unwrap_or(0) as i64).collect()),
                    },
                ));
            }
            if preds.iter().all(|p| p.t_us.is_some()) {
                arrays.push((
                    "t_us",
                    RawArray {
                        shape: vec![n],
                        dtype: "<i8".into(),
                        data: ArrayData::Int(preds.iter().map(|p| p.t_us.unwrap_or(0)).collect()),
                    },
                ));
            }
            hand_model::io::npz::encode(&arrays.iter().map(|(k, a)| (*k, a)).collect::<Vec<_>>())
                .map_err(|e| PredictionsError::File { path: "<npz>".into(), what: e.to_string() })
        }
    }
}

/// Stand-in predictions for trying `refine` and `--init external` where no network's are at
/// hand: every frame of `seq` with MANO ground truth, perturbed by the paper's noise
/// ([`crate::solve::perturb`]: N(0, σ) on rotation, articulation and shape, σ/20 m on
/// translation, seeded by `seed·10⁵ + id`), in id order. `rho` correlates the errors over the
/// frames as a network's are: δ_k = ρ·δ_{k−1} + √(1 − ρ²)·ε_k, ε_k the independent noise, so
/// each frame keeps the same spread (ρ = 0: independent frames). Errors where σ is so large
/// that a value is not finite.
pub fn perturbed_ground_truth(
    seq: &crate::dataset::Sequence,
    sigma: f64,
    seed: u64,
    rho: f64,
) -> Result<Vec<Prediction>, hand_model::ModelError> {
    let mut frames: Vec<(usize, i64, HandParams)> = seq.frames.iter().filter_map(|f| f.params.map(|p| (f.id, f.t_us, p))).collect();
    frames.sort_by_key(|f| f.0);
    let mut delta: Option<[f64; NUM_PARAMS]> = None;
    frames
        .into_iter()
        .map(|(id, t_us, gt)| {
            let p = gt.to_vec();
            let noisy = crate::solve::perturb(&gt, sigma, seed * 100_000 + id as u64).to_vec();
            let mut d = [0.0; NUM_PARAMS];
            for i in 0..NUM_PARAMS {
                let eps = noisy[i] - p[i];
                d[i] = match &delta {
                    Some(prev) => rho * prev[i] + (1.0 - rho * rho).sqrt() * eps,
                    None => eps,
                };
            }
            delta = Some(d);
            let v: Vec<f64> = p.iter().zip(&d).map(|(a, b)| a + b).collect();
            Ok(Prediction { frame: Some(id), t_us: Some(t_us), params: HandParams::try_from_slice(&v)? })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hand_model::testing::XorShift;

    fn sample(n: usize) -> Vec<Prediction> {
        let mut g = XorShift::new(3);
        (0..n)
            .map(|i| Prediction {
                frame: Some(i + 4),
                t_us: Some(1_000_000 + 66_667 * i as i64),
                params: HandParams::try_from_slice(&(0..NUM_PARAMS).map(|_| g.symmetric() * 0.7 + 1e-17).collect::<Vec<_>>()).unwrap(),
            })
            .collect()
    }

    /// Every format writes and reads back the 61 values bit for bit.
    /// Crop-relative translations with a `bbox` decode with K as EvHandPose's model decodes them
    /// (JSON and NPZ); without a camera, or with a malformed `bbox`, the entry is refused.
    #[test]
    fn crop_relative_translations_decode_with_k() {
        let cam = Camera::new(300.0, 280.0, 170.0, 130.0, 346, 260, crate::camera::Distortion::default()).unwrap();
        // t = (0.01, −0.02, 0.4) in a crop at (60, 40) scaled by 1.25: (0.01 + 0.4·60/300,
        // −0.02 + 0.4·40/280, 0.5).
        assert_eq!(decode_crop_translation([0.01, -0.02, 0.4], [1.25, 60.0, 40.0], &cam), [0.01 + 0.08, -0.02 + 0.4 * 40.0 / 280.0, 0.5]);
        let dir = std::env::temp_dir().join(format!("evhandfit-pred-crop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut v = vec![0.0; NUM_PARAMS];
        v[45..48].copy_from_slice(&[0.01, -0.02, 0.4]);
        let json_path = dir.join("p.json");
        let write = |bbox: Value| {
            std::fs::write(&json_path, serde_json::to_vec(&json!([{ "frame": 3, "params": v, "bbox": bbox }])).unwrap()).unwrap()
        };
        write(json!([1.25, 60.0, 40.0]));
        let p = read_with_camera(&json_path, Some(&cam)).unwrap();
        assert_eq!(p[0].params.trans, decode_crop_translation([0.01, -0.02, 0.4], [1.25, 60.0, 40.0], &cam));
        assert!(matches!(read(&json_path), Err(PredictionsError::Bad { what, .. }) if what.contains("camera")));
        write(json!([0.0, 60.0, 40.0]));
        assert!(matches!(read_with_camera(&json_path, Some(&cam)), Err(PredictionsError::Bad { what, .. }) if what.contains("scale")));
        write(json!([1.0, 2.0]));
        assert!(matches!(read_with_camera(&json_path, Some(&cam)), Err(PredictionsError::Bad { what, .. }) if what.contains("3 numbers")));
        // NPZ: `bbox` [N, 3].
        let npz_path = dir.join("p.npz");
        let arrays = [
            ("params", RawArray { shape: vec![1, NUM_PARAMS], dtype: "<f8".into(), data: ArrayData::Float(v.clone()) }),
            ("frame", RawArray { shape: vec![1], dtype: "<i8".into(), data: ArrayData::Int(vec![3]) }),
            ("bbox", RawArray { shape: vec![1, 3], dtype: "<f8".into(), data: ArrayData::Float(vec![1.25, 60.0, 40.0]) }),
        ];
        let bytes = hand_model::io::npz::encode(&arrays.iter().map(|(n, a)| (*n, a)).collect::<Vec<_>>()).unwrap();
        std::fs::write(&npz_path, &bytes).unwrap();
        assert_eq!(read_with_camera(&npz_path, Some(&cam)).unwrap()[0].params, p[0].params);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn every_format_round_trips_exactly() {
        let dir = std::env::temp_dir().join(format!("evhandfit_pred_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let preds = sample(5);
        for (name, format) in [("p.json", Format::Json), ("p.csv", Format::Csv), ("p.npz", Format::Npz)] {
            let path = dir.join(name);
            std::fs::write(&path, encode(&preds, format).unwrap()).unwrap();
            let back = read(&path).unwrap();
            assert_eq!(back.len(), preds.len());
            for (a, b) in back.iter().zip(&preds) {
                assert_eq!((a.frame, a.t_us), (b.frame, b.t_us), "{name}");
                let (x, y) = (a.params.to_evhandpose_layout(), b.params.to_evhandpose_layout());
                assert!(x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()), "{name}");
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Malformed files answer with an error naming the problem.
    #[test]
    fn malformed_files_are_typed_errors() {
        let dir = std::env::temp_dir().join(format!("evhandfit_badpred_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("a.json", b"{\"frame\": 1}".to_vec(), "JSON array"),
            ("b.json", b"[{\"frame\": 1, \"pose\": [1, 2]}]".to_vec(), "`pose` must hold 45"),
            ("c.json", b"[{\"params\": []}]".to_vec(), "needs `frame` or `t_us`"),
            ("d.json", b"not json".to_vec(), "not JSON"),
            ("e.csv", b"frame,t_us,p0\n1,2,3\n".to_vec(), "header"),
            ("f.csv", encode(&sample(1), Format::Csv).unwrap().into_iter().chain(b"1,2,3\n".iter().copied()).collect(), "columns"),
            ("g.npz", b"PK\x03\x04junk".to_vec(), ""),
            ("h.txt", b"".to_vec(), "unknown predictions format"),
        ];
        for (name, bytes, expect) in cases {
            let path = dir.join(name);
            std::fs::write(&path, bytes).unwrap();
            let e = read(&path).expect_err(name).to_string();
            assert!(e.contains(expect), "{name}: {e}");
        }
        // NaN values are refused (EvHandPose layout needs finite values).
        let mut csv = String::from_utf8(encode(&sample(1), Format::Csv).unwrap()).unwrap();
        csv = csv.replacen(",0.", ",NaN,0.", 0);
        let line: Vec<String> = csv.lines().map(String::from).collect();
        let mut fields: Vec<&str> = line[1].split(',').collect();
        fields[5] = "NaN";
        let path = dir.join("nan.csv");
        std::fs::write(&path, format!("{}\n{}\n", line[0], fields.join(","))).unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("entry 0"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
