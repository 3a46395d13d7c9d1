//! Objective benchmarks (divan), single thread: one 66.67 ms window of a simulated wave
//! (10 000 events after the seeded cap), 346×260, 4 meshes (the reference code's samples).
//! Run: `cargo bench --bench objective`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::events::{filters, EventStream};
use evhandfit::flow::mesh::{MeshFlow, MeshFlowConfig};
use evhandfit::interp::{samples_paper, samples_reference, RotationSpace};
use evhandfit::objective::cm::{cm_in, CmScratch, Voting};
use evhandfit::objective::edge::{correspondences_sparse, edge_loss_with_gradient, DepthAt, EdgeConfig};
use evhandfit::objective::total::{objective_with_gradient_in, ObjectiveConfig, ObjectiveScratch};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::window::FitWindow;
use hand_model::{builtin, HandModel, HandParams};

fn main() {
    divan::main();
}

struct Setup {
    model: HandModel,
    cfg: SimConfig,
    events: EventStream,
    p0: HandParams,
    p1: HandParams,
    t0: i64,
    t1: i64,
}

fn setup(n_events: usize) -> Setup {
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Wave, 1.0, 0.35, 0.4, 1);
    let sim = simulate(&model, &motion, &cfg, 0.4, 1);
    let (t0, t1) = (200_000, 266_667);
    let all = sim.events.window(t0, t1).to_stream();
    assert!(all.len() >= n_events, "{} events in the window", all.len());
    let events = filters::subsample(&all, n_events, 0);
    let (p0, p1) = (motion.params_at(0.2), motion.params_at(0.266667));
    Setup { model, cfg, events, p0, p1, t0, t1 }
}

fn flow_cfg() -> MeshFlowConfig {
    MeshFlowConfig { samples: samples_reference(), space: RotationSpace::Full }
}

#[divan::bench]
fn mesh_flow_and_adjoint(b: Bencher) {
    let s = setup(10_000);
    // ∂L/∂F at the events' pixels, as the CM term produces it.
    let w = s.events.as_window();
    let mut mf = MeshFlow::compute(&s.model, &s.cfg.camera, &s.p0, &s.p1, &flow_cfg());
    let mut sc = CmScratch::default();
    cm_in(&w, (s.t0, s.t1), mf.field().into(), Voting::variance(), None, &mut sc);
    let grad = sc.grad().to_vec();
    let ends = alternating(&s.p1);
    let mut k = 0;
    b.bench_local(|| {
        k += 1;
        mf.compute_into(&s.model, &s.cfg.camera, &s.p0, &ends[k % 2], &flow_cfg());
        black_box(mf.adjoint_sparse(&s.model, &grad))
    });
}

/// φ₁ and a nearby φ₁′: the benches alternate between them, as a solver evaluates a new φ₁
/// each time with φ₀ held (so the φ₀ sample mesh is reused, the others are recomputed).
fn alternating(p1: &HandParams) -> [HandParams; 2] {
    let mut q = *p1;
    q.trans[0] += 1e-4;
    q.pose[3] += 1e-3;
    [*p1, q]
}

#[divan::bench]
fn cm_value_and_gradient(b: Bencher) {
    let s = setup(10_000);
    let mf = MeshFlow::compute(&s.model, &s.cfg.camera, &s.p0, &s.p1, &flow_cfg());
    let w = s.events.as_window();
    let mut sc = CmScratch::default();
    b.bench_local(|| black_box(cm_in(&w, (s.t0, s.t1), mf.field().into(), Voting::variance(), None, &mut sc)));
}

#[divan::bench]
fn edge_value_and_gradient(b: Bencher) {
    let s = setup(10_000);
    let mf = MeshFlow::compute(&s.model, &s.cfg.camera, &s.p0, &s.p1, &flow_cfg());
    let w = s.events.as_window();
    let mut sc = CmScratch::default();
    cm_in(&w, (s.t0, s.t1), mf.field().into(), Voting::variance(), None, &mut sc);
    let ecfg = EdgeConfig::default();
    let (out0, out1) = (s.model.forward(&s.p0), s.model.forward(&s.p1));
    let raster = evhandfit::raster::rasterize(&s.cfg.camera, &out1.vertices, &s.model.faces, evhandfit::flow::mesh::SIDES);
    // Given the IWE, the meshes and φ₁'s raster (which the objective shares with the mesh flow).
    b.bench_local(|| {
        let corr = correspondences_sparse(&s.model, &s.cfg.camera, &out0.vertices, &out1, &DepthAt::Raster(&raster), &sc.iwe[0], &ecfg);
        black_box(edge_loss_with_gradient(&s.model, &s.cfg.camera, &s.p1, &corr, ecfg.form))
    });
}

#[divan::bench(args = [2_500, 10_000, 20_000])]
fn full_objective_and_gradient(b: Bencher, n: usize) {
    full_objective(b, n, 1.0, false, 4);
}

/// 10 000 events with 2, 3, 4 or 5 sample meshes c_k = k/K (K + 1 meshes; 4 is the reference
/// code's, the default elsewhere; 3 the fast setting's): how the cost grows with the meshes.
#[divan::bench(args = [2, 3, 4, 5])]
fn full_objective_and_gradient_by_meshes(b: Bencher, meshes: usize) {
    full_objective(b, 10_000, 1.0, false, meshes);
}

/// The same window seen by a 2× larger sensor (692×520, f doubled: the same events at twice the
/// coordinates), 10 000 events: how the cost grows with image size.
#[divan::bench]
fn full_objective_and_gradient_2x_image(b: Bencher) {
    full_objective(b, 10_000, 2.0, false, 4);
}

/// Both ends new at every call (nothing reused: the cost outside a fit).
#[divan::bench]
fn full_objective_and_gradient_both_ends_new(b: Bencher) {
    full_objective(b, 10_000, 1.0, true, 4);
}

fn full_objective(b: Bencher, n: usize, scale: f64, both: bool, meshes: usize) {
    let mut s = setup(n);
    if scale != 1.0 {
        let c = &mut s.cfg.camera;
        (c.fx, c.fy, c.cx, c.cy) = (c.fx * scale, c.fy * scale, (c.cx + 0.5) * scale - 0.5, (c.cy + 0.5) * scale - 0.5);
        (c.width, c.height) = ((c.width as f64 * scale) as u32, (c.height as f64 * scale) as u32);
        let mut e = EventStream::new(c.width as u16, c.height as u16);
        for i in 0..s.events.len() {
            e.push(s.events.t[i], (s.events.x[i] as f64 * scale) as u16, (s.events.y[i] as f64 * scale) as u16, s.events.p[i]);
        }
        s.events = e;
    }
    let mut cfg = ObjectiveConfig::paper();
    cfg.samples = samples_paper(meshes - 1);
    cfg.event_cap = n;
    let w = s.events.as_window();
    let mut sc = ObjectiveScratch::default();
    let (ends0, ends1) = (alternating(&s.p0), alternating(&s.p1));
    let mut k = 0;
    b.bench_local(|| {
        k += 1;
        let p0 = if both { &ends0[k % 2] } else { &s.p0 };
        black_box(objective_with_gradient_in(
            &mut sc,
            &FitWindow::new(&s.model, &s.cfg.camera, w, (s.t0, s.t1), p0, &cfg),
            &ends1[k % 2],
            &cfg,
        ))
    });
}
