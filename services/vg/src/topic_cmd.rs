//! `vg topic list | echo | hz`: introspection of a running deployment's bus.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;
use vg_interfaces::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, GraphEventKind, HomingGoal, HomingVector,
    Message, MotionCommand, RingView, SensorReading, SimPose, TrialReport, TrialState,
};
use vg_interfaces::topics::{self, Topic};
use vg_interfaces::{ZeroCopySend, with_topic};
use vg_node::bus::{Bus, services, wait_timeout};

use crate::error::input;

/// One readable line of a sample.
pub trait Describe: Message {
    /// The payload in a few words.
    fn describe(&self) -> String;
}

impl Describe for CameraFrame {
    fn describe(&self) -> String {
        let (w, h) = (self.width_px(), self.height_px());
        match self.image() {
            Ok(px) => {
                let mean = px.iter().map(|&p| f64::from(p)).sum::<f64>() / px.len().max(1) as f64;
                format!("{w}x{h} grey, mean {mean:.1}")
            }
            Err(e) => format!("malformed: {e}"),
        }
    }
}

impl Describe for RingView {
    fn describe(&self) -> String {
        let r = self.samples();
        let (lo, hi) = r
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        format!("{} samples in [{lo:.3}, {hi:.3}]", r.len())
    }
}

impl Describe for HomingGoal {
    fn describe(&self) -> String {
        match self.command() {
            Some(vg_interfaces::messages::GoalCommand::Home) => format!(
                "home to node {} ({} samples)",
                self.goal_id,
                self.snapshot().len()
            ),
            Some(vg_interfaces::messages::GoalCommand::Cancel) => "cancel".to_owned(),
            None => format!("unknown command {}", self.command),
        }
    }
}

impl Describe for HomingVector {
    fn describe(&self) -> String {
        if self.active == 0 {
            return "inactive".to_owned();
        }
        format!(
            "goal {} direction {:+.1}° ψ {:+.1}° ρ {:.2} error {:.3}{}",
            self.goal_id,
            f64::from(self.direction_rad).to_degrees(),
            f64::from(self.psi_rad).to_degrees(),
            self.rho,
            self.match_error,
            if self.arrived == 1 { " arrived" } else { "" }
        )
    }
}

impl Describe for MotionCommand {
    fn describe(&self) -> String {
        format!(
            "left {:+.4} m/s right {:+.4} m/s",
            self.left_mps, self.right_mps
        )
    }
}

impl Describe for SensorReading {
    fn describe(&self) -> String {
        format!(
            "bumpers {:08b} ir {:?} odometry {:.4} {:.4} m",
            self.bumpers, self.ir_proximity, self.left_odometry_m, self.right_odometry_m
        )
    }
}

impl Describe for SimPose {
    fn describe(&self) -> String {
        format!(
            "x {:.4} m y {:.4} m heading {:+.1}° t {:.2} s{}",
            self.x_m,
            self.y_m,
            self.heading_rad.to_degrees(),
            self.sim_time_s,
            if self.collided == 1 { " collided" } else { "" }
        )
    }
}

impl Describe for GraphEvent {
    fn describe(&self) -> String {
        match GraphEventKind::from_u32(self.kind) {
            Some(GraphEventKind::NodeAdded) => format!("node {} added", self.node_a),
            Some(GraphEventKind::LinkAdded) => format!("link {}–{}", self.node_a, self.node_b),
            Some(GraphEventKind::NonLink) => format!("non-link {}–{}", self.node_a, self.node_b),
            Some(GraphEventKind::NewComponent) => {
                format!("new component at node {}", self.node_a)
            }
            Some(GraphEventKind::Explored) => {
                format!("explored: {} nodes, {} links", self.node_a, self.node_b)
            }
            Some(GraphEventKind::Calibrated) => {
                format!("calibrated on {} pairs", self.node_a)
            }
            Some(GraphEventKind::Exploring) => {
                format!("exploring from frame {}", self.header.seq)
            }
            None => format!("unknown event {}", self.kind),
        }
    }
}

impl Describe for GraphCommand {
    fn describe(&self) -> String {
        format!(
            "trial {} kind {} from {} to {} at frame {}",
            self.trial, self.kind, self.from, self.target, self.start_seq
        )
    }
}

