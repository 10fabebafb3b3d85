//! `vg topic list | echo | hz`: introspection of a running deployment's bus.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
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
    /// The sample as JSON (`vg topic echo --json`): its fields, the header with the hops
    /// made only; a camera frame without its pixels (`--png` saves them).
    fn json(&self) -> serde_json::Value;
    /// Saves the sample as a PNG; only camera frames are pictures.
    fn save_png(&self, path: &std::path::Path) -> Result<()> {
        Err(input(format!(
            "{}: only camera frames are saved as PNG",
            path.display()
        )))
    }
}

/// A header as JSON: the hops made, each stage by name.
fn header_json(h: &vg_interfaces::Header) -> serde_json::Value {
    let hops: Vec<serde_json::Value> = h
        .hops()
        .iter()
        .map(|hop| {
            serde_json::json!({
                "stage": vg_interfaces::StageId::from_u32(hop.stage)
                    .map_or_else(|| hop.stage.to_string(), |s| s.name().to_owned()),
                "received_ns": hop.received_ns,
                "sent_ns": hop.sent_ns,
                "cpu_us": hop.cpu_us,
            })
        })
        .collect();
    serde_json::json!({
        "seq": h.seq,
        "capture_ns": h.capture_ns,
        "version": h.version,
        "hops": hops,
    })
}

/// A serialisable sample as JSON, its header as [`header_json`] writes it.
fn fields_json<T: Serialize + Message>(m: &T) -> serde_json::Value {
    let mut v = serde_json::to_value(m).unwrap_or(serde_json::Value::Null);
    if let Some(o) = v.as_object_mut() {
        o.insert("header".to_owned(), header_json(m.header()));
    }
    v
}

/// `Describe::json` of the messages that derive `Serialize`.
macro_rules! json_by_serde {
    () => {
        fn json(&self) -> serde_json::Value {
            fields_json(self)
        }
    };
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
    fn json(&self) -> serde_json::Value {
        let mean = self
            .image()
            .map(|px| px.iter().map(|&p| f64::from(p)).sum::<f64>() / px.len().max(1) as f64)
            .ok();
        serde_json::json!({
            "header": header_json(&self.header),
            "width_px": self.width_px(),
            "height_px": self.height_px(),
            "mean": mean,
        })
    }
    fn save_png(&self, path: &std::path::Path) -> Result<()> {
        let px = self
            .image()
            .map_err(|e| input(format!("a malformed camera frame: {e}")))?;
        vg_vision::camera_png::write(path, self.width_px(), self.height_px(), px)?;
        Ok(())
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
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "header": header_json(&self.header),
            "len": self.len,
            "samples": self.samples(),
        })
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
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "header": header_json(&self.header),
            "goal_id": self.goal_id,
            "command": self.command,
            "len": self.len,
            "snapshot": self.snapshot(),
        })
    }
}

impl Describe for HomingVector {
    json_by_serde!();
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
    json_by_serde!();
    fn describe(&self) -> String {
        format!(
            "left {:+.4} m/s right {:+.4} m/s",
            self.left_mps, self.right_mps
        )
    }
}

impl Describe for SensorReading {
    json_by_serde!();
    fn describe(&self) -> String {
        format!(
            "bumpers {:08b} ir {:?} odometry {:.4} {:.4} m",
            self.bumpers, self.ir_proximity, self.left_odometry_m, self.right_odometry_m
        )
    }
}

impl Describe for SimPose {
    json_by_serde!();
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
    json_by_serde!();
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
    json_by_serde!();
    fn describe(&self) -> String {
        format!(
            "trial {} kind {} from {} to {} at frame {}",
            self.trial, self.kind, self.from, self.target, self.start_seq
        )
    }
}

impl Describe for Diagnostics {
    json_by_serde!();
    fn describe(&self) -> String {
        let stage = vg_interfaces::StageId::from_u32(self.stage)
            .map_or_else(|| format!("stage {}", self.stage), |s| s.name().to_owned());
        format!(
            "{stage}: {} frames, {} repeats, {} rejected, {} dropped, {} restarts, {:.3} s CPU ({:.3} s spinning)",
            self.frames,
            self.repeats,
            self.rejected,
            self.dropped,
            self.restarts,
            self.cpu_us as f64 / 1e6,
            self.spin_us as f64 / 1e6
        )
    }
}

