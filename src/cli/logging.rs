//! The Rerun log of a command's fits (a no-op unless a target is given; an error when one is
//! given to a build without the `viz` feature).

use anyhow::Result;
use evhandfit::camera::Camera;
use evhandfit::events::Window;
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::solve::FitResult;
use hand_model::{HandModel, HandParams};

use super::common::VizArgs;

/// One window's fit, as the log needs it.
pub struct FitLog<'a> {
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
    pub fit: &'a FitResult,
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

    /// Logs the window's events and every iterate of its fit (iteration 0 = the start).
    pub fn log_fit(&self, f: &FitLog<'_>) -> Result<()> {
        #[cfg(feature = "viz")]
        if let Some(rec) = &self.rec {
            use evhandfit::objective::total::{objective_with_gradient_in, ObjectiveScratch};
            use evhandfit::viz::FrameContext;
            let ctx = FrameContext {
                model: f.model,
                camera: f.camera,
                events: f.events,
                t0: f.t0,
                t1: f.t1,
                p0: f.p0,
                gt: f.gt,
                objective: f.objective,
                frame: f.frame,
            };
            rec.log_events(&ctx)?;
            let mut sc = ObjectiveScratch::default();
            let iterates = std::iter::once((0, *f.init))
                .chain(f.fit.trace.iter().filter_map(|e| Some((e.iter as i64, HandParams::try_from_slice(&e.params).ok()?))));
            for (it, p) in iterates {
                let terms = objective_with_gradient_in(&mut sc, f.model, f.camera, &f.events, f.t0, f.t1, f.p0, &p, f.objective).0;
                let corr: Vec<(usize, [f64; 2])> = sc.correspondences().iter().map(|c| (c.vertex, c.target)).collect();
                rec.log_iterate(&ctx, it, &p, &terms, &corr)?;
            }
        }
        #[cfg(not(feature = "viz"))]
        let _ = f;
        Ok(())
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
