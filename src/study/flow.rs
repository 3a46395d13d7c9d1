//! `study flow`: mesh vs linear vs vertex flow (the paper supplement's flow table). Per scene
//! type and flow representation: the IWE contrast (Var(IWE_fw) + Var(IWE_bw)) at the ground
//! truth, and the result of fitting φ₁ from a perturbed start with the CM term warping by that
//! flow (the rest of the objective and the solver as configured: by default the `fit` preset,
//! trust region, joint limits).

use std::collections::BTreeMap;

use hand_model::{HandModel, HandParams, KeypointOrder};

use super::journal::{cell_mean, Journal, Key, Record, StudyError};
use super::{run_units, Unit};
use crate::flow::baselines::BaselineFlow;
use crate::flow::mesh::MeshFlow;
use crate::flow::{FlowField, FlowRepr};
use crate::metrics::{mpjpe_mm, pa_mpjpe_mm, RootInMean};
use crate::objective::cm::cm_from_field;
use crate::sim::{simulate, Gesture, Motion, SimConfig};
use crate::solve::{fit_window, perturb, FitConfig, FitWindow};

/// The simulated scene types (EvRealHands splits its sequences by motion: "fixed" moves only
/// the fingers, "random" the whole hand; "fast" is its fast-motion scene).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scene {
    /// Articulation only: grab, tap, expand, pinch, count, point.
    Fixed,
    /// Rotations of the whole hand: about x, y, z, and waving.
    Rotation,
    /// Translations: the four swipes and shaking.
    Translation,
    /// Random motion (whole hand and fingers).
    Random,
    /// Random motion at twice the speed.
    Fast,
}

impl Scene {
    /// All five.
    pub const ALL: [Scene; 5] = [Scene::Fixed, Scene::Rotation, Scene::Translation, Scene::Random, Scene::Fast];

    /// Its name in the table.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fixed => "fixed",
            Self::Rotation => "rotation",
            Self::Translation => "translation",
            Self::Random => "random",
            Self::Fast => "fast random",
        }
    }

    /// Its gestures (sample i takes the (i mod n)-th) and speed.
    pub fn gestures(self) -> (&'static [Gesture], f64) {
        use Gesture::*;
        match self {
            Self::Fixed => (&[Grab, Tap, Expand, Pinch, Count, Point], 1.0),
            Self::Rotation => (&[RotateX, RotateY, RotateZ, Wave], 1.0),
            Self::Translation => (&[SwipeLeft, SwipeRight, SwipeUp, SwipeDown, Shake], 1.0),
            Self::Random => (&[Random], 1.0),
            Self::Fast => (&[Random], 2.0),
        }
    }
}

/// Study settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowStudyConfig {
    /// Scene types (the table's groups).
    pub scenes: Vec<Scene>,
    /// Flow representations (the rows).
    pub flows: Vec<FlowRepr>,
    /// Windows per scene type.
    pub samples: usize,
    /// Seed of the simulations and the perturbations.
    pub seed: u64,
    /// Window length (µs).
    pub window_us: i64,
    /// Noise of the fits' starts (the paper's protocol, [`perturb`]).
    pub sigma: f64,
    /// The fit from the perturbed start (its objective's `flow` is replaced by each row's).
    pub fit: FitConfig,
    /// The fit from φ₀ (the study noise's default row; its `flow` is replaced too).
    #[serde(default = "phi0_fit")]
    pub fit_phi0: FitConfig,
}

fn phi0_fit() -> FitConfig {
    crate::study::noise::ours_row().fit
}

impl Default for FlowStudyConfig {
    fn default() -> Self {
        Self {
            scenes: Scene::ALL.to_vec(),
            flows: FlowRepr::ALL.to_vec(),
            samples: 24,
            seed: 8841,
            window_us: 66_667,
            sigma: 0.16,
            fit: FitConfig::default(),
            fit_phi0: phi0_fit(),
        }
    }
}

impl FlowStudyConfig {
    /// Every (scene, flow) of the table, as the records name them.
    pub fn keys(&self) -> Vec<(String, String)> {
        self.scenes.iter().flat_map(|s| self.flows.iter().map(move |f| (s.name().to_string(), f.name().to_string()))).collect()
    }
}

