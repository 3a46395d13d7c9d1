//! Simulator tests: events on the moving silhouette, polarity, determinism, rates.

use super::*;
use hand_model::builtin;

fn run(gesture: Gesture, cfg: &SimConfig, seconds: f64, seed: u64) -> Simulation {
    let model = builtin::load().unwrap();
    let motion = Motion::new(&model, gesture, 1.0, 0.5, seconds, seed);
    simulate(&model, &motion, cfg, seconds, seed)
}

#[test]
fn the_same_seed_gives_the_same_events() {
    let cfg = SimConfig::default();
    let a = run(Gesture::Wave, &cfg, 0.1, 3);
    let b = run(Gesture::Wave, &cfg, 0.1, 3);
    assert!(a.events.len() > 1000);
    assert_eq!(a.events, b.events);
    let c = run(Gesture::Wave, &cfg, 0.1, 4);
    assert_ne!(a.events, c.events);
    a.events.validate().unwrap();
}

/// Noise off: almost every event lies within 2 px of the hand's silhouette (coverage boundary
/// or a depth step between neighbouring pixels) at a render near its time.
#[test]
fn noiseless_events_concentrate_on_the_moving_edges() {
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default().noiseless();
    let motion = Motion::new(&model, Gesture::SwipeRight, 1.0, 0.5, 0.2, 9);
    let sim = simulate(&model, &motion, &cfg, 0.2, 9);
    let mut renderer = Renderer::new(&model, &cfg);
    let (w, h) = (346usize, 260usize);
    let (mut near, mut total) = (0usize, 0usize);
    // 5 ms slices; edges from a render at the slice centre.
    for slice in 0..40 {
        let (t0, t1) = (slice * 5000, slice * 5000 + 5000);
        renderer.render(&motion.params_at((t0 + 2500) as f64 * 1e-6), 0.0);
        let r = renderer.raster();
        let mut edge = vec![false; w * h];
        let depth = |x: usize, y: usize| r.at(x, y).map(|(_, _, z)| z);
        for y in 0..h {
            for x in 0..w {
                let d = depth(x, y);
                let is_edge = [(1isize, 0isize), (0, 1), (-1, 0), (0, -1)].iter().any(|&(dx, dy)| {
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                        return false;
                    }
                    match (d, depth(nx as usize, ny as usize)) {
                        (Some(a), Some(b)) => (a - b).abs() > 0.01,
                        (None, None) => false,
                        _ => true,
                    }
                });
                edge[y * w + x] = is_edge;
            }
        }
        let win = sim.events.window(t0, t1);
        for i in 0..win.len() {
            let (x, y) = (win.x[i] as isize, win.y[i] as isize);
            total += 1;
            let hit = (-2..=2).any(|dy| {
                (-2..=2).any(|dx| {
                    let (nx, ny) = (x + dx, y + dy);
                    nx >= 0 && ny >= 0 && nx < w as isize && ny < h as isize && edge[ny as usize * w + nx as usize]
                })
            });
            near += hit as usize;
        }
    }
    let frac = near as f64 / total as f64;
    eprintln!("{total} events, {:.1} % within 2 px of the silhouette", 100.0 * frac);
    assert!(total > 2000);
    assert!(frac > 0.8, "only {:.1} % of the events lie within 2 px of the silhouette", 100.0 * frac);
}

/// A bright hand moving right over a darker background: its leading edge brightens (ON), its
/// trailing edge darkens (OFF).
#[test]
fn polarity_follows_the_brightness_change() {
    let model = builtin::load().unwrap();
    let cfg = SimConfig::default().noiseless();
    let motion = Motion::new(&model, Gesture::SwipeRight, 1.0, 0.5, 0.25, 2);
    let sim = simulate(&model, &motion, &cfg, 0.25, 2);
    // During the first quarter cycle the hand moves right (+x): compare ON and OFF centroids.
    let win = sim.events.window(50_000, 200_000);
    let mean = |on: bool| {
        let xs: Vec<f64> = (0..win.len()).filter(|&i| win.p[i] == on).map(|i| win.x[i] as f64).collect();
        xs.iter().sum::<f64>() / xs.len().max(1) as f64
    };
    let (on, off) = (mean(true), mean(false));
    eprintln!("ON centroid x {on:.1}, OFF centroid x {off:.1}");
    assert!(on > off + 5.0, "ON events should lead (right) of OFF events: ON {on:.1}, OFF {off:.1}");
}

/// An advanced motion's pose at t is the original's at t + offset, the random gesture's too
/// (its keyframes made long enough).
#[test]
fn an_advanced_motion_is_the_original_later() {
    let model = hand_model::builtin::load().unwrap();
    for g in [Gesture::Grab, Gesture::Count, Gesture::Random] {
        let m = Motion::new(&model, g, 0.8, 0.5, 2.0, 4);
        let later = m.clone().advanced(0.7);
        for t in [0.0, 0.13, 0.5] {
            let (a, b) = (later.params_at(t), m.params_at(t + 0.7));
            assert_eq!(a.to_vec(), b.to_vec(), "{g:?} at {t} s");
        }
        assert_ne!(later.params_at(0.0).to_vec(), m.params_at(0.0).to_vec(), "{g:?} did not move");
    }
}

/// A turned motion is the original rotated about the wrist: the wrist stays, every other joint
/// keeps its distance to it, and the palm is turned by the rotation's angle.
#[test]
fn a_turned_motion_turns_about_the_wrist() {
    let model = hand_model::builtin::load().unwrap();
    let m = Motion::new(&model, Gesture::Grab, 1.0, 0.5, 1.0, 2);
    let turn = [0.3, -0.4, 0.2];
    let (a, b) = (model.forward(&m.params_at(0.3)), model.forward(&m.clone().turned(turn).params_at(0.3)));
    let (ka, kb) = (a.keypoints(hand_model::KeypointOrder::OpenPose), b.keypoints(hand_model::KeypointOrder::OpenPose));
    let dist = |p: [f64; 3], q: [f64; 3]| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>().sqrt();
    assert!(dist(ka[0], kb[0]) < 1e-9, "the wrist moved");
    for j in 1..21 {
        assert!((dist(ka[j], ka[0]) - dist(kb[j], kb[0])).abs() < 1e-9, "joint {j}");
    }
    let angle = turn.iter().map(|x| x * x).sum::<f64>().sqrt().to_degrees();
    let palm = crate::metrics::palm_rotation_deg(&kb, &ka).unwrap();
    assert!((palm - angle).abs() < 1e-6, "palm turned {palm}°, the turn {angle}°");
}
