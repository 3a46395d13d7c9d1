//! Event I/O benchmarks (divan): AEDAT4 decoding of 1 M events (DAVIS346-like: random pixels,
//! ≈ 1 µs apart) written with each packet compression, from memory, single thread. Throughput
//! is reported as events per second. Run: `cargo bench --bench events`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench scaffolding

use divan::counter::ItemsCount;
use divan::{black_box, Bencher};
use evhandfit::events::io::{aedat4, read_all};
use evhandfit::events::EventStream;
use hand_model::testing::XorShift;

const N: usize = 1_000_000;

fn main() {
    divan::main();
}

fn stream() -> EventStream {
    let mut g = XorShift::new(42);
    let mut s = EventStream::new(346, 260);
    let mut t = 1_700_000_000_000_000i64;
    for _ in 0..N {
        t += (g.uniform() * 2.0) as i64;
        s.push(t, (g.uniform() * 346.0) as u16, (g.uniform() * 260.0) as u16, g.uniform() < 0.5);
    }
    s
}

fn file(c: aedat4::Compression) -> Vec<u8> {
    let mut b = Vec::new();
    aedat4::write(&mut b, &stream(), c).unwrap();
    b
}

/// The shipped simulated hand sequence (`data/sample_grab`) tiled in time to ≥ 1 M events: the
/// spatial and temporal coherence of a real hand recording, which compresses far better than
/// random pixels.
fn hand_stream() -> EventStream {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample_grab/events.npz");
    let one = evhandfit::events::io::npz::read_npz(&path, None).unwrap();
    let mut s = EventStream::new(one.width, one.height);
    let span = one.t.last().unwrap() + 1;
    let mut k = 0;
    while s.len() < N {
        for i in 0..one.len() {
            s.push(one.t[i] + k * span, one.x[i], one.y[i], one.p[i]);
        }
        k += 1;
    }
    s
}

#[divan::bench(args = ["none", "lz4", "zstd", "lz4-hand", "zstd-hand"])]
fn aedat4_decode(b: Bencher, compression: &str) {
    let c = match compression {
        "lz4" | "lz4-hand" => aedat4::Compression::Lz4,
        "zstd" | "zstd-hand" => aedat4::Compression::Zstd,
        _ => aedat4::Compression::None,
    };
    let bytes = if compression.ends_with("hand") {
        let mut v = Vec::new();
        aedat4::write(&mut v, &hand_stream(), c).unwrap();
        v
    } else {
        file(c)
    };
    let n = aedat4::Aedat4Reader::new(&bytes[..]).map(|mut r| read_all(&mut r).unwrap().len()).unwrap();
    b.counter(ItemsCount::new(n)).bench(|| {
        let mut r = aedat4::Aedat4Reader::new(black_box(&bytes[..])).unwrap();
        black_box(read_all(&mut r).unwrap())
    });
}
