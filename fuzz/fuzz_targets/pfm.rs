//! The PFM float map reader (`vap_vision::io::decode_pfm`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(map) = vap_vision::io::decode_pfm(bytes) {
        assert_eq!(map.data.len(), map.width * map.height);
    }
});
