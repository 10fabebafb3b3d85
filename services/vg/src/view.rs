//! `vg view`: the running bus served over the Foxglove WebSocket protocol, so that
//! Foxglove's app ("Open connection → Foxglove WebSocket") shows the robot live: the
//! camera image, the ring, the pose (`viz/pose`, `viz/tf`) and path (`viz/path`), the
//! graph growing (`viz/graph`; loaded from `graph.bin` and the journal first with
//! `--dir`), the homing goal and vector (`viz/homing`, beside the raw topics) — the same
//! channels a recording holds, made by the same [`Translator`].
//!
//! The server is the Foxglove SDK's: each client has a bounded queue, and a client that
//! does not keep up loses its oldest messages; nothing waits for it, so the viewer's
//! subscriber loop — and the deployment behind it — never slows for a slow client.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Result, anyhow};
use foxglove::{PartialMetadata, RawChannel, Schema};
use serde::Serialize;
use vg_node::bus::Bus;
use vg_record::channels::{ChannelSpec, Out, Translator};

use crate::error::input;
use crate::record::{Pumped, Tap, open_tap, parse_topics};

/// Messages a client may have queued before its oldest are dropped.
pub const CLIENT_BACKLOG: usize = 256;

/// The graph scene is sent again this often, so that a client that subscribes while
/// no event comes (before exploration, after it) still gets the graph.
const SCENE_REPEAT: Duration = Duration::from_secs(1);

/// The topics `vg view` serves unless told otherwise.
pub fn default_topics() -> String {
    use vg_interfaces::topics::{
        CAMERA_FRAME, GRAPH_EVENT, GRAPH_TRIAL, HOMING_GOAL, HOMING_VECTOR, ROBOT_MOTION, SIM_POSE,
        VISION_RING,
    };
    [
        CAMERA_FRAME.name,
        VISION_RING.name,
        SIM_POSE.name,
        HOMING_GOAL.name,
        HOMING_VECTOR.name,
        ROBOT_MOTION.name,
        GRAPH_EVENT.name,
        GRAPH_TRIAL.name,
    ]
    .join(",")
}

/// What `vg view` did when it stopped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewSummary {
    /// Where it served.
    pub address: String,
    /// Messages logged, by channel.
    pub channels: BTreeMap<String, u64>,
    /// Clients that connected at the end.
    pub clients: usize,
}

/// The server's channels: every one the tapped topics can make, made before the server
/// starts (a client that connects is then told of them all before it can subscribe;
/// the Foxglove SDK's server can refuse a subscription to a channel made while the
/// client was connected).
struct Channels {
    ctx: Arc<foxglove::Context>,
    open: BTreeMap<String, Arc<RawChannel>>,
    counts: BTreeMap<String, u64>,
}

impl Channels {
    fn open(&mut self, spec: &ChannelSpec) -> Result<Arc<RawChannel>> {
        if let Some(c) = self.open.get(&spec.topic) {
            return Ok(c.clone());
        }
        let (name, encoding, data) = spec.schema.clone();
        let c = self
            .ctx
            .channel_builder(spec.topic.clone())
            .message_encoding(spec.message_encoding)
            .schema(Schema::new(name, encoding, data))
            .build_raw()?;
        self.open.insert(spec.topic.clone(), c.clone());
        Ok(c)
    }

