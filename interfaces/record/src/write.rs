//! The MCAP writer of `vg record`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use crate::channels::{
    self, GraphScene, HEADER_SCHEMA, HEADER_SUFFIX, VIZ_GRAPH, VIZ_POSE, VIZ_TF,
};
use crate::{Payload, RecordingError};

/// The longest stretch of log time whose samples are held in an unfinished chunk: a
/// recorder killed part way loses at most this much (and what it had not yet been
/// handed).
pub const FLUSH_EVERY_NS: u64 = 1_000_000_000;

/// The graph scene is redrawn at most this often (log time) while events come in.
const SCENE_EVERY_NS: u64 = 500_000_000;

/// The name of the metadata record that says what was recorded.
pub(crate) const META: &str = "viewgraph";
/// The name of the metadata record a clean stop writes last.
pub(crate) const META_END: &str = "viewgraph.end";

/// Where log times come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Simulated time: the caller's times are the simulator's, ns.
    Sim,
    /// The wall clock: the caller's times count from `epoch_ns` (Unix time, ns).
    Wall {
        /// Unix time of the recording's start, ns.
        epoch_ns: u64,
    },
}

impl Clock {
    fn epoch_ns(self) -> u64 {
        match self {
            Clock::Sim => 0,
            Clock::Wall { epoch_ns } => epoch_ns,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Clock::Sim => "sim",
            Clock::Wall { .. } => "wall",
        }
    }
}

/// Writes a recording sample by sample into MCAP. Channels are added as their first
/// sample arrives (each with the schema of what it carries); a chunk is finished at
/// least every [`FLUSH_EVERY_NS`] of log time; [`Writer::finish`] writes the summary,
/// which marks a clean stop.
pub struct Writer {
    path: PathBuf,
    out: mcap::Writer<BufWriter<File>>,
    topics: Vec<String>,
    clock: Clock,
    /// Each topic's channel, once it has one.
    channels: Vec<Option<u16>>,
    /// The frame-header channel of each topic that has one.
    header_channels: Vec<Option<u16>>,
    viz_pose: Option<(u16, u16)>,
    viz_graph: Option<u16>,
    scene: GraphScene,
    last_position: Option<[f64; 2]>,
    last_scene_ns: Option<u64>,
    last_flush_ns: u64,
    last_log_ns: u64,
    counts: BTreeMap<String, u64>,
    raw_bytes: u64,
}

impl Writer {
    /// Creates `path` (replacing it) for `topics` of deployment `prefix`, its log times
    /// on `clock`.
    pub fn create(
        path: &Path,
        topics: &[String],
        prefix: &str,
        clock: Clock,
    ) -> Result<Writer, RecordingError> {
        let file = File::create(path).map_err(|e| RecordingError::Io {
            path: path.to_path_buf(),
            what: "cannot create",
            source: e,
        })?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .profile("")
            .library(concat!("viewgraph ", env!("CARGO_PKG_VERSION")));
        let fail = |source| RecordingError::Write {
            path: path.to_path_buf(),
            source,
        };
        let mut out = options.create(BufWriter::new(file)).map_err(fail)?;
        let metadata = BTreeMap::from([
            ("prefix".to_owned(), prefix.to_owned()),
            ("topics".to_owned(), topics.join(",")),
            ("clock".to_owned(), clock.name().to_owned()),
            ("epoch_ns".to_owned(), clock.epoch_ns().to_string()),
        ]);
        out.write_metadata(&Metadata {
            name: META.to_owned(),
            metadata,
        })
        .map_err(fail)?;
        out.flush().map_err(fail)?;
        Ok(Writer {
            path: path.to_path_buf(),
            out,
            topics: topics.to_vec(),
            clock,
            channels: vec![None; topics.len()],
            header_channels: vec![None; topics.len()],
            viz_pose: None,
            viz_graph: None,
            scene: GraphScene::default(),
            last_position: None,
            last_scene_ns: None,
            last_flush_ns: 0,
            last_log_ns: 0,
            counts: BTreeMap::new(),
            raw_bytes: 0,
        })
    }

