//! The one place anything is encoded to or decoded from a file.
//!
//! A file is `magic (8 bytes) · format version (u32 LE) · payload length (u64 LE) ·
//! CRC-32 of the payload (u32 LE) · payload`, the payload being bincode 2 over serde.
//! Streams (recordings, journals) use [`encode_record`] / [`decode_record`]: a length,
//! a CRC and the payload, so a stream cut short is readable up to its last whole record.
//! Swapping the codec means changing this module only.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Bytes before the payload in a file.
pub const FILE_HEADER_LEN: usize = 8 + 4 + 8 + 4;
/// Bytes before the payload of a stream record.
pub const RECORD_HEADER_LEN: usize = 4 + 4;

/// What kind of file: its magic, the version this build writes and reads, and a name for
/// messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileKind {
    /// The first eight bytes of every such file.
    pub magic: [u8; 8],
    /// The format version written and accepted.
    pub version: u32,
    /// What the file is, for error messages ("graph", "recording").
    pub what: &'static str,
}

/// Why a file or record could not be decoded (or encoded).
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// Reading or writing failed.
    #[error("{0}")]
    Io(#[from] io::Error),
    /// The file does not start with the expected magic.
    #[error("not a {what} file (wrong magic)")]
    WrongMagic {
        /// The expected kind.
        what: &'static str,
    },
    /// The file is of a format version this build does not read.
    #[error(
        "{what} format version {found} is not supported (this build reads {})",
        versions(*oldest, *supported)
    )]
    UnsupportedVersion {
        /// The expected kind.
        what: &'static str,
        /// Version in the file.
        found: u32,
        /// The oldest version this build reads.
        oldest: u32,
        /// The newest version this build reads.
        supported: u32,
    },
    /// The data ends before the length it announces.
    #[error("truncated: {needed} bytes announced, {available} present")]
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        available: usize,
    },
    /// The payload does not match its checksum.
    #[error("corrupted: checksum mismatch")]
    Checksum,
    /// The payload does not decode as the expected type.
    #[error("corrupted: {0}")]
    Decode(String),
    /// The value could not be encoded.
    #[error("cannot encode: {0}")]
    Encode(String),
}

/// "version 2", or "versions 1 to 2" where a build still reads older layouts.
fn versions(oldest: u32, newest: u32) -> String {
    if oldest == newest {
        format!("version {newest}")
    } else {
        format!("versions {oldest} to {newest}")
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// Decodes from `bytes` with a limit on what the decoder may claim. bincode claims each
/// primitive's size in memory as it reads it (8 bytes for a u64, however short its
/// varint) and, before reading a string or byte vector, the length its prefix announces
/// — which it then allocates. A valid payload claims at most 8 × its length plus its
/// strings' bytes; the limit is 16 × the next power of 4 at or above `bytes.len()` (at
/// least 4 KiB), so a length field that lies can make the decoder allocate at most 64 ×
/// the bytes actually there, never what the field says.
fn decode_bounded<T: DeserializeOwned>(
    bytes: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    use bincode::serde::decode_from_slice as d;
    let c = bincode::config::standard();
    match bytes.len() {
        n if n <= 1 << 12 => d(bytes, c.with_limit::<{ 1 << 16 }>()),
        n if n <= 1 << 14 => d(bytes, c.with_limit::<{ 1 << 18 }>()),
        n if n <= 1 << 16 => d(bytes, c.with_limit::<{ 1 << 20 }>()),
        n if n <= 1 << 18 => d(bytes, c.with_limit::<{ 1 << 22 }>()),
        n if n <= 1 << 20 => d(bytes, c.with_limit::<{ 1 << 24 }>()),
        n if n <= 1 << 22 => d(bytes, c.with_limit::<{ 1 << 26 }>()),
        n if n <= 1 << 24 => d(bytes, c.with_limit::<{ 1 << 28 }>()),
        n if n <= 1 << 26 => d(bytes, c.with_limit::<{ 1 << 30 }>()),
        n if n <= 1 << 28 => d(bytes, c.with_limit::<{ 1 << 32 }>()),
        _ => d(bytes, c.with_limit::<{ usize::MAX }>()),
    }
}

/// Bytes before the first record of a stream file.
pub const STREAM_HEADER_LEN: usize = 8 + 4;

/// The start of a stream file of `kind` (recordings): magic and format version; records
/// follow.
pub fn stream_header(kind: &FileKind) -> Vec<u8> {
    let mut out = Vec::with_capacity(STREAM_HEADER_LEN);
    out.extend_from_slice(&kind.magic);
    out.extend_from_slice(&kind.version.to_le_bytes());
    out
}

/// Checks the start of a stream file of `kind`; returns where its first record begins.
pub fn check_stream_header(kind: &FileKind, bytes: &[u8]) -> Result<usize, CodecError> {
    if bytes.len() < 8 || bytes[..8] != kind.magic {
        return Err(CodecError::WrongMagic { what: kind.what });
    }
    if bytes.len() < STREAM_HEADER_LEN {
        return Err(CodecError::Truncated {
            needed: STREAM_HEADER_LEN,
            available: bytes.len(),
        });
    }
    let found = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if found != kind.version {
        return Err(CodecError::UnsupportedVersion {
            what: kind.what,
            found,
            oldest: kind.version,
            supported: kind.version,
        });
    }
    Ok(STREAM_HEADER_LEN)
}

/// Encodes `value` alone, without any framing.
pub fn encode_value<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, config()).map_err(|e| CodecError::Encode(e.to_string()))
}

