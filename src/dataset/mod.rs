//! EvRealHands sequence folders (REFERENCE.md §2), real or simulated: one event file
//! (`*.aedat4`, or `events.npz` for simulated folders) and `annot.json`.
//!
//! Loading turns the annotations into what the tracker needs, in the camera frame of the
//! undistorted event image:
//! - camera: `K_old` + `dist` (raw, distorted) → `K_new` (pinhole); events are undistorted
//!   through that map ([`crate::events::Undistorter`]);
//! - MANO parameters, world → camera about the wrist: R_c = R·exp(rot), rot_c = log(R_c),
//!   trans_c = R·(trans + J_0) − J_0 + T/1000, J_0 = `root_joint`, T in mm;
//! - `3d_joints` (mm, world, OpenPose order) → metres, camera frame: X_c = R·X_w/1000 + T/1000;
//! - left hands become right hands: events x ← 2·cx − x, joints x ← −x, and the camera-frame
//!   parameters mirrored (rotations (a, b, c) → (a, −b, −c), trans x ← −x: exact for a MANO
//!   left/right pair, whose J_0 mirror each other);
//! - annotation id k sits at event time t_first + `delta_time` + k·10⁶/15 µs.
//!
//! [`write_simulated`] writes a simulation in the same schema (world = camera: R = I, T = 0).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hand_model::{rotation, HandModel, HandParams, KeypointOrder, NUM_BETAS, NUM_POSE};
use nalgebra::{Matrix3, Vector3};
use serde_json::{json, Value};

use crate::camera::{Camera, Distortion};
use crate::events::io::{self as eio, EventIoError, ReadOptions};
use crate::events::{EventStream, Undistorter};
use crate::sim::{Motion, Simulation, ANNOTATION_FPS};

/// Dataset errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `annot.json` is not JSON.
    #[error("{path}: not JSON: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A required key is absent.
    #[error("annot.json: missing `{key}`")]
    Missing {
        /// Key path.
        key: String,
    },
    /// A value of the wrong type or size.
    #[error("annot.json: `{key}`: {what}")]
    Bad {
        /// Key path.
        key: String,
        /// What is wrong.
        what: String,
    },
    /// No event file in the folder.
    #[error("{dir}: no event file (*.aedat4, events.npz, …)")]
    NoEvents {
        /// The folder.
        dir: PathBuf,
    },
    /// Reading the events failed.
    #[error(transparent)]
    Events(#[from] EventIoError),
    /// A camera in the file is degenerate.
    #[error("annot.json camera: {0}")]
    Camera(#[from] crate::camera::CameraError),
}

/// One annotated frame, camera frame, right-hand convention.
#[derive(Debug, Clone, PartialEq)]
pub struct GtFrame {
    /// Annotation id.
    pub id: usize,
    /// Event time (µs).
    pub t_us: i64,
    /// MANO parameters (camera frame).
    pub params: Option<HandParams>,
    /// The 21 joints (m, camera frame, OpenPose order).
    pub joints: Option<[[f64; 3]; 21]>,
}

/// A loaded sequence folder.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The folder.
    pub dir: PathBuf,
    /// The event file.
    pub events_path: PathBuf,
    /// `right` or `left` (as recorded; the frames are already mirrored to right).
    pub hand_type: String,
    /// Scene (normal | highlight | flash | …).
    pub scene: String,
    /// Motion type (the gesture for simulated folders).
    pub motion_type: String,
    /// The raw camera (K_old + dist).
    pub raw_camera: Camera,
    /// The undistorted pinhole camera (K_new).
    pub camera: Camera,
    /// `delta_time` (µs).
    pub delta_time_us: f64,
    /// Annotated frames, by id.
    pub frames: Vec<GtFrame>,
    /// The raw → undistorted pixel map, built once (None when the two cameras coincide).
    undistorter: Option<Undistorter>,
}

fn get<'a>(v: &'a Value, key: &str) -> Result<&'a Value, DatasetError> {
    key.split('.').try_fold(v, |v, k| v.get(k).ok_or_else(|| DatasetError::Missing { key: key.into() }))
}

