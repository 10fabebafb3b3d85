//! Reading an MCAP recording back: the samples (for `vg replay`) and what it holds (for
//! `vg record info`).

use std::collections::BTreeMap;
use std::path::Path;

use foxglove::Decode;
use mcap::McapError;
use mcap::read::Options;
use serde::Serialize;

use crate::channels::{self, HEADER_SCHEMA, HEADER_SUFFIX, IMAGE_SCHEMA};
use crate::write::{META, META_END};
use crate::{Format, Payload, Recording, RecordingError};

/// The records outside chunks that say what a file is.
#[derive(Debug, Default)]
struct Outline {
    meta: Option<BTreeMap<String, String>>,
    end: Option<BTreeMap<String, String>>,
    chunks: u64,
    compression: Option<String>,
    /// Whether the records ran to the footer (a clean stop).
    footer: bool,
    /// Where the whole records end (all of a complete file), chunks checked.
    whole: usize,
}

impl Outline {
    fn meta(&self, key: &str) -> Option<&str> {
        self.meta.as_ref()?.get(key).map(String::as_str)
    }

    /// The topics the recorder was asked for.
    fn topics(&self) -> Vec<String> {
        self.meta("topics")
            .map(|t| {
                t.split(',')
                    .filter(|t| !t.is_empty())
                    .map(str::to_owned)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Samples the recorder dropped (0 unless it stopped cleanly).
    fn dropped(&self) -> u64 {
        self.end
            .as_ref()
            .and_then(|e| e.get("dropped"))
            .and_then(|d| d.parse().ok())
            .unwrap_or(0)
    }
}

fn malformed(path: &Path, what: String) -> RecordingError {
    RecordingError::Malformed {
        path: path.to_path_buf(),
        what,
    }
}

/// The MCAP opcode of the footer record.
const FOOTER_OPCODE: u8 = 0x02;
/// The MCAP opcode of a chunk record.
const CHUNK_OPCODE: u8 = 0x06;
/// The most a chunk may claim uncompressed. The writer aims at 1 MiB a chunk (a chunk
/// holds at least one message, a frame at most 300 KiB); the `mcap` reader allocates
/// what a chunk claims before it decompresses, so a damaged claim is refused here.
pub const MAX_CHUNK_BYTES: u64 = 16 << 20;

/// Where the file's whole records end. MCAP frames every record as an opcode byte and a
/// little-endian u64 length; a recorder killed part way leaves a last record that runs
/// past the end — the chunk being written, whose length the writer fills in only when
/// it finishes it. What comes before it is what the file holds; an error inside it is
/// corruption, not a cut.
fn whole_records_end(bytes: &[u8]) -> Result<usize, String> {
    let mut at = mcap::MAGIC.len();
    while let Some(head) = bytes.get(at..at + 9) {
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..9]);
        let Some(end) = usize::try_from(u64::from_le_bytes(len))
            .ok()
            .and_then(|n| (at + 9).checked_add(n))
            .filter(|&end| end <= bytes.len())
        else {
            break;
        };
        if head[0] == CHUNK_OPCODE {
            check_chunk(&bytes[at + 9..end])
                .map_err(|e| format!("corrupted: the chunk at byte {at}: {e}"))?;
        }
        at = end;
        if head[0] == FOOTER_OPCODE {
            if bytes[at..] == *mcap::MAGIC {
                at = bytes.len();
            }
            break;
        }
    }
    Ok(at)
}

/// Reads `n` little-endian bytes of `body` at `*at` as a u64, moving on.
fn take(body: &[u8], at: &mut usize, n: usize) -> Result<u64, String> {
    let b = body
        .get(*at..*at + n)
        .ok_or_else(|| "ends inside its header".to_owned())?;
    *at += n;
    let mut v = [0u8; 8];
    v[..n].copy_from_slice(b);
    Ok(u64::from_le_bytes(v))
}

/// Checks a chunk record's body before the `mcap` reader sees it: its uncompressed size
/// within [`MAX_CHUNK_BYTES`], its records decompressing to exactly that size, and every
/// record inside framed within it (the reader would allocate a damaged inner length).
fn check_chunk(body: &[u8]) -> Result<(), String> {
    let mut at = 16; // start and end time
    let size = take(body, &mut at, 8)?;
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "claims {size} bytes uncompressed (at most {MAX_CHUNK_BYTES})"
        ));
    }
    at += 4; // uncompressed CRC
    let name_len = take(body, &mut at, 4)? as usize;
    let compression = body
        .get(at..at.saturating_add(name_len))
        .ok_or_else(|| "ends inside its compression's name".to_owned())?;
    at += name_len;
    let records_len = take(body, &mut at, 8)?;
    let records = usize::try_from(records_len)
        .ok()
        .and_then(|n| body.get(at..at.checked_add(n)?))
        .ok_or_else(|| "its records run past it".to_owned())?;
    let inner;
    let data: &[u8] = match compression {
        b"" => records,
        b"zstd" => {
            inner = zstd::bulk::decompress(records, size as usize)
                .map_err(|e| format!("does not decompress: {e}"))?;
            &inner
        }
        other => {
            return Err(format!(
                "compressed with {:?}, which this build does not read",
                String::from_utf8_lossy(other)
            ));
        }
    };
    if data.len() as u64 != size {
        return Err(format!(
            "holds {} bytes, not the {size} it claims",
            data.len()
        ));
    }
    let mut at = 0;
    while at < data.len() {
        let mut len = [0u8; 8];
        len.copy_from_slice(
            data.get(at + 1..at + 9)
                .ok_or_else(|| "ends inside a record's header".to_owned())?,
        );
        at = usize::try_from(u64::from_le_bytes(len))
            .ok()
            .and_then(|n| (at + 9).checked_add(n))
            .filter(|&end| end <= data.len())
            .ok_or_else(|| "a record inside it runs past its end".to_owned())?;
    }
    Ok(())
}

