//! `vap campaign` end to end: two short seeded missions through the real
//! launcher and processes, at once, on rocky sites; the summary line's figures
//! are recomputed here from the two run folders' own records.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use vap::campaign::{CampaignOptions, REACH_RADIUS_M, run_campaign};
use vap_protocol::{Message, TaskEventKind};
use vap_record::earth::Body;
use vap_record::truth::{FaultKind, read_truth_track};
use vap_record::{EarthRecord, read_jsonl};

#[test]
fn a_campaign_of_two_short_missions_sums_what_the_runs_recorded() {
    let dir = vap_tests::scratch("campaign");
    let opts = CampaignOptions {
        missions: 2,
        rock_abundance: 0.15,
        seed: 7,
        jobs: 2,
        blind: true,
        out: dir.path().join("campaign"),
        bin_dir: vap_tests::bin_dir(),
        goal_distance_m: [8.0, 12.0],
        progress: false,
    };
    let result = run_campaign(&opts, Arc::new(AtomicBool::new(false))).expect("the campaign");
    let s = &result.summary;
    assert_eq!((s.missions, s.run_failures), (2, 0), "{:?}", result.missions);

    // Each run folder, read afresh.
    let (mut reached, mut contacts, mut faults, mut safe_modes, mut distance) = (0, 0, 0, 0, 0.0);
    for (plan, score) in &result.missions {
        let run = opts.out.join(format!("mission-{:02}", plan.index));
        let truth = read_truth_track(&run.join("truth-track.csv")).unwrap();
        assert!(truth.len() > 10, "{}: {} true poses", run.display(), truth.len());
        let last = truth.last().unwrap();
        let end = (last.x_m - plan.goal[0]).hypot(last.y_m - plan.goal[1]);
        reached += (end <= REACH_RADIUS_M) as u32;
        distance += last.travelled_m - truth[0].travelled_m;
        // Fault episodes: the rows where the fault changes to a new one.
        let mut prev = None;
        for r in &truth {
            if r.fault.is_some() && r.fault != prev {
                faults += 1;
                contacts += (r.fault == Some(FaultKind::BellyContact)) as u32;
            }
            prev = r.fault;
        }
        let earth: Vec<EarthRecord> = read_jsonl(&run.join("earth-records.jsonl")).unwrap();
        let failed = earth
            .iter()
            .filter(|r| {
                matches!(
                    r,
                    EarthRecord::Received {
                        body: Body::Message(Message::TaskEvent { event: TaskEventKind::Failed { .. }, .. }),
                        ..
                    }
                )
            })
            .count() as u32;
        safe_modes += failed;
        assert_eq!(score.safe_modes, failed);
        // The planned start and goal are in the scenario the mission ran.
        let scenario = vap_config::Scenario::from_file(&run.join("scenario.toml")).unwrap();
        assert_eq!((scenario.world.rock_abundance, scenario.earth.goals[0].at), (Some(0.15), plan.goal));
        assert!((8.0 - 15.0..12.0 + 15.0).contains(&plan.goal_distance_m), "{plan:?}");
        // The mast was calibrated before the mission.
        assert!(run.join("calibration/camera-1.json").exists() && run.join("calibration/calibration.json").exists());
        for f in [format!("mission-{:02}.png", plan.index), format!("mission-{:02}.csv", plan.index)] {
            assert!(opts.out.join(&f).exists(), "{f}");
        }
    }
    assert_eq!(
        (s.reached, s.hazard_contacts, s.faults, s.safe_modes),
        (reached, contacts, faults, safe_modes),
        "{s:?}"
    );
    assert!((s.distance_m - distance).abs() < 1e-9 && distance > 0.0, "{} vs {distance}", s.distance_m);
    assert!(s.mean_speed_m_per_h.is_some_and(|v| v > 0.0 && v < 0.1 * 3600.0 * 1.05), "{s:?}");
    // No perception on board yet: no figure, never an invented one.
    assert_eq!((s.perception_ms_p50, s.perception_ms_p95), (None, None));
    // The table has a row per mission; the JSON file is the summary.
    let table = std::fs::read_to_string(opts.out.join("campaign.csv")).unwrap();
    assert_eq!(table.lines().count(), 3, "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(opts.out.join("campaign.json")).unwrap()).unwrap();
    assert_eq!(json["missions"], 2);
    assert_eq!(json["reached"], s.reached);
    assert!(json["perception_ms_p50"].is_null());
}
