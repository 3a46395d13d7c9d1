//! The objectives on simulated sequences: the ground truth is where they are best.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use evhandfit::flow::mesh::{MeshFlow, MeshFlowConfig};
use evhandfit::iwe::Focus;
use evhandfit::iwe::{normalised_times, warp_and_vote};
use evhandfit::objective::cm::{cm_from_field, event_flow};
use evhandfit::objective::edge::{correspondences, edge_loss_with_gradient, EdgeConfig};
use evhandfit::sim::{simulate, Gesture, Motion, SimConfig};
use evhandfit::window::FitWindow;
use hand_model::testing::XorShift;
use hand_model::{builtin, HandParams};
use rand_distr::{Distribution, StandardNormal};

/// 100 perturbations at the paper's σ range (0.16–0.32 on rotations, pose and shape; σ/20 m on
/// translation) of both frames of 66.67 ms windows of a simulated random-motion sequence: the
/// contrast (variance of the forward + backward IWE under mesh flow) is higher, and the
/// IWE-to-vertex edge loss lower, at the ground truth in at least 95 % of them.
#[test]
fn contrast_and_edge_loss_are_best_at_the_ground_truth() {
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default();
    let seconds = 1.0;
    let motion = Motion::new(&model, Gesture::Random, 1.5, 0.4, seconds, 11);
    let sim = simulate(&model, &motion, &cfg, seconds, 11);
    let fcfg = MeshFlowConfig::default();
    let mut rng = rand_pcg::Pcg64Mcg::new(0xcafe_f00d_d15e_a5e5);
    let mut g = XorShift::new(3);
    let window = 66_667i64;
    let (mut better, mut total) = (0, 0);
    let mut margins = vec![];
    let (mut edge_better, mut edge_values) = (0, vec![]);
    for trial in 0..100 {
        let k = (trial % 13) as i64 + 1;
        let (t0, t1) = (k * window, (k + 1) * window);
        let w = sim.events.window(t0, t1);
        let (p0, p1) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
        let contrast = |a: &HandParams, b: &HandParams| {
            let mf = MeshFlow::compute(&model, &cfg.camera, a, b, &fcfg);
            -cm_from_field(&w, t0, t1, mf.field(), Focus::Variance).0.loss
        };
        // IWE-to-vertex edge loss at (a, b): key pixels from the IWE warped by (a, b)'s mesh flow.
        let edge = |a: &HandParams, b: &HandParams| {
            let mf = MeshFlow::compute(&model, &cfg.camera, a, b, &fcfg);
            let iwe = warp_and_vote(&w, &normalised_times(&w, t0, t1), &event_flow(&w, mf.field()), 1.0, 346, 260);
            let ecfg = EdgeConfig::default();
            let corr = correspondences(&model, &cfg.camera, a, b, &iwe, &ecfg);
            edge_loss_with_gradient(&model, &cfg.camera, b, &corr, ecfg.form).loss
        };
        let sigma = 0.16 + 0.16 * g.uniform();
        let perturb = |p: &HandParams, rng: &mut rand_pcg::Pcg64Mcg| {
            let mut v = p.to_vec();
            for (i, x) in v.iter_mut().enumerate() {
                let n: f64 = StandardNormal.sample(rng);
                *x += n * if i < 3 { sigma / 20.0 } else { sigma };
            }
            HandParams::try_from_slice(&v).unwrap()
        };
        let (q0, q1) = (perturb(&p0, &mut rng), perturb(&p1, &mut rng));
        let (at_gt, at_perturbed) = (contrast(&p0, &p1), contrast(&q0, &q1));
        total += 1;
        better += (at_gt > at_perturbed) as usize;
        margins.push(at_gt / at_perturbed);
        let (e_gt, e_perturbed) = (edge(&p0, &p1), edge(&q0, &q1));
        edge_better += (e_gt < e_perturbed) as usize;
        edge_values.push((e_gt, e_perturbed));
    }
    edge_values.sort_by(|a, b| a.0.total_cmp(&b.0));
    let median_gt = edge_values[edge_values.len() / 2].0;
    let mut pert: Vec<f64> = edge_values.iter().map(|e| e.1).collect();
    pert.sort_by(f64::total_cmp);
    eprintln!(
        "edge loss lower at the ground truth in {edge_better} of {total}; median {median_gt:.2} px² at GT vs {:.2} px² perturbed",
        pert[pert.len() / 2]
    );
    assert!(edge_better * 100 >= 95 * total, "edge: {edge_better} of {total}");
    margins.sort_by(f64::total_cmp);
    eprintln!(
        "contrast higher at the ground truth in {better} of {total} perturbations; median ratio GT/perturbed {:.3}",
        margins[margins.len() / 2]
    );
    assert!(better * 100 >= 95 * total, "{better} of {total}");
}