    fn log(&mut self, out: &Out, log_ns: u64) -> Result<()> {
        let channel = match self.open.get(&out.topic) {
            Some(c) => c.clone(),
            None => self.open(&out.spec().map_err(|e| anyhow!(e))?)?,
        };
        channel.log_with_meta(&out.data, PartialMetadata::with_log_time(log_ns));
        *self.counts.entry(out.topic.clone()).or_default() += 1;
        Ok(())
    }
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The graph of a run folder, for a viewer that starts after exploration began.
fn preload(translator: &mut Translator, dir: &Path) -> Result<()> {
    let g = vg_eval::labels::committed_graph(dir)?;
    let nodes: Vec<(u64, Option<[f64; 2]>)> = g
        .nodes()
        .map(|n| (n.id, n.pose.map(|p| [p[0], p[1]])))
        .collect();
    let edges: Vec<(u64, u64, bool)> = g
        .edges()
        .map(|(a, b, k)| (*a, *b, *k == vg_graph::EdgeKind::Link))
        .collect();
    translator.preload(&nodes, &edges);
    Ok(())
}

/// Lowers this thread's scheduling priority to `nice` (threads started after it, the
/// server's among them, inherit it), so that on a loaded machine the loop's stages win
/// the CPU over the viewer. Fails soft: a priority that cannot be set is said once.
fn lower_priority(nice: i32) {
    if nice == 0 {
        return;
    }
    // SAFETY: setpriority takes plain integers and touches no memory of ours; `who` 0
    // is the calling thread.
    let r = unsafe { nix::libc::setpriority(nix::libc::PRIO_PROCESS, 0, nice) };
    if r != 0 {
        eprintln!(
            "vg view: cannot take nice {nice} ({}); serving at normal priority",
            std::io::Error::last_os_error()
        );
    }
}

/// Samples that could not be shown: the first is said at once, then at most a line
/// each [`UNTRANSLATED_EVERY`] with how many more there were (a fault that repeats at
/// 30 Hz is one line, not thirty a second).
#[derive(Default)]
struct Untranslated {
    said: Option<std::time::Instant>,
    since: u64,
}

/// How often `vg view` repeats that samples cannot be shown.
const UNTRANSLATED_EVERY: Duration = Duration::from_secs(10);

impl Untranslated {
    fn note(&mut self, topic: &str, e: &str) {
        self.since += 1;
        if self.said.is_none_or(|t| t.elapsed() >= UNTRANSLATED_EVERY) {
            let more = if self.since > 1 {
                format!(" ({} not shown since the last such line)", self.since)
            } else {
                String::new()
            };
            eprintln!("vg view: a sample of {topic} not shown: {e}{more}");
            self.said = Some(std::time::Instant::now());
            self.since = 0;
        }
    }
}

/// Serves `topic_list` of deployment `prefix` on `bind` until Ctrl-C or SIGTERM (or
/// `seconds`), at scheduling priority `nice`; `ready` is told the address once clients
/// can connect.
pub fn view(
    prefix: &str,
    bind: SocketAddr,
    topic_list: &str,
    dir: Option<&Path>,
    seconds: Option<f64>,
    nice: i32,
    ready: &dyn Fn(SocketAddr),
) -> Result<ViewSummary> {
    let names = parse_topics(topic_list)?;
    if seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return Err(input("--seconds must be a positive number"));
    }
    if !(0..=19).contains(&nice) {
        return Err(input("--nice must be 0 to 19"));
    }
    lower_priority(nice);
    let mut translator = Translator::default();
    if let Some(dir) = dir {
        preload(&mut translator, dir)?;
    }
    let ctx = foxglove::Context::new();
    let mut channels = Channels {
        ctx: ctx.clone(),
        open: BTreeMap::new(),
        counts: BTreeMap::new(),
    };
    let bus = Bus::open(prefix, "view")?;
    let taps: Vec<Box<dyn Tap>> = names
        .iter()
        .map(|n| open_tap(&bus, n))
        .collect::<Result<_>>()?;
    for (name, tap) in names.iter().zip(&taps) {
        for spec in Translator::channels_of(name, &tap.example()).map_err(|e| anyhow!(e))? {
            channels.open(&spec)?;
        }
    }
    if translator.has_graph() {
        channels.open(&Translator::graph_channel().map_err(|e| anyhow!(e))?)?;
    }
    let server = ctx
        .websocket_server()
        .name(format!("viewgraph {prefix}"))
        .bind(bind.ip().to_string(), bind.port())
        .message_backlog_size(CLIENT_BACKLOG)
        .start_blocking()
        .map_err(|e| input(format!("cannot serve on {bind}: {e}")))?;
    let address = SocketAddr::new(bind.ip(), server.port());
    let mut scene_sent: Option<std::time::Instant> = None;
    let ws = bus.waitset()?;
    let _guards: Vec<_> = taps.iter().map(|t| t.attach(&ws)).collect::<Result<_>>()?;
    ready(address);
    let end = seconds.map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
    let mut untranslated = Untranslated::default();
    let pumped = crate::record::pump(&ws, &taps, end, &mut |event| {
        match event {
            Pumped::Sample(i, p) => {
                let now = unix_ns();
                match translator.translate(&names[i], &p, now) {
                    Ok(outs) => {
                        for out in &outs {
                            channels.log(out, now)?;
                        }
                    }
                    Err(e) => untranslated.note(&names[i], &e),
                }
            }
            Pumped::Drained => {
                let due = scene_sent.is_none_or(|t| t.elapsed() >= SCENE_REPEAT);
                if translator.has_graph() && due {
                    let now = unix_ns();
                    let scene = translator.scene_message(now).map_err(|e| anyhow!(e))?;
                    channels.log(&scene, now)?;
                    scene_sent = Some(std::time::Instant::now());
                }
            }
        }
        Ok(())
    });
    let clients = server.client_count();
    server.stop().wait_blocking();
    pumped?;
    Ok(ViewSummary {
        address: address.to_string(),
        channels: channels.counts,
        clients,
    })
}