fn numbers(v: &Value, key: &str) -> Result<Vec<f64>, DatasetError> {
    fn flatten(v: &Value, out: &mut Vec<f64>) -> bool {
        match v {
            Value::Number(n) => n.as_f64().map(|x| out.push(x)).is_some(),
            Value::Array(a) => a.iter().all(|x| flatten(x, out)),
            _ => false,
        }
    }
    let mut out = vec![];
    if !flatten(v, &mut out) {
        return Err(DatasetError::Bad { key: key.into(), what: "expected numbers".into() });
    }
    if let Some(i) = out.iter().position(|x| !x.is_finite()) {
        return Err(DatasetError::Bad { key: key.into(), what: format!("value {i} is not finite") });
    }
    Ok(out)
}

fn fixed<const N: usize>(v: &Value, key: &str) -> Result<[f64; N], DatasetError> {
    let x = numbers(v, key)?;
    <[f64; N]>::try_from(x.as_slice()).map_err(|_| DatasetError::Bad { key: key.into(), what: format!("{} values, expected {N}", x.len()) })
}

fn mat3(v: &Value, key: &str) -> Result<Matrix3<f64>, DatasetError> {
    Ok(Matrix3::from_row_slice(&fixed::<9>(v, key)?))
}

fn camera_from_k(k: &Matrix3<f64>, w: u32, h: u32, d: Distortion) -> Result<Camera, DatasetError> {
    Ok(Camera::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], w, h, d)?)
}

/// Camera-frame parameters from a `manos` entry (world frame).
fn mano_to_camera(m: &Value, key: &str, r: &Matrix3<f64>, t_mm: &Vector3<f64>) -> Result<HandParams, DatasetError> {
    let rot = Vector3::from(fixed::<3>(get(m, "rot")?, &format!("{key}.rot"))?);
    let pose = fixed::<NUM_POSE>(get(m, "hand_pose")?, &format!("{key}.hand_pose"))?;
    let shape = fixed::<NUM_BETAS>(get(m, "shape")?, &format!("{key}.shape"))?;
    let trans = Vector3::from(fixed::<3>(get(m, "trans")?, &format!("{key}.trans"))?);
    let j0 = Vector3::from(fixed::<3>(get(m, "root_joint")?, &format!("{key}.root_joint"))?);
    let rc = r * rotation::exp(&rot);
    let tc = r * (trans + j0) - j0 + t_mm / 1000.0;
    let mut p = HandParams::zeros();
    p.global_orient = rotation::log(&rc).into();
    p.pose = pose;
    p.betas = shape;
    p.trans = tc.into();
    Ok(p)
}

/// Finds the folder's event file: `*.aedat4`, else `events.{npz,npy,raw,txt}`.
fn find_events(dir: &Path) -> Result<PathBuf, DatasetError> {
    let entries = std::fs::read_dir(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?;
    let mut names: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    names.sort();
    if let Some(p) = names.iter().find(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("aedat4"))) {
        return Ok(p.clone());
    }
    for n in ["events.npz", "events.npy", "events.raw", "events.txt"] {
        if dir.join(n).exists() {
            return Ok(dir.join(n));
        }
    }
    Err(DatasetError::NoEvents { dir: dir.into() })
}

