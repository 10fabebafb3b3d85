//! What crosses between two hosts' bridges: a sample as the bytes its type uses behind a
//! short envelope, and the simulator's control requests and answers field by field.
//!
//! A sample's envelope is three little-endian u64: the topic's layout fingerprint, the
//! sending host's id and when the sending bridge took the sample in (its
//! CLOCK_MONOTONIC, ns). Then come the sample's bytes up to the end of what it uses
//! ([`AnyBits::used_len`]: a 64×64 frame is its header, its size and 4 096 pixels, not
//! the 640×480 slot).

use std::mem::{align_of, size_of};

use vg_interfaces::messages::{AnyBits, SimControlRequest, SimControlResponse};
use vg_interfaces::{HEADER_VERSION, Header, MAX_HOPS};

/// Bytes of the envelope before a sample's own.
pub const ENVELOPE_LEN: usize = 24;

/// FNV-1a, 64 bit: a fingerprint that is the same on every machine and release.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The layout of `T` as a sentence: the topic, the type's name, size and alignment,
/// the header version and hop capacity. Two builds whose sentences differ for a topic
/// cannot read each other's samples of it.
pub fn layout<T>(topic: &str, payload: &str) -> String {
    format!(
        "{topic}: {payload}, {} bytes, aligned {}, header version {HEADER_VERSION}, {MAX_HOPS} hops",
        size_of::<T>(),
        align_of::<T>()
    )
}

/// The fingerprint of [`layout`].
pub fn fingerprint<T>(topic: &str, payload: &str) -> u64 {
    fnv1a(layout::<T>(topic, payload).as_bytes())
}

/// A host's id on the wire: the fingerprint of its name.
pub fn host_id(host: &str) -> u64 {
    fnv1a(host.as_bytes())
}

/// The envelope and used bytes of `value`.
pub fn encode<T: AnyBits>(fingerprint: u64, sender: u64, received_ns: u64, value: &T) -> Vec<u8> {
    let used = &value.bytes()[..value.used_len().min(size_of::<T>())];
    let mut out = Vec::with_capacity(ENVELOPE_LEN + used.len());
    out.extend_from_slice(&fingerprint.to_le_bytes());
    out.extend_from_slice(&sender.to_le_bytes());
    out.extend_from_slice(&received_ns.to_le_bytes());
    out.extend_from_slice(used);
    out
}

/// A sample as received, before it is checked against its type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope<'a> {
    /// The sender's layout fingerprint of the topic.
    pub fingerprint: u64,
    /// The sending host's id.
    pub sender: u64,
    /// When the sending bridge took the sample in, on the sender's clock, ns.
    pub received_ns: u64,
    /// The sample's used bytes.
    pub used: &'a [u8],
}

/// Why a received sample was not republished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Shorter than an envelope and a header, or longer than the type.
    Size,
    /// Another build's layout of the topic.
    Layout {
        /// The sender's fingerprint.
        theirs: u64,
    },
}

/// Splits a received message of a topic whose samples are `T` and whose layout
/// fingerprint here is `ours`.
pub fn decode<T: AnyBits>(bytes: &[u8], ours: u64) -> Result<Envelope<'_>, Refusal> {
    let word = |i: usize| -> Option<u64> {
        let b = bytes.get(8 * i..8 * i + 8)?;
        Some(u64::from_le_bytes(b.try_into().ok()?))
    };
    let (Some(fingerprint), Some(sender), Some(received_ns)) = (word(0), word(1), word(2)) else {
        return Err(Refusal::Size);
    };
    if fingerprint != ours {
        return Err(Refusal::Layout {
            theirs: fingerprint,
        });
    }
    let used = &bytes[ENVELOPE_LEN..];
    if used.len() < size_of::<Header>() || used.len() > size_of::<T>() {
        return Err(Refusal::Size);
    }
    Ok(Envelope {
        fingerprint,
        sender,
        received_ns,
        used,
    })
}

/// Moves every time of `header` from a clock that reads `offset_ns` ahead of ours to
/// ours; times of 0 (never set) stay 0.
pub fn shift_times(header: &mut Header, offset_ns: i64) {
    let shift = |t: &mut u64| {
        if *t != 0 {
            *t = t.saturating_add_signed(-offset_ns);
        }
    };
    shift(&mut header.capture_ns);
    let n = (header.hop_count as usize).min(MAX_HOPS);
    for hop in &mut header.hops[..n] {
        shift(&mut hop.received_ns);
        shift(&mut hop.sent_ns);
    }
}

/// A control request's 32 bytes.
pub fn encode_request(r: &SimControlRequest) -> Vec<u8> {
    let mut out = Vec::with_capacity(32);
    out.extend_from_slice(&r.command.to_le_bytes());
    out.extend_from_slice(&r.reserved.to_le_bytes());
    for x in [r.x_m, r.y_m, r.heading_rad] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// A control request from its 32 bytes (checked by the simulator's server, as every
/// request is).
pub fn decode_request(b: &[u8]) -> Option<SimControlRequest> {
    if b.len() != 32 {
        return None;
    }
    let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    let f64_at = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().unwrap_or_default());
    Some(SimControlRequest {
        command: u32_at(0),
        reserved: u32_at(4),
        x_m: f64_at(8),
        y_m: f64_at(16),
        heading_rad: f64_at(24),
    })
}