    fn fail(&self, source: mcap::McapError) -> RecordingError {
        RecordingError::Write {
            path: self.path.clone(),
            source,
        }
    }

    fn encoding(&self, what: String) -> RecordingError {
        RecordingError::Malformed {
            path: self.path.clone(),
            what: format!("cannot encode a sample: {what}"),
        }
    }

    /// Adds a channel `topic` with a schema (name, encoding, data).
    fn channel(
        &mut self,
        topic: &str,
        schema: (String, String, Vec<u8>),
        message_encoding: &str,
    ) -> Result<u16, RecordingError> {
        let (name, encoding, data) = schema;
        let schema = self
            .out
            .add_schema(&name, &encoding, &data)
            .map_err(|e| self.fail(e))?;
        self.out
            .add_channel(schema, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| self.fail(e))
    }

    fn put(
        &mut self,
        channel: u16,
        topic: &str,
        seq: u64,
        log_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: seq as u32,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.out
            .write_to_known_channel(&header, data)
            .map_err(|e| self.fail(e))?;
        *self.counts.entry(topic.to_owned()).or_default() += 1;
        Ok(())
    }

    /// Appends one sample of topic index `topic` at `t_ns` on the recording's clock.
    pub fn sample(
        &mut self,
        topic: u16,
        t_ns: u64,
        payload: &Payload,
    ) -> Result<(), RecordingError> {
        let k = topic as usize;
        let name =
            self.topics.get(k).cloned().ok_or_else(|| {
                self.encoding(format!("topic #{topic} was not named at the start"))
            })?;
        let log_ns = self.clock.epoch_ns().saturating_add(t_ns);
        let seq = payload.header().seq;
        self.last_log_ns = self.last_log_ns.max(log_ns);
        match payload {
            Payload::Frame {
                header,
                width,
                height,
                pixels,
            } => {
                let header_topic = format!("{name}{HEADER_SUFFIX}");
                let header_bytes = channels::header_json(header).map_err(|e| self.encoding(e))?;
                let hc = match self.header_channels[k] {
                    Some(c) => c,
                    None => {
                        let v: serde_json::Value = serde_json::from_slice(&header_bytes)
                            .map_err(|e| self.encoding(e.to_string()))?;
                        let doc = channels::schema_document(HEADER_SCHEMA, &v);
                        let c = self.channel(
                            &header_topic,
                            (HEADER_SCHEMA.into(), "jsonschema".into(), doc),
                            "json",
                        )?;
                        self.header_channels[k] = Some(c);
                        c
                    }
                };
                self.put(hc, &header_topic, seq, log_ns, &header_bytes)?;
                let c = match self.channels[k] {
                    Some(c) => c,
                    None => {
                        let schema = channels::foxglove_schema::<foxglove::messages::RawImage>()
                            .ok_or_else(|| self.encoding("RawImage has no schema".into()))?;
                        let c = self.channel(&name, schema, "protobuf")?;
                        self.channels[k] = Some(c);
                        c
                    }
                };
                let image = channels::image_message(*width, *height, pixels, log_ns)
                    .map_err(|e| self.encoding(e))?;
                self.put(c, &name, seq, log_ns, &image)?;
            }
            _ => {
                let (schema, v) = channels::to_json(payload).map_err(|e| self.encoding(e))?;
                let c = match self.channels[k] {
                    Some(c) => c,
                    None => {
                        let doc = channels::schema_document(schema, &v);
                        let c =
                            self.channel(&name, (schema.into(), "jsonschema".into(), doc), "json")?;
                        self.channels[k] = Some(c);
                        c
                    }
                };
                let bytes = serde_json::to_vec(&v).map_err(|e| self.encoding(e.to_string()))?;
                self.put(c, &name, seq, log_ns, &bytes)?;
            }
        }
        self.raw_bytes += payload.raw_len();
        self.derive(payload, seq, log_ns)?;
        if log_ns.saturating_sub(self.last_flush_ns) >= FLUSH_EVERY_NS {
            self.out.flush().map_err(|e| self.fail(e))?;
            self.last_flush_ns = log_ns;
        }
        Ok(())
    }

