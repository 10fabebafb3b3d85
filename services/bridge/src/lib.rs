//! `vg-bridge`: forwards topics between this host's iceoryx2 bus and Zenoh, so that a
//! deployment spans hosts (docs/launch.md, "Hosts").
//!
//! The bridge of each host publishes to Zenoh the topics its host's processes publish
//! and another host's subscribe (`--send`), and republishes on its bus what another
//! host sends that its processes subscribe to (`--receive`); `vg launch` works both
//! lists out from the topic table and the launch file's host placement. A sample
//! crosses as the bytes it uses behind an envelope ([`wire`]) under the Zenoh key
//! `{key prefix}/{topic}`; the receiving bridge republishes it with the same sequence
//! number, its times moved to its own clock ([`clock`]) and one `bridge` hop added
//! (from the sending bridge taking it in to the receiving one sending it on). A sample
//! of another build's layout is refused and counted, with one line.
//!
//! Order is kept: each wake-up, the sending bridge drains every topic until a pass
//! finds nothing new, then sends what it took in the order it was published (the last
//! hop's send time, then the topic table's loop order: a goal goes before the motion
//! command of the same step, which lockstep needs). Samples go reliably with blocking
//! congestion control (diagnostics excepted: those may drop), over explicit endpoints,
//! without multicast scouting.
//!
//! `sim/control` is request-response: the bridge of the simulator's host answers Zenoh
//! queries on `{key prefix}/sim/control` through the simulator's control server
//! (`--control serve`); the bridge of the host whose tools need it runs a control
//! server there that asks over Zenoh (`--control forward`).

#![warn(missing_docs)]

pub mod clock;
pub mod wire;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use vg_interfaces::messages::{AnyBits, SimControlResponse};
use vg_interfaces::topics::{self, Topic};
use vg_interfaces::{StageId, monotonic_ns};
use vg_node::bus::{Bus, Publisher, Subscriber, Waiter};
use vg_node::process::input;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// How the bridge takes part in `sim/control`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControlRole {
    /// Not at all: no host across needs the simulator's control, or it is here.
    None,
    /// The simulator is on this host: answer other hosts' requests through it.
    Serve,
    /// The simulator is on another host: serve this host's tools by asking it.
    Forward,
}

/// Zenoh's settings for the bridge.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ZenohOptions {
    /// A Zenoh configuration file (JSON5) to start from.
    pub config_file: Option<PathBuf>,
    /// `peer` (the default) or `client`.
    pub mode: Option<String>,
    /// Endpoints to listen on (`tcp/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (`tcp/192.168.1.10:7447`).
    pub connect: Vec<String>,
    /// Further Zenoh keys, each `key` = JSON5 value (`transport/link/tx/lease` = 2000).
    pub set: Vec<(String, String)>,
}

/// What one bridge does.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The local bus's service prefix.
    pub prefix: String,
    /// The prefix of every Zenoh key: the deployment's, the same on every host.
    pub key_prefix: String,
    /// This host's name (the launch file's `host`).
    pub host: String,
    /// Topics this host sends.
    pub send: Vec<String>,
    /// Topics this host receives.
    pub receive: Vec<String>,
    /// The bridge's part in `sim/control`.
    pub control: ControlRole,
    /// Zenoh's settings.
    pub zenoh: ZenohOptions,
    /// Estimate each peer's clock offset by pings even when it shares this machine's
    /// boot (and so its clock): to see how good the estimate is where the truth is 0.
    pub estimate_offset: bool,
}

/// The simulator's control service, as log lines name it.
const SIM_CONTROL: &str = topics::SIM_CONTROL;

/// How long the simulator's host's bridge waits for the simulator (within
/// [`FORWARD_TIMEOUT`]: an answer it gives is one the asking bridge still waits for).
pub const SERVE_TIMEOUT: Duration = Duration::from_millis(300);

/// How long a forwarded control request waits for the simulator's host: less than the
/// 500 ms `vg run` gives a request, so that a request the far side did not answer is
/// dropped (and asked again by the client) before the client asks again — never
/// carried out late, after a newer one.
pub const FORWARD_TIMEOUT: Duration = Duration::from_millis(400);

/// How long the bridge waits for a peer before it says it has none (and keeps trying).
pub const PEER_WAIT: Duration = Duration::from_secs(4);

