//! Decoders that never panic: every parser of outside input (the scenario and
//! teleprogram TOML, the camera JSON, PFM and grey images, the DEM GeoTIFF) is
//! fed arbitrary bytes and damaged copies of valid files (bytes overwritten,
//! truncated), and must answer `Ok` or an error, never panic; so do the run's
//! records (`vap_record::parse_jsonl` on the link's and the Earth station's
//! JSONL, `vap_record::mcap_file::parse_mcap` on a recording, `read_truth_track`
//! on a damaged `truth-track.csv`), and the calibration target's mark finder
//! (`vap_vision::marks`) on arbitrary images. The message
//! decoder's own property tests are in `vap-protocol` (`arbitrary_bytes_never_panic`).
//!
//! Cases: 256 per property in the suite (proptest's default; `PROPTEST_CASES` raises
//! it). Measured once with `PROPTEST_CASES=20000 cargo test -p vap-tests --test
//! decoders`: 20,000 cases per property, no panic, 17 s on this 2-core machine. The
//! records' property, with `PROPTEST_CASES=5000`: 5,000 cases, 8 s; it found the `mcap`
//! crate's reader (0.26) overflowing on a damaged chunk length, which `parse_mcap` now
//! reports as a damaged file.
//!
//! The same decoders are fuzzed with coverage guidance by cargo-fuzz (`fuzz/`,
//! docs/fuzzing.md; not run by the tests nor by CI): what it finds is fixed in the
//! library with a regression unit test beside the code, which the tests do run. The
//! valid files here (`samples.rs`) are its seed corpora too.

use proptest::prelude::*;

mod samples;
use samples::*;

/// A damaged copy of `valid`: up to 8 bytes overwritten, then cut at `cut` (a fraction).
fn damaged(valid: &[u8], edits: &[(usize, u8)], cut: f64) -> Vec<u8> {
    let mut b = valid.to_vec();
    for &(at, v) in edits {
        if !b.is_empty() {
            let i = at % b.len();
            b[i] = v;
        }
    }
    let keep = ((b.len() as f64) * cut.clamp(0.0, 1.0)).round() as usize;
    b.truncate(keep.max(1).min(b.len()));
    b
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>()), 0..8)
}

proptest! {
    #[test]
    fn a_damaged_truth_track_never_panics(e in edits(), cut in 0.0..1.0f64) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("truth-track.csv");
        std::fs::write(&path, damaged(truth_track().as_bytes(), &e, cut)).unwrap();
        let _ = vap_record::truth::read_truth_track(&path);
    }

    #[test]
    fn calibration_marks_are_sought_in_any_image_without_panicking(w in 1usize..40, h in 1usize..40, raw in prop::collection::vec(any::<u8>(), 1600)) {
        let img = vap_vision::GrayImage::from_vec(w, h, raw[..w * h].to_vec()).unwrap();
        if let Ok(discs) = vap_vision::marks::detect_discs(&img, [1, 400]) {
            let _ = vap_vision::marks::order_grid(&discs, 3, 2);
        }
    }

    #[test]
    fn damaged_records_and_recordings_never_panic(e in edits(), cut in 0.0..1.0f64, raw in prop::collection::vec(any::<u8>(), 0..64)) {
        let (link, earth) = records_jsonl();
        let path = std::path::Path::new("records.jsonl");
        let link = damaged(link.as_bytes(), &e, cut);
        let _ = vap_record::parse_jsonl::<vap_record::LinkRecord>(&String::from_utf8_lossy(&link), path);
        let earth = damaged(earth.as_bytes(), &e, cut);
        let _ = vap_record::parse_jsonl::<vap_record::EarthRecord>(&String::from_utf8_lossy(&earth), path);
        let _ = vap_record::mcap_file::parse_mcap(&damaged(&recording(), &e, cut));
        let _ = vap_record::mcap_file::parse_mcap(&raw);
    }

    #[test]
    fn scenario_and_teleprogram_text_never_panic(text in ".{0,400}") {
        let _ = vap_config::Scenario::from_toml_str(&text, None);
        let _ = vap_protocol::Teleprogram::from_toml_str(&text);
    }

    #[test]
    fn a_damaged_scenario_never_panics(e in edits(), cut in 0.0..1.0f64) {
        let bytes = damaged(default_scenario_toml().as_bytes(), &e, cut);
        let text = String::from_utf8_lossy(&bytes);
        let _ = vap_config::Scenario::from_toml_str(&text, None);
    }

    #[test]
    fn a_damaged_teleprogram_never_panics(e in edits(), cut in 0.0..1.0f64) {
        let bytes = damaged(teleprogram_toml().as_bytes(), &e, cut);
        let _ = vap_protocol::Teleprogram::from_toml_str(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn damaged_envelopes_never_panic(e in edits(), cut in 0.0..1.0f64) {
        for (_, bytes) in envelopes() {
            let _ = vap_protocol::decode(&damaged(&bytes, &e, cut));
        }
    }

    #[test]
    fn a_damaged_camera_file_never_panics(e in edits(), cut in 0.0..1.0f64) {
        let bytes = damaged(camera_json().as_bytes(), &e, cut);
        let _ = vap_geometry::Camera::from_json_str(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn a_damaged_dem_geotiff_never_panics(e in edits(), cut in 0.0..1.0f64) {
        let bytes = damaged(&dem_tiff(), &e, cut);
        let _ = vap_dem::Dem::read_geotiff_from(std::io::Cursor::new(bytes));
    }

    #[test]
    fn damaged_pfm_and_png_images_never_panic(e in edits(), cut in 0.0..1.0f64, raw in prop::collection::vec(any::<u8>(), 0..64)) {
        let _ = vap_vision::io::decode_pfm(&damaged(&pfm(), &e, cut));
        let _ = vap_vision::io::decode_gray(&damaged(&png(), &e, cut));
        let _ = vap_vision::io::decode_pfm(&raw);
        let _ = vap_vision::io::decode_gray(&raw);
    }
}

#[test]
fn the_valid_files_decode() {
    // The damaged copies start from files that do decode: the properties above test damage.
    assert!(vap_config::Scenario::from_toml_str(&default_scenario_toml(), None).is_ok());
    assert!(vap_geometry::Camera::from_json_str(&camera_json()).is_ok());
    assert_eq!(vap_dem::Dem::read_geotiff_from(std::io::Cursor::new(dem_tiff())).unwrap().width(), 9);
    assert_eq!(vap_vision::io::decode_pfm(&pfm()).unwrap().width, 5);
    assert_eq!(vap_vision::io::decode_gray(&png()).unwrap().width, 6);
    let (link, earth) = records_jsonl();
    let path = std::path::Path::new("records.jsonl");
    assert_eq!(vap_record::parse_jsonl::<vap_record::LinkRecord>(&link, path).unwrap().len(), 2);
    assert_eq!(vap_record::parse_jsonl::<vap_record::EarthRecord>(&earth, path).unwrap().len(), 2);
    assert_eq!(vap_record::mcap_file::parse_mcap(&recording()).unwrap().messages.len(), 6);
    assert_eq!(vap_protocol::Teleprogram::from_toml_str(&teleprogram_toml()).unwrap(), teleprogram());
    for (name, bytes) in envelopes() {
        assert!(vap_protocol::decode(&bytes).is_ok(), "{name}");
    }
}
