//! A run folder's record (`run.json`, beside graph.bin): the world and the settings a
//! graph was learnt with, so that later commands evaluate it in the same world.

use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use vg_graph::ViewGraph;
use vg_sim::World;

use crate::harness::RING;
use vg_node::process::input;

/// What `vg explore` records next to graph.bin so that later commands use the same world
/// and settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// The world file.
    pub world: String,
    /// The exploration's seed.
    pub seed: u64,
    /// The classifier threshold.
    pub close_threshold: f32,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Whether views skipped the camera.
    pub ideal_views: bool,
    /// The strategy spec.
    pub strategy: String,
    /// The classifier's spatial scale t_d, m (absent in folders from before it was
    /// recorded: a tenth of the diagonal, as they used).
    #[serde(default)]
    pub t_d_m: Option<f64>,
}

/// Reads DIR/run.json and DIR/graph.bin; every fault is an input error naming the file.
pub fn load(dir: &Path) -> Result<(RunInfo, World, ViewGraph)> {
    let info_path = dir.join("run.json");
    let text = std::fs::read_to_string(&info_path).map_err(|e| {
        input(format!(
            "{}: cannot read: {e} (is {} a vg explore folder?)",
            info_path.display(),
            dir.display()
        ))
    })?;
    let info: RunInfo =
        serde_json::from_str(&text).map_err(|e| input(format!("{}: {e}", info_path.display())))?;
    let world = crate::world::load_world(Path::new(&info.world))?;
    let graph = ViewGraph::load(&dir.join("graph.bin"), RING).map_err(|e| input(e.to_string()))?;
    Ok((info, world, graph))
}
