//! Runs forward + Jacobian in a loop, for profilers and instruction counts:
//! `cargo run --release --example profile_forward [N] [dense]`. `dense` makes every LBS weight
//! and pose-corrective entry of the built-in hand non-zero (the cost profile of real MANO).
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
use hand_model::testing::densified;
use hand_model::{builtin, HandJacobian, HandOutput, HandParams};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(20000);
    let mut m = builtin::load().expect("built-in hand");
    if std::env::args().nth(2).as_deref() == Some("dense") {
        m = densified(m, 12345);
    }
    let mut p = HandParams::zeros();
    p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.01 * i as f64);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    let t = std::time::Instant::now();
    for _ in 0..n {
        m.forward_with_jacobian_into(&p, &mut out, &mut jac);
    }
    println!("{:.1} µs per call", t.elapsed().as_secs_f64() * 1e6 / n.max(1) as f64);
}
