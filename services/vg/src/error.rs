//! The one distinction `vg` makes between errors: the user's input, or not.

pub use vg_node::process::input;
