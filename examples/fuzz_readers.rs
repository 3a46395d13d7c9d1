//! Mutation fuzzing of the binary event readers on stable Rust (cargo-fuzz needs a nightly
//! toolchain, which this project's machines do not have): seeds are valid AEDAT4 (none, LZ4,
//! ZSTD), EVT3, EVT2, npz and npy files; each iteration flips, inserts, deletes or overwrites a
//! few bytes (or truncates) and decodes the result. Any panic aborts the run (exit ≠ 0); typed
//! errors are the expected outcome. `cargo run --release --example fuzz_readers [SECONDS] [SEED]`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // fuzz scaffolding

use evhandfit::events::io::{aedat4, evt, npz, read_all};
use evhandfit::events::EventStream;
use hand_model::testing::XorShift;

fn seed_stream(g: &mut XorShift, n: usize) -> EventStream {
    let mut s = EventStream::new(346, 260);
    let mut t = 1000i64;
    for _ in 0..n {
        t += (g.uniform() * 50.0) as i64;
        s.push(t, (g.uniform() * 346.0) as u16, (g.uniform() * 260.0) as u16, g.uniform() < 0.5);
    }
    s
}

fn decode(kind: usize, b: &[u8]) {
    let _ = match kind {
        0..=2 => aedat4::Aedat4Reader::new(b).and_then(|mut r| read_all(&mut r)).map(|s| s.len()),
        3 | 4 => evt::EvtReader::new(b, None).and_then(|mut r| read_all(&mut r)).map(|s| s.len()),
        5 => npz::decode_npz(b, None).map(|s| s.len()),
        _ => npz::decode_npy(b, None).map(|s| s.len()),
    };
}

fn main() {
    let secs: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let seed: u64 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut g = XorShift::new(seed);
    let s = seed_stream(&mut g, 300);
    let mut seeds: Vec<Vec<u8>> = vec![];
    for c in [aedat4::Compression::None, aedat4::Compression::Lz4, aedat4::Compression::Zstd] {
        let mut b = vec![];
        aedat4::write(&mut b, &s, c).unwrap();
        seeds.push(b);
    }
    let (mut e3, mut e2) = (vec![], vec![]);
    evt::write_evt3(&mut e3, &s).unwrap();
    evt::write_evt2(&mut e2, &s).unwrap();
    seeds.push(e3);
    seeds.push(e2);
    seeds.push(npz::encode_npz(&s).unwrap());
    // A structured .npy.
    let mut h =
        "{'descr': [('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|b1')], 'fortran_order': False, 'shape': (300,), }".to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
    npy.extend_from_slice(h.as_bytes());
    for i in 0..s.len() {
        npy.extend_from_slice(&s.t[i].to_le_bytes());
        npy.extend_from_slice(&s.x[i].to_le_bytes());
        npy.extend_from_slice(&s.y[i].to_le_bytes());
        npy.push(s.p[i] as u8);
    }
    seeds.push(npy);
    let start = std::time::Instant::now();
    let mut iters = 0u64;
    while start.elapsed().as_secs_f64() < secs {
        let kind = (g.next_u64() % seeds.len() as u64) as usize;
        let mut b = seeds[kind].clone();
        for _ in 0..1 + g.next_u64() % 4 {
            let len = b.len().max(1);
            let at = (g.next_u64() % len as u64) as usize;
            let last = b.len().saturating_sub(1);
            match g.next_u64() % 6 {
                0 if !b.is_empty() => b[at.min(last)] ^= 1 << (g.next_u64() % 8),
                1 if !b.is_empty() => b[at.min(last)] = g.next_u64() as u8,
                2 => b.insert(at.min(b.len()), g.next_u64() as u8),
                3 if !b.is_empty() => {
                    b.remove(at.min(b.len() - 1));
                }
                4 => b.truncate(at),
                _ if at + 4 <= b.len() => b[at..at + 4].copy_from_slice(&[0xff, 0xff, 0xff, 0x7f]),
                _ => {}
            }
        }
        decode(kind, &b);
        iters += 1;
    }
    println!("{iters} inputs in {:.0} s, no panic", start.elapsed().as_secs_f64());
}
