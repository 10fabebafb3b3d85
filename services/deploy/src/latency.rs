//! Latency of the loop from the hop trace every sample carries (docs/architecture.md): a stage's
//! latency is from the previous hop's send (the capture, for the first) to its own send,
//! so the stages of a frame add up to its end-to-end latency, capture to the last send.

use hdrhistogram::Histogram;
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
    /// CPU time its thread spent on the frame (the hop's `cpu_us`; the source's: from
    /// the capture), a part of `compute` — the rest is waiting or being preempted.
    pub cpu: Percentiles,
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
    /// The part of the loop's time spent between stages (transport, 0–1): all frames'
    /// transport over all frames' end-to-end latency. A mean: every late sample counts.
    pub transport_share: f64,
    /// The typical frame's share (0–1): the stages' transport medians, summed, over the
    /// end-to-end median (hops of 70–100 µs, ≈ 270 µs in all, in a loop whose median is
    /// 634 µs: 0.43). Unlike `transport_share`, a few late samples do not move it.
    pub transport_p50_share: f64,
}

/// One latency's distribution, µs, in bounded memory: exact to the microsecond up to
/// 2 048 µs and to 1 part in 1 000 above (an HDR histogram of three significant
/// digits), so a run of hours holds as much as a run of seconds.
#[derive(Debug, Clone)]
pub struct Distribution(Histogram<u32>);

/// The histogram's initial range, µs (it grows when a larger latency comes).
const INITIAL_MAX_US: u64 = 100_000;
/// Latencies above an hour (clocks that disagree) are counted as an hour, which bounds
/// the histogram's growth: about 23 000 four-byte counters at most.
const MAX_US: u64 = 3_600_000_000;

impl Distribution {
    fn new() -> Distribution {
        // 1 µs to 100 ms at three significant digits: valid bounds by construction.
        let mut h = Histogram::new_with_bounds(1, INITIAL_MAX_US, 3)
            .expect("1 µs to 100 ms at three digits are valid histogram bounds");
        h.auto(true);
        Distribution(h)
    }

    fn record_ns(&mut self, ns: u64) {
        let us = (ns.saturating_add(500) / 1000).min(MAX_US);
        if self.0.record(us).is_err() {
            // Only when growing fails (a 32-bit target): counted at the range's top.
            self.0.saturating_record(us);
        }
    }

    /// Latencies recorded.
    pub fn len(&self) -> u64 {
        self.0.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The `q`-quantile (nearest rank, as `vg_eval::stats::quantile`), µs; 0 when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        self.0.value_at_quantile(q) as f64
    }

    /// The largest, µs; 0 when empty.
    pub fn max_us(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        self.0.max() as f64
    }

    /// Every value recorded with how many times, ascending: (µs, count).
    pub fn counts(&self) -> Vec<(f64, u64)> {
        self.0
            .iter_recorded()
            .map(|v| (v.value_iterated_to() as f64, v.count_since_last_iteration()))
            .collect()
    }

    fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50_us: self.quantile(0.5),
            p99_us: self.quantile(0.99),
            max_us: self.max_us(),
        }
    }
}

#[derive(Debug, Clone)]
struct Stage {
    id: StageId,
    total: Distribution,
    compute: Distribution,
    transport: Distribution,
    cpu: Distribution,
}

/// Latencies collected frame by frame, into distributions of a bounded size.
#[derive(Debug, Clone)]
pub struct LatencyLog {
    end_to_end: Distribution,
    /// In the order stages were first seen.
    stages: Vec<Stage>,
    last_seq: Option<u64>,
    dropped: u64,
    first_capture_ns: Option<u64>,
    last_capture_ns: u64,
    /// Σ transport and Σ end-to-end over the frames, ns.
    transport_ns: u128,
    end_to_end_ns: u128,
}

impl Default for LatencyLog {
    fn default() -> LatencyLog {
        LatencyLog::new()
    }
}

impl LatencyLog {
    /// An empty log.
    pub fn new() -> LatencyLog {
        LatencyLog {
            end_to_end: Distribution::new(),
            stages: Vec::new(),
            last_seq: None,
            dropped: 0,
            first_capture_ns: None,
            last_capture_ns: 0,
            transport_ns: 0,
            end_to_end_ns: 0,
        }
    }

