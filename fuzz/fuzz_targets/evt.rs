//! Prophesee EVT 3.0 / 2.0 `.raw` (the header picks the version).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut r) = evhandfit::events::io::evt::EvtReader::new(data, Some((1280, 720))) {
        let _ = evhandfit::events::io::read_all(&mut r);
    }
});
