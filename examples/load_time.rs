//! Times model loading: `cargo run --release --example load_time [FILE]` (default: the built-in hand).
#![allow(clippy::unwrap_used, clippy::expect_used)] // example scaffolding
fn main() {
    let t = std::time::Instant::now();
    let m = match std::env::args().nth(1) {
        Some(f) => hand_model::HandModel::load(std::path::Path::new(&f), &Default::default()).expect("model loads"),
        None => hand_model::builtin::load().expect("built-in hand"),
    };
    println!("loaded {} vertices in {:.2} ms", m.n_vertices, t.elapsed().as_secs_f64() * 1e3);
}
