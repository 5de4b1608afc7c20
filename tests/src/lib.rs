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

/// A scratch folder for one test run, removed when dropped unless the
/// environment variable `VAP_KEEP_RUNS` is set (to read the logs of a failing
/// run: the folder's path is printed).
pub fn scratch(name: &str) -> tempfile::TempDir {
    let keep = std::env::var_os("VAP_KEEP_RUNS").is_some();
    let dir =
        tempfile::Builder::new().prefix(&format!("vap-{name}-")).disable_cleanup(keep).tempdir().expect("temp dir");
    if keep {
        eprintln!("{name}: run folder kept at {}", dir.path().display());
    }
    dir
}

/// The Python interpreter of a venv under the target folder with the `mcap`
/// reader from PyPI, made on first use (a clean clone makes it itself), or
/// why it cannot be had (no `python3 -m venv`, or pip cannot reach PyPI).
pub fn python_with_mcap() -> Result<PathBuf, String> {
    python_venv("py-mcap", "mcap>=1.1,<2", "mcap.reader")
}

/// The Python interpreter of a venv under the target folder with the
/// `eclipse-zenoh` client from PyPI, of the version whose protocol is the
/// workspace's zenoh crate's (Cargo.lock), made on first use, or why it cannot be had.
pub fn python_with_zenoh() -> Result<PathBuf, String> {
    python_venv("py-zenoh", "eclipse-zenoh==1.10.2", "zenoh")
}

/// The Python interpreter of the venv `target/<name>` with `requirement` from
/// PyPI (checked by importing `module`), made on first use (aside, then moved
/// in whole, so that a half-made venv is never used), or why it cannot be had.
pub fn python_venv(name: &str, requirement: &str, module: &str) -> Result<PathBuf, String> {
    use std::collections::BTreeMap;
    use std::sync::Mutex;
    static MADE: OnceLock<Mutex<BTreeMap<String, Result<PathBuf, String>>>> = OnceLock::new();
    let mut made = MADE.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    if let Some(r) = made.get(name) {
        return r.clone();
    }
    let result = make_venv(name, requirement, module);
    made.insert(name.to_string(), result.clone());
    result
}

fn make_venv(name: &str, requirement: &str, module: &str) -> Result<PathBuf, String> {
    let target = bin_dir().parent().map(std::path::Path::to_path_buf).ok_or("no target folder")?;
    let venv = target.join(name);
    let python = venv.join("bin").join("python");
    let has = |py: &std::path::Path| {
        std::process::Command::new(py)
            .args(["-c", &format!("import {module}")])
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if has(&python) {
        return Ok(python);
    }
    let tmp = target.join(format!("{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    run_step(std::process::Command::new("python3").args(["-m", "venv"]).arg(&tmp), "python3 -m venv")?;
    run_step(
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
            requirement,
        ]),
        &format!("pip install {requirement}"),
    )?;
    if std::fs::rename(&tmp, &venv).is_err() {
        // Another test process made it first.
        let _ = std::fs::remove_dir_all(&tmp);
    }
    if has(&python) { Ok(python) } else { Err(format!("{} cannot import {module}", python.display())) }
}

/// Runs a set-up step; its standard error in the error when it fails.
fn run_step(cmd: &mut std::process::Command, what: &str) -> Result<(), String> {
    let out = cmd.output().map_err(|e| format!("{what}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{what} failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// The version of playwright-core (npm) the browser test drives Chromium with.
pub const PLAYWRIGHT_CORE: &str = "playwright-core@1.66.0";

/// Debian's Chromium and the `playwright-core` package (npm, installed on first use
/// into `target/playwright`; it downloads no browser): (chromium, the package's
/// folder), or what is missing.
pub fn chromium_and_playwright() -> Result<(PathBuf, PathBuf), String> {
    static MADE: OnceLock<Result<(PathBuf, PathBuf), String>> = OnceLock::new();
    MADE.get_or_init(|| {
        let chromium = PathBuf::from("/usr/bin/chromium");
        if !chromium.is_file() {
            return Err("Debian's Chromium is not installed (as root: apt-get install -y chromium)".into());
        }
        let target = bin_dir().parent().map(std::path::Path::to_path_buf).ok_or("no target folder")?;
        let dir = target.join("playwright");
        let package = dir.join("node_modules").join("playwright-core");
        if !package.join("package.json").is_file() {
            std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            run_step(
                std::process::Command::new("npm")
                    .args(["install", "--no-audit", "--no-fund", "--no-save", "--prefix"])
                    .arg(&dir)
                    .arg(PLAYWRIGHT_CORE)
                    .env("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1"),
                &format!("npm install {PLAYWRIGHT_CORE} (needs node and npm)"),
            )?;
        }
        Ok((chromium, package))
    })
    .clone()
}
