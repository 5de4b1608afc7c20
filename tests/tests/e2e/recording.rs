//! `mission.mcap`: a recorded mission read back by the project's reader and by
//! the Python `mcap` reader from PyPI (channels, schemas, message counts, time
//! order), whole and cut short.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde_json::Value;
use vap::simulate::{SimulateOptions, Verdict, simulate};
use vap_config::Scenario;
use vap_protocol::MessageKind;
use vap_record::EarthRecord;
use vap_record::mcap_file::read_mcap;

/// The Python reader's account of `mcap` (and of `truncated`, a copy cut short),
/// or None when Python's `mcap` cannot be had and this is not CI (the skip is printed).
fn python_report(mcap: &std::path::Path, truncated: &std::path::Path) -> Option<Value> {
    let python = match vap_tests::python_with_mcap() {
        Ok(p) => p,
        Err(why) if std::env::var_os("CI").is_some() => panic!("CI: the Python mcap reader is required: {why}"),
        Err(why) => {
            eprintln!("SKIPPED the Python mcap reader check (set CI to make this a failure): {why}");
            return None;
        }
    };
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("py").join("check_mcap.py");
    let out = std::process::Command::new(python).arg(script).arg(mcap).arg(truncated).output().expect("python");
    assert!(out.status.success(), "check_mcap.py failed: {}", String::from_utf8_lossy(&out.stderr));
    Some(serde_json::from_slice(&out.stdout).expect("check_mcap.py prints JSON"))
}