/// A Zenoh error as a phrase: without the source location Zenoh appends, and with its
/// quoted strings unwrapped.
pub fn plain(e: &dyn std::fmt::Display) -> String {
    let text = e.to_string();
    let text = match text.find(" at /") {
        Some(i) => &text[..i],
        None => text.as_str(),
    };
    // A JSON5 error's message, without the wrapping.
    let text = match (text.find("Json5Err"), text.find("msg: \"")) {
        (Some(j), Some(m)) if j < m => format!("{}{}", &text[..j], &text[m + 6..]),
        _ => text.to_owned(),
    };
    let text = text.trim_end_matches(|c| "\"}) ".contains(c));
    text.replace("Str(\"", "")
        .replace("\")", "")
        .trim_end_matches('.')
        .to_owned()
}

/// The Zenoh configuration `z` asks for, every fault an input error naming its key.
pub fn zenoh_config(z: &ZenohOptions) -> Result<zenoh::Config> {
    let mut config = match &z.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| {
            input(format!(
                "{}: not a Zenoh configuration: {}",
                path.display(),
                plain(&e)
            ))
        })?,
        None => zenoh::Config::default(),
    };
    let mut set = |key: &str, value: String, said: &str| -> Result<()> {
        config.insert_json5(key, &value).map_err(|e| {
            input(format!(
                "{said}: Zenoh refuses {key} = {value}: {}",
                plain(&e)
            ))
        })
    };
    let list = |v: &[String]| serde_json::Value::from(v.to_vec()).to_string();
    set(
        "mode",
        serde_json::Value::from(z.mode.as_deref().unwrap_or("peer")).to_string(),
        "the Zenoh mode",
    )?;
    // Explicit endpoints only: no multicast scouting, no gossip to strangers.
    set("scouting/multicast/enabled", "false".into(), "scouting")?;
    // Open at once; a peer not reachable yet is said (one line) and tried again.
    set(
        "open/return_conditions/connect_scouted",
        "false".into(),
        "the open conditions",
    )?;
    // A lost peer is tried again at least every second.
    set(
        "connect/retry",
        r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
        "the retry period",
    )?;
    // Listening only where asked (Zenoh's peers listen on every interface by default).
    if !z.listen.is_empty() || z.config_file.is_none() {
        set("listen/endpoints", list(&z.listen), "--zenoh-listen")?;
    }
    if !z.connect.is_empty() {
        set("connect/endpoints", list(&z.connect), "--zenoh-connect")?;
    }
    for (key, value) in &z.set {
        set(key, value.clone(), &format!("zenoh key {key}"))?;
    }
    Ok(config)
}

/// The endpoints as a phrase for a line: what is listened on and connected to.
fn describe_endpoints(z: &ZenohOptions) -> String {
    let mut parts = Vec::new();
    if !z.listen.is_empty() {
        parts.push(format!("listening on {}", z.listen.join(" ")));
    }
    if !z.connect.is_empty() {
        parts.push(format!("connecting to {}", z.connect.join(" ")));
    }
    if parts.is_empty() {
        "the endpoints of the Zenoh configuration".to_owned()
    } else {
        parts.join(", ")
    }
}

/// The bridge's counters, shared by its threads and reported when it stops.
#[derive(Debug, Default)]
pub struct Counters {
    /// Samples sent to Zenoh.
    pub sent: AtomicU64,
    /// Samples taken from Zenoh and republished.
    pub received: AtomicU64,
    /// Samples from Zenoh refused: another build's layout, the wrong size, or failing
    /// their type's check.
    pub refused: AtomicU64,
    /// Control requests carried across (either way).
    pub requests: AtomicU64,
}

/// One topic's subscriber on this bus, sending to Zenoh (type erased).
trait Outbound {
    /// Takes in every waiting sample as (order key, topic index, wire bytes).
    fn take(&self, into: &mut Vec<(u64, usize, Vec<u8>)>) -> Result<()>;
    /// Attaches the subscriber to the WaitSet.
    fn attach<'a>(
        &'a self,
        ws: &'a Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, vg_node::bus::Ipc>>;
}

struct Out<T: AnyBits> {
    sub: Subscriber<T>,
    index: usize,
    fingerprint: u64,
    sender: u64,
}