impl Describe for Diagnostics {
    fn describe(&self) -> String {
        let stage = vg_interfaces::StageId::from_u32(self.stage)
            .map_or_else(|| format!("stage {}", self.stage), |s| s.name().to_owned());
        format!(
            "{stage}: {} frames, {} repeats, {} rejected, {} dropped, {} restarts",
            self.frames, self.repeats, self.rejected, self.dropped, self.restarts
        )
    }
}

impl Describe for TrialReport {
    fn describe(&self) -> String {
        format!(
            "trial {} {:?} from {} driven {:.3} m, {} replans, {} re-localisations",
            self.trial,
            TrialState::from_u32(self.state),
            if self.start_node == vg_interfaces::messages::NO_NODE {
                "?".to_string()
            } else {
                format!("node {}", self.start_node)
            },
            self.driven_m,
            self.replans,
            self.relocalised
        )
    }
}

/// The error for a topic name the table lacks, naming the topics there are.
pub fn unknown_topic(name: &str) -> anyhow::Error {
    input(format!(
        "unknown topic {name:?}; the topics are {}",
        topics::topic_names().collect::<Vec<_>>().join(", ")
    ))
}

/// One row of `vg topic list`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TopicRow {
    /// The topic (without the prefix).
    pub topic: String,
    /// The iceoryx2 service name.
    pub service: String,
    /// Publishers now.
    pub publishers: usize,
    /// Subscribers now.
    pub subscribers: usize,
}

fn ports<T: std::fmt::Debug + ZeroCopySend + 'static>(
    bus: &Bus,
    topic: &Topic<T>,
) -> Result<Option<(usize, usize)>> {
    Ok(bus.topic_ports(topic)?)
}

/// The deployment's topics that exist, with their ports, and every other service of
/// the prefix (request-response, events) by name.
pub fn list(prefix: &str) -> Result<(Vec<TopicRow>, Vec<String>)> {
    let names = services(prefix)?;
    let bus = Bus::open(prefix, "vg-topic")?;
    let mut rows = Vec::new();
    for name in topics::topic_names() {
        let found: Option<(usize, usize)> =
            with_topic!(name, |t| ports(&bus, t), Err(unknown_topic(name)))?;
        if let Some((p, s)) = found {
            rows.push(TopicRow {
                topic: name.to_owned(),
                service: topics::service_name(prefix, name),
                publishers: p,
                // Not counting the subscriber-less look we just took.
                subscribers: s,
            });
        }
    }
    let others = names
        .into_iter()
        .filter(|n| !rows.iter().any(|r| &r.service == n))
        .collect();
    Ok((rows, others))
}

/// Subscribers of topic `name` now (0 if it does not exist).
pub fn subscribers(bus: &Bus, name: &str) -> Result<usize> {
    let found: Option<(usize, usize)> =
        with_topic!(name, |t| ports(bus, t), Err(unknown_topic(name)))?;
    Ok(found.map_or(0, |p| p.1))
}

fn echo_topic<T: Describe + std::fmt::Debug + ZeroCopySend + 'static>(
    bus: &Bus,
    topic: &Topic<T>,
    count: Option<u64>,
    seconds: Option<f64>,
    out: &mut dyn FnMut(String),
) -> Result<u64> {
    let sub = bus.subscriber(topic)?;
    let waitset = bus.waitset()?;
    let _g = vg_node::bus::attach(&waitset, &sub)?;
    let end = seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut n = 0;
    loop {
        if end.is_some_and(|e| Instant::now() >= e) || count.is_some_and(|c| n >= c) {
            return Ok(n);
        }
        if !wait_timeout(&waitset, Duration::from_millis(100))? {
            return Ok(n);
        }
        while let Some(sample) = sub.receive()? {
            let s: &T = &sample;
            let h = Message::header(s);
            out(format!(
                "{} seq {} hops {}: {}",
                topic.name,
                h.seq,
                h.hops().len(),
                s.describe()
            ));
            n += 1;
            if count.is_some_and(|c| n >= c) {
                return Ok(n);
            }
        }
    }
}

