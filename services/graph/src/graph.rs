//! The view graph: snapshots as nodes, links (homing known to work) and non-links
//! (homing known to fail) as edges, components as sets of linked nodes.
//!
//! Saved as `graph.bin` through the codec: nodes in id order, edges in a canonical
//! order, so the same graph is always the same bytes. Changes can be journaled: each
//! one appended as a record to a journal beside the file, so that a process restarted
//! after a crash resumes with every node and link it had committed.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use petgraph::algo::dijkstra;
use petgraph::graph::{NodeIndex, UnGraph};
use petgraph::unionfind::UnionFind;
use serde::{Deserialize, Serialize};
use vg_interfaces::codec::{self, CodecError, FileKind};
use vg_vision::view::{ViewError, ViewIndex};

/// The graph file's kind: magic and format version.
pub const GRAPH_FILE: FileKind = FileKind {
    magic: *b"VGGRAPH\0",
    version: 2,
    what: "graph",
};

/// The oldest `graph.bin` version this build reads (version 1 has no snapshot rules).
const GRAPH_FILE_OLDEST: u32 = 1;

/// Which of the learner's rules took a snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum SnapshotRule {
    /// The paper's rule, decided by the threshold: no node's view within it.
    AllFar,
    /// The paper's rule, decided by the learned classifier: every node within the
    /// threshold found far by it.
    LearnedFar,
    /// Re-anchoring (an addition to the paper): the last node out of view and no node
    /// linked to it in view.
    Reanchor,
}

impl SnapshotRule {
    /// The rule's name in files and reports: `all_far`, `learned_far`, `reanchor`.
    pub fn name(self) -> &'static str {
        match self {
            SnapshotRule::AllFar => "all_far",
            SnapshotRule::LearnedFar => "learned_far",
            SnapshotRule::Reanchor => "reanchor",
        }
    }
}

/// A node: a snapshot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Id, dense from 0 in order of creation.
    pub id: u64,
    /// The snapshot ring.
    pub ring: Vec<f32>,
    /// When it was taken, s.
    pub t_s: f64,
    /// Ground-truth pose (x m, y m, heading rad) in simulation, for evaluation only;
    /// nothing in graph learning reads it.
    pub pose: Option<[f64; 3]>,
}

/// What an edge says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum EdgeKind {
    /// Homing from one node to the other works.
    Link,
    /// Homing was tried and failed.
    NonLink,
}

/// One change, as journaled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Change {
    /// A node was added.
    Node(Node),
    /// An edge was added (from, to, kind).
    Edge(u64, u64, EdgeKind),
    /// A node's true pose was recorded (evaluation in simulation only).
    Pose(u64, [f64; 3]),
    /// The rule that took node `id`'s snapshot (last, so that journals written before
    /// it still read).
    Rule(u64, SnapshotRule),
}

/// The file form of a graph (version 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct GraphFile {
    ring_len: u32,
    nodes: Vec<Node>,
    edges: Vec<(u64, u64, EdgeKind)>,
    /// The rule that took each snapshot, by node id, where known.
    rules: Vec<(u64, SnapshotRule)>,
}

/// Version 1 of the file form: no snapshot rules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct GraphFileV1 {
    ring_len: u32,
    nodes: Vec<Node>,
    edges: Vec<(u64, u64, EdgeKind)>,
}

