//! `vg record` and `vg replay`: the bus side. The file is [`vg_record`]'s MCAP; a
//! recording that cannot be read is an input error.
//!
//! The recorder's subscriber loop only copies samples into a bounded crossbeam channel;
//! a writer thread encodes, compresses and writes them, so a slow disk never holds a
//! sample in shared memory (if the writer falls behind by the whole channel, samples are
//! counted as dropped rather than waited for).
//!
//! Log times are the simulator's when one publishes `sim/pose` (lockstep or realtime;
//! `--clock auto`), else the wall clock: a sample of frame k takes the simulated time of
//! pose k (the simulator publishes frame k just before pose k, so a frame a step ahead of
//! the last pose seen is placed one frame period on).
//!
//! Replay republishes the samples of the chosen topics at their recorded pace divided by
//! `--speed`, each with its recorded sequence number and a fresh header (capture time
//! now, one `replay` hop), so that downstream stages see a live source.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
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
use vg_record::{Clock, Format, Payload, Recordable, Recording, Writer};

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

pub(crate) fn parse_topics(list: &str) -> Result<Vec<String>> {
    if list.trim() == "all" {
        return Ok(topics::topic_names().map(str::to_owned).collect());
    }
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
pub(crate) trait Tap {
    /// Hands every waiting sample to `out`; returns how many were malformed.
    fn drain(&self, out: &mut dyn FnMut(Payload)) -> Result<u64>;
    /// Samples the subscriber itself refused so far (another version, malformed).
    fn refused(&self) -> u64;
    /// A payload of the topic's type ([`Recordable::example`]).
    fn example(&self) -> Payload;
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
    fn example(&self) -> Payload {
        T::example()
    }
    fn attach<'a>(
        &'a self,
        ws: &'a vg_node::bus::Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, iceoryx2::service::ipc::Service>> {
        Ok(vg_node::bus::attach(ws, self)?)
    }
}

/// What [`pump`] hands on.
#[expect(
    clippy::large_enum_variant,
    reason = "moved once per sample into the handler; boxing it would allocate per sample"
)]
pub(crate) enum Pumped {
    /// A sample of the tap at this index.
    Sample(usize, Payload),
    /// Every tap was drained after a wake-up.
    Drained,
}

/// The loop of `vg record` and `vg view`: waits on `ws` until `end` (for ever without
/// one) or Ctrl-C/SIGTERM, and at each wake-up (or each 100 ms without one) drains every
/// tap in order into `on`, then tells it [`Pumped::Drained`]. Returns how many samples
/// the taps could not read as payloads; an error of the bus or of `on` ends the loop.
pub(crate) fn pump(
    ws: &vg_node::bus::Waiter,
    taps: &[Box<dyn Tap>],
    end: Option<Instant>,
    on: &mut dyn FnMut(Pumped) -> Result<()>,
) -> Result<u64> {
    let mut rejected = 0;
    while end.is_none_or(|e| Instant::now() < e) {
        if !wait_timeout(ws, Duration::from_millis(100))? {
            break;
        }
        for (i, tap) in taps.iter().enumerate() {
            let mut failed = None;
            rejected += tap.drain(&mut |p| {
                if failed.is_none()
                    && let Err(e) = on(Pumped::Sample(i, p))
                {
                    failed = Some(e);
                }
            })?;
            if let Some(e) = failed {
                return Err(e);
            }
        }
        on(Pumped::Drained)?;
    }
    Ok(rejected)
}

fn tap<T: Recordable>(bus: &Bus, topic: &Topic<T>) -> Result<Box<dyn Tap>> {
    Ok(Box::new(bus.subscriber(topic)?))
}

pub(crate) fn open_tap(bus: &Bus, name: &str) -> Result<Box<dyn Tap>> {
    vg_interfaces::with_topic!(
        name,
        |t| tap(bus, t),
        Err(crate::topic_cmd::unknown_topic(name))
    )
}

/// Which clock `vg record` stamps log times with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockChoice {
    /// The simulator's when one publishes sim/pose at the start, else the wall clock.
    Auto,
    /// The simulator's time (sim/pose).
    Sim,
    /// The wall clock.
    Wall,
}

/// Simulated time by frame, learnt from `sim/pose`.
#[derive(Debug, Default)]
struct SimTime {
    /// (seq, ns) of recent poses.
    known: BTreeMap<u64, u64>,
    /// Simulated ns between consecutive frames, once two poses were seen.
    period_ns: Option<u64>,
}

