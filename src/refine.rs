//! Offline refinement of a network's predictions (docs/RESULTS.md, "Refining predictions").
//! Each predicted frame k is fitted on the window of events ending at its time t_k, from its
//! prediction, with φ₀ = the previous frame's refined result and the motion prior between the
//! two ([`crate::solve::PriorCentre::Auto`]).
//!
//! [`Passes::Backward`] runs the same fits the other way in time: frame k is the end of the
//! time-reversed window [t_k, t_k + window] ([`crate::events::reversed`]) from φ₀ = the next
//! frame's refined result, so each fit sees the events after its frame (its objective mirrors the
//! forward one, up to the mesh flow's speeds, chords to the window's end). [`Passes::Both`] runs
//! both, on two threads where there are two, and keeps per frame their midpoint (per-joint slerp
//! at ½, shape and translation averaged): the two passes pull towards different neighbours'
//! predictions, so their errors partly cancel.

use hand_model::{HandModel, HandParams};

use crate::dataset::Sequence;
use crate::events::{reversed, EventStream};
use crate::interp::{interpolate, RotationSpace};
use crate::predictions::Prediction;
use crate::solve::{fit_window_with, FitConfig, FitWindow, IterationHook};
use crate::track::{InitKind, LearnedInit, TrackConfig};

/// Which way in time the fits run (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Passes {
    /// From the first frame to the last: each frame from the events before it, as `track` fits.
    Forward,
    /// From the last frame to the first: each frame from the events after it.
    Backward,
    /// Both, and per frame their midpoint (twice the time).
    Both,
}

/// One refined frame, in the order of the predictions given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// The refined parameters (the prediction where no pass fitted the frame).
    pub params: HandParams,
    /// The frame's time (µs): the prediction's, or its annotation's.
    pub t_us: i64,
    /// Solver iterations, summed over the passes.
    pub iterations: u64,
    /// Fitting time (ms), summed over the passes.
    pub ms: f64,
    /// Events in the frame's windows, summed over the passes.
    pub events: usize,
}

/// A window about to be fitted by the logged pass (the forward one, unless only the backward
/// pass runs), for a live view.
#[derive(Debug, Clone, Copy)]
pub struct RefineFrame<'a> {
    /// Position of the frame in time order.
    pub step: usize,
    /// Its prediction.
    pub prediction: &'a Prediction,
    /// The window (time-reversed in the backward pass).
    pub win: &'a FitWindow<'a>,
    /// The fit's start.
    pub init: &'a HandParams,
}

/// What [`Refine::run`] asks before each fit of the logged pass for a per-iteration hook.
pub type RefineHookFor<'a> = dyn Fn(&RefineFrame<'_>) -> Option<IterationHook> + Sync + 'a;

/// Why a refinement stopped.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// A prediction has neither a time nor an annotated frame id.
    #[error("prediction for frame {frame:?}: no time (give t_us, or a frame the sequence annotates)")]
    NoTime {
        /// Its frame id, if any.
        frame: Option<usize>,
    },
    /// The learned initialiser failed.
    #[error("frame {frame:?}: the learned initialiser: {message}")]
    Learned {
        /// The frame id.
        frame: Option<usize>,
        /// Its message.
        message: String,
    },
    /// A fit failed.
    #[error("frame {frame:?}: {message}")]
    Fit {
        /// The frame id.
        frame: Option<usize>,
        /// The solver's message.
        message: String,
    },
}

/// The refinement of one sequence's predictions (module doc).
pub struct Refine<'a> {
    /// The hand model.
    pub model: &'a HandModel,
    /// The sequence (camera and annotation times).
    pub seq: &'a Sequence,
    /// Its prepared events ([`Sequence::events`]).
    pub events: &'a EventStream,
    /// Window length, the minimum events per window and the fit's settings.
    pub cfg: &'a TrackConfig,
    /// Which way in time.
    pub passes: Passes,
    /// With [`InitKind::FlowNet`]: each fit after the first starts from this initialiser from
    /// φ₀ instead of from the prediction.
    pub learned: Option<&'a LearnedInit<'a>>,
}

