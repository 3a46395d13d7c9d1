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

#[divan::bench(args = ["none", "lz4", "zstd"])]
fn aedat4_decode(b: Bencher, compression: &str) {
    let c = match compression {
        "lz4" => aedat4::Compression::Lz4,
        "zstd" => aedat4::Compression::Zstd,
        _ => aedat4::Compression::None,
    };
    let bytes = file(c);
    b.counter(ItemsCount::new(N)).bench(|| {
        let mut r = aedat4::Aedat4Reader::new(black_box(&bytes[..])).unwrap();
        black_box(read_all(&mut r).unwrap())
    });
}
