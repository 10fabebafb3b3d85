//! `vg record` and `vg replay`: the bus side. The file is [`vg_record`]'s container; a
//! recording that cannot be read is an input error.
//!
//! The recorder's subscriber loop only copies samples into a bounded crossbeam channel;
//! a writer thread encodes and writes them, so a slow disk never holds a sample in
//! shared memory (if the writer falls behind by the whole channel, samples are counted as
//! dropped rather than waited for).
//!
//! Replay republishes the samples of the chosen topics at their recorded pace divided by
//! `--speed`, each with its recorded sequence number and a fresh header (capture time
//! now, one `replay` hop), so that downstream stages see a live source.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use serde::Serialize;
use vg_interfaces::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, HomingGoal, HomingVector, MotionCommand,
    RingView, SensorReading, SimPose, TrialReport,
};
use vg_interfaces::topics::{self, Topic};
use vg_interfaces::{Header, StageId, monotonic_ns};
use vg_node::bus::{Bus, Publisher, wait_timeout};
use vg_record::{Payload, Recordable, Recording, Writer};

use crate::error::input;

/// A recordable message type that replay can publish.
trait Replay: Recordable {
    /// Publishes a recorded `payload` of this type with a fresh `header`; `false` when
    /// the payload is of another type.
    fn replay(payload: &Payload, header: Header, out: &Publisher<Self>) -> Result<bool>;
}

impl Replay for CameraFrame {
    fn replay(payload: &Payload, header: Header, out: &Publisher<Self>) -> Result<bool> {
        let Payload::Frame {
            width,
            height,
            pixels,
            ..
        } = payload
        else {
            return Ok(false);
        };
        out.send_frame(*width, *height, |px| {
            let n = px.len().min(pixels.len());
            px[..n].copy_from_slice(&pixels[..n]);
            header
        })?;
        Ok(true)
    }
}
impl Replay for RingView {
    fn replay(payload: &Payload, header: Header, out: &Publisher<Self>) -> Result<bool> {
        let Payload::Ring { samples, .. } = payload else {
            return Ok(false);
        };
        out.send(RingView::new(header, samples)?)?;
        Ok(true)
    }
}
impl Replay for HomingGoal {
    fn replay(payload: &Payload, header: Header, out: &Publisher<Self>) -> Result<bool> {
        let Payload::Goal {
            goal_id,
            command,
            snapshot,
            ..
        } = payload
        else {
            return Ok(false);
        };
        let mut g = HomingGoal::home(header, *goal_id, snapshot)?;
        g.command = *command;
        out.send(g)?;
        Ok(true)
    }
}
macro_rules! plain {
    ($t:ty, $v:ident) => {
        impl Replay for $t {
            fn replay(payload: &Payload, header: Header, out: &Publisher<Self>) -> Result<bool> {
                let Payload::$v(m) = payload else {
                    return Ok(false);
                };
                out.send(Self { header, ..*m })?;
                Ok(true)
            }
        }
    };
}
plain!(HomingVector, Vector);
plain!(MotionCommand, Motion);
plain!(SensorReading, Sensors);
plain!(SimPose, Pose);
plain!(GraphEvent, Event);
plain!(Diagnostics, Diagnostics);
plain!(GraphCommand, Command);
plain!(TrialReport, Trial);

/// Samples queued between the subscriber loop and the writer.
const QUEUE: usize = 1024;

fn parse_topics(list: &str) -> Result<Vec<String>> {
    let names: Vec<String> = list
        .split(',')
        .map(|t| t.trim().to_owned())
        .filter(|t| !t.is_empty())
        .collect();
    if names.is_empty() {
        return Err(input("--topics: name at least one topic"));
    }
    for n in &names {
        if topics::info(n).is_none() {
            return Err(crate::topic_cmd::unknown_topic(n));
        }
    }
    Ok(names)
}

/// A subscriber of one recorded topic, type erased.
trait Tap {
    /// Hands every waiting sample to `out`; returns how many were malformed.
    fn drain(&self, out: &mut dyn FnMut(Payload)) -> Result<u64>;
    /// Samples the subscriber itself refused so far (another version, malformed).
    fn refused(&self) -> u64;
    fn attach<'a>(
        &'a self,
        ws: &'a vg_node::bus::Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service>>;
}

impl<T: Recordable> Tap for vg_node::bus::Subscriber<T> {
    fn drain(&self, out: &mut dyn FnMut(Payload)) -> Result<u64> {
        let mut rejected = 0;
        while let Some(s) = self.receive()? {
            let msg: &T = &s;
            match msg.payload() {
                Some(p) => out(p),
                None => rejected += 1,
            }
        }
        Ok(rejected)
    }
    fn refused(&self) -> u64 {
        vg_node::bus::Subscriber::refused(self)
    }
    fn attach<'a>(
        &'a self,
        ws: &'a vg_node::bus::Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service>> {
        Ok(vg_node::bus::attach(ws, self)?)
    }
}