/// Decodes a value encoded by [`encode_value`]; trailing bytes are an error.
pub fn decode_value<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let (v, used) = decode_bounded(bytes).map_err(|e| match e {
        bincode::error::DecodeError::LimitExceeded => {
            CodecError::Decode("a length announces more than the data holds".to_owned())
        }
        e => CodecError::Decode(e.to_string()),
    })?;
    if used != bytes.len() {
        return Err(CodecError::Decode(format!(
            "{} trailing bytes after the payload",
            bytes.len() - used
        )));
    }
    Ok(v)
}

/// A whole file of `kind` holding `value`.
pub fn encode_file<T: Serialize>(kind: &FileKind, value: &T) -> Result<Vec<u8>, CodecError> {
    let payload = encode_value(value)?;
    let mut out = Vec::with_capacity(FILE_HEADER_LEN + payload.len());
    out.extend_from_slice(&kind.magic);
    out.extend_from_slice(&kind.version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Checks a file's header against `kind` and returns its payload bytes.
pub fn file_payload<'a>(kind: &FileKind, bytes: &'a [u8]) -> Result<&'a [u8], CodecError> {
    Ok(file_payload_since(kind, kind.version, bytes)?.1)
}

/// Checks a file's header against `kind`, accepting any format version from `oldest`
/// to `kind.version`, and returns the file's version and its payload bytes (for a
/// reader that still decodes older layouts).
pub fn file_payload_since<'a>(
    kind: &FileKind,
    oldest: u32,
    bytes: &'a [u8],
) -> Result<(u32, &'a [u8]), CodecError> {
    if bytes.len() < 8 || bytes[..8] != kind.magic {
        return Err(CodecError::WrongMagic { what: kind.what });
    }
    if bytes.len() < FILE_HEADER_LEN {
        return Err(CodecError::Truncated {
            needed: FILE_HEADER_LEN,
            available: bytes.len(),
        });
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if !(oldest..=kind.version).contains(&version) {
        return Err(CodecError::UnsupportedVersion {
            what: kind.what,
            found: version,
            oldest,
            supported: kind.version,
        });
    }
    let mut len8 = [0u8; 8];
    len8.copy_from_slice(&bytes[12..20]);
    let len = u64::from_le_bytes(len8);
    let crc = u32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    let available = bytes.len() - FILE_HEADER_LEN;
    let len = usize::try_from(len)
        .ok()
        .filter(|&l| l <= available)
        .ok_or(CodecError::Truncated {
            needed: usize::try_from(len).unwrap_or(usize::MAX),
            available,
        })?;
    let payload = &bytes[FILE_HEADER_LEN..FILE_HEADER_LEN + len];
    if crc32fast::hash(payload) != crc {
        return Err(CodecError::Checksum);
    }
    if available != len {
        return Err(CodecError::Decode(format!(
            "{} bytes after the payload",
            available - len
        )));
    }
    Ok((version, payload))
}

/// Decodes a whole file of `kind`.
pub fn decode_file<T: DeserializeOwned>(kind: &FileKind, bytes: &[u8]) -> Result<T, CodecError> {
    decode_value(file_payload(kind, bytes)?)
}

/// Reads and decodes a file of `kind`.
pub fn read_file<T: DeserializeOwned>(kind: &FileKind, path: &Path) -> Result<T, CodecError> {
    decode_file(kind, &std::fs::read(path)?)
}

/// Encodes `value` and writes it to `path` atomically: a temporary file beside it,
/// fsync, rename, fsync of the folder. A reader sees the old file or the new, never half.
pub fn write_file<T: Serialize>(kind: &FileKind, path: &Path, value: &T) -> Result<(), CodecError> {
    write_atomic(path, &encode_file(kind, value)?)?;
    Ok(())
}

/// The first eight bytes of a [`StateFile`].
const STATE_MAGIC: [u8; 8] = *b"vgSTATE\0";
/// Bytes before a state file's first slot: the magic and the slot length (u64 LE).
const STATE_HEADER_LEN: u64 = 16;
/// Bytes before a slot's file: generation (u64 LE), file length (u64 LE), CRC-32 of the
/// three (u32 LE).
const SLOT_HEADER_LEN: usize = 8 + 8 + 4;
/// The smallest slot, and the largest a reader believes (a state is a few KiB).
const MIN_SLOT_LEN: u64 = 4096;
const MAX_SLOT_LEN: u64 = 1 << 30;

/// State rewritten every frame (a restarted process goes on from it), in place, without
/// syncing: it survives the writer being killed at any point, not the machine losing
/// power.
///
/// The file is a header and two slots, written in turn, each holding a whole file of
/// its kind (as [`encode_file`]) under a generation number and a CRC of both. A save is
/// one `pwrite` into the slot not holding the newest state, so a writer killed in the
/// middle of one leaves the other slot, the state before, readable; [`read_state`]
/// takes the newest slot that checks. Replacing a file instead (a temporary file,
/// unlink, rename) cost ≈ 54 µs of metadata operations per save on ext4 here, against
/// ≈ 1 µs, and every stage saves before it answers a frame. A state outgrowing its slot
/// is written once as a new file of larger slots, renamed over the old.
#[derive(Debug)]
pub struct StateFile {
    kind: FileKind,
    path: PathBuf,
    file: File,
    slot_len: u64,
    /// The generation of the newest state in the file (0: none).
    generation: u64,
    /// The slot the next save goes to.
    next: u64,
}

impl StateFile {
    /// Opens the state file at `path` for saving, creating it when missing (or not a
    /// state file). A state already there stays readable until the first save replaces
    /// it, and saves go on from its generation, so a writer restarted and killed again
    /// before it saves leaves that state to the next restart.
    pub fn open(kind: &FileKind, path: &Path) -> Result<StateFile, CodecError> {
        let found = match std::fs::read(path) {
            Ok(bytes) => state_slots(&bytes).ok().map(|(slot_len, slots)| {
                let newest = slots
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| s.map(|(g, _)| (g, i as u64)))
                    .max();
                (slot_len, newest)
            }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => None,
            Err(e) => return Err(e.into()),
        };
        let (slot_len, newest) = match found {
            Some(f) => f,
            None => {
                replace_quietly(path, &state_header(MIN_SLOT_LEN))?;
                (MIN_SLOT_LEN, None)
            }
        };
        let file = std::fs::OpenOptions::new().write(true).open(path)?;
        let (generation, next) = newest.map_or((0, 0), |(g, i)| (g, 1 - i));
        Ok(StateFile {
            kind: *kind,
            path: path.to_owned(),
            file,
            slot_len,
            generation,
            next,
        })
    }

    /// Saves `value` as the newest state.
    pub fn save<T: Serialize>(&mut self, value: &T) -> Result<(), CodecError> {
        use std::os::unix::fs::FileExt;
        let generation = self.generation + 1;
        let blob = encode_file(&self.kind, value)?;
        let slot = encode_slot(generation, &blob);
        if slot.len() as u64 > self.slot_len {
            // Outgrown: a file of larger slots, this state in the first, renamed over.
            let slot_len = (2 * slot.len() as u64)
                .next_power_of_two()
                .max(MIN_SLOT_LEN);
            let mut bytes = state_header(slot_len);
            bytes.extend_from_slice(&slot);
            replace_quietly(&self.path, &bytes)?;
            self.file = std::fs::OpenOptions::new().write(true).open(&self.path)?;
            self.slot_len = slot_len;
            self.next = 1;
        } else {
            let at = STATE_HEADER_LEN + self.next * self.slot_len;
            self.file.write_all_at(&slot, at)?;
            self.next = 1 - self.next;
        }
        self.generation = generation;
        Ok(())
    }
}

/// Reads the newest state a [`StateFile`] saved at `path`; `None` when there is no
/// file there or it was never saved to.
pub fn read_state<T: DeserializeOwned>(
    kind: &FileKind,
    path: &Path,
) -> Result<Option<T>, CodecError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.into()),
    };
    let (_, slots) = state_slots(&bytes).map_err(|e| match e {
        CodecError::WrongMagic { .. } => CodecError::WrongMagic { what: kind.what },
        e => e,
    })?;
    let newest = slots.iter().flatten().max_by_key(|(g, _)| *g);
    match newest {
        Some((_, blob)) => decode_file(kind, blob).map(Some),
        // Opened, never saved: no state.
        None if bytes[STATE_HEADER_LEN as usize..].iter().all(|&b| b == 0) => Ok(None),
        None => Err(CodecError::Checksum),
    }
}