    /// Adds one frame's trace (a sample at the end of the loop).
    pub fn add(&mut self, header: &Header) {
        let hops = header.hops();
        let Some(last) = hops.last() else {
            return;
        };
        let end_to_end = last.sent_ns.saturating_sub(header.capture_ns);
        self.end_to_end.record_ns(end_to_end);
        self.end_to_end_ns += u128::from(end_to_end);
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
                        total: Distribution::new(),
                        compute: Distribution::new(),
                        transport: Distribution::new(),
                        cpu: Distribution::new(),
                    });
                    self.stages.len() - 1
                }
            };
            self.transport_ns += u128::from(transport);
            let s = &mut self.stages[i];
            s.total.record_ns(transport + compute);
            s.compute.record_ns(compute);
            s.transport.record_ns(transport);
            s.cpu.record_ns(u64::from(hop.cpu_us) * 1000);
        }
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.end_to_end.len() as usize
    }

    /// The percentiles of everything added.
    pub fn report(&self) -> Latency {
        let end_to_end = self.end_to_end.percentiles();
        let stages: Vec<StageLatency> = self
            .stages
            .iter()
            .map(|s| {
                let p = s.total.percentiles();
                StageLatency {
                    stage: s.id.name().to_owned(),
                    p50_us: p.p50_us,
                    p99_us: p.p99_us,
                    max_us: p.max_us,
                    compute: s.compute.percentiles(),
                    transport: s.transport.percentiles(),
                    cpu: s.cpu.percentiles(),
                }
            })
            .collect();
        let transport_p50_us: f64 = stages.iter().map(|s| s.transport.p50_us).sum();
        Latency {
            frames: self.frames(),
            end_to_end,
            transport_p50_share: if end_to_end.p50_us > 0.0 {
                (transport_p50_us / end_to_end.p50_us).min(1.0)
            } else {
                0.0
            },
            stages,
            rate_hz: match self.first_capture_ns {
                Some(f) if self.frames() > 1 && self.last_capture_ns > f => {
                    (self.frames() - 1) as f64 / ((self.last_capture_ns - f) as f64 / 1e9)
                }
                _ => 0.0,
            },
            dropped: self.dropped,
            transport_share: if self.end_to_end_ns > 0 {
                (self.transport_ns as f64 / self.end_to_end_ns as f64).min(1.0)
            } else {
                0.0
            },
        }
    }

    /// Each stage's latency distribution and the end-to-end one.
    pub fn series(&self) -> Vec<(String, &Distribution)> {
        let mut series: Vec<(String, &Distribution)> = self
            .stages
            .iter()
            .map(|s| (s.id.name().to_owned(), &s.total))
            .collect();
        series.push(("end to end".to_owned(), &self.end_to_end));
        series
    }
}

/// One class of frames of a [`GoalSplit`]: how many, their end-to-end latency and the
/// homing stage's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalClass {
    /// Frames of the class.
    pub frames: usize,
    /// Capture to the last stage's send.
    pub end_to_end: Percentiles,
    /// The homing stage (transport to it, compute in it); `None` without frames.
    pub homing: Option<StageLatency>,
}

/// Frames that home to a goal they have just been given against frames that home to a
/// goal held from earlier frames (`vg trace`'s `goal_change`): whether preparing a new
/// goal costs the loop anything.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalChange {
    /// The first frame homing to each goal (after no goal, or another).
    pub new_goal: GoalClass,
    /// The frames after it, homing to the same goal.
    pub held_goal: GoalClass,
}

/// One class of a [`GoalChange`] in the flat form of `vg trace --json`'s `homing`
/// (`new_goal`, `goal_active`); `null`s without frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalFigures {
    /// Frames of the class.
    pub frames: usize,
    /// Homing's compute, median.
    pub compute_p50_us: Option<f64>,
    /// Capture to the last stage's send, median.
    pub end_to_end_p50_us: Option<f64>,
    /// The same, 99th percentile.
    pub end_to_end_p99_us: Option<f64>,
}

/// A new goal's frames against the frames homing to a goal already held, with the two
/// ratios (new / active) the goal change's cost is judged by.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HomingGoals {
    /// The first frame homing to each goal.
    pub new_goal: GoalFigures,
    /// The frames after it homing to the same goal.
    pub goal_active: GoalFigures,
    /// Homing's compute median, new goal / goal active.
    pub compute_ratio: Option<f64>,
    /// End-to-end median, new goal / goal active.
    pub end_to_end_ratio: Option<f64>,
}