/// How long samples wait at the start for the simulator's clock (two poses).
const SIM_CLOCK_WAIT: Duration = Duration::from_secs(2);

/// Poses remembered for samples that arrive late.
const SIM_TIME_KEPT: usize = 512;

impl SimTime {
    fn pose(&mut self, p: &SimPose) {
        let ns = (p.sim_time_s.max(0.0) * 1e9).round() as u64;
        if let Some((&s0, &t0)) = self.known.range(..p.header.seq).next_back()
            && let Some(dt) = ns.checked_sub(t0)
            && let Some(period) = dt.checked_div(p.header.seq - s0)
        {
            self.period_ns = Some(period);
        }
        self.known.insert(p.header.seq, ns);
        while self.known.len() > SIM_TIME_KEPT {
            self.known.pop_first();
        }
    }

    /// The simulated time of a sample of frame `seq`: its pose's, or placed between the
    /// nearest poses known (a frame published just ahead of its pose, or one taken from
    /// a subscriber's backlog after later poses), frame periods apart.
    fn at(&self, seq: u64) -> u64 {
        if let Some(&t) = self.known.get(&seq) {
            return t;
        }
        let below = self.known.range(..seq).next_back();
        let above = self.known.range(seq..).next();
        // Sequence numbers come from other processes: no product may overflow.
        match (below, above, self.period_ns) {
            (Some((&s0, &t0)), Some((&s1, &t1)), _) => {
                let span = u128::from(t1.saturating_sub(t0));
                let part = span * u128::from(seq - s0) / u128::from(s1 - s0);
                t0.saturating_add(u64::try_from(part).unwrap_or(u64::MAX))
            }
            (Some((&s0, &t0)), None, Some(p)) => t0.saturating_add((seq - s0).saturating_mul(p)),
            (None, Some((&s1, &t1)), Some(p)) => t1.saturating_sub((s1 - seq).saturating_mul(p)),
            (Some((_, &t)), None, None) | (None, Some((_, &t)), None) => t,
            (None, None, _) => 0,
        }
    }
}

