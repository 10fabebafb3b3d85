//! `vg graph`: a learnt graph, for other tools.

use std::path::PathBuf;

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum GraphCommand {
    /// Nodes, links and non-links of DIR/graph.bin as networkx node-link JSON
    /// (`networkx.node_link_graph(data, edges="links")`), Graphviz DOT or GraphML.
    Export {
        /// A run folder (vg explore, vg run).
        dir: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value = "json")]
        format: vg_eval::export::Format,
        /// Write here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Draws DIR's graph over the world's top view: nodes at their recorded poses, each
    /// component in a colour of its own, non-links (failed verifications) in red.
    Show {
        /// A run folder (vg explore, vg run, vg launch) whose graph recorded poses.
        dir: PathBuf,
        /// The picture to write (.png).
        #[arg(long)]
        png: PathBuf,
    },
    /// Names a node (DIR/labels.json), so that `vg navigate --to NAME` goes there.
    Label {
        /// A run folder (vg explore, vg run, vg launch).
        dir: PathBuf,
        /// The node.
        node: u64,
        /// Its name (not all digits).
        name: String,
    },
}