impl Refine<'_> {
    /// Refines `preds`; `hook_for` may give the logged pass's fits a per-iteration hook;
    /// `progress` is called after every fit of every pass.
    pub fn run(
        &self,
        preds: &[Prediction],
        hook_for: &RefineHookFor<'_>,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Vec<Refined>, RefineError> {
        let seq = self.seq;
        let time_of = |p: &Prediction| {
            p.t_us
                .or_else(|| p.frame.and_then(|id| seq.frames.iter().find(|f| f.id == id).map(|f| f.t_us)))
                .ok_or(RefineError::NoTime { frame: p.frame })
        };
        let mut order: Vec<(usize, i64)> = preds.iter().enumerate().map(|(i, p)| Ok((i, time_of(p)?))).collect::<Result<_, _>>()?;
        order.sort_by_key(|&(_, t)| t);
        let learned = match self.cfg.init {
            InitKind::FlowNet => self.learned,
            InitKind::Previous | InitKind::ConstantVelocity | InitKind::External => None,
        };
        let frames = Frames { preds, order: &order };
        let ctx = Context { model: self.model, seq: self.seq, events: self.events, cfg: self.cfg };
        let pass = |backward: bool, log: bool, learned: Option<&LearnedInit<'_>>| {
            ctx.pass(&frames, backward, log.then_some(hook_for), learned, progress)
        };
        let (fw, bw) = match self.passes {
            Passes::Forward => (Some(pass(false, true, learned)?), None),
            Passes::Backward => (None, Some(pass(true, true, learned)?)),
            Passes::Both => {
                // Independent passes, on two threads where there are (the same results); the
                // learned initialiser is not shared between threads, so with it they take turns.
                let (f, b) = match learned {
                    None => rayon::join(|| pass(false, true, None), || pass(true, false, None)),
                    Some(l) => (pass(false, true, Some(l)), pass(true, false, Some(l))),
                };
                (Some(f?), Some(b?))
            }
        };
        let space = self.cfg.fit.objective.rotation_space;
        let mut out: Vec<Refined> =
            preds.iter().map(|p| Refined { params: p.params, t_us: 0, iterations: 0, ms: 0.0, events: 0 }).collect();
        for (k, &(i, t_us)) in order.iter().enumerate() {
            let (f, b) = (fw.as_ref().and_then(|v| v[k]), bw.as_ref().and_then(|v| v[k]));
            let r = match (f, b) {
                (Some(f), Some(b)) => Refined {
                    params: midpoint(self.model, &f.params, &b.params, space),
                    t_us,
                    iterations: f.iterations + b.iterations,
                    ms: f.ms + b.ms,
                    events: f.events + b.events,
                },
                (Some(x), None) | (None, Some(x)) => x,
                (None, None) => Refined { t_us, ..out[i] },
            };
            out[i] = r;
        }
        Ok(out)
    }
}

/// What every fit of a pass reads (shared between the two passes' threads).
struct Context<'a> {
    model: &'a HandModel,
    seq: &'a Sequence,
    events: &'a EventStream,
    cfg: &'a TrackConfig,
}

impl Context<'_> {
    /// One pass over the frames in time order, or backwards in time with each fit on the
    /// reversed window after its frame. Per step of `frames.order`, the frame's fit.
    fn pass(
        &self,
        frames: &Frames<'_>,
        backward: bool,
        hook_for: Option<&RefineHookFor<'_>>,
        learned: Option<&LearnedInit<'_>>,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Vec<Option<Refined>>, RefineError> {
        let (cfg, preds, order) = (self.cfg, frames.preds, frames.order);
        let steps: Box<dyn Iterator<Item = usize>> = if backward { Box::new((0..order.len()).rev()) } else { Box::new(0..order.len()) };
        let mut fitted = vec![None; order.len()];
        let mut prev: Option<HandParams> = None;
        for k in steps {
            let (i, tk) = order[k];
            let p = &preds[i];
            let rev: EventStream;
            let (w, t0, t1) = if backward {
                rev = reversed(&self.events.window(tk, tk + cfg.window_us), tk, tk + cfg.window_us);
                (rev.as_window(), tk, tk + cfg.window_us)
            } else {
                (self.events.window(tk - cfg.window_us, tk), tk - cfg.window_us, tk)
            };
            let p0 = prev.unwrap_or(p.params);
            let (start, absolute) = match (learned, prev) {
                (Some(f), Some(p0)) if w.len() >= cfg.min_events => {
                    (f(&w, t0, t1, &p0).map_err(|message| RefineError::Learned { frame: p.frame, message })?, false)
                }
                _ => (p.params, true),
            };
            let fit_cfg = FitConfig { prior_centre: cfg.fit.prior_centre.resolve(absolute), ..cfg.fit.clone() };
            let f = if w.len() < cfg.min_events || cfg.fit.max_iters == 0 {
                Refined { params: p.params, t_us: tk, iterations: 0, ms: 0.0, events: w.len() }
            } else {
                let win = FitWindow::new(self.model, &self.seq.camera, w, (t0, t1), &p0, &fit_cfg.objective);
                let hook = hook_for.and_then(|h| h(&RefineFrame { step: k, prediction: p, win: &win, init: &start }));
                let r = fit_window_with(&win, &start, &fit_cfg, hook)
                    .map_err(|e| RefineError::Fit { frame: p.frame, message: e.to_string() })?;
                Refined { params: r.params, t_us: tk, iterations: r.iterations, ms: r.seconds * 1e3, events: w.len() }
            };
            prev = Some(f.params);
            fitted[k] = Some(f);
            progress();
        }
        Ok(fitted)
    }
}

/// The predictions and their (index, time) in time order.
struct Frames<'p> {
    preds: &'p [Prediction],
    order: &'p [(usize, i64)],
}

/// The midpoint of two results of one frame: per-joint slerp at ½, shape and translation
/// averaged; exactly `a` when the two are equal (frames neither pass fitted).
pub fn midpoint(model: &HandModel, a: &HandParams, b: &HandParams, space: RotationSpace) -> HandParams {
    if a == b {
        *a
    } else {
        interpolate(model, a, b, 0.5, space)
    }
}
