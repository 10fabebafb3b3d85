//! The node API: what every viewgraph process links beside the payload crate
//! ([`vg_interfaces`]). [`bus`] wraps iceoryx2 in typed ports over the topic table, each
//! topic paired with an event service, so a process waits on many topics in one WaitSet
//! without polling; [`process`] holds the exit-status rule (bad input: one line and
//! status 2), `OnePerSeq` (one answer per sequence number) and the diagnostics counters.
//!
//! ```
//! use vg_node::process::OnePerSeq;
//!
//! let mut once = OnePerSeq::<u32>::new();
//! assert!(once.is_new(5, |_| Ok::<(), ()>(())).unwrap_or(false));
//! once.done(5, 42);
//! // Frame 5 again: answered with the first answer, not stepped twice.
//! let mut resent = None;
//! assert!(!once.is_new(5, |a| { resent = Some(*a); Ok::<(), ()>(()) }).unwrap_or(true));
//! assert_eq!(resent, Some(42));
//! ```

#![warn(missing_docs)]

pub mod bus;
pub mod idle;
pub mod log;
pub mod process;
pub mod spin;
pub mod stop;
