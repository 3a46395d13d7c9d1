//! Hand-model benchmarks (divan): forward kinematics, and forward + the full 61-column
//! Jacobian of vertices and joints (keypoints are rows of these), single thread.
//!
//! Two models: the built-in hand (sparse LBS weights and pose correctives, as generated) and
//! "dense", the built-in surface with every weight and pose-corrective entry non-zero — the
//! cost a real MANO file (dense posedirs) has. Run: `cargo bench --bench hand_model`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test and bench scaffolding

use divan::{black_box, Bencher};
use hand_model::testing::{densified, XorShift};
use hand_model::{builtin, HandJacobian, HandModel, HandOutput, HandParams, KeypointOrder};

fn main() {
    divan::main();
}

/// Deterministic generic parameters (xorshift), ~0.3 rad per pose component.
fn params(seed: u64) -> HandParams {
    let mut g = XorShift::new(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut rnd = move || g.symmetric();
    let phi: Vec<f64> = (0..61).map(|i| if i < 3 { 0.1 * rnd() } else { 0.3 * rnd() }).collect();
    HandParams::try_from_slice(&phi).expect("61 finite values")
}

fn model(name: &str) -> HandModel {
    match name {
        "dense" => densified(builtin::load().expect("built-in hand"), 12345),
        _ => builtin::load().expect("built-in hand"),
    }
}

#[divan::bench(args = ["builtin", "dense"])]
fn forward(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(1);
    b.bench(|| black_box(m.forward(black_box(&p))));
}

#[divan::bench(args = ["builtin", "dense"])]
fn forward_with_jacobian(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(2);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    b.bench_local(|| {
        m.forward_with_jacobian_into(black_box(&p), &mut out, &mut jac);
        black_box((&out.vertices, &jac));
    });
}

#[divan::bench(args = ["builtin", "dense"])]
fn forward_with_jacobian_and_keypoints(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(3);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    b.bench_local(|| {
        m.forward_with_jacobian_into(black_box(&p), &mut out, &mut jac);
        let kp = out.keypoints(KeypointOrder::Native);
        let kj = jac.keypoints(&m.fingertip_ids, KeypointOrder::Native);
        black_box((kp, kj));
    });
}

/// A dense g = ∂L/∂v (xorshift, in [−1, 1)), the same for every VJP bench.
fn dense_grad(m: &HandModel) -> Vec<[f64; 3]> {
    let mut g = XorShift::new(99);
    (0..m.n_vertices).map(|_| [g.symmetric(), g.symmetric(), g.symmetric()]).collect()
}

/// ∂L/∂φ for a dense g = ∂L/∂v without the Jacobian (`HandModel::vertex_vjp`), against the
/// Jacobian route it replaces (forward + Jacobian, then `HandJacobian::vertex_vjp`).
#[divan::bench(args = ["builtin", "dense"])]
fn vertex_vjp(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(4);
    let grad = dense_grad(&m);
    b.bench(|| black_box(m.vertex_vjp(black_box(&p), &grad)));
}

/// `HandModel::vertex_vjp_at`: the same product at a forward pass, which keeps each vertex's
/// v_p (what the mesh flow's adjoint does; the forward pass itself is not timed).
#[divan::bench(args = ["builtin", "dense"])]
fn vertex_vjp_at_a_forward_pass(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(4);
    let grad = dense_grad(&m);
    let mut out = HandOutput::default();
    m.forward_into(&p, &mut out);
    b.bench(|| black_box(m.vertex_vjp_at(&out, black_box(&p), &grad)));
}

#[divan::bench(args = ["builtin", "dense"])]
fn vertex_vjp_through_the_jacobian(b: Bencher, name: &str) {
    let m = model(name);
    let p = params(4);
    let grad = dense_grad(&m);
    let (mut out, mut jac) = (HandOutput::default(), HandJacobian::default());
    b.bench_local(|| {
        m.forward_with_jacobian_into(black_box(&p), &mut out, &mut jac);
        black_box(jac.vertex_vjp(&grad))
    });
}