impl<T: AnyBits> Outbound for Out<T> {
    fn take(&self, into: &mut Vec<(u64, usize, Vec<u8>)>) -> Result<()> {
        while let Some(s) = self.sub.receive()? {
            let value: &T = &s;
            let h = value.header();
            // What a bridge republished here came from another host: never send it back.
            let last = h.hops().last();
            if last.is_some_and(|hop| hop.stage == StageId::Bridge as u32) {
                continue;
            }
            let key = last.map_or(h.capture_ns, |hop| hop.sent_ns);
            let bytes = wire::encode(self.fingerprint, self.sender, monotonic_ns(), value);
            into.push((key, self.index, bytes));
        }
        Ok(())
    }
    fn attach<'a>(
        &'a self,
        ws: &'a Waiter,
    ) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, vg_node::bus::Ipc>> {
        Ok(vg_node::bus::attach(ws, &self.sub)?)
    }
}

/// Republishes a sample from Zenoh on this bus; `Err` is the bus failing, `Ok(false)` a
/// refused sample (counted, said).
type Republish = Box<dyn Fn(&[u8], &clock::Clocks) -> Result<bool>>;

fn republisher<T: AnyBits>(
    bus: &Bus,
    topic: &Topic<T>,
    row: &topics::TopicInfo,
) -> Result<Republish> {
    let publisher: Publisher<T> = bus.publisher(topic)?;
    let ours = wire::fingerprint::<T>(row.name, row.payload);
    let name = row.name;
    let layout = wire::layout::<T>(row.name, row.payload);
    let warned = std::cell::Cell::new(0u64);
    let say = move |why: String| {
        let n = warned.get() + 1;
        warned.set(n);
        if n == 1 || n.is_power_of_two() {
            tracing::warn!("{name}: refused a sample from another host ({why}); {n} so far");
        }
    };
    Ok(Box::new(move |bytes: &[u8], clocks: &clock::Clocks| {
        let e = match wire::decode::<T>(bytes, ours) {
            Ok(e) => e,
            Err(wire::Refusal::Size) => {
                say("the wrong size".into());
                return Ok(false);
            }
            Err(wire::Refusal::Layout { theirs }) => {
                say(format!(
                    "another build: its layout fingerprint {theirs:#018x} is not this build's {ours:#018x}, {layout}"
                ));
                return Ok(false);
            }
        };
        let offset = clocks.offset_ns(e.sender);
        let sent = monotonic_ns();
        let received = e.received_ns.saturating_add_signed(-offset).min(sent);
        let outcome = publisher.send_used(e.used, |h| {
            wire::shift_times(h, offset);
            h.push_hop(StageId::Bridge, received, sent);
        })?;
        match outcome {
            Ok(()) => Ok(true),
            Err(why) => {
                say(why.to_owned());
                Ok(false)
            }
        }
    }))
}

fn outbound<T: AnyBits>(
    bus: &Bus,
    topic: &Topic<T>,
    row: &topics::TopicInfo,
    index: usize,
    sender: u64,
) -> Result<Box<dyn Outbound>> {
    Ok(Box::new(Out {
        sub: bus.subscriber(topic)?,
        index,
        fingerprint: wire::fingerprint::<T>(row.name, row.payload),
        sender,
    }))
}

/// The topic table's row of `name`, or an input error.
fn row(name: &str) -> Result<&'static topics::TopicInfo> {
    topics::info(name).ok_or_else(|| {
        input(format!(
            "unknown topic {name:?} (known: {})",
            topics::topic_names().collect::<Vec<_>>().join(", ")
        ))
    })
}

/// The loop-order index of a topic in the table (the order key's tie-break).
fn table_index(name: &str) -> usize {
    topics::TABLE
        .iter()
        .position(|t| t.name == name)
        .unwrap_or(usize::MAX)
}

/// Checks the options before anything starts.
pub fn check(opts: &Options) -> Result<()> {
    for name in opts.send.iter().chain(&opts.receive) {
        row(name)?;
    }
    if !vg_interfaces::topics::valid_host(&opts.host) {
        return Err(input(format!(
            "--host {:?}: use letters, digits, - and _",
            opts.host
        )));
    }
    zenoh::key_expr::KeyExpr::try_from(format!("{}/x", opts.key_prefix))
        .map_err(|e| input(format!("--key-prefix {:?}: {e}", opts.key_prefix)))?;
    zenoh_config(&opts.zenoh)?;
    Ok(())
}