/// One window of a scene type: the events and the two ground-truth frames.
#[derive(Debug, Clone)]
pub struct FlowSample {
    /// The gesture.
    pub gesture: Gesture,
    /// Window [t0, t1] (µs).
    pub t: [i64; 2],
    /// Ground truth at t0, t1.
    pub gt: [HandParams; 2],
    /// The window's events.
    pub events: crate::events::EventStream,
}

/// Window `i` of `scene`: its own simulation (seed from (seed, scene, i)), 0.35–0.5 m, the
/// window starting at 0.1 s.
pub fn sample(model: &HandModel, cfg: &FlowStudyConfig, scene: Scene, i: usize) -> FlowSample {
    let si = Scene::ALL.iter().position(|s| *s == scene).unwrap_or(0) as u64;
    let seed = cfg.seed.wrapping_mul(1_000_003).wrapping_add(si * 100_000 + i as u64);
    let (gestures, speed) = scene.gestures();
    let gesture = gestures[i % gestures.len()];
    let dist = 0.35 + 0.15 * ((seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64);
    let t = [100_000, 100_000 + cfg.window_us];
    let dur = t[1] as f64 * 1e-6 + 0.01;
    let motion = Motion::new(model, gesture, speed, dist, dur + 0.05, seed);
    let sim = simulate(model, &motion, &SimConfig::default(), dur, seed);
    let gt = t.map(|us| motion.params_at(us as f64 * 1e-6));
    FlowSample { gesture, t, gt, events: sim.events.window(t[0], t[1]).to_stream() }
}

/// One (scene, flow, sample) result.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowResult {
    /// Var(IWE_fw) + Var(IWE_bw) under this flow at the ground truth.
    pub contrast_gt: f64,
    /// … under zero flow (the events as they are), for scale.
    pub contrast_zero: f64,
    /// Root-aligned MPJPE of the perturbed start (mm).
    pub start_mm: f64,
    /// … after the fit (mm).
    pub after_mm: f64,
    /// PA-MPJPE after (mm).
    pub pa_after_mm: f64,
    /// Solver iterations.
    pub iterations: f64,
    /// Fit time (s).
    pub seconds: f64,
    /// Root-aligned MPJPE of φ₀, the no-event baseline "hold φ₀" (mm).
    #[serde(default)]
    pub hold_mm: f64,
    /// … after the fit from φ₀ ([`FlowStudyConfig::fit_phi0`]) (mm).
    #[serde(default)]
    pub phi0_after_mm: f64,
}

/// The contrast at the ground truth and the fit of sample `s` (index `i`) with `flow`.
pub fn run_sample(model: &HandModel, cfg: &FlowStudyConfig, s: &FlowSample, i: usize, flow: FlowRepr) -> Result<FlowResult, String> {
    let cam = SimConfig::default().camera;
    let w = s.events.as_window();
    let [t0, t1] = s.t;
    let [p0, p1] = s.gt;
    let mut fit = cfg.fit.clone();
    fit.objective.flow = flow;
    let field = match flow {
        FlowRepr::Mesh => MeshFlow::compute(model, &cam, &p0, &p1, &fit.objective.flow_config()).into_field(),
        other => BaselineFlow::compute(model, &cam, &p0, &p1, other, &fit.objective.samples).field,
    };
    let contrast = |f: &FlowField| -cm_from_field(&w, t0, t1, f, fit.objective.focus).0.loss;
    let contrast_gt = contrast(&field);
    let contrast_zero = contrast(&FlowField::zeros(cam.width as usize, cam.height as usize));
    let start = perturb(&p1, cfg.sigma, cfg.seed.wrapping_add(1_000 * i as u64 + 7));
    let r = fit_window(&FitWindow::new(model, &cam, w, (t0, t1), &p0, &fit.objective), &start, &fit).map_err(|e| e.to_string())?;
    let mut fit0 = cfg.fit_phi0.clone();
    fit0.objective.flow = flow;
    let r0 = fit_window(&FitWindow::new(model, &cam, w, (t0, t1), &p0, &fit0.objective), &p0, &fit0).map_err(|e| e.to_string())?;
    let kp = |p: &HandParams| model.forward(p).keypoints(KeypointOrder::OpenPose);
    let err = |p: &HandParams| mpjpe_mm(&kp(p), &kp(&p1), 0, RootInMean::Exclude).map_err(|e| e.to_string());
    Ok(FlowResult {
        contrast_gt,
        contrast_zero,
        start_mm: err(&start)?,
        after_mm: err(&r.params)?,
        pa_after_mm: pa_mpjpe_mm(&kp(&r.params), &kp(&p1)).map_err(|e| e.to_string())?,
        iterations: r.iterations as f64,
        seconds: r.seconds,
        hold_mm: err(&p0)?,
        phi0_after_mm: err(&r0.params)?,
    })
}

