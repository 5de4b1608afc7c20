//! The dependency invariants of ARCHITECTURE.md, checked on the whole workspace.
//!
//! Every bullet of its "## Invariants" section that speaks of depending (the word
//! "depend" anywhere in it) must be a rule this test can read, of one of the forms
//!
//! ```text
//! - `a`, `b` and `c` never depend on `x` or `y`<anything but another such rule>
//! - `a` (a comment) never depends on `x`, `y` or `z`<...>
//! - `a` never depends on a crate of the workspace<...>
//! ```
//!
//! (crate names in backticks); a bullet it cannot read fails the test, so a rule is never
//! skipped silently, and so does a forbidden crate that is nowhere in the workspace's
//! dependency graph (a misspelt rule would otherwise hold trivially).
//!
//! A crate's dependencies are what `cargo build -p CRATE` compiles for it: its normal and
//! build dependencies (never dev), transitively, with the crate's default features and
//! the features each dependency asks of the next, on every target platform. The features
//! are resolved here from `cargo metadata`'s packages, because its own resolve unifies
//! the features of the whole workspace (it turns on `vap-clock`'s optional `tokio`
//! feature, which the processes ask for): "`vap-clock` never depends on `tokio`" means
//! with its default features, as the ARCHITECTURE line says. A violation names the crate,
//! the forbidden dependency and the path through which it came.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use cargo_metadata::{DependencyKind, Metadata, MetadataCommand};

/// What a rule forbids.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Forbidden {
    /// These crates.
    Crates(Vec<String>),
    /// Every other crate of the workspace.
    Workspace,
}

/// One "never depends on" rule.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Rule {
    /// The bullet, as written.
    line: String,
    subjects: Vec<String>,
    forbidden: Forbidden,
}

/// The bullets of the "## Invariants" section (a bullet's wrapped lines joined).
fn invariant_bullets(markdown: &str) -> Result<Vec<String>, String> {
    let mut lines = markdown.lines().skip_while(|l| l.trim_end() != "## Invariants");
    if lines.next().is_none() {
        return Err("no \"## Invariants\" section".into());
    }
    let mut bullets: Vec<String> = Vec::new();
    let mut prose = Vec::new();
    for line in lines.take_while(|l| !l.starts_with("## ")) {
        if let Some(b) = line.strip_prefix("- ") {
            bullets.push(b.trim().to_string());
        } else if line.trim().is_empty() {
            continue;
        } else if line.starts_with(' ') && !bullets.is_empty() {
            let last = bullets.last_mut().expect("a bullet");
            last.push(' ');
            last.push_str(line.trim());
        } else {
            prose.push(line.trim().to_string());
        }
    }
    // A rule outside a bullet would not be checked: refuse it.
    if let Some(p) = prose.iter().find(|p| p.to_lowercase().contains("depend")) {
        return Err(format!("a line outside the bullets speaks of depending: {p:?}"));
    }
    Ok(bullets)
}

/// A list of backticked crate names at the start of `s` (`a`, `a` or `b`, `a`, `b` and
/// `c`, ...), and what follows it.
fn crate_list(s: &str) -> Option<(Vec<String>, &str)> {
    let mut names = Vec::new();
    let mut rest = s;
    loop {
        let inner = rest.strip_prefix('`')?;
        let (name, after) = inner.split_once('`')?;
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return None;
        }
        names.push(name.to_string());
        rest = after;
        match [", and `", ", or `", ", `", " and `", " or `"].iter().find(|sep| rest.starts_with(**sep)) {
            Some(sep) => rest = &rest[sep.len() - 1..],
            None => return Some((names, rest)),
        }
    }
}

