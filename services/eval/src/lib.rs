//! viewgraph's in-process harness and the paper's evaluations, as a library: the
//! lockstep robot and the graph's state machine stepped frame by frame (the same
//! `vg_graph::machine` the `vg-graph` process runs), exploration, the link test,
//! navigation trials (from a node, or from anywhere by place recognition), the
//! kidnapping test, the Fig. 2 and Fig. 4 protocols, the strategy experiments and the
//! graph's export formats. No bus and no plotting: the `vg` command draws the figures,
//! `vg-deploy` drives the same trials through the processes.
//!
//! ```
//! use vg_eval::homing::{Bin, catchment_radius};
//!
//! let bins = [
//!     Bin { distance: 0.05, homeward: 0.9, count: 50 },
//!     Bin { distance: 0.15, homeward: 0.3, count: 50 },
//! ];
//! assert!((catchment_radius(&bins) - 0.1167).abs() < 1e-3);
//! ```

#![warn(missing_docs)]

pub mod bench;
pub mod classifier;
pub mod experiment;
pub mod explore;
pub mod export;
pub mod harness;
pub mod homing;
pub mod kidnap;
pub mod labels;
pub mod link_test;
pub mod navigation;
pub mod run_info;
pub mod stats;
pub mod views;
pub mod world;