#[test]
fn a_recorded_default_mission_reads_back_in_rust_and_in_python_whole_and_cut_short() {
    let dir = vap_tests::scratch("recording");
    let opts = SimulateOptions {
        scenario: Scenario::default_scenario(),
        out: dir.path().join("run"),
        bin_dir: vap_tests::bin_dir(),
        progress: false,
        ready_timeout_s: 60.0,
        record: true,
        operator: false,
    };
    let result = simulate(&opts, Arc::new(AtomicBool::new(false))).expect("simulation");
    assert_eq!(result.verdict(), Verdict::Success, "{:?}", result.summary.outcome);
    assert_eq!(result.summary.processes.get("vap-recorder"), Some(&Some(0)), "{:?}", result.summary.processes);
    let path = result.out.join(vap_record::MISSION_MCAP);
    let contents = read_mcap(&path).expect("mission.mcap");
    assert_eq!(contents.truncated, None);
    let counts: BTreeMap<String, usize> = contents.counts().into_iter().map(|(t, n)| (t.to_string(), n)).collect();
    eprintln!("mission.mcap: {} bytes, {counts:?}", std::fs::metadata(&path).unwrap().len());

    // What the recorder heard is what the records say was sent and received.
    let s = &result.summary;
    let telemetry_on_earth =
        s.earth.iter().filter(|r| matches!(r, EarthRecord::Received { kind: MessageKind::Telemetry, .. })).count();
    let telemetry_sent =
        s.link.iter().filter(|r| r.kind == vap_record::LinkKind::Message(MessageKind::Telemetry)).count();
    assert!(telemetry_on_earth >= 5, "{telemetry_on_earth}");
    assert_eq!(counts.get("/earth/rover/pose_estimate"), Some(&telemetry_on_earth), "{counts:?}");
    assert_eq!(counts.get("/mars/rover/pose_estimate"), Some(&telemetry_sent), "{counts:?}");
    assert!(counts.get("/mars/truth/pose").is_some_and(|&n| n > 50), "{counts:?}");
    for topic in ["/mars/orbiter/view1/image", "/mars/orbiter/view2/image", "/mars/orbiter/view1/calibration"] {
        assert_eq!(counts.get(topic), Some(&1), "{topic}: {counts:?}");
    }
    assert_eq!(counts.get("/earth/map/dem"), Some(&1), "the Earth station's DEM: {counts:?}");
    assert!(counts.get("/link/stats").is_some_and(|&n| n > 5), "{counts:?}");
    // The upload, its acknowledgement, three tasks started and completed, the program's end, the soil data.
    let events: Vec<(vap_clock::MissionTime, vap_record::foxglove::Log)> = contents.decoded("/earth/events").unwrap();
    let texts: Vec<&str> = events.iter().map(|(_, l)| l.message.as_str()).collect();
    assert!(texts.iter().any(|t| t.starts_with("teleprogram sol-1 uploaded")), "{texts:?}");
    assert!(texts.iter().any(|t| t.starts_with("program sol-1 completed")), "{texts:?}");
    // The truth on its own topic, in the site frame, apart from the estimate.
    let truth: Vec<(vap_clock::MissionTime, vap_record::foxglove::PoseInFrame)> =
        contents.decoded("/mars/truth/pose").unwrap();
    assert!(truth.iter().all(|(_, p)| p.frame_id == "site"));
    assert!(contents.messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns), "log-time order");

    // The report on it: the map, the track, the link timeline, the run being recorded
    // the localisation error, and the rover having looked the perception per stop.
    let watch = vap_clock::Stopwatch::start();
    let report = vap::report::write_report(&result.out).expect("vap report");
    eprintln!("vap report: {:.2} s (target: 5 s on a default run)", watch.elapsed_s());
    let names: Vec<String> =
        report.plots.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        names,
        ["report-map.png", "report-track.png", "report-link.png", "report-localisation.png", "report-perception.png"]
    );
    let html = std::fs::read_to_string(&report.html).unwrap();
    for n in &names {
        assert!(html.contains(&format!("src=\"{n}\"")), "{n} not in report.html");
        assert!(std::fs::read(result.out.join(n)).unwrap().starts_with(b"\x89PNG"), "{n} is not a PNG");
    }
    assert!(html.contains("localisation error") && html.contains("map against the truth"), "{html}");

    // Cut short as a killed recorder would leave it: in the middle of a chunk past the
    // file's middle, the chunks before it whole.
    let bytes = std::fs::read(&path).unwrap();
    let chunks = mcap::Summary::read(&bytes).unwrap().expect("a summary").chunk_indexes;
    assert!(chunks.len() >= 3, "chunks written during the run: {}", chunks.len());
    let last_whole = &chunks[chunks.len() / 2];
    let torn = &chunks[chunks.len() / 2 + 1];
    let cut_at = (torn.chunk_start_offset + torn.chunk_length / 2) as usize;
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..cut_at]).unwrap();
    let short = read_mcap(&cut).expect("a cut recording still reads");
    assert!(short.truncated.is_some(), "the cut is reported");
    let in_whole_chunks = contents.messages.iter().filter(|m| m.log_time_ns < last_whole.message_end_time).count();
    assert!(short.messages.len() >= in_whole_chunks && short.messages.len() < contents.messages.len());
    assert_eq!(short.messages[..], contents.messages[..short.messages.len()], "a prefix of the whole");

    let Some(py) = python_report(&path, &cut) else { return };
    assert_eq!(py["problems"], serde_json::json!([]), "{py}");
    assert_eq!(py["in_log_time_order"], true, "{py}");
    assert_eq!(py["messages"].as_u64(), Some(contents.messages.len() as u64), "{py}");
    assert_eq!(py["summary_message_count"].as_u64(), Some(contents.messages.len() as u64), "{py}");
    let topics = py["topics"].as_object().unwrap();
    let py_counts: BTreeMap<String, usize> =
        topics.iter().map(|(t, v)| (t.clone(), v["count"].as_u64().unwrap() as usize)).collect();
    assert_eq!(py_counts, counts);
    let expected_schema = [
        ("/mars/rover/pose_estimate", "foxglove.PoseInFrame"),
        ("/earth/rover/pose_estimate", "foxglove.PoseInFrame"),
        ("/mars/truth/pose", "foxglove.PoseInFrame"),
        ("/mars/orbiter/view1/image", "foxglove.RawImage"),
        ("/mars/orbiter/view1/calibration", "foxglove.CameraCalibration"),
        ("/earth/map/dem", "foxglove.Grid"),
        ("/earth/events", "foxglove.Log"),
        ("/mars/events", "foxglove.Log"),
        ("/link/stats", "vap.LinkStats"),
    ];
    for (topic, schema) in expected_schema {
        let t = &topics[topic];
        assert_eq!(t["schema"], schema, "{topic}: {t}");
        assert_eq!((t["schema_encoding"].as_str(), t["message_encoding"].as_str()), (Some("jsonschema"), Some("json")));
    }
    // Python reads the cut file up to where it breaks: every whole chunk before the cut,
    // never more than the project's reader.
    let py_short = py["truncated"]["messages"].as_u64().unwrap() as usize;
    assert!(py_short >= in_whole_chunks && py_short <= short.messages.len(), "{in_whole_chunks}: {py}");
    assert!(py["truncated"]["error"].is_string(), "{py}");
}
