//! The run's records: `mission.mcap` (`vap_record::mcap_file::parse_mcap`), the
//! JSONL records of the link and the Earth station (`vap_record::parse_jsonl`)
//! and the rows of `truth-track.csv` (`TruthRow::parse`).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vap_record::{EarthRecord, LinkRecord, mcap_file, parse_jsonl, truth::TruthRow};

fuzz_target!(|bytes: &[u8]| {
    if let Ok(contents) = mcap_file::parse_mcap(bytes) {
        let _ = contents.counts();
        let _ = contents.decoded::<vap_record::foxglove::PoseInFrame>("/mars/rover/pose_estimate");
    }
    let text = String::from_utf8_lossy(bytes);
    let path = std::path::Path::new("fuzz.jsonl");
    let _ = parse_jsonl::<LinkRecord>(&text, path);
    let _ = parse_jsonl::<EarthRecord>(&text, path);
    for line in text.lines() {
        let _ = TruthRow::parse(line);
    }
});
