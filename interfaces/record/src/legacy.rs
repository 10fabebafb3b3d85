//! The recording format of releases before MCAP: a stream file (through the codec) of
//! magic and format version, then records — a [`Record::Meta`] naming the topics, one
//! [`Record::Sample`] per sample, and on a clean stop a [`Record::Index`]. Read for this
//! release only, with a notice (`vg replay`, `vg record info`); the next release refuses
//! it. [`Writer`] stays beside the reader only to make the reader's test files.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vg_interfaces::codec::{
    CodecError, FileKind, check_stream_header, decode_record, encode_record, stream_header,
};

use crate::{Format, Payload, Recording, RecordingError};

/// The recording file.
pub const RECORDING: FileKind = FileKind {
    magic: *b"VGREC\0\0\x01",
    version: 1,
    what: "recording",
};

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

/// Decodes an old-format recording's bytes (read from `path`, named in errors): a
/// recording cut short reads up to its last whole sample.
pub(crate) fn from_bytes(bytes: &[u8], path: &Path) -> Result<Recording, RecordingError> {
    let bad = |what: String| RecordingError::Malformed {
        path: path.to_path_buf(),
        what,
    };
    let mut at = check_stream_header(&RECORDING, bytes).map_err(|e| bad(e.to_string()))?;
    let mut meta = None;
    let mut samples = Vec::new();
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
        complete,
        dropped,
        format: Format::Legacy,
    })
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