impl Describe for TrialReport {
    json_by_serde!();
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

/// What `vg topic echo` prints and when it stops.
#[derive(Debug, Clone, Default)]
pub struct EchoOptions {
    /// Stop after this many samples.
    pub count: Option<u64>,
    /// Stop after this many seconds.
    pub seconds: Option<f64>,
    /// One JSON object a line instead of the readable line.
    pub json: bool,
    /// Save the first camera frame received as a PNG (camera/frame only) and stop.
    pub png: Option<std::path::PathBuf>,
}

/// How long `vg topic echo` waits in silence before it says what it waits for.
const QUIET_AFTER: Duration = Duration::from_secs(1);

fn echo_topic<T: Describe + std::fmt::Debug + ZeroCopySend + 'static>(
    bus: &Bus,
    topic: &Topic<T>,
    o: &EchoOptions,
    out: &mut dyn FnMut(&str) -> std::io::Result<()>,
    say: &dyn Fn(&str),
) -> Result<u64> {
    let sub = bus.subscriber(topic)?;
    let waitset = bus.waitset()?;
    let _g = sub.attach(&waitset)?;
    let began = Instant::now();
    let end = o.seconds.map(|s| began + Duration::from_secs_f64(s));
    let count = if o.png.is_some() { Some(1) } else { o.count };
    let mut n = 0;
    let mut said = false;
    loop {
        if end.is_some_and(|e| Instant::now() >= e) || count.is_some_and(|c| n >= c) {
            return Ok(n);
        }
        if !wait_timeout(&waitset, Duration::from_millis(100))? {
            return Ok(n);
        }
        if n == 0 && !said && began.elapsed() >= QUIET_AFTER {
            said = true;
            let service = topics::service_name(bus.prefix(), topic.name);
            let publishers = bus.topic_ports(topic)?.map_or(0, |p| p.0);
            if publishers == 0 {
                say(&format!("waiting for a publisher on {service}"));
            } else {
                say(&format!(
                    "waiting for a sample on {service} ({publishers} publishers)"
                ));
            }
        }
        while let Some(sample) = sub.receive()? {
            let s: &T = &sample;
            let h = Message::header(s);
            if let Some(png) = &o.png {
                s.save_png(png)?;
                say(&format!("saved frame {} to {}", h.seq, png.display()));
            }
            let line = if o.json {
                let mut v = serde_json::json!({"topic": topic.name});
                if let (Some(o), serde_json::Value::Object(fields)) = (v.as_object_mut(), s.json())
                {
                    o.extend(fields);
                }
                v.to_string()
            } else {
                format!(
                    "{} seq {} hops {}: {}",
                    topic.name,
                    h.seq,
                    h.hops().len(),
                    s.describe()
                )
            };
            // A reader that went away (`| head`) ends the command quietly: `vg`'s main
            // takes a broken pipe anywhere in the error's chain for success.
            out(&line).context("writing the output")?;
            n += 1;
            if count.is_some_and(|c| n >= c) {
                return Ok(n);
            }
        }
    }
}

/// Prints one line per sample of `topic` until the options' count, seconds, or Ctrl-C;
/// `say` tells the user what it waits for (stderr).
pub fn echo(
    prefix: &str,
    topic: &str,
    o: &EchoOptions,
    out: &mut dyn FnMut(&str) -> std::io::Result<()>,
    say: &dyn Fn(&str),
) -> Result<u64> {
    if o.png.is_some() && topic != topics::CAMERA_FRAME.name {
        return Err(input(format!(
            "--png saves camera frames: it needs the topic {}, not {topic}",
            topics::CAMERA_FRAME.name
        )));
    }
    if let Some(p) = &o.png {
        crate::plot::check_png_path(p)?;
    }
    let bus = Bus::open(prefix, "vg-topic")?;
    with_topic!(
        topic,
        |t| echo_topic(&bus, t, o, out, say),
        Err(unknown_topic(topic))
    )
}

/// What `vg topic pub` sent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Published {
    /// The topic.
    pub topic: String,
    /// Subscribers when it was sent.
    pub subscribers: usize,
    /// The sample sent, as `vg topic echo --json` prints it.
    pub sample: serde_json::Value,
}

/// The topics `vg topic pub` sends on: the commands a tool gives. (`robot/motion` is
/// the graph process's answer to each frame, and the motor drivers take only answers
/// to frames they sent; drive by hand through `graph/command` instead.)
pub const PUBLISHABLE: [&str; 1] = [topics::GRAPH_COMMAND.name];

