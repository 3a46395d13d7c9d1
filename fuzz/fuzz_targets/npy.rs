//! NumPy `.npy` event arrays (structured or N×4).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = evhandfit::events::io::npz::decode_npy(data, None);
});
