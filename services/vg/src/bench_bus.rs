//! `vg bench bus` and `vg bench loop`: what the transport costs.
//!
//! `bench bus`: one-way latency of one camera frame from this process to a receiver
//! process (the `vg` binary again, `vg bench peer`), in one run — our bus layer (loaned
//! in shared memory, written in place, the receiver woken in a WaitSet as the pipeline's
//! stages are, or blocked on the topic's event as tools are), raw iceoryx2 on the same
//! payload (loan, send, a listener wake-up), and the frame serialised with the codec and
//! written to a Unix domain socket. Latency is the receiver's clock at receipt
//! minus the sender's just before the send (CLOCK_MONOTONIC is one clock for both).
//!
//! `bench loop`: lockstep frames per second of the whole deployment, and of a ring of
//! five processes passing only a header, the bus-only ceiling.

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use vg_interfaces::messages::{CameraFrame, FrameSlots, MAX_FRAME_PIXELS};
use vg_interfaces::topics::Topic;
use vg_interfaces::{Header, StageId, monotonic_ns};
use vg_node::bus::{Bus, wait_timeout};

use crate::error::input;

/// The frames of `bench bus` on our layer.
const BENCH_FRAME: Topic<CameraFrame> = Topic::new("bench/frame", 16, 0);
/// The raw iceoryx2 service's name (under the prefix).
const RAW_SERVICE: &str = "bench/raw";

/// The transports compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// Our bus layer, the receiver in a WaitSet, as every stage of the pipeline waits.
    ZeroCopy,
    /// Our bus layer, the receiver blocked on the topic's own event
    /// (`Subscriber::receive_timeout`, as tools wait).
    Blocking,
    /// iceoryx2 directly.
    Raw,
    /// Serialised over a Unix domain socket.
    Socket,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::ZeroCopy => "zero-copy",
            Transport::Blocking => "blocking",
            Transport::Raw => "raw",
            Transport::Socket => "socket",
        }
    }
}

/// `vg bench bus`'s JSON (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusBench {
    /// Payload bytes (pixels) per frame.
    pub bytes: usize,
    /// Our layer's median one-way latency, µs.
    pub zero_copy_p50_us: f64,
    /// The socket's, µs.
    pub copy_p50_us: f64,
    /// copy / zero-copy.
    pub ratio: f64,
    /// Raw iceoryx2's median, µs.
    pub raw_p50_us: f64,
    /// Our layer / raw iceoryx2 (their medians; the rounds interleave them).
    pub layer_over_raw: f64,
    /// Our layer's median with the receiver blocked on the topic's event, as tools
    /// wait, µs.
    pub blocking_p50_us: f64,
    /// 99th percentiles, µs: zero-copy, raw, socket, blocking.
    pub p99_us: [f64; 4],
    /// Frames timed per transport.
    pub frames: usize,
}

/// A frame on the socket: the header and the used pixels.
#[derive(Debug, Serialize, Deserialize)]
struct WireFrame {
    seq: u64,
    capture_ns: u64,
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

/// What the receiver reports.
#[derive(Debug, Serialize, Deserialize)]
struct PeerReport {
    latencies_ns: Vec<u64>,
    /// Frames whose pixels were not the pattern sent (checked after the clock).
    corrupt: usize,
}

/// Whether `pixels` hold frame `seq`'s pattern (first, middle and last byte).
fn intact(pixels: &[u8], seq: u64) -> bool {
    let at = |i: usize| pixels.get(i).is_some_and(|&p| p == (i as u64 + seq) as u8);
    !pixels.is_empty() && at(0) && at(pixels.len() / 2) && at(pixels.len() - 1)
}

/// The image size carrying `bytes` pixels: 640 wide, or one row.
fn frame_size(bytes: usize) -> (u32, u32) {
    if bytes.is_multiple_of(640) {
        (640, (bytes / 640) as u32)
    } else {
        (bytes as u32, 1)
    }
}

type RawPubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, CameraFrame, ()>;
type RawEvent = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// The raw iceoryx2 frame service and its event, opened (or created) on a node of their
/// own; the node must outlive the ports made from them.
fn raw_services(prefix: &str) -> Result<(Node<ipc::Service>, RawPubSub, RawEvent)> {
    set_log_level_from_env_or(LogLevel::Error);
    let node = NodeBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("{e:?}"))?;
    let name: ServiceName = format!("{prefix}/{RAW_SERVICE}")
        .as_str()
        .try_into()
        .map_err(|e| anyhow!("{e:?}"))?;
    let service = node
        .service_builder(&name)
        .publish_subscribe::<CameraFrame>()
        .subscriber_max_buffer_size(BENCH_FRAME.buffer)
        .open_or_create()
        .map_err(|e| anyhow!("{e:?}"))?;
    let event = node
        .service_builder(&name)
        .event()
        .open_or_create()
        .map_err(|e| anyhow!("{e:?}"))?;
    Ok((node, service, event))
}