/// A `graph/command` from the user's JSON: the fields given, the rest defaulted (a
/// fresh trial id, `from` no node, the trial starting at once); `kind` as a number or a
/// name (`home`, `navigate`, `goto`).
pub fn graph_command(json: &str) -> Result<GraphCommand> {
    use vg_interfaces::messages::{NO_NODE, TrialKind};
    let given: serde_json::Value =
        serde_json::from_str(json).map_err(|e| input(format!("the sample is not JSON: {e}")))?;
    let serde_json::Value::Object(mut given) = given else {
        return Err(input(
            "the sample must be a JSON object, e.g. '{\"kind\": \"goto\", \"target\": 12}'",
        ));
    };
    if let Some(serde_json::Value::String(k)) = given.get("kind") {
        let kind = match k.as_str() {
            "home" => TrialKind::Home,
            "navigate" => TrialKind::Navigate,
            "goto" => TrialKind::Goto,
            other => {
                return Err(input(format!(
                    "kind {other:?}: one of home, navigate, goto (or 0, 1, 2)"
                )));
            }
        };
        given.insert("kind".to_owned(), serde_json::json!(kind as u32));
    }
    if !given.contains_key("target") {
        return Err(input(format!(
            "a {} needs a \"target\" node",
            topics::GRAPH_COMMAND.name
        )));
    }
    let known = ["trial", "kind", "from", "target", "start_seq"];
    if let Some(k) = given.keys().find(|k| !known.contains(&k.as_str())) {
        return Err(input(format!(
            "unknown field {k:?} of {}; the fields are {}",
            topics::GRAPH_COMMAND.name,
            known.join(", ")
        )));
    }
    let now = vg_interfaces::monotonic_ns();
    let base = GraphCommand {
        header: vg_interfaces::Header::new(0, now),
        trial: now | (1 << 63),
        kind: TrialKind::Goto as u32,
        reserved: 0,
        from: NO_NODE,
        target: NO_NODE,
        start_seq: 0,
    };
    let mut v = serde_json::to_value(base)?;
    if let Some(o) = v.as_object_mut() {
        o.extend(given);
    }
    let c: GraphCommand = serde_json::from_value(v)
        .map_err(|e| input(format!("the {} sample: {e}", topics::GRAPH_COMMAND.name)))?;
    if TrialKind::from_u32(c.kind).is_none() {
        return Err(input(format!(
            "kind {}: one of home, navigate, goto (or 0, 1, 2)",
            c.kind
        )));
    }
    Ok(c)
}

/// `vg topic pub TOPIC JSON`: waits up to `wait_s` for a subscriber, then sends the
/// sample once. A topic nobody reads is a failure (exit 1), not a success.
pub fn publish(prefix: &str, topic: &str, json: &str, wait_s: f64) -> Result<Published> {
    if !PUBLISHABLE.contains(&topic) {
        if topics::info(topic).is_none() {
            return Err(unknown_topic(topic));
        }
        return Err(input(format!(
            "{topic} is not a command topic; vg topic pub sends on {}",
            PUBLISHABLE.join(", ")
        )));
    }
    let command = graph_command(json)?;
    let bus = Bus::open(prefix, "vg-topic")?;
    let publisher = bus.publisher(&topics::GRAPH_COMMAND)?;
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s.max(0.0));
    let service = topics::service_name(prefix, topic);
    let subscribers = loop {
        let n = subscribers(&bus, topic)?;
        if n > 0 {
            break n;
        }
        if Instant::now() >= deadline {
            return Err(anyhow::anyhow!(
                "nothing subscribes to {service} (waited {wait_s} s): is a deployment running on that prefix?"
            ));
        }
        if vg_node::bus::sleep_or_stop(bus.node(), Duration::from_millis(50)) {
            return Err(vg_node::process::Interrupted::Sigint.into());
        }
    };
    publisher.send(command)?;
    // Sent samples stay in the publisher's history only while it lives: give the
    // subscribers a moment to take it.
    std::thread::sleep(Duration::from_millis(200));
    Ok(Published {
        topic: topic.to_owned(),
        subscribers,
        sample: command.json(),
    })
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
    let _g = sub.attach(&waitset)?;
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
/// What `vg trace` heard: the latency log, each stage's counters, and (when asked to
/// keep them, for `--perfetto`) the hop traces of the frames, at most
/// [`vg_deploy::latency::MAX_TRACE_FRAMES`].
pub struct Traced {
    /// The loop's latency.
    pub log: vg_deploy::latency::LatencyLog,
    /// Each stage's counters.
    pub counters: Vec<StageCounters>,
    /// The frames' headers, if kept.
    pub frames: Vec<vg_interfaces::Header>,
    /// Frames homing to a new goal against frames homing to a held one.
    pub goals: vg_deploy::latency::GoalSplit,
}

