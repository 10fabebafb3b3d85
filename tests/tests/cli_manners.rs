//! The command line as a `ros2`/`iox2` user uses it, with the real binaries: `vg topic`
//! against a realtime deployment (`echo` into a closed pipe ends quietly, a SIGTERM
//! loses no printed line, silence is explained, `--once`, `--json` and `--png` do what
//! they say; `list --all`; `pub`), shell completions.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use vg_interfaces::messages::TrialState;
use vg_interfaces::topics;
use vg_tests::{Proc, bin, launch, run, topic_echo, unique_prefix};

fn temp(prefix: &str) -> PathBuf {
    let d = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&d).expect("temp folder");
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Waits until the deployment's camera publishes (`vg topic echo --once` answers).
fn wait_for_camera(prefix: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let (status, out, _) = topic_echo(
            prefix,
            topics::SIM_POSE.name,
            &["--once", "--seconds", "2"],
            Duration::from_secs(20),
        );
        if status.success() && out.lines().count() == 1 {
            return;
        }
    }
    panic!("the deployment on {prefix} never published a pose");
}

#[test]
fn echo_behaves_in_pipes_under_signals_and_in_silence() {
    let t = Duration::from_secs(30);
    // Nothing running: it says what it waits for, then ends at --seconds with nothing.
    let lonely = unique_prefix("echo-lonely");
    let (status, out, err) = topic_echo(&lonely, topics::ROBOT_MOTION.name, &["--seconds", "2"], t);
    assert!(status.success(), "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains(&format!(
            "waiting for a publisher on {lonely}/{}",
            topics::ROBOT_MOTION.name
        )),
        "{err}"
    );

    let prefix = unique_prefix("echo");
    let dir = temp(&prefix);
    let _vg = launch("launch/sim.toml", "realtime", &prefix, &dir.join("out"));
    wait_for_camera(&prefix);

    // vg topic list --all: every deployment on the machine, ours among them.
    let (status, out, err) = run("vg", &["topic", "list", "--all", "--json"], t);
    assert!(status.success(), "{err}");
    let all: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let ours = all["deployments"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["prefix"] == prefix.as_str()))
        .unwrap_or_else(|| panic!("{prefix} not among {out}"));
    assert!(
        ours["topics"]
            .as_array()
            .is_some_and(|t| t.iter().any(|r| r["topic"] == topics::CAMERA_FRAME.name)),
        "{ours}"
    );
    assert!(
        !all["deployments"]
            .as_array()
            .is_some_and(|d| d.iter().any(|d| d["prefix"] == lonely.as_str())),
        "a prefix nothing runs on is no deployment: {out}"
    );

    // Into a pipe its reader closes after two lines: exit 0, no panic.
    let script = format!(
        "{} topic echo {} --prefix {prefix} | head -2; echo \"status ${{PIPESTATUS[0]}}\"",
        bin("vg").display(),
        topics::SIM_POSE.name
    );
    let mut child = Command::new("bash")
        .args(["-c", &script])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("bash");
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(50));
    }
    if matches!(child.try_wait(), Ok(None)) {
        let _ = child.kill();
        panic!("vg topic echo | head -2 did not end in 30 s");
    }
    let o = child.wait_with_output().expect("output");
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    assert_eq!(lines[2], "status 0", "{out} {err}");
    assert!(!err.contains("panicked"), "{err}");

    // Into a file, stopped by SIGTERM: every line it printed is there, whole.
    let file = dir.join("poses.txt");
    let f = std::fs::File::create(&file).expect("file");
    let mut echo = Command::new(bin("vg"))
        .args(["topic", "echo", topics::SIM_POSE.name, "--prefix", &prefix])
        .stdout(f)
        .spawn()
        .expect("vg topic echo");
    std::thread::sleep(Duration::from_secs(3));
    if let Ok(pid) = i32::try_from(echo.id()) {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), Signal::SIGTERM);
    }
    let status = echo.wait().expect("wait");
    assert!(
        status.code().is_some_and(|c| c == 0 || c == 143),
        "{status:?}"
    );
    let text = std::fs::read_to_string(&file).expect("read");
    // 3 s at 30 Hz: well over 30 lines even on a loaded machine.
    assert!(text.lines().count() >= 30, "{} lines", text.lines().count());
    assert!(text.ends_with('\n'), "a line cut short");
    assert!(
        text.lines()
            .all(|l| l.starts_with(&format!("{} seq ", topics::SIM_POSE.name))),
        "{text}"
    );

    // --once --json: one JSON object, the pose's fields and the header's hops by name.
    let (status, out, err) = topic_echo(&prefix, topics::SIM_POSE.name, &["--once", "--json"], t);
    assert!(status.success(), "{err}");
    assert_eq!(out.lines().count(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("JSON");
    assert_eq!(v["topic"], topics::SIM_POSE.name);
    assert!(v["x_m"].is_f64(), "{v}");
    assert_eq!(v["header"]["hops"][0]["stage"], "sim", "{v}");
    assert!(v["header"]["hops"][0]["cpu_us"].is_u64(), "{v}");
    assert!(v["header"]["seq"].is_u64(), "{v}");

    // A ring as JSON carries its samples.
    let (status, out, err) = topic_echo(
        &prefix,
        topics::VISION_RING.name,
        &["--count", "2", "--json"],
        t,
    );
    assert!(status.success(), "{err}");
    for l in out.lines() {
        let v: serde_json::Value = serde_json::from_str(l).expect("JSON");
        let n = v["len"].as_u64().expect("len");
        assert!(n > 0);
        assert_eq!(v["samples"].as_array().map(Vec::len), Some(n as usize));
    }

    // --png saves one camera frame: a PNG of the frame's size.
    let png = dir.join("frame.png");
    let (status, _out, err) =
        topic_echo(&prefix, topics::CAMERA_FRAME.name, &["--png", s(&png)], t);
    assert!(status.success(), "{err}");
    let img = vg_vision::camera_png::read(&png).expect("a PNG vg can read back");
    assert!(img.width > 0 && img.height > 0);
    // --png on another topic is bad input.
    let (status, _out, err) = topic_echo(&prefix, topics::SIM_POSE.name, &["--png", s(&png)], t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("--png saves camera frames"), "{err}");

    // vg topic pub: a trial sent by hand during exploration is refused, and the graph
    // process says so on graph/trial.
    let listener = Proc::start(
        "vg",
        &[
            "topic",
            "echo",
            topics::GRAPH_TRIAL.name,
            "--prefix",
            &prefix,
            "--json",
            "--seconds",
            "10",
        ],
    );
    std::thread::sleep(Duration::from_secs(2));
    let (status, out, err) = run(
        "vg",
        &[
            "topic",
            "pub",
            topics::GRAPH_COMMAND.name,
            r#"{"trial": 4242, "kind": "goto", "target": 0}"#,
            "--prefix",
            &prefix,
            "--json",
        ],
        t,
    );
    assert!(status.success(), "{err}");
    let sent: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(sent["subscribers"], 1, "{out}");
    assert_eq!(sent["sample"]["trial"], 4242);
    let (_, out, _) = listener.wait_output(Duration::from_secs(20));
    let refused = out
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["trial"] == 4242)
        .unwrap_or_else(|| panic!("no report of trial 4242 in {out}"));
    assert_eq!(refused["state"], TrialState::Refused as u32, "{refused}");

    // Bad input: not JSON, an unknown field, a topic that is no command.
    for (topic, sample, wants) in [
        (topics::GRAPH_COMMAND.name, "{kind", "not JSON"),
        (
            topics::GRAPH_COMMAND.name,
            r#"{"target": 1, "speed": 2}"#,
            "unknown field",
        ),
        (
            topics::SIM_POSE.name,
            r#"{"x_m": 1}"#,
            "not a command topic",
        ),
    ] {
        let (status, _, err) = run(
            "vg",
            &["topic", "pub", topic, sample, "--prefix", &prefix],
            t,
        );
        assert_eq!(status.code(), Some(2), "{err}");
        assert!(err.contains(wants), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
}

#[test]
fn completions_load_in_each_shell() {
    let t = Duration::from_secs(30);
    for shell in ["bash", "zsh", "fish"] {
        let (status, out, err) = run("vg", &["completions", shell], t);
        assert!(status.success(), "{shell}: {err}");
        for word in ["navigate", "topic", "prefix"] {
            assert!(out.contains(word), "{shell}: no {word} in the script");
        }
    }
    // bash loads it: `complete -p vg` names the function it installed.
    let script = format!(
        "source <({} completions bash) && complete -p vg",
        bin("vg").display()
    );
    let o = Command::new("bash")
        .args(["-c", &script])
        .output()
        .expect("bash");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("vg"), "{out}");
    // An unknown shell is bad input.
    let (status, _, err) = run("vg", &["completions", "tcsh"], t);
    assert_eq!(status.code(), Some(2), "{err}");
}

/// A `--spin-mode` or `--cpu-latency-us` that `vg launch` does not understand is one
/// line and exit status 2, naming what it takes.
#[test]
fn a_spin_mode_or_cpu_latency_not_understood_is_one_line_and_exit_2() {
    for (flag, value, says) in [
        (
            "--cpu-latency-us",
            "soon",
            "\"soon\": µs (0 or more) or `off`",
        ),
        ("--spin-mode", "fast", "[possible values: yield, idle]"),
    ] {
        let (status, _, err) = run(
            "vg",
            &["launch", "launch/sim.toml", flag, value],
            Duration::from_secs(30),
        );
        assert_eq!(status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
}

/// A real-time priority in a deployment that spins is refused before anything starts
/// (a real-time stage spinning for its input can keep the stage before it off the
/// core); without spinning the same file starts.
#[test]
fn a_priority_and_spinning_are_refused_together() {
    let dir = temp(&unique_prefix("vg-test-prio"));
    let sim = std::fs::read_to_string(vg_tests::workspace().join("launch/sim.toml"))
        .expect("launch/sim.toml");
    let file = dir.join("prio.toml");
    std::fs::write(&file, format!("{sim}priority = 5\n")).expect("launch file");
    let prefix = unique_prefix("vg-test-prio");
    let out = dir.join("out");
    let (status, _, err) = run(
        "vg",
        &[
            "launch",
            s(&file),
            "--clock",
            "realtime",
            "--prefix",
            &prefix,
            "--out",
            s(&out),
        ],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(
        err.contains("process graph has a priority and the deployment spins (spin_us 600)"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!out.join("graph.bin").exists());
}

/// The shipped worlds and launch files are found from any directory, and a missing one
/// is named with where vg looked.
#[test]
fn shipped_files_are_found_from_any_directory() {
    let prefix = unique_prefix("anywhere");
    let elsewhere = temp(&prefix);
    let t = Duration::from_secs(120);
    let png = elsewhere.join("hall.png");
    let (status, _, err) = Proc::start_at(
        "vg",
        &["world", "show", "worlds/hall.toml", "--png", s(&png)],
        &[],
        &elsewhere,
    )
    .wait_output(t);
    assert!(status.success(), "{err}");
    assert!(png.exists());
    // The main job, its launch file and the world its processes read, all shipped.
    let calibration = vg_tests::quick_calibration(&elsewhere);
    let out = elsewhere.join("run");
    let (status, _, err) = Proc::start_at(
        "vg",
        &[
            "run",
            "--duration",
            "20",
            "--trials",
            "1",
            "--calibration",
            s(&calibration),
            "--prefix",
            &prefix,
            "--out",
            s(&out),
        ],
        &[],
        &elsewhere,
    )
    .wait_output(t);
    assert!(status.success(), "{err}");
    assert!(out.join("graph.bin").exists());
    // stderr is no terminal here: the phases come as lines, as vg explore prints its.
    for phase in ["vg run: exploring", "vg run: link test"] {
        assert!(err.contains(phase), "no {phase:?} in {err}");
    }
    // vg graph show draws it; a picture that is no .png, or a folder, is refused.
    let shown = elsewhere.join("shown.png");
    let (status, _, err) = run("vg", &["graph", "show", s(&out), "--png", s(&shown)], t);
    assert!(status.success(), "{err}");
    assert!(err.contains("failed the link test"), "{err}");
    // A summary.json that is not JSON is one line and exit 2; the graph stays.
    let summary = out.join("summary.json");
    let kept = std::fs::read(&summary).expect("summary.json");
    std::fs::write(&summary, b"{ not json").expect("garble");
    let (status, _, err) = run("vg", &["graph", "show", s(&out), "--png", s(&shown)], t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(
        err.contains("summary.json") && err.lines().count() == 1,
        "{err}"
    );
    std::fs::write(&summary, kept).expect("restore");
    let bytes = std::fs::read(&shown).expect("the picture");
    assert!(bytes.starts_with(b"\x89PNG"), "not a PNG");
    for (bad, says) in [
        (elsewhere.join("shown.jpg"), "PNG only"),
        (elsewhere.clone(), "is a folder"),
    ] {
        let (status, _, err) = run("vg", &["graph", "show", s(&out), "--png", s(&bad)], t);
        assert_eq!(status.code(), Some(2), "{err}");
        assert!(err.contains(says) && err.lines().count() == 1, "{err}");
    }
    let (status, _, err) = Proc::start_at(
        "vg",
        &["world", "show", "worlds/nope.toml", "--png", s(&png)],
        &[],
        &elsewhere,
    )
    .wait_output(t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(
        err.contains(&elsewhere.join("worlds/nope.toml").display().to_string())
            && err.contains("worlds/triangles.toml"),
        "{err}"
    );
}

/// Logs go through `tracing`: RUST_LOG reaches the processes `vg launch` starts, the
/// supervisor keeps its `[name]` prefix in text, and `--log-format json` makes every
/// line an object with a `process` field; at debug the graph says, frame by frame, what
/// its answering turn took (`vg_graph::turn`).
#[test]
fn logs_follow_rust_log_and_the_log_format() {
    let prefix = unique_prefix("logs");
    let dir = temp(&prefix);
    let calibration = vg_tests::quick_calibration(&dir);
    let launch = |format: &str, rust_log: &str, tag: &str| {
        let p = format!("{prefix}-{tag}");
        let out = dir.join(tag);
        let vg = Proc::start_env(
            "vg",
            &[
                "launch",
                "launch/sim.toml",
                "--clock",
                "lockstep",
                "--prefix",
                &p,
                "--out",
                s(&out),
                "--calibration",
                s(&calibration),
                "--log-format",
                format,
            ],
            &[("RUST_LOG", rust_log)],
        );
        std::thread::sleep(Duration::from_secs(6));
        vg.signal(Signal::SIGINT);
        // vg launch ends on Ctrl-C: that is how it is stopped.
        let (status, _, err) = vg.wait_output(Duration::from_secs(30));
        assert!(status.success(), "{err}");
        err
    };
    let debug = launch("text", "vg_graph=debug", "debug");
    assert!(
        debug
            .lines()
            .any(|l| l.starts_with("[graph] vg-graph: debug: graph event NodeAdded")),
        "{debug}"
    );
    let quiet = launch("text", "info", "info");
    assert!(!quiet.contains("debug:"), "{quiet}");
    assert!(quiet.lines().any(|l| l.starts_with("[launch] ")), "{quiet}");
    let json = launch("json", "vg_graph=debug", "json");
    let mut processes = std::collections::BTreeSet::new();
    let mut turns = Vec::new();
    for l in json.lines() {
        let v: serde_json::Value =
            serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"));
        processes.insert(v["process"].as_str().expect("process").to_owned());
        assert!(v["message"].is_string(), "{l}");
        if v["target"] == "vg_graph::turn" {
            // The frame's pose, sensors and ring: at most three parts taken with it.
            let field = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("{k}: {l}"));
            assert!(field("parts") <= 3, "{l}");
            let _ = (field("take_us"), field("step_us"));
            turns.push(field("seq"));
        }
    }
    // One event a frame answered, in order, each frame once.
    assert!(turns.len() > 10, "{} turns:\n{json}", turns.len());
    assert!(turns.windows(2).all(|w| w[0] < w[1]), "{turns:?}");
    assert!(
        processes.contains("vg-graph") && processes.contains("vg"),
        "{processes:?}"
    );
}
