//! The README's scenario reference is the built-in defaults: this test parses
//! its TOML block and compares it, field by field, with what the scenario
//! parser fills in when a table is left out, so the two cannot drift apart.
//!
//! A value the README shows as an example rather than the default says so
//! with `e.g.` in the comment on its line; the goals (and a teleprogram, if
//! the block gave one) are examples by nature. Every other field must be the default, and every default field
//! must be in the README (the downlink and orbiter tables, which say "same
//! fields", may leave out a field whose default is the uplink's).

use std::collections::BTreeMap;

use vap_config::Scenario;

fn readme_block() -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let section = text.split("## Scenario reference").nth(1).expect("a \"## Scenario reference\" section");
    let start = section.find("```toml\n").expect("a ```toml block in the scenario reference") + 8;
    let end = section[start..].find("```").expect("the end of the block") + start;
    section[start..end].to_string()
}

/// Every leaf of a TOML table as `a.b.c` -> value (integers as floats: `1` and `1.0` say the same).
fn leaves(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, toml::Value>) {
    for (k, v) in t {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            toml::Value::Table(inner) => leaves(&key, inner, out),
            toml::Value::Integer(i) => {
                out.insert(key, toml::Value::Float(*i as f64));
            }
            other => {
                out.insert(key, other.clone());
            }
        }
    }
}

/// The keys whose line in the block says `e.g.` (the table they are in tracked by `[headers]`).
fn example_keys(block: &str) -> Vec<String> {
    let mut table = String::new();
    let mut out = Vec::new();
    for line in block.lines().map(str::trim) {
        if let Some(h) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            table = h.trim_matches('[').to_string();
            continue;
        }
        let (code, comment) = line.split_once('#').unwrap_or((line, ""));
        if let Some((key, _)) = code.split_once('=')
            && comment.contains("e.g.")
        {
            let key = key.trim();
            out.push(if table.is_empty() { key.to_string() } else { format!("{table}.{key}") });
        }
    }
    out
}

#[test]
fn the_readme_scenario_reference_is_the_defaults_and_lists_every_field() {
    let block = readme_block();
    // It is a valid scenario.
    let parsed = Scenario::from_toml_str(&block, None).unwrap_or_else(|e| panic!("the README's scenario: {e}"));
    assert_eq!(parsed.name, "my-sol");

    // The built-in defaults: a scenario with nothing but a teleprogram, written out whole.
    let minimal = "[teleprogram]\nid = \"x\"\n[[teleprogram.tasks]]\ntype = \"wait\"\nduration_s = 1\n";
    let defaults_text = Scenario::from_toml_str(minimal, None).unwrap().to_toml_string();
    let defaults: toml::Table = toml::from_str(&defaults_text).unwrap();
    let readme: toml::Table = toml::from_str(&block).unwrap();
    let (mut want, mut got) = (BTreeMap::new(), BTreeMap::new());
    leaves("", &defaults, &mut want);
    leaves("", &readme, &mut got);
    let examples = example_keys(&block);
    assert!(examples.contains(&"name".to_string()) && examples.contains(&"link.downlink.contact".to_string()));
    let is_example = |k: &str| {
        k.starts_with("teleprogram")
            || k == "earth.goals"
            || examples.iter().any(|e| k == e || k.starts_with(&format!("{e}.")))
    };

    let mut problems = Vec::new();
    for (k, v) in &got {
        if is_example(k) {
            continue;
        }
        match want.get(k) {
            Some(d) if d == v => {}
            Some(d) => problems.push(format!("{k}: README says {v}, the default is {d}")),
            None => problems.push(format!("{k}: in the README, not a default field")),
        }
    }
    for (k, d) in &want {
        // The effective scenario fills in the site's seed from `seed`; the README says so in a comment.
        if is_example(k) || k == "world.site_seed" {
            continue;
        }
        // `[link.downlink]` and `[link.orbiter]` say "same fields" as `[link.uplink]`: a field
        // left out there has the uplink's default.
        let same_as_uplink =
            ["link.downlink.", "link.orbiter."].iter().find_map(|p| k.strip_prefix(p)).is_some_and(|f| {
                let up = format!("link.uplink.{f}");
                got.contains_key(&up) && want.get(&up) == Some(d)
            });
        if !got.contains_key(k) && !same_as_uplink {
            problems.push(format!("{k} = {d}: a default field missing from the README"));
        }
    }
    assert!(problems.is_empty(), "README.md's scenario reference drifted from the defaults:\n{}", problems.join("\n"));
}