/// Why a graph cannot be loaded, changed or saved.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    /// The file or journal could not be read, written or decoded.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: CodecError,
    },
    /// The graph's rings are of another size than asked for.
    #[error("{path}: the graph holds rings of {found} samples, {expected} expected")]
    RingSize {
        /// The file.
        path: PathBuf,
        /// Samples in the file.
        found: usize,
        /// Samples expected.
        expected: usize,
    },
    /// A change names a node that does not exist, or is otherwise inconsistent.
    #[error("inconsistent graph: {0}")]
    Inconsistent(String),
    /// A request names a node the graph does not have.
    #[error("the graph has no node {0}")]
    NoNode(u64),
    /// A ring is unusable.
    #[error(transparent)]
    View(#[from] ViewError),
    /// Homing between two views failed (rings of another size than its grid's).
    #[error(transparent)]
    Homing(#[from] vg_vision::homing::HomingError),
}

/// The view graph.
#[derive(Debug, Clone, Default)]
pub struct ViewGraph {
    ring_len: usize,
    graph: UnGraph<Node, EdgeKind>,
    index: ViewIndex,
    edges: BTreeSet<(u64, u64, EdgeKind)>,
    rules: BTreeMap<u64, SnapshotRule>,
    journal: Option<PathBuf>,
}

impl ViewGraph {
    /// An empty graph of rings of `ring_len` samples.
    pub fn new(ring_len: usize) -> ViewGraph {
        ViewGraph {
            ring_len,
            ..ViewGraph::default()
        }
    }

    /// Samples per ring.
    pub fn ring_len(&self) -> usize {
        self.ring_len
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.graph.node_count()
    }

    /// Number of links.
    pub fn link_count(&self) -> usize {
        self.edges.iter().filter(|e| e.2 == EdgeKind::Link).count()
    }

    /// Number of non-links.
    pub fn nonlink_count(&self) -> usize {
        self.edges
            .iter()
            .filter(|e| e.2 == EdgeKind::NonLink)
            .count()
    }

    /// Node `id`.
    pub fn node(&self, id: u64) -> Option<&Node> {
        self.graph
            .node_weight(NodeIndex::new(usize::try_from(id).ok()?))
    }

    /// All nodes in id order.
    pub fn nodes(&self) -> impl Iterator<Item = &Node> {
        self.graph.node_weights()
    }

    /// The rule that took node `id`'s snapshot, where it is known (nodes the learner did
    /// not add, and graphs saved before rules were recorded, have none).
    pub fn rule(&self, id: u64) -> Option<SnapshotRule> {
        self.rules.get(&id).copied()
    }

    /// All edges, (smaller id, larger id, kind), in canonical order.
    pub fn edges(&self) -> impl Iterator<Item = &(u64, u64, EdgeKind)> {
        self.edges.iter()
    }

    /// The rings' index, for "which nodes look close" queries.
    pub fn index(&self) -> &ViewIndex {
        &self.index
    }

    /// Whether `a` and `b` have an edge of `kind`.
    pub fn has(&self, a: u64, b: u64, kind: EdgeKind) -> bool {
        self.edges.contains(&(a.min(b), a.max(b), kind))
    }

    /// Ids of the nodes linked to `id`.
    pub fn linked(&self, id: u64) -> Vec<u64> {
        let Some(i) = usize::try_from(id).ok().map(NodeIndex::new) else {
            return Vec::new();
        };
        let mut v: Vec<u64> = self
            .graph
            .edges(i)
            .filter(|e| *e.weight() == EdgeKind::Link)
            .map(|e| {
                let other = if e.source() == i {
                    e.target()
                } else {
                    e.source()
                };
                other.index() as u64
            })
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Links from node `from` to every node, in id order, by breadth-first search
    /// (`usize::MAX`: another component, or no such node).
    pub fn hops_from(&self, from: u64) -> Vec<usize> {
        let n = self.graph.node_count();
        let mut d = vec![usize::MAX; n];
        let Some(s) = usize::try_from(from).ok().filter(|&s| s < n) else {
            return d;
        };
        d[s] = 0;
        let mut queue = std::collections::VecDeque::from([s]);
        while let Some(i) = queue.pop_front() {
            for j in self.linked(i as u64) {
                let j = j as usize;
                if d[j] == usize::MAX {
                    d[j] = d[i] + 1;
                    queue.push_back(j);
                }
            }
        }
        d
    }

    /// Component of each node (the smallest node id linked to it through links), in id
    /// order.
    pub fn components(&self) -> Vec<u64> {
        let n = self.graph.node_count();
        let mut uf = UnionFind::<usize>::new(n);
        for &(a, b, k) in &self.edges {
            if k == EdgeKind::Link {
                uf.union(a as usize, b as usize);
            }
        }
        let mut smallest = vec![usize::MAX; n];
        for i in 0..n {
            let r = uf.find(i);
            smallest[r] = smallest[r].min(i);
        }
        (0..n).map(|i| smallest[uf.find(i)] as u64).collect()
    }

    /// Number of components.
    pub fn component_count(&self) -> usize {
        let mut c = self.components();
        c.sort_unstable();
        c.dedup();
        c.len()
    }

    /// Adds a snapshot; returns its id.
    pub fn add_node(
        &mut self,
        ring: &[f32],
        t_s: f64,
        pose: Option<[f64; 3]>,
    ) -> Result<u64, GraphError> {
        vg_vision::view::check(ring)?;
        if ring.len() != self.ring_len {
            return Err(GraphError::Inconsistent(format!(
                "a ring of {} samples in a graph of {}",
                ring.len(),
                self.ring_len
            )));
        }
        let id = self.graph.node_count() as u64;
        let node = Node {
            id,
            ring: ring.to_vec(),
            t_s,
            pose,
        };
        self.journal(&Change::Node(node.clone()))?;
        self.insert_node(node)?;
        Ok(id)
    }

    /// Records the rule that took node `id`'s snapshot.
    pub fn set_rule(&mut self, id: u64, rule: SnapshotRule) -> Result<(), GraphError> {
        if self.node(id).is_none() {
            return Err(GraphError::NoNode(id));
        }
        self.journal(&Change::Rule(id, rule))?;
        self.insert_rule(id, rule)
    }

    /// Records node `id`'s true pose (x m, y m, heading rad), for evaluation only.
    pub fn set_pose(&mut self, id: u64, pose: [f64; 3]) -> Result<(), GraphError> {
        if self.node(id).is_none() {
            return Err(GraphError::NoNode(id));
        }
        self.journal(&Change::Pose(id, pose))?;
        self.insert_pose(id, pose)
    }

    fn insert_pose(&mut self, id: u64, pose: [f64; 3]) -> Result<(), GraphError> {
        let node = self
            .graph
            .node_weight_mut(NodeIndex::new(id as usize))
            .ok_or(GraphError::NoNode(id))?;
        node.pose = Some(pose);
        Ok(())
    }

    fn insert_rule(&mut self, id: u64, rule: SnapshotRule) -> Result<(), GraphError> {
        if self.node(id).is_none() {
            return Err(GraphError::NoNode(id));
        }
        self.rules.insert(id, rule);
        Ok(())
    }

    fn insert_node(&mut self, node: Node) -> Result<(), GraphError> {
        if node.id != self.graph.node_count() as u64 {
            return Err(GraphError::Inconsistent(format!(
                "node {} out of order",
                node.id
            )));
        }
        self.index.push(&node.ring)?;
        self.graph.add_node(node);
        Ok(())
    }

    /// Adds an edge between existing nodes (a second one of the same kind is ignored).
    pub fn add_edge(&mut self, a: u64, b: u64, kind: EdgeKind) -> Result<bool, GraphError> {
        if self.has(a, b, kind) {
            return Ok(false);
        }
        self.journal(&Change::Edge(a, b, kind))?;
        self.insert_edge(a, b, kind)?;
        Ok(true)
    }

    fn insert_edge(&mut self, a: u64, b: u64, kind: EdgeKind) -> Result<(), GraphError> {
        let n = self.graph.node_count() as u64;
        if a >= n || b >= n || a == b {
            return Err(GraphError::Inconsistent(format!(
                "edge {a}–{b} in a graph of {n} nodes"
            )));
        }
        if self.edges.insert((a.min(b), a.max(b), kind)) {
            self.graph
                .add_edge(NodeIndex::new(a as usize), NodeIndex::new(b as usize), kind);
        }
        Ok(())
    }

    /// Shortest path of links from `from` to `to` (node ids, both ends included), each
    /// link costing one; `avoid` links are left out.
    pub fn path(&self, from: u64, to: u64, avoid: &BTreeSet<(u64, u64)>) -> Option<Vec<u64>> {
        self.path_costed(from, to, avoid, |_, _| 1)
    }

    /// Cheapest path of links from `from` to `to` (node ids, both ends included), link
    /// `a`–`b` costing `cost(a, b)` (at least one; called with `a < b`); `avoid` links
    /// are left out. Among paths of equal cost the walk takes the lowest id first.
    pub fn path_costed(
        &self,
        from: u64,
        to: u64,
        avoid: &BTreeSet<(u64, u64)>,
        cost: impl Fn(u64, u64) -> u32,
    ) -> Option<Vec<u64>> {
        // Summed in u64: no path of u32 costs overflows it.
        let cost = |a: u64, b: u64| u64::from(cost(a.min(b), a.max(b)).max(1));
        let n = self.graph.node_count() as u64;
        if from >= n || to >= n {
            return None;
        }
        let usable = |a: u64, b: u64| {
            self.has(a, b, EdgeKind::Link) && !avoid.contains(&(a.min(b), a.max(b)))
        };
        let dist = {
            let g = petgraph::visit::EdgeFiltered::from_fn(&self.graph, |e| {
                *e.weight() == EdgeKind::Link
                    && usable(e.source().index() as u64, e.target().index() as u64)
            });
            dijkstra(&g, NodeIndex::new(to as usize), None, |e| {
                cost(e.source().index() as u64, e.target().index() as u64)
            })
        };
        // Walk downhill from `from` towards `to`, lowest id first among equals.
        let mut path = vec![from];
        let mut at = from;
        while at != to {
            let d = *dist.get(&NodeIndex::new(at as usize))?;
            let next = self
                .linked(at)
                .into_iter()
                .filter(|&b| usable(at, b))
                .find(|&b| {
                    dist.get(&NodeIndex::new(b as usize))
                        .is_some_and(|&db| db + cost(at, b) == d)
                })?;
            path.push(next);
            at = next;
        }
        Some(path)
    }

    /// Starts journaling changes to `path` (appending).
    pub fn journal_to(&mut self, path: &Path) {
        self.journal = Some(path.to_path_buf());
    }

    fn journal(&self, change: &Change) -> Result<(), GraphError> {
        let Some(path) = &self.journal else {
            return Ok(());
        };
        let err = |e: CodecError| GraphError::File {
            path: path.clone(),
            source: e,
        };
        let bytes = codec::encode_record(change).map_err(err)?;
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| err(e.into()))?;
        let before = f.metadata().map_err(|e| err(e.into()))?.len();
        if let Err(e) = f.write_all(&bytes).and_then(|()| f.sync_data()) {
            // A full disk: take back what part of the record went in, so that the next
            // record (after a restart, with space again) follows a whole one.
            let _ = f.set_len(before);
            return Err(err(e.into()));
        }
        Ok(())
    }

    /// The graph's bytes as `graph.bin` holds them.
    pub fn to_bytes(&self) -> Result<Vec<u8>, CodecError> {
        codec::encode_file(&GRAPH_FILE, &self.file())
    }

    fn file(&self) -> GraphFile {
        GraphFile {
            ring_len: self.ring_len as u32,
            nodes: self.graph.node_weights().cloned().collect(),
            edges: self.edges.iter().copied().collect(),
            rules: self.rules.iter().map(|(&id, &r)| (id, r)).collect(),
        }
    }

    /// Saves atomically to `path` (temporary file, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<(), GraphError> {
        codec::write_file(&GRAPH_FILE, path, &self.file()).map_err(|e| GraphError::File {
            path: path.to_path_buf(),
            source: e,
        })
    }

    /// Loads `path`, checking that its rings have `ring_len` samples.
    pub fn load(path: &Path, ring_len: usize) -> Result<ViewGraph, GraphError> {
        let bytes = std::fs::read(path).map_err(|e| GraphError::File {
            path: path.to_path_buf(),
            source: e.into(),
        })?;
        ViewGraph::from_bytes(&bytes, path, ring_len)
    }

    /// Decodes the bytes of a `graph.bin` (read from `path`, named in errors), checking
    /// that its rings have `ring_len` samples and its edges join nodes it holds.
    pub fn from_bytes(bytes: &[u8], path: &Path, ring_len: usize) -> Result<ViewGraph, GraphError> {
        let err = |e| GraphError::File {
            path: path.to_path_buf(),
            source: e,
        };
        let (version, payload) =
            codec::file_payload_since(&GRAPH_FILE, GRAPH_FILE_OLDEST, bytes).map_err(err)?;
        let file: GraphFile = if version == 1 {
            let v1: GraphFileV1 = codec::decode_value(payload).map_err(err)?;
            GraphFile {
                ring_len: v1.ring_len,
                nodes: v1.nodes,
                edges: v1.edges,
                rules: Vec::new(),
            }
        } else {
            codec::decode_value(payload).map_err(err)?
        };
        if file.ring_len as usize != ring_len {
            return Err(GraphError::RingSize {
                path: path.to_path_buf(),
                found: file.ring_len as usize,
                expected: ring_len,
            });
        }
        let mut g = ViewGraph::new(ring_len);
        for n in file.nodes {
            if n.ring.len() != ring_len {
                return Err(GraphError::RingSize {
                    path: path.to_path_buf(),
                    found: n.ring.len(),
                    expected: ring_len,
                });
            }
            g.insert_node(n)?;
        }
        for (a, b, k) in file.edges {
            g.insert_edge(a, b, k)?;
        }
        for (id, rule) in file.rules {
            g.insert_rule(id, rule)?;
        }
        Ok(g)
    }

    /// Loads whatever is committed: `graph.bin` if it exists, then every whole record
    /// of the journal; a record cut short by a crash is where the journal ends, and is
    /// cut off. Changes go on being journaled to `journal`. For the process that owns
    /// the files; a reader of a folder another process writes takes
    /// [`ViewGraph::read_committed`].
    pub fn resume(file: &Path, journal: &Path, ring_len: usize) -> Result<ViewGraph, GraphError> {
        let (mut g, whole) = ViewGraph::committed(file, journal, ring_len)?;
        if let Some(whole) = whole {
            // A record cut short by a crash: cut it off, or the next record appended
            // would follow garbage and the journal would no longer read.
            OpenOptions::new()
                .write(true)
                .open(journal)
                .and_then(|f| f.set_len(whole as u64))
                .map_err(|e| GraphError::File {
                    path: journal.to_path_buf(),
                    source: e.into(),
                })?;
        }
        g.journal = Some(journal.to_path_buf());
        Ok(g)
    }

    /// What `graph.bin` and the journal hold now, as [`ViewGraph::resume`] reads them,
    /// without touching either file (the process writing them may be appending a
    /// record this very moment) and without journaling.
    pub fn read_committed(
        file: &Path,
        journal: &Path,
        ring_len: usize,
    ) -> Result<ViewGraph, GraphError> {
        Ok(ViewGraph::committed(file, journal, ring_len)?.0)
    }

    /// The committed graph, and the length of the journal's whole records if a cut
    /// record follows them.
    fn committed(
        file: &Path,
        journal: &Path,
        ring_len: usize,
    ) -> Result<(ViewGraph, Option<usize>), GraphError> {
        let mut g = if file.exists() {
            ViewGraph::load(file, ring_len)?
        } else {
            ViewGraph::new(ring_len)
        };
        let mut cut = None;
        if let Ok(bytes) = std::fs::read(journal) {
            let whole = g.apply_journal(&bytes, journal)?;
            cut = (whole < bytes.len()).then_some(whole);
        }
        Ok((g, cut))
    }

    /// Applies every whole record of a journal's bytes (read from `path`, named in
    /// errors); a record cut short by a crash is where the journal ends, and changes
    /// already in the graph are skipped. Returns the bytes of whole records read.
    pub fn apply_journal(&mut self, bytes: &[u8], path: &Path) -> Result<usize, GraphError> {
        let mut at = 0;
        while at < bytes.len() {
            match codec::decode_record::<Change>(&bytes[at..]) {
                Ok((change, used)) => {
                    at += used;
                    match change {
                        Change::Node(n) if (n.id as usize) < self.node_count() => {}
                        Change::Node(n) => {
                            if n.ring.len() != self.ring_len {
                                return Err(GraphError::RingSize {
                                    path: path.to_path_buf(),
                                    found: n.ring.len(),
                                    expected: self.ring_len,
                                });
                            }
                            self.insert_node(n)?
                        }
                        Change::Edge(a, b, k) => self.insert_edge(a, b, k)?,
                        Change::Pose(id, pose) => self.insert_pose(id, pose)?,
                        Change::Rule(id, rule) => self.insert_rule(id, rule)?,
                    }
                }
                Err(CodecError::Truncated { .. }) => break,
                Err(e) => {
                    return Err(GraphError::File {
                        path: path.to_path_buf(),
                        source: e,
                    });
                }
            }
        }
        Ok(at)
    }

    /// Writes `graph.bin` and empties the journal (everything in it is now in the file).
    pub fn checkpoint(&self, file: &Path) -> Result<(), GraphError> {
        self.save(file)?;
        if let Some(j) = &self.journal {
            File::create(j).map_err(|e| GraphError::File {
                path: j.clone(),
                source: e.into(),
            })?;
        }
        Ok(())
    }
}

