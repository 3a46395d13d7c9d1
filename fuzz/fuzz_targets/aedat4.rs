//! AEDAT4: any bytes must give events or a typed error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut r) = evhandfit::events::io::aedat4::Aedat4Reader::new(data) {
        let _ = evhandfit::events::io::read_all(&mut r);
    }
});
