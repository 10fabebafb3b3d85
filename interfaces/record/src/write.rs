//! The MCAP writer of `vg record`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use crate::channels::{Out, Translator};
use crate::{Payload, RecordingError};

/// The longest stretch of log time whose samples are held in an unfinished chunk: a
/// recorder killed part way loses at most this much (and what it had not yet been
/// handed).
pub const FLUSH_EVERY_NS: u64 = 1_000_000_000;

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
    /// Each channel by topic, once it has one.
    channels: BTreeMap<String, u16>,
    translator: Translator,
    last_flush_ns: u64,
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
            channels: BTreeMap::new(),
            translator: Translator::default(),
            last_flush_ns: 0,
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

    /// Writes one message, adding its channel (and schema) first if it is new.
    fn put(&mut self, out: &Out, seq: u64, log_ns: u64) -> Result<(), RecordingError> {
        let channel = match self.channels.get(&out.topic) {
            Some(&c) => c,
            None => {
                let (name, encoding, data) = out.schema().map_err(|e| self.encoding(e))?;
                let schema = self
                    .out
                    .add_schema(&name, &encoding, &data)
                    .map_err(|e| self.fail(e))?;
                let c = self
                    .out
                    .add_channel(schema, &out.topic, out.message_encoding(), &BTreeMap::new())
                    .map_err(|e| self.fail(e))?;
                self.channels.insert(out.topic.clone(), c);
                c
            }
        };
        let header = MessageHeader {
            channel_id: channel,
            sequence: seq as u32,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.out
            .write_to_known_channel(&header, &out.data)
            .map_err(|e| self.fail(e))?;
        *self.counts.entry(out.topic.clone()).or_default() += 1;
        Ok(())
    }

    /// Appends one sample of topic index `topic` at `t_ns` on the recording's clock.
    pub fn sample(
        &mut self,
        topic: u16,
        t_ns: u64,
        payload: &Payload,
    ) -> Result<(), RecordingError> {
        let name =
            self.topics.get(topic as usize).cloned().ok_or_else(|| {
                self.encoding(format!("topic #{topic} was not named at the start"))
            })?;
        let log_ns = self.clock.epoch_ns().saturating_add(t_ns);
        let seq = payload.header().seq;
        let outs = self
            .translator
            .translate(&name, payload, log_ns)
            .map_err(|e| self.encoding(e))?;
        for out in &outs {
            self.put(out, seq, log_ns)?;
        }
        self.raw_bytes += payload.raw_len();
        if log_ns.saturating_sub(self.last_flush_ns) >= FLUSH_EVERY_NS {
            self.out.flush().map_err(|e| self.fail(e))?;
            self.last_flush_ns = log_ns;
        }
        Ok(())
    }

    /// Draws the graph a last time if it changed, writes the count of samples `dropped`
    /// while recording and the summary, and syncs the file.
    pub fn finish(mut self, dropped: u64) -> Result<Written, RecordingError> {
        if let Some(scene) = self.translator.finish().map_err(|e| self.encoding(e))? {
            let t = self.translator.last_log_ns();
            self.put(&scene, 0, t)?;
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