/// Whether an error of the MCAP reader means the (whole records of the) file end
/// without the records a clean stop writes last.
fn cut_short(e: &McapError) -> bool {
    matches!(e, McapError::UnexpectedEof)
}

fn check_magic(bytes: &[u8], path: &Path) -> Result<(), RecordingError> {
    if bytes.starts_with(mcap::MAGIC) {
        Ok(())
    } else {
        Err(malformed(
            path,
            "not a recording (neither MCAP nor the old viewgraph format)".into(),
        ))
    }
}

/// Finds the whole records (checking every chunk) and scans them, chunks left
/// compressed, for the metadata and the footer.
fn outline(bytes: &[u8], path: &Path) -> Result<Outline, RecordingError> {
    let all = bytes;
    let whole = whole_records_end(bytes).map_err(|e| malformed(path, e))?;
    let bytes = &bytes[..whole];
    let mut o = Outline {
        whole,
        ..Outline::default()
    };
    let reader = mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| malformed(path, format!("corrupted: {e}")))?;
    for record in reader {
        let record = match record {
            Ok(r) => r,
            Err(e) if cut_short(&e) => break,
            Err(e) => return Err(malformed(path, format!("corrupted: {e}"))),
        };
        match record {
            mcap::records::Record::Metadata(m) if m.name == META => o.meta = Some(m.metadata),
            mcap::records::Record::Metadata(m) if m.name == META_END => o.end = Some(m.metadata),
            mcap::records::Record::Chunk { header, .. } => {
                o.chunks += 1;
                if o.compression.is_none() {
                    o.compression = Some(header.compression.clone());
                }
            }
            mcap::records::Record::Footer(_) => o.footer = true,
            _ => {}
        }
    }
    o.footer &= bytes.len() == all.len() && bytes.ends_with(mcap::MAGIC);
    Ok(o)
}

