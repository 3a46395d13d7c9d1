//! The Rerun log of a command's fits (a no-op unless a target is given; an error when one is
//! given to a build without the `viz` feature).

use anyhow::Result;
use evhandfit::camera::Camera;
use evhandfit::events::Window;
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::solve::IterationHook;
use hand_model::{HandModel, HandParams};

use super::common::VizArgs;

/// One window being fitted, as the log needs it.
#[cfg_attr(not(feature = "viz"), allow(dead_code))] // read only by the Rerun logger
pub struct FrameLog<'a> {
    pub model: &'a HandModel,
    pub camera: &'a Camera,
    pub events: Window<'a>,
    pub t0: i64,
    pub t1: i64,
    pub p0: &'a HandParams,
    pub gt: Option<&'a HandParams>,
    pub objective: &'a ObjectiveConfig,
    pub frame: i64,
    pub init: &'a HandParams,
}

/// The log.
pub struct Logger {
    #[cfg(feature = "viz")]
    rec: Option<evhandfit::viz::Recorder>,
}

impl Logger {
    /// Opens the target of `v`, if any.
    pub fn open(v: &VizArgs, model: &HandModel, cam: &Camera) -> Result<Self> {
        #[cfg(feature = "viz")]
        {
            use evhandfit::viz::{Recorder, Target};
            let target = match (&v.rerun_save, v.rerun_spawn, &v.rerun_connect) {
                (Some(p), false, None) => Some(Target::Save(p.clone())),
                (None, true, None) => Some(Target::Spawn),
                (None, false, Some(u)) => Some(Target::Connect(u.clone())),
                (None, false, None) => None,
                _ => anyhow::bail!("give one of --rerun-save, --rerun-spawn, --rerun-connect"),
            };
            let rec = match target {
                Some(t) => Some(Recorder::new(&t, model, cam)?),
                None => None,
            };
            Ok(Self { rec })
        }
        #[cfg(not(feature = "viz"))]
        {
            let _ = (model, cam);
            if v.any() {
                anyhow::bail!("this evhandfit was built without the `viz` feature: no Rerun logging");
            }
            Ok(Self {})
        }
    }

    /// Whether anything is logged.
    pub fn active(&self) -> bool {
        #[cfg(feature = "viz")]
        return self.rec.is_some();
        #[cfg(not(feature = "viz"))]
        false
    }

    /// Logs the window's events and the start (iteration 0), and returns the hook that logs
    /// each iterate live as the solver makes it (None when nothing is logged).
    pub fn begin_frame(&self, f: &FrameLog<'_>) -> Result<Option<IterationHook>> {
        #[cfg(feature = "viz")]
        if let Some(rec) = &self.rec {
            use evhandfit::objective::total::{objective_with_gradient_in, ObjectiveScratch};
            use evhandfit::viz::FrameContext;
            // The hook outlives this call: it owns copies of what it logs.
            let (model, camera, events, objective) = (f.model.clone(), *f.camera, f.events.to_stream(), f.objective.clone());
            let (t0, t1, p0, gt, frame, init) = (f.t0, f.t1, *f.p0, f.gt.copied(), f.frame, *f.init);
            let rec = rec.clone();
            let mut sc = ObjectiveScratch::with_dense_flow();
            let mut log = move |it: i64, p: &HandParams| -> Result<()> {
                let w = events.as_window();
                let ctx = FrameContext {
                    model: &model,
                    camera: &camera,
                    events: w,
                    t0,
                    t1,
                    p0: &p0,
                    gt: gt.as_ref(),
                    objective: &objective,
                    frame,
                };
                if it == 0 {
                    rec.log_events(&ctx)?;
                }
                let terms = objective_with_gradient_in(&mut sc, &model, &camera, &w, t0, t1, &p0, p, &objective).0;
                let corr: Vec<(usize, [f64; 2])> = sc.correspondences().iter().map(|c| (c.vertex, c.target)).collect();
                rec.log_iterate(&ctx, it, p, &terms, &corr, sc.images())?;
                Ok(())
            };
            log(0, &init)?;
            let hook: IterationHook = Box::new(move |it, x, _| {
                if let Ok(p) = HandParams::try_from_slice(x) {
                    // A failed log must not stop the fit; the flush at the end reports sink errors.
                    let _ = log(it as i64, &p);
                }
            });
            return Ok(Some(hook));
        }
        #[cfg(not(feature = "viz"))]
        let _ = f;
        Ok(None)
    }

    /// Writes the log out.
    pub fn flush(&self) -> Result<()> {
        #[cfg(feature = "viz")]
        if let Some(rec) = &self.rec {
            rec.flush()?;
        }
        Ok(())
    }
}
