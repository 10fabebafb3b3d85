//! Graph learning after the paper: the view graph, route learning, link verification,
//! exploration strategies, emergency behaviours and planning.
//!
//! - [`graph`]: the view graph (nodes with snapshots, links, non-links), saved and
//!   journaled.
//! - [`learner`]: the learner's step function and homing runs (going round an obstacle
//!   met on the way home); [`route`]: homing along planned links.
//! - [`place`]: place recognition from the view alone, and the Bayes filter that
//!   settles an ambiguous view.
//! - [`drive`]: the calibration phase, the classifier's protocol driven by the robot.
//! - [`machine`]: calibrate → explore → hold → trial, the one state machine the `vg-graph` process
//!   and the in-process harness both run.
//!
//! ```
//! use vg_graph::{EdgeKind, ViewGraph};
//!
//! let mut g = ViewGraph::new(4);
//! let a = g.add_node(&[0.1, 0.2, 0.3, 0.4], 0.0, None)?;
//! let b = g.add_node(&[0.2, 0.3, 0.4, 0.5], 1.0, None)?;
//! g.add_edge(a, b, EdgeKind::Link)?;
//! assert_eq!((g.node_count(), g.link_count(), g.component_count()), (2, 1, 1));
//! assert_eq!(g.path(a, b, &Default::default()), Some(vec![a, b]));
//! # Ok::<(), vg_graph::GraphError>(())
//! ```

#![warn(missing_docs)]

pub mod calibration;
pub mod drive;
pub mod graph;

pub use graph::{EdgeKind, GraphError, Node, SnapshotRule, ViewGraph};
pub mod learner;
pub mod machine;
pub mod place;
pub mod route;
pub mod strategy;

pub use learner::{
    GoalOut, HomeRun, HomeState, Input, Learner, LearnerConfig, Navigator, Output, VectorIn,
};
pub use machine::{Machine, MachineConfig};
pub use route::{Route, RouteEnd, RouteStep};
pub use strategy::Strategy;

/// The absolute angle between two bearings, in [0, π].
pub fn angle_between(a: f64, b: f64) -> f64 {
    vg_vision::wrap_pi(a - b).abs()
}

/// A smooth ring of 16 samples, distinct for each `k`: the views of the unit tests.
#[cfg(test)]
pub(crate) fn test_ring(k: usize) -> Vec<f32> {
    (0..16)
        .map(|i| {
            let a = std::f32::consts::TAU * i as f32 / 16.0;
            ((1 + k % 3) as f32 * a + k as f32).sin() * 0.8 + 0.2 * (k as f32 * a).cos()
        })
        .collect()
}
