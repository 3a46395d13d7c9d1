//! Model files as users download them: the data-only pickle interpreter and the MANO decoder
//! (`MANO_RIGHT.pkl`), and `.npz` models, then the model's validation.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(raw) = hand_model::io::decode_raw(data) {
        let _ = hand_model::HandModel::from_raw(&raw, &hand_model::LoadOptions::default());
    }
});