/// Reads one bullet: `Ok(None)` if it does not speak of depending, the rule if it is one,
/// an error naming the bullet otherwise.
fn parse_rule(bullet: &str) -> Result<Option<Rule>, String> {
    if !bullet.to_lowercase().contains("depend") {
        return Ok(None);
    }
    let unreadable = |why: &str| Err(format!("cannot read this invariant as a dependency rule ({why}): {bullet:?}"));
    let Some((subjects_text, rest)) = bullet.split_once(" never depend") else {
        return unreadable("no \"never depends on\"");
    };
    let Some(objects_text) = rest.strip_prefix("s on ").or_else(|| rest.strip_prefix(" on ")) else {
        return unreadable("\"never depend\" not followed by \"on\"");
    };
    let Some((subjects, after)) = crate_list(subjects_text) else {
        return unreadable("the subjects are not a list of `crate` names");
    };
    let after = after.trim();
    if !(after.is_empty() || (after.starts_with('(') && after.ends_with(')'))) {
        return unreadable("something other than a parenthesis between the subjects and \"never\"");
    }
    let (forbidden, tail) = if let Some(tail) = objects_text.strip_prefix("a crate of the workspace") {
        (Forbidden::Workspace, tail)
    } else {
        match crate_list(objects_text) {
            Some((names, tail)) => (Forbidden::Crates(names), tail),
            None => return unreadable("the forbidden dependencies are not a list of `crate` names"),
        }
    };
    if tail.contains("never depend") || tail.contains("depends on") {
        return unreadable("more than one rule in a bullet");
    }
    Ok(Some(Rule { line: bullet.to_string(), subjects, forbidden }))
}

/// Every dependency rule of the "## Invariants" section; an error if a bullet that speaks
/// of depending cannot be read, or if there is none.
fn parse_invariants(markdown: &str) -> Result<Vec<Rule>, String> {
    let mut rules = Vec::new();
    for b in invariant_bullets(markdown)? {
        rules.extend(parse_rule(&b)?);
    }
    if rules.is_empty() {
        return Err("the \"## Invariants\" section states no dependency rule".into());
    }
    Ok(rules)
}

/// A dependency as declared, resolved to one package.
#[derive(Debug, Clone)]
struct Dep {
    /// The key naming it in the declaring package's features (its rename, or its name).
    key: String,
    /// The resolved package (an id of [`Graph::packages`]).
    pkg: String,
    optional: bool,
    default_features: bool,
    features: Vec<String>,
}

#[derive(Debug, Clone)]
struct Package {
    name: String,
    version: String,
    features: BTreeMap<String, Vec<String>>,
    /// Normal and build dependencies only.
    deps: Vec<Dep>,
}

/// The workspace's dependency graph, with every optional dependency any build of the
/// workspace turns on (which features are on is decided per crate by [`closure`]).
#[derive(Debug, Clone, Default)]
struct Graph {
    packages: BTreeMap<String, Package>,
    /// Workspace member name -> package id.
    members: BTreeMap<String, String>,
}

impl Graph {
    fn from_metadata(m: &Metadata) -> Result<Graph, String> {
        let resolve = m.resolve.as_ref().ok_or("cargo metadata gave no resolve")?;
        let by_id: BTreeMap<&str, &cargo_metadata::Package> =
            m.packages.iter().map(|p| (p.id.repr.as_str(), p)).collect();
        let mut g = Graph::default();
        for node in &resolve.nodes {
            let p = by_id.get(node.id.repr.as_str()).ok_or_else(|| format!("no package {}", node.id))?;
            let mut deps = Vec::new();
            for d in p.dependencies.iter().filter(|d| matches!(d.kind, DependencyKind::Normal | DependencyKind::Build))
            {
                // The resolved packages of that name and kind (an optional dependency no
                // build of the workspace turns on has none: no build of a crate can either).
                let candidates: Vec<&cargo_metadata::Package> = node
                    .deps
                    .iter()
                    .filter(|nd| nd.dep_kinds.iter().any(|k| k.kind == d.kind))
                    .filter_map(|nd| by_id.get(nd.pkg.repr.as_str()).copied())
                    .filter(|c| *c.name == d.name && d.req.matches(&c.version))
                    .collect();
                let resolved: BTreeSet<&str> = candidates.iter().map(|c| c.id.repr.as_str()).collect();
                if resolved.len() > 1 {
                    return Err(format!(
                        "{}: dependency {} resolves to several packages: {resolved:?}",
                        p.name, d.name
                    ));
                }
                if let Some(id) = resolved.first() {
                    deps.push(Dep {
                        key: d.rename.clone().unwrap_or_else(|| d.name.clone()),
                        pkg: id.to_string(),
                        optional: d.optional,
                        default_features: d.uses_default_features,
                        features: d.features.clone(),
                    });
                }
            }
            let (name, version) = (p.name.to_string(), p.version.to_string());
            g.packages.insert(node.id.repr.clone(), Package { name, version, features: p.features.clone(), deps });
        }
        for id in &m.workspace_members {
            let p = by_id.get(id.repr.as_str()).ok_or_else(|| format!("no package {id}"))?;
            g.members.insert(p.name.to_string(), id.repr.clone());
        }
        Ok(g)
    }

