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
