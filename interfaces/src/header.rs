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
    /// The bridge between two hosts' buses (vg-bridge): the hop from the sending host's
    /// bridge receiving the sample to the receiving host's bridge republishing it.
    Bridge = 9,
}

impl StageId {
    /// Every stage, in loop order.
    pub const ALL: [StageId; 9] = [
        StageId::Sim,
        StageId::Camera,
        StageId::Emulator,
        StageId::Replay,
        StageId::Unwarp,
        StageId::Homing,
        StageId::Bridge,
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
            StageId::Bridge => "bridge",
        }
    }
}

/// One process's passage of a frame: when it received the input and sent its output,
/// and the CPU time its thread spent in between.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("vg::Hop")]
#[repr(C)]
pub struct Hop {
    /// Raw [`StageId`].
    pub stage: u32,
    /// CPU time the stage's thread spent on the frame, from receipt to send, µs
    /// (`CLOCK_THREAD_CPUTIME_ID`; saturating; 0 where not measured). Header version 2
    /// on; padding before.
    pub cpu_us: u32,
    /// When the stage received its input, CLOCK_MONOTONIC ns.
    pub received_ns: u64,
    /// When the stage sent its output, CLOCK_MONOTONIC ns.
    pub sent_ns: u64,
}

/// The version of the message formats: the header, the hop trace and every payload
/// layout. Raise it with any change to a layout. 2: hops carry the CPU time spent; 3:
/// diagnostics carry the process's CPU time and its time spinning.
pub const HEADER_VERSION: u32 = 3;

/// Threads a stage computes a frame on at most: its own and one helper (the camera's
/// render, the warping search's product), whose CPU time its hop counts too.
pub const MAX_STAGE_THREADS: u64 = 2;

/// When a stage took its input in: the wall clock and its thread's CPU clock, so that
/// the hop it adds says both how long the frame took there and how much CPU it cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Receipt {
    /// CLOCK_MONOTONIC, ns.
    pub wall_ns: u64,
    /// CLOCK_THREAD_CPUTIME_ID of the receiving thread, ns.
    pub cpu_ns: u64,
}

impl Receipt {
    /// Now, on the calling thread.
    pub fn now() -> Receipt {
        Receipt {
            wall_ns: crate::monotonic_ns(),
            cpu_ns: crate::time::thread_cpu_ns(),
        }
    }

    /// The CPU time the calling thread has spent since, µs (saturating at u32::MAX).
    pub fn cpu_us_since(&self) -> u32 {
        self.cpu_us_helped(0)
    }

    /// [`Receipt::cpu_us_since`] plus `helper_cpu_ns` that a stage's helper thread (the
    /// render's, the search's) spent on the same frame, µs (saturating at u32::MAX).
    pub fn cpu_us_helped(&self, helper_cpu_ns: u64) -> u32 {
        let ns = crate::time::thread_cpu_ns().saturating_sub(self.cpu_ns);
        u32::try_from(ns.saturating_add(helper_cpu_ns) / 1000).unwrap_or(u32::MAX)
    }
}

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

    /// Appends a hop without a CPU time; hops past [`MAX_HOPS`] are counted but not
    /// stored.
    pub fn push_hop(&mut self, stage: StageId, received_ns: u64, sent_ns: u64) {
        self.push_hop_cpu(stage, received_ns, sent_ns, 0);
    }

    /// Appends a hop with the CPU time the stage spent on it, µs.
    pub fn push_hop_cpu(&mut self, stage: StageId, received_ns: u64, sent_ns: u64, cpu_us: u32) {
        let i = self.hop_count as usize;
        if i < MAX_HOPS {
            self.hops[i] = Hop {
                stage: stage as u32,
                cpu_us,
                received_ns,
                sent_ns,
            };
        }
        self.hop_count = self.hop_count.saturating_add(1);
    }

    /// Appends the hop of a stage that took its input in at `received` and sends now.
    pub fn push_hop_now(&mut self, stage: StageId, received: &Receipt) {
        let cpu_us = received.cpu_us_since();
        self.push_hop_cpu(stage, received.wall_ns, crate::monotonic_ns(), cpu_us);
    }

    /// The stored hops.
    pub fn hops(&self) -> &[Hop] {
        &self.hops[..(self.hop_count as usize).min(MAX_HOPS)]
    }

    /// Checks the hop trace another process wrote (the version is the subscriber's
    /// first check, [`HEADER_VERSION`]): every stored hop names a known stage, was sent
    /// no earlier than it was received, and spent no more CPU time than
    /// [`MAX_STAGE_THREADS`] threads can in its wall time (1 ms of slack for the clocks'
    /// granularity).
    pub fn check(&self) -> Result<(), &'static str> {
        for hop in self.hops() {
            if StageId::from_u32(hop.stage).is_none() {
                return Err("a hop of an unknown stage");
            }
            if hop.sent_ns < hop.received_ns {
                return Err("a hop sent before it was received");
            }
            let wall_us = (hop.sent_ns - hop.received_ns) / 1000;
            if u64::from(hop.cpu_us) > MAX_STAGE_THREADS * wall_us + 1000 {
                return Err("a hop that spent more CPU time than its threads had");
            }
        }
        Ok(())
    }

    /// A header for the output of a stage that took `input` in at `received`: same
    /// frame, same capture time, the input's hops plus this one (sent now, with the CPU
    /// time spent since).
    pub fn forward(input: &Header, stage: StageId, received: &Receipt) -> Header {
        Header::forward_helped(input, stage, received, 0)
    }

    /// [`Header::forward`] for a stage whose helper thread spent `helper_cpu_ns` on the
    /// frame too: the hop's CPU time is both threads'.
    pub fn forward_helped(
        input: &Header,
        stage: StageId,
        received: &Receipt,
        helper_cpu_ns: u64,
    ) -> Header {
        let mut h = *input;
        h.push_hop_cpu(
            stage,
            received.wall_ns,
            crate::monotonic_ns(),
            received.cpu_us_helped(helper_cpu_ns),
        );
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn a_helped_hop_counts_the_helpers_cpu_time() {
        let input = Header::new(3, 0);
        let r = Receipt::now();
        let plain = Header::forward(&input, StageId::Homing, &r);
        let helped = Header::forward_helped(&input, StageId::Homing, &r, 250_000);
        let (a, b) = (plain.hops()[0].cpu_us, helped.hops()[0].cpu_us);
        assert!(b >= a + 250, "{a} µs alone, {b} µs helped");
    }

    #[test]
    fn a_hop_cannot_spend_more_cpu_than_its_threads_had() {
        let mut h = Header::new(1, 0);
        h.push_hop_cpu(StageId::Unwarp, 1_000_000, 1_500_000, 500);
        assert!(h.check().is_ok());
        // Two threads' worth of CPU time, 1 ms of slack for the clocks' granularity, and
        // no more.
        let mut h = Header::new(1, 0);
        h.push_hop_cpu(StageId::Unwarp, 1_000_000, 1_500_000, 2_000);
        assert!(h.check().is_ok());
        h.push_hop_cpu(StageId::Homing, 1_600_000, 1_700_000, 1_201);
        assert_eq!(
            h.check(),
            Err("a hop that spent more CPU time than its threads had")
        );
        // A receipt measures this thread's CPU time.
        let r = Receipt::now();
        let mut x = 1u64;
        for i in 0..3_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let mut h = Header::new(2, r.wall_ns);
        h.push_hop_now(StageId::Graph, &r);
        assert!(h.hops()[0].cpu_us > 0, "{:?}", h.hops()[0]);
        assert!(h.check().is_ok());
    }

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