    fn name(&self, id: &str) -> &str {
        &self.packages[id].name
    }
}

/// The features of `pkg` that `requested` turns on, through its features table, and
/// what they ask of its dependencies: (features, optional dependency keys turned on,
/// features asked of each dependency key, features asked only if that dependency is on).
#[allow(clippy::type_complexity)]
fn expand_features(
    pkg: &Package,
    requested: &BTreeSet<String>,
) -> (BTreeSet<String>, BTreeSet<String>, BTreeMap<String, BTreeSet<String>>, BTreeMap<String, BTreeSet<String>>) {
    let optional: BTreeSet<&str> = pkg.deps.iter().filter(|d| d.optional).map(|d| d.key.as_str()).collect();
    let (mut on, mut deps_on) = (BTreeSet::new(), BTreeSet::new());
    let (mut asked, mut weak) =
        (BTreeMap::<String, BTreeSet<String>>::new(), BTreeMap::<String, BTreeSet<String>>::new());
    let mut todo: Vec<String> = requested.iter().cloned().collect();
    while let Some(f) = todo.pop() {
        if let Some(dep) = f.strip_prefix("dep:") {
            deps_on.insert(dep.to_string());
        } else if let Some((dep, feat)) = f.split_once("?/") {
            weak.entry(dep.to_string()).or_default().insert(feat.to_string());
        } else if let Some((dep, feat)) = f.split_once('/') {
            asked.entry(dep.to_string()).or_default().insert(feat.to_string());
            if optional.contains(dep) {
                deps_on.insert(dep.to_string());
                todo.push(dep.to_string());
            }
        } else if on.insert(f.clone()) {
            match pkg.features.get(&f) {
                Some(items) => todo.extend(items.iter().cloned()),
                // An optional dependency's implicit feature.
                None if optional.contains(f.as_str()) => {
                    deps_on.insert(f);
                }
                None => {}
            }
        }
    }
    (on, deps_on, asked, weak)
}

/// Every package `root` is built with (normal and build dependencies, transitively,
/// `root` with its default features), each with the package through which it was first
/// reached (`None` for the root).
fn closure(g: &Graph, root: &str) -> BTreeMap<String, Option<String>> {
    let mut reached: BTreeMap<String, Option<String>> = BTreeMap::from([(root.to_string(), None)]);
    let mut requested: BTreeMap<String, BTreeSet<String>> =
        BTreeMap::from([(root.to_string(), BTreeSet::from(["default".to_string()]))]);
    // Features only grow, packages are only added: iterate to the fixed point.
    loop {
        let mut changed = false;
        let ids: Vec<String> = reached.keys().cloned().collect();
        for id in ids {
            let pkg = &g.packages[&id];
            let (_, deps_on, asked, weak) = expand_features(pkg, &requested[&id]);
            for d in pkg.deps.iter().filter(|d| !d.optional || deps_on.contains(&d.key)) {
                let mut want: BTreeSet<String> = d.features.iter().cloned().collect();
                if d.default_features {
                    want.insert("default".into());
                }
                want.extend(asked.get(&d.key).into_iter().flatten().cloned());
                want.extend(weak.get(&d.key).into_iter().flatten().cloned());
                if !reached.contains_key(&d.pkg) {
                    reached.insert(d.pkg.clone(), Some(id.clone()));
                    changed = true;
                }
                let have = requested.entry(d.pkg.clone()).or_default();
                for f in want {
                    changed |= have.insert(f);
                }
            }
        }
        if !changed {
            return reached;
        }
    }
}