/// The study's units: one per (scene, window), with the scene's rows.
pub fn units(cfg: &FlowStudyConfig) -> Vec<Unit> {
    let nf = cfg.flows.len();
    (0..cfg.scenes.len()).flat_map(|g| (0..cfg.samples).map(move |i| Unit { sample: i, keys: (g * nf..(g + 1) * nf).collect() })).collect()
}

/// Runs the unfinished jobs of `todo` (from [`super::pending`] of [`units`]), appending each to
/// `journal`.
pub fn run(
    model: &HandModel,
    cfg: &FlowStudyConfig,
    journal: &Journal<FlowResult>,
    todo: Vec<Unit>,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Record<FlowResult>>, StudyError> {
    let keys = cfg.keys();
    let nf = cfg.flows.len().max(1);
    let prepare = |u: &Unit| -> Result<FlowSample, String> {
        let g = u.keys.first().map_or(0, |k| k / nf);
        Ok(sample(model, cfg, cfg.scenes[g], u.sample))
    };
    let eval = |s: &FlowSample, i: usize, k: usize| run_sample(model, cfg, s, i, cfg.flows[k % nf]);
    run_units(journal, &keys, todo, &prepare, &eval, progress)
}

/// One cell: a flow on a scene type, over its windows.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowCell {
    /// Scene type.
    pub scene: String,
    /// Flow.
    pub flow: String,
    /// Windows.
    pub samples: usize,
    /// Mean contrast at the ground truth.
    pub contrast_gt: f64,
    /// Mean contrast under zero flow.
    pub contrast_zero: f64,
    /// Mean MPJPE of the starts (mm).
    pub start_mm: f64,
    /// Mean MPJPE after the fit (mm).
    pub after_mm: f64,
    /// Mean PA-MPJPE after (mm).
    pub pa_after_mm: f64,
    /// Mean iterations.
    pub iterations: f64,
    /// Mean time per fit (s).
    pub seconds: f64,
    /// Mean MPJPE of φ₀ (the hold baseline) (mm).
    pub hold_mm: f64,
    /// Mean MPJPE after the fit from φ₀ (mm).
    pub phi0_after_mm: f64,
}

/// The cells from the records, in sample order; an "all" group pools the scene types.
pub fn cells(cfg: &FlowStudyConfig, records: &BTreeMap<Key, FlowResult>) -> Vec<FlowCell> {
    let mut out = vec![];
    let mut groups: Vec<String> = cfg.scenes.iter().map(|s| s.name().to_string()).collect();
    groups.push("all".into());
    for g in &groups {
        for f in &cfg.flows {
            let pick = |fun: fn(&FlowResult) -> f64| -> (f64, usize) {
                if g == "all" {
                    let v: Vec<f64> = records.iter().filter(|((_, r, _), _)| r == f.name()).map(|(_, v)| fun(v)).collect();
                    (if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }, v.len())
                } else {
                    cell_mean(records, g, f.name(), fun)
                }
            };
            let (contrast_gt, samples) = pick(|r| r.contrast_gt);
            if samples == 0 {
                continue;
            }
            out.push(FlowCell {
                scene: g.clone(),
                flow: f.name().to_string(),
                samples,
                contrast_gt,
                contrast_zero: pick(|r| r.contrast_zero).0,
                start_mm: pick(|r| r.start_mm).0,
                after_mm: pick(|r| r.after_mm).0,
                pa_after_mm: pick(|r| r.pa_after_mm).0,
                iterations: pick(|r| r.iterations).0,
                seconds: pick(|r| r.seconds).0,
                hold_mm: pick(|r| r.hold_mm).0,
                phi0_after_mm: pick(|r| r.phi0_after_mm).0,
            });
        }
    }
    out
}