fn state_header(slot_len: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(STATE_HEADER_LEN as usize);
    out.extend_from_slice(&STATE_MAGIC);
    out.extend_from_slice(&slot_len.to_le_bytes());
    out
}

fn slot_crc(generation: u64, blob: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&generation.to_le_bytes());
    h.update(&(blob.len() as u64).to_le_bytes());
    h.update(blob);
    h.finalize()
}

fn encode_slot(generation: u64, blob: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(SLOT_HEADER_LEN + blob.len());
    out.extend_from_slice(&generation.to_le_bytes());
    out.extend_from_slice(&(blob.len() as u64).to_le_bytes());
    out.extend_from_slice(&slot_crc(generation, blob).to_le_bytes());
    out.extend_from_slice(blob);
    out
}

/// A slot's generation and file, if it holds one whole (never saved, cut short or torn:
/// `None`).
fn decode_slot(slot: &[u8]) -> Option<(u64, &[u8])> {
    let word = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(slot.get(at..at + 8)?.try_into().ok()?))
    };
    let generation = word(0)?;
    let len = usize::try_from(word(8)?).ok()?;
    let crc = u32::from_le_bytes(slot.get(16..20)?.try_into().ok()?);
    let blob = slot.get(SLOT_HEADER_LEN..SLOT_HEADER_LEN.checked_add(len)?)?;
    (generation > 0 && slot_crc(generation, blob) == crc).then_some((generation, blob))
}

