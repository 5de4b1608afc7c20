//! The scenario file (`vap_config::Scenario::from_toml_str`), with its
//! `[teleprogram]` and every section. Inputs naming a `teleprogram_file` are
//! skipped: that key reads another file, and the fuzzer stays off the disk.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vap_config::Scenario;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    if text.contains("teleprogram_file") {
        return;
    }
    let Ok(scenario) = Scenario::from_toml_str(text, None) else { return };
    // A scenario that reads is written back, and that reads too.
    let again = scenario.to_toml_string();
    Scenario::from_toml_str(&again, None).expect("a read scenario's file reads back");
});