/// Prints one line per sample of `topic` until `count` samples, `seconds`, or Ctrl-C.
pub fn echo(
    prefix: &str,
    topic: &str,
    count: Option<u64>,
    seconds: Option<f64>,
    out: &mut dyn FnMut(String),
) -> Result<u64> {
    let bus = Bus::open(prefix, "vg-topic")?;
    with_topic!(
        topic,
        |t| echo_topic(&bus, t, count, seconds, out),
        Err(unknown_topic(topic))
    )
}

/// `vg topic hz`'s measurement.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rate {
    /// The topic.
    pub topic: String,
    /// Samples received.
    pub samples: u64,
    /// Samples per second over the window.
    pub hz: f64,
    /// Seconds measured.
    pub seconds: f64,
    /// Sequence numbers skipped (samples lost on the way or never sent).
    pub gaps: u64,
}

fn hz_topic<T: Describe + std::fmt::Debug + ZeroCopySend + 'static>(
    bus: &Bus,
    topic: &Topic<T>,
    seconds: f64,
) -> Result<Rate> {
    let sub = bus.subscriber(topic)?;
    let waitset = bus.waitset()?;
    let _g = vg_node::bus::attach(&waitset, &sub)?;
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(seconds);
    let (mut n, mut gaps, mut last) = (0u64, 0u64, None::<u64>);
    let (mut first_ns, mut last_ns) = (None::<u64>, 0u64);
    while Instant::now() < end {
        if !wait_timeout(&waitset, Duration::from_millis(100))? {
            break;
        }
        while let Some(s) = sub.receive()? {
            let msg: &T = &s;
            let seq = Message::header(msg).seq;
            if let Some(l) = last
                && seq > l + 1
            {
                gaps += seq - l - 1;
            }
            last = Some(seq);
            let now = vg_interfaces::monotonic_ns();
            first_ns.get_or_insert(now);
            last_ns = now;
            n += 1;
        }
    }
    let span = first_ns.map_or(0.0, |f| (last_ns - f) as f64 / 1e9);
    Ok(Rate {
        topic: topic.name.to_owned(),
        samples: n,
        hz: if n > 1 && span > 0.0 {
            (n - 1) as f64 / span
        } else {
            0.0
        },
        seconds: start.elapsed().as_secs_f64(),
        gaps,
    })
}

/// Measures the rate of `topic` for `seconds`.
pub fn hz(prefix: &str, topic: &str, seconds: f64) -> Result<Rate> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(input("--seconds must be a positive number"));
    }
    let bus = Bus::open(prefix, "vg-topic")?;
    with_topic!(
        topic,
        |t| hz_topic(&bus, t, seconds),
        Err(unknown_topic(topic))
    )
}

/// `vg trace`: the hop traces of robot/motion (the end of the loop) for `seconds`.
pub fn trace(
    prefix: &str,
    seconds: f64,
) -> Result<(vg_deploy::latency::LatencyLog, Vec<StageCounters>)> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(input("--seconds must be a positive number"));
    }
    let bus = Bus::open(prefix, "vg-trace")?;
    let sub = bus.subscriber(&topics::ROBOT_MOTION)?;
    let diagnostics = bus.subscriber(&topics::DIAGNOSTICS)?;
    let waitset = bus.waitset()?;
    let _g = vg_node::bus::attach(&waitset, &sub)?;
    let _d = vg_node::bus::attach(&waitset, &diagnostics)?;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut log = vg_deploy::latency::LatencyLog::new();
    let mut counters = CountersLog::default();
    while Instant::now() < end {
        if !wait_timeout(&waitset, Duration::from_millis(100))? {
            break;
        }
        while let Some(m) = sub.receive()? {
            log.add(&m.header);
        }
        while let Some(d) = diagnostics.receive()? {
            counters.add(&d);
        }
    }
    Ok((log, counters.rows))
}

/// One stage's counters as `vg trace` reports them: the last diagnostics sample of the
/// trace and how much its rejected count grew while the trace listened.
#[derive(Debug, Clone, Serialize)]
pub struct StageCounters {
    /// The stage's name.
    pub stage: String,
    /// Frames answered since the process started.
    pub frames: u64,
    /// Frames answered again.
    pub repeats: u64,
    /// Malformed samples refused since it started.
    pub rejected: u64,
    /// Malformed samples refused while the trace listened.
    pub rejected_during: u64,
    /// Frames given up incomplete.
    pub dropped: u64,
    /// Times the supervisor restarted it.
    pub restarts: u32,
}

