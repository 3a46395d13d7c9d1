//! Rerun logging of fits (feature `viz`): every solver iteration of every frame, with the entity
//! layout documented in `docs/RERUN.md`.
//!
//! Timelines: `frame` (window index), `iteration` (solver iteration; −1 = the start),
//! `time_us` (the window's end, µs). The camera frame is the world frame (x right, y down,
//! z forward: `ViewCoordinates::RDF`); 2-D entities under `world/camera` are in its pixels.

use std::path::Path;

use hand_model::{HandModel, HandParams, KeypointOrder};

use crate::camera::Camera;
use crate::flow::mesh::{MeshFlow, MeshFlowConfig};
use crate::flow::FlowField;
use crate::iwe::{normalised_times, warp_and_vote, Iwe};
use crate::objective::cm::event_flow;
use crate::objective::contour::ContourPairs;
use crate::objective::total::{ObjectiveConfig, Terms};
use crate::preview::{flow_image, iwe_image};
use crate::window::FitWindow;

/// Where the log goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// An `.rrd` file.
    Save(std::path::PathBuf),
    /// A viewer started from `rerun` on PATH.
    Spawn,
    /// A running viewer (`rerun+http://127.0.0.1:9876/proxy`).
    Connect(String),
}

/// A logging failure (Rerun's message).
#[derive(Debug, thiserror::Error)]
#[error("rerun: {0}")]
pub struct VizError(String);

fn err(e: impl std::fmt::Display) -> VizError {
    VizError(e.to_string())
}

/// Entity paths (docs/RERUN.md).
pub mod paths {
    /// Camera-frame 3-D space.
    pub const WORLD: &str = "world";
    /// The pinhole; its children are 2-D, in pixels.
    pub const CAMERA: &str = "world/camera";
    /// The window's events (red ON, green OFF).
    pub const EVENTS: &str = "world/camera/events";
    /// The projected mesh vertices of the iterate.
    pub const MESH_2D: &str = "world/camera/mesh";
    /// The iterate's 21 keypoints and bones in the image.
    pub const KEYPOINTS_2D: &str = "world/camera/keypoints";
    /// The ground truth's, when known.
    pub const KEYPOINTS_2D_GT: &str = "world/camera/keypoints_gt";
    /// Edge correspondences (vertex → key pixel) as line strips.
    pub const CORRESPONDENCES: &str = "world/camera/correspondences";
    /// The contour term's silhouette vertices of the iterate (magenta).
    pub const CONTOUR: &str = "world/camera/contour";
    /// The contour term's edge map: the pixels of the window's latest events (cyan).
    pub const EDGE_MAP: &str = "world/camera/edge_map";
    /// The keypoint network's detections at t1 (2-D points, radius σ).
    pub const KEYPOINTS_DETECTED: &str = "world/camera/keypoints_detected";
    /// The iterate's mesh in 3-D.
    pub const MESH: &str = "world/hand/mesh";
    /// The iterate's keypoints in 3-D.
    pub const KEYPOINTS: &str = "world/hand/keypoints";
    /// The ground truth's keypoints in 3-D.
    pub const KEYPOINTS_GT: &str = "world/hand_gt/keypoints";
    /// Forward IWE (t_ref = 1).
    pub const IWE_FW: &str = "images/iwe_fw";
    /// Backward IWE (t_ref = 0).
    pub const IWE_BW: &str = "images/iwe_bw";
    /// Mesh flow (colour wheel).
    pub const FLOW: &str = "images/flow";
    /// Loss scalars: `loss/{total,cm,edge,smooth,contour}`.
    pub const LOSS: &str = "loss";
    /// MPJPE of the iterate against the ground truth (mm).
    pub const MPJPE: &str = "metrics/mpjpe_mm";
}

