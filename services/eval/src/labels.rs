//! Names of places: `DIR/labels.json` beside a graph, `{"labels": {"charger": 12}}`, so
//! that `vg navigate --to charger` means node 12. `vg graph label DIR NODE NAME` writes
//! it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::{Deserialize, Serialize};
use vg_graph::ViewGraph;

use crate::harness::RING;
use vg_node::process::input;

/// The file's name in a run folder.
pub const FILE: &str = "labels.json";

/// The names of a graph's places.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Labels {
    /// Name → node id.
    pub labels: BTreeMap<String, u64>,
}

/// The graph of a run folder as far as it is committed — graph.bin, then the journal —
/// so that a folder a deployment is still writing (`vg launch`) can be read too.
pub fn committed_graph(dir: &Path) -> Result<ViewGraph> {
    let (file, journal) = (dir.join("graph.bin"), dir.join("graph.journal"));
    if !file.exists() && !journal.exists() {
        return Err(input(format!(
            "{}: no graph.bin or graph.journal (is it the --out folder of a run?)",
            dir.display()
        )));
    }
    ViewGraph::read_committed(&file, &journal, RING).map_err(|e| input(e.to_string()))
}

fn path(dir: &Path) -> PathBuf {
    dir.join(FILE)
}

/// The labels of `dir` (none if it has no labels.json).
pub fn load(dir: &Path) -> Result<Labels> {
    let p = path(dir);
    match std::fs::read_to_string(&p) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| input(format!("{}: {e}", p.display()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Labels::default()),
        Err(e) => Err(input(format!("{}: cannot read: {e}", p.display()))),
    }
}

/// Checks a place name: not empty, not all digits (that would read as a node id), no
/// control characters.
pub fn check_name(name: &str) -> Result<()> {
    if name.trim().is_empty() {
        return Err(input("a place name cannot be empty"));
    }
    if name.chars().all(|c| c.is_ascii_digit()) {
        return Err(input(format!(
            "place name {name:?} would read as a node id: use a name with a letter in it"
        )));
    }
    if name.chars().any(char::is_control) {
        return Err(input(format!("place name {name:?} has control characters")));
    }
    Ok(())
}

/// Names node `node` of the graph in `dir` `name` (replacing what the name meant
/// before), written atomically.
pub fn label(dir: &Path, node: u64, name: &str) -> Result<Labels> {
    check_name(name)?;
    let graph = committed_graph(dir)?;
    if graph.node(node).is_none() {
        return Err(input(format!(
            "the graph in {} has no node {node} (it has 0…{})",
            dir.display(),
            graph.node_count().saturating_sub(1)
        )));
    }
    let mut labels = load(dir)?;
    labels.labels.insert(name.to_owned(), node);
    let p = path(dir);
    let tmp = dir.join(format!(".{FILE}.tmp"));
    let text = serde_json::to_string_pretty(&labels)? + "\n";
    let write = || -> std::io::Result<()> {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &p)
    };
    write().map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
    Ok(labels)
}

/// The node a goal names: a node id, or a label of `labels`.
pub fn resolve(labels: &Labels, goal: &str) -> Result<u64> {
    if let Ok(id) = goal.parse::<u64>() {
        return Ok(id);
    }
    labels.labels.get(goal).copied().ok_or_else(|| {
        let known: Vec<&str> = labels.labels.keys().map(String::as_str).collect();
        input(if known.is_empty() {
            format!("no place is named {goal:?} (name one with vg graph label DIR NODE NAME)")
        } else {
            format!(
                "no place is named {goal:?}; the names are {}",
                known.join(", ")
            )
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_and_bad_names_are_refused() {
        let mut l = Labels::default();
        l.labels.insert("charger".into(), 12);
        assert_eq!(resolve(&l, "charger").expect("name"), 12);
        assert_eq!(resolve(&l, "40").expect("id"), 40);
        let e = resolve(&l, "kitchen").expect_err("unknown");
        assert!(e.to_string().contains("charger"), "{e}");
        assert!(check_name("12").is_err());
        assert!(check_name(" ").is_err());
        assert!(check_name("door 2").is_ok());
    }
}
