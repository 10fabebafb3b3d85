//! viewgraph's deployment as a library: launch files, the supervisor that starts,
//! watches and restarts their processes, the main job `vg run` drives through them, and
//! the loop's latency from the hop trace. No figures: the `vg` command draws them.
//!
//! ```
//! use std::path::Path;
//! use vg_deploy::launch::Launch;
//!
//! let text = r#"
//! [[process]]
//! name = "hello"
//! exec = "sh"
//! args = ["-c", "echo {prefix}"]
//! "#;
//! let launch = Launch::parse(text, Path::new("doc.toml")).unwrap();
//! assert!(launch.uses("prefix") && !launch.uses("seed"));
//! // A placeholder nobody fills is the user's error, found before anything starts.
//! let bad = text.replace("{prefix}", "{nobody}");
//! assert!(Launch::parse(&bad, Path::new("doc.toml")).is_err());
//! ```

#![warn(missing_docs)]

pub mod chaos;
pub mod hosts;
pub mod latency;
pub mod launch;
pub mod navigate;
pub mod placement;
pub mod prefix;
pub mod relay;
pub mod run;