/// Parent keypoint of each native keypoint (bones), None for the wrist.
fn bone_parent(model: &HandModel, k: usize) -> Option<usize> {
    match k {
        0..16 => model.parents[k],
        // Tips thumb, index, middle, ring, pinky hang from joints 15, 3, 6, 12, 9.
        16 => Some(15),
        17 => Some(3),
        18 => Some(6),
        19 => Some(12),
        _ => Some(9),
    }
}

/// One window being fitted: what every iteration's log needs.
#[derive(Debug, Clone, Copy)]
pub struct FrameContext<'a> {
    /// The window (its events as the objective sees them, after the cap).
    pub win: &'a FitWindow<'a>,
    /// Ground truth φ₁, when known.
    pub gt: Option<&'a HandParams>,
    /// The objective settings (flow samples).
    pub objective: &'a ObjectiveConfig,
    /// Window index.
    pub frame: i64,
}

/// A Rerun recording.
#[derive(Debug, Clone)]
pub struct Recorder {
    rec: rerun::RecordingStream,
    /// Streaming to a viewer (`Target::Connect`): flushes wait at most [`CONNECT_TIMEOUT`].
    remote: bool,
}

/// How long a connection to a viewer, or the final flush to it, may take.
pub const CONNECT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

/// Whether something accepts TCP connections at the host and port of a Rerun URL
/// (`rerun+http://HOST:PORT/proxy`), tried for at most [`CONNECT_TIMEOUT`].
fn viewer_listens(url: &str) -> Result<(), VizError> {
    use std::net::ToSocketAddrs;
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    let authority = rest.split('/').next().unwrap_or(rest);
    let addrs: Vec<_> = authority.to_socket_addrs().map_err(|e| VizError(format!("{url}: {e}")))?.collect();
    for a in &addrs {
        if std::net::TcpStream::connect_timeout(a, CONNECT_TIMEOUT).is_ok() {
            return Ok(());
        }
    }
    Err(VizError(format!("no Rerun viewer answers at {url} (start one with `rerun`, or log to a file with --rerun-save)")))
}

impl Recorder {
    /// Opens the recording and logs what never changes (view coordinates, pinhole, mesh
    /// topology, series names).
    pub fn new(target: &Target, model: &HandModel, cam: &Camera) -> Result<Self, VizError> {
        let b = rerun::RecordingStreamBuilder::new("evhandfit");
        let rec = match target {
            Target::Save(p) => b.save(p.clone()).map_err(err)?,
            Target::Spawn => b.spawn().map_err(err)?,
            Target::Connect(url) => {
                viewer_listens(url)?;
                b.connect_grpc_opts(url.clone()).map_err(err)?
            }
        };
        rec.log_static(paths::WORLD, &rerun::ViewCoordinates::RDF()).map_err(err)?;
        rec.log_static(
            paths::CAMERA,
            &rerun::Pinhole::from_focal_length_and_resolution([cam.fx as f32, cam.fy as f32], [cam.width as f32, cam.height as f32])
                .with_principal_point([cam.cx as f32, cam.cy as f32]),
        )
        .map_err(err)?;
        let tris: Vec<[u32; 3]> = model.faces.clone();
        rec.log_static(paths::MESH, &rerun::Mesh3D::new(vec![[0.0f32; 3]; model.v_template.len() / 3]).with_triangle_indices(tris))
            .map_err(err)?;
        for name in ["total", "cm", "edge", "smooth", "contour"] {
            rec.log_static(format!("{}/{name}", paths::LOSS), &rerun::SeriesLines::new().with_names([name])).map_err(err)?;
        }
        Ok(Self { rec, remote: matches!(target, Target::Connect(_)) })
    }

    /// Opens an `.rrd` file.
    pub fn save(path: &Path, model: &HandModel, cam: &Camera) -> Result<Self, VizError> {
        Self::new(&Target::Save(path.to_path_buf()), model, cam)
    }

    fn set_time(&self, ctx: &FrameContext<'_>, iteration: i64) {
        self.rec.set_time_sequence("frame", ctx.frame);
        self.rec.set_time_sequence("iteration", iteration);
        self.rec.set_time_sequence("time_us", ctx.win.t1);
    }