fn tap<T: Recordable>(bus: &Bus, topic: &Topic<T>) -> Result<Box<dyn Tap>> {
    Ok(Box::new(bus.subscriber(topic)?))
}

fn open_tap(bus: &Bus, name: &str) -> Result<Box<dyn Tap>> {
    vg_interfaces::with_topic!(
        name,
        |t| tap(bus, t),
        Err(crate::topic_cmd::unknown_topic(name))
    )
}

/// What `vg record` did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordSummary {
    /// Samples written.
    pub samples: u64,
    /// Samples dropped because the writer fell behind.
    pub dropped: u64,
    /// Malformed samples not recorded (refused by the subscriber's checks).
    pub rejected: u64,
    /// Bytes written.
    pub bytes: u64,
    /// Seconds recorded.
    pub seconds: f64,
}

/// Records `topic_list` (comma-separated) of deployment `prefix` into `path` until
/// `seconds` have passed (or Ctrl-C, SIGTERM).
pub fn record(
    path: &Path,
    topic_list: &str,
    prefix: &str,
    seconds: Option<f64>,
    ready: &dyn Fn(),
) -> Result<RecordSummary> {
    let names = parse_topics(topic_list)?;
    if seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return Err(input("--seconds must be a positive number"));
    }
    let mut writer = Writer::create(path, &names, prefix).map_err(|e| input(e.to_string()))?;
    let bus = Bus::open(prefix, "record")?;
    let taps: Vec<Box<dyn Tap>> = names
        .iter()
        .map(|n| open_tap(&bus, n))
        .collect::<Result<_>>()?;
    let ws = bus.waitset()?;
    let _guards: Vec<_> = taps.iter().map(|t| t.attach(&ws)).collect::<Result<_>>()?;

    let (tx, rx) = crossbeam::channel::bounded::<(u16, u64, Payload)>(QUEUE);
    let writer = std::thread::spawn(move || -> Result<Writer> {
        for (topic, t_ns, payload) in rx {
            writer.sample(topic, t_ns, payload)?;
        }
        Ok(writer)
    });
    ready();
    let start = Instant::now();
    let t0 = monotonic_ns();
    let (mut samples, mut dropped, mut rejected) = (0u64, 0u64, 0u64);
    let end = seconds.map(|s| start + Duration::from_secs_f64(s));
    let mut failed = None;
    while end.is_none_or(|e| Instant::now() < e) {
        match wait_timeout(&ws, Duration::from_millis(100)) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                failed = Some(anyhow!(e));
                break;
            }
        }
        for (i, t) in taps.iter().enumerate() {
            let r = t.drain(&mut |p| {
                let now = monotonic_ns().saturating_sub(t0);
                match tx.try_send((i as u16, now, p)) {
                    Ok(()) => samples += 1,
                    Err(_) => dropped += 1,
                }
            });
            match r {
                Ok(n) => rejected += n,
                Err(e) => failed = Some(e),
            }
        }
        if failed.is_some() {
            break;
        }
    }
    drop(tx);
    let writer = writer
        .join()
        .map_err(|_| anyhow!("the recording writer panicked"))??;
    // The index last: a clean stop.
    let bytes = writer.finish(dropped)?;
    if let Some(e) = failed {
        return Err(e);
    }
    Ok(RecordSummary {
        samples,
        dropped,
        rejected: rejected + taps.iter().map(|t| t.refused()).sum::<u64>(),
        bytes,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The publishers replay needs, opened as topics first appear.
/// A publisher of one replayed topic, type erased.
trait Outlet {
    /// Publishes `payload` with `header`; `false` when it is not this topic's type.
    fn publish(&self, payload: &Payload, header: Header) -> Result<bool>;
}

impl<T: Replay> Outlet for Publisher<T> {
    fn publish(&self, payload: &Payload, header: Header) -> Result<bool> {
        T::replay(payload, header, self)
    }
}

fn outlet<T: Replay>(bus: &Bus, topic: &Topic<T>) -> Result<Box<dyn Outlet>> {
    Ok(Box::new(bus.publisher(topic)?))
}

/// The publishers of a replay, by recorded topic index.
struct Outlets {
    names: Vec<String>,
    open: Vec<Option<Box<dyn Outlet>>>,
}

impl Outlets {
    fn new(names: &[String]) -> Outlets {
        Outlets {
            names: names.to_vec(),
            open: names.iter().map(|_| None).collect(),
        }
    }

    fn open(&mut self, bus: &Bus, topic: usize) -> Result<&dyn Outlet> {
        let name = self.names.get(topic).ok_or_else(|| {
            input(format!(
                "a sample of topic #{topic}, which was not recorded"
            ))
        })?;
        let slot = &mut self.open[topic];
        if slot.is_none() {
            *slot = Some(vg_interfaces::with_topic!(
                name.as_str(),
                |t| outlet(bus, t),
                Err(crate::topic_cmd::unknown_topic(name))
            )?);
        }
        slot.as_deref()
            .ok_or_else(|| anyhow!("the publisher of {name} did not open"))
    }

    fn publish(&mut self, bus: &Bus, topic: usize, payload: &Payload) -> Result<()> {
        let h = payload.header();
        let now = monotonic_ns();
        let mut header = Header::new(h.seq, now);
        header.push_hop(StageId::Replay, now, now);
        if !self.open(bus, topic)?.publish(payload, header)? {
            return Err(input(format!(
                "a sample recorded as {} holds another message type",
                self.names[topic]
            )));
        }
        Ok(())
    }
}

/// How long replay keeps its publishers after the last sample.
const REPLAY_LINGER: Duration = Duration::from_millis(250);

/// What `vg replay` did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// Samples published.
    pub samples: u64,
    /// Seconds it took.
    pub seconds: f64,
    /// Whether the recording ended cleanly.
    pub complete: bool,
}

/// Replays `path` onto deployment `prefix` at `speed` × the recorded pace, publishing
/// only `only` (comma-separated; all recorded topics if `None`) and only samples of
/// sequence number `from_seq` on. Waits up to `wait_s`
/// for each replayed topic to have a subscriber first.
pub fn replay(
    path: &Path,
    prefix: &str,
    speed: f64,
    only: Option<&str>,
    from_seq: u64,
    wait_s: f64,
    force: bool,
) -> Result<ReplaySummary> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(input("--speed must be a positive number"));
    }
    let rec = Recording::read(path).map_err(|e| input(e.to_string()))?;
    let wanted: Vec<bool> = match only {
        Some(list) => {
            let names = parse_topics(list)?;
            for n in &names {
                if !rec.topics.contains(n) {
                    return Err(input(format!(
                        "{}: {n} was not recorded (it holds {})",
                        path.display(),
                        rec.topics.join(", ")
                    )));
                }
            }
            rec.topics.iter().map(|t| names.contains(t)).collect()
        }
        None => vec![true; rec.topics.len()],
    };
    let bus = Bus::open(prefix, "replay")?;
    // Replay takes the camera's place: beside a live camera the stages would see two
    // cameras' frames interleaved.
    let camera = topics::CAMERA_FRAME.name;
    let replays_camera = rec
        .topics
        .iter()
        .zip(&wanted)
        .any(|(t, w)| *w && t == camera);
    if replays_camera
        && !force
        && let Some((publishers, _)) = bus.topic_ports(&topics::CAMERA_FRAME)?
        && publishers > 0
    {
        return Err(input(format!(
            "{prefix}: a live camera already publishes {camera} ({publishers} publisher{}); stop it, replay other --topics, or give --force",
            if publishers == 1 { "" } else { "s" }
        )));
    }
    let mut outlets = Outlets::new(&rec.topics);
    // Open the publishers first and give subscribers a moment to connect, so that the
    // first samples are not sent to nobody.
    for (t, w) in wanted.iter().enumerate() {
        if *w {
            outlets.open(&bus, t)?;
        }
    }
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s.max(0.0));
    let start_topics: Vec<&str> = rec
        .topics
        .iter()
        .zip(&wanted)
        .filter(|(_, w)| **w)
        .map(|(t, _)| t.as_str())
        .collect();
    while Instant::now() < deadline {
        let mut all = true;
        for t in &start_topics {
            all &= crate::topic_cmd::subscribers(&bus, t)? > 0;
        }
        if all {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let start = Instant::now();
    let mut n = 0;
    let mut t_first = None;
    for (topic, t_ns, payload) in &rec.samples {
        if !wanted.get(*topic as usize).copied().unwrap_or(true) || payload.header().seq < from_seq
        {
            continue;
        }
        let t_first = *t_first.get_or_insert(*t_ns);
        let due = start + Duration::from_secs_f64((t_ns - t_first) as f64 / 1e9 / speed);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        outlets.publish(&bus, *topic as usize, payload)?;
        n += 1;
    }
    // A publisher's samples go with its shared memory: hold it a moment so that
    // subscribers take the last ones before the process ends.
    std::thread::sleep(REPLAY_LINGER);
    Ok(ReplaySummary {
        samples: n,
        seconds: start.elapsed().as_secs_f64(),
        complete: rec.complete,
    })
}
