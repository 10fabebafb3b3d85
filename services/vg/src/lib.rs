//! The library behind the `vg` command: each subcommand's work as a function, so that
//! tests and other tools call exactly what a user runs.
//!
//! ```
//! use vg::eval_homing::catchment_radius;
//! use vg::eval_homing::Bin;
//!
//! let bins = [
//!     Bin { distance: 0.05, homeward: 0.9, count: 50 },
//!     Bin { distance: 0.15, homeward: 0.3, count: 50 },
//! ];
//! assert!((catchment_radius(&bins) - 0.1167).abs() < 1e-3);
//! ```

#![warn(missing_docs)]

pub mod bench;
pub mod bench_bus;
pub mod error;
pub mod eval_classifier;
pub mod eval_homing;
pub mod experiment;
pub mod explore;
pub mod graph_cmd;
pub mod graph_plot;
pub mod harness;
pub mod latency;
pub mod launch;
pub mod link_test;
pub mod navigation;
pub mod plot;
pub mod record;
pub mod run;
pub mod run_info;
pub mod stats;
pub mod topic_cmd;
pub mod views;
pub mod world_cmd;