    /// The window's events (at iteration −1 of the frame).
    pub fn log_events(&self, ctx: &FrameContext<'_>) -> Result<(), VizError> {
        self.set_time(ctx, -1);
        let w = &ctx.win.events();
        let step = (w.len() / 20_000).max(1);
        let idx: Vec<usize> = (0..w.len()).step_by(step).collect();
        let pts: Vec<[f32; 2]> = idx.iter().map(|&i| [w.x[i] as f32, w.y[i] as f32]).collect();
        let colors: Vec<rerun::Color> =
            idx.iter().map(|&i| if w.p[i] { rerun::Color::from_rgb(230, 40, 40) } else { rerun::Color::from_rgb(40, 200, 40) }).collect();
        self.rec.log(paths::EVENTS, &rerun::Points2D::new(pts).with_colors(colors).with_radii([0.5f32])).map_err(err)?;
        if let Some(gt) = ctx.gt {
            let out = ctx.win.model.forward(gt);
            self.log_keypoints(ctx, &out.keypoints(KeypointOrder::Native), paths::KEYPOINTS_2D_GT, paths::KEYPOINTS_GT, [255, 255, 255])?;
        }
        Ok(())
    }

    fn log_keypoints(&self, ctx: &FrameContext<'_>, kp: &[[f64; 3]; 21], p2: &str, p3: &str, rgb: [u8; 3]) -> Result<(), VizError> {
        let color = rerun::Color::from_rgb(rgb[0], rgb[1], rgb[2]);
        let px: Vec<[f32; 2]> = kp.iter().map(|x| ctx.win.camera.pinhole_project(x).map(|v| v as f32)).collect();
        let bones: Vec<Vec<[f32; 2]>> = (0..21).filter_map(|k| bone_parent(ctx.win.model, k).map(|p| vec![px[p], px[k]])).collect();
        self.rec.log(p2, &rerun::Points2D::new(px.clone()).with_colors([color]).with_radii([2.0f32])).map_err(err)?;
        self.rec.log(format!("{p2}/bones"), &rerun::LineStrips2D::new(bones).with_colors([color])).map_err(err)?;
        let p3d: Vec<[f32; 3]> = kp.iter().map(|x| x.map(|v| v as f32)).collect();
        self.rec.log(p3, &rerun::Points3D::new(p3d).with_colors([color]).with_radii([0.003f32])).map_err(err)?;
        Ok(())
    }

