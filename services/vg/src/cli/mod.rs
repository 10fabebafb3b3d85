//! The `vg` subcommands, one file each: the flags, then parse → library call → report.
//! The work itself is in the `vg` library.

pub mod bench;
pub mod bus;
pub mod deploy;
pub mod eval;
pub mod experiment;
pub mod explore;
pub mod graph;

use anyhow::Result;

/// Prints `value` as one JSON object (`--json`), or the line `human` makes of it.
pub fn report<T: serde::Serialize>(
    json: bool,
    value: &T,
    human: impl FnOnce(&T) -> String,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(value)?);
    } else {
        println!("{}", human(value));
    }
    Ok(())
}

pub fn prefix_or_default(prefix: Option<String>) -> String {
    prefix.unwrap_or_else(vg_interfaces::topics::default_prefix)
}