/// Every message of `bytes` — the whole records [`outline`] found — in file order;
/// stops quietly where a cut-short file ends.
fn messages(
    bytes: &[u8],
    path: &Path,
    mut each: impl FnMut(mcap::Message<'static>) -> Result<(), RecordingError>,
) -> Result<(), RecordingError> {
    let stream = mcap::MessageStream::new_with_options(
        bytes,
        Options::IgnoreEndMagic | Options::ValidateChunkCrcs,
    )
    .map_err(|e| malformed(path, format!("corrupted: {e}")))?;
    for m in stream {
        match m {
            Ok(m) => each(m)?,
            Err(e) if cut_short(&e) => break,
            Err(e) => return Err(malformed(path, format!("corrupted: {e}"))),
        }
    }
    Ok(())
}

fn schema_name(m: &mcap::Message<'_>) -> String {
    m.channel
        .schema
        .as_ref()
        .map(|s| s.name.clone())
        .unwrap_or_default()
}

/// Decodes an MCAP recording.
pub(crate) fn from_bytes(bytes: &[u8], path: &Path) -> Result<Recording, RecordingError> {
    check_magic(bytes, path)?;
    let o = outline(bytes, path)?;
    let mut topics = o.topics();
    let epoch: u64 = o.meta("epoch_ns").and_then(|e| e.parse().ok()).unwrap_or(0);
    let mut samples = Vec::new();
    let mut frame_headers: BTreeMap<String, vg_interfaces::Header> = BTreeMap::new();
    let index_of = |topic: &str, topics: &mut Vec<String>| -> Result<u16, RecordingError> {
        let k = match topics.iter().position(|t| t == topic) {
            Some(k) => k,
            None => {
                topics.push(topic.to_owned());
                topics.len() - 1
            }
        };
        u16::try_from(k).map_err(|_| malformed(path, "more than 65 535 topics".into()))
    };
    messages(&bytes[..o.whole], path, |m| {
        let schema = schema_name(&m);
        let topic = m.channel.topic.as_str();
        let bad = |what: String| {
            malformed(
                path,
                format!("message {} of {topic} ({schema}): {what}", m.sequence),
            )
        };
        let t_ns = m.log_time.saturating_sub(epoch);
        if schema == HEADER_SCHEMA {
            let Some(frame_topic) = topic.strip_suffix(HEADER_SUFFIX) else {
                return Err(bad("a frame header off a frame channel".into()));
            };
            let h = channels::header_from_json(&m.data).map_err(bad)?;
            frame_headers.insert(frame_topic.to_owned(), h);
        } else if schema == IMAGE_SCHEMA {
            // Frames of other tools' images (no header of ours beside them) are not ours.
            let Some(header) = frame_headers.remove(topic) else {
                return Ok(());
            };
            if header.seq as u32 != m.sequence {
                return Err(bad(format!("beside the header of frame {}", header.seq)));
            }
            let image = foxglove::messages::RawImage::decode(m.data.as_ref())
                .map_err(|e| bad(e.to_string()))?;
            let used = (image.width as usize).checked_mul(image.height as usize);
            if image.encoding != "mono8"
                || image.step != image.width
                || used != Some(image.data.len())
            {
                return Err(bad(format!(
                    "a {}×{} {} image (step {}) of {} bytes, not mono8",
                    image.width,
                    image.height,
                    image.encoding,
                    image.step,
                    image.data.len()
                )));
            }
            let k = index_of(topic, &mut topics)?;
            samples.push((
                k,
                t_ns,
                Payload::Frame {
                    header,
                    width: image.width,
                    height: image.height,
                    pixels: image.data.to_vec(),
                },
            ));
        } else if channels::is_ours(&schema) {
            let p = channels::from_json(&schema, &m.data).map_err(bad)?;
            let k = index_of(topic, &mut topics)?;
            samples.push((k, t_ns, p));
        }
        // Anything else (the viewer's channels, another tool's) is not a sample of ours.
        Ok(())
    })?;
    Ok(Recording {
        topics,
        prefix: o.meta("prefix").unwrap_or_default().to_owned(),
        samples,
        complete: o.footer,
        dropped: o.dropped(),
        format: Format::Mcap,
    })
}

/// One channel of a recording, as `vg record info` lists it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelInfo {
    /// The channel's topic.
    pub topic: String,
    /// Its schema's name (empty without one).
    pub schema: String,
    /// Its messages' encoding.
    pub encoding: String,
    /// Messages in the file.
    pub messages: u64,
}

