//! Record and replay with the real binaries: camera frames recorded from the running
//! simulator and replayed in its place through unwarp, homing and graph give the same
//! rings, bit for bit; a recording cut short by kill -9 reads up to its last sample; a
//! corrupted one, or an unknown topic, is one line and exit status 2.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use vg_interfaces::topics::{CAMERA_FRAME, SIM_POSE, VISION_RING};
use vg_record::{Payload, Recording};
use vg_tests::{Proc, launch, run, unique_prefix};

fn temp(prefix: &str) -> PathBuf {
    let d = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&d).expect("temp folder");
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Waits until `proc` has written `text` to stderr.
fn wait_for_line(proc: &Proc, text: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !proc.stderr_so_far().contains(text) {
        assert!(
            Instant::now() < deadline,
            "no {text:?} in {}",
            proc.stderr_so_far()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Starts `vg record FILE --topics TOPICS --prefix PREFIX [extra…]` and waits until it
/// listens.
fn start_recorder(file: &Path, topics: &str, prefix: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["record", s(file), "--topics", topics, "--prefix", prefix];
    args.extend_from_slice(extra);
    let recorder = Proc::start("vg", &args);
    wait_for_line(&recorder, "vg record: recording");
    recorder
}

/// The rings of a recording by sequence number.
fn rings(r: &Recording) -> BTreeMap<u64, Vec<u32>> {
    r.samples
        .iter()
        .filter_map(|(_, _, p)| match p {
            Payload::Ring { header, samples } => {
                Some((header.seq, samples.iter().map(|v| v.to_bits()).collect()))
            }
            _ => None,
        })
        .collect()
}

/// Seconds recorded: 6 by default; `VG_RECORD_SECONDS=60` runs the full minute.
fn record_seconds() -> u64 {
    std::env::var("VG_RECORD_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(6)
}

#[test]
fn replayed_frames_give_the_same_rings_bit_for_bit() {
    let seconds = record_seconds();
    let live = unique_prefix("rec-live");
    let dir = temp(&live);
    let original = dir.join("live.rec");
    // The recorder first, so that it sees the loop from its first frame.
    let recorder = start_recorder(
        &original,
        &format!("{},{}", CAMERA_FRAME.name, VISION_RING.name),
        &live,
        &["--seconds", &seconds.to_string()],
    );
    let launch = launch("launch/sim.toml", "realtime", &live, &dir.join("out"));
    let (status, out, err) = recorder.wait_output(Duration::from_secs(seconds + 60));
    assert!(status.success(), "{err}");
    assert!(out.contains("0 dropped"), "{out}");
    drop(launch);
    let rec = Recording::read(&original).expect("the recording reads");
    assert!(rec.complete);
    let live_rings = rings(&rec);
    assert!(
        live_rings.len() as u64 >= 20 * seconds,
        "{} rings in {seconds} s",
        live_rings.len()
    );
    let first = *live_rings.keys().next().expect("a ring");

    // The same frames, replayed in the simulator's place.
    let replayed = unique_prefix("rec-replay");
    let copy = dir.join("replay.rec");
    let recorder = start_recorder(&copy, VISION_RING.name, &replayed, &[]);
    // The services without a simulator: launch/replay.toml.
    let _services = vg_tests::launch("launch/replay.toml", "realtime", &replayed, &dir.join("g"));
    let (status, out, err) = run(
        "vg",
        &[
            "replay",
            s(&original),
            "--prefix",
            &replayed,
            "--topics",
            CAMERA_FRAME.name,
            "--from-seq",
            &first.to_string(),
            "--json",
        ],
        Duration::from_secs(seconds + 60),
    );
    assert!(status.success(), "{err}");
    let summary: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert!(summary["samples"].as_u64().expect("samples") >= live_rings.len() as u64);
    std::thread::sleep(Duration::from_millis(500));
    recorder.signal(Signal::SIGINT);
    let (status, _, err) = recorder.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{err}");
    let again = rings(&Recording::read(&copy).expect("the replay's recording"));
    let gaps = |m: &BTreeMap<u64, Vec<u32>>| -> Vec<u64> {
        m.keys()
            .zip(m.keys().skip(1))
            .filter(|(a, b)| **b != **a + 1)
            .map(|(a, _)| *a + 1)
            .collect()
    };
    let frames_recorded: BTreeMap<u64, Vec<u32>> = rec
        .samples
        .iter()
        .filter_map(|(_, _, p)| match p {
            Payload::Frame { header, .. } => Some((header.seq, Vec::new())),
            _ => None,
        })
        .collect();
    let why = format!(
        "rings missing live at {:?}, after replay at {:?}, frames missing from the recording at {:?}",
        gaps(&live_rings),
        gaps(&again),
        gaps(&frames_recorded)
    );
    let mut compared = 0;
    for (seq, ring) in &live_rings {
        if let Some(r) = again.get(seq) {
            assert_eq!(r, ring, "ring {seq} differs; {why}");
            compared += 1;
        }
    }
    assert!(
        compared >= live_rings.len() * 95 / 100,
        "only {compared} of {} rings came back",
        live_rings.len()
    );
    eprintln!("{compared} rings of {seconds} s identical after replay");
}

#[test]
fn a_recording_cut_short_reads_and_a_corrupt_one_is_refused() {
    let prefix = unique_prefix("rec-cut");
    let dir = temp(&prefix);
    let file = dir.join("cut.rec");
    let recorder = start_recorder(
        &file,
        &format!("{},{}", CAMERA_FRAME.name, SIM_POSE.name),
        &prefix,
        &[],
    );
    let launch = launch("launch/sim.toml", "realtime", &prefix, &dir.join("out"));
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(&file).map_or(0, |m| m.len()) < 2_000_000 {
        assert!(Instant::now() < deadline, "the recording does not grow");
        std::thread::sleep(Duration::from_millis(50));
    }
    recorder.signal(Signal::SIGKILL);
    let _ = recorder.wait_output(Duration::from_secs(10));
    // Camera frames replayed beside the live simulator would mix two cameras: refused,
    // one line, exit 2.
    let (status, _, err) = run(
        "vg",
        &["replay", s(&file), "--prefix", &prefix, "--wait-s", "0"],
        Duration::from_secs(60),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("live camera"), "{err}");
    drop(launch);
    let rec = Recording::read(&file).expect("a cut recording reads");
    assert!(!rec.complete);
    assert!(rec.samples.len() > 10, "{} samples", rec.samples.len());
    let t = Duration::from_secs(60);
    let (status, out, err) = run(
        "vg",
        &[
            "replay",
            s(&file),
            "--prefix",
            &prefix,
            "--speed",
            "50",
            "--wait-s",
            "0",
        ],
        t,
    );
    assert!(status.success(), "{err}");
    assert!(out.contains("cut short"), "{out}");

    // One flipped byte among the pixels of a frame half way through.
    let mut bytes = std::fs::read(&file).expect("read");
    let k = (0..rec.samples.len())
        .rev()
        .skip(rec.samples.len() / 2)
        .find(|&k| matches!(rec.samples[k].2, Payload::Frame { .. }))
        .expect("a frame");
    bytes[rec.offsets[k] as usize + 8 + 5000] ^= 0x5a;
    let bad = dir.join("bad.rec");
    std::fs::write(&bad, &bytes).expect("write");
    let (status, _, err) = run("vg", &["replay", s(&bad), "--prefix", &prefix], t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("bad.rec") && err.contains("corrupted"),
        "{err}"
    );
    // Not a recording at all.
    let (status, _, err) = run(
        "vg",
        &["replay", "worlds/triangles.toml", "--prefix", &prefix],
        t,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("not a recording"), "{err}");
    // An unknown topic.
    let (status, _, err) = run(
        "vg",
        &[
            "record",
            s(&dir.join("x.rec")),
            "--topics",
            &format!("{},cam/era", CAMERA_FRAME.name),
            "--prefix",
            &prefix,
        ],
        t,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("cam/era"), "{err}");
    // Nothing to replay from that frame on: said, and not a success.
    let (status, _, err) = run(
        "vg",
        &[
            "replay",
            s(&file),
            "--prefix",
            &prefix,
            "--from-seq",
            "999999999",
            "--wait-s",
            "0",
        ],
        t,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("no sample to replay"), "{err}");
}

#[test]
fn recording_with_nothing_published_fails_and_says_so() {
    let prefix = unique_prefix("rec-none");
    let dir = temp(&prefix);
    let file = dir.join("none.rec");
    let (status, out, err) = run(
        "vg",
        &[
            "record",
            s(&file),
            "--topics",
            CAMERA_FRAME.name,
            "--prefix",
            &prefix,
            "--seconds",
            "0.5",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(1), "{out} {err}");
    assert!(err.contains("recorded no samples"), "{err}");
    // The file is still a valid, complete recording of nothing.
    let rec = Recording::read(&file).expect("reads");
    assert!(rec.complete && rec.samples.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
