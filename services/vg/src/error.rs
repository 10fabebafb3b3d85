//! The one distinction `vg` makes between errors: the user's input, or not. The types
//! are shared by every viewgraph process.

pub use vg_node::process::{InputError, input};
