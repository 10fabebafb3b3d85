//! The crates below the CLI are cut one way: within each, the modules form no cycle
//! (each `use crate::…` edge points one way); `services/vg` is the command line only (a
//! binary, no library), and the tests depend on the libraries, not on it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use vg_tests::workspace;

/// The crates whose modules are checked, by source folder.
const CRATES: [&str; 6] = [
    "services/vg/src",
    "services/eval/src",
    "services/deploy/src",
    "services/graph/src",
    "services/vision/src",
    "interfaces/src",
];

/// The `crate::name` modules each source file of `dir` refers to.
fn edges(dir: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut g = BTreeMap::new();
    for e in std::fs::read_dir(dir).expect("source folder").flatten() {
        let p = e.path();
        let Some(name) = p.file_stem().and_then(|s| s.to_str()).map(str::to_owned) else {
            continue;
        };
        if p.extension().is_none_or(|x| x != "rs") || name == "main" || name == "lib" {
            continue;
        }
        let text = std::fs::read_to_string(&p).expect("source");
        let mut to = BTreeSet::new();
        for piece in text.split("crate::").skip(1) {
            let m: String = piece
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if !m.is_empty() && m != name && m != "error" {
                to.insert(m);
            }
        }
        g.insert(name, to);
    }
    g
}

/// Panics naming the first cycle of `g`.
fn assert_acyclic(g: &BTreeMap<String, BTreeSet<String>>, what: &str) {
    // Depth-first search with the path on a stack: a module met again on the path is a
    // cycle.
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
        what: &str,
    ) {
        if let Some(at) = path.iter().position(|p| p == n) {
            panic!("module cycle in {what}: {} → {n}", path[at..].join(" → "));
        }
        if !done.insert(n.to_owned()) {
            return;
        }
        path.push(n.to_owned());
        for m in g.get(n).into_iter().flatten() {
            visit(m, g, path, done, what);
        }
        path.pop();
    }
    let mut done = BTreeSet::new();
    for n in g.keys() {
        visit(n, g, &mut Vec::new(), &mut done, what);
    }
}

#[test]
fn no_crate_has_a_module_cycle() {
    for c in CRATES {
        let g = edges(&workspace().join(c));
        assert!(g.len() >= 3, "{c}: {} modules found", g.len());
        assert_acyclic(&g, c);
    }
}

#[test]
fn the_cycle_check_finds_a_cycle() {
    let g: BTreeMap<String, BTreeSet<String>> =
        [("a", vec!["b"]), ("b", vec!["c"]), ("c", vec!["a"])]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v.into_iter().map(str::to_owned).collect()))
            .collect();
    let r = std::panic::catch_unwind(|| assert_acyclic(&g, "test"));
    assert!(r.is_err());
}

#[test]
fn the_front_door_is_the_command_line_only() {
    let root = workspace();
    assert!(
        !root.join("services/vg/src/lib.rs").exists(),
        "services/vg has a library"
    );
    let manifest = std::fs::read_to_string(root.join("services/vg/Cargo.toml")).expect("manifest");
    assert!(
        !manifest.contains("[lib]"),
        "services/vg declares a library"
    );
    // Every other crate's manifest: none depends on the CLI.
    for m in [
        "tests/Cargo.toml",
        "services/eval/Cargo.toml",
        "services/deploy/Cargo.toml",
        "interfaces/record/Cargo.toml",
    ] {
        let text = std::fs::read_to_string(root.join(m)).expect("manifest");
        assert!(
            !text
                .lines()
                .any(|l| l.trim_start().starts_with("vg.workspace")
                    || l.trim_start().starts_with("vg =")),
            "{m} depends on the vg command"
        );
    }
}

#[test]
fn the_harness_has_no_bus_and_no_plotting() {
    let root = workspace();
    let manifest =
        std::fs::read_to_string(root.join("services/eval/Cargo.toml")).expect("manifest");
    for dep in ["iceoryx2", "plotters"] {
        assert!(!manifest.contains(dep), "vg-eval depends on {dep}");
    }
    for e in std::fs::read_dir(root.join("services/eval/src"))
        .expect("src")
        .flatten()
    {
        let text = std::fs::read_to_string(e.path()).expect("source");
        for used in ["vg_node::bus", "plotters::"] {
            assert!(!text.contains(used), "{} uses {used}", e.path().display());
        }
    }
}