/// The Markdown tables: contrast at the ground truth (× 10⁴, and relative to zero flow), and
/// MPJPE after the CM fit, one line per scene type and a column per flow.
pub fn markdown(cells: &[FlowCell], flows: &[FlowRepr]) -> String {
    let mut scenes: Vec<String> = vec![];
    for c in cells {
        if !scenes.contains(&c.scene) {
            scenes.push(c.scene.clone());
        }
    }
    let table = |title: &str, f: &dyn Fn(&FlowCell) -> String| {
        let mut s = String::from("| scene type | windows | hold φ₀ (no events, mm) |");
        for fl in flows {
            s += &format!(" {} flow {title} |", fl.name());
        }
        s += &format!("\n|---|---|---|{}\n", "---|".repeat(flows.len()));
        for sc in &scenes {
            let at: Vec<&FlowCell> = cells.iter().filter(|c| &c.scene == sc).collect();
            s += &format!("| {sc} | {} | {:.2} |", at.first().map_or(0, |c| c.samples), at.first().map_or(f64::NAN, |c| c.hold_mm));
            for fl in flows {
                match at.iter().find(|c| c.flow == fl.name()) {
                    Some(c) => s += &format!(" {} |", f(c)),
                    None => s += " – |",
                }
            }
            s += "\n";
        }
        s
    };
    let mut s =
        table("contrast ×10⁴ (÷ zero flow)", &|c| format!("{:.3} ({:.2})", c.contrast_gt * 1e4, c.contrast_gt / c.contrast_zero));
    s += "\n";
    s += &table("MPJPE perturbed start → fit, `fit` preset (mm)", &|c| format!("{:.2} → {:.2}", c.start_mm, c.after_mm));
    s += "\n";
    // A ratio to a hold baseline of ~0 mm (translation only: root-aligned, nothing moves) says nothing.
    s += &table("MPJPE fit from φ₀, `events` preset (mm, × hold)", &|c| match c.hold_mm > 0.1 {
        true => format!("{:.2} ({:.2})", c.phi0_after_mm, c.phi0_after_mm / c.hold_mm),
        false => format!("{:.2}", c.phi0_after_mm),
    });
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::journal::Shard;

    /// A tiny flow study (2 scene types, 1 window, 3 iterations): every (scene, flow) cell, an
    /// "all" line, the same records on one thread, and mesh flow's contrast at the ground truth
    /// above zero flow's.
    #[test]
    fn a_tiny_flow_study_has_every_cell_and_repeats() {
        let model = hand_model::builtin::load().unwrap();
        let mut cfg = FlowStudyConfig { scenes: vec![Scene::Fixed, Scene::Rotation], samples: 1, ..FlowStudyConfig::default() };
        cfg.fit.max_iters = 3;
        let dir = std::env::temp_dir().join(format!("evhandfit-flow-tiny-{}", std::process::id()));
        let go = |sub: &str| {
            let j = Journal::open(&dir.join(sub), "flow", &cfg, true).unwrap();
            let todo = super::super::pending(&j, &cfg.keys(), &units(&cfg), Shard::ALL);
            assert_eq!(todo.len(), 2);
            let new = run(&model, &cfg, &j, todo, &|| {}).unwrap();
            j.finish(new)
        };
        let a = go("a");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        // The same numbers but the wall times.
        let untimed =
            |r: &BTreeMap<Key, FlowResult>| r.iter().map(|(k, v)| (k.clone(), FlowResult { seconds: 0.0, ..*v })).collect::<Vec<_>>();
        assert_eq!(untimed(&a), untimed(&pool.install(|| go("b"))));
        assert_eq!(a.len(), 6);
        let c = cells(&cfg, &a);
        assert_eq!(c.len(), 9);
        for cell in c.iter().filter(|c| c.flow == "mesh") {
            assert!(cell.contrast_gt > cell.contrast_zero, "{cell:?}");
        }
        let md = markdown(&c, &cfg.flows);
        assert_eq!(md.split("\n\n").next().unwrap().lines().count(), 5, "{md}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