/// The receiving end, run as `vg bench peer`: receives `frames` frames and prints the
/// latencies as one JSON object.
pub fn peer(transport: Transport, prefix: &str, socket: &Path, frames: usize) -> Result<()> {
    let mut lat = Vec::with_capacity(frames);
    let mut corrupt = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    // Frames lost on a loaded machine (a receiver descheduled past its buffer) are not
    // waited for: a second without frames after the first ends the run.
    let mut last = Instant::now();
    let idle =
        |lat: &Vec<u64>, last: Instant| !lat.is_empty() && last.elapsed() > Duration::from_secs(1);
    match transport {
        Transport::Blocking => {
            let bus = Bus::open(prefix, "bench-peer")?;
            let sub = bus.subscriber(&BENCH_FRAME)?;
            println!("ready");
            while lat.len() < frames && Instant::now() < deadline && !idle(&lat, last) {
                if let Some(f) = sub.receive_timeout(Duration::from_millis(200))? {
                    lat.push(monotonic_ns().saturating_sub(f.header.capture_ns));
                    corrupt += usize::from(!intact(f.image().unwrap_or_default(), f.header.seq));
                    last = Instant::now();
                }
            }
        }
        Transport::ZeroCopy => {
            let bus = Bus::open(prefix, "bench-peer")?;
            let sub = bus.subscriber(&BENCH_FRAME)?;
            let ws = bus.waitset()?;
            let _g = ws
                .attach_notification(&sub)
                .map_err(|e| anyhow!("attaching: {e:?}"))?;
            println!("ready");
            while lat.len() < frames && Instant::now() < deadline && !idle(&lat, last) {
                if !wait_timeout(&ws, Duration::from_millis(200))? {
                    break;
                }
                while let Some(f) = sub.receive()? {
                    lat.push(monotonic_ns().saturating_sub(f.header.capture_ns));
                    corrupt += usize::from(!intact(f.image().unwrap_or_default(), f.header.seq));
                    last = Instant::now();
                }
            }
        }
        Transport::Raw => {
            let (_node, service, event) = raw_services(prefix)?;
            let sub = service
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            let listener = event
                .listener_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            println!("ready");
            while lat.len() < frames && Instant::now() < deadline && !idle(&lat, last) {
                listener
                    .timed_wait(|_| {}, Duration::from_millis(200))
                    .map_err(|e| anyhow!("{e:?}"))?;
                while let Some(f) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    lat.push(monotonic_ns().saturating_sub(f.header.capture_ns));
                    corrupt += usize::from(!intact(f.image().unwrap_or_default(), f.header.seq));
                    last = Instant::now();
                }
            }
        }
        Transport::Socket => {
            let _ = std::fs::remove_file(socket);
            let server = UnixListener::bind(socket)
                .with_context(|| format!("binding {}", socket.display()))?;
            println!("ready");
            let (mut stream, _) = server.accept()?;
            let mut len = [0u8; 8];
            let mut buf = Vec::new();
            while lat.len() < frames && stream.read_exact(&mut len).is_ok() {
                buf.resize(u64::from_le_bytes(len) as usize, 0);
                stream.read_exact(&mut buf)?;
                let f: WireFrame = vg_interfaces::codec::decode_value(&buf)?;
                lat.push(monotonic_ns().saturating_sub(f.capture_ns));
                corrupt += usize::from(!intact(&f.pixels, f.seq));
            }
            let _ = std::fs::remove_file(socket);
        }
    }
    println!(
        "{}",
        serde_json::to_string(&PeerReport {
            latencies_ns: lat,
            corrupt
        })?
    );
    Ok(())
}

