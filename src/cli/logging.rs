//! The Rerun log of a command's fits (a no-op unless a target is given; an error when one is
//! given to a build without the `viz` feature).

use anyhow::Result;
use evhandfit::camera::Camera;
use evhandfit::objective::total::ObjectiveConfig;
use evhandfit::solve::IterationHook;
use evhandfit::window::FitWindow;
use hand_model::{HandModel, HandParams};

use super::common::VizArgs;

/// One window being fitted, as the log needs it.
#[cfg_attr(not(feature = "viz"), allow(dead_code))] // read only by the Rerun logger
pub struct FrameLog<'a> {
    pub win: &'a FitWindow<'a>,
    pub gt: Option<&'a HandParams>,
    pub objective: &'a ObjectiveConfig,
    pub frame: i64,
    pub init: &'a HandParams,
}

/// The log.
pub struct Logger {
    #[cfg(feature = "viz")]
    rec: Option<evhandfit::viz::Recorder>,
    /// Logging to a viewer (`--rerun-connect`): its failures are warnings.
    #[cfg(feature = "viz")]
    remote: bool,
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
                // A viewer that does not answer is a warning: the command runs without the log.
                Some(t @ Target::Connect(_)) => {
                    Recorder::new(&t, model, cam).map_err(|e| eprintln!("warning: {e}; continuing without the Rerun log")).ok()
                }
                Some(t) => Some(Recorder::new(&t, model, cam)?),
                None => None,
            };
            let remote = v.rerun_connect.is_some();
            Ok(Self { rec, remote })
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
            let ctx = evhandfit::viz::FrameContext { win: f.win, gt: f.gt, objective: f.objective, frame: f.frame };
            return Ok(Some(rec.iteration_hook(&ctx, f.init)?));
        }
        #[cfg(not(feature = "viz"))]
        let _ = f;
        Ok(None)
    }

    /// Writes the log out.
    pub fn flush(&self) -> Result<()> {
        #[cfg(feature = "viz")]
        if let Some(rec) = &self.rec {
            if let Err(e) = rec.flush() {
                if self.remote {
                    eprintln!("warning: {e}: the viewer did not take the whole log");
                } else {
                    return Err(e.into());
                }
            }
        }
        Ok(())
    }
}
