//! Each host's CLOCK_MONOTONIC against this one's: a sample's times are moved to the
//! receiving host's clock before anything subtracts them (latency across hosts).
//!
//! Every bridge answers Zenoh queries on `{key prefix}/_bridge/clock/{host}` with its
//! host id, its monotonic clock and its boot id. Every [`PING_EVERY`] a bridge asks all
//! others: a reply read at `t1` to a query sent at `t0` carrying the peer's clock `tp`
//! says the peer's clock reads `tp − (t0 + t1)/2` ahead of ours, give or take half the
//! round trip. Of the pings to one peer the one with the shortest round trip is kept
//! (the estimate is as good as that round trip is short). Two bridges of one boot of
//! one machine share one clock: their offset is exactly 0.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use vg_interfaces::monotonic_ns;
use zenoh::Wait;

/// How often the clocks of the other hosts are asked.
pub const PING_EVERY: Duration = Duration::from_secs(2);

/// One peer's clock against ours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    /// How far the peer's clock reads ahead of ours, ns.
    pub offset_ns: i64,
    /// Half the round trip of the ping it came from: the estimate's bound, ns (0: the
    /// same clock).
    pub uncertainty_ns: u64,
}

impl Offset {
    /// The estimate from one ping: sent at `t0`, answered with `peer_ns`, read at `t1`
    /// (our clock, ns).
    pub fn from_ping(t0: u64, peer_ns: u64, t1: u64) -> Offset {
        let mid = i128::from(t0) + (i128::from(t1) - i128::from(t0)) / 2;
        let offset = (i128::from(peer_ns) - mid).clamp(i128::from(i64::MIN), i128::from(i64::MAX));
        Offset {
            offset_ns: offset as i64,
            uncertainty_ns: t1.saturating_sub(t0) / 2,
        }
    }
}

/// The offsets known, by host id.
#[derive(Debug)]
pub struct Clocks {
    me: u64,
    known: Mutex<BTreeMap<u64, Offset>>,
}

impl Clocks {
    /// No peer's clock known yet; `me` is this host's id.
    pub fn new(me: u64) -> Clocks {
        Clocks {
            me,
            known: Mutex::new(BTreeMap::new()),
        }
    }

    /// The offset to use for samples of host `sender`: its best estimate, 0 until one
    /// is known (and for this host).
    pub fn offset_ns(&self, sender: u64) -> i64 {
        if sender == self.me {
            return 0;
        }
        self.known
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&sender)
            .map_or(0, |o| o.offset_ns)
    }

    /// The estimate of host `sender`, if any.
    pub fn get(&self, sender: u64) -> Option<Offset> {
        self.known
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&sender)
            .copied()
    }

    /// Takes in one estimate; keeps it if it is better (a shorter round trip) than the
    /// one known. Returns whether it was kept.
    pub fn offer(&self, sender: u64, o: Offset) -> bool {
        let mut known = self.known.lock().unwrap_or_else(PoisonError::into_inner);
        let better = known
            .get(&sender)
            .is_none_or(|k| o.uncertainty_ns < k.uncertainty_ns);
        if better {
            known.insert(sender, o);
        }
        better
    }
}

/// This machine's boot id (`/proc/sys/kernel/random/boot_id`): two processes with the
/// same one read the same CLOCK_MONOTONIC.
pub fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

/// A clock reply: host id, monotonic ns, then the boot id's bytes.
fn reply(me: u64, boot: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 + boot.len());
    out.extend_from_slice(&me.to_le_bytes());
    out.extend_from_slice(&monotonic_ns().to_le_bytes());
    out.extend_from_slice(boot.as_bytes());
    out
}

fn parse_reply(b: &[u8]) -> Option<(u64, u64, &[u8])> {
    let id = u64::from_le_bytes(b.get(..8)?.try_into().ok()?);
    let ns = u64::from_le_bytes(b.get(8..16)?.try_into().ok()?);
    Some((id, ns, &b[16..]))
}

