//! [`FitWindow`]: one window of a fit as every stage sees it — the hand model, the camera, the
//! window's events (capped once, here), its span [t0, t1) and φ₀, the parameters at t0 that the
//! fit holds, and the keypoints a detector found at t1 when one ran. The objective, the
//! solvers' problem, the Rerun log and the commands all take it.

use std::sync::OnceLock;

use hand_model::{HandModel, HandParams};

use crate::camera::Camera;
use crate::events::{filters, EventStream, Window};
use crate::objective::contour::{ContourConfig, EdgeMap};
use crate::objective::keypoints::Detections;
use crate::objective::total::ObjectiveConfig;

/// The events of a [`FitWindow`]: the caller's, or the seeded subsample of them.
#[derive(Debug, Clone)]
enum Events<'a> {
    All(Window<'a>),
    Capped(EventStream),
}

/// One window to fit (module doc).
#[derive(Debug, Clone)]
pub struct FitWindow<'a> {
    /// The hand model.
    pub model: &'a HandModel,
    /// The (undistorted) camera.
    pub camera: Camera,
    /// Window start (µs): the time of φ₀.
    pub t0: i64,
    /// Window end (µs): the time of the fitted φ₁.
    pub t1: i64,
    /// φ₀, held.
    pub p0: HandParams,
    events: Events<'a>,
    /// The latest events' edge map, made on first use ([`FitWindow::edge_map`]).
    edge_map: OnceLock<EdgeMap>,
    /// The keypoints a detector found at t1 ([`FitWindow::with_detections`]).
    detections: Option<Detections>,
}

impl<'a> FitWindow<'a> {
    /// The window `(t0, t1)` of `events`, from φ₀ = `p0`, its events capped at
    /// `cfg.event_cap`: beyond the cap a uniform subsample seeded by `cfg.seed`, in time order
    /// (the reference code caps at 10 000).
    pub fn new(
        model: &'a HandModel,
        camera: &Camera,
        events: Window<'a>,
        (t0, t1): (i64, i64),
        p0: &HandParams,
        cfg: &ObjectiveConfig,
    ) -> Self {
        let events = if events.len() > cfg.event_cap {
            Events::Capped(filters::subsample_window(&events, cfg.event_cap, cfg.seed))
        } else {
            Events::All(events)
        };
        Self { model, camera: *camera, t0, t1, p0: *p0, events, edge_map: OnceLock::new(), detections: None }
    }

    /// The window `(t0, t1)` of `events` from φ₀ = `p0` with all its events (for what does not
    /// cap them: the learned initialiser).
    pub fn uncapped(model: &'a HandModel, camera: &Camera, events: Window<'a>, (t0, t1): (i64, i64), p0: &HandParams) -> Self {
        Self { model, camera: *camera, t0, t1, p0: *p0, events: Events::All(events), edge_map: OnceLock::new(), detections: None }
    }

    /// The events the objective sees (after the cap).
    pub fn events(&self) -> Window<'_> {
        match &self.events {
            Events::All(w) => *w,
            Events::Capped(s) => s.as_window(),
        }
    }

    /// How many events the objective sees.
    pub fn len(&self) -> usize {
        match &self.events {
            Events::All(w) => w.len(),
            Events::Capped(s) => s.len(),
        }
    }

    /// The edge map of the window's latest events for the contour term, made on the first call
    /// (with that call's `cfg`; a window is fitted under one objective).
    pub fn edge_map(&self, cfg: &ContourConfig) -> &EdgeMap {
        self.edge_map.get_or_init(|| EdgeMap::of_window(&self.events(), (self.t0, self.t1), cfg))
    }

    /// The same window carrying a detector's keypoints at t1, for the keypoint term
    /// ([`crate::objective::keypoints`]).
    pub fn with_detections(mut self, det: Option<Detections>) -> Self {
        self.detections = det;
        self
    }

    /// The detected keypoints at t1, if any.
    pub fn detections(&self) -> Option<&Detections> {
        self.detections.as_ref()
    }

    /// Whether the window has no events.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
