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

/// Seconds the replay check records: 6 by default; `VG_RECORD_SECONDS=60` runs the
/// issue's full minute (as `.ci/run` does).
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
    let original = dir.join("live.mcap");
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
    let copy = dir.join("replay.mcap");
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
    let file = dir.join("cut.mcap");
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

    // `vg record info` on the cut file: said cut short, the channels counted.
    let (status, out, err) = run("vg", &["record", "info", s(&file), "--json"], t);
    assert!(status.success(), "{err}");
    let info: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(info["complete"], false, "{out}");
    let frames = rec
        .samples
        .iter()
        .filter(|(_, _, p)| matches!(p, Payload::Frame { .. }))
        .count() as u64;
    let counted = info["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .find(|c| c["topic"] == CAMERA_FRAME.name)
        .expect("the camera's channel");
    assert_eq!(counted["messages"].as_u64(), Some(frames), "{out}");
    assert_eq!(counted["schema"], "foxglove.RawImage", "{out}");

    // Bytes flipped across the middle of the file, where the chunks of frames are (a
    // chunk is ~1 MiB; the message indexes between them are a few hundred bytes).
    let mut bytes = std::fs::read(&file).expect("read");
    let mid = bytes.len() / 2;
    for k in 0..64 {
        bytes[mid - 32 * 1024 + k * 1024] ^= 0x5a;
    }
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, &bytes).expect("write");
    let (status, _, err) = run("vg", &["replay", s(&bad), "--prefix", &prefix], t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("bad.mcap") && err.contains("corrupted"),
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
            s(&dir.join("x.mcap")),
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
    let file = dir.join("none.mcap");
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

/// Reads an MCAP file with Foxglove's Python `mcap` reader (a reader no one here wrote)
/// and prints, per channel, `topic<TAB>schema<TAB>messages`; `None` where python3 or the
/// package is missing (`.ci/run` installs it).
fn python_mcap_channels(file: &Path) -> Option<BTreeMap<String, (String, u64)>> {
    let script = r#"
import sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], 'rb') as f:
    for schema, channel, message in make_reader(f).iter_messages():
        k = (channel.topic, schema.name if schema else '')
        counts[k] = counts.get(k, 0) + 1
for (topic, schema), n in sorted(counts.items()):
    print(f'{topic}\t{schema}\t{n}')
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, s(file)])
        .output();
    match out {
        Ok(o) if o.status.success() => Some(
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .filter_map(|l| {
                    let mut f = l.split('\t');
                    let (t, sc, n) = (f.next()?, f.next()?, f.next()?.parse().ok()?);
                    Some((t.to_owned(), (sc.to_owned(), n)))
                })
                .collect(),
        ),
        Ok(o) => {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(
                err.contains("No module named 'mcap'"),
                "the Python mcap reader refused the recording: {err}"
            );
            eprintln!("Python mcap check skipped: the mcap package is not installed");
            None
        }
        Err(e) => {
            eprintln!("Python mcap check skipped: {e}");
            None
        }
    }
}

#[test]
fn every_topic_recorded_as_mcap_reads_in_the_python_reader_at_half_the_raw_size() {
    // Ten seconds hold every topic's samples many times over (a chunk each second):
    // the full minute is the replay check's, whose divergence once came at frame 1516.
    let seconds = 10;
    let prefix = unique_prefix("rec-all");
    let dir = temp(&prefix);
    let file = dir.join("all.mcap");
    let launch = launch("launch/sim.toml", "realtime", &prefix, &dir.join("out"));
    // Once the loop runs (the simulator publishes), so that the clock is the simulator's.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let (_, out, _) = run(
            "vg",
            &["topic", "list", "--prefix", &prefix, "--json"],
            Duration::from_secs(30),
        );
        if out.contains(SIM_POSE.name) {
            break;
        }
        assert!(Instant::now() < deadline, "no simulator on {prefix}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let (status, out, err) = run(
        "vg",
        &[
            "record",
            s(&file),
            "--topics",
            "all",
            "--prefix",
            &prefix,
            "--seconds",
            &seconds.to_string(),
            "--json",
        ],
        Duration::from_secs(seconds + 60),
    );
    drop(launch);
    assert!(status.success(), "{err}");
    let summary: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(summary["dropped"], 0, "{out}");
    assert_eq!(summary["clock"], "sim", "{out}");
    let frames = summary["topics"][CAMERA_FRAME.name]
        .as_u64()
        .expect("frames");
    assert!(
        frames >= 20 * seconds,
        "{frames} frames in {seconds} s: {out}"
    );
    // The issue's bound: at most half the samples' raw bytes (headers and used bytes).
    let ratio = summary["ratio"].as_f64().expect("ratio");
    assert!(
        ratio <= 0.5,
        "the recording is {ratio:.3} of the raw bytes: {out}"
    );
    eprintln!("{seconds} s of every topic: {ratio:.3} of the raw bytes; {out}");

    // What we wrote, read back by ourselves: every sample, in order, exactly.
    let rec = Recording::read(&file).expect("reads");
    assert!(rec.complete);
    for (topic, n) in summary["topics"].as_object().expect("topics") {
        let k = rec.topics.iter().position(|t| t == topic).expect("a topic");
        let got = rec
            .samples
            .iter()
            .filter(|(t, _, _)| *t as usize == k)
            .count() as u64;
        assert_eq!(Some(got), n.as_u64(), "{topic}");
    }
    // Log times are the simulator's: they grow with the frames' sequence numbers.
    let times: BTreeMap<u64, u64> = rec
        .samples
        .iter()
        .filter(|(_, _, p)| matches!(p, Payload::Frame { .. }))
        .map(|(_, t, p)| (p.header().seq, *t))
        .collect();
    let t: Vec<u64> = times.values().copied().collect();
    assert!(
        t.windows(2).all(|w| w[0] < w[1]),
        "frame times do not grow with seq: {times:?}"
    );

    // And by the Python mcap reader: every channel, its schema, its count.
    if let Some(channels) = python_mcap_channels(&file) {
        let ours = summary["channels"].as_object().expect("channels");
        let theirs: BTreeMap<&str, u64> = channels
            .iter()
            .map(|(t, (_, n))| (t.as_str(), *n))
            .collect();
        let ours: BTreeMap<&str, u64> = ours
            .iter()
            .map(|(t, n)| (t.as_str(), n.as_u64().expect("count")))
            .collect();
        assert_eq!(theirs, ours);
        assert_eq!(channels[CAMERA_FRAME.name].0, "foxglove.RawImage");
        assert_eq!(channels[VISION_RING.name].0, "vg.RingView");
        assert_eq!(channels["viz/pose"].0, "foxglove.PoseInFrame");
        assert_eq!(channels["viz/tf"].0, "foxglove.FrameTransform");
        assert_eq!(channels["viz/path"].0, "foxglove.PosesInFrame");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
