//! NumPy `.npz` event archives.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = evhandfit::events::io::npz::decode_npz(data, None);
});
