//! Architecture invariants of the rover crate, checked on its sources and its
//! dependency tree (this test links nothing of the rover: it reads files and
//! asks cargo).
//!
//! - The rover never depends on the simulator: no `vap-terrain`, no
//!   `orbiter-sim` anywhere in its dependency tree (normal, build or dev).
//! - The rover subscribes only through `rover::subscribe`, to the declared
//!   `SUBSCRIPTIONS` (whose keys a unit test checks against `vap/mars/eval/**`),
//!   and its code never names an evaluation key.

use std::path::{Path, PathBuf};
use std::process::Command;

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sources(dir: &Path, out: &mut Vec<(PathBuf, String)>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path).unwrap();
            out.push((path, text));
        }
    }
}

#[test]
fn the_rover_does_not_depend_on_the_simulator() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(manifest_dir())
        .args(["tree", "-p", "rover", "--edges", "normal,build,dev", "--prefix", "none", "--offline"])
        .output()
        .expect("running cargo tree");
    assert!(out.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8_lossy(&out.stdout);
    let names: Vec<&str> = tree.lines().filter_map(|l| l.split_whitespace().next()).collect();
    assert!(names.contains(&"rover") && names.contains(&"vap-protocol"), "unexpected cargo tree output:\n{tree}");
    for forbidden in ["vap-terrain", "orbiter-sim"] {
        assert!(!names.contains(&forbidden), "the rover depends on {forbidden}:\n{tree}");
    }
}

#[test]
fn the_rover_subscribes_only_through_its_declared_list_and_never_names_the_truth() {
    let mut files = Vec::new();
    sources(&manifest_dir().join("src"), &mut files);
    assert!(files.len() >= 3, "no sources found");
    let mut subscribe_calls = 0;
    for (path, text) in &files {
        for needle in [
            "declare_subscriber",
            "RawInbox",
            "wait_for(",
            "EVAL_",
            "MARS_EVAL",
            "vap/mars/eval",
            "TruthPose",
            "TruthSite",
        ] {
            // The lib's own unit test names the eval keys to check against them: allow it there only.
            // Comments may name them (the invariant is documented); code may not.
            let before_tests = text.split("#[cfg(test)]").next().unwrap_or(text);
            let code: String =
                before_tests.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n");
            assert!(!code.contains(needle), "{} uses {needle:?}", path.display());
        }
        subscribe_calls += text.matches("Inbox::subscribe(").count();
    }
    assert_eq!(subscribe_calls, 1, "Inbox::subscribe must be called only inside rover::subscribe");
}