/// Starts the clock thread: answers the others' pings, pings them, and says when the
/// bridge has a peer, has none yet, or lost it.
pub fn spawn(
    session: Arc<zenoh::Session>,
    key_prefix: String,
    host: String,
    endpoints: String,
    estimate: bool,
    clocks: Arc<Clocks>,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>> {
    let me = clocks.me;
    let boot = boot_id();
    let own = format!("{key_prefix}/_bridge/clock/{host}");
    let all = format!("{key_prefix}/_bridge/clock/*");
    let key = own.clone();
    let queryable = session
        .declare_queryable(own.clone())
        .callback(move |q| {
            let _ = q.reply(key.clone(), reply(me, &boot)).wait();
        })
        .wait()
        .map_err(|e| anyhow!("declaring the Zenoh queryable {own}: {e}"))?;
    // Estimating on one boot: compare with no boot id, so every peer is pinged.
    let boot = if estimate { String::new() } else { boot_id() };
    Ok(std::thread::Builder::new()
        .name("bridge-clock".into())
        .spawn(move || {
            let _queryable = queryable;
            let started = Instant::now();
            let mut peers_before = 0usize;
            let mut said_none = false;
            let mut said: BTreeMap<u64, Offset> = BTreeMap::new();
            let mut next_ping = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                let peers = session.info().peers_zid().wait().count();
                if peers > 0 && peers_before == 0 {
                    tracing::info!("connected: {peers} peer(s)");
                    said_none = false;
                } else if peers == 0 && peers_before > 0 {
                    tracing::warn!("lost every peer; trying again");
                } else if peers == 0 && !said_none && started.elapsed() >= super::PEER_WAIT {
                    tracing::warn!(
                        "no peer after {} s ({endpoints}); still trying",
                        super::PEER_WAIT.as_secs()
                    );
                    said_none = true;
                }
                peers_before = peers;
                if peers > 0 && Instant::now() >= next_ping {
                    next_ping = Instant::now() + PING_EVERY;
                    ping(&session, &all, me, &boot, &clocks, &mut said);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })?)
}

/// One round of pings to every other bridge.
fn ping(
    session: &zenoh::Session,
    all: &str,
    me: u64,
    boot: &str,
    clocks: &Clocks,
    said: &mut BTreeMap<u64, Offset>,
) {
    let t0 = monotonic_ns();
    let Ok(replies) = session.get(all).timeout(Duration::from_secs(1)).wait() else {
        return;
    };
    while let Ok(reply) = replies.recv() {
        let t1 = monotonic_ns();
        let Ok(sample) = reply.result() else {
            continue;
        };
        let bytes = sample.payload().to_bytes();
        let Some((id, peer_ns, peer_boot)) = parse_reply(&bytes) else {
            continue;
        };
        if id == me {
            continue;
        }
        let o = if !boot.is_empty() && peer_boot == boot.as_bytes() {
            Offset {
                offset_ns: 0,
                uncertainty_ns: 0,
            }
        } else {
            Offset::from_ping(t0, peer_ns, t1)
        };
        if clocks.offer(id, o) && said.get(&id) != Some(&o) {
            let peer = sample.key_expr().as_str().rsplit('/').next().unwrap_or("?");
            if o.uncertainty_ns == 0 {
                tracing::info!("host {peer}: the same machine and boot, the same clock");
            } else {
                tracing::info!(
                    "host {peer}: its clock reads {:+.1} µs from ours, ± {:.1} µs (half the best round trip)",
                    o.offset_ns as f64 / 1e3,
                    o.uncertainty_ns as f64 / 1e3
                );
            }
            said.insert(id, o);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ping_estimates_the_offset_within_half_its_round_trip() {
        // The peer reads 5 ms ahead; the ping takes 400 µs there and back.
        let true_offset = 5_000_000i64;
        let (t0, t1) = (1_000_000u64, 1_400_000u64);
        let peer = (1_150_000 + true_offset) as u64; // answered early in the trip
        let o = Offset::from_ping(t0, peer, t1);
        assert_eq!(o.uncertainty_ns, 200_000);
        assert!((o.offset_ns - true_offset).unsigned_abs() <= o.uncertainty_ns);
        // A peer behind us.
        let o = Offset::from_ping(10_000, 2_000, 10_100);
        assert_eq!(o.offset_ns, -8_050);
    }

    #[test]
    fn the_shortest_round_trip_is_kept() {
        let c = Clocks::new(1);
        assert_eq!(c.offset_ns(2), 0);
        assert!(c.offer(
            2,
            Offset {
                offset_ns: 900,
                uncertainty_ns: 500
            }
        ));
        assert!(!c.offer(
            2,
            Offset {
                offset_ns: 100,
                uncertainty_ns: 800
            }
        ));
        assert!(c.offer(
            2,
            Offset {
                offset_ns: 1_000,
                uncertainty_ns: 50
            }
        ));
        assert_eq!(c.offset_ns(2), 1_000);
        assert_eq!(c.offset_ns(1), 0);
        assert_eq!(c.get(3), None);
    }
}
