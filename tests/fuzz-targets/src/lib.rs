//! Every decoder of outside input, as one function of bytes each: world and launch
//! files, mirror calibrations, classifier calibrations, `graph.bin`, the graph journal,
//! recordings, the Khepera's serial replies and camera pictures (`--to-image`).
//!
//! The cargo-fuzz targets in `fuzz/` (nightly, `cargo +nightly fuzz run NAME`) and the
//! stable property test of this crate (`tests/decoders.rs`) call the same [`run`], on
//! the valid inputs of [`seeds`] mutated. What [`run`] checks beyond "no panic": a graph
//! that decodes encodes and decodes again to the same graph and answers queries; a
//! picture that decodes has the pixels its size says, within a camera frame. The
//! decoders themselves refuse what is damaged with an error — never a panic, never a
//! hang, never an allocation sized by a length field (see `vg_interfaces::codec`).
//!
//! Checksums would stop a mutator at the first byte it changes; [`fix_checksums`]
//! recomputes the lengths and CRCs of a mutated file so that the decoder behind them is
//! reached.
#![warn(missing_docs)]

use std::io::Cursor;
use std::path::{Path, PathBuf};

use vg_graph::{EdgeKind, SnapshotRule, ViewGraph};

/// The ring length of the graphs decoded (the deployment's).
pub const RING: usize = 72;

/// A decoder of outside input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// A world file (TOML).
    World,
    /// A launch file (TOML).
    Launch,
    /// A mirror calibration (TOML).
    Mirror,
    /// A classifier calibration (JSON).
    Calibration,
    /// `graph.bin`.
    Graph,
    /// `graph.journal`, applied to the seed graph.
    Journal,
    /// A recording.
    Recording,
    /// Lines from the Khepera's serial port, as replies to every command.
    Khepera,
    /// A camera picture (PNG).
    Png,
}

impl Target {
    /// Every target.
    pub const ALL: [Target; 9] = [
        Target::World,
        Target::Launch,
        Target::Mirror,
        Target::Calibration,
        Target::Graph,
        Target::Journal,
        Target::Recording,
        Target::Khepera,
        Target::Png,
    ];

