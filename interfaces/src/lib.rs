//! The contract between viewgraph's processes and files.
//!
//! Every message of the loop lives in [`messages`] as a `#[repr(C)]`, [`ZeroCopySend`]
//! type with an explicit type name; every sample starts with the same [`Header`]
//! (sequence number, capture time, format version, hop trace). [`topics`] is the topic
//! table: every topic once, with the quality of service every opener must agree on and
//! the processes that publish and subscribe it. [`codec`] is the one place anything is
//! encoded to or decoded from a file. The payload crate has no bus ports and no process
//! helpers: those are the node API, `vg-node`.
//!
//! ```
//! use vg_interfaces::{Header, StageId, messages::MotionCommand};
//!
//! let mut header = Header::new(7, 1_000);
//! header.push_hop(StageId::Graph, 1_500, 1_700);
//! let cmd = MotionCommand::new(header, 0.05, 0.04);
//! assert_eq!(cmd.header.seq, 7);
//! assert_eq!(cmd.header.hops().len(), 1);
//! ```
//!
//! [`ZeroCopySend`]: iceoryx2::prelude::ZeroCopySend

#![warn(missing_docs)]

pub mod bundled;
pub mod camera;
pub mod codec;
pub mod header;
pub mod messages;
pub mod time;
pub mod topics;

pub use header::{HEADER_VERSION, Header, Hop, MAX_HOPS, Receipt, StageId};
/// The trait every message type implements (re-exported for generic tools).
pub use iceoryx2::prelude::ZeroCopySend;
pub use messages::MessageError;
pub use time::monotonic_ns;

/// Wraps an angle to (−π, π]: how every bearing and heading in a message is expressed
/// (the simulator, vision and the graph all wrap with this one function).
pub fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}