/// Runs the bridge until SIGINT or SIGTERM.
pub fn run(opts: &Options) -> Result<()> {
    check(opts)?;
    let config = zenoh_config(&opts.zenoh)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| input(format!("cannot start Zenoh: {}", plain(&e))))?;
    let session = Arc::new(session);
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Counters::default());
    let me = wire::host_id(&opts.host);
    let clocks = Arc::new(clock::Clocks::new(me));

    let mut threads = Vec::new();
    threads.push(clock::spawn(
        session.clone(),
        opts.key_prefix.clone(),
        opts.host.clone(),
        describe_endpoints(&opts.zenoh),
        opts.estimate_offset,
        clocks.clone(),
        stop.clone(),
    )?);
    threads.push(spawn_receiver(opts, &session, &clocks, &stop, &counters)?);
    match opts.control {
        ControlRole::None => {}
        ControlRole::Serve => threads.push(spawn_control_server(opts, &session, &stop, &counters)?),
        ControlRole::Forward => {
            threads.push(spawn_control_forward(opts, &session, &stop, &counters)?)
        }
    }
    tracing::info!(
        "host {} on prefix {}: sending [{}], receiving [{}], {SIM_CONTROL} {:?}",
        opts.host,
        opts.prefix,
        opts.send.join(" "),
        opts.receive.join(" "),
        opts.control
    );
    let result = send_loop(opts, &session, me, &counters, &stop);
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    tracing::info!(
        "stopped: {} samples sent, {} received, {} refused, {} control requests",
        counters.sent.load(Ordering::Relaxed),
        counters.received.load(Ordering::Relaxed),
        counters.refused.load(Ordering::Relaxed),
        counters.requests.load(Ordering::Relaxed)
    );
    result
}

