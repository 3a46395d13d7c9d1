//! The window of the track bench (`benches/track.rs`): a
//! simulated grab at 0.45 m (half speed), 133.3–200 ms, fitted from the ground truth perturbed
//! at σ = 0.16 with φ₀ = the previous frame's ground truth; solvers named as the bench's
//! arguments (`trust-region-fast`: the trust region with `tr_min_radius` 0.05;
//! `fast-setting`: `FitConfig::fast`, the trust region's fast setting).

use evhandfit::sim::{simulate, Gesture, Motion, SimConfig, Simulation};
use evhandfit::solve::{perturb, FitConfig, SolverKind};
use hand_model::{HandModel, HandParams};

/// The bench's window: the model, the simulator's settings and run, the window's ends (µs),
/// φ₀, the ground truth at its end and the fits' start.
pub struct TrackWindow {
    pub model: HandModel,
    pub sim_cfg: SimConfig,
    pub sim: Simulation,
    pub t0: i64,
    pub t1: i64,
    pub p0: HandParams,
    pub gt: HandParams,
    pub init: HandParams,
    /// The simulated motion (the ground truth at any time).
    pub motion: Motion,
}

pub fn track_window() -> TrackWindow {
    let model = hand_model::builtin::load().unwrap();
    let sim_cfg = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Grab, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sim_cfg, 0.4, 21);
    let (p0, gt) = (motion.params_at(0.133333), motion.params_at(0.2));
    let init = perturb(&gt, 0.16, 8842);
    TrackWindow { model, sim_cfg, sim, t0: 133_333, t1: 200_000, p0, gt, init, motion }
}

/// The fit settings of a solver named as the bench's arguments.
pub fn solver_config(solver: &str) -> FitConfig {
    if solver == "fast-setting" {
        return FitConfig::default().fast();
    }
    let mut cfg = FitConfig { solver: solver.trim_end_matches("-fast").parse::<SolverKind>().unwrap(), ..FitConfig::default() };
    if solver.ends_with("-fast") {
        cfg.tr_min_radius = 0.05;
    }
    cfg
}
