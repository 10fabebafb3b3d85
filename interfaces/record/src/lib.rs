//! The recording container of `vg record` and `vg replay`: its records, a reader and a
//! writer. A library of its own, so that a process that only publishes and subscribes
//! never links it.
//!
//! A recording is a stream file (through the codec): magic and format version, then
//! records — a [`Record::Meta`] naming the topics, one [`Record::Sample`] per sample
//! (its topic, when it arrived, its payload with the header it carried), and on a clean
//! stop a [`Record::Index`] of every sample's offset. A recording cut short (the
//! recorder killed) reads up to its last whole sample; a record whose checksum fails is
//! corruption.
//!
//! ```
//! use vg_interfaces::Header;
//! use vg_interfaces::messages::MotionCommand;
//! use vg_record::{Recordable, Recording, Writer};
//!
//! let dir = std::env::temp_dir().join(format!("vg-record-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("r.vgrec");
//! let motion = MotionCommand::new(Header::new(3, 0), 0.05, 0.04);
//! let mut w = Writer::create(&path, &["robot/motion".to_owned()], "doc").unwrap();
//! w.sample(0, 42, motion.payload().unwrap()).unwrap();
//! w.finish(0).unwrap();
//! let r = Recording::read(&path).unwrap();
//! assert!(r.complete);
//! assert_eq!(r.samples.len(), 1);
//! assert_eq!(r.samples[0].2.header().seq, 3);
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```

#![warn(missing_docs)]

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vg_interfaces::Header;
use vg_interfaces::codec::{
    CodecError, FileKind, check_stream_header, decode_record, encode_record, stream_header,
};
use vg_interfaces::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, HomingGoal, HomingVector, Message,
    MotionCommand, RingView, SensorReading, SimPose, TrialReport,
};

/// What went wrong reading or writing a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be read, created or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a recording, or is corrupt.
    #[error("{}: {what}", path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong, and at which byte.
        what: String,
    },
    /// A record could not be encoded.
    #[error("encoding a record: {0}")]
    Encode(#[from] CodecError),
}

/// The recording file.
pub const RECORDING: FileKind = FileKind {
    magic: *b"VGREC\0\0\x01",
    version: 1,
    what: "recording",
};

/// A sample's payload as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Payload {
    /// camera/frame: the used pixels only.
    Frame {
        /// Its header.
        header: Header,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Row-major grey pixels.
        pixels: Vec<u8>,
    },
    /// vision/ring.
    Ring {
        /// Its header.
        header: Header,
        /// The samples in use.
        samples: Vec<f32>,
    },
    /// homing/goal.
    Goal {
        /// Its header.
        header: Header,
        /// The goal id.
        goal_id: u64,
        /// The raw command.
        command: u32,
        /// The snapshot in use.
        snapshot: Vec<f32>,
    },
    /// homing/vector.
    Vector(HomingVector),
    /// robot/motion.
    Motion(MotionCommand),
    /// robot/sensors.
    Sensors(SensorReading),
    /// sim/pose.
    Pose(SimPose),
    /// graph/event.
    Event(GraphEvent),
    /// graph/command.
    Command(GraphCommand),
    /// graph/trial.
    Trial(TrialReport),
    /// diagnostics (last, so that recordings made before it read unchanged).
    Diagnostics(Diagnostics),
}

impl Payload {
    /// The header the sample carried.
    pub fn header(&self) -> &Header {
        match self {
            Payload::Frame { header, .. }
            | Payload::Ring { header, .. }
            | Payload::Goal { header, .. } => header,
            Payload::Vector(m) => &m.header,
            Payload::Motion(m) => &m.header,
            Payload::Sensors(m) => &m.header,
            Payload::Pose(m) => &m.header,
            Payload::Event(m) => &m.header,
            Payload::Command(m) => &m.header,
            Payload::Trial(m) => &m.header,
            Payload::Diagnostics(m) => &m.header,
        }
    }
}

/// A message type that can be recorded.
pub trait Recordable: Message + Sized {
    /// Its recorded form; `None` for a malformed sample (not recorded, counted).
    fn payload(&self) -> Option<Payload>;
}

impl Recordable for CameraFrame {
    fn payload(&self) -> Option<Payload> {
        Some(Payload::Frame {
            header: self.header,
            width: self.width_px(),
            height: self.height_px(),
            pixels: self.image().ok()?.to_vec(),
        })
    }
}
impl Recordable for RingView {
    fn payload(&self) -> Option<Payload> {
        Some(Payload::Ring {
            header: self.header,
            samples: self.samples().to_vec(),
        })
    }
}
impl Recordable for HomingGoal {
    fn payload(&self) -> Option<Payload> {
        Some(Payload::Goal {
            header: self.header,
            goal_id: self.goal_id,
            command: self.command,
            snapshot: self.snapshot().to_vec(),
        })
    }
}
macro_rules! plain {
    ($t:ty, $v:ident) => {
        impl Recordable for $t {
            fn payload(&self) -> Option<Payload> {
                Some(Payload::$v(*self))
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

/// Where a sample is: (byte offset, topic index, t_ns).
pub type IndexEntry = (u64, u16, u64);

/// One record of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Record {
    /// First: what was recorded.
    Meta {
        /// The topics, in the order `Sample::topic` indexes.
        topics: Vec<String>,
        /// The deployment's prefix.
        prefix: String,
    },
    /// One sample.
    Sample {
        /// Index into the meta's topics.
        topic: u16,
        /// When it arrived, ns since recording started.
        t_ns: u64,
        /// The sample.
        payload: Box<Payload>,
    },
    /// Last, on a clean stop: where each sample is.
    Index {
        /// Every sample, in file order.
        entries: Vec<IndexEntry>,
        /// Samples the writer could not keep up with.
        dropped: u64,
    },
}

/// A recording read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The topics recorded.
    pub topics: Vec<String>,
    /// The prefix they were recorded on.
    pub prefix: String,
    /// (topic index, t_ns, payload) in order.
    pub samples: Vec<(u16, u64, Payload)>,
    /// Each sample's byte offset in the file.
    pub offsets: Vec<u64>,
    /// Whether the recording ended cleanly (with its index).
    pub complete: bool,
    /// Samples dropped while recording (known only from a complete recording).
    pub dropped: u64,
}

impl Recording {
    /// Reads `path`. A recording cut short reads up to its last whole sample; anything
    /// else wrong is an input error naming the file and the byte.
    pub fn read(path: &Path) -> Result<Recording, RecordingError> {
        let bytes = std::fs::read(path).map_err(|e| RecordingError::Io {
            path: path.to_path_buf(),
            what: "cannot read",
            source: e,
        })?;
        Recording::from_bytes(&bytes, path)
    }

    /// Decodes a recording's bytes (read from `path`, named in errors), as
    /// [`Recording::read`] does.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Recording, RecordingError> {
        let bad = |what: String| RecordingError::Malformed {
            path: path.to_path_buf(),
            what,
        };
        let mut at = check_stream_header(&RECORDING, bytes).map_err(|e| bad(e.to_string()))?;
        let mut meta = None;
        let mut samples = Vec::new();
        let mut offsets = Vec::new();
        let (mut complete, mut dropped) = (false, 0);
        while at < bytes.len() {
            let (record, used) = match decode_record::<Record>(&bytes[at..]) {
                Ok(r) => r,
                // Cut short: the writer was killed part way through this record.
                Err(CodecError::Truncated { .. }) => break,
                Err(e) => return Err(bad(format!("record at byte {at}: {e}"))),
            };
            match record {
                Record::Meta { topics, prefix } if meta.is_none() => meta = Some((topics, prefix)),
                Record::Meta { .. } => return Err(bad(format!("second header at byte {at}"))),
                Record::Sample {
                    topic,
                    t_ns,
                    payload,
                } => {
                    let known = meta
                        .as_ref()
                        .is_some_and(|(t, _): &(Vec<String>, String)| (topic as usize) < t.len());
                    if !known {
                        return Err(bad(format!(
                            "sample at byte {at} names topic {topic}, which the header does not"
                        )));
                    }
                    samples.push((topic, t_ns, *payload));
                    offsets.push(at as u64);
                }
                Record::Index {
                    entries,
                    dropped: d,
                } => {
                    if entries.len() != samples.len() {
                        return Err(bad(format!(
                            "the index lists {} samples, the file holds {}",
                            entries.len(),
                            samples.len()
                        )));
                    }
                    complete = true;
                    dropped = d;
                    at += used;
                    if at != bytes.len() {
                        return Err(bad(format!("{} bytes after the index", bytes.len() - at)));
                    }
                    break;
                }
            }
            at += used;
        }
        let (topics, prefix) = meta.ok_or_else(|| bad("no header record".into()))?;
        Ok(Recording {
            topics,
            prefix,
            samples,
            offsets,
            complete,
            dropped,
        })
    }
}

/// Writes a recording record by record. Each sample is flushed as it is written, so a
/// writer killed part way loses at most the sample it was writing and the file reads up
/// to it; [`Writer::finish`] appends the index, which marks a clean stop.
pub struct Writer {
    path: PathBuf,
    out: BufWriter<File>,
    written: u64,
    index: Vec<IndexEntry>,
}

impl Writer {
    /// Creates `path` (replacing it) and writes the stream header and the meta record.
    pub fn create(path: &Path, topics: &[String], prefix: &str) -> Result<Writer, RecordingError> {
        let file = File::create(path).map_err(|e| RecordingError::Io {
            path: path.to_path_buf(),
            what: "cannot create",
            source: e,
        })?;
        let mut w = Writer {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            written: 0,
            index: Vec::new(),
        };
        let head = stream_header(&RECORDING);
        w.write(&head)?;
        w.put(&Record::Meta {
            topics: topics.to_vec(),
            prefix: prefix.to_owned(),
        })?;
        w.flush()?;
        Ok(w)
    }

    fn write(&mut self, bytes: &[u8]) -> Result<u64, RecordingError> {
        self.out.write_all(bytes).map_err(|e| self.io(e))?;
        let at = self.written;
        self.written += bytes.len() as u64;
        Ok(at)
    }

    fn put(&mut self, r: &Record) -> Result<u64, RecordingError> {
        let bytes = encode_record(r)?;
        self.write(&bytes)
    }

    fn flush(&mut self) -> Result<(), RecordingError> {
        self.out.flush().map_err(|e| self.io(e))
    }

    fn io(&self, e: std::io::Error) -> RecordingError {
        RecordingError::Io {
            path: self.path.clone(),
            what: "cannot write",
            source: e,
        }
    }

    /// Appends one sample of topic index `topic` that arrived `t_ns` after the start.
    pub fn sample(
        &mut self,
        topic: u16,
        t_ns: u64,
        payload: Payload,
    ) -> Result<(), RecordingError> {
        let at = self.put(&Record::Sample {
            topic,
            t_ns,
            payload: Box::new(payload),
        })?;
        self.flush()?;
        self.index.push((at, topic, t_ns));
        Ok(())
    }

    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.written
    }

    /// Appends the index (with the count of samples `dropped` while recording) and
    /// syncs the file; returns the bytes written in all.
    pub fn finish(mut self, dropped: u64) -> Result<u64, RecordingError> {
        let entries = std::mem::take(&mut self.index);
        self.put(&Record::Index { entries, dropped })?;
        self.flush()?;
        let file = self.out.get_ref();
        file.sync_all().map_err(|e| self.io(e))?;
        Ok(self.written)
    }
}
