//! EvRealHands sequence folders (REFERENCE.md §2), real or simulated: one event file
//! (`*.aedat4`, or `events.npz` for simulated folders) and `annot.json`.
//!
//! Loading follows EvHandPose's loader (`core/dataset/dataset.py`) and evaluation
//! (`scripts/eval.py`) point by point (docs/DATASET.md has the table of keys):
//! - events: sorted by time (stable) when the file has backward steps, counted
//!   ([`Sequence::backward_steps`]); time zero is the earliest event;
//! - camera: events are undistorted with `K_old` + `dist` (4, 5, 8, 12 or 14 OpenCV
//!   coefficients) onto `K_new`'s pixels by OpenCV's `undistortPoints` scheme
//!   ([`crate::events::Undistorter`]); projection, mirroring and evaluation use
//!   `camera_info.event.K` (`K_new` when the file has no `K`);
//! - MANO parameters, world → camera about the wrist: R_c = R·exp(rot), rot_c = log(R_c),
//!   trans_c = R·(trans + J_0) − J_0 + T/1000, J_0 = `root_joint`, T in mm;
//! - `3d_joints` (mm, world, OpenPose order) → metres, camera frame: X_c = R·X_w/1000 + T/1000;
//! - left hands become right hands: events x ← 2·cx − x (cx of K), joints x ← −x, and the
//!   parameters from `manos_flip` (the right-hand MANO fit to the mirrored hand, which the
//!   reference reads); a folder without `manos_flip` has its `manos` mirrored instead
//!   (rotations (a, b, c) → (a, −b, −c), trans x ← −x: exact for a MANO left/right pair, whose
//!   J_0 mirror each other);
//! - ground truth: the frames in both the MANO key and `3d_joints` (the reference's
//!   intersection); fast-motion sequences (`motion_type` `fast`) have none in 3-D, and their
//!   frames are `annotf.json`'s 2-D joints ([`GtFrame::joints_2d`], scored by
//!   [`crate::metrics::reference_2d_errors`] after projecting with its `K`);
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
    /// A fast-motion frame's 21 joints in the raw event image (px, OpenPose order) from
    /// `annotf.json`, x ← width − x for a left hand (the reference's evaluation).
    pub joints_2d: Option<[[f64; 2]; 21]>,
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
    /// Motion type (`normal`, `fast`; the gesture for simulated folders).
    pub motion_type: String,
    /// `fixed` or `random` (the paper's tables split by it), empty when absent.
    pub gesture_type: String,
    /// The raw camera (K_old + dist).
    pub raw_camera: Camera,
    /// The pinhole camera the events are undistorted onto (K_new).
    pub undistorted_camera: Camera,
    /// The pinhole camera of projection, mirroring and evaluation (`K`, else K_new).
    pub camera: Camera,
    /// Backward time steps in the event file, sorted away on reading.
    pub backward_steps: usize,
    /// Where a left hand's parameters came from: `manos_flip`, or `manos` mirrored here
    /// (empty for a right hand).
    pub left_source: String,
    /// A fast-motion sequence's 2-D evaluation camera: `annotf.json`'s `camera_info.event.K`,
    /// which projects the predicted joints onto [`GtFrame::joints_2d`].
    pub fast_camera: Option<Camera>,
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
    /// Loads `dir/annot.json` and finds the event file, which is read once (sorted) for its
    /// earliest event (time zero, where the annotations are placed) and its backward steps.
    /// [`Sequence::load_with_events`] keeps what that reading gives.
    pub fn load(dir: &Path) -> Result<Self, DatasetError> {
        Self::load_raw(dir).map(|(seq, _)| seq)
    }

    /// [`Sequence::load`] and [`Sequence::events`] from one reading of the event file.
    pub fn load_with_events(dir: &Path) -> Result<(Self, EventStream), DatasetError> {
        let (seq, raw) = Self::load_raw(dir)?;
        let events = seq.prepare(&raw);
        Ok((seq, events))
    }

    /// The sequence and its event file's events as read (sorted, raw camera).
    fn load_raw(dir: &Path) -> Result<(Self, EventStream), DatasetError> {
        let path = dir.join("annot.json");
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        let v: Value = serde_json::from_str(&text).map_err(|e| DatasetError::Json { path: path.clone(), message: e.to_string() })?;
        let hand_type = get(&v, "hand_type")?.as_str().unwrap_or("right").to_ascii_lowercase();
        let left = hand_type == "left";
        let text_of = |k: &str| v.get(k).and_then(Value::as_str).unwrap_or("").to_owned();
        let cam = get(&v, "camera_info.event")?;
        let k_old = mat3(get(cam, "K_old").or_else(|_| get(cam, "K"))?, "camera_info.event.K_old")?;
        let k_new = mat3(get(cam, "K_new").or_else(|_| get(cam, "K"))?, "camera_info.event.K_new")?;
        let k = mat3(get(cam, "K").or_else(|_| get(cam, "K_new"))?, "camera_info.event.K")?;
        let dist = match cam.get("dist") {
            Some(d) => {
                let c = numbers(d, "camera_info.event.dist")?;
                Distortion::from_opencv(&c).ok_or_else(|| DatasetError::Bad {
                    key: "camera_info.event.dist".into(),
                    what: format!("{} coefficients, expected 4, 5, 8, 12 or 14 (OpenCV's order)", c.len()),
                })?
            }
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
        // The whole file, sorted, for its earliest event and its count of backward steps.
        let read = eio::read_counted(&events_path, &ReadOptions::default())?;
        let (w, h) = (read.stream.width, read.stream.height);
        let raw_camera = camera_from_k(&k_old, w as u32, h as u32, dist)?;
        let undistorted_camera = camera_from_k(&k_new, w as u32, h as u32, Distortion::default())?;
        let camera = camera_from_k(&k, w as u32, h as u32, Distortion::default())?;
        let delta_time_us =
            get(&v, "delta_time")?.as_f64().ok_or_else(|| DatasetError::Bad { key: "delta_time".into(), what: "not a number".into() })?;
        let t_first = read.stream.t.first().copied().unwrap_or(0);
        let backward_steps = read.backward_steps;
        let raw = read.stream;
        // A left hand: the right-hand fit of the mirrored hand where the file has it.
        let (mano_key, mirror) = match (left, v.get("manos_flip").and_then(Value::as_object).is_some()) {
            (true, true) => ("manos_flip", false),
            (true, false) => ("manos", true),
            (false, _) => ("manos", false),
        };
        let manos = v.get(mano_key).and_then(Value::as_object);
        let joints3d = v.get("3d_joints").and_then(Value::as_object);
        // The reference scores the frames in both; a folder with only one of them (simulated
        // folders may lack `3d_joints`) is scored on that one.
        let keys = |m: Option<&serde_json::Map<String, Value>>| -> Vec<usize> {
            let mut k: Vec<usize> = m.iter().flat_map(|m| m.keys()).filter_map(|k| k.parse().ok()).collect();
            k.sort_unstable();
            k
        };
        let (mano_ids, joint_ids) = (keys(manos), keys(joints3d));
        let ids: Vec<usize> = match (manos.is_some(), joints3d.is_some()) {
            (true, true) => mano_ids.iter().copied().filter(|i| joint_ids.binary_search(i).is_ok()).collect(),
            (true, false) => mano_ids,
            _ => joint_ids,
        };
        let mut frames = Vec::with_capacity(ids.len());
        for id in ids {
            let key = id.to_string();
            let params = match manos.and_then(|m| m.get(&key)) {
                Some(m) => {
                    let p = mano_to_camera(m, &format!("{mano_key}.{key}"), &r, &t_mm)?;
                    Some(if mirror { mirror_camera_params(&p) } else { p })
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
            frames.push(GtFrame { id, t_us, params, joints, joints_2d: None });
        }
        let fast_camera = if text_of("motion_type") == "fast" {
            let f = fast_frames(dir, w as u32, h as u32, t_first, delta_time_us)?;
            // Fast-motion sequences have no 3-D ground truth in the reference (its loader zeroes
            // them): their frames are the 2-D ones.
            let (cam, mut fr) = f.map_or((None, vec![]), |(c, fr)| (Some(c), fr));
            fr.sort_by_key(|f| f.id);
            frames = fr;
            cam
        } else {
            None
        };
        let undistorter = if raw_camera == undistorted_camera {
            None
        } else {
            Some(
                Undistorter::new(&raw_camera, &undistorted_camera)
                    .map_err(|e| DatasetError::Bad { key: "camera_info.event".into(), what: e.to_string() })?,
            )
        };
        let seq = Self {
            dir: dir.into(),
            events_path,
            hand_type,
            scene: text_of("scene"),
            motion_type: text_of("motion_type"),
            gesture_type: text_of("gesture_type"),
            raw_camera,
            undistorted_camera,
            camera,
            backward_steps,
            fast_camera,
            left_source: match (left, mirror) {
                (false, _) => String::new(),
                (true, false) => "manos_flip".into(),
                (true, true) => "manos, mirrored".into(),
            },
            delta_time_us,
            frames,
            undistorter,
        };
        Ok((seq, raw))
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
            Some(u) => u.apply(raw, &self.undistorted_camera),
            None => raw.clone(),
        };
        if self.is_left() {
            s = s.mirrored_x(self.camera.cx);
        }
        s
    }
}

/// A fast-motion folder's 2-D ground truth from `annotf.json` (None without the file): its
/// camera (`camera_info.event.K`) and the frames with 21 joints in `2d_joints.event` that are
/// also in its `3d_joints`, as the reference's evaluation scores them.
fn fast_frames(dir: &Path, w: u32, h: u32, t_first: i64, delta_time_us: f64) -> Result<Option<(Camera, Vec<GtFrame>)>, DatasetError> {
    let path = dir.join("annotf.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
    let v: Value = serde_json::from_str(&text).map_err(|e| DatasetError::Json { path: path.clone(), message: e.to_string() })?;
    let k = mat3(get(&v, "camera_info.event.K")?, "annotf.json camera_info.event.K")?;
    let cam = camera_from_k(&k, w, h, Distortion::default())?;
    let left = v.get("hand_type").and_then(Value::as_str).is_some_and(|s| s.eq_ignore_ascii_case("left"));
    let j2 = get(&v, "2d_joints.event")?
        .as_object()
        .ok_or_else(|| DatasetError::Bad { key: "annotf.json 2d_joints.event".into(), what: "not an object".into() })?;
    let j3 = v.get("3d_joints").and_then(Value::as_object);
    let mut frames = vec![];
    for (key, value) in j2 {
        let Ok(id) = key.parse::<usize>() else { continue };
        if j3.is_none_or(|m| !m.contains_key(key)) {
            continue;
        }
        let x = numbers(value, &format!("annotf.json 2d_joints.event.{key}"))?;
        if x.is_empty() {
            continue; // unannotated: `[]`
        }
        if x.len() != 42 {
            return Err(DatasetError::Bad {
                key: format!("annotf.json 2d_joints.event.{key}"),
                what: format!("{} values, expected 21×2", x.len()),
            });
        }
        let joints_2d = std::array::from_fn(|i| [if left { w as f64 - x[2 * i] } else { x[2 * i] }, x[2 * i + 1]]);
        let t_us = t_first + (delta_time_us + id as f64 * 1e6 / ANNOTATION_FPS).round() as i64;
        frames.push(GtFrame { id, t_us, params: None, joints: None, joints_2d: Some(joints_2d) });
    }
    Ok(Some((cam, frames)))
}

/// Camera-frame left-hand parameters → the mirrored right hand (x ← −x).
pub fn mirror_camera_params(p: &HandParams) -> HandParams {
    let mut m = p.mirrored();
    m.trans = [-p.trans[0], p.trans[1], p.trans[2]];
    m
}

/// How [`write_simulated`] records a simulation.
#[derive(Debug, Clone, Copy, Default)]
pub struct FolderStyle {
    /// Events as `events.aedat4` (LZ4) instead of `events.npz`.
    pub aedat4: bool,
    /// Record the hand as a left hand: events mirrored about cx, `manos` the mirrored (left)
    /// parameters, `manos_flip` the simulated right hand, `3d_joints` and `2d_joints` mirrored.
    /// The loader turns it back into the simulated right hand.
    pub left: bool,
    /// Record through this raw, distorted camera (`K_old` + `dist`; `K` = the simulation's
    /// pinhole camera): each event moves to the raw pixel nearest to where the distortion puts
    /// it (dropped outside the sensor), and `2d_joints` are distorted too.
    pub raw_camera: Option<Camera>,
    /// Write this `K_new` (the undistortion's target; `K` where None): events and `2d_joints`
    /// are recorded so that undistortion onto `K_new` puts them where the simulation saw them in
    /// `K`'s image, which the loader projects with.
    pub undistorted_camera: Option<Camera>,
}

/// A `K_new` for [`FolderStyle::undistorted_camera`] that differs from the simulation's
/// pinhole `K` as `cv2.getOptimalNewCameraMatrix` makes one differ: 3 % shorter focal lengths,
/// the principal point 0.8 px and 0.6 px off.
pub fn davis346_undistorted_camera(pinhole: &Camera) -> Camera {
    Camera { fx: pinhole.fx * 0.97, fy: pinhole.fy * 0.97, cx: pinhole.cx - 0.8, cy: pinhole.cy + 0.6, ..*pinhole }
}

/// A DAVIS346-like raw camera for [`FolderStyle::raw_camera`]: the simulation's pinhole with
/// 4 % longer focal lengths, the principal point 1.5 px off, and 5 coefficients of barrel
/// distortion.
pub fn davis346_raw_camera(pinhole: &Camera) -> Camera {
    let d = Distortion::from_opencv(&[-0.3, 0.1, 0.001, -0.002, 0.0]).unwrap_or_default();
    Camera { fx: pinhole.fx * 1.04, fy: pinhole.fy * 1.04, cx: pinhole.cx + 1.5, cy: pinhole.cy - 1.5, distortion: d, ..*pinhole }
}

/// The raw pixel of an undistorted one (`pinhole` → `raw`), or None outside the raw sensor.
fn distort_pixel(pinhole: &Camera, raw: &Camera, u: f64, v: f64) -> Option<[f64; 2]> {
    let (d, _) = raw.distortion.apply(nalgebra::Vector2::new((u - pinhole.cx) / pinhole.fx, (v - pinhole.cy) / pinhole.fy));
    let q = [raw.fx * d.x + raw.cx, raw.fy * d.y + raw.cy];
    (q[0] >= -0.5 && q[1] >= -0.5 && q[0] < raw.width as f64 - 0.5 && q[1] < raw.height as f64 - 0.5).then_some(q)
}

/// Writes a simulation as an EvRealHands-style folder: `annot.json` (world = camera) and the
/// events, recorded as `style` says (right or left hand, undistorted or through a raw camera).
pub fn write_simulated(
    dir: &Path,
    model: &HandModel,
    sim: &Simulation,
    motion: &Motion,
    style: &FolderStyle,
) -> Result<PathBuf, DatasetError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?;
    let events_path = dir.join(if style.aedat4 { "events.aedat4" } else { "events.npz" });
    let c = sim.camera;
    // K_new's image is where the loader's undistortion puts the events: a simulated pixel u
    // (K's image) is recorded at the raw pixel of u read as a K_new pixel.
    let k_new = style.undistorted_camera.unwrap_or(c);
    let raw_camera = style.raw_camera.or(style.undistorted_camera.map(|_| c));
    let mut events = if style.left { sim.events.mirrored_x(c.cx) } else { sim.events.clone() };
    if let Some(raw) = &raw_camera {
        let mut out = EventStream::new(events.width, events.height);
        for i in 0..events.len() {
            if let Some(q) = distort_pixel(&k_new, raw, events.x[i] as f64, events.y[i] as f64) {
                out.push(events.t[i], q[0].round() as u16, q[1].round() as u16, events.p[i]);
            }
        }
        events = out;
    }
    eio::write(&events_path, &events)?;
    let matrix = |c: &Camera| json!([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]);
    let (k, kn) = (matrix(&c), matrix(&k_new));
    let (k_old, dist) = match &raw_camera {
        Some(r) => (matrix(r), json!(r.distortion.to_opencv()[..5].to_vec())),
        None => (k.clone(), json!([0.0, 0.0, 0.0, 0.0, 0.0])),
    };
    let t_first = sim.events.t.first().copied().unwrap_or(0);
    let (mut manos, mut flips, mut j3, mut j2, mut bbox) =
        (BTreeMap::new(), BTreeMap::new(), BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
    let mano_json = |p: &HandParams, root: [f64; 3]| json!({ "rot": p.global_orient, "hand_pose": p.pose.to_vec(), "shape": p.betas, "trans": p.trans, "root_joint": root });
    for a in &sim.annotations {
        let out = model.forward(&a.params);
        let kp = out.keypoints(KeypointOrder::OpenPose);
        let root = model.joints_for_shape(&a.params.betas)[0];
        let key = a.id.to_string();
        if style.left {
            manos.insert(key.clone(), mano_json(&mirror_camera_params(&a.params), [-root[0], root[1], root[2]]));
            flips.insert(key.clone(), mano_json(&a.params, root));
        } else {
            manos.insert(key.clone(), mano_json(&a.params, root));
        }
        let sign = if style.left { -1.0 } else { 1.0 };
        j3.insert(key.clone(), json!(kp.iter().map(|p| [sign * p[0] * 1000.0, p[1] * 1000.0, p[2] * 1000.0]).collect::<Vec<_>>()));
        let uv: Vec<[f64; 2]> = kp
            .iter()
            .map(|p| {
                let q = c.pinhole_project(p);
                let q = if style.left { [2.0 * c.cx - q[0], q[1]] } else { q };
                match &raw_camera {
                    Some(r) => distort_pixel(&k_new, r, q[0], q[1]).unwrap_or(q),
                    None => q,
                }
            })
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in &uv {
            for d in 0..2 {
                lo[d] = lo[d].min(q[d]);
                hi[d] = hi[d].max(q[d]);
            }
        }
        j2.insert(key.clone(), json!(uv));
        bbox.insert(key, json!({ "tl": lo, "br": hi }));
    }
    let mut annot = json!({
        "hand_type": if style.left { "left" } else { "right" },
        "subject_id": "sim",
        "scene": "normal",
        "gesture_type": if matches!(motion.gesture, crate::sim::Gesture::Random) { "random" } else { "fixed" },
        "motion_type": serde_json::to_value(motion.gesture).unwrap_or(Value::Null),
        "annoted": sim.annotations.iter().map(|a| a.id.to_string()).collect::<Vec<_>>(),
        // Annotation k at t_first + delta_time + k·10⁶/15 µs; the simulation's frames are at k·10⁶/15.
        "delta_time": -(t_first as f64),
        "camera_info": { "event": { "K": k, "K_old": k_old, "K_new": kn, "dist": dist, "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
        "manos": manos,
        "3d_joints": j3,
        "2d_joints": { "event": j2 },
        "bbox": { "event": bbox },
        "simulation": { "gesture": motion.gesture, "speed": motion.speed, "distance_m": motion.distance_m, "steps": sim.steps, "events": sim.events.len() },
    });
    if style.left {
        annot["manos_flip"] = json!(flips);
    }
    let path = dir.join("annot.json");
    let text = serde_json::to_string_pretty(&annot).map_err(|e| DatasetError::Json { path: path.clone(), message: e.to_string() })?;
    std::fs::write(&path, text).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
    Ok(events_path)
}

#[cfg(test)]
mod tests;