    /// One iterate φ₁ with its terms (and the correspondences, when the edge term has them).
    /// `images` are the iterate's forward and backward IWEs and mesh flow when the caller has
    /// them (an objective evaluation at φ₁ made them); `None` computes them here.
    pub fn log_iterate(
        &self,
        ctx: &FrameContext<'_>,
        iteration: i64,
        p1: &HandParams,
        terms: &Terms,
        corr: &[(usize, [f64; 2])],
        images: Option<(&Iwe, &Iwe, &FlowField)>,
    ) -> Result<(), VizError> {
        self.set_time(ctx, iteration);
        let out = ctx.win.model.forward(p1);
        let verts: Vec<[f32; 3]> = out.vertices.iter().map(|v| v.map(|x| x as f32)).collect();
        self.rec.log(paths::MESH, &rerun::Mesh3D::update_fields().with_vertex_positions(verts)).map_err(err)?;
        let proj: Vec<[f32; 2]> = out.vertices.iter().map(|v| ctx.win.camera.pinhole_project(v).map(|x| x as f32)).collect();
        self.rec
            .log(
                paths::MESH_2D,
                &rerun::Points2D::new(proj.clone()).with_radii([0.4f32]).with_colors([rerun::Color::from_rgb(120, 160, 255)]),
            )
            .map_err(err)?;
        self.log_keypoints(ctx, &out.keypoints(KeypointOrder::Native), paths::KEYPOINTS_2D, paths::KEYPOINTS, [60, 120, 255])?;
        let strips: Vec<Vec<[f32; 2]>> = corr.iter().map(|(v, e)| vec![proj[*v], [e[0] as f32, e[1] as f32]]).collect();
        self.rec
            .log(paths::CORRESPONDENCES, &rerun::LineStrips2D::new(strips).with_colors([rerun::Color::from_rgb(255, 200, 0)]))
            .map_err(err)?;
        for (name, v) in [("total", terms.total), ("cm", terms.cm), ("edge", terms.edge), ("smooth", terms.smooth)] {
            self.rec.log(format!("{}/{name}", paths::LOSS), &rerun::Scalars::single(v)).map_err(err)?;
        }
        if let Some(gt) = ctx.gt {
            let (a, b) = (out.keypoints(KeypointOrder::Native), ctx.win.model.forward(gt).keypoints(KeypointOrder::Native));
            if let Ok(m) = crate::metrics::mpjpe_mm(&a, &b, 0, crate::metrics::RootInMean::Exclude) {
                self.rec.log(paths::MPJPE, &rerun::Scalars::single(m)).map_err(err)?;
            }
        }
        // IWEs and mesh flow at this iterate.
        let computed;
        let (fw, bw, field) = match images {
            Some(i) => i,
            None => {
                let cfg = MeshFlowConfig { samples: ctx.objective.samples.clone(), space: ctx.objective.rotation_space };
                let mf = MeshFlow::compute(ctx.win.model, &ctx.win.camera, &ctx.win.p0, p1, &cfg);
                let w = &ctx.win.events();
                let (tt, flow) = (normalised_times(w, ctx.win.t0, ctx.win.t1), event_flow(w, mf.field()));
                let (wd, ht) = (mf.field().width, mf.field().height);
                computed = (warp_and_vote(w, &tt, &flow, 1.0, wd, ht), warp_and_vote(w, &tt, &flow, 0.0, wd, ht), mf.into_field());
                (&computed.0, &computed.1, &computed.2)
            }
        };
        for (path, iwe) in [(paths::IWE_FW, fw), (paths::IWE_BW, bw)] {
            let img = iwe_image(iwe);
            self.rec.log(path, &rerun::Image::from_rgb24(img.data, [img.width as u32, img.height as u32])).map_err(err)?;
        }
        let fimg = flow_image(field);
        self.rec.log(paths::FLOW, &rerun::Image::from_rgb24(fimg.data, [fimg.width as u32, fimg.height as u32])).map_err(err)?;
        Ok(())
    }

    /// The contour term at an iterate: its silhouette vertices `pairs.contour`, the window's edge
    /// map and `loss/contour` (unweighted).
    pub fn log_contour(
        &self,
        ctx: &FrameContext<'_>,
        iteration: i64,
        p1: &HandParams,
        pairs: &ContourPairs,
        loss: f64,
    ) -> Result<(), VizError> {
        self.set_time(ctx, iteration);
        let out = ctx.win.model.forward(p1);
        let px: Vec<[f32; 2]> = pairs.contour.iter().map(|&j| ctx.win.camera.pinhole_project(&out.vertices[j]).map(|x| x as f32)).collect();
        self.rec
            .log(paths::CONTOUR, &rerun::Points2D::new(px).with_radii([1.0f32]).with_colors([rerun::Color::from_rgb(255, 0, 255)]))
            .map_err(err)?;
        let edges: Vec<[f32; 2]> = ctx.win.edge_map(&ctx.objective.contour).edges.iter().map(|e| [e[0] as f32, e[1] as f32]).collect();
        self.rec
            .log(paths::EDGE_MAP, &rerun::Points2D::new(edges).with_radii([0.5f32]).with_colors([rerun::Color::from_rgb(0, 220, 255)]))
            .map_err(err)?;
        self.rec.log(format!("{}/contour", paths::LOSS), &rerun::Scalars::single(loss)).map_err(err)?;
        Ok(())
    }