/// The path from the root of `reached` to `id`, as names.
fn path_to(g: &Graph, reached: &BTreeMap<String, Option<String>>, id: &str) -> String {
    let mut path = vec![g.name(id).to_string()];
    let mut at = id;
    while let Some(Some(parent)) = reached.get(at) {
        path.push(g.name(parent).to_string());
        at = parent;
    }
    path.reverse();
    path.join(" -> ")
}

/// Every violation of `rules` in `g`, each named with its path; an error if a rule names
/// a subject that is not a workspace crate or a forbidden crate that is nowhere in `g`.
fn violations(g: &Graph, rules: &[Rule]) -> Result<Vec<String>, String> {
    let all_names: BTreeSet<&str> = g.packages.values().map(|p| p.name.as_str()).collect();
    let mut out = Vec::new();
    for rule in rules {
        let forbidden: BTreeSet<&str> = match &rule.forbidden {
            Forbidden::Workspace => g.members.keys().map(String::as_str).collect(),
            Forbidden::Crates(names) => {
                if let Some(n) = names.iter().find(|n| !all_names.contains(n.as_str())) {
                    return Err(format!(
                        "`{n}` is nowhere in the workspace's dependency graph (a misspelt rule?): {:?}",
                        rule.line
                    ));
                }
                names.iter().map(String::as_str).collect()
            }
        };
        for subject in &rule.subjects {
            let root = g
                .members
                .get(subject)
                .ok_or_else(|| format!("`{subject}` is not a workspace crate: {:?}", rule.line))?;
            let reached = closure(g, root);
            for id in reached.keys().filter(|id| *id != root && forbidden.contains(g.name(id))) {
                out.push(format!("`{subject}` depends on `{}` through {}", g.name(id), path_to(g, &reached, id)));
            }
        }
    }
    Ok(out)
}

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn workspace_graph() -> Graph {
    let mut cmd = MetadataCommand::new();
    cmd.manifest_path(workspace_root().join("Cargo.toml"));
    if let Some(cargo) = std::env::var_os("CARGO") {
        cmd.cargo_path(cargo);
    }
    let m = cmd.exec().unwrap_or_else(|e| panic!("cargo metadata: {e}"));
    Graph::from_metadata(&m).unwrap_or_else(|e| panic!("reading cargo metadata: {e}"))
}

#[test]
fn the_workspace_keeps_the_dependency_invariants_of_architecture_md() {
    let path = workspace_root().join("ARCHITECTURE.md");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let rules = parse_invariants(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let g = workspace_graph();
    let bad = violations(&g, &rules).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bad.is_empty(), "ARCHITECTURE.md invariants broken:\n{}", bad.join("\n"));
    let checked: Vec<String> =
        rules.iter().map(|r| format!("{:?} never depend on {:?}", r.subjects, r.forbidden)).collect();
    println!("checked {} rules:\n{}", rules.len(), checked.join("\n"));
}

