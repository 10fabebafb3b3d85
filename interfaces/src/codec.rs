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
        "{what} format version {found} is not supported (this build reads version {supported})"
    )]
    UnsupportedVersion {
        /// The expected kind.
        what: &'static str,
        /// Version in the file.
        found: u32,
        /// Version this build reads.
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
    if version != kind.version {
        return Err(CodecError::UnsupportedVersion {
            what: kind.what,
            found: version,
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
    Ok(payload)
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

/// Encodes `value` and replaces `path` with it, without syncing: the file survives the
/// writer being killed at any point (not the machine losing power), for state written
/// every frame, where fsync would cost more than the frame. The new contents go to a
/// file beside it ([`quick_pending`]), then the old file is removed and the new one
/// renamed into its place: renaming over an existing file would make ext4 flush the new
/// one's data first (`auto_da_alloc`), about 200 µs on the loop's critical path. Killed
/// between the two steps, only the pending file is there, whole: [`quick_file`] finds
/// whichever holds the last state written whole.
pub fn write_file_quick<T: Serialize>(
    kind: &FileKind,
    path: &Path,
    value: &T,
) -> Result<(), CodecError> {
    let tmp = quick_pending(path);
    let bytes = encode_file(kind, value)?;
    if let Err(e) = std::fs::write(&tmp, bytes) {
        // Perhaps written in part (a full disk): never left where it could be read.
        let _ = std::fs::remove_file(&tmp);
        return Err(e.into());
    }
    let replaced = match std::fs::remove_file(path) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => std::fs::rename(&tmp, path),
    };
    if let Err(e) = replaced {
        // The pending file is whole: kept only where it is the one copy left.
        if path.exists() {
            let _ = std::fs::remove_file(&tmp);
        }
        return Err(e.into());
    }
    Ok(())
}

/// Where [`write_file_quick`] writes `path`'s next contents before they replace it.
pub fn quick_pending(path: &Path) -> PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

/// The file holding the last state [`write_file_quick`] wrote whole to `path`: `path`
/// itself, or — when the writer was killed after removing it and before renaming the
/// new one into place — the pending file; `None` when there is neither. (When both
/// exist, the writer was killed before it removed `path`, whose state is the last one
/// the writer acted on.)
pub fn quick_file(path: &Path) -> Option<PathBuf> {
    if path.exists() {
        return Some(path.to_owned());
    }
    let tmp = quick_pending(path);
    tmp.exists().then_some(tmp)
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
    fn a_quick_write_leaves_one_whole_file_wherever_the_writer_is_killed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("state");
        assert_eq!(quick_file(&path), None);
        write_file_quick(&KIND, &path, &thing()).expect("write");
        write_file_quick(&KIND, &path, &thing()).expect("write over");
        assert_eq!(quick_file(&path), Some(path.clone()));
        assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1);
        // Killed after the pending file was written, before the old one was removed:
        // the old one is the state acted on.
        std::fs::write(quick_pending(&path), b"newer").expect("pending");
        assert_eq!(quick_file(&path), Some(path.clone()));
        // Killed after removing the old one, before the rename: the pending one, whole.
        write_file_quick(&KIND, &path, &thing()).expect("write");
        std::fs::rename(&path, quick_pending(&path)).expect("as if cut short");
        let found = quick_file(&path).expect("the pending file");
        assert_eq!(read_file::<Thing>(&KIND, &found).expect("read"), thing());
        // The next write puts it back in place.
        write_file_quick(&KIND, &path, &thing()).expect("write");
        assert_eq!(quick_file(&path), Some(path.clone()));
        assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1);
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