/// The headers of one topic's samples, whatever its payload.
trait Headers {
    /// Hands the header of every waiting sample to `f`.
    fn drain(&self, f: &mut dyn FnMut(&vg_interfaces::Header)) -> Result<()>;
    /// The subscriber, to attach.
    fn attach<'a>(
        &'a self,
        ws: &'a vg_node::bus::Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service>>;
}

impl<T: vg_interfaces::messages::Message> Headers for vg_node::bus::Subscriber<T> {
    fn drain(&self, f: &mut dyn FnMut(&vg_interfaces::Header)) -> Result<()> {
        while let Some(s) = self.receive()? {
            let m: &T = &s;
            f(m.header());
        }
        Ok(())
    }
    fn attach<'a>(
        &'a self,
        ws: &'a vg_node::bus::Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service>> {
        Ok(vg_node::bus::attach(ws, self)?)
    }
}

fn headers<T: vg_interfaces::messages::Message>(
    bus: &Bus,
    topic: &Topic<T>,
) -> Result<Box<dyn Headers>> {
    Ok(Box::new(bus.subscriber(topic)?))
}

/// Listens to `topic` (robot/motion: the loop's last) for `seconds`: see [`Traced`].
pub fn trace(prefix: &str, topic: &str, seconds: f64, keep_frames: bool) -> Result<Traced> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(input("--seconds must be a positive number"));
    }
    let bus = Bus::open(prefix, "vg-trace")?;
    let sub = with_topic!(topic, |t| headers(&bus, t), Err(unknown_topic(topic)))?;
    let diagnostics = bus.subscriber(&topics::DIAGNOSTICS)?;
    let vectors = bus.subscriber(&topics::HOMING_VECTOR)?;
    let waitset = bus.waitset()?;
    let _g = sub.attach(&waitset)?;
    let _d = vg_node::bus::attach(&waitset, &diagnostics)?;
    let _v = vg_node::bus::attach(&waitset, &vectors)?;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut log = vg_deploy::latency::LatencyLog::new();
    let mut counters = CountersLog::default();
    let mut frames = Vec::new();
    let mut goals = vg_deploy::latency::GoalSplit::default();
    while Instant::now() < end {
        if !wait_timeout(&waitset, Duration::from_millis(100))? {
            break;
        }
        // A frame's vector goes out before its motion command: vectors first.
        while let Some(v) = vectors.receive()? {
            goals.vector(v.header.seq, v.active == 1, v.goal_id);
        }
        sub.drain(&mut |h| {
            log.add(h);
            goals.frame(h);
            if keep_frames && frames.len() < vg_deploy::latency::MAX_TRACE_FRAMES {
                frames.push(*h);
            }
        })?;
        while let Some(d) = diagnostics.receive()? {
            counters.add(&d);
        }
    }
    Ok(Traced {
        log,
        counters: counters.rows,
        frames,
        goals,
    })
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
    /// The share of a core the process used while the trace listened (CPU time over
    /// wall time between its first and last diagnostics sample; 0 before two).
    pub cpu_share: f64,
    /// Of that, the share spent spinning for samples (`--spin-us`).
    pub spin_share: f64,
}

#[derive(Debug, Default)]
struct CountersLog {
    rows: Vec<StageCounters>,
    /// Per row: (time, CPU µs, spin µs) of the current process's first sample.
    first: Vec<(u64, u64, u64)>,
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
                self.first.push((d.header.capture_ns, d.cpu_us, d.spin_us));
                self.rows.push(StageCounters {
                    stage: stage.name().to_owned(),
                    frames: 0,
                    repeats: 0,
                    rejected: d.rejected,
                    rejected_during: 0,
                    dropped: 0,
                    restarts: d.restarts,
                    cpu_share: 0.0,
                    spin_share: 0.0,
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
        if d.restarts != row.restarts || d.cpu_us < self.first[i].1 {
            self.first[i] = (d.header.capture_ns, d.cpu_us, d.spin_us);
        }
        let during = self.carried[i] + d.rejected.saturating_sub(self.base[i]);
        let (t0, cpu0, spin0) = self.first[i];
        let wall_us = d.header.capture_ns.saturating_sub(t0) as f64 / 1000.0;
        let share = |now: u64, then: u64| {
            if wall_us > 0.0 {
                now.saturating_sub(then) as f64 / wall_us
            } else {
                0.0
            }
        };
        self.rows[i] = StageCounters {
            stage: stage.name().to_owned(),
            frames: d.frames,
            repeats: d.repeats,
            rejected: d.rejected,
            rejected_during: during,
            dropped: d.dropped,
            restarts: d.restarts,
            cpu_share: share(d.cpu_us, cpu0),
            spin_share: share(d.spin_us, spin0),
        };
    }
}

/// The text table of the stages' counters.
pub fn counters_table(rows: &[StageCounters]) -> String {
    let mut out = format!(
        "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7}\n",
        "stage", "frames", "repeats", "rejected", "dropped", "restarts", "cpu %", "spin %"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7.1} {:>7.1}\n",
            r.stage,
            r.frames,
            r.repeats,
            r.rejected,
            r.dropped,
            r.restarts,
            100.0 * r.cpu_share,
            100.0 * r.spin_share
        ));
    }
    out
}

