//! The teleprogram file form (`Teleprogram::from_toml_str`): what parses and
//! validates is written back and reads back as itself.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vap_protocol::Teleprogram;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    let Ok(program) = Teleprogram::from_toml_str(text) else { return };
    let back = Teleprogram::from_toml_str(&program.to_toml_string()).expect("a read program's file reads back");
    assert_eq!(back, program);
});