impl Sequence {
    /// Loads `dir/annot.json` and finds the event file. The first event's time is read from the
    /// event file (one chunk) to place the annotations.
    pub fn load(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join("annot.json");
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        let v: Value = serde_json::from_str(&text).map_err(|e| DatasetError::Json { path: path.clone(), message: e.to_string() })?;
        let hand_type = get(&v, "hand_type")?.as_str().unwrap_or("right").to_ascii_lowercase();
        let left = hand_type == "left";
        let text_of = |k: &str| v.get(k).and_then(Value::as_str).unwrap_or("").to_owned();
        let cam = get(&v, "camera_info.event")?;
        let k_old = mat3(get(cam, "K_old").or_else(|_| get(cam, "K"))?, "camera_info.event.K_old")?;
        let k_new = mat3(get(cam, "K_new").or_else(|_| get(cam, "K"))?, "camera_info.event.K_new")?;
        let dist = match cam.get("dist") {
            Some(d) => Distortion::from_opencv(&numbers(d, "camera_info.event.dist")?).ok_or_else(|| DatasetError::Bad {
                key: "camera_info.event.dist".into(),
                what: "expected 4, 5, 8 … OpenCV coefficients".into(),
            })?,
            None => Distortion::default(),
        };
        let r = match cam.get("R") {
            Some(m) => mat3(m, "camera_info.event.R")?,
            None => Matrix3::identity(),
        };
        let t_mm = match cam.get("T") {
            Some(t) => Vector3::from(fixed::<3>(t, "camera_info.event.T")?),
            None => Vector3::zeros(),
        };
        let events_path = find_events(dir)?;
        let src = eio::open(&events_path, &ReadOptions::default())?;
        let (w, h) = src.sensor_size();
        let raw_camera = camera_from_k(&k_old, w as u32, h as u32, dist)?;
        let camera = camera_from_k(&k_new, w as u32, h as u32, Distortion::default())?;
        let delta_time_us =
            get(&v, "delta_time")?.as_f64().ok_or_else(|| DatasetError::Bad { key: "delta_time".into(), what: "not a number".into() })?;
        let t_first = first_event_time(src)?;
        let manos = v.get("manos").and_then(Value::as_object);
        let joints3d = v.get("3d_joints").and_then(Value::as_object);
        let mut ids: Vec<usize> =
            manos.iter().flat_map(|m| m.keys()).chain(joints3d.iter().flat_map(|m| m.keys())).filter_map(|k| k.parse().ok()).collect();
        ids.sort_unstable();
        ids.dedup();
        let mut frames = Vec::with_capacity(ids.len());
        for id in ids {
            let key = id.to_string();
            let params = match manos.and_then(|m| m.get(&key)) {
                Some(m) => {
                    let p = mano_to_camera(m, &format!("manos.{key}"), &r, &t_mm)?;
                    Some(if left { mirror_camera_params(&p) } else { p })
                }
                None => None,
            };
            let joints = match joints3d.and_then(|m| m.get(&key)) {
                Some(j) => {
                    let x = numbers(j, &format!("3d_joints.{key}"))?;
                    if x.len() != 63 {
                        return Err(DatasetError::Bad {
                            key: format!("3d_joints.{key}"),
                            what: format!("{} values, expected 21×3", x.len()),
                        });
                    }
                    Some(std::array::from_fn(|i| {
                        let xc = r * Vector3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2]) / 1000.0 + t_mm / 1000.0;
                        [if left { -xc.x } else { xc.x }, xc.y, xc.z]
                    }))
                }
                None => None,
            };
            let t_us = t_first + (delta_time_us + id as f64 * 1e6 / ANNOTATION_FPS).round() as i64;
            frames.push(GtFrame { id, t_us, params, joints });
        }
        let undistorter = if raw_camera == camera {
            None
        } else {
            Some(
                Undistorter::new(&raw_camera, &camera)
                    .map_err(|e| DatasetError::Bad { key: "camera_info.event".into(), what: e.to_string() })?,
            )
        };
        Ok(Self {
            dir: dir.into(),
            events_path,
            hand_type,
            scene: text_of("scene"),
            motion_type: text_of("motion_type"),
            raw_camera,
            camera,
            delta_time_us,
            frames,
            undistorter,
        })
    }

    /// Whether the recorded hand is a left hand (events and frames are mirrored to right).
    pub fn is_left(&self) -> bool {
        self.hand_type == "left"
    }

    /// All events, undistorted (when the camera has distortion) and mirrored for left hands.
    pub fn events(&self) -> Result<EventStream, DatasetError> {
        let raw = eio::read(&self.events_path, &ReadOptions::default())?;
        Ok(self.prepare(&raw))
    }

    /// Undistortion and mirroring of a raw chunk or window.
    pub fn prepare(&self, raw: &EventStream) -> EventStream {
        let mut s = match &self.undistorter {
            Some(u) => u.apply(raw, &self.camera),
            None => raw.clone(),
        };
        if self.is_left() {
            s = s.mirrored_x(self.camera.cx);
        }
        s
    }
}

