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
        drop(read);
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
        Ok(Self {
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

    /// A simulation written as a left hand through a distorted raw camera with K_new ≠ K reads
    /// back as the simulation: K and K_new as written, and the events where the simulator put
    /// them in K's image up to the raw sensor's rounding (a few dropped at the border).
    #[test]
    fn a_simulation_written_with_k_new_distinct_from_k_reads_back_as_simulated() {
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, crate::sim::Gesture::Wave, 1.0, 0.45, 0.3, 5);
        let sim = crate::sim::simulate(&model, &motion, &crate::sim::SimConfig::default(), 0.3, 5);
        let dir = std::env::temp_dir().join(format!("evhandfit-k-new-{}", std::process::id()));
        let c = sim.camera;
        let k_new = davis346_undistorted_camera(&c);
        let style =
            FolderStyle { left: true, raw_camera: Some(davis346_raw_camera(&c)), undistorted_camera: Some(k_new), ..Default::default() };
        write_simulated(&dir, &model, &sim, &motion, &style).unwrap();
        let seq = Sequence::load(&dir).unwrap();
        assert_eq!((seq.camera.fx, seq.camera.cx, seq.camera.cy), (c.fx, c.cx, c.cy));
        assert_eq!((seq.undistorted_camera.fx, seq.undistorted_camera.cx), (k_new.fx, k_new.cx));
        let ev = seq.events().unwrap();
        let n = sim.events.len();
        assert!(ev.len() <= n && ev.len() * 100 >= n * 98, "{} of {n} kept", ev.len());
        // The loaded events are the simulated ones in order, less those dropped at the border:
        // pair them by time and polarity within 2 px, then measure how far each loaded position
        // (pixel + sub-pixel offset) is from its simulated pixel.
        assert!(!ev.sub.is_empty(), "sub-pixel positions kept");
        let (mut j, mut paired, mut sum, mut worst) = (0, 0, 0.0f64, 0.0f64);
        for i in 0..ev.len() {
            let pos = [ev.x[i] as f64 + ev.sub[i][0] as f64, ev.y[i] as f64 + ev.sub[i][1] as f64];
            let err = |j: usize| (pos[0] - sim.events.x[j] as f64).abs().max((pos[1] - sim.events.y[j] as f64).abs());
            while j < n && ((sim.events.t[j], sim.events.p[j]) != (ev.t[i], ev.p[i]) || err(j) > 2.0) {
                j += 1;
            }
            if j == n {
                break;
            }
            (paired, sum, worst) = (paired + 1, sum + err(j), worst.max(err(j)));
            j += 1;
        }
        let mean = sum / paired as f64;
        eprintln!("{paired} of {} paired: position error mean {mean:.3} px, worst {worst:.3} px", ev.len());
        // Half a raw pixel is 0.47 K_new pixels at the centre, more towards the corners where the
        // barrel distortion magnifies; positions rounded to pixels would be 1 px off in places.
        assert!(paired == ev.len() && mean < 0.4 && worst < 0.7, "{paired} paired, mean {mean}, worst {worst}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The reference loader's conventions on one folder: an AEDAT4 file with backward time
    /// steps (sorted, counted, time zero at the earliest event), K ≠ K_new (undistortion onto
    /// K_new, projection and mirroring with K), 14 distortion coefficients, a left hand with
    /// `manos_flip` (read as it is, not mirrored), and ground truth where `manos_flip` and
    /// `3d_joints` overlap.
    #[test]
    fn folders_load_as_the_reference_loader_loads_them() {
        let dir = std::env::temp_dir().join(format!("evhandfit-annot-ref-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Times 1000 + 10·i with every 50th event moved 25 µs back: 39 backward steps.
        let mut s = EventStream::new(346, 260);
        for i in 0..2000u32 {
            let t = 1000 + 10 * i as i64 - if i % 50 == 49 { 25 } else { 0 };
            s.push(t, (i * 7 % 346) as u16, (i * 13 % 260) as u16, i % 2 == 0);
        }
        // The earliest event is the second in the file: one more backward step.
        s.t[1] = 995;
        let steps = (1..s.len()).filter(|&i| s.t[i] < s.t[i - 1]).count();
        assert_eq!(steps, 41);
        eio::write(&dir.join("event.aedat4"), &s).unwrap();
        let mano = |x: f64| json!({ "rot": [0.1 + x, -0.2, 0.3], "hand_pose": vec![x; 45], "shape": vec![0.0; 10], "trans": [x, 0.01, 0.5], "root_joint": [0.0, 0.0, 0.0] });
        let joints = |x: f64| json!((0..21).map(|j| [x + j as f64, 2.0, 500.0]).collect::<Vec<_>>());
        let dist: Vec<f64> = vec![-0.3, 0.1, 0.001, -0.002, 0.0, 0.0, 0.0, 0.0, 1e-3, 0.0, -1e-3, 0.0, 0.0, 0.0];
        let annot = |hand: &str, dist: &[f64]| {
            json!({
                "hand_type": hand, "scene": "flash", "gesture_type": "random", "motion_type": "normal", "delta_time": 100.0,
                "camera_info": { "event": {
                    "K": [[290.0, 0.0, 171.0], [0.0, 290.0, 129.0], [0.0, 0.0, 1.0]],
                    "K_old": [[300.0, 0.0, 173.0], [0.0, 300.0, 130.0], [0.0, 0.0, 1.0]],
                    "K_new": [[280.0, 0.0, 170.0], [0.0, 280.0, 128.0], [0.0, 0.0, 1.0]],
                    "dist": dist, "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
                "manos": { "0": mano(0.01), "1": mano(0.02), "2": mano(0.03) },
                "manos_flip": { "1": mano(0.05), "2": mano(0.06), "4": mano(0.07) },
                "3d_joints": { "0": joints(0.0), "2": joints(1.0), "3": joints(2.0), "4": joints(3.0) },
            })
        };
        let write = |v: &Value| std::fs::write(dir.join("annot.json"), v.to_string()).unwrap();
        write(&annot("left", &dist));
        let seq = Sequence::load(&dir).unwrap();
        assert_eq!(seq.backward_steps, steps);
        assert_eq!((seq.camera.fx, seq.camera.cx), (290.0, 171.0), "K projects");
        assert_eq!((seq.undistorted_camera.fx, seq.undistorted_camera.cx), (280.0, 170.0), "K_new is the undistortion's target");
        assert_eq!((seq.raw_camera.distortion.s1, seq.raw_camera.distortion.s3), (1e-3, -1e-3));
        assert_eq!((seq.gesture_type.as_str(), seq.scene.as_str()), ("random", "flash"));
        assert_eq!(seq.left_source, "manos_flip");
        // Ground truth where `manos_flip` and `3d_joints` overlap: 2 and 4 (not 0, 1, 3).
        assert_eq!(seq.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![2, 4]);
        let i = Matrix3::identity();
        let flip4 = mano_to_camera(&mano(0.07), "m", &i, &Vector3::zeros()).unwrap();
        assert_eq!(seq.frames[1].params, Some(flip4), "manos_flip is read as it is");
        assert_eq!(seq.frames[1].joints.unwrap()[5], [-0.008, 0.002, 0.5], "3d_joints mirrored x ← −x, mm → m");
        // Time zero at the earliest event (995 µs), not the first in the file.
        assert_eq!(seq.frames[0].t_us, 995 + (100.0 + 2.0 * 1e6 / ANNOTATION_FPS).round() as i64);
        let ev = seq.events().unwrap();
        ev.validate().unwrap();
        // The same folder as a right hand: the undistorted events, unmirrored; mirrored about K's cx.
        write(&annot("right", &dist));
        let right = Sequence::load(&dir).unwrap();
        assert_eq!(right.left_source, "");
        assert_eq!(ev, right.events().unwrap().mirrored_x(171.0));
        let mut sorted = s.clone();
        sorted.sort_stable();
        assert_eq!(
            right.events().unwrap(),
            Undistorter::new(&right.raw_camera, &right.undistorted_camera).unwrap().apply(&sorted, &right.undistorted_camera)
        );
        // A left hand without `manos_flip` has its `manos` mirrored.
        let mut v = annot("left", &dist);
        v.as_object_mut().unwrap().remove("manos_flip");
        write(&v);
        let mirrored = Sequence::load(&dir).unwrap();
        assert_eq!(mirrored.left_source, "manos, mirrored");
        assert_eq!(mirrored.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![0, 2]);
        let m2 = mano_to_camera(&mano(0.03), "m", &i, &Vector3::zeros()).unwrap();
        assert_eq!(mirrored.frames[1].params, Some(mirror_camera_params(&m2)));
        // 13 coefficients are no OpenCV model.
        write(&annot("right", &dist[..13]));
        assert!(
            matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, what }) if key == "camera_info.event.dist" && what.contains("13 coefficients"))
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A fast-motion folder: no 3-D ground truth; its frames are `annotf.json`'s 2-D joints
    /// (21 of them, also in its `3d_joints`; `[]` is unannotated), mirrored x ← width − x for a
    /// left hand, with `annotf.json`'s K as the evaluation camera.
    #[test]
    fn fast_motion_folders_are_scored_in_2d_from_annotf() {
        let dir = std::env::temp_dir().join(format!("evhandfit-annot-fast-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s = EventStream::from_columns(vec![500, 600], vec![1, 2], vec![1, 2], vec![true, false], 346, 260).unwrap();
        eio::write(&dir.join("events.npz"), &s).unwrap();
        let cam = json!({ "event": { "K": [[300.0, 0.0, 170.0], [0.0, 300.0, 130.0], [0.0, 0.0, 1.0]] } });
        let mano = json!({ "rot": [0.1, 0.0, 0.0], "hand_pose": vec![0.0; 45], "shape": vec![0.0; 10], "trans": [0.0, 0.0, 0.5], "root_joint": [0.0, 0.0, 0.0] });
        let j2 = |x: f64| json!((0..21).map(|j| [x + j as f64, 40.0]).collect::<Vec<_>>());
        let j3 = json!((0..21).map(|j| [j as f64, 0.0, 500.0]).collect::<Vec<_>>());
        std::fs::write(
            dir.join("annot.json"),
            json!({ "hand_type": "left", "motion_type": "fast", "delta_time": 0.0, "camera_info": cam, "manos": { "0": mano }, "3d_joints": { "0": j3 } }).to_string(),
        )
        .unwrap();
        let seq = Sequence::load(&dir).unwrap();
        assert!(seq.frames.is_empty() && seq.fast_camera.is_none(), "no annotf.json: no ground truth for a fast sequence");
        let annotf = json!({
            "hand_type": "left",
            "camera_info": { "event": { "K": [[310.0, 0.0, 171.0], [0.0, 310.0, 129.0], [0.0, 0.0, 1.0]], "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "T": [0.0, 0.0, 0.0] } },
            "2d_joints": { "event": { "3": j2(10.0), "5": [], "7": j2(20.0), "9": j2(30.0) } },
            "3d_joints": { "3": j3, "5": j3, "9": j3 },
        });
        std::fs::write(dir.join("annotf.json"), annotf.to_string()).unwrap();
        let seq = Sequence::load(&dir).unwrap();
        assert_eq!(seq.fast_camera.map(|c| c.fx), Some(310.0));
        assert_eq!(seq.frames.iter().map(|f| f.id).collect::<Vec<_>>(), vec![3, 9], "5 is unannotated, 7 has no 3-D joints");
        let f = &seq.frames[0];
        assert!(f.params.is_none() && f.joints.is_none());
        assert_eq!(f.joints_2d.unwrap()[2], [346.0 - 12.0, 40.0]);
        assert_eq!(f.t_us, 500 + (3.0 * 1e6 / ANNOTATION_FPS).round() as i64);
        let mut bad = annotf.clone();
        bad["2d_joints"]["event"]["3"] = json!([[1.0, 2.0]]);
        std::fs::write(dir.join("annotf.json"), bad.to_string()).unwrap();
        assert!(matches!(Sequence::load(&dir), Err(DatasetError::Bad { key, .. }) if key == "annotf.json 2d_joints.event.3"));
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
