//! The contract test: schemathesis (from PyPI, in a virtual environment the
//! test makes under the target folder) runs against the OpenAPI document of a
//! running Earth station, with the operator's token: no 5xx, and every response
//! matches the document (status, media type, schema). When the environment
//! cannot be made (no python3, PyPI out of reach) the test fails if `CI` is
//! set, and otherwise says what is missing and skips.

use std::path::PathBuf;
use std::process::Command;

use vap_clock::{ClockConfig, ScaledClock, SharedClock};
use vap_config::net::NetConfig;
use vap_config::{ApiSection, Common, EarthConfig, Scenario, SegmentConfig};
use vap_protocol::signing::OperatorKey;
use vap_protocol::{Task, TaskAction, Teleprogram};

use super::earth_restart::start;

/// The schemathesis version range the test installs.
const SCHEMATHESIS: &str = "schemathesis>=4.32,<5";

/// `st` from the test's virtual environment, made (once) when absent.
fn schemathesis() -> Result<PathBuf, String> {
    let target = vap_tests::bin_dir().parent().map(PathBuf::from).ok_or("no target folder")?;
    let venv = target.join("schemathesis-venv");
    let st = venv.join("bin/st");
    if st.is_file() {
        return Ok(st);
    }
    let run = |cmd: &mut Command, what: &str| -> Result<(), String> {
        let out = cmd.output().map_err(|e| format!("{what}: {e}"))?;
        if out.status.success() {
            return Ok(());
        }
        Err(format!("{what} failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr)))
    };
    run(Command::new("python3").args(["-m", "venv"]).arg(&venv), "python3 -m venv")?;
    run(
        Command::new(venv.join("bin/pip")).args(["install", "--quiet", "--disable-pip-version-check", SCHEMATHESIS]),
        "pip install schemathesis",
    )?;
    Ok(st)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_no_server_error_and_no_response_off_the_document() {
    let st = match tokio::task::spawn_blocking(schemathesis).await.unwrap() {
        Ok(st) => st,
        Err(e) if std::env::var_os("CI").is_some() => panic!("the contract test needs schemathesis: {e}"),
        Err(e) => {
            eprintln!(
                "SKIPPED: the contract test needs schemathesis from PyPI in a venv, which could not be made: {e}"
            );
            return;
        }
    };
    let dir = vap_tests::scratch("contract");
    let any = || NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
    let earth = vap_net::open(&any()).await.unwrap();
    let clock_cfg = ClockConfig::starting_now(1.0, 0.0);
    let clock: SharedClock = std::sync::Arc::new(ScaledClock::new(clock_cfg).unwrap());
    let scenario = Scenario::default_scenario();
    let operator = "c".repeat(40);
    let config = EarthConfig {
        common: Common { clock: clock_cfg, seed: 6, run_dir: dir.path().to_path_buf() },
        net: NetConfig { listen: any().listen, connect: vap_net::listening(&earth).await },
        teleprogram: Some(Teleprogram {
            id: "auto".into(),
            tasks: vec![Task { id: "w".into(), action: TaskAction::Wait { duration_s: 5.0 } }],
            network: None,
            map: None,
        }),
        earth: scenario.earth.clone(),
        rover_start: scenario.rover.start,
        link: scenario.link.clone(),
        timeout_s: 100_000.0,
        operator_key: OperatorKey::from_secret_bytes([4; 32]).secret_hex(),
        api: ApiSection { operator_token: operator.clone(), viewer_token: "d".repeat(40) },
        operator_mode: false,
    };
    let cfg_path = dir.path().join("earth-station.toml");
    std::fs::write(&cfg_path, config.to_toml_string().unwrap()).unwrap();
    let stats = super::play_link(&earth, clock.clone(), 3000);
    let mut station = start(&cfg_path, &dir.path().join("earth-station.log"));
    let report = dir.path().join("schemathesis");
    let mut cmd = Command::new(&st);
    cmd.arg("run")
        .arg(format!("{}/api/openapi.json", station.url))
        .args(["--header", &format!("Authorization: Bearer {operator}")])
        .args([
            "--checks",
            "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance",
        ])
        .args(["--max-examples", "30", "--seed", "14", "--workers", "1", "--max-time", "60"])
        // The live stream never ends: its head is checked by the API's own tests.
        .args(["--exclude-path", "/api/v1/events"])
        .args(["--no-color"])
        .env("SCHEMATHESIS_HOOKS", "")
        .current_dir(dir.path());
    let out = tokio::task::spawn_blocking(move || cmd.output()).await.unwrap().expect("running schemathesis");
    stats.abort();
    station.child.kill().unwrap();
    station.child.wait().unwrap();
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let _ = std::fs::write(&report, &text);
    assert!(out.status.success(), "schemathesis found problems ({}):\n{text}", out.status);
    // It did test the operations (a run that tested nothing would pass too).
    let tested = text.split("Tested: ").nth(1).and_then(|t| t.split_whitespace().next()).and_then(|n| n.parse().ok());
    assert!(tested.is_some_and(|n: u32| n >= 10), "not every operation tested:\n{text}");
}