    /// The viewer's channels derived from `payload`.
    fn derive(&mut self, payload: &Payload, seq: u64, log_ns: u64) -> Result<(), RecordingError> {
        match payload {
            Payload::Pose(p) => {
                let (pose_c, tf_c) = match self.viz_pose {
                    Some(c) => c,
                    None => {
                        let pose =
                            channels::foxglove_schema::<foxglove::messages::PoseInFrame>()
                                .ok_or_else(|| self.encoding("PoseInFrame has no schema".into()))?;
                        let tf = channels::foxglove_schema::<foxglove::messages::FrameTransform>()
                            .ok_or_else(|| self.encoding("FrameTransform has no schema".into()))?;
                        let c = (
                            self.channel(VIZ_POSE, pose, "protobuf")?,
                            self.channel(VIZ_TF, tf, "protobuf")?,
                        );
                        self.viz_pose = Some(c);
                        c
                    }
                };
                let (pose, tf) = channels::pose_messages(p, log_ns);
                let pose = channels::encode(&pose).map_err(|e| self.encoding(e))?;
                let tf = channels::encode(&tf).map_err(|e| self.encoding(e))?;
                self.put(pose_c, VIZ_POSE, seq, log_ns, &pose)?;
                self.put(tf_c, VIZ_TF, seq, log_ns, &tf)?;
                self.last_position = Some([p.x_m, p.y_m]);
            }
            Payload::Event(e) => {
                self.scene
                    .apply(e.kind, e.node_a, e.node_b, self.last_position);
                let due = self
                    .last_scene_ns
                    .is_none_or(|t| log_ns.saturating_sub(t) >= SCENE_EVERY_NS);
                if self.scene.dirty && due {
                    self.draw_scene(seq, log_ns)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn draw_scene(&mut self, seq: u64, log_ns: u64) -> Result<(), RecordingError> {
        let c = match self.viz_graph {
            Some(c) => c,
            None => {
                let schema = channels::foxglove_schema::<foxglove::messages::SceneUpdate>()
                    .ok_or_else(|| self.encoding("SceneUpdate has no schema".into()))?;
                let c = self.channel(VIZ_GRAPH, schema, "protobuf")?;
                self.viz_graph = Some(c);
                c
            }
        };
        let scene = channels::encode(&self.scene.update(log_ns)).map_err(|e| self.encoding(e))?;
        self.put(c, VIZ_GRAPH, seq, log_ns, &scene)?;
        self.last_scene_ns = Some(log_ns);
        Ok(())
    }

    /// Messages written so far, by channel topic (the recorded topics, the frame-header
    /// channel and the viewer's channels).
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// The raw size of the samples written so far ([`Payload::raw_len`]).
    pub fn raw_bytes(&self) -> u64 {
        self.raw_bytes
    }

    /// Draws the graph a last time if it changed, writes the count of samples `dropped`
    /// while recording and the summary, and syncs the file.
    pub fn finish(mut self, dropped: u64) -> Result<Written, RecordingError> {
        if self.scene.dirty {
            self.draw_scene(0, self.last_log_ns)?;
        }
        self.out
            .write_metadata(&Metadata {
                name: META_END.to_owned(),
                metadata: BTreeMap::from([("dropped".to_owned(), dropped.to_string())]),
            })
            .map_err(|e| self.fail(e))?;
        self.out.finish().map_err(|e| self.fail(e))?;
        let io = |e| RecordingError::Io {
            path: self.path.clone(),
            what: "cannot write",
            source: e,
        };
        let file = self
            .out
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        let bytes = file.metadata().map_err(io)?.len();
        Ok(Written {
            bytes,
            channels: self.counts,
            raw_bytes: self.raw_bytes,
        })
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The file's size, bytes.
    pub bytes: u64,
    /// Messages by channel topic (the recorded topics, the frame-header channel and the
    /// viewer's channels).
    pub channels: BTreeMap<String, u64>,
    /// The samples' raw size ([`Payload::raw_len`]).
    pub raw_bytes: u64,
}