/// The main thread: this bus → Zenoh, until a signal.
fn send_loop(
    opts: &Options,
    session: &zenoh::Session,
    me: u64,
    counters: &Counters,
    failed: &AtomicBool,
) -> Result<()> {
    let bus = Bus::open(&opts.prefix, "bridge-out").context("joining the bus")?;
    let mut outs: Vec<Box<dyn Outbound>> = Vec::new();
    let mut publishers = Vec::new();
    for (i, name) in opts.send.iter().enumerate() {
        let r = row(name)?;
        outs.push(vg_interfaces::with_topic!(
            r.name,
            |t| outbound(&bus, t, r, i, me),
            Err(anyhow!("unknown topic {name}"))
        )?);
        let congestion = if r.name == topics::DIAGNOSTICS.name {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        };
        // Camera frames (tens of kB) and diagnostics on a queue of their own, behind
        // the loop's small samples: a frame never holds a ring or a wheel command up.
        // The small ones share one queue, so their order is kept (a goal before the
        // motion command of its step).
        let priority = if r.name == topics::CAMERA_FRAME.name || r.name == topics::DIAGNOSTICS.name
        {
            Priority::DataLow
        } else {
            Priority::Data
        };
        let key = format!("{}/{}", opts.key_prefix, r.name);
        publishers.push(
            session
                .declare_publisher(key.clone())
                .congestion_control(congestion)
                .priority(priority)
                // Sent at once, never held back to fill a batch.
                .express(true)
                .wait()
                .map_err(|e| anyhow!("declaring the Zenoh publisher {key}: {e}"))?,
        );
    }
    let order: Vec<usize> = opts.send.iter().map(|n| table_index(n)).collect();
    let waitset = bus.waitset()?;
    // A timer too: a bridge that only receives still wakes to see a signal.
    let _timer = vg_node::bus::attach_interval(&waitset, Duration::from_millis(500))?;
    let mut guards = Vec::new();
    for o in &outs {
        guards.push(o.attach(&waitset)?);
    }
    let mut taken = Vec::new();
    loop {
        if !vg_node::bus::wait_timeout(&waitset, Duration::from_millis(500))? {
            return Ok(());
        }
        // Another thread of the bridge failed (its line above): end, to be restarted.
        if failed.load(Ordering::Relaxed) {
            return Err(anyhow!("a thread of the bridge failed"));
        }
        // Until a pass finds nothing new: all that was published before it is taken.
        loop {
            let before = taken.len();
            for o in &outs {
                o.take(&mut taken)?;
            }
            if taken.len() == before {
                break;
            }
        }
        taken.sort_by_key(|(key, i, _)| (*key, order[*i]));
        for (_, i, bytes) in taken.drain(..) {
            publishers[i]
                .put(bytes)
                .wait()
                .map_err(|e| anyhow!("sending {} to Zenoh: {e}", opts.send[i]))?;
            counters.sent.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Zenoh → this bus: the subscribers' callbacks queue what arrives, in order; one
/// thread republishes it.
fn spawn_receiver(
    opts: &Options,
    session: &Arc<zenoh::Session>,
    clocks: &Arc<clock::Clocks>,
    stop: &Arc<AtomicBool>,
    counters: &Arc<Counters>,
) -> Result<std::thread::JoinHandle<()>> {
    let (tx, rx) = crossbeam::channel::bounded::<(usize, Vec<u8>)>(1024);
    let mut subscribers = Vec::new();
    for (i, name) in opts.receive.iter().enumerate() {
        let key = format!("{}/{name}", opts.key_prefix);
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    // Blocking when the republisher is behind: back-pressure to the
                    // sender, never a dropped loop sample.
                    let _ = tx.send((i, sample.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(|e| anyhow!("declaring the Zenoh subscriber {key}: {e}"))?,
        );
    }
    let names = opts.receive.clone();
    let prefix = opts.prefix.clone();
    let clocks = clocks.clone();
    let stop = stop.clone();
    let counters = counters.clone();
    let setup_names = names.clone();
    spawn_set_up(
        "bridge-in",
        move || -> Result<(Bus, Vec<Republish>)> {
            let bus = Bus::open(&prefix, "bridge-in").context("joining the bus")?;
            let mut outlets = Vec::new();
            for name in &setup_names {
                let r = row(name)?;
                outlets.push(vg_interfaces::with_topic!(
                    r.name,
                    |t| republisher(&bus, t, r),
                    Err(anyhow!("unknown topic {name}"))
                )?);
            }
            Ok((bus, outlets))
        },
        move |(_bus, outlets)| {
            let _subscribers = subscribers;
            while !stop.load(Ordering::Relaxed) {
                let Ok((i, bytes)) = rx.recv_timeout(Duration::from_millis(100)) else {
                    continue;
                };
                match outlets[i](&bytes, &clocks) {
                    Ok(true) => counters.received.fetch_add(1, Ordering::Relaxed),
                    Ok(false) => counters.refused.fetch_add(1, Ordering::Relaxed),
                    Err(e) => {
                        tracing::error!("republishing {}: {e:#}", names[i]);
                        stop.store(true, Ordering::Relaxed);
                        return;
                    }
                };
            }
        },
    )
}

/// Starts thread `name`, which first runs `setup` (bus ports are not `Send`: they are
/// made on the thread that uses them), then `body` with what it made; an error of
/// `setup` is returned here, before the bridge goes on.
fn spawn_set_up<S>(
    name: &str,
    setup: impl FnOnce() -> Result<S> + Send + 'static,
    body: impl FnOnce(S) + Send + 'static,
) -> Result<std::thread::JoinHandle<()>> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
    let handle = std::thread::Builder::new()
        .name(name.to_owned())
        .spawn(move || match setup() {
            Ok(made) => {
                let _ = ready_tx.send(Ok(()));
                body(made);
            }
            Err(e) => {
                let _ = ready_tx.send(Err(e));
            }
        })?;
    ready_rx
        .recv()
        .map_err(|_| anyhow!("thread {name} ended before it was ready"))??;
    Ok(handle)
}

/// The simulator is here: answer `{key prefix}/sim/control` queries through its server.
fn spawn_control_server(
    opts: &Options,
    session: &Arc<zenoh::Session>,
    stop: &Arc<AtomicBool>,
    counters: &Arc<Counters>,
) -> Result<std::thread::JoinHandle<()>> {
    let key = format!("{}/{}", opts.key_prefix, topics::SIM_CONTROL);
    let queryable = session
        .declare_queryable(key.clone())
        .wait()
        .map_err(|e| anyhow!("declaring the Zenoh queryable {key}: {e}"))?;
    let prefix = opts.prefix.clone();
    let stop = stop.clone();
    let counters = counters.clone();
    Ok(std::thread::Builder::new()
        .name("bridge-control".into())
        .spawn(move || {
            let client = match Bus::open(&prefix, "bridge-control")
                .and_then(|bus| bus.control_client().map(|c| (bus, c)))
            {
                Ok(x) => x,
                Err(e) => {
                    tracing::error!("{SIM_CONTROL}: {e}");
                    stop.store(true, Ordering::Relaxed);
                    return;
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(query)) = queryable.recv_timeout(Duration::from_millis(100)) else {
                    continue;
                };
                let request = query
                    .payload()
                    .and_then(|p| wire::decode_request(&p.to_bytes()));
                let answer = match request {
                    Some(r) => match client.1.request(r, SERVE_TIMEOUT) {
                        Ok(a) => a,
                        Err(e) => {
                            // No answer: the asking bridge's client will ask again.
                            tracing::warn!("{SIM_CONTROL}: {e}");
                            continue;
                        }
                    },
                    None => SimControlResponse::refused(),
                };
                counters.requests.fetch_add(1, Ordering::Relaxed);
                if let Err(e) = query
                    .reply(query.key_expr().clone(), wire::encode_response(&answer))
                    .wait()
                {
                    tracing::warn!("{SIM_CONTROL}: cannot answer: {e}");
                }
            }
        })?)
}

/// The simulator is on another host: a control server here asks it over Zenoh.
fn spawn_control_forward(
    opts: &Options,
    session: &Arc<zenoh::Session>,
    stop: &Arc<AtomicBool>,
    counters: &Arc<Counters>,
) -> Result<std::thread::JoinHandle<()>> {
    let key = format!("{}/{}", opts.key_prefix, topics::SIM_CONTROL);
    let prefix = opts.prefix.clone();
    let session = session.clone();
    let stop = stop.clone();
    let counters = counters.clone();
    spawn_set_up(
        "bridge-control",
        move || -> Result<_> {
            let bus = Bus::open(&prefix, "bridge-control").context("joining the bus")?;
            let server = bus.control_server()?;
            let waitset = bus.waitset()?;
            Ok((bus, server, waitset))
        },
        move |(_bus, server, waitset)| {
            let Ok(_guard) = vg_node::bus::attach(&waitset, &server) else {
                return;
            };
            let unanswered = std::cell::Cell::new(0u64);
            // The answer from the simulator's host, or none (the request is dropped and
            // its client asks again): no host to answer yet, or no answer in time.
            let ask =
                |r: &vg_interfaces::messages::SimControlRequest| -> Option<SimControlResponse> {
                    counters.requests.fetch_add(1, Ordering::Relaxed);
                    let deadline = Instant::now() + FORWARD_TIMEOUT;
                    while Instant::now() < deadline {
                        let replies = session
                            .get(key.clone())
                            .payload(wire::encode_request(r))
                            .timeout(deadline.saturating_duration_since(Instant::now()))
                            .wait()
                            .ok()?;
                        while let Ok(Some(reply)) =
                            replies.recv_timeout(deadline.saturating_duration_since(Instant::now()))
                        {
                            if let Ok(sample) = reply.result()
                                && let Some(a) = wire::decode_response(&sample.payload().to_bytes())
                            {
                                return Some(a);
                            }
                        }
                        // No queryable at all answers at once: the host is not there yet.
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    let n = unanswered.get() + 1;
                    unanswered.set(n);
                    if n == 1 || n.is_power_of_two() {
                        tracing::warn!(
                            "{SIM_CONTROL}: the simulator's host did not answer within {} ms ({n} so far); the request is left for its client to repeat",
                            FORWARD_TIMEOUT.as_millis()
                        );
                    }
                    None
                };
            while !stop.load(Ordering::Relaxed) {
                match vg_node::bus::wait_timeout(&waitset, Duration::from_millis(100)) {
                    Ok(true) => {}
                    Ok(false) => return,
                    Err(e) => {
                        tracing::error!("{SIM_CONTROL}: {e}");
                        stop.store(true, Ordering::Relaxed);
                        return;
                    }
                }
                if let Err(e) = server.serve_or_drop(ask) {
                    tracing::error!("{SIM_CONTROL}: {e}");
                    stop.store(true, Ordering::Relaxed);
                    return;
                }
            }
        },
    )
}
