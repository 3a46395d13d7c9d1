//! Runs forward + Jacobian in a loop (for profilers): `cargo run --release --example profile_forward [N]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test and bench scaffolding
use hand_model::{builtin, HandJacobian, HandOutput, HandParams};
fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(20000);
    let m = builtin::load().expect("built-in hand");
    let mut p = HandParams::zeros();
    p.pose.iter_mut().enumerate().for_each(|(i, x)| *x = 0.01 * i as f64);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    let t = std::time::Instant::now();
    for _ in 0..n {
        m.forward_with_jacobian_into(&p, &mut out, &mut jac);
    }
    println!("{:.1} µs per call", t.elapsed().as_secs_f64() * 1e6 / n as f64);
}