fn first_event_time(mut src: Box<dyn eio::EventSource>) -> Result<i64, DatasetError> {
    Ok(src.next_chunk()?.and_then(|c| c.t.first().copied()).unwrap_or(0))
}

/// Camera-frame left-hand parameters → the mirrored right hand (x ← −x).
pub fn mirror_camera_params(p: &HandParams) -> HandParams {
    let mut m = p.mirrored();
    m.trans = [-p.trans[0], p.trans[1], p.trans[2]];
    m
}

/// Writes a simulation as an EvRealHands-style folder: `annot.json` (world = camera) and the
/// events (`events.npz`, or `events.aedat4` when `aedat4`).
pub fn write_simulated(dir: &Path, model: &HandModel, sim: &Simulation, motion: &Motion, aedat4: bool) -> Result<PathBuf, DatasetError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?;
    let events_path = dir.join(if aedat4 { "events.aedat4" } else { "events.npz" });
    eio::write(&events_path, &sim.events)?;
    let c = sim.camera;
    let k = json!([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]);
    let t_first = sim.events.t.first().copied().unwrap_or(0);
    let (mut manos, mut j3, mut j2, mut bbox) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
    for a in &sim.annotations {
        let out = model.forward(&a.params);
        let kp = out.keypoints(KeypointOrder::OpenPose);
        let root = model.joints_for_shape(&a.params.betas)[0];
        manos.insert(a.id.to_string(), json!({ "rot": a.params.global_orient, "hand_pose": a.params.pose.to_vec(), "shape": a.params.betas, "trans": a.params.trans, "root_joint": root }));
        j3.insert(a.id.to_string(), json!(kp.iter().map(|p| p.map(|x| x * 1000.0)).collect::<Vec<_>>()));
        let uv: Vec<[f64; 2]> = kp.iter().map(|p| c.pinhole_project(p)).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in &uv {
            for d in 0..2 {
                lo[d] = lo[d].min(q[d]);
                hi[d] = hi[d].max(q[d]);
            }
        }
        j2.insert(a.id.to_string(), json!(uv));
        bbox.insert(a.id.to_string(), json!({ "tl": lo, "br": hi }));
    }
    let annot = json!({
        "hand_type": "right",
        "subject_id": "sim",
        "scene": "normal",
        "gesture_type": if matches!(motion.gesture, crate::sim::Gesture::Random) { "random" } else { "fixed" },
        "motion_type": serde_json::to_value(motion.gesture).unwrap_or(Value::Null),
        "annoted": sim.annotations.iter().map(|a| a.id.to_string()).collect::<Vec<_>>(),
        // Annotation k at t_first + delta_time + k·10⁶/15 µs; the simulation's frames are at k·10⁶/15.
        "delta_time": -(t_first as f64),
        "camera_info": { "event": { "K": k, "K_old": k, "K_new": k, "dist": [0.0, 0.0, 0.0, 0.0, 0.0], "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
        "manos": manos,
        "3d_joints": j3,
        "2d_joints": { "event": j2 },
        "bbox": { "event": bbox },
        "simulation": { "gesture": motion.gesture, "speed": motion.speed, "distance_m": motion.distance_m, "steps": sim.steps, "events": sim.events.len() },
    });
    let path = dir.join("annot.json");
    let text = serde_json::to_string_pretty(&annot).map_err(|e| DatasetError::Json { path: path.clone(), message: e.to_string() })?;
    std::fs::write(&path, text).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
    Ok(events_path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_annotations_name_the_key() {
        let dir = std::env::temp_dir().join(format!("evhandfit-annot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s = EventStream::from_columns(vec![5], vec![1], vec![1], vec![true], 346, 260).unwrap();
        eio::write(&dir.join("events.npz"), &s).unwrap();
        let write = |j: &str| std::fs::write(dir.join("annot.json"), j).unwrap();
        write("{");
        assert!(matches!(Sequence::load(&dir), Err(DatasetError::Json { .. })));
        write(r#"{"hand_type": "right"}"#);
        assert!(matches!(Sequence::load(&dir), Err(DatasetError::Missing { key }) if key == "camera_info.event"));
        let cam = r#""camera_info": {"event": {"K": [[300,0,170],[0,300,130],[0,0,1]]}}"#;
        write(&format!(
            r#"{{"hand_type": "right", {cam}, "delta_time": 10, "manos": {{"0": {{"rot": [0,0], "hand_pose": [], "shape": [], "trans": [0,0,0], "root_joint": [0,0,0]}}}}}}"#
        ));
        assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "manos.0.rot"));
        write(&format!(r#"{{"hand_type": "right", {cam}, "delta_time": 10, "3d_joints": {{"3": [[1,2,3]]}}}}"#));
        assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "3d_joints.3"));
        write(&format!(r#"{{"hand_type": "right", {cam}, "delta_time": 10}}"#));
        let seq = Sequence::load(&dir).unwrap();
        assert!(seq.frames.is_empty() && seq.camera.fx == 300.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A folder whose camera has distortion: events come back through the undistortion map
    /// (every one inside the K_new image, a few dropped at the border), and a left hand's are
    /// mirrored about cx.
    #[test]
    fn distorted_and_left_hand_folders_are_undistorted_and_mirrored() {
        let dir = std::env::temp_dir().join(format!("evhandfit-annot-dist-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut s = EventStream::new(346, 260);
        for i in 0..2000u32 {
            s.push(i as i64, (i * 7 % 346) as u16, (i * 13 % 260) as u16, i % 2 == 0);
        }
        eio::write(&dir.join("events.npz"), &s).unwrap();
        let cam = r#""camera_info": {"event": {"K_old": [[300,0,173],[0,300,130],[0,0,1]], "K_new": [[280,0,170],[0,280,128],[0,0,1]], "dist": [[-0.3, 0.1, 0.001, -0.002, 0.0]]}}"#;
        for hand in ["right", "left"] {
            std::fs::write(dir.join("annot.json"), format!(r#"{{"hand_type": "{hand}", {cam}, "delta_time": 0}}"#)).unwrap();
            let seq = Sequence::load(&dir).unwrap();
            assert!(!seq.raw_camera.distortion.is_zero() && seq.camera.distortion.is_zero());
            let ev = seq.events().unwrap();
            assert!(ev.len() > 1500 && ev.len() <= 2000, "{} of 2000 kept", ev.len());
            ev.validate().unwrap();
            let un = Undistorter::new(&seq.raw_camera, &seq.camera).unwrap();
            let (x, y) = un.map(s.x[0], s.y[0]).unwrap_or((0, 0));
            if hand == "right" && un.map(s.x[0], s.y[0]).is_some() {
                assert_eq!((ev.x[0], ev.y[0]), (x, y));
            }
            if hand == "left" {
                assert!(seq.is_left());
                let right = Sequence { hand_type: "right".into(), ..seq.clone() }.events().unwrap();
                assert_eq!(ev, right.mirrored_x(seq.camera.cx));
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Mirroring camera-frame parameters of a hand equals mirroring its geometry (x ← −x), for
    /// the built-in hand and its exact mirror image.
    #[test]
    fn mirrored_parameters_give_the_mirrored_hand() {
        let right = hand_model::builtin::load().unwrap();
        let left = right.mirrored();
        let mut p = HandParams::zeros();
        p.global_orient = [0.3, -1.2, 0.5];
        p.trans = [0.05, -0.02, 0.5];
        p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.03 * (i % 7) as f64 - 0.1);
        p.betas[0] = 0.7;
        let l = left.forward(&p);
        let r = right.forward(&mirror_camera_params(&p));
        for (a, b) in l.vertices.iter().zip(&r.vertices) {
            assert!((a[0] + b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12 && (a[2] - b[2]).abs() < 1e-12);
        }
    }
}
