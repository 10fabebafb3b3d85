//! The topic table is the one place topic names live: no other source holds one as a
//! string literal, and every row round-trips through `vg topic list`, `vg topic echo`,
//! `vg record` and `vg replay` — the real binaries, driven as a user drives them.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use vg_interfaces::messages::{
    CameraFrame, Diagnostics, GraphCommand, GraphEvent, HomingGoal, HomingVector, MotionCommand,
    RingView, SensorReading, SimPose, TrialReport,
};
use vg_interfaces::topics::{self, TABLE};
use vg_interfaces::{Header, with_topic};
use vg_node::bus::{Bus, Publisher, Subscriber};
use vg_record::Recording;
use vg_tests::{Proc, run, unique_prefix, workspace};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            if !p.ends_with("target") && !p.ends_with(".git") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_source_names_a_topic_in_a_string_literal() {
    let root = workspace();
    let table = root.join("interfaces/src/topics.rs");
    let mut files = Vec::new();
    for top in ["interfaces", "sim", "drivers", "services", "tests"] {
        rust_files(&root.join(top), &mut files);
    }
    assert!(files.len() > 50, "{} sources found", files.len());
    let mut names: Vec<&str> = topics::topic_names().collect();
    names.push(topics::SIM_CONTROL);
    let mut found = Vec::new();
    for f in files.iter().filter(|f| **f != table) {
        let text = std::fs::read_to_string(f).expect("a readable source");
        for (n, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("//") {
                continue;
            }
            // The odd pieces between quotes are string literals.
            for lit in line.split('"').skip(1).step_by(2) {
                if let Some(name) = names.iter().find(|name| lit.contains(**name)) {
                    found.push(format!("{}:{}: {name}", f.display(), n + 1));
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "topic names outside the table (use topics::…::name):\n{}",
        found.join("\n")
    );
}

/// A recognisable sample of each payload type, and how to tell it again.
trait Example: vg_interfaces::messages::Message + Sized {
    fn send_example(out: &Publisher<Self>, seq: u64);
}

macro_rules! example {
    ($t:ty, |$h:ident| $make:expr) => {
        impl Example for $t {
            fn send_example(out: &Publisher<Self>, seq: u64) {
                let $h = Header::new(seq, 0);
                out.send($make).expect("send");
            }
        }
    };
}

impl Example for CameraFrame {
    fn send_example(out: &Publisher<Self>, seq: u64) {
        out.send_frame(8, 4, |px| {
            px.fill(seq as u8);
            Header::new(seq, 0)
        })
        .expect("send");
    }
}
example!(RingView, |h| RingView::new(h, &[0.25; 72]).expect("ring"));
example!(HomingGoal, |h| HomingGoal::home(h, 3, &[0.5; 72])
    .expect("goal"));
example!(HomingVector, |h| HomingVector::inactive(h));
example!(MotionCommand, |h| MotionCommand::new(h, 0.01, -0.01));
example!(SensorReading, |h| SensorReading::at_rest(h));
example!(SimPose, |h| SimPose {
    header: h,
    x_m: 0.5,
    y_m: 0.25,
    heading_rad: 1.0,
    sim_time_s: 2.0,
    collided: 0,
    reserved: [0; 7],
});
example!(GraphEvent, |h| GraphEvent {
    header: h,
    kind: 0,
    reserved: 0,
    node_a: 4,
    node_b: 0,
    component: 0,
});
example!(GraphCommand, |h| GraphCommand {
    header: h,
    trial: 1,
    kind: 0,
    reserved: 0,
    from: 0,
    target: 2,
    start_seq: 9,
});
example!(Diagnostics, |h| Diagnostics {
    header: h,
    stage: 3,
    restarts: 0,
    frames: 10,
    repeats: 1,
    rejected: 0,
    dropped: 0,
    cpu_us: 2_000,
    spin_us: 100,
});
example!(TrialReport, |h| TrialReport {
    header: h,
    trial: 1,
    state: 0,
    replans: 0,
    driven_m: 0.0,
    start_node: 3,
    relocalised: 0,
    localize_frames: 1,
    toward_node: 4,
});

const SEQ: u64 = 4242;
const WAIT: Duration = Duration::from_secs(60);

/// Publishes the example every 50 ms until `done` says so (a topic without history
/// reaches only subscribers already connected).
fn publish_until<T: Example>(
    topic: &topics::Topic<T>,
    prefix: &str,
    done: &mut dyn FnMut() -> bool,
) {
    let bus = Bus::open(prefix, "table-test").expect("bus");
    let out = bus.publisher(topic).expect("publisher");
    let deadline = Instant::now() + WAIT;
    while !done() {
        assert!(
            Instant::now() < deadline,
            "{}: nobody took the sample",
            topic.name
        );
        T::send_example(&out, SEQ);
        std::thread::sleep(Duration::from_millis(50));
    }
    // A few more for the recorder, then time to take them: a publisher's samples go
    // with its shared memory.
    for _ in 0..5 {
        T::send_example(&out, SEQ);
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
}

/// Waits for the replayed example on `prefix`, while `vg replay` runs.
fn receive_replayed<T: Example>(topic: &topics::Topic<T>, prefix: &str, file: &Path) -> u64 {
    let bus = Bus::open(prefix, "table-test").expect("bus");
    let sub: Subscriber<T> = bus.subscriber(topic).expect("subscriber");
    let f = file.to_str().expect("utf-8");
    let mut replay = Proc::start("vg", &["replay", f, "--prefix", prefix, "--json"]);
    let deadline = Instant::now() + WAIT;
    loop {
        let ended = !replay.running();
        if let Some(s) = sub
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
        {
            let (status, _, err) = replay.wait_output(WAIT);
            assert!(status.success(), "{}: vg replay: {err}", topic.name);
            return vg_interfaces::messages::Message::header(&*s).seq;
        }
        if ended || Instant::now() >= deadline {
            let (status, out, err) = replay.wait_output(WAIT);
            panic!("{}: nothing replayed ({status}: {out} {err})", topic.name);
        }
    }
}

#[test]
fn every_topic_round_trips_through_list_echo_record_and_replay() {
    let dir = std::env::temp_dir().join(unique_prefix("table"));
    std::fs::create_dir_all(&dir).expect("dir");
    for row in TABLE {
        let name = row.name;
        let prefix = unique_prefix("table");
        let file = dir.join(format!("{}.mcap", name.replace('/', "-")));
        let f = file.to_str().expect("utf-8");
        let recorder = Proc::start("vg", &["record", f, "--topics", name, "--prefix", &prefix]);
        let echo = std::cell::RefCell::new(Proc::start(
            "vg",
            &["topic", "echo", name, "--prefix", &prefix, "--count", "1"],
        ));
        let mut listed = false;
        let mut done = || {
            if !listed {
                let (status, out, err) = run(
                    "vg",
                    &["topic", "list", "--prefix", &prefix, "--json"],
                    WAIT,
                );
                assert!(status.success(), "{err}");
                let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
                listed = v["topics"]
                    .as_array()
                    .expect("topics")
                    .iter()
                    .any(|r| r["topic"] == name && r["publishers"].as_u64() >= Some(1));
            }
            let echoed = !echo.borrow_mut().running();
            let recording = recorder.stderr_so_far().contains("vg record: recording");
            listed && echoed && recording
        };
        with_topic!(
            name,
            |t| publish_until(t, &prefix, &mut done),
            panic!("{name} not visitable")
        );
        let (status, out, err) = echo.into_inner().wait_output(WAIT);
        assert!(status.success(), "{name}: vg topic echo: {err}");
        assert!(
            out.starts_with(&format!("{name} seq {SEQ} ")),
            "{name}: echo printed {out:?}"
        );
        recorder.signal(Signal::SIGINT);
        let (status, _, err) = recorder.wait_output(WAIT);
        assert!(status.success(), "{name}: vg record: {err}");
        let rec = Recording::read(&file).expect("the recording reads");
        assert_eq!(rec.topics, [name]);
        assert!(
            rec.samples.iter().any(|(_, _, p)| p.header().seq == SEQ),
            "{name}: {} samples recorded, none of seq {SEQ}",
            rec.samples.len()
        );
        let replayed = unique_prefix("table-replay");
        let seq = with_topic!(
            name,
            |t| receive_replayed(t, &replayed, &file),
            panic!("{name} not visitable")
        );
        assert_eq!(seq, SEQ, "{name}: the replayed sample");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