impl GoalChange {
    /// The flat form (`vg trace --json`'s `homing`).
    pub fn homing(&self) -> HomingGoals {
        let figures = |c: &GoalClass| {
            let any = c.frames > 0;
            GoalFigures {
                frames: c.frames,
                compute_p50_us: c.homing.as_ref().map(|h| h.compute.p50_us),
                end_to_end_p50_us: any.then_some(c.end_to_end.p50_us),
                end_to_end_p99_us: any.then_some(c.end_to_end.p99_us),
            }
        };
        let (new_goal, goal_active) = (figures(&self.new_goal), figures(&self.held_goal));
        let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        HomingGoals {
            compute_ratio: ratio(new_goal.compute_p50_us, goal_active.compute_p50_us),
            end_to_end_ratio: ratio(new_goal.end_to_end_p50_us, goal_active.end_to_end_p50_us),
            new_goal,
            goal_active,
        }
    }
}

/// Sorts frames into a [`GoalChange`] by the homing vectors (active, goal id) of their
/// sequence numbers: a frame whose vector is active for another goal than the vector
/// before it is a new goal's first. Frames without homing are in neither class; the
/// first vector seen is not classed (what came before it is unknown).
#[derive(Debug, Clone, Default)]
pub struct GoalSplit {
    last: Option<(bool, u64)>,
    /// Sequence number → whether its goal is new, until its frame comes.
    pending: std::collections::BTreeMap<u64, bool>,
    new_goal: LatencyLog,
    held_goal: LatencyLog,
}

/// Vectors waiting for their frame at most (a frame that never ends the loop is dropped
/// from the split with the oldest).
const GOAL_SPLIT_PENDING: usize = 256;

impl GoalSplit {
    /// Notes the homing vector of frame `seq` (take a frame's vector before its end).
    pub fn vector(&mut self, seq: u64, active: bool, goal_id: u64) {
        if let Some((was_active, was_goal)) = self.last
            && active
        {
            self.pending.insert(seq, !was_active || was_goal != goal_id);
            while self.pending.len() > GOAL_SPLIT_PENDING {
                self.pending.pop_first();
            }
        }
        self.last = Some((active, goal_id));
    }

    /// Adds a frame's trace (a sample at the end of the loop) to its class, if its
    /// vector was seen.
    pub fn frame(&mut self, header: &Header) {
        match self.pending.remove(&header.seq) {
            Some(true) => self.new_goal.add(header),
            Some(false) => self.held_goal.add(header),
            None => {}
        }
    }

    /// The two classes.
    pub fn report(&self) -> GoalChange {
        let class = |log: &LatencyLog| {
            let r = log.report();
            GoalClass {
                frames: r.frames,
                end_to_end: r.end_to_end,
                homing: r
                    .stages
                    .into_iter()
                    .find(|s| s.stage == StageId::Homing.name()),
            }
        };
        GoalChange {
            new_goal: class(&self.new_goal),
            held_goal: class(&self.held_goal),
        }
    }
}

/// Frames kept for a trace file at most (an hour at 30 Hz; the rest are counted).
pub const MAX_TRACE_FRAMES: usize = 108_000;