/// A control answer's 48 bytes.
pub fn encode_response(r: &SimControlResponse) -> Vec<u8> {
    let mut out = Vec::with_capacity(48);
    out.push(r.ok);
    out.push(r.paused);
    out.extend_from_slice(&r.reserved);
    out.extend_from_slice(&r.next_seq.to_le_bytes());
    for x in [r.x_m, r.y_m, r.heading_rad, r.sim_time_s] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// A control answer from its 48 bytes.
pub fn decode_response(b: &[u8]) -> Option<SimControlResponse> {
    if b.len() != 48 {
        return None;
    }
    let at = |i: usize| -> [u8; 8] { b[i..i + 8].try_into().unwrap_or_default() };
    let mut reserved = [0; 6];
    reserved.copy_from_slice(&b[2..8]);
    Some(SimControlResponse {
        ok: b[0],
        paused: b[1],
        reserved,
        next_seq: u64::from_le_bytes(at(8)),
        x_m: f64::from_le_bytes(at(16)),
        y_m: f64::from_le_bytes(at(24)),
        heading_rad: f64::from_le_bytes(at(32)),
        sim_time_s: f64::from_le_bytes(at(40)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vg_interfaces::messages::{CameraFrame, MotionCommand, RingView, SimCommand};
    use vg_interfaces::{StageId, topics};

    #[test]
    fn a_sample_crosses_as_its_used_bytes() {
        let mut h = Header::new(7, 1_000);
        h.push_hop(StageId::Sim, 1_000, 2_000);
        let ring = RingView::new(h, &[0.5; 72]).expect("ring");
        let fp = fingerprint::<RingView>(topics::VISION_RING.name, "RingView");
        let bytes = encode(fp, host_id("robot"), 2_500, &ring);
        assert_eq!(bytes.len(), ENVELOPE_LEN + size_of::<Header>() + 8 + 4 * 72);
        let e = decode::<RingView>(&bytes, fp).expect("decodes");
        assert_eq!((e.sender, e.received_ns), (host_id("robot"), 2_500));
        assert_eq!(e.used, &ring.bytes()[..e.used.len()]);
        // Another build's layout is refused, and so is a message cut short.
        assert_eq!(
            decode::<RingView>(&bytes, fp ^ 1),
            Err(Refusal::Layout { theirs: fp })
        );
        assert_eq!(
            decode::<RingView>(&bytes[..ENVELOPE_LEN + 10], fp),
            Err(Refusal::Size)
        );
        assert_eq!(decode::<RingView>(&bytes[..5], fp), Err(Refusal::Size));
        // A message longer than the type.
        let mut long = bytes.clone();
        long.resize(ENVELOPE_LEN + size_of::<RingView>() + 1, 0);
        assert_eq!(decode::<RingView>(&long, fp), Err(Refusal::Size));
    }

    #[test]
    fn fingerprints_tell_layouts_apart() {
        let a = fingerprint::<RingView>(topics::VISION_RING.name, "RingView");
        assert_eq!(
            a,
            fingerprint::<RingView>(topics::VISION_RING.name, "RingView")
        );
        assert_ne!(
            a,
            fingerprint::<MotionCommand>(topics::VISION_RING.name, "RingView")
        );
        assert_ne!(
            a,
            fingerprint::<RingView>(topics::HOMING_GOAL.name, "RingView")
        );
        assert!(
            layout::<CameraFrame>(topics::CAMERA_FRAME.name, "CameraFrame")
                .contains("307424 bytes")
        );
    }

    #[test]
    fn times_move_to_the_receivers_clock() {
        let mut h = Header::new(1, 10_000);
        h.push_hop(StageId::Sim, 10_000, 12_000);
        h.push_hop(StageId::Unwarp, 0, 0);
        shift_times(&mut h, 4_000);
        assert_eq!(h.capture_ns, 6_000);
        assert_eq!((h.hops[0].received_ns, h.hops[0].sent_ns), (6_000, 8_000));
        assert_eq!((h.hops[1].received_ns, h.hops[1].sent_ns), (0, 0));
        shift_times(&mut h, -4_000);
        assert_eq!(h.capture_ns, 10_000);
    }

    #[test]
    fn control_requests_and_answers_round_trip() {
        let r = SimControlRequest::teleport(0.25, -0.5, 1.5);
        assert_eq!(decode_request(&encode_request(&r)), Some(r));
        let s = SimControlRequest::simple(SimCommand::Pause);
        assert_eq!(decode_request(&encode_request(&s)), Some(s));
        assert_eq!(decode_request(&[0; 31]), None);
        let a = SimControlResponse {
            ok: 1,
            paused: 0,
            reserved: [0; 6],
            next_seq: 99,
            x_m: 0.1,
            y_m: 0.2,
            heading_rad: -3.0,
            sim_time_s: 12.5,
        };
        assert_eq!(decode_response(&encode_response(&a)), Some(a));
        assert_eq!(decode_response(&[1; 47]), None);
    }
}
