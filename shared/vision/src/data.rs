//! Where the real stereo data lives, and what a real-data test does without it.
//!
//! The real pairs the tests and examples read (the Middlebury 2001 and 2003 sets, a
//! Curiosity Navcam pair) are not in the repository. They are in the folder named by the
//! environment variable [`STEREO_DATA_ENV`] (`VAP_STEREO_DATA`), by default
//! `../shared/data/stereo` beside the repository root: [`stereo_data_dir`], the one place
//! that path is computed (the default is fixed when `vap-vision` is compiled, from its
//! own source folder, so it does not depend on the directory a test or example runs in).
//!
//! A real-data test starts with [`stereo_data_or_skip`]:
//!
//! ```no_run
//! let Some(dir) = vap_vision::data::stereo_data_or_skip() else { return };
//! let left = vap_vision::io::read_gray(dir.join("tsukuba/scene1.row3.col3.ppm")).unwrap();
//! ```
//!
//! What happens when the folder is absent ([`verdict`] decides, from `CI` and whether
//! the folder exists):
//!
//! - **`CI` set to any non-empty value**: the test panics with a message naming the
//!   folder and `VAP_STEREO_DATA`. A CI run must run the real-data tests, never pass
//!   them by skipping.
//! - **Otherwise** the test returns early, so cargo counts it as passed. libtest hides
//!   what a passing test prints with `print!`/`eprint!`, so the skip is written straight
//!   to the process's standard error, which that capture does not intercept: a plain
//!   `cargo test` shows, among the test results,
//!
//!   ```text
//!   SKIPPED realdata_tests::venus_meets_the_floor: real stereo data not found at /nowhere/stereo (set VAP_STEREO_DATA to the folder); with CI set, it fails instead
//!   test realdata_tests::venus_meets_the_floor ... ok
//!   ```
//!
//! A folder that exists but lacks a file a test reads is not a skip: the read fails and
//! so does the test.

use std::ffi::OsStr;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The environment variable naming the real stereo data folder.
pub const STEREO_DATA_ENV: &str = "VAP_STEREO_DATA";

/// The environment variable that makes a missing data folder a test failure (set to any
/// non-empty value, as CI services do with `CI=true`).
pub const CI_ENV: &str = "CI";

/// The real stereo data folder: `$VAP_STEREO_DATA` when set and non-empty, otherwise
/// `../shared/data/stereo` beside the repository root. It may not exist.
pub fn stereo_data_dir() -> PathBuf {
    stereo_data_dir_from(std::env::var_os(STEREO_DATA_ENV).as_deref())
}

/// [`stereo_data_dir`] with the value of `VAP_STEREO_DATA` given.
fn stereo_data_dir_from(var: Option<&OsStr>) -> PathBuf {
    match var {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        // CARGO_MANIFEST_DIR is <root>/shared/vision.
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/stereo"),
    }
}

/// What a real-data test does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The data is there: run.
    Run,
    /// The data is absent outside CI: return early, saying so.
    Skip,
    /// The data is absent in CI: fail.
    Fail,
}

/// The decision of [`stereo_data_or_skip`], from the value of `CI` (`None` when unset)
/// and whether the data folder exists.
pub fn verdict(ci: Option<&OsStr>, present: bool) -> Verdict {
    match (present, ci.is_some_and(|v| !v.is_empty())) {
        (true, _) => Verdict::Run,
        (false, true) => Verdict::Fail,
        (false, false) => Verdict::Skip,
    }
}

/// What a skipped or failed real-data test says is missing.
fn absent_message(dir: &Path) -> String {
    format!("real stereo data not found at {} (set {STEREO_DATA_ENV} to the folder)", dir.display())
}

/// For a real-data test: the data folder, or `None` after reporting the skip where a
/// plain `cargo test` shows it; panics instead when `CI` is set (see the module doc).
///
/// # Panics
///
/// When the folder is absent and `CI` is set to a non-empty value.
pub fn stereo_data_or_skip() -> Option<PathBuf> {
    let dir = stereo_data_dir();
    match verdict(std::env::var_os(CI_ENV).as_deref(), dir.is_dir()) {
        Verdict::Run => Some(dir),
        Verdict::Fail => panic!("{CI_ENV} is set, so real-data tests must run: {}", absent_message(&dir)),
        Verdict::Skip => {
            // libtest names each test's thread after the test.
            let test = std::thread::current().name().unwrap_or("real-data test").to_string();
            tell(&format!("SKIPPED {test}: {}; with {CI_ENV} set, it fails instead\n", absent_message(&dir)));
            None
        }
    }
}

/// Writes `text` straight to the process's standard error, past libtest's capture (which
/// intercepts only the print macros), so that a passing test run shows it too (once, with
/// or without `--nocapture`).
pub(crate) fn tell(text: &str) {
    let mut err = std::io::stderr().lock();
    // Nothing to do if standard error is gone.
    let _ = err.write_all(text.as_bytes()).and_then(|()| err.flush());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn present_data_runs_whatever_ci_says() {
        for ci in [None, Some(""), Some("true"), Some("1")] {
            assert_eq!(verdict(ci.map(OsStr::new), true), Verdict::Run, "CI={ci:?}");
        }
    }

    #[test]
    fn absent_data_fails_in_ci_and_skips_elsewhere() {
        for ci in ["true", "1", "yes", "false"] {
            assert_eq!(verdict(Some(OsStr::new(ci)), false), Verdict::Fail, "CI={ci}");
        }
        assert_eq!(verdict(None, false), Verdict::Skip);
        assert_eq!(verdict(Some(OsStr::new("")), false), Verdict::Skip, "an empty CI is unset");
    }

    #[test]
    fn the_folder_comes_from_the_variable_or_beside_the_repository() {
        assert_eq!(stereo_data_dir_from(Some(OsStr::new("/data/st"))), PathBuf::from("/data/st"));
        let default = stereo_data_dir_from(None);
        assert_eq!(stereo_data_dir_from(Some(OsStr::new(""))), default);
        assert!(default.ends_with("shared/data/stereo"), "{}", default.display());
        // Beside the repository root: <root>/shared/vision/../../../shared/data/stereo.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        assert!(root.join("ARCHITECTURE.md").is_file(), "{}", root.display());
        assert_eq!(default, root.join("../shared/data/stereo"));
    }

    #[test]
    fn the_message_names_the_folder_and_the_variable() {
        let m = absent_message(Path::new("/nowhere/stereo"));
        assert!(m.contains("/nowhere/stereo") && m.contains("VAP_STEREO_DATA"), "{m}");
    }
}
