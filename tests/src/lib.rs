//! Helpers for the end-to-end tests: the segment binaries and scenarios.

use std::path::PathBuf;
use std::sync::OnceLock;

/// The folder holding the segment binaries, built once per test run with the
/// same cargo and profile that built the tests.
pub fn bin_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // target/<profile>/deps/<test exe> -> target/<profile>
        let exe = std::env::current_exe().expect("test executable path");
        let dir = exe.parent().and_then(|d| d.parent()).expect("target profile folder").to_path_buf();
        let release = dir.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut cmd = vap::simulate::segments_build_command(&cargo, release);
        if let Some(target) = dir.parent() {
            cmd.env("CARGO_TARGET_DIR", target);
        }
        let status = cmd.status().expect("running cargo build for the segment binaries");
        assert!(status.success(), "building the segment binaries failed");
        dir
    })
    .clone()
}

/// A scratch folder for one test run.
pub fn scratch(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("vap-{name}-")).tempdir().expect("temp dir")
}

/// The Python interpreter of a venv under the target folder with the `mcap`
/// reader from PyPI, made on first use (a clean clone makes it itself), or
/// why it cannot be had (no `python3 -m venv`, or pip cannot reach PyPI).
pub fn python_with_mcap() -> Result<PathBuf, String> {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let target = bin_dir().parent().map(std::path::Path::to_path_buf).ok_or("no target folder")?;
            let venv = target.join("py-mcap");
            let python = venv.join("bin").join("python");
            let has_mcap = |py: &std::path::Path| {
                std::process::Command::new(py)
                    .args(["-c", "import mcap.reader"])
                    .stderr(std::process::Stdio::null())
                    .status()
                    .is_ok_and(|s| s.success())
            };
            if has_mcap(&python) {
                return Ok(python);
            }
            // Made aside and moved in whole, so that a half-made venv is never used.
            let tmp = target.join(format!("py-mcap.tmp-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&tmp);
            let run = |cmd: &mut std::process::Command, what: &str| -> Result<(), String> {
                let out = cmd.output().map_err(|e| format!("{what}: {e}"))?;
                if out.status.success() {
                    Ok(())
                } else {
                    Err(format!("{what} failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim()))
                }
            };
            run(std::process::Command::new("python3").args(["-m", "venv"]).arg(&tmp), "python3 -m venv")?;
            run(
                std::process::Command::new(tmp.join("bin").join("python")).args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                    "--timeout",
                    "30",
                    "--retries",
                    "2",
                    "mcap>=1.1,<2",
                ]),
                "pip install mcap",
            )?;
            if std::fs::rename(&tmp, &venv).is_err() {
                // Another test process made it first.
                let _ = std::fs::remove_dir_all(&tmp);
            }
            if has_mcap(&python) { Ok(python) } else { Err(format!("{} cannot import mcap", python.display())) }
        })
        .clone()
}
