//! FlowNet inference per window on one core (divan): the voxel grid of a simulated window's
//! hand crop at 64² and 128² (width 16; the weights do not change the time), and the whole
//! learned initialiser (crop, inference, flow → pose) with the shipped weights, and the keypoint
//! network's detection (crop, inference, soft-argmax) with its shipped weights. Run:
//! `cargo bench --bench flownet -- --sample-count 20` (the bench pins rayon to one thread).
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::{black_box, Bencher};
use evhandfit::flow::mesh::MeshFlowConfig;
use evhandfit::flownet::data::{input_of, Crop};
use evhandfit::flownet::infer::{FlowNet, NetInfo};
use evhandfit::flownet::train::{TrainConfig, Trainer};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};

fn main() {
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().unwrap();
    divan::main();
}

struct Window {
    model: hand_model::HandModel,
    sc: SimConfig,
    sim: evhandfit::sim::Simulation,
    p0: hand_model::HandParams,
}

fn window() -> Window {
    let model = hand_model::builtin::load().unwrap();
    let sc = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Wave, 0.5, 0.45, 0.4, 21);
    let sim = simulate(&model, &motion, &sc, 0.4, 21);
    let p0 = motion.params_at(0.133333);
    Window { model, sc, sim, p0 }
}

#[divan::bench(args = [64, 128], sample_count = 20)]
fn inference(b: Bencher, size: usize) {
    let w = window();
    let info = NetInfo { width: 16, size, margin: 1.3 };
    let weights = Trainer::new(TrainConfig { width: 16, size, ..TrainConfig::default() }).weights().unwrap();
    let net = FlowNet::from_bytes(&weights, info).unwrap();
    let crop = Crop::around_hand(&w.model, &w.sc.camera, &w.p0, size, 1.3).unwrap();
    let ev = w.sim.events.window(133_333, 200_000);
    b.bench_local(|| black_box(net.predict_input(&input_of(&ev, 133_333, 200_000, &crop)).unwrap().len()));
}

#[divan::bench(sample_count = 10)]
fn learned_initialiser(b: Bencher) {
    let w = window();
    let net = FlowNet::shipped().unwrap();
    let ev = w.sim.events.window(133_333, 200_000);
    let flow_cfg = MeshFlowConfig { samples: evhandfit::interp::samples_reference(), ..Default::default() };
    b.bench_local(|| {
        let win = evhandfit::window::FitWindow::uncapped(&w.model, &w.sc.camera, ev, (133_333, 200_000), &w.p0);
        black_box(net.initialise(&win, &flow_cfg, &Default::default()).unwrap().iterations)
    });
}

#[divan::bench(sample_count = 20)]
fn keypoint_detection(b: Bencher) {
    let w = window();
    let net = evhandfit::flownet::keynet::KeypointNet::shipped().unwrap();
    let ev = w.sim.events.window(133_333, 200_000);
    b.bench_local(|| black_box(net.detect_around(&w.model, &w.sc.camera, &ev, (133_333, 200_000), &w.p0, 1.0).unwrap().sigma[0]));
}
