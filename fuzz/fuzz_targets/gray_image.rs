//! The grey image reader (`vap_vision::io::decode_gray`: PNG, PGM/PPM, JPEG).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(img) = vap_vision::io::decode_gray(bytes) {
        assert_eq!(img.data.len(), img.width * img.height);
    }
});
