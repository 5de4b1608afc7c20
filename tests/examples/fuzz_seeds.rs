//! Writes the seed corpora of the cargo-fuzz targets (`fuzz/`) from the
//! project's own writers: `cargo run -p vap-tests --example fuzz_seeds -- fuzz/seeds`.
//! One folder per target; the seeds are small valid files, regenerated on every
//! run of `fuzz/run.sh` so that they follow the protocol version and the formats.

use std::path::{Path, PathBuf};

use anyhow::Context;

#[path = "../tests/samples.rs"]
mod samples;

fn write(root: &Path, target: &str, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = root.join(target);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn main() -> anyhow::Result<()> {
    let root: PathBuf = std::env::args_os().nth(1).context("usage: fuzz_seeds OUT_DIR")?.into();
    for (name, bytes) in samples::envelopes() {
        write(&root, "envelope", name, &bytes)?;
    }
    write(&root, "teleprogram_toml", "sample.toml", samples::teleprogram_toml().as_bytes())?;
    write(&root, "scenario_toml", "default.toml", samples::default_scenario_toml().as_bytes())?;
    // The embedded file itself too, comments and all.
    write(&root, "scenario_toml", "embedded.toml", vap_config::scenario::DEFAULT_SCENARIO.as_bytes())?;
    write(&root, "camera_json", "camera.json", samples::camera_json().as_bytes())?;
    write(&root, "dem_geotiff", "dem.tif", &samples::dem_tiff())?;
    write(&root, "pfm", "map.pfm", &samples::pfm())?;
    write(&root, "gray_image", "grey.png", &samples::png())?;
    write(&root, "records", "mission.mcap", &samples::recording())?;
    let (link, earth) = samples::records_jsonl();
    write(&root, "records", "link-records.jsonl", link.as_bytes())?;
    write(&root, "records", "earth-records.jsonl", earth.as_bytes())?;
    write(&root, "records", "truth-track.csv", samples::truth_track().as_bytes())?;
    println!("seed corpora written under {}", root.display());
    Ok(())
}