    /// The target's name (the cargo-fuzz target's, the corpus folder's).
    pub fn name(self) -> &'static str {
        match self {
            Target::World => "world_toml",
            Target::Launch => "launch_toml",
            Target::Mirror => "mirror_toml",
            Target::Calibration => "calibration_json",
            Target::Graph => "graph_bin",
            Target::Journal => "graph_journal",
            Target::Recording => "recording",
            Target::Khepera => "khepera_reply",
            Target::Png => "camera_png",
        }
    }

    /// The target named `name`.
    pub fn named(name: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Decodes `data` as `target`'s input. Returns whether it was accepted; panics only if
/// a decoder breaks its contract (the fuzzer's finding).
pub fn run(target: Target, data: &[u8]) -> bool {
    let here = Path::new("fuzz-input");
    match target {
        Target::World => std::str::from_utf8(data)
            .ok()
            .and_then(|t| vg_sim::World::parse(t, here).ok())
            .is_some_and(|w| w.diagonal_m().is_finite()),
        Target::Launch => std::str::from_utf8(data)
            .ok()
            .is_some_and(|t| vg_deploy::launch::LaunchFile::parse(t, here).is_ok()),
        Target::Mirror => {
            let Some(m) = std::str::from_utf8(data)
                .ok()
                .and_then(|t| vg_vision::unwarp::parse_mirror(t, "fuzz-input").ok())
            else {
                return false;
            };
            // A mirror that parses sets up an unwarper or is refused by it.
            let config = vg_vision::unwarp::UnwarpConfig::default();
            let _ = vg_vision::unwarp::Unwarper::new(&m, 64, 48, config);
            true
        }
        Target::Calibration => std::str::from_utf8(data)
            .ok()
            .is_some_and(|t| vg_graph::calibration::Calibration::parse(t, here).is_ok()),
        Target::Graph => match ViewGraph::from_bytes(data, here, RING) {
            Ok(g) => {
                check_graph(&g);
                true
            }
            Err(_) => false,
        },
        Target::Journal => {
            let mut g = seed_graph();
            let n = g.node_count();
            match g.apply_journal(data, here) {
                Ok(_) => {
                    assert!(g.node_count() >= n, "a journal removed nodes");
                    check_graph(&g);
                    true
                }
                Err(_) => false,
            }
        }
        Target::Recording => vg_record::Recording::from_bytes(data, here).is_ok(),
        Target::Khepera => khepera(data),
        Target::Png => match vg_vision::camera_png::decode(Cursor::new(data), "fuzz-input") {
            Ok(image) => {
                let n = image.width as usize * image.height as usize;
                assert_eq!(image.pixels.len(), n, "pixels for the size");
                assert!(n <= vg_interfaces::messages::MAX_FRAME_PIXELS);
                true
            }
            Err(_) => false,
        },
    }
}

/// What a decoded graph must do: encode and decode to itself, and answer a path and a
/// nearest-view query without failing.
fn check_graph(g: &ViewGraph) {
    let bytes = g.to_bytes().expect("a decoded graph encodes");
    let again =
        ViewGraph::from_bytes(&bytes, Path::new("again"), RING).expect("an encoded graph decodes");
    assert_eq!(again.node_count(), g.node_count());
    assert!(again.edges().eq(g.edges()), "the same edges");
    let n = g.node_count() as u64;
    if n > 0 {
        let _ = g.path(0, n - 1, &Default::default());
        let ring = g.node(0).map(|node| node.ring.clone()).unwrap_or_default();
        let found = g
            .index()
            .nearest_k(&ring, 5)
            .expect("a node's own ring is a query");
        assert!(
            found.first().is_some_and(|m| m.distance <= 1e-3),
            "a node finds itself"
        );
    }
}

/// Feeds the bytes to the serial line reader and every line to the reply parser of
/// every command (and the command parser).
fn khepera(data: &[u8]) -> bool {
    use vg_driver_khepera::protocol::{Command, Line, LineReader, parse_reply};
    let commands = [
        Command::SetSpeed(1, -1),
        Command::ReadSpeed,
        Command::SetPosition(0, 0),
        Command::ReadPosition,
        Command::ReadProximity,
    ];
    let mut reader = LineReader::new();
    let mut any = false;
    for line in reader.feed(data) {
        if let Line::Text(text) = line {
            for c in &commands {
                any |= parse_reply(c, &text).is_ok();
            }
            let _ = Command::parse(&text);
        }
    }
    any
}

/// Recomputes what guards a file of `target` against damage — the payload length and
/// CRC of `graph.bin`, each whole record's CRC in a journal or recording — so that a
/// mutated input reaches the decoder behind the checksums. Other targets are left alone.
pub fn fix_checksums(target: Target, data: &mut [u8]) {
    use vg_interfaces::codec::{FILE_HEADER_LEN, RECORD_HEADER_LEN, STREAM_HEADER_LEN};
    match target {
        Target::Graph if data.len() >= FILE_HEADER_LEN => {
            let len = (data.len() - FILE_HEADER_LEN) as u64;
            data[12..20].copy_from_slice(&len.to_le_bytes());
            let crc = crc32fast::hash(&data[FILE_HEADER_LEN..]);
            data[20..24].copy_from_slice(&crc.to_le_bytes());
        }
        // The old recording format's records have CRCs of their own; MCAP's chunk CRCs
        // are left for the fuzzer to meet (or not: a mismatch is a clean refusal too).
        Target::Journal | Target::Recording
            if target == Target::Journal
                || data.starts_with(&vg_record::legacy::RECORDING.magic) =>
        {
            let mut at = if target == Target::Recording {
                STREAM_HEADER_LEN
            } else {
                0
            };
            while at + RECORD_HEADER_LEN <= data.len() {
                let mut len4 = [0u8; 4];
                len4.copy_from_slice(&data[at..at + 4]);
                let end = at + RECORD_HEADER_LEN + u32::from_le_bytes(len4) as usize;
                if end > data.len() {
                    break;
                }
                let crc = crc32fast::hash(&data[at + RECORD_HEADER_LEN..end]);
                data[at + 4..at + 8].copy_from_slice(&crc.to_le_bytes());
                at = end;
            }
        }
        _ => {}
    }
}

fn ring(k: u32) -> Vec<f32> {
    (0..RING)
        .map(|j| 0.5 + 0.4 * ((j as f32) * 0.13 * (1.0 + k as f32 * 0.1) + k as f32).sin())
        .collect()
}

/// The graph the journal target applies journals to, and a `graph.bin` seed: six
/// nodes, four links, a non-link, poses and snapshot rules on some.
pub fn seed_graph() -> ViewGraph {
    let mut g = ViewGraph::new(RING);
    for k in 0..6u32 {
        let pose = (k % 2 == 0).then(|| [0.1 * f64::from(k), 0.2, 0.0]);
        g.add_node(&ring(k), f64::from(k), pose)
            .expect("a seed node");
    }
    for (a, b, kind) in [
        (0, 1, EdgeKind::Link),
        (1, 2, EdgeKind::Link),
        (2, 3, EdgeKind::Link),
        (3, 5, EdgeKind::Link),
        (3, 4, EdgeKind::NonLink),
    ] {
        g.add_edge(a, b, kind).expect("a seed edge");
    }
    for (id, rule) in [
        (0, SnapshotRule::AllFar),
        (2, SnapshotRule::LearnedFar),
        (5, SnapshotRule::Reanchor),
    ] {
        g.set_rule(id, rule).expect("a seed rule");
    }
    g
}

/// A scratch file of this process, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        Scratch(std::env::temp_dir().join(format!("vg-fuzz-seed-{}-{name}", std::process::id())))
    }
    fn bytes(&self) -> Vec<u8> {
        std::fs::read(&self.0).expect("a seed written")
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Valid inputs of `target` to mutate: the repository's own files where it has them
/// (compiled in), otherwise files written by the writers the project uses.
pub fn seeds(target: Target) -> Vec<Vec<u8>> {
    let text = |files: &[&str]| files.iter().map(|f| f.as_bytes().to_vec()).collect();
    match target {
        Target::World => text(&[
            include_str!("../../../worlds/triangles.toml"),
            include_str!("../../../worlds/hall.toml"),
            include_str!("../../../worlds/open.toml"),
            include_str!("../../../worlds/fig7-2d.toml"),
            include_str!("../../../worlds/fig7-coarse.toml"),
            include_str!("../../../worlds/fig7-waves.toml"),
            include_str!("../../../worlds/empty.toml"),
        ]),
        Target::Launch => text(&[
            include_str!("../../../launch/sim.toml"),
            include_str!("../../../launch/khepera.toml"),
            include_str!("../../../launch/khepera-emu.toml"),
        ]),
        Target::Mirror => text(&[include_str!("../../../launch/mirror-640x480.toml")]),
        Target::Calibration => {
            let c = vg_graph::calibration::Calibration {
                protocol: "fuzz seed".to_owned(),
                t_d_m: 0.07,
                pairs: 100,
                threshold: 4.0,
                threshold_train_error: Some(0.2),
                learned: None,
                learned_train_error: None,
            };
            let f = Scratch::new("calibration.json");
            c.save(&f.0).expect("a calibration written");
            vec![f.bytes()]
        }
        Target::Graph => vec![seed_graph().to_bytes().expect("the seed graph encodes")],
        Target::Journal => {
            let f = Scratch::new("graph.journal");
            let mut g = seed_graph();
            g.journal_to(&f.0);
            g.add_node(&ring(7), 7.0, Some([0.3, 0.3, 1.0]))
                .expect("a journaled node");
            g.add_edge(5, 6, EdgeKind::Link).expect("a journaled link");
            g.add_edge(0, 6, EdgeKind::NonLink)
                .expect("a journaled non-link");
            g.set_rule(6, SnapshotRule::Reanchor)
                .expect("a journaled rule");
            vec![f.bytes()]
        }
        Target::Recording => {
            use vg_interfaces::Header;
            use vg_record::{Clock, Payload, Writer, legacy};
            let topics = [
                vg_interfaces::topics::CAMERA_FRAME.name.to_owned(),
                vg_interfaces::topics::VISION_RING.name.to_owned(),
            ];
            let samples: Vec<(u16, u64, Payload)> = (0..3u64)
                .flat_map(|k| {
                    let frame = Payload::Frame {
                        header: Header::new(k, 1000 * k),
                        width: 8,
                        height: 6,
                        pixels: (0..48u8).map(|i| i * 5 + k as u8).collect(),
                    };
                    let ring = Payload::Ring {
                        header: Header::new(k, 1000 * k + 10),
                        samples: ring(k as u32),
                    };
                    [(0, 1000 * k, frame), (1, 1000 * k + 10, ring)]
                })
                .collect();
            // MCAP, whole and cut short.
            let f = Scratch::new("recording.mcap");
            let mut w = Writer::create(&f.0, &topics, "fuzz", Clock::Sim).expect("a recording");
            for (t, ns, p) in &samples {
                w.sample(*t, *ns, p).expect("a sample");
            }
            w.finish(0).expect("the summary");
            let whole = f.bytes();
            let cut = whole[..whole.len() * 2 / 3].to_vec();
            // The old format, read for this release.
            let f = Scratch::new("recording.rec");
            let mut w = legacy::Writer::create(&f.0, &topics, "fuzz").expect("a recording");
            for (t, ns, p) in samples {
                w.sample(t, ns, p).expect("a sample");
            }
            w.finish(0).expect("the index");
            vec![whole, cut, f.bytes()]
        }
        Target::Khepera => {
            use vg_driver_khepera::protocol::{Command, Reply};
            [
                (Command::SetSpeed(3, 3), Reply::Ack),
                (Command::ReadSpeed, Reply::Speeds(-5, 12)),
                (Command::ReadPosition, Reply::Positions(123_456, -42)),
                (
                    Command::ReadProximity,
                    Reply::Proximity([0, 5, 1023, 7, 8, 9, 10, 11]),
                ),
            ]
            .iter()
            .map(|(c, r)| r.encode(c))
            .collect()
        }
        Target::Png => {
            let f = Scratch::new("camera.png");
            let pixels: Vec<u8> = (0..16 * 12).map(|i| (i * 7 % 256) as u8).collect();
            vg_vision::camera_png::write(&f.0, 16, 12, &pixels).expect("a picture");
            vec![f.bytes()]
        }
    }
}
