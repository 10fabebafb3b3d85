//! The world an evaluation runs in.

use std::path::Path;

use anyhow::Result;
use vg_sim::World;

/// The world every command uses unless told otherwise (the paper's Fig. 7 arena).
pub const DEFAULT_WORLD: &str = "worlds/triangles.toml";

/// Loads a world; its errors are input errors naming file, line and key.
pub fn load_world(path: &Path) -> Result<World> {
    World::load(path).map_err(|e| vg_node::process::input(e.to_string()))
}
