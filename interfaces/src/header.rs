//! The header every sample carries: what latency profiling reads.

use iceoryx2::prelude::*;

/// How many hops a header records; further hops are counted but not stored.
pub const MAX_HOPS: usize = 8;

/// The stage a hop was made by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum StageId {
    /// The simulation driver (camera and motor/bumper driver in one).
    Sim = 1,
    /// The V4L2 camera driver.
    Camera = 2,
    /// Ring unwarping.
    Unwarp = 3,
    /// Homing.
    Homing = 4,
    /// Graph learning.
    Graph = 5,
    /// The Khepera serial driver.
    Khepera = 6,
    /// Replay of a recording.
    Replay = 7,
    /// The Khepera emulator.
    Emulator = 8,
}

impl StageId {
    /// Every stage, in loop order.
    pub const ALL: [StageId; 8] = [
        StageId::Sim,
        StageId::Camera,
        StageId::Emulator,
        StageId::Replay,
        StageId::Unwarp,
        StageId::Homing,
        StageId::Graph,
        StageId::Khepera,
    ];

    /// The stage of a raw id, if it is one.
    pub fn from_u32(raw: u32) -> Option<StageId> {
        StageId::ALL.into_iter().find(|s| *s as u32 == raw)
    }

    /// The stage's short name, as in logs and `vg trace`.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Sim => "sim",
            StageId::Camera => "camera",
            StageId::Unwarp => "unwarp",
            StageId::Homing => "homing",
            StageId::Graph => "graph",
            StageId::Khepera => "khepera",
            StageId::Replay => "replay",
            StageId::Emulator => "emulator",
        }
    }
}

/// One process's passage of a frame: when it received the input and sent its output.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::Hop")]
#[repr(C)]
pub struct Hop {
    /// Raw [`StageId`].
    pub stage: u32,
    /// Explicit padding, always zero.
    pub reserved: u32,
    /// When the stage received its input, CLOCK_MONOTONIC ns.
    pub received_ns: u64,
    /// When the stage sent its output, CLOCK_MONOTONIC ns.
    pub sent_ns: u64,
}

/// The version of the message formats: the header, the hop trace and every payload
/// layout. Raise it with any change to a layout.
pub const HEADER_VERSION: u32 = 1;

/// The common header: sequence number, capture time and the hop trace.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::Header")]
#[repr(C)]
pub struct Header {
    /// Sequence number of the camera frame this sample descends from.
    pub seq: u64,
    /// When that frame was captured, CLOCK_MONOTONIC ns.
    pub capture_ns: u64,
    /// Hops made so far (may exceed [`MAX_HOPS`]; only the first are stored).
    pub hop_count: u32,
    /// The message format's version, [`HEADER_VERSION`] for every sample this build
    /// writes: subscribers drop (and count) samples of another version, so that a
    /// process of another release — or a bridge from another host — never has its
    /// bytes read as ours.
    pub version: u32,
    /// The first [`MAX_HOPS`] hops.
    pub hops: [Hop; MAX_HOPS],
}

impl Header {
    /// A fresh header for frame `seq` captured at `capture_ns`.
    pub fn new(seq: u64, capture_ns: u64) -> Header {
        Header {
            seq,
            capture_ns,
            version: HEADER_VERSION,
            ..Header::default()
        }
    }

    /// Appends a hop; hops past [`MAX_HOPS`] are counted but not stored.
    pub fn push_hop(&mut self, stage: StageId, received_ns: u64, sent_ns: u64) {
        let i = self.hop_count as usize;
        if i < MAX_HOPS {
            self.hops[i] = Hop {
                stage: stage as u32,
                reserved: 0,
                received_ns,
                sent_ns,
            };
        }
        self.hop_count = self.hop_count.saturating_add(1);
    }

    /// The stored hops.
    pub fn hops(&self) -> &[Hop] {
        &self.hops[..(self.hop_count as usize).min(MAX_HOPS)]
    }

    /// Checks the hop trace another process wrote (the version is the subscriber's
    /// first check, [`HEADER_VERSION`]): every stored hop names a known stage, has zero
    /// padding and was sent no earlier than it was received.
    pub fn check(&self) -> Result<(), &'static str> {
        for hop in self.hops() {
            if StageId::from_u32(hop.stage).is_none() {
                return Err("a hop of an unknown stage");
            }
            if hop.reserved != 0 {
                return Err("a hop's padding is not zero");
            }
            if hop.sent_ns < hop.received_ns {
                return Err("a hop sent before it was received");
            }
        }
        Ok(())
    }

    /// A header for the output of a stage that received `input` at `received_ns`: same
    /// frame, same capture time, the input's hops plus this one (sent now).
    pub fn forward(input: &Header, stage: StageId, received_ns: u64) -> Header {
        let mut h = *input;
        h.push_hop(stage, received_ns, crate::monotonic_ns());
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_fixed() {
        assert_eq!(size_of::<Hop>(), 24);
        assert_eq!(align_of::<Hop>(), 8);
        assert_eq!(offset_of!(Hop, received_ns), 8);
        assert_eq!(offset_of!(Hop, sent_ns), 16);
        assert_eq!(size_of::<Header>(), 24 + MAX_HOPS * 24);
        assert_eq!(offset_of!(Header, seq), 0);
        assert_eq!(offset_of!(Header, capture_ns), 8);
        assert_eq!(offset_of!(Header, hop_count), 16);
        assert_eq!(offset_of!(Header, version), 20);
        assert_eq!(Header::new(1, 2).version, HEADER_VERSION);
        assert_eq!(offset_of!(Header, hops), 24);
    }

    #[test]
    fn hops_past_the_limit_are_counted_not_stored() {
        let mut h = Header::new(3, 10);
        for i in 0..10 {
            h.push_hop(StageId::Unwarp, i, i + 1);
        }
        assert_eq!(h.hop_count, 10);
        assert_eq!(h.hops().len(), MAX_HOPS);
        assert_eq!(h.hops()[7].received_ns, 7);
    }

    #[test]
    fn stage_ids_round_trip() {
        for s in StageId::ALL {
            assert_eq!(StageId::from_u32(s as u32), Some(s));
        }
        assert_eq!(StageId::from_u32(0), None);
    }
}