    /// Logs the window's detected keypoints (each a circle of radius σ_j) and the keypoint
    /// term's value at `iteration`.
    pub fn log_detections(&self, ctx: &FrameContext<'_>, iteration: i64, loss: f64) -> Result<(), VizError> {
        let Some(det) = ctx.win.detections() else { return Ok(()) };
        self.set_time(ctx, iteration);
        let px: Vec<[f32; 2]> = det.uv.iter().map(|k| k.map(|x| x as f32)).collect();
        let radii: Vec<f32> = det.sigma.iter().map(|&s| s as f32).collect();
        self.rec
            .log(paths::KEYPOINTS_DETECTED, &rerun::Points2D::new(px).with_radii(radii).with_colors([rerun::Color::from_rgb(255, 200, 0)]))
            .map_err(err)?;
        self.rec.log(format!("{}/keypoints", paths::LOSS), &rerun::Scalars::single(loss)).map_err(err)?;
        Ok(())
    }

    /// Logs the window's events and the fit's start (iteration 0), and returns the hook for
    /// [`crate::solve::fit_window_with`] that logs each iterate as the solver makes it: its
    /// mesh, keypoints, IWEs, flow and per-term losses. The hook owns copies of what it logs;
    /// a failed log does not stop the fit ([`Recorder::flush`] reports the sink's errors).
    pub fn iteration_hook(&self, ctx: &FrameContext<'_>, init: &HandParams) -> Result<crate::solve::IterationHook, VizError> {
        use crate::objective::total::{objective_with_gradient_in, ObjectiveScratch};
        let w = ctx.win;
        let (model, camera, events, objective) = (w.model.clone(), w.camera, w.events().to_stream(), ctx.objective.clone());
        let (t0, t1, p0, gt, frame, det) = (w.t0, w.t1, w.p0, ctx.gt.copied(), ctx.frame, w.detections().copied());
        let rec = self.clone();
        let mut sc = ObjectiveScratch::with_dense_flow();
        let mut log = move |it: i64, p: &HandParams| -> Result<(), VizError> {
            // The events are already capped: the window holds them as they are.
            let win = FitWindow::new(&model, &camera, events.as_window(), (t0, t1), &p0, &objective).with_detections(det);
            let ctx = FrameContext { win: &win, gt: gt.as_ref(), objective: &objective, frame };
            if it == 0 {
                rec.log_events(&ctx)?;
            }
            let terms = objective_with_gradient_in(&mut sc, &win, p, &objective).0;
            let corr: Vec<(usize, [f64; 2])> = sc.correspondences().iter().map(|c| (c.vertex, c.target)).collect();
            rec.log_iterate(&ctx, it, p, &terms, &corr, sc.images())?;
            if objective.lambda_contour != 0.0 {
                rec.log_contour(&ctx, it, p, sc.contour_pairs(), terms.contour)?;
            }
            if objective.lambda_keypoints != 0.0 {
                rec.log_detections(&ctx, it, terms.keypoints)?;
            }
            Ok(())
        };
        log(0, init)?;
        Ok(Box::new(move |it, x, _| {
            if let Ok(p) = HandParams::try_from_slice(x) {
                let _ = log(it as i64, &p);
            }
        }))
    }

    /// Writes everything out (call before exiting). To a viewer, waits at most
    /// [`CONNECT_TIMEOUT`]; where the viewer has gone, the undelivered log is abandoned so that
    /// the program can exit (Rerun's stream would otherwise wait for it when dropped).
    pub fn flush(&self) -> Result<(), VizError> {
        if !self.remote {
            return self.rec.flush_blocking().map_err(err);
        }
        let r = self.rec.flush_with_timeout(CONNECT_TIMEOUT).map_err(err);
        if r.is_err() {
            std::mem::forget(self.rec.clone());
        }
        r
    }
}
