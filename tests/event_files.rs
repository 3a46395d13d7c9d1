//! Event files in the formats users have: the AEDAT4 fixtures written by iniVation's
//! dv-processing decode exactly to their expected arrays; format detection; conversions.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test scaffolding

use std::path::{Path, PathBuf};

use evhandfit::events::io::{self, aedat4, Format, ReadOptions};
use evhandfit::events::{EventStream, Windows};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn expected(name: &str) -> EventStream {
    io::npz::read_npz(&fixture(name), Some((346, 260))).unwrap()
}

#[test]
fn dv_processing_aedat4_files_decode_exactly() {
    for (file, n, compression) in
        [("davis346_random_lz4", 20_000, aedat4::Compression::Lz4), ("davis346_random_uncompressed", 3000, aedat4::Compression::None)]
    {
        let path = fixture(&format!("{file}.aedat4"));
        assert_eq!(io::detect(&path).unwrap(), Format::Aedat4);
        let f = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
        let r = aedat4::Aedat4Reader::new(f).unwrap();
        assert_eq!(r.compression(), compression);
        let got = io::read(&path, &ReadOptions::default()).unwrap();
        let want = expected(&format!("{file}.expected.npz"));
        assert_eq!((got.width, got.height), (346, 260));
        assert_eq!(got.len(), n);
        assert_eq!(got, want, "{file}");
    }
}

#[test]
fn a_recording_is_read_window_by_window() {
    let path = fixture("davis346_random_lz4.aedat4");
    let whole = io::read(&path, &ReadOptions::default()).unwrap();
    let src = io::open(&path, &ReadOptions::default()).unwrap();
    let mut total = 0;
    for w in Windows::new(src, 66_667, 66_667, None) {
        let (t0, w) = w.unwrap();
        assert_eq!(w, whole.window(t0, t0 + 66_667).to_stream());
        total += w.len();
    }
    assert_eq!(total, whole.len());
}

#[test]
fn every_writer_reads_back_through_detection() {
    let s = io::read(&fixture("davis346_random_uncompressed.aedat4"), &ReadOptions::default()).unwrap();
    let dir = std::env::temp_dir().join(format!("evhandfit-events-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, format) in [("a.npz", Format::Npz), ("a.txt", Format::Text), ("a.aedat4", Format::Aedat4), ("a.raw", Format::Evt3)] {
        let p = dir.join(name);
        io::write(&p, &s).unwrap();
        assert_eq!(io::detect(&p).unwrap(), format);
        let opts = ReadOptions { sensor_size: Some((346, 260)), ..Default::default() };
        let mut back = io::read(&p, &opts).unwrap();
        if format == Format::Evt3 {
            // EVT 3.0 keeps time modulo 2²⁴ µs: the absolute DV times come back shifted by
            // whole rollovers.
            let shift = s.t[0] - back.t[0];
            assert_eq!(shift % (1 << 24), 0);
            back.t.iter_mut().for_each(|t| *t += shift);
        }
        assert_eq!(back, s, "{name}");
    }
    std::fs::write(dir.join("junk.bin"), [0xffu8, 0, 1, 2]).unwrap();
    assert!(matches!(io::detect(&dir.join("junk.bin")), Err(io::EventIoError::UnknownFormat { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Times that go backwards, as recorded DAVIS files have them: AEDAT4 is sorted (stably) and
/// the steps counted, unless `sort` is off; npz and text are refused unless `sort` is on; EVT
/// stays strict.
#[test]
fn out_of_order_times_are_sorted_in_aedat4_and_refused_where_the_format_promises_order() {
    use evhandfit::events::EventError;
    let dir = std::env::temp_dir().join(format!("evhandfit-order-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut s = EventStream::new(346, 260);
    // Six events, two steps back; the two at t = 20 keep their file order when sorted.
    for (t, x) in [(10, 1), (30, 2), (20, 3), (40, 4), (20, 5), (50, 6)] {
        s.push(t, x, 7, x % 2 == 0);
    }
    let sorted_x = [1u16, 3, 5, 2, 4, 6];
    for (name, default_sorts) in [("a.aedat4", true), ("a.npz", false), ("a.txt", false)] {
        let p = dir.join(name);
        io::write(&p, &s).unwrap();
        let opts = |sort: Option<bool>| ReadOptions { sensor_size: Some((346, 260)), sort, ..Default::default() };
        for sort in [None, Some(true), Some(false)] {
            let r = io::read_counted(&p, &opts(sort));
            if sort.unwrap_or(default_sorts) {
                let r = r.unwrap();
                assert_eq!(r.backward_steps, 2, "{name}");
                assert_eq!(r.stream.x, sorted_x, "{name}: a stable sort");
                assert_eq!(r.stream.t, [10, 20, 20, 30, 40, 50]);
                // The streaming source hands out the same, sorted.
                let mut src = io::open(&p, &opts(sort)).unwrap();
                assert_eq!(io::read_all(&mut src).unwrap(), r.stream);
            } else {
                let e = r.unwrap_err();
                assert!(matches!(e, io::EventIoError::Stream(EventError::NotSorted { index: 2, t: 20, previous: 30 })), "{name}: {e}");
            }
        }
    }
    // EVT is never read sorted: its time encoding reads a backward step as a malformed file.
    assert!(!ReadOptions { sort: Some(true), ..Default::default() }.sorts(Format::Evt3));
    assert!(!ReadOptions { sort: Some(true), ..Default::default() }.sorts(Format::Evt2));
    std::fs::remove_dir_all(&dir).unwrap();
}