use petgraph::visit::EdgeRef;

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(k: u32) -> Vec<f32> {
        (0..72)
            .map(|j| ((j as f32) * 0.1 + k as f32).sin())
            .collect()
    }

    fn sample() -> ViewGraph {
        let mut g = ViewGraph::new(72);
        for k in 0..5 {
            g.add_node(&ring(k), f64::from(k), Some([0.1 * f64::from(k), 0.5, 0.0]))
                .expect("node");
        }
        g.add_edge(0, 1, EdgeKind::Link).expect("edge");
        g.add_edge(1, 2, EdgeKind::Link).expect("edge");
        g.add_edge(3, 4, EdgeKind::Link).expect("edge");
        g.add_edge(2, 3, EdgeKind::NonLink).expect("edge");
        g.set_rule(1, SnapshotRule::LearnedFar).expect("rule");
        g
    }

    /// A fresh journaled graph in `dir`: its file, its journal and the graph.
    fn fresh(dir: &Path) -> (PathBuf, PathBuf, ViewGraph) {
        let (file, journal) = (dir.join("graph.bin"), dir.join("graph.journal"));
        let g = ViewGraph::resume(&file, &journal, 72).expect("fresh");
        (file, journal, g)
    }

    #[test]
    fn a_costed_path_goes_round_a_dear_link_while_round_is_cheaper() {
        let mut g = sample();
        g.add_edge(0, 2, EdgeKind::Link).expect("edge");
        let none = BTreeSet::new();
        assert_eq!(g.path(0, 2, &none), Some(vec![0, 2]));
        let dear = |a, b| if (a, b) == (0, 2) { 5 } else { 1 };
        assert_eq!(g.path_costed(0, 2, &none, dear), Some(vec![0, 1, 2]));
        assert_eq!(g.path_costed(2, 0, &none, dear), Some(vec![2, 1, 0]));
        let fair = |a, b| if (a, b) == (0, 2) { 3 } else { 1 };
        assert_eq!(g.path_costed(0, 2, &none, fair), Some(vec![0, 1, 2]));
        let cheap = |a, b| if (a, b) == (0, 2) { 1 } else { 2 };
        assert_eq!(g.path_costed(0, 2, &none, cheap), Some(vec![0, 2]));
        let zero = |_, _| 0;
        assert_eq!(
            g.path_costed(0, 2, &none, zero),
            Some(vec![0, 2]),
            "a link costs ≥ 1"
        );
    }

    #[test]
    fn counts_components_and_paths() {
        let g = sample();
        assert_eq!(
            (g.node_count(), g.link_count(), g.nonlink_count()),
            (5, 3, 1)
        );
        assert_eq!(g.components(), vec![0, 0, 0, 3, 3]);
        assert_eq!(g.component_count(), 2);
        assert_eq!(g.path(0, 2, &BTreeSet::new()), Some(vec![0, 1, 2]));
        assert_eq!(
            g.path(0, 4, &BTreeSet::new()),
            None,
            "a non-link is no path"
        );
        let mut avoid = BTreeSet::new();
        avoid.insert((1, 2));
        assert_eq!(g.path(0, 2, &avoid), None);
        assert_eq!(g.linked(1), vec![0, 2]);
    }

    #[test]
    fn files_round_trip_and_are_canonical() {
        let dir = tempfile::tempdir().expect("dir");
        let p = dir.path().join("graph.bin");
        let g = sample();
        g.save(&p).expect("save");
        let back = ViewGraph::load(&p, 72).expect("load");
        assert_eq!(
            back.to_bytes().expect("bytes"),
            g.to_bytes().expect("bytes")
        );
        assert_eq!(back.rule(1), Some(SnapshotRule::LearnedFar));
        assert_eq!(back.rule(0), None);
        assert!(matches!(
            ViewGraph::load(&p, 36),
            Err(GraphError::RingSize { found: 72, .. })
        ));
        let mut bytes = std::fs::read(&p).expect("read");
        bytes.truncate(bytes.len() / 2);
        std::fs::write(&p, &bytes).expect("write");
        assert!(matches!(
            ViewGraph::load(&p, 72),
            Err(GraphError::File { .. })
        ));
    }

    #[test]
    fn a_restart_resumes_from_the_journal_even_cut_short() {
        let dir = tempfile::tempdir().expect("dir");
        let (file, journal, mut g) = fresh(dir.path());
        for k in 0..3 {
            g.add_node(&ring(k), 0.0, None).expect("node");
        }
        g.checkpoint(&file).expect("checkpoint");
        g.add_node(&ring(7), 1.0, None).expect("node");
        g.add_edge(2, 3, EdgeKind::Link).expect("edge");
        g.add_node(&ring(8), 2.0, None).expect("node");
        // A crash in the middle of the last record.
        let bytes = std::fs::read(&journal).expect("journal");
        std::fs::write(&journal, &bytes[..bytes.len() - 5]).expect("cut");
        // A reader (the writer may be appending that record right now) leaves it.
        let read = ViewGraph::read_committed(&file, &journal, 72).expect("read");
        assert_eq!(read.node_count(), 4);
        assert_eq!(
            std::fs::read(&journal).expect("journal").len(),
            bytes.len() - 5
        );
        let mut back = ViewGraph::resume(&file, &journal, 72).expect("resume");
        assert_eq!(back.node_count(), 4);
        assert!(back.has(2, 3, EdgeKind::Link));
        // The restarted process goes on journaling: its records follow the last whole
        // one (the cut record's bytes are gone), so the journal reads to its end again.
        back.add_node(&ring(9), 3.0, None).expect("node");
        back.add_edge(3, 4, EdgeKind::Link).expect("edge");
        let again = ViewGraph::resume(&file, &journal, 72).expect("resume again");
        assert_eq!(again.node_count(), 5);
        assert!(again.has(3, 4, EdgeKind::Link));
    }

    #[test]
    fn a_recorded_pose_is_journaled_and_resumed() {
        let dir = tempfile::tempdir().expect("dir");
        let (file, journal, mut g) = fresh(dir.path());
        g.add_node(&ring(1), 0.0, None).expect("node");
        g.add_node(&ring(2), 1.0, None).expect("node");
        g.set_pose(1, [0.5, 0.25, 1.0]).expect("pose");
        assert!(matches!(
            g.set_pose(9, [0.0; 3]),
            Err(GraphError::NoNode(9))
        ));
        let back = ViewGraph::resume(&file, &journal, 72).expect("resume");
        assert_eq!(back.node(0).and_then(|n| n.pose), None);
        assert_eq!(back.node(1).and_then(|n| n.pose), Some([0.5, 0.25, 1.0]));
    }

    #[test]
    fn a_snapshots_rule_is_journaled_and_resumed() {
        let dir = tempfile::tempdir().expect("dir");
        let (file, journal, mut g) = fresh(dir.path());
        g.add_node(&ring(1), 0.0, None).expect("node");
        g.set_rule(0, SnapshotRule::AllFar).expect("rule");
        g.checkpoint(&file).expect("checkpoint");
        g.add_node(&ring(2), 1.0, None).expect("node");
        g.set_rule(1, SnapshotRule::Reanchor).expect("rule");
        assert!(matches!(
            g.set_rule(9, SnapshotRule::AllFar),
            Err(GraphError::NoNode(9))
        ));
        let back = ViewGraph::resume(&file, &journal, 72).expect("resume");
        assert_eq!(back.rule(0), Some(SnapshotRule::AllFar), "from graph.bin");
        assert_eq!(
            back.rule(1),
            Some(SnapshotRule::Reanchor),
            "from the journal"
        );
    }

    #[test]
    fn a_version_1_graph_still_loads_without_rules_and_a_newer_one_is_refused() {
        let g = sample();
        let v1 = GraphFileV1 {
            ring_len: 72,
            nodes: g.nodes().cloned().collect(),
            edges: g.edges().copied().collect(),
        };
        let old = FileKind {
            version: 1,
            ..GRAPH_FILE
        };
        let bytes = codec::encode_file(&old, &v1).expect("v1 bytes");
        let back = ViewGraph::from_bytes(&bytes, Path::new("old.bin"), 72).expect("v1 loads");
        assert_eq!(back.node_count(), 5);
        assert!(back.edges().eq(g.edges()));
        assert!(back.nodes().eq(g.nodes()));
        assert_eq!(back.rule(1), None, "version 1 records no rules");
        let newer = FileKind {
            version: GRAPH_FILE.version + 1,
            ..GRAPH_FILE
        };
        let bytes = codec::encode_file(&newer, &g.file()).expect("newer bytes");
        let err = ViewGraph::from_bytes(&bytes, Path::new("new.bin"), 72)
            .err()
            .map(|e| e.to_string());
        assert!(
            err.as_deref().is_some_and(|e| e.contains(
                "graph format version 3 is not supported (this build reads versions 1 to 2)"
            )),
            "{err:?}"
        );
    }
}
