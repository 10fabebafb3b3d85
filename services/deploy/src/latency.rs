//! Latency of the loop from the hop trace every sample carries (docs/architecture.md): a stage's
//! latency is from the previous hop's send (the capture, for the first) to its own send,
//! so the stages of a frame add up to its end-to-end latency, capture to the last send.

use serde::Serialize;
use vg_interfaces::{Header, StageId};

/// Percentiles of one latency, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// One stage's latency: from the previous stage's send to its own, split into transport
/// (previous send to this stage's receipt) and compute (receipt to send).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageLatency {
    /// The stage's name (`sim`, `unwarp`, …).
    pub stage: String,
    /// Its median.
    pub p50_us: f64,
    /// Its 99th percentile.
    pub p99_us: f64,
    /// Its largest.
    pub max_us: f64,
    /// Inside the stage (the source's: capture to send).
    pub compute: Percentiles,
    /// On the way to it (zero for the source).
    pub transport: Percentiles,
}

/// The latency report (docs/json.md, `vg trace`; `latency` in `vg run`'s summary).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Latency {
    /// Frames measured.
    pub frames: usize,
    /// Capture to the last stage's send.
    pub end_to_end: Percentiles,
    /// Each stage, in loop order.
    pub stages: Vec<StageLatency>,
    /// Frames per second over the capture times seen.
    pub rate_hz: f64,
    /// Frames missing between the first and last seen (gaps in sequence numbers).
    pub dropped: u64,
}

#[derive(Debug, Clone)]
struct Stage {
    id: StageId,
    total: Vec<u64>,
    compute: Vec<u64>,
    transport: Vec<u64>,
}

/// Latencies collected frame by frame.
#[derive(Debug, Clone, Default)]
pub struct LatencyLog {
    end_to_end_ns: Vec<u64>,
    /// In the order stages were first seen.
    stages: Vec<Stage>,
    last_seq: Option<u64>,
    dropped: u64,
    first_capture_ns: Option<u64>,
    last_capture_ns: u64,
}

impl LatencyLog {
    /// An empty log.
    pub fn new() -> LatencyLog {
        LatencyLog::default()
    }

    /// Adds one frame's trace (a sample at the end of the loop).
    pub fn add(&mut self, header: &Header) {
        let hops = header.hops();
        let Some(last) = hops.last() else {
            return;
        };
        self.end_to_end_ns
            .push(last.sent_ns.saturating_sub(header.capture_ns));
        if let Some(l) = self.last_seq
            && header.seq > l + 1
        {
            self.dropped += header.seq - l - 1;
        }
        self.last_seq = Some(header.seq);
        self.first_capture_ns.get_or_insert(header.capture_ns);
        self.last_capture_ns = header.capture_ns;
        let mut prev: Option<u64> = None;
        for hop in hops {
            let Some(id) = StageId::from_u32(hop.stage) else {
                continue;
            };
            let (transport, compute) = match prev {
                None => (0, hop.sent_ns.saturating_sub(header.capture_ns)),
                Some(p) => (
                    hop.received_ns.saturating_sub(p),
                    hop.sent_ns.saturating_sub(hop.received_ns),
                ),
            };
            prev = Some(hop.sent_ns);
            let i = match self.stages.iter().position(|s| s.id == id) {
                Some(i) => i,
                None => {
                    self.stages.push(Stage {
                        id,
                        total: Vec::new(),
                        compute: Vec::new(),
                        transport: Vec::new(),
                    });
                    self.stages.len() - 1
                }
            };
            let s = &mut self.stages[i];
            s.total.push(transport + compute);
            s.compute.push(compute);
            s.transport.push(transport);
        }
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.end_to_end_ns.len()
    }