#[derive(Debug, Default)]
struct CountersLog {
    rows: Vec<StageCounters>,
    /// Per row: the rejected count the current process started the trace with.
    base: Vec<u64>,
    /// Per row: what earlier processes of the stage refused during the trace.
    carried: Vec<u64>,
}

impl CountersLog {
    fn add(&mut self, d: &Diagnostics) {
        let Some(stage) = vg_interfaces::StageId::from_u32(d.stage) else {
            return;
        };
        let i = match self.rows.iter().position(|r| r.stage == stage.name()) {
            Some(i) => i,
            None => {
                self.base.push(d.rejected);
                self.carried.push(0);
                self.rows.push(StageCounters {
                    stage: stage.name().to_owned(),
                    frames: 0,
                    repeats: 0,
                    rejected: d.rejected,
                    rejected_during: 0,
                    dropped: 0,
                    restarts: d.restarts,
                });
                self.rows.len() - 1
            }
        };
        // A restarted process counts from zero again, and all it refused came while the
        // trace listened: what its predecessor refused is carried over.
        let row = &self.rows[i];
        if d.restarts != row.restarts || d.rejected < row.rejected {
            self.carried[i] += row.rejected.saturating_sub(self.base[i]);
            self.base[i] = 0;
        }
        let during = self.carried[i] + d.rejected.saturating_sub(self.base[i]);
        self.rows[i] = StageCounters {
            stage: stage.name().to_owned(),
            frames: d.frames,
            repeats: d.repeats,
            rejected: d.rejected,
            rejected_during: during,
            dropped: d.dropped,
            restarts: d.restarts,
        };
    }
}

/// The text table of the stages' counters.
pub fn counters_table(rows: &[StageCounters]) -> String {
    let mut out = format!(
        "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "stage", "frames", "repeats", "rejected", "dropped", "restarts"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
            r.stage, r.frames, r.repeats, r.rejected, r.dropped, r.restarts
        ));
    }
    out
}

/// The text table of a latency report.
pub fn latency_table(r: &vg_deploy::latency::Latency) -> String {
    let mut out = format!(
        "{:<12} {:>9} {:>9} {:>9}   {:>12} {:>12}\n",
        "stage", "p50 µs", "p99 µs", "max µs", "compute p50", "transport p50"
    );
    for s in &r.stages {
        out.push_str(&format!(
            "{:<12} {:>9.0} {:>9.0} {:>9.0}   {:>12.0} {:>12.0}\n",
            s.stage, s.p50_us, s.p99_us, s.max_us, s.compute.p50_us, s.transport.p50_us
        ));
    }
    out.push_str(&format!(
        "{:<12} {:>9.0} {:>9.0} {:>9.0}\n{} frames at {:.1} Hz, {} dropped\n",
        "end to end",
        r.end_to_end.p50_us,
        r.end_to_end.p99_us,
        r.end_to_end.max_us,
        r.frames,
        r.rate_hz,
        r.dropped
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vg_interfaces::{Header, StageId};

    fn sample(rejected: u64, restarts: u32) -> Diagnostics {
        Diagnostics {
            header: Header::new(0, 0),
            stage: StageId::Graph as u32,
            restarts,
            frames: 1,
            repeats: 0,
            rejected,
            dropped: 0,
        }
    }

    #[test]
    fn rejections_during_the_trace_add_up_across_a_restart() {
        let mut log = CountersLog::default();
        // 100 refused before the trace began, 40 while it listened, then a restart
        // (counting from 0 again) and 25 more.
        for (rejected, restarts) in [(100, 0), (120, 0), (140, 0), (10, 1), (25, 1)] {
            log.add(&sample(rejected, restarts));
        }
        assert_eq!(log.rows.len(), 1);
        assert_eq!(log.rows[0].rejected, 25);
        assert_eq!(log.rows[0].rejected_during, 40 + 25);
        // A restart that refused nothing yet is seen by its restart count.
        log.add(&sample(30, 2));
        assert_eq!(log.rows[0].rejected_during, 40 + 25 + 30);
    }
}
