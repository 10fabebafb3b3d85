//! The recordings of `vg record` and `vg replay`: MCAP files that Foxglove, the `mcap`
//! command-line tools and any MCAP reader open. A library of its own, so that a process
//! that only publishes and subscribes never links it.
//!
//! A recording is MCAP (chunked, zstd-compressed, chunk CRCs, a summary with its index
//! and statistics), through the `mcap` crate. Each recorded bus topic is one channel,
//! named as the bus spells it (`camera/frame`, no leading `/`):
//!
//! - `camera/frame` as `foxglove.RawImage` (protobuf, `mono8`, only the used bytes),
//!   with the frame's header beside it on `camera/frame/header` (`vg.Header`, JSON);
//! - every other topic as JSON with a JSON schema (`vg.RingView`, `vg.HomingVector`,
//!   …): the message's fields by name, its header (and hop trace) included, every float
//!   written so that it reads back to the bit.
//!
//! So every sample is kept exactly and reads back as the [`Payload`] recorded. For the
//! viewer the writer adds channels derived from what it records (never read back):
//! `viz/pose` (`foxglove.PoseInFrame`) and `viz/tf` (`foxglove.FrameTransform`, world →
//! robot) from `sim/pose`, and `viz/graph` (`foxglove.SceneUpdate`: nodes as spheres,
//! links as lines, non-links in red) from `graph/event`.
//!
//! The writer finishes a chunk at least every [`FLUSH_EVERY_NS`] of log time, so a
//! recorder killed part way leaves a file that reads up to its last complete chunk; a
//! clean stop writes the summary. A file in the format of earlier releases (`VGREC`)
//! is read for this release with [`Format::Legacy`] (the caller says so in one line);
//! the next release refuses it.
//!
//! ```
//! use vg_interfaces::Header;
//! use vg_interfaces::messages::MotionCommand;
//! use vg_record::{Clock, Recordable, Recording, Writer};
//!
//! let dir = std::env::temp_dir().join(format!("vg-record-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("r.mcap");
//! let motion = MotionCommand::new(Header::new(3, 0), 0.05, 0.04);
//! let mut w = Writer::create(&path, &["robot/motion".to_owned()], "doc", Clock::Sim).unwrap();
//! w.sample(0, 42, &motion.payload().unwrap()).unwrap();
//! w.finish(0).unwrap();
//! let r = Recording::read(&path).unwrap();
//! assert!(r.complete);
//! assert_eq!(r.samples.len(), 1);
//! assert_eq!(r.samples[0].2.header().seq, 3);
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```

#![warn(missing_docs)]

pub mod channels;
pub mod legacy;
mod read;
mod write;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use vg_interfaces::Header;
use vg_interfaces::codec::CodecError;
use vg_interfaces::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, HomingGoal, HomingVector, Message,
    MotionCommand, RingView, SensorReading, SimPose, TrialReport,
};

pub use read::{ChannelInfo, Info, info};
pub use write::{Clock, FLUSH_EVERY_NS, Writer, Written};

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
        /// What is wrong, and where.
        what: String,
    },
    /// The MCAP writer failed.
    #[error("{}: cannot write the recording: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: mcap::McapError,
    },
    /// A record could not be encoded.
    #[error("encoding a record: {0}")]
    Encode(#[from] CodecError),
}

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

    /// The sample's raw size on the bus: its header plus the bytes it uses (a frame's
    /// used pixels, not its whole slot) — what a recording's size is compared with.
    pub fn raw_len(&self) -> u64 {
        let header = std::mem::size_of::<Header>() as u64;
        match self {
            Payload::Frame { pixels, .. } => header + 8 + pixels.len() as u64,
            Payload::Ring { samples, .. } => header + 4 + 4 * samples.len() as u64,
            Payload::Goal { snapshot, .. } => header + 16 + 4 * snapshot.len() as u64,
            Payload::Vector(_) => std::mem::size_of::<HomingVector>() as u64,
            Payload::Motion(_) => std::mem::size_of::<MotionCommand>() as u64,
            Payload::Sensors(_) => std::mem::size_of::<SensorReading>() as u64,
            Payload::Pose(_) => std::mem::size_of::<SimPose>() as u64,
            Payload::Event(_) => std::mem::size_of::<GraphEvent>() as u64,
            Payload::Command(_) => std::mem::size_of::<GraphCommand>() as u64,
            Payload::Trial(_) => std::mem::size_of::<TrialReport>() as u64,
            Payload::Diagnostics(_) => std::mem::size_of::<Diagnostics>() as u64,
        }
    }
}

/// A message type that can be recorded.
pub trait Recordable: Message + Sized {
    /// Its recorded form; `None` for a malformed sample (not recorded, counted).
    fn payload(&self) -> Option<Payload>;

    /// A payload of this type with every field present (zeros, one element in each
    /// list): the shape every payload of the type shares, from which a channel's schema
    /// is made before its first sample ([`channels::Translator::channels_of`]).
    fn example() -> Payload;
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
    fn example() -> Payload {
        Payload::Frame {
            header: Header::default(),
            width: 1,
            height: 1,
            pixels: vec![0],
        }
    }
}
impl Recordable for RingView {
    fn payload(&self) -> Option<Payload> {
        Some(Payload::Ring {
            header: self.header,
            samples: self.samples().to_vec(),
        })
    }
    fn example() -> Payload {
        Payload::Ring {
            header: Header::default(),
            samples: vec![0.0],
        }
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
    fn example() -> Payload {
        Payload::Goal {
            header: Header::default(),
            goal_id: 0,
            command: 0,
            snapshot: vec![0.0],
        }
    }
}
macro_rules! plain {
    ($t:ty, $v:ident) => {
        impl Recordable for $t {
            fn payload(&self) -> Option<Payload> {
                Some(Payload::$v(*self))
            }
            fn example() -> Payload {
                Payload::$v(<$t>::default())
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

/// Which format a recording was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// MCAP, this release's format.
    Mcap,
    /// The stream format of earlier releases, read for this release only.
    Legacy,
}

/// A recording read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The topics recorded.
    pub topics: Vec<String>,
    /// The prefix they were recorded on.
    pub prefix: String,
    /// (topic index, t_ns since the recording's start, payload) in file order.
    pub samples: Vec<(u16, u64, Payload)>,
    /// Whether the recording ended cleanly (an MCAP summary, or the old index).
    pub complete: bool,
    /// Samples dropped while recording (known only from a complete recording).
    pub dropped: u64,
    /// The format it was read from.
    pub format: Format,
}

impl Recording {
    /// Reads `path`. A recording cut short reads up to its last complete chunk (old
    /// format: its last whole sample); anything else wrong is an input error naming the
    /// file.
    pub fn read(path: &std::path::Path) -> Result<Recording, RecordingError> {
        let bytes = std::fs::read(path).map_err(|e| RecordingError::Io {
            path: path.to_path_buf(),
            what: "cannot read",
            source: e,
        })?;
        Recording::from_bytes(&bytes, path)
    }

    /// Decodes a recording's bytes (read from `path`, named in errors), as
    /// [`Recording::read`] does: MCAP, or the old format by its magic.
    pub fn from_bytes(bytes: &[u8], path: &std::path::Path) -> Result<Recording, RecordingError> {
        if bytes.starts_with(&legacy::RECORDING.magic) {
            legacy::from_bytes(bytes, path)
        } else {
            read::from_bytes(bytes, path)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("vg-record-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        dir.join(name)
    }

    /// Frames and rings at 30 Hz of simulated time for `seconds`.
    fn samples(seconds: u64) -> Vec<(u16, u64, Payload)> {
        (0..30 * seconds)
            .flat_map(|k| {
                let t = k * 1_000_000_000 / 30;
                let mut h = Header::new(k, t);
                h.push_hop_cpu(vg_interfaces::StageId::Sim, t, t + 10, 7);
                let pixels = (0..64 * 48)
                    .map(|i| ((i * 7 + k as usize) % 251) as u8)
                    .collect();
                let samples = (0..72)
                    .map(|j| (j as f32 * 0.37 + k as f32).sin() / 3.0)
                    .collect();
                [
                    (
                        0,
                        t,
                        Payload::Frame {
                            header: h,
                            width: 64,
                            height: 48,
                            pixels,
                        },
                    ),
                    (1, t, Payload::Ring { header: h, samples }),
                ]
            })
            .collect()
    }

    fn topics() -> Vec<String> {
        use vg_interfaces::topics::{CAMERA_FRAME, VISION_RING};
        vec![CAMERA_FRAME.name.into(), VISION_RING.name.into()]
    }

    #[test]
    fn an_mcap_recording_reads_back_every_sample_exactly() {
        let path = scratch("whole.mcap");
        let all = samples(3);
        let mut w = Writer::create(&path, &topics(), "test", Clock::Sim).expect("create");
        for (t, ns, p) in &all {
            w.sample(*t, *ns, p).expect("sample");
        }
        let written = w.finish(4).expect("finish");
        let camera = vg_interfaces::topics::CAMERA_FRAME.name;
        assert_eq!(written.channels[camera], 90);
        assert_eq!(written.channels[&format!("{camera}/header")], 90);
        let r = Recording::read(&path).expect("reads");
        assert!(r.complete);
        assert_eq!(
            (r.format, r.dropped, r.prefix.as_str()),
            (Format::Mcap, 4, "test")
        );
        assert_eq!(r.topics, topics());
        assert_eq!(r.samples, all);
        let i = info(&path).expect("info");
        assert_eq!(
            (i.messages, i.compression.as_str(), i.clock.as_str()),
            (270, "zstd", "sim")
        );
        assert!(
            (i.duration_s - 89.0 / 30.0).abs() < 1e-6,
            "{}",
            i.duration_s
        );
        let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
    }

    #[test]
    fn a_recording_cut_short_reads_to_its_last_complete_chunk() {
        let path = scratch("cut.mcap");
        let all = samples(4);
        let mut w = Writer::create(&path, &topics(), "test", Clock::Sim).expect("create");
        for (t, ns, p) in &all {
            w.sample(*t, *ns, p).expect("sample");
        }
        // What a kill -9 now would leave: the chunks finished so far, none of the summary.
        let cut = std::fs::read(&path).expect("read");
        w.finish(0).expect("finish");
        let r = Recording::from_bytes(&cut, &path).expect("a cut recording reads");
        assert!(!r.complete);
        // Chunks are finished each second of log time: at most the last second is lost.
        assert!(
            r.samples.len() >= all.len() - 2 * 31,
            "{} of {}",
            r.samples.len(),
            all.len()
        );
        assert_eq!(r.samples[..], all[..r.samples.len()]);
        // Cut anywhere, it reads a prefix of what was written or refuses cleanly.
        let whole = std::fs::read(&path).expect("read");
        for n in (0..whole.len()).step_by(whole.len() / 97 + 1) {
            if let Ok(r) = Recording::from_bytes(&whole[..n], &path) {
                assert_eq!(r.samples[..], all[..r.samples.len()], "cut at {n}");
            }
        }
        let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
    }

    #[test]
    fn the_old_format_reads_for_this_release() {
        let path = scratch("old.rec");
        let all = samples(1);
        let mut w = legacy::Writer::create(&path, &topics(), "old").expect("create");
        for (t, ns, p) in all.clone() {
            w.sample(t, ns, p).expect("sample");
        }
        w.finish(0).expect("finish");
        let r = Recording::read(&path).expect("reads");
        assert_eq!((r.format, r.complete), (Format::Legacy, true));
        assert_eq!(r.samples, all);
        assert_eq!(info(&path).expect("info").format, Format::Legacy);
        // Neither format: one clear refusal.
        let not = Recording::from_bytes(b"hello", &path).expect_err("refused");
        assert!(not.to_string().contains("not a recording"), "{not}");
        let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
    }
}