    /// The percentiles of everything added.
    pub fn report(&self) -> Latency {
        Latency {
            frames: self.frames(),
            end_to_end: percentiles(&self.end_to_end_ns),
            stages: self
                .stages
                .iter()
                .map(|s| {
                    let p = percentiles(&s.total);
                    StageLatency {
                        stage: s.id.name().to_owned(),
                        p50_us: p.p50_us,
                        p99_us: p.p99_us,
                        max_us: p.max_us,
                        compute: percentiles(&s.compute),
                        transport: percentiles(&s.transport),
                    }
                })
                .collect(),
            rate_hz: match self.first_capture_ns {
                Some(f) if self.frames() > 1 && self.last_capture_ns > f => {
                    (self.frames() - 1) as f64 / ((self.last_capture_ns - f) as f64 / 1e9)
                }
                _ => 0.0,
            },
            dropped: self.dropped,
        }
    }

    /// Each stage's latencies and the end-to-end ones, sorted, in µs.
    pub fn series(&self) -> Vec<(String, Vec<f64>)> {
        let mut series: Vec<(String, Vec<f64>)> = self
            .stages
            .iter()
            .map(|s| (s.id.name().to_owned(), to_us_sorted(&s.total)))
            .collect();
        series.push(("end to end".to_owned(), to_us_sorted(&self.end_to_end_ns)));
        series
    }
}

fn to_us_sorted(ns: &[u64]) -> Vec<f64> {
    let mut v: Vec<f64> = ns.iter().map(|&n| n as f64 / 1000.0).collect();
    v.sort_by(f64::total_cmp);
    v
}

use vg_eval::stats::quantile;

fn percentiles(ns: &[u64]) -> Percentiles {
    let v = to_us_sorted(ns);
    Percentiles {
        p50_us: quantile(&v, 0.5).unwrap_or(0.0),
        p99_us: quantile(&v, 0.99).unwrap_or(0.0),
        max_us: v.last().copied().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_add_up_to_the_end_to_end_latency() {
        let mut log = LatencyLog::new();
        for k in 0..100u64 {
            let mut h = Header::new(k, 1_000_000);
            h.push_hop(StageId::Sim, 900_000, 1_000_000 + 200_000);
            h.push_hop(StageId::Unwarp, 1_210_000, 1_220_000 + k * 1000);
            h.push_hop(StageId::Graph, 1_300_000 + k * 1000, 1_400_000 + k * 1000);
            log.add(&h);
        }
        let r = log.report();
        assert_eq!(r.frames, 100);
        let names: Vec<&str> = r.stages.iter().map(|s| s.stage.as_str()).collect();
        assert_eq!(names, ["sim", "unwarp", "graph"]);
        assert_eq!(r.stages[0].p50_us, 200.0);
        // Unwarp: 20 µs + k µs; the median of k = 0…99 is 49 (nearest rank 50).
        assert_eq!(r.stages[1].p50_us, 69.0);
        assert_eq!(r.stages[2].max_us, 180.0);
        assert_eq!(r.end_to_end.p50_us, 449.0);
        assert_eq!(r.end_to_end.max_us, 499.0);
        assert_eq!(r.end_to_end.p99_us, 498.0);
        // Unwarp: 10 µs on the way from the sim, 10 + k µs inside; the sim's compute is
        // from capture to send.
        assert_eq!(r.stages[1].transport.max_us, 10.0);
        assert_eq!(r.stages[1].compute.p50_us, 59.0);
        assert_eq!(r.stages[0].compute.p50_us, 200.0);
        assert_eq!(r.stages[0].transport.max_us, 0.0);
        assert_eq!(r.dropped, 0);
    }

    #[test]
    fn gaps_in_sequence_numbers_are_dropped_frames() {
        let mut log = LatencyLog::new();
        for k in [0u64, 1, 2, 5, 6, 10] {
            let mut h = Header::new(k, k * 33_000_000);
            h.push_hop(StageId::Sim, 0, k * 33_000_000 + 1000);
            log.add(&h);
        }
        let r = log.report();
        assert_eq!(r.dropped, 5);
        // 6 frames over 10 periods of 33 ms.
        assert!((r.rate_hz - 5.0 / 0.33).abs() < 1e-6, "{}", r.rate_hz);
    }
}