/// The hop traces of frames as Chrome trace-event JSON, which Perfetto and
/// `chrome://tracing` open (`vg trace --perfetto`): one track per stage ("process"
/// `vg-<stage>`) with a compute slice per frame, transport slices on a track of their
/// own (one row per receiving stage), and each frame's slices joined by a flow. Times
/// are µs on CLOCK_MONOTONIC; a frame's slices tile its end-to-end latency, capture to
/// the last send.
pub fn chrome_trace(frames: &[Header]) -> serde_json::Value {
    use serde_json::json;
    // pid 1: transport; pid 10 + stage id: each stage.
    const TRANSPORT_PID: u32 = 1;
    let us = |ns: u64| ns as f64 / 1000.0;
    let mut events = vec![
        json!({"ph": "M", "name": "process_name", "pid": TRANSPORT_PID,
        "args": {"name": "transport"}}),
    ];
    let mut named = std::collections::BTreeSet::new();
    for h in frames {
        let mut prev = h.capture_ns;
        let mut slices = Vec::new();
        for hop in h.hops() {
            let Some(stage) = StageId::from_u32(hop.stage) else {
                continue;
            };
            let pid = 10 + hop.stage;
            if named.insert(hop.stage) {
                events.push(json!({"ph": "M", "name": "process_name", "pid": pid,
                    "args": {"name": format!("vg-{}", stage.name())}}));
                events.push(
                    json!({"ph": "M", "name": "thread_name", "pid": TRANSPORT_PID,
                    "tid": pid, "args": {"name": format!("to {}", stage.name())}}),
                );
            }
            // The source's compute runs from the capture; a later stage's from receipt.
            let received = if slices.is_empty() {
                h.capture_ns
            } else {
                hop.received_ns.max(prev)
            };
            if received > prev {
                slices.push((
                    TRANSPORT_PID,
                    pid,
                    "transport",
                    stage.name(),
                    prev,
                    received,
                ));
            }
            let sent = hop.sent_ns.max(received);
            slices.push((pid, pid, "compute", stage.name(), received, sent));
            prev = sent;
        }
        let last = slices.len();
        for (k, (pid, tid, cat, stage, from, to)) in slices.into_iter().enumerate() {
            events.push(
                json!({"ph": "X", "name": format!("{cat} {stage}"), "cat": cat,
                "pid": pid, "tid": tid, "ts": us(from), "dur": us(to) - us(from),
                "args": {"seq": h.seq}}),
            );
            // The frame's flow: from its first slice through each next one.
            let ph = match k {
                0 => "s",
                k if k + 1 == last => "f",
                _ => "t",
            };
            if last > 1 {
                events.push(
                    json!({"ph": ph, "name": "frame", "cat": "frame", "id": h.seq,
                    "pid": pid, "tid": tid, "ts": us(from), "bp": "e"}),
                );
            }
        }
    }
    json!({"traceEvents": events, "displayTimeUnit": "ns"})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_goals_first_frame_is_told_from_the_frames_that_hold_it() {
        let mut split = GoalSplit::default();
        // (active, goal) of frames 0..: unknown start, none, goal 4 ×3, goal 9 ×2,
        // none, goal 9 again.
        let vectors = [
            (true, 4),
            (false, 0),
            (true, 4),
            (true, 4),
            (true, 4),
            (true, 9),
            (true, 9),
            (false, 0),
            (true, 9),
        ];
        for (k, &(active, goal)) in vectors.iter().enumerate() {
            let k = k as u64;
            split.vector(k, active, goal);
            let mut h = Header::new(k, 1_000_000);
            // New goals' frames take 300 µs in homing, the others 100 µs.
            let homing = if [2, 5, 8].contains(&k) {
                300_000
            } else {
                100_000
            };
            h.push_hop(StageId::Sim, 900_000, 1_100_000);
            h.push_hop(StageId::Homing, 1_110_000, 1_110_000 + homing);
            split.frame(&h);
        }
        let r = split.report();
        assert_eq!((r.new_goal.frames, r.held_goal.frames), (3, 3));
        let compute = |c: &GoalClass| c.homing.as_ref().map(|h| h.compute.p50_us);
        assert_eq!(compute(&r.new_goal), Some(300.0));
        assert_eq!(compute(&r.held_goal), Some(100.0));
        assert_eq!(r.new_goal.end_to_end.p50_us, 410.0);
        // The flat form: the same figures, and the ratios of new to active.
        let h = r.homing();
        assert_eq!((h.new_goal.frames, h.goal_active.frames), (3, 3));
        assert_eq!(h.new_goal.compute_p50_us, Some(300.0));
        assert_eq!(h.goal_active.end_to_end_p50_us, Some(210.0));
        assert_eq!(h.compute_ratio, Some(3.0));
        assert_eq!(h.end_to_end_ratio, Some(410.0 / 210.0));
        // No frames: nothing to say, no ratio.
        let none = GoalSplit::default().report().homing();
        assert_eq!(none.new_goal.end_to_end_p50_us, None);
        assert_eq!(none.end_to_end_ratio, None);
    }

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
        // Transport: 10 µs to unwarp and 80 µs to the graph of each frame's 400 + k µs.
        let e2e: f64 = (0..100).map(|k| 400.0 + f64::from(k)).sum();
        assert!(
            (r.transport_share - 90.0 * 100.0 / e2e).abs() < 1e-9,
            "{}",
            r.transport_share
        );
        // The typical frame: 10 + 80 µs of transport against the 449 µs median.
        assert!((r.transport_p50_share - 90.0 / 449.0).abs() < 1e-9);
    }

    #[test]
    fn a_few_late_samples_weigh_in_the_mean_share_and_not_the_median_one() {
        let mut log = LatencyLog::new();
        for k in 0..100u64 {
            // 10 µs between the stages of most frames; 5 ms for one frame in ten.
            let transport = if k % 10 == 0 { 5_000_000 } else { 10_000 };
            let t0 = k * 33_000_000;
            let mut h = Header::new(k, t0);
            h.push_hop(StageId::Sim, t0, t0 + 90_000);
            h.push_hop(
                StageId::Graph,
                t0 + 90_000 + transport,
                t0 + 190_000 + transport,
            );
            log.add(&h);
        }
        let r = log.report();
        assert_eq!(r.stages[1].transport.p50_us, 10.0);
        assert_eq!(r.end_to_end.p50_us, 200.0);
        assert!((r.transport_p50_share - 0.05).abs() < 1e-9);
        // All frames: 90 × 10 µs + 10 × 5 ms of transport over 90 × 200 µs + 10 × 5.19 ms.
        let mean = (90.0 * 10.0 + 10.0 * 5000.0) / (90.0 * 200.0 + 10.0 * 5190.0);
        assert!(
            (r.transport_share - mean).abs() < 1e-9,
            "{}",
            r.transport_share
        );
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

    #[test]
    fn long_latencies_keep_three_digits_and_the_log_stays_its_size() {
        let mut log = LatencyLog::new();
        // Half a million frames (4.6 h at 30 Hz), end to end 1 ms to 1.5 s.
        let n = 500_000u64;
        for k in 0..n {
            let mut h = Header::new(k, 0);
            h.push_hop(StageId::Sim, 0, 1_000_000 + k * 3_000);
            log.add(&h);
        }
        let r = log.report();
        assert_eq!(r.frames, n as usize);
        // The exact median is 1 ms + 249 999 × 3 µs = 750.997 ms.
        let exact = 1_000.0 + 249_999.0 * 3.0;
        assert!(
            (r.end_to_end.p50_us - exact).abs() / exact < 1e-3,
            "{:?}",
            r.end_to_end
        );
        let max = 1_000.0 + (n - 1) as f64 * 3.0;
        assert!(
            (r.end_to_end.max_us - max).abs() / max < 1e-3,
            "{:?}",
            r.end_to_end
        );
        // Its memory: distinct buckets recorded, not frames.
        let (_, d) = &log.series()[1];
        assert!(d.counts().len() < 20_000, "{}", d.counts().len());
    }

    /// Checks a Chrome trace: every frame's slices tile capture → last send within
    /// 1 µs, compute and transport alternate, and a flow joins them. Returns the frames.
    pub(crate) fn check_tiling(trace: &serde_json::Value, frames: &[Header]) -> usize {
        let events = trace["traceEvents"].as_array().expect("events");
        let mut checked = 0;
        for h in frames {
            let mut slices: Vec<(f64, f64, String)> = events
                .iter()
                .filter(|e| e["ph"] == "X" && e["args"]["seq"] == h.seq)
                .map(|e| {
                    (
                        e["ts"].as_f64().expect("ts"),
                        e["dur"].as_f64().expect("dur"),
                        e["cat"].as_str().expect("cat").to_owned(),
                    )
                })
                .collect();
            slices.sort_by(|a, b| a.0.total_cmp(&b.0));
            let Some(last) = h.hops().last() else {
                continue;
            };
            let (start, end) = (h.capture_ns as f64 / 1e3, last.sent_ns as f64 / 1e3);
            assert!(
                (slices[0].0 - start).abs() < 1.0,
                "frame {} starts late",
                h.seq
            );
            for w in slices.windows(2) {
                assert!(
                    (w[0].0 + w[0].1 - w[1].0).abs() < 1.0,
                    "a gap in frame {}",
                    h.seq
                );
            }
            let total: f64 = slices.iter().map(|s| s.1).sum();
            assert!(
                (total - (end - start)).abs() < 1.0,
                "frame {}: {total} vs {}",
                h.seq,
                end - start
            );
            let flows = events
                .iter()
                .filter(|e| e["cat"] == "frame" && e["id"] == h.seq)
                .count();
            assert_eq!(
                flows,
                slices.len(),
                "frame {}: a flow step per slice",
                h.seq
            );
            checked += 1;
        }
        checked
    }

    #[test]
    fn a_chrome_trace_tiles_each_frame() {
        let frames: Vec<Header> = (0..20u64)
            .map(|k| {
                let t = 1_000_000_000 + k * 33_000_000;
                let mut h = Header::new(k, t);
                h.push_hop(StageId::Sim, t - 5_000, t + 250_123);
                h.push_hop(StageId::Unwarp, t + 330_456, t + 355_000 + k * 10);
                h.push_hop(StageId::Homing, t + 420_000, t + 433_000);
                h.push_hop(StageId::Graph, t + 500_000, t + 515_777);
                h
            })
            .collect();
        let trace = chrome_trace(&frames);
        assert_eq!(check_tiling(&trace, &frames), 20);
        // Named tracks: one per stage and the transport one.
        let names: Vec<&str> = trace["traceEvents"]
            .as_array()
            .expect("events")
            .iter()
            .filter(|e| e["name"] == "process_name")
            .filter_map(|e| e["args"]["name"].as_str())
            .collect();
        assert_eq!(
            names,
            ["transport", "vg-sim", "vg-unwarp", "vg-homing", "vg-graph"]
        );
    }
}