/// What a recording holds, as `ros2 bag info` says it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Info {
    /// The file's format.
    pub format: Format,
    /// Size, bytes.
    pub bytes: u64,
    /// Whether it ended cleanly.
    pub complete: bool,
    /// The deployment recorded.
    pub prefix: String,
    /// The clock of its log times: "sim", "wall" (or "" for the old format).
    pub clock: String,
    /// The topics recorded (those with no sample included).
    pub topics: Vec<String>,
    /// Every channel, in the order first written.
    pub channels: Vec<ChannelInfo>,
    /// Messages in all.
    pub messages: u64,
    /// First and last log time, ns (on the recording's clock).
    pub start_ns: u64,
    /// Last log time, ns.
    pub end_ns: u64,
    /// end − start, s.
    pub duration_s: f64,
    /// Chunks (MCAP) and their compression.
    pub chunks: u64,
    /// The chunks' compression ("zstd", "lz4", "" for none).
    pub compression: String,
    /// Samples dropped while recording (a complete recording only).
    pub dropped: u64,
}

/// What the recording at `path` holds.
pub fn info(path: &Path) -> Result<Info, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::Io {
        path: path.to_path_buf(),
        what: "cannot read",
        source: e,
    })?;
    let size = bytes.len() as u64;
    if bytes.starts_with(&crate::legacy::RECORDING.magic) {
        let r = crate::legacy::from_bytes(&bytes, path)?;
        let mut counts = vec![0u64; r.topics.len()];
        for (t, _, _) in &r.samples {
            counts[*t as usize] += 1;
        }
        let start = r.samples.first().map_or(0, |s| s.1);
        let end = r.samples.last().map_or(0, |s| s.1);
        return Ok(Info {
            format: Format::Legacy,
            bytes: size,
            complete: r.complete,
            prefix: r.prefix,
            clock: String::new(),
            channels: r
                .topics
                .iter()
                .zip(&counts)
                .map(|(t, n)| ChannelInfo {
                    topic: t.clone(),
                    schema: String::new(),
                    encoding: "vgrec".into(),
                    messages: *n,
                })
                .collect(),
            topics: r.topics,
            messages: r.samples.len() as u64,
            start_ns: start,
            end_ns: end,
            duration_s: end.saturating_sub(start) as f64 / 1e9,
            chunks: 0,
            compression: String::new(),
            dropped: r.dropped,
        });
    }
    check_magic(&bytes, path)?;
    let o = outline(&bytes, path)?;
    let mut channels: Vec<ChannelInfo> = Vec::new();
    let (mut start, mut end, mut n) = (u64::MAX, 0u64, 0u64);
    messages(&bytes[..o.whole], path, |m| {
        let topic = &m.channel.topic;
        match channels.iter_mut().find(|c| &c.topic == topic) {
            Some(c) => c.messages += 1,
            None => channels.push(ChannelInfo {
                topic: topic.clone(),
                schema: schema_name(&m),
                encoding: m.channel.message_encoding.clone(),
                messages: 1,
            }),
        }
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        n += 1;
        Ok(())
    })?;
    let start = if n == 0 { 0 } else { start };
    Ok(Info {
        format: Format::Mcap,
        bytes: size,
        complete: o.footer,
        prefix: o.meta("prefix").unwrap_or_default().to_owned(),
        clock: o.meta("clock").unwrap_or_default().to_owned(),
        topics: o.topics(),
        channels,
        messages: n,
        start_ns: start,
        end_ns: end,
        duration_s: end.saturating_sub(start) as f64 / 1e9,
        chunks: o.chunks,
        compression: o.compression.clone().unwrap_or_default(),
        dropped: o.dropped(),
    })
}