/// The paper's flow comparison at the ground truth: the IWE contrast under mesh flow against
/// linear flow and vertex flow, on windows of simulated sequences (a rotation-heavy gesture,
/// where straight-line vertex motion is worst, and random motion).
#[test]
fn mesh_flow_gives_higher_contrast_than_linear_and_vertex_flow() {
    use evhandfit::flow::baselines::{linear_flow, vertex_flow};
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default();
    let fcfg = MeshFlowConfig::default();
    let (mut sums, mut n) = ([0.0f64; 3], 0);
    for (gesture, seed) in [(Gesture::Random, 21u64), (Gesture::Grab, 22), (Gesture::RotateZ, 23)] {
        let motion = Motion::new(&model, gesture, 1.5, 0.4, 1.0, seed);
        let sim = simulate(&model, &motion, &cfg, 1.0, seed);
        for k in 1..14i64 {
            let (t0, t1) = (k * 66_667, (k + 1) * 66_667);
            let w = sim.events.window(t0, t1);
            let (p0, p1) = (motion.params_at(t0 as f64 * 1e-6), motion.params_at(t1 as f64 * 1e-6));
            let contrast = |f: &evhandfit::flow::FlowField| -cm_from_field(&w, t0, t1, f, Focus::Variance).0.loss;
            let mesh = MeshFlow::compute(&model, &cfg.camera, &p0, &p1, &fcfg).into_field();
            let c = [
                contrast(&mesh),
                contrast(&linear_flow(&model, &cfg.camera, &p0, &p1)),
                contrast(&vertex_flow(&model, &cfg.camera, &p0, &p1, &fcfg.samples)),
            ];
            for i in 0..3 {
                sums[i] += c[i];
            }
            n += 1;
        }
    }
    let mean = sums.map(|s| s / n as f64);
    eprintln!("mean IWE contrast over {n} windows: mesh flow {:.5}, linear flow {:.5}, vertex flow {:.5}", mean[0], mean[1], mean[2]);
    assert!(mean[0] > mean[1] && mean[0] > mean[2], "{mean:?}");
}

/// The backward fits (`refine --passes backward`, the σ-noise study's frame k − 1) rest on the
/// objective's time symmetry: on the window reversed in time (`events::reversed`: t ↦ t0 + t1 − t,
/// polarities flipped) with its ends swapped, the forward IWE of one is the backward IWE of the
/// other, the interpolation runs the other way and the quadratic prior is symmetric. The mesh
/// flow's vertex speeds are chords to the window's end, S_k = (P_L − P_k)/(1 − c_k), so they
/// are mirrored exactly only with the samples {0, 1}: there the `fit` objective and its
/// gradients agree to 1e−9 (relative; the normalised times and the slerp round differently).
/// With the default 4 samples the reversed window measures the chords towards the other end,
/// and L_CM differs by a few per cent (bound 5 %).
#[test]
fn the_reversed_window_with_its_ends_swapped_gives_the_same_objective() {
    use evhandfit::objective::total::{objective_with_gradient, ObjectiveConfig};
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default();
    let motion = Motion::new(&model, Gesture::Random, 1.0, 0.4, 0.6, 5);
    let sim = simulate(&model, &motion, &cfg, 0.6, 5);
    // Every event (a cap would subsample the two windows' events differently).
    let four = ObjectiveConfig { event_cap: 1_000_000, ..ObjectiveConfig::fit() };
    let two = ObjectiveConfig { samples: vec![0.0, 1.0], ..four.clone() };
    let (mut checked, mut worst) = (0, 0.0f64);
    for k in 1..7i64 {
        let (t0, t1) = (k * 66_667, (k + 1) * 66_667);
        let w = sim.events.window(t0, t1);
        let rev = evhandfit::events::reversed(&w, t0, t1);
        let p0 = motion.params_at(t0 as f64 * 1e-6);
        let p1 = evhandfit::solve::perturb(&motion.params_at(t1 as f64 * 1e-6), 0.05, k as u64);
        let (a, ga0, ga1) = objective_with_gradient(&FitWindow::new(&model, &cfg.camera, w, (t0, t1), &p0, &two), &p1, &two);
        let (b, gb0, gb1) = objective_with_gradient(&FitWindow::new(&model, &cfg.camera, rev.as_window(), (t0, t1), &p1, &two), &p0, &two);
        assert!(a.cm.abs() > 0.0 && w.len() > 500 && w.len() < two.event_cap, "window {k}: {} events", w.len());
        let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-9 * scale;
        assert!(close(a.cm, b.cm, a.cm.abs()) && close(a.total, b.total, a.total.abs()), "window {k}: {a:?} vs {b:?}");
        assert!(close(a.focus_fw, b.focus_bw, a.focus_fw) && close(a.focus_bw, b.focus_fw, a.focus_bw), "window {k}");
        let norm = ga0.iter().chain(&ga1).map(|g| g * g).sum::<f64>().sqrt();
        for i in 0..ga0.len() {
            assert!(close(ga0[i], gb1[i], norm) && close(ga1[i], gb0[i], norm), "window {k}, parameter {i}");
        }
        let a = objective_with_gradient(&FitWindow::new(&model, &cfg.camera, w, (t0, t1), &p0, &four), &p1, &four).0.cm;
        let b = objective_with_gradient(&FitWindow::new(&model, &cfg.camera, rev.as_window(), (t0, t1), &p1, &four), &p0, &four).0.cm;
        worst = worst.max((a - b).abs() / a.abs());
        checked += 1;
    }
    eprintln!("4 samples: L_CM of the reversed window within {:.2} % of the original's", 100.0 * worst);
    assert!(worst < 0.05, "{worst}");
    assert_eq!(checked, 6);
}