/// The two lines of `vg trace` comparing frames homing to a new goal with frames
/// homing to a held one.
pub fn goal_change_lines(g: &vg_deploy::latency::GoalChange) -> String {
    let line = |name: &str, c: &vg_deploy::latency::GoalClass| match &c.homing {
        Some(h) => format!(
            "{name:<12} {:>6} frames   end to end p50 {:>6.0} µs p99 {:>6.0} µs   homing compute p50 {:>5.0} µs p99 {:>5.0} µs\n",
            c.frames, c.end_to_end.p50_us, c.end_to_end.p99_us, h.compute.p50_us, h.compute.p99_us
        ),
        None => format!("{name:<12} {:>6} frames\n", c.frames),
    };
    format!(
        "{}{}",
        line("new goal", &g.new_goal),
        line("held goal", &g.held_goal)
    )
}

/// The text table of a latency report.
pub fn latency_table(r: &vg_deploy::latency::Latency) -> String {
    let mut out = format!(
        "{:<12} {:>9} {:>9} {:>9}   {:>12} {:>12} {:>12}\n",
        "stage", "p50 µs", "p99 µs", "max µs", "compute p50", "cpu p50", "transport p50"
    );
    for s in &r.stages {
        out.push_str(&format!(
            "{:<12} {:>9.0} {:>9.0} {:>9.0}   {:>12.0} {:>12.0} {:>12.0}\n",
            s.stage,
            s.p50_us,
            s.p99_us,
            s.max_us,
            s.compute.p50_us,
            s.cpu.p50_us,
            s.transport.p50_us
        ));
    }
    out.push_str(&format!(
        "{:<12} {:>9.0} {:>9.0} {:>9.0}\n{} frames at {:.1} Hz, {} dropped; {:.0} % of the loop's time between stages ({:.0} % of the median frame's)\n",
        "end to end",
        r.end_to_end.p50_us,
        r.end_to_end.p99_us,
        r.end_to_end.max_us,
        r.frames,
        r.rate_hz,
        r.dropped,
        100.0 * r.transport_share,
        100.0 * r.transport_p50_share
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
            cpu_us: 0,
            spin_us: 0,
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

    #[test]
    fn cpu_and_spin_shares_are_over_the_samples_heard_and_restart_with_the_process() {
        let mut log = CountersLog::default();
        let at = |s: u64, cpu_us: u64, spin_us: u64, restarts: u32| Diagnostics {
            header: Header::new(0, s * 1_000_000_000),
            cpu_us,
            spin_us,
            ..sample(0, restarts)
        };
        // 2 s of wall time, 0.5 s of CPU of which 0.1 s spinning: 25 % and 5 %.
        for d in [
            at(10, 7_000_000, 1_000, 0),
            at(11, 7_300_000, 51_000, 0),
            at(12, 7_500_000, 101_000, 0),
        ] {
            log.add(&d);
        }
        let r = &log.rows[0];
        assert!(
            (r.cpu_share - 0.25).abs() < 1e-9 && (r.spin_share - 0.05).abs() < 1e-9,
            "{r:?}"
        );
        // Restarted: its clock starts again, and the shares are its own.
        log.add(&at(13, 10_000, 0, 1));
        assert_eq!((log.rows[0].cpu_share, log.rows[0].spin_share), (0.0, 0.0));
        log.add(&at(14, 110_000, 0, 1));
        assert!((log.rows[0].cpu_share - 0.1).abs() < 1e-9);
    }
}