fn start_peer(transport: Transport, prefix: &str, socket: &Path, frames: usize) -> Result<Child> {
    let exe = std::env::current_exe().context("finding the vg binary")?;
    let mut child = Command::new(exe)
        .args([
            "bench",
            "peer",
            "--transport",
            transport.name(),
            "--prefix",
            prefix,
            "--socket",
            &socket.display().to_string(),
            "--frames",
            &frames.to_string(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the receiver")?;
    // Wait for its "ready" line.
    let out = child.stdout.as_mut().ok_or_else(|| anyhow!("no stdout"))?;
    let mut line = Vec::new();
    let mut byte = [0u8; 1];
    while out.read(&mut byte)? == 1 && byte[0] != b'\n' {
        line.push(byte[0]);
    }
    if line != b"ready" {
        let _ = child.kill();
        return Err(anyhow!("the receiver did not start"));
    }
    Ok(child)
}

fn finish_peer(child: Child) -> Result<Vec<u64>> {
    let out = child.wait_with_output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let report: PeerReport =
        serde_json::from_str(text.trim()).map_err(|e| anyhow!("the receiver's report: {e}"))?;
    if report.corrupt > 0 {
        return Err(anyhow!(
            "{} frames arrived with pixels other than those sent",
            report.corrupt
        ));
    }
    Ok(report.latencies_ns)
}

/// The pixel pattern of frame `k` (written every time, as a camera would).
fn fill(pixels: &mut [u8], k: u64) {
    for (i, p) in pixels.iter_mut().enumerate() {
        *p = (i as u64 + k) as u8;
    }
}

/// Sends `frames` frames (plus warm-up) by `transport`, one every `gap`.
fn send_all(
    transport: Transport,
    prefix: &str,
    socket: &Path,
    bytes: usize,
    frames: usize,
    gap: Duration,
) -> Result<Vec<u64>> {
    let (w, h) = frame_size(bytes);
    let child = start_peer(transport, prefix, socket, frames)?;
    let pace = |k: usize, start: Instant| {
        let due = start + gap * k as u32;
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    };
    match transport {
        Transport::ZeroCopy | Transport::Blocking => {
            let bus = Bus::open(prefix, "bench")?;
            let publisher = bus.publisher(&BENCH_FRAME)?;
            wait_connected(|| Ok(bus.topic_ports(&BENCH_FRAME)?.is_some_and(|p| p.1 > 0)))?;
            let start = Instant::now();
            for k in 0..frames {
                pace(k, start);
                publisher.send_frame(w, h, |px| {
                    fill(px, k as u64);
                    let mut hd = Header::new(k as u64, 0);
                    hd.push_hop(StageId::Camera, 0, 0);
                    hd.capture_ns = monotonic_ns();
                    hd
                })?;
            }
        }
        Transport::Raw => {
            let (_node, service, event) = raw_services(prefix)?;
            let publisher = service
                .publisher_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            let notifier = event
                .notifier_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            wait_connected(|| Ok(service.dynamic_config().number_of_subscribers() > 0))?;
            let start = Instant::now();
            let mut slots = FrameSlots::new();
            for k in 0..frames {
                pace(k, start);
                let mut sample = publisher.loan_uninit().map_err(|e| anyhow!("{e:?}"))?;
                // SAFETY: the slot is one of `publisher`'s data segment, mapped at one
                // address while the publisher lives (longer than `slots`) and written by
                // nothing but `slots`; subscribers map it read-only.
                unsafe {
                    slots.init(sample.payload_mut(), w, h, |px| {
                        fill(px, k as u64);
                        let mut hd = Header::new(k as u64, 0);
                        hd.push_hop(StageId::Camera, 0, 0);
                        hd.capture_ns = monotonic_ns();
                        hd
                    })
                }?;
                // SAFETY: init succeeded, so the frame is initialised.
                let sample = unsafe { sample.assume_init() };
                sample.send().map_err(|e| anyhow!("{e:?}"))?;
                notifier.notify().map_err(|e| anyhow!("{e:?}"))?;
            }
        }
        Transport::Socket => {
            let mut stream = {
                let deadline = Instant::now() + Duration::from_secs(10);
                loop {
                    match UnixStream::connect(socket) {
                        Ok(s) => break s,
                        Err(_) if Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(10))
                        }
                        Err(e) => return Err(anyhow!("connecting {}: {e}", socket.display())),
                    }
                }
            };
            let mut pixels = vec![0u8; bytes];
            let start = Instant::now();
            for k in 0..frames {
                pace(k, start);
                // The same work before the clock starts: the image is written.
                fill(&mut pixels, k as u64);
                let capture_ns = monotonic_ns();
                let wire = WireFrame {
                    seq: k as u64,
                    capture_ns,
                    width: w,
                    height: h,
                    pixels: pixels.clone(),
                };
                let bytes = vg_interfaces::codec::encode_value(&wire)?;
                stream.write_all(&(bytes.len() as u64).to_le_bytes())?;
                stream.write_all(&bytes)?;
            }
        }
    }
    finish_peer(child)
}

fn wait_connected(mut connected: impl FnMut() -> Result<bool>) -> Result<()> {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !connected()? {
        if Instant::now() >= deadline {
            return Err(anyhow!("the receiver did not connect"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Let the subscriber's side settle on the connection before timing.
    std::thread::sleep(Duration::from_millis(50));
    Ok(())
}

fn quantile_us(v: &[u64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_unstable();
    vg_eval::stats::quantile(&s, q).map_or(0.0, |ns| ns as f64 / 1000.0)
}

/// Runs `vg bench bus`: `frames` frames of `bytes` pixels each way, after 20 warm-up
/// frames, one every 2 ms.
pub fn bus(bytes: usize, frames: usize, progress: &dyn Fn(&str)) -> Result<BusBench> {
    if bytes == 0 || bytes > MAX_FRAME_PIXELS {
        return Err(input(format!(
            "--bytes {bytes}: use 1…{MAX_FRAME_PIXELS} (a 640×480 frame)"
        )));
    }
    if frames < 10 {
        return Err(input("--frames must be at least 10"));
    }
    let prefix = format!(
        "{}-bench{}",
        vg_interfaces::topics::default_prefix(),
        std::process::id()
    );
    let socket = std::env::temp_dir().join(format!("{prefix}.sock"));
    // Rounds with the order rotated, so that no transport always runs first (cold) or
    // last; each round's first frames warm up and are not timed.
    let (warm, rounds) = (10, 20);
    let per_round = frames.div_ceil(rounds);
    let order = [
        Transport::ZeroCopy,
        Transport::Raw,
        Transport::Socket,
        Transport::Blocking,
    ];
    let mut all: [Vec<u64>; 4] = Default::default();
    for round in 0..rounds {
        for k in 0..order.len() {
            let i = (k + round) % order.len();
            let t = order[i];
            progress(&format!(
                "vg bench bus: round {} of {rounds}, {per_round} frames of {bytes} B, {}",
                round + 1,
                t.name()
            ));
            let lat = send_all(
                t,
                &prefix,
                &socket,
                bytes,
                per_round + warm,
                Duration::from_millis(2),
            )?;
            if lat.len() < warm + per_round / 2 {
                return Err(anyhow!(
                    "{}: only {} of {} frames arrived",
                    t.name(),
                    lat.len(),
                    per_round + warm
                ));
            }
            all[i].extend_from_slice(&lat[warm..]);
        }
    }
    let p50: Vec<f64> = all.iter().map(|v| quantile_us(v, 0.5)).collect();
    let p99: Vec<f64> = all.iter().map(|v| quantile_us(v, 0.99)).collect();
    Ok(BusBench {
        bytes,
        zero_copy_p50_us: p50[0],
        copy_p50_us: p50[2],
        ratio: p50[2] / p50[0].max(1e-3),
        raw_p50_us: p50[1],
        layer_over_raw: p50[0] / p50[1].max(1e-3),
        blocking_p50_us: p50[3],
        p99_us: [p99[0], p99[1], p99[2], p99[3]],
        frames: all[0].len(),
    })
}

/// The header-only ring of `bench loop`: process i listens on ring i, sends on i + 1.
const RING_TOPICS: [Topic<Header>; 5] = [
    Topic::new("bench/ring0", 4, 0),
    Topic::new("bench/ring1", 4, 0),
    Topic::new("bench/ring2", 4, 0),
    Topic::new("bench/ring3", 4, 0),
    Topic::new("bench/ring4", 4, 0),
];

/// Processes in the header ring.
pub const RING_LEN: usize = RING_TOPICS.len();

/// One process of the header ring, run as `vg bench ring`: forwards every header from
/// ring `index` to ring `index + 1` (process 0 counts it one frame on) until stopped.
pub fn ring_peer(index: usize, prefix: &str) -> Result<()> {
    let input_topic = RING_TOPICS
        .get(index)
        .ok_or_else(|| input(format!("--index {index}: use 0…{}", RING_LEN - 1)))?;
    let bus = Bus::open(prefix, &format!("ring{index}"))?;
    let sub = bus.subscriber(input_topic)?;
    let publisher = bus.publisher(&RING_TOPICS[(index + 1) % RING_LEN])?;
    let ws = bus.waitset()?;
    let _g = ws
        .attach_notification(&sub)
        .map_err(|e| anyhow!("attaching: {e:?}"))?;
    if index == 0 {
        // Start the token once every process listens.
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let mut ready = true;
            for t in &RING_TOPICS {
                ready &= bus.topic_ports(t)?.is_some_and(|p| p.1 > 0);
            }
            if ready {
                break;
            }
            if Instant::now() >= deadline {
                return Err(anyhow!("the ring did not form"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(50));
        publisher.send(Header::new(0, monotonic_ns()))?;
    }
    loop {
        if !wait_timeout(&ws, Duration::from_millis(500))? {
            return Ok(());
        }
        while let Some(h) = sub.receive()? {
            let mut next = *h;
            if index == 0 {
                next.seq += 1;
                next.capture_ns = monotonic_ns();
            }
            publisher.send(next)?;
        }
    }
}

/// `vg bench loop`'s JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopBench {
    /// Lockstep frames per second of the whole deployment (camera rendering and every
    /// stage's work).
    pub loop_fps: f64,
    /// Rounds per second of the header-only ring of five processes.
    pub ring_fps: f64,
    /// loop / ring.
    pub ratio: f64,
    /// Seconds each was measured.
    pub seconds: f64,
}

/// Measures frames per second on `prefix`'s `topic` for `seconds` (after `warm` frames).
fn rate_of<T: vg_interfaces::messages::Message>(
    prefix: &str,
    topic: &Topic<T>,
    seq_of: impl Fn(&T) -> u64,
    seconds: f64,
    stop: &mut dyn FnMut() -> Result<()>,
) -> Result<f64> {
    let bus = Bus::open(prefix, "bench-watch")?;
    let sub = bus.subscriber(topic)?;
    let ws = bus.waitset()?;
    let _g = ws
        .attach_notification(&sub)
        .map_err(|e| anyhow!("attaching: {e:?}"))?;
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut first: Option<(u64, Instant)> = None;
    let mut last = (0, Instant::now());
    loop {
        if Instant::now() >= deadline {
            return Err(anyhow!("{}: no frames", topic.name));
        }
        if !wait_timeout(&ws, Duration::from_millis(100))? {
            return Err(anyhow!("interrupted"));
        }
        stop()?;
        while let Some(s) = sub.receive()? {
            let seq = seq_of(&s);
            let now = Instant::now();
            // Warm up over the first 50 frames.
            if first.is_none() && seq >= 50 {
                first = Some((seq, now));
            }
            last = (seq, now);
        }
        if let Some((s0, t0)) = first
            && last.1.duration_since(t0).as_secs_f64() >= seconds
        {
            return Ok((last.0 - s0) as f64 / last.1.duration_since(t0).as_secs_f64());
        }
    }
}

/// Runs `vg bench loop`: the deployment of `launch` in lockstep, then the header ring,
/// `seconds` each.
pub fn bench_loop(
    launch: &Path,
    world: &Path,
    seconds: f64,
    progress: &dyn Fn(&str),
) -> Result<LoopBench> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(input("--seconds must be a positive number"));
    }
    let prefix = format!(
        "{}-benchloop{}",
        vg_interfaces::topics::default_prefix(),
        std::process::id()
    );
    let out = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&out)?;
    // A short calibration drive first, so that the deployment explores from its first
    // frame (the loop measured is exploration's).
    let w = vg_eval::world::load_world(world)?;
    let calibration = vg_eval::explore::drive_calibration(
        &w,
        vg_eval::harness::LOOP_T_D * w.diagonal_m(),
        50,
        vg_eval::explore::ClassifierKind::Learned,
        1,
    )?;
    let calibration_file = out.join("given-calibration.json");
    calibration.save(&calibration_file)?;
    let opts = vg_deploy::run::DeployOptions {
        prefix: Some(prefix.clone()),
        clock: Some(vg_deploy::launch::Clock::Lockstep),
        calibration: Some(calibration_file),
        ..vg_deploy::run::DeployOptions::new(
            launch.to_owned(),
            world.to_owned(),
            1,
            out.clone(),
            f64::INFINITY,
        )
    };
    let (launch, values, _, _lock) = vg_deploy::run::prepare(&opts, prefix.clone())?;
    progress(&format!("vg bench loop: the deployment, {seconds} s"));
    let log: vg_deploy::launch::LogSink = std::sync::Arc::new(|l: &str| eprintln!("{l}"));
    let mut sup = vg_deploy::launch::Supervisor::start(launch.commands(&values), &prefix, log)?;
    let loop_fps = rate_of(
        &prefix,
        &vg_interfaces::topics::SIM_POSE,
        |p| p.header.seq,
        seconds,
        &mut || sup.poll(),
    );
    sup.shutdown();
    let _ = std::fs::remove_dir_all(&out);
    let loop_fps = loop_fps?;

    progress(&format!(
        "vg bench loop: the header ring of {RING_LEN} processes, {seconds} s"
    ));
    let exe = std::env::current_exe().context("finding the vg binary")?;
    let mut peers = Vec::new();
    for i in (0..RING_LEN).rev() {
        peers.push(
            Command::new(&exe)
                .args([
                    "bench",
                    "ring",
                    "--index",
                    &i.to_string(),
                    "--prefix",
                    &prefix,
                ])
                .stdin(Stdio::null())
                .spawn()
                .context("starting a ring process")?,
        );
    }
    let ring_fps = rate_of(&prefix, &RING_TOPICS[0], |h| h.seq, seconds, &mut || Ok(()));
    for p in &mut peers {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(p.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    for p in &mut peers {
        let _ = p.wait();
    }
    let ring_fps = ring_fps?;
    Ok(LoopBench {
        loop_fps,
        ring_fps,
        ratio: loop_fps / ring_fps,
        seconds,
    })
}
