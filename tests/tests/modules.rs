//! The modules of `services/vg` form no cycle: each `use crate::…` edge points one way.

use std::collections::{BTreeMap, BTreeSet};

use vg_tests::workspace;

/// The `crate::name` modules each source of `services/vg/src` refers to.
fn edges() -> BTreeMap<String, BTreeSet<String>> {
    let dir = workspace().join("services/vg/src");
    let mut g = BTreeMap::new();
    for e in std::fs::read_dir(&dir).expect("services/vg/src").flatten() {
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

#[test]
fn the_front_door_has_no_module_cycle() {
    let g = edges();
    assert!(g.len() > 15, "{} modules found", g.len());
    // Depth-first search with the path on a stack: a module met again on the path is a
    // cycle.
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) {
        if let Some(at) = path.iter().position(|p| p == n) {
            panic!("module cycle: {} → {n}", path[at..].join(" → "));
        }
        if !done.insert(n.to_owned()) {
            return;
        }
        path.push(n.to_owned());
        for m in g.get(n).into_iter().flatten() {
            visit(m, g, path, done);
        }
        path.pop();
    }
    let mut done = BTreeSet::new();
    for n in g.keys() {
        visit(n, &g, &mut Vec::new(), &mut done);
    }
}