/// The rules read from ARCHITECTURE.md are the ones it states.
#[test]
fn architecture_md_states_the_rules_it_means() {
    let text = std::fs::read_to_string(workspace_root().join("ARCHITECTURE.md")).unwrap();
    let rules = parse_invariants(&text).unwrap();
    let forbids = |subject: &str, dep: &str| {
        rules.iter().any(|r| {
            r.subjects.iter().any(|s| s == subject)
                && match &r.forbidden {
                    Forbidden::Crates(c) => c.iter().any(|c| c == dep),
                    Forbidden::Workspace => true,
                }
        })
    };
    for lib in
        ["vap-vision", "vap-geometry", "vap-terrain", "vap-dem", "vap-clock", "vap-protocol", "vap-config", "vap"]
    {
        assert!(forbids(lib, "zenoh") && forbids(lib, "tokio"), "{lib}: {rules:#?}");
    }
    assert!(forbids("rover", "vap-terrain") && forbids("rover", "orbiter-sim"), "{rules:#?}");
    assert!(rules.iter().any(|r| r.subjects == ["vap-dem"] && r.forbidden == Forbidden::Workspace), "{rules:#?}");
}

/// Closure and features agree with cargo's own resolver (`cargo tree`) on the
/// crates the rules name, so the check sees what a build compiles.
#[test]
fn the_closures_are_what_cargo_tree_reports() {
    let g = workspace_graph();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    for subject in ["vap-clock", "vap", "rover", "vap-dem", "vap-vision"] {
        let out = std::process::Command::new(&cargo)
            .current_dir(workspace_root())
            .args(["tree", "-p", subject, "-e", "normal,build", "--target", "all", "--prefix", "none", "-f", "{p}"])
            .output()
            .expect("running cargo tree");
        assert!(out.status.success(), "cargo tree: {}", String::from_utf8_lossy(&out.stderr));
        let tree: BTreeSet<String> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| {
                let mut w = l.split_whitespace();
                Some(format!("{} {}", w.next()?, w.next()?))
            })
            .collect();
        let ours: BTreeSet<String> = closure(&g, &g.members[subject])
            .keys()
            .map(|id| format!("{} v{}", g.packages[id].name, g.packages[id].version))
            .collect();
        assert_eq!(ours, tree, "{subject}: closure differs from cargo tree");
    }
}

// --- The checker on made-up inputs: it catches what it must. ---

fn pkg(name: &str, features: &[(&str, &[&str])], deps: Vec<Dep>) -> Package {
    let features = features.iter().map(|(f, v)| (f.to_string(), v.iter().map(|s| s.to_string()).collect())).collect();
    Package { name: name.into(), version: "1.0.0".into(), features, deps }
}

fn dep(name: &str, optional: bool, features: &[&str]) -> Dep {
    Dep {
        key: name.into(),
        pkg: name.into(),
        optional,
        default_features: true,
        features: features.iter().map(|s| s.to_string()).collect(),
    }
}

/// `app` -> `lib` -> `clock`, whose `tokio` dependency is behind its `tokio` feature.
fn fake_graph(lib_asks_for_tokio: bool, clock_default: &[&str]) -> Graph {
    let lib_feats: &[&str] = if lib_asks_for_tokio { &["tokio"] } else { &[] };
    let mut g = Graph::default();
    for p in [
        pkg("app", &[], vec![dep("lib", false, &[])]),
        pkg("lib", &[], vec![dep("clock", false, lib_feats), dep("serde", false, &[])]),
        pkg("clock", &[("default", clock_default), ("tokio", &["dep:tokio"])], vec![dep("tokio", true, &[])]),
        pkg("tokio", &[], vec![]),
        pkg("serde", &[], vec![]),
    ] {
        g.packages.insert(p.name.clone(), p);
    }
    for m in ["app", "lib", "clock"] {
        g.members.insert(m.into(), m.into());
    }
    g
}

fn rules(bullets: &str) -> Vec<Rule> {
    parse_invariants(&format!("# A\n\n## Invariants\n\n{bullets}\n## Next\n- `x` depends on everything\n")).unwrap()
}

#[test]
fn a_violation_is_caught_with_its_path() {
    let r = rules("- `app` never depends on `tokio` or `zenoh-like`: a comment.\n");
    let g = fake_graph(true, &[]);
    let e = violations(&g, &r).unwrap_err();
    assert!(e.contains("`zenoh-like` is nowhere"), "{e}");
    let r = rules("- `app` and `lib` never depend on `tokio` (a comment).\n");
    let v = violations(&g, &r).unwrap();
    assert_eq!(
        v,
        [
            "`app` depends on `tokio` through app -> lib -> clock -> tokio",
            "`lib` depends on `tokio` through lib -> clock -> tokio"
        ]
    );
}