/// A state file's slot length and its two slots' contents.
type Slots<'a> = (u64, [Option<(u64, &'a [u8])>; 2]);

fn state_slots(bytes: &[u8]) -> Result<Slots<'_>, CodecError> {
    if bytes.len() < 8 || bytes[..8] != STATE_MAGIC {
        return Err(CodecError::WrongMagic { what: "state" });
    }
    let header = STATE_HEADER_LEN as usize;
    let slot_len = bytes
        .get(8..header)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .ok_or(CodecError::Truncated {
            needed: header,
            available: bytes.len(),
        })?;
    if !(MIN_SLOT_LEN..=MAX_SLOT_LEN).contains(&slot_len) {
        return Err(CodecError::Decode(format!(
            "a slot length of {slot_len} bytes"
        )));
    }
    let slot = |i: usize| {
        let from = header + i * slot_len as usize;
        let to = (from + slot_len as usize).min(bytes.len());
        bytes.get(from..to).and_then(decode_slot)
    };
    Ok((slot_len, [slot(0), slot(1)]))
}

/// Replaces `path` with `bytes` (a file beside it, renamed over), without syncing.
fn replace_quietly(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    if let Err(e) = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically (see [`write_file`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let written = File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    });
    if let Err(e) = written {
        // A full disk or a vanished folder: the old file stays, and no half of the new.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    File::open(dir)?.sync_all()?;
    Ok(())
}

/// A stream record: `length (u32 LE) · CRC-32 (u32 LE) · payload`.
pub fn encode_record<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    let payload = encode_value(value)?;
    let len = u32::try_from(payload.len())
        .map_err(|_| CodecError::Encode("record larger than 4 GiB".into()))?;
    let mut out = Vec::with_capacity(RECORD_HEADER_LEN + payload.len());
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Decodes the record at the start of `bytes`; returns it and the bytes it took.
/// `Truncated` means the stream ends inside this record (it was cut short).
pub fn decode_record<T: DeserializeOwned>(bytes: &[u8]) -> Result<(T, usize), CodecError> {
    if bytes.len() < RECORD_HEADER_LEN {
        return Err(CodecError::Truncated {
            needed: RECORD_HEADER_LEN,
            available: bytes.len(),
        });
    }
    let len = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as usize;
    let crc = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
    let end = RECORD_HEADER_LEN + len;
    if bytes.len() < end {
        return Err(CodecError::Truncated {
            needed: end,
            available: bytes.len(),
        });
    }
    let payload = &bytes[RECORD_HEADER_LEN..end];
    if crc32fast::hash(payload) != crc {
        return Err(CodecError::Checksum);
    }
    Ok((decode_value(payload)?, end))
}

/// `:line:column` of where `span` starts in `text` (empty without a span): the middle of
/// `file:line:column: message`.
pub fn position_suffix(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    span.map_or(String::new(), |s| {
        let (line, column) = line_column(text, s.start);
        format!(":{line}:{column}")
    })
}

/// The 1-based line and column (in characters) of byte `offset` of `text`: where a
/// reader of a text file (TOML) points a user, as `file:line:column: message`.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut end = offset.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    let before = &text[..end];
    let line = before.matches('\n').count() + 1;
    let start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[start..].chars().count() + 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    const KIND: FileKind = FileKind {
        magic: *b"VGTEST\0\x01",
        version: 3,
        what: "test",
    };

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Thing {
        name: String,
        ring: Vec<f32>,
        links: Vec<(u32, u32)>,
    }

    fn thing() -> Thing {
        Thing {
            name: "node".into(),
            ring: vec![0.25, -1.0, 3.5],
            links: vec![(0, 1), (1, 2)],
        }
    }

    #[test]
    fn file_round_trip() {
        let bytes = encode_file(&KIND, &thing()).expect("encode");
        assert_eq!(&bytes[..8], b"VGTEST\0\x01");
        let back: Thing = decode_file(&KIND, &bytes).expect("decode");
        assert_eq!(back, thing());
    }

    /// A length field that lies (a string of 2^62 bytes in 9 bytes of input) is refused
    /// before anything of that size is allocated (the allocation would abort).
    #[test]
    fn a_lying_length_allocates_nothing_of_its_size() {
        let mut bytes = vec![253u8];
        bytes.extend_from_slice(&(1u64 << 62).to_le_bytes());
        let e = decode_value::<String>(&bytes).expect_err("refused");
        assert!(e.to_string().contains("more than the data holds"), "{e}");
        assert!(decode_value::<Vec<u8>>(&bytes).is_err());
        // What is there is still read, near the buckets' edges, for the type that
        // claims most per byte (a u64 of one varint byte claims 8) and for strings.
        for n in [10usize, 4090, 5000, 16_380, 70_000, 300_000] {
            let s = "x".repeat(n);
            let back: String = decode_value(&encode_value(&s).expect("encode")).expect("decode");
            assert_eq!(back.len(), n);
            let v = vec![0u64; n];
            let back: Vec<u64> = decode_value(&encode_value(&v).expect("encode")).expect("decode");
            assert_eq!(back.len(), n);
        }
    }

    #[test]
    fn every_kind_of_damage_is_named() {
        let bytes = encode_file(&KIND, &thing()).expect("encode");
        let wrong_magic = FileKind {
            magic: *b"OTHER\0\0\0",
            ..KIND
        };
        assert!(matches!(
            decode_file::<Thing>(&wrong_magic, &bytes),
            Err(CodecError::WrongMagic { what: "test" })
        ));
        let newer = FileKind { version: 4, ..KIND };
        assert!(matches!(
            decode_file::<Thing>(&newer, &bytes),
            Err(CodecError::UnsupportedVersion {
                found: 3,
                supported: 4,
                ..
            })
        ));
        // A reader that still knows version 3 takes it, and says which versions it reads
        // when a file is older still.
        let (version, payload) = file_payload_since(&newer, 3, &bytes).expect("version 3 reads");
        assert_eq!(version, 3);
        let back: Thing = decode_value(payload).expect("payload");
        assert_eq!(back, thing());
        let refused = file_payload_since(&newer, 4, &bytes).map(|_| ());
        assert_eq!(
            refused.map_err(|e| e.to_string()),
            Err("test format version 3 is not supported (this build reads version 4)".into())
        );
        let newest = FileKind { version: 2, ..KIND };
        let refused = file_payload_since(&newest, 1, &bytes).map(|_| ());
        assert_eq!(
            refused.map_err(|e| e.to_string()),
            Err("test format version 3 is not supported (this build reads versions 1 to 2)".into())
        );
        for cut in [0, 5, 10, FILE_HEADER_LEN, bytes.len() - 1] {
            assert!(
                decode_file::<Thing>(&KIND, &bytes[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0x40;
        assert!(matches!(
            decode_file::<Thing>(&KIND, &flipped),
            Err(CodecError::Checksum)
        ));
    }

    #[test]
    fn atomic_write_replaces_whole_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("thing.bin");
        write_file(&KIND, &path, &thing()).expect("write");
        let back: Thing = read_file(&KIND, &path).expect("read");
        assert_eq!(back, thing());
        let leftovers = std::fs::read_dir(dir.path()).expect("list").count();
        assert_eq!(leftovers, 1);
    }

    #[test]
    fn a_state_file_gives_the_newest_whole_state_wherever_the_writer_was_killed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("state");
        assert_eq!(
            read_state::<(u32, String)>(&KIND, &path).expect("none"),
            None
        );
        let mut w = StateFile::open(&KIND, &path).expect("open");
        for i in 0..5u32 {
            w.save(&(i, format!("state {i}"))).expect("save");
            let back: (u32, String) = read_state(&KIND, &path).expect("read").expect("some");
            assert_eq!(back, (i, format!("state {i}")));
        }
        assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1);
        // Killed in the middle of the next save: the slot it was writing is torn, and
        // the state before it is read.
        let newest = 1 - w.next;
        let at = (STATE_HEADER_LEN + newest * w.slot_len) as usize;
        let mut bytes = std::fs::read(&path).expect("bytes");
        bytes[at + SLOT_HEADER_LEN + 3] ^= 0x10;
        std::fs::write(&path, &bytes).expect("tear");
        let back: (u32, String) = read_state(&KIND, &path).expect("read").expect("some");
        assert_eq!(back, (3, "state 3".to_owned()));
        // A restarted writer keeps that state until it saves, and saves over the torn
        // slot, not over it.
        let mut w = StateFile::open(&KIND, &path).expect("reopen");
        let back: (u32, String) = read_state(&KIND, &path).expect("read").expect("some");
        assert_eq!(back, (3, "state 3".to_owned()));
        w.save(&(9u32, "after".to_owned())).expect("save");
        let back: (u32, String) = read_state(&KIND, &path).expect("read").expect("some");
        assert_eq!(back, (9, "after".to_owned()));
        // A state outgrowing its slot moves to a file of larger slots, and goes on.
        let big = (10u32, "x".repeat(10_000));
        w.save(&big).expect("save big");
        assert_eq!(
            read_state::<(u32, String)>(&KIND, &path).expect("read"),
            Some(big)
        );
        w.save(&(11u32, "small".to_owned())).expect("save");
        let back: (u32, String) = read_state(&KIND, &path).expect("read").expect("some");
        assert_eq!(back, (11, "small".to_owned()));
        assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1);
    }

    #[test]
    fn a_damaged_state_file_is_refused_not_believed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("state");
        std::fs::write(&path, b"not a state file at all").expect("write");
        assert!(matches!(
            read_state::<Thing>(&KIND, &path),
            Err(CodecError::WrongMagic { what: "test" })
        ));
        // Opening it for saving starts afresh.
        let mut w = StateFile::open(&KIND, &path).expect("open");
        assert!(matches!(read_state::<Thing>(&KIND, &path), Ok(None)));
        w.save(&thing()).expect("save");
        assert_eq!(
            read_state::<Thing>(&KIND, &path).expect("read"),
            Some(thing())
        );
        // Every cut and every single flipped bit: an error, no state or the whole state,
        // never a panic, and never a state that was not saved.
        let bytes = std::fs::read(&path).expect("bytes");
        for cut in (0..bytes.len()).step_by(7) {
            std::fs::write(&path, &bytes[..cut]).expect("cut");
            let r = read_state::<Thing>(&KIND, &path);
            assert!(!matches!(r, Ok(Some(_))), "cut at {cut}: {r:?}");
        }
        for at in 0..(STATE_HEADER_LEN as usize + 200).min(bytes.len()) {
            let mut b = bytes.clone();
            b[at] ^= 0x04;
            std::fs::write(&path, &b).expect("flip");
            if let Ok(Some(t)) = read_state::<Thing>(&KIND, &path) {
                assert_eq!(t, thing(), "flip at {at}");
            }
        }
        let other = FileKind { version: 4, ..KIND };
        std::fs::write(&path, &bytes).expect("restore");
        assert!(matches!(
            read_state::<Thing>(&other, &path),
            Err(CodecError::UnsupportedVersion { found: 3, .. })
        ));
    }

    #[test]
    fn a_stream_cut_short_reads_up_to_its_last_whole_record() {
        let mut stream = Vec::new();
        for i in 0..5u32 {
            stream.extend(encode_record(&(i, format!("r{i}"))).expect("record"));
        }
        let cut = &stream[..stream.len() - 3];
        let mut at = 0;
        let mut got = Vec::new();
        loop {
            match decode_record::<(u32, String)>(&cut[at..]) {
                Ok((v, used)) => {
                    got.push(v.0);
                    at += used;
                }
                Err(CodecError::Truncated { .. }) => break,
                Err(e) => panic!("unexpected {e}"),
            }
        }
        assert_eq!(got, vec![0, 1, 2, 3]);
    }

    #[test]
    fn positions_are_line_and_column_from_one() {
        let text = "a = 1\nbé = [\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 4), (1, 5));
        assert_eq!(line_column(text, 6), (2, 1));
        // The `=` after "bé " (é is two bytes, one character).
        assert_eq!(line_column(text, 10), (2, 4));
        assert_eq!(line_column(text, 999), (3, 1));
    }
}
