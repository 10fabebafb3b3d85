//! Graph learning after the paper: the view graph, route learning, link verification,
//! exploration strategies, emergency behaviours and planning.

#![warn(missing_docs)]

pub mod calibration;
pub mod graph;

pub use graph::{EdgeKind, GraphError, Node, ViewGraph};
pub mod learner;
pub mod machine;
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