#[test]
fn optional_dependencies_count_only_when_a_feature_turns_them_on() {
    let r = rules("- `clock`, `lib` and `app` never depend on `tokio`.\n");
    // Off by default and asked by nobody: no violation.
    assert_eq!(violations(&fake_graph(false, &[]), &r).unwrap(), Vec::<String>::new());
    // On by default: every crate above it depends on it.
    assert_eq!(violations(&fake_graph(false, &["tokio"]), &r).unwrap().len(), 3);
    // Asked by `lib`: `lib` and `app` depend on it, `clock` alone does not.
    let v = violations(&fake_graph(true, &[]), &r).unwrap();
    assert_eq!(v.len(), 2, "{v:?}");
    assert!(v.iter().all(|l| !l.starts_with("`clock`")), "{v:?}");
    // The same through the `clock/tokio` and implicit-feature forms.
    let mut g = fake_graph(false, &[]);
    g.packages.get_mut("lib").unwrap().features.insert("default".into(), vec!["clock/tokio".into()]);
    assert_eq!(violations(&g, &r).unwrap().len(), 2);
    let mut g = fake_graph(false, &["tokio"]);
    g.packages.get_mut("clock").unwrap().features.remove("tokio");
    assert_eq!(violations(&g, &r).unwrap().len(), 3, "implicit feature of an optional dependency");
}

#[test]
fn a_workspace_rule_forbids_every_other_member() {
    let r = rules("- `lib` never depends on a crate of the workspace: it is shared.\n");
    assert_eq!(violations(&fake_graph(false, &[]), &r).unwrap(), ["`lib` depends on `clock` through lib -> clock"]);
    let r = rules("- `clock` never depends on a crate of the workspace.\n");
    assert!(violations(&fake_graph(false, &[]), &r).unwrap().is_empty());
}

#[test]
fn lists_and_comments_parse() {
    let r = parse_rule(
        "`a`, `b-c`, `d_e` and `f` (the tools, `g` aside) never depend on `x`, `y`, or `z`, and never do more.",
    )
    .unwrap()
    .unwrap();
    assert_eq!(r.subjects, ["a", "b-c", "d_e", "f"]);
    assert_eq!(r.forbidden, Forbidden::Crates(vec!["x".into(), "y".into(), "z".into()]));
    assert_eq!(parse_rule("Only `vap-clock` reads the wall clock.").unwrap(), None);
    let wrapped = "## Invariants\n- `a` never depends\n  on `b`.\n- Seeded runs are deterministic.\n";
    assert_eq!(parse_invariants(wrapped).unwrap()[0].forbidden, Forbidden::Crates(vec!["b".into()]));
}

#[test]
fn a_dependency_claim_that_cannot_be_read_fails() {
    for bad in [
        "`vap-dem` depends on nothing of the project.",
        "`a` never depends on zenoh.",
        "The tools never depend on `zenoh`.",
        "`a` never depends on `b`, and `c` never depends on `d`.",
        "`a` must not depend on `b`.",
        "`a` is small and never depends on `b`.",
    ] {
        let e = parse_rule(bad).unwrap_err();
        assert!(e.contains(bad), "{e}");
    }
    let e =
        parse_invariants("## Invariants\n\nNothing here depends on `b`.\n- `a` never depends on `b`.\n").unwrap_err();
    assert!(e.contains("outside the bullets"), "{e}");
    assert!(
        parse_invariants("## Invariants\n- Seeded runs are deterministic.\n")
            .unwrap_err()
            .contains("no dependency rule")
    );
    assert!(parse_invariants("# Nothing\n").unwrap_err().contains("no \"## Invariants\""));
}
