//! Runs forward + Jacobian in a loop, for profilers and instruction counts:
//! `cargo run --release --example profile_forward [N] [dense]`. `dense` makes every LBS weight
//! and pose-corrective entry of the built-in hand non-zero (the cost profile of real MANO).
//! Prints the mean over all N calls and the best mean over 20 batches of N/20 (the steadier
//! figure on a shared machine).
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
    let batch = (n / 20).max(1);
    let (mut best, mut total, mut done) = (f64::INFINITY, 0.0, 0);
    while done < n {
        let t = std::time::Instant::now();
        for _ in 0..batch.min(n - done) {
            m.forward_with_jacobian_into(&p, &mut out, &mut jac);
        }
        let dt = t.elapsed().as_secs_f64();
        best = best.min(dt / batch.min(n - done) as f64);
        total += dt;
        done += batch.min(n - done);
    }
    if n > 0 {
        println!("{:.1} µs per call (mean), {:.1} µs (best batch of {batch})", total * 1e6 / n as f64, best * 1e6);
    }
}