/// What `vg record` did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordSummary {
    /// The file written.
    pub file: PathBuf,
    /// Samples written, by recorded topic (as the bus spells it).
    pub topics: BTreeMap<String, u64>,
    /// Messages written, by MCAP channel (the topics, the frame headers, the viewer's
    /// channels).
    pub channels: BTreeMap<String, u64>,
    /// Samples written in all.
    pub samples: u64,
    /// Samples dropped because the writer fell behind.
    pub dropped: u64,
    /// Malformed samples not recorded (refused by the subscriber's checks).
    pub rejected: u64,
    /// Bytes written.
    pub bytes: u64,
    /// The samples' raw size: each one's header and the bytes it uses.
    pub raw_bytes: u64,
    /// `bytes / raw_bytes`.
    pub ratio: f64,
    /// The log times' clock: "sim" or "wall".
    pub clock: &'static str,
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
    clock: ClockChoice,
    ready: &dyn Fn(),
) -> Result<RecordSummary> {
    let names = parse_topics(topic_list)?;
    if seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return Err(input("--seconds must be a positive number"));
    }
    let bus = Bus::open(prefix, "record")?;
    let sim_clock = match clock {
        ClockChoice::Sim => true,
        ClockChoice::Wall => false,
        ClockChoice::Auto => bus
            .topic_ports(&topics::SIM_POSE)?
            .is_some_and(|(publishers, _)| publishers > 0),
    };
    let epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let log_clock = if sim_clock {
        Clock::Sim
    } else {
        Clock::Wall { epoch_ns }
    };
    let mut writer =
        Writer::create(path, &names, prefix, log_clock).map_err(|e| input(e.to_string()))?;
    // A tap per recorded topic, then the simulator's clock when sim/pose is not
    // recorded itself.
    let mut taps: Vec<Box<dyn Tap>> = names
        .iter()
        .map(|n| open_tap(&bus, n))
        .collect::<Result<_>>()?;
    let recorded = taps.len();
    let pose_name = topics::SIM_POSE.name;
    if sim_clock && !names.iter().any(|n| n == pose_name) {
        taps.push(open_tap(&bus, pose_name)?);
    }
    let ws = bus.waitset()?;
    let _guards: Vec<_> = taps.iter().map(|t| t.attach(&ws)).collect::<Result<_>>()?;

    let (tx, rx) = crossbeam::channel::bounded::<(u16, u64, Payload)>(QUEUE);
    let writer = std::thread::spawn(move || -> Result<Writer> {
        for (topic, t_ns, payload) in rx {
            writer.sample(topic, t_ns, &payload)?;
        }
        Ok(writer)
    });
    ready();
    let start = Instant::now();
    let t0 = monotonic_ns();
    let mut sim = SimTime::default();
    let mut pending: Vec<(usize, Payload)> = Vec::new();
    let mut counts = vec![0u64; names.len()];
    let mut dropped = 0u64;
    let mut stamp_and_send = |batch: &mut Vec<(usize, Payload)>, sim: &SimTime| {
        for (i, p) in batch.drain(..) {
            let t = if sim_clock {
                sim.at(p.header().seq)
            } else {
                monotonic_ns().saturating_sub(t0)
            };
            match tx.try_send((i as u16, t, p)) {
                Ok(()) => counts[i] += 1,
                Err(_) => dropped += 1,
            }
        }
    };
    let end = seconds.map(|s| start + Duration::from_secs_f64(s));
    let mut batch: Vec<(usize, Payload)> = Vec::new();
    let pumped = pump(&ws, &taps, end, &mut |event| {
        match event {
            Pumped::Sample(i, p) if i < recorded => batch.push((i, p)),
            Pumped::Sample(_, p) => {
                if let Payload::Pose(p) = &p {
                    sim.pose(p);
                }
            }
            Pumped::Drained => {
                // Every pose of the batch first, so that its frames know their time.
                for (_, p) in &batch {
                    if let Payload::Pose(pose) = p {
                        sim.pose(pose);
                    }
                }
                pending.append(&mut batch);
                // Until two poses give the frame period, samples wait (a backlog taken
                // at the start would otherwise be stamped before the clock is known).
                let clock_known = !sim_clock || sim.period_ns.is_some();
                if clock_known || start.elapsed() >= SIM_CLOCK_WAIT {
                    stamp_and_send(&mut pending, &sim);
                }
            }
        }
        Ok(())
    });
    // What waited for the clock goes too (stamped as well as it can be).
    stamp_and_send(&mut pending, &sim);
    drop(tx);
    let writer = writer
        .join()
        .map_err(|_| anyhow!("the recording writer panicked"))??;
    // The summary last: a clean stop.
    let vg_record::Written {
        bytes,
        channels,
        raw_bytes,
    } = writer.finish(dropped)?;
    let rejected = pumped?;
    Ok(RecordSummary {
        file: path.to_path_buf(),
        topics: names.iter().cloned().zip(counts.iter().copied()).collect(),
        channels,
        samples: counts.iter().sum(),
        dropped,
        rejected: rejected + taps[..recorded].iter().map(|t| t.refused()).sum::<u64>(),
        bytes,
        raw_bytes,
        ratio: if raw_bytes > 0 {
            bytes as f64 / raw_bytes as f64
        } else {
            0.0
        },
        clock: if sim_clock { "sim" } else { "wall" },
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
    /// The file's format: "mcap", or "legacy" (read for this release only).
    pub format: Format,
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
    if rec.format == Format::Legacy {
        eprintln!(
            "vg replay: {} is in the old viewgraph format, read by this release only; record it again as MCAP",
            path.display()
        );
    }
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
        format: rec.format,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(seq: u64, t_s: f64) -> SimPose {
        let mut p = base_pose();
        p.header = Header::new(seq, 0);
        p.sim_time_s = t_s;
        p
    }

    fn base_pose() -> SimPose {
        SimPose {
            header: Header::new(0, 0),
            x_m: 0.5,
            y_m: 0.5,
            heading_rad: 0.0,
            sim_time_s: 0.0,
            collided: 0,
            reserved: [0; 7],
        }
    }

    #[test]
    fn samples_take_the_simulated_time_of_their_frame() {
        let mut sim = SimTime::default();
        assert_eq!(sim.at(3), 0, "nothing known yet");
        sim.pose(&pose(10, 1.0));
        assert_eq!(sim.at(11), 1_000_000_000, "one pose: no period yet");
        sim.pose(&pose(12, 1.2));
        assert_eq!(sim.at(12), 1_200_000_000);
        assert_eq!(sim.at(11), 1_100_000_000, "between two poses");
        assert_eq!(sim.at(13), 1_300_000_000, "a frame ahead of its pose");
        assert_eq!(sim.at(8), 800_000_000, "a frame from a backlog");
        assert_eq!(sim.at(0), 0, "never before the start");
        // A sequence number from a hostile process overflows nothing.
        assert_eq!(sim.at(u64::MAX), u64::MAX);
    }
}
