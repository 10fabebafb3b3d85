//! The multi-process runtime with the real binaries: `vg launch` checks launch files
//! before anything starts and shuts a deployment down without leaving processes or
//! shared memory; `vg run` learns the graph `vg explore` learns, byte for byte; a
//! process killed with SIGKILL during `vg run` is restarted and the run completes with
//! every node and link committed before the kill; in realtime the wheels stop within
//! 250 ms of the graph process dying.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use vg_graph::ViewGraph;
use vg_interfaces::messages::TrialKind;
use vg_interfaces::{monotonic_ns, topics};
use vg_node::bus::{Bus, services};
use vg_tests::{Proc, alive, launch, run, topic_echo, unique_prefix, workspace};

fn temp(prefix: &str) -> PathBuf {
    let d = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&d).expect("temp folder");
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The launch file shipped, with `edit` applied to its text.
fn launch_file(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(workspace().join("launch/sim.toml")).expect("sim.toml");
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).expect("write launch file");
    path
}

#[test]
fn bad_launch_files_exit_2_before_anything_starts() {
    let prefix = unique_prefix("badlaunch");
    let dir = temp(&prefix);
    let cases = [
        (
            "unknown-key.toml",
            Box::new(|t: String| t.replace("rate_hz = 30", "rate_hz = 30\ncolour = \"red\""))
                as Box<dyn Fn(String) -> String>,
            "colour",
        ),
        (
            "no-exec.toml",
            Box::new(|t: String| t.replace("\"vg-unwarp\"", "\"vg-unwrap\"")),
            "vg-unwrap",
        ),
        (
            // A syntax error is placed as compilers place theirs: file:line:column.
            "unclosed.toml",
            Box::new(|t: String| t.replace("rate_hz = 30", "rate_hz = [30")),
            "unclosed.toml:",
        ),
        (
            "twice.toml",
            Box::new(|t: String| t.replace("name = \"homing\"", "name = \"unwarp\"")),
            "two processes are named \"unwarp\"",
        ),
    ];
    for (name, edit, says) in cases {
        let file = launch_file(&dir, name, edit);

        let out = dir.join(format!("{name}.out"));
        let started = Instant::now();
        let (status, stdout, stderr) = run(
            "vg",
            &["launch", s(&file), "--prefix", &prefix, "--out", s(&out)],
            Duration::from_secs(30),
        );
        assert_eq!(status.code(), Some(2), "{name}: {stderr}");
        assert!(stdout.is_empty(), "{name}: {stdout}");
        assert_eq!(stderr.lines().count(), 1, "{name}: one line: {stderr}");
        assert!(stderr.contains(says), "{name}: {stderr}");
        if name == "unclosed.toml" {
            // …:line:column: message, both numbers.
            let at: Vec<&str> = stderr
                .split("unclosed.toml:")
                .nth(1)
                .map(|r| r.splitn(3, ':').collect())
                .unwrap_or_default();
            assert!(
                at.len() == 3 && at[..2].iter().all(|n| n.parse::<usize>().is_ok()),
                "{stderr}"
            );
        }
        assert!(stderr.contains(name), "{name}: names the file: {stderr}");
        assert!(!out.exists(), "{name}: nothing was created");
        assert!(
            services(&prefix).expect("list").is_empty(),
            "{name}: nothing joined the bus"
        );
        assert!(started.elapsed() < Duration::from_secs(20));
    }
    // vg run reads the same file the same way.
    let file = dir.join("no-exec.toml");
    let (status, _, stderr) = run(
        "vg",
        &[
            "run",
            "--launch",
            s(&file),
            "--prefix",
            &prefix,
            "--out",
            s(&dir.join("run")),
        ],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("vg-unwrap"), "{stderr}");
}

/// Waits until a sample of sim/pose with seq ≥ `seq` arrives on `prefix`.
fn wait_for_frame(prefix: &str, seq: u64, timeout: Duration) -> u64 {
    let bus = Bus::open(prefix, "test-watch").expect("bus");
    let poses = bus
        .subscriber(&topics::SIM_POSE)
        .expect("the pose subscriber");
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(p) = poses
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
            && p.header.seq >= seq
        {
            return p.header.seq;
        }
    }
    panic!("no frame {seq} on {prefix} within {timeout:?}");
}

#[test]
fn launch_stops_everything_on_ctrl_c_and_leaves_nothing_behind() {
    let prefix = unique_prefix("launchstop");
    let out = temp(&prefix);
    let launch = Proc::start(
        "vg",
        &[
            "launch",
            "launch/sim.toml",
            "--prefix",
            &prefix,
            "--out",
            s(&out),
        ],
    );
    wait_for_frame(&prefix, 50, Duration::from_secs(60));
    let children = launch.children();
    let names: Vec<&str> = children.iter().map(|c| c.1.as_str()).collect();
    for exe in ["vg-driver-sim", "vg-unwarp", "vg-homing", "vg-graph"] {
        assert!(names.contains(&exe), "{exe} among {names:?}");
    }
    assert!(!services(&prefix).expect("list").is_empty());
    // A second deployment asking for the prefix this one holds is refused before it
    // starts anything: one line naming the prefix, exit 2.
    let (status, _, stderr) = run(
        "vg",
        &[
            "launch",
            "launch/sim.toml",
            "--prefix",
            &prefix,
            "--out",
            s(&out.join("second")),
        ],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains(&prefix) && stderr.contains("running deployment"),
        "{stderr}"
    );
    launch.signal(Signal::SIGINT);
    let (status, _, stderr) = launch.wait_output(Duration::from_secs(20));
    assert!(status.success(), "{status:?}: {stderr}");
    for (pid, name) in &children {
        assert!(!alive(*pid), "{name} ({pid}) outlived vg launch");
    }
    let left = services(&prefix).expect("list");
    assert!(left.is_empty(), "services left behind: {left:?}");
    // The graph process saved what it had learnt on the way out.
    assert!(out.join("graph.bin").exists());
}

/// Two deployments never write one output folder: a second `vg launch` (or `vg run`,
/// or `vg explore`) into the folder of a running one is refused with one line naming
/// its holder, before it starts anything or touches a file there.
#[test]
fn a_second_deployment_into_a_folder_in_use_is_refused() {
    let user = unique_prefix("outuser");
    let out = temp(&user).join("shared");
    let first = format!("vg-{user}");
    let mut a = Proc::start_env(
        "vg",
        &["launch", "launch/sim.toml", "--out", s(&out)],
        &[("USER", user.as_str())],
    );
    wait_for_frame(&first, 20, Duration::from_secs(60));
    // What the running deployment has written (its state files; a file being replaced
    // is for a moment only its `.tmp`, which counts as the file: formats.md).
    let listing = |dir: &Path| {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .expect("out folder")
            .flatten()
            .map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                name.strip_suffix(".tmp")
                    .map_or(name.clone(), str::to_owned)
            })
            .collect();
        names.sort();
        names.dedup();
        names
    };
    let before = listing(&out);
    // The deployments, and the harness, which holds its folder too; each on a prefix
    // of its own, so that what it might start is seen.
    for cmd in [&["launch"][..], &["run", "--launch"], &["explore"]] {
        let other = format!("{user}-{}", cmd[0]);
        let mut args = cmd.to_vec();
        if cmd[0] == "explore" {
            args.extend(["--duration", "5", "--out", s(&out)]);
        } else {
            args.extend(["launch/sim.toml", "--out", s(&out), "--prefix", &other]);
        }
        let (status, _, stderr) = run("vg", &args, Duration::from_secs(30));
        let cmd = cmd[0];
        assert_eq!(status.code(), Some(2), "vg {cmd}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "vg {cmd}: {stderr}");
        assert!(
            stderr.contains(&format!(
                "a running deployment writes there (pid {})",
                a.pid()
            )),
            "vg {cmd}: {stderr}"
        );
        assert!(
            services(&other).expect("list").is_empty(),
            "{other} started"
        );
    }
    assert!(a.running(), "{}", a.stderr_so_far());
    let after = listing(&out);
    assert!(
        before.iter().all(|n| after.contains(n)),
        "files of the running deployment removed: {before:?} then {after:?}"
    );
    a.signal(Signal::SIGINT);
    let (status, _, stderr) = a.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    // Let go with the deployment: the folder takes the next one.
    let after = format!("{user}-after");
    let b = Proc::start(
        "vg",
        &[
            "launch",
            "launch/sim.toml",
            "--out",
            s(&out),
            "--prefix",
            &after,
        ],
    );
    wait_for_frame(&after, 20, Duration::from_secs(60));
    b.signal(Signal::SIGINT);
    let (status, _, stderr) = b.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
}

/// Without --prefix, a second `vg launch` finds the default prefix taken and takes the
/// next free one, saying which; the two deployments never share a topic, and `vg ps`
/// lists both. (The default
/// is `vg-$USER`: the test gives each launch a `USER` of its own.)
#[test]
fn a_second_launch_without_a_prefix_takes_a_fresh_one() {
    let user = unique_prefix("user");
    let out = temp(&user);
    let start = |name: &str| {
        Proc::start_env(
            "vg",
            &["launch", "launch/sim.toml", "--out", s(&out.join(name))],
            &[("USER", user.as_str())],
        )
    };
    let (first, second) = (format!("vg-{user}"), format!("vg-{user}-2"));
    let a = start("a");
    wait_for_frame(&first, 20, Duration::from_secs(60));
    let b = start("b");
    wait_for_frame(&second, 20, Duration::from_secs(60));
    // vg ps lists both, each with its holder's pid and the processes it started.
    let (status, stdout, stderr) = run("vg", &["ps", "--json"], Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    let listed: serde_json::Value = serde_json::from_str(&stdout).expect("vg ps --json");
    for (prefix, holder) in [(&first, &a), (&second, &b)] {
        let d = listed
            .as_array()
            .and_then(|l| l.iter().find(|d| d["prefix"] == prefix.as_str()))
            .unwrap_or_else(|| panic!("{prefix} not in {stdout}"));
        assert_eq!(d["pid"], holder.pid(), "{stdout}");
        let names: Vec<&str> = d["processes"]
            .as_array()
            .expect("processes")
            .iter()
            .filter_map(|m| m["name"].as_str())
            .collect();
        for exe in ["vg-driver-sim", "vg-unwarp", "vg-homing", "vg-graph"] {
            assert!(names.contains(&exe), "{exe} not among {names:?}");
        }
    }
    for p in [&a, &b] {
        p.signal(Signal::SIGINT);
    }
    let (status, _, stderr_b) = b.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr_b}");
    assert!(
        stderr_b.contains(&format!("this one is {second}")),
        "{stderr_b}"
    );
    let (status, _, stderr_a) = a.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr_a}");
    assert!(!stderr_a.contains("in use"), "{stderr_a}");
    for p in [&first, &second] {
        assert!(services(p).expect("list").is_empty(), "{p} left services");
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// The `stage` names of a latency report's `stages`, in order.
fn stage_names(stages: &serde_json::Value) -> Vec<&str> {
    stages
        .as_array()
        .expect("stages")
        .iter()
        .filter_map(|s| s["stage"].as_str())
        .collect()
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn restarts(summary: &serde_json::Value) -> Vec<(String, u64)> {
    summary["processes"]
        .as_array()
        .expect("processes")
        .iter()
        .map(|p| {
            (
                p["name"].as_str().expect("name").to_owned(),
                p["restarts"].as_u64().expect("restarts"),
            )
        })
        .collect()
}

#[test]
fn vg_run_writes_the_graph_vg_explore_writes() {
    let prefix = unique_prefix("runexplore");
    let dir = temp(&prefix);
    let (run_dir, explore_dir) = (dir.join("run"), dir.join("explore"));
    let (status, stdout, stderr) = run(
        "vg",
        &[
            "run",
            "--calibration-segments",
            "40",
            "--duration",
            "150",
            "--seed",
            "3",
            "--trials",
            "5",
            "--prefix",
            &prefix,
            "--out",
            s(&run_dir),
        ],
        Duration::from_secs(300),
    );
    assert!(status.success(), "{stderr}");
    assert!(stdout.contains("link test"), "the table: {stdout}");
    let (status, _, stderr) = run(
        "vg",
        &[
            "explore",
            "--calibration-segments",
            "40",
            "--duration",
            "150",
            "--seed",
            "3",
            "--out",
            s(&explore_dir),
        ],
        Duration::from_secs(300),
    );
    assert!(status.success(), "{stderr}");
    let a = std::fs::read(run_dir.join("graph.bin")).expect("run graph.bin");
    let b = std::fs::read(explore_dir.join("graph.bin")).expect("explore graph.bin");
    assert!(a == b, "vg run and vg explore wrote different graph.bin");
    for f in [
        "graph.png",
        "growth.png",
        "run.json",
        "summary.json",
        "latency.png",
    ] {
        assert!(run_dir.join(f).exists(), "{f}");
    }
    let sum = summary(&run_dir);
    let graph = ViewGraph::load(&run_dir.join("graph.bin"), 72).expect("graph");
    assert_eq!(sum["nodes"].as_u64(), Some(graph.node_count() as u64));
    assert!(graph.node_count() >= 10, "{} nodes", graph.node_count());
    assert_eq!(sum["links"].as_u64(), Some(graph.link_count() as u64));
    // The science's thresholds are checked on `vg explore` (tests/explore.rs); here, that
    // the trials ran through the processes by the same rule.
    assert_eq!(
        sum["link_test"]["tried"].as_u64(),
        Some(2 * graph.link_count() as u64)
    );
    for key in [
        "rate",
        "start_declared_rate",
        "random_rate",
        "median_link_m",
    ] {
        let x = sum["link_test"][key].as_f64().expect(key);
        assert!((0.0..=1.0).contains(&x), "{key}: {sum}");
    }
    assert!(
        sum["link_test"]["start_declared_rate"].as_f64() <= Some(0.02),
        "arrival is not declared before moving: {sum}"
    );
    assert!(sum["longest_stall_s"].as_f64().is_some(), "{sum}");
    assert_eq!(sum["navigation"]["trials"].as_u64(), Some(5));
    // The links the trials gave up are kept beside the graph: each gave its route one
    // replan, and is counted once per route however often that route gave it up.
    let replans = sum["navigation"]["replans"].as_u64().expect("replans");
    match given_up(&run_dir) {
        Some(given_up) => assert!(
            (1..=replans).contains(&given_up.total()),
            "{given_up:?} after {replans} replans"
        ),
        None => assert_eq!(replans, 0, "no given-up.json after {replans} replans"),
    }
    assert!(sum["latency"]["frames"].as_u64().expect("frames") > 1000);
    assert_eq!(
        stage_names(&sum["latency"]["stages"]),
        ["sim", "unwarp", "homing", "graph"]
    );
    assert_eq!(
        restarts(&sum),
        [("sim", 0), ("unwarp", 0), ("homing", 0), ("graph", 0)].map(|(n, r)| (n.to_owned(), r))
    );
    // The report of vg run is a vg explore folder too.
    assert_evaluable(&run_dir);
    assert!(services(&prefix).expect("list").is_empty());
}

/// The links given up that `dir`'s given-up.json keeps, if it has one.
fn given_up(dir: &Path) -> Option<vg_graph::route::GivenUp> {
    let text = std::fs::read_to_string(dir.join("given-up.json")).ok()?;
    Some(vg_graph::route::GivenUp::from_json(&text).expect("given-up.json parses"))
}

/// `vg eval navigation --dir` takes the folder's graph (3 trials).
fn assert_evaluable(dir: &Path) {
    let (status, nav, stderr) = run(
        "vg",
        &[
            "eval",
            "navigation",
            "--dir",
            s(dir),
            "--trials",
            "3",
            "--json",
        ],
        Duration::from_secs(120),
    );
    assert!(status.success(), "{stderr}");
    assert!(nav.contains("success_rate"));
}

/// The pid of `vg`'s child running `exe` (the kernel keeps the first 15 bytes of a
/// command's name).
fn child_pid(vg: &Proc, exe: &str) -> u32 {
    vg.children()
        .into_iter()
        .find(|c| exe.starts_with(&c.1) && c.1.len() >= exe.len().min(15))
        .unwrap_or_else(|| panic!("{exe} is not a child of vg run"))
        .0
}

/// When a kill falls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Frame 1000 of 3000 of exploration (a classifier given).
    Exploring,
    /// Frame 800 of the calibration drive (about 2300 frames for 60 segments).
    Calibrating,
    /// Frame 3300, 300 frames into the link test (a classifier given).
    LinkTest,
    /// As the last of the run's 3 navigation trials is handed to the graph process (the
    /// links the first two gave up, if any, then on file).
    Navigation,
}

/// Waits until the `graph/command` of the `nth` trial of `kind` goes out on `prefix`.
fn wait_for_command(prefix: &str, kind: TrialKind, nth: usize, timeout: Duration) {
    let bus = Bus::open(prefix, "test-commands").expect("bus");
    let commands = bus
        .subscriber(&topics::GRAPH_COMMAND)
        .expect("the command subscriber");
    let mut trials = std::collections::BTreeSet::new();
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(c) = commands
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
            && c.kind == kind as u32
            && trials.insert(c.trial)
            && trials.len() == nth
        {
            return;
        }
    }
    panic!("no {kind:?} command for trial {nth} on {prefix} within {timeout:?}");
}

/// Runs `vg run`, kills `exe` with SIGKILL in `phase`, and checks that the run
/// completes, counts the restart, and keeps every node and link committed before the
/// kill.
fn survive_kill(exe: &str, name: &str, phase: Phase) {
    survive_kill_in("launch/sim.toml", exe, name, phase);
}

/// [`survive_kill`] with the processes of `launch_file`.
fn survive_kill_in(launch_file: &str, exe: &str, name: &str, phase: Phase) {
    let prefix = unique_prefix(&format!("kill-{name}"));
    let dir = temp(&prefix);
    let out = dir.join("run");
    let calibration = vg_tests::quick_calibration(&dir);
    let launch_path = workspace().join(launch_file);
    let mut args = vec![
        "run",
        "--launch",
        s(&launch_path),
        "--duration",
        "300",
        "--trials",
        "3",
    ];
    if phase == Phase::Calibrating {
        args.extend(["--calibration-segments", "60"]);
    } else {
        args.extend(["--calibration", s(&calibration)]);
    }
    args.extend(["--prefix", &prefix, "--out", s(&out)]);
    let vg = Proc::start("vg", &args);
    match phase {
        Phase::Exploring => wait_for_frame(&prefix, 1000, Duration::from_secs(120)),
        Phase::Calibrating => wait_for_frame(&prefix, 800, Duration::from_secs(120)),
        Phase::LinkTest => wait_for_frame(&prefix, 3300, Duration::from_secs(120)),
        Phase::Navigation => {
            wait_for_command(&prefix, TrialKind::Navigate, 3, Duration::from_secs(300));
            0
        }
    };
    let pid = child_pid(&vg, exe);
    // What was committed before the kill: graph.bin and the journal as they are now.
    let snap = dir.join("before");
    std::fs::create_dir_all(&snap).expect("snapshot folder");
    for f in ["graph.bin", "graph.journal", "given-up.json"] {
        if out.join(f).exists() {
            let _ = std::fs::copy(out.join(f), snap.join(f));
        }
    }
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).expect("kill -9");
    let (status, stdout, stderr) = vg.wait_output(Duration::from_secs(600));
    assert!(status.success(), "vg run after kill -9 {exe}: {stderr}");
    assert!(stdout.contains("link test"), "{stdout}");
    assert!(
        stderr.contains(&format!("[launch] {name} (pid {pid}) killed by SIGKILL")),
        "{stderr}"
    );
    // The robot's drivers keep a state file: a restarted one goes on where it was.
    if ["vg-driver-sim", "vg-khepera-emu"].contains(&exe) {
        assert!(
            stderr.contains(&format!("{exe}: restarted: going on from frame")),
            "{stderr}"
        );
    }
    let sum = summary(&out);
    for (n, r) in restarts(&sum) {
        let expected = u64::from(n == name);
        assert_eq!(r, expected, "{n} restarted {r} times: {stderr}");
    }
    let before = ViewGraph::resume(&snap.join("graph.bin"), &snap.join("graph.journal"), 72)
        .expect("the snapshot reads");
    let after = ViewGraph::load(&out.join("graph.bin"), 72).expect("the final graph");
    if phase == Phase::Calibrating {
        assert_eq!(
            before.node_count(),
            0,
            "the kill came after the calibration"
        );
    } else {
        assert!(before.node_count() > 0, "the kill came before any node");
    }
    for n in before.nodes() {
        let m = after
            .node(n.id)
            .unwrap_or_else(|| panic!("node {} lost", n.id));
        assert_eq!(m.ring, n.ring, "node {} changed", n.id);
    }
    for &(a, b, kind) in before.edges() {
        assert!(after.has(a, b, kind), "{kind:?} {a}–{b} lost");
    }
    assert!(after.node_count() >= before.node_count());
    // Nor are the links trials gave up before the kill.
    let (kept, now) = (
        given_up(&snap).unwrap_or_default(),
        given_up(&out).unwrap_or_default(),
    );
    for (a, b, times) in kept.links() {
        assert!(
            now.times(a, b) >= times,
            "link {a}–{b} given up {times} times, forgotten"
        );
    }
    // A kill among the trials voids the trial it fell in, which is run again.
    if matches!(phase, Phase::LinkTest | Phase::Navigation) {
        let retried = sum["trials_retried"].as_u64().expect("trials_retried");
        assert!(retried >= 1, "no trial was run again: {stderr}");
        assert!(stderr.contains("running it again"), "{stderr}");
    }
    assert_eq!(sum["trials_abandoned"], 0, "{stderr}");
    assert!(services(&prefix).expect("list").is_empty());
}

#[test]
fn vg_run_survives_kill_9_of_the_simulator() {
    survive_kill("vg-driver-sim", "sim", Phase::Exploring);
}

#[test]
fn vg_run_survives_kill_9_of_unwarping() {
    survive_kill("vg-unwarp", "unwarp", Phase::Exploring);
}

#[test]
fn vg_run_survives_kill_9_of_homing() {
    survive_kill("vg-homing", "homing", Phase::Exploring);
}

#[test]
fn vg_run_survives_kill_9_of_the_graph_process() {
    survive_kill("vg-graph", "graph", Phase::Exploring);
}

#[test]
fn vg_run_survives_kill_9_of_the_graph_process_in_the_calibration_drive() {
    survive_kill("vg-graph", "graph", Phase::Calibrating);
}

#[test]
fn vg_run_survives_kill_9_of_the_graph_process_in_the_link_test() {
    survive_kill("vg-graph", "graph", Phase::LinkTest);
}

/// The emulator keeps its robot in a state file: restarted, it goes on from the frame
/// it was killed at, not from the start pose.
#[test]
fn vg_run_survives_kill_9_of_the_khepera_emulator() {
    survive_kill_in(
        "launch/khepera-emu.toml",
        "vg-khepera-emu",
        "khepera-emu",
        Phase::Exploring,
    );
}

#[test]
fn vg_run_survives_kill_9_of_the_serial_driver_in_the_link_test() {
    survive_kill_in(
        "launch/khepera-emu.toml",
        "vg-driver-khepera",
        "khepera",
        Phase::LinkTest,
    );
}

#[test]
fn vg_run_survives_kill_9_of_homing_in_the_link_test() {
    survive_kill("vg-homing", "homing", Phase::LinkTest);
}

/// Restarted among the trials, the graph process plans round the links the trials
/// before the kill gave up (`given-up.json`, checked above).
#[test]
fn vg_run_survives_kill_9_of_the_graph_process_in_navigation() {
    survive_kill("vg-graph", "graph", Phase::Navigation);
}

#[test]
fn vg_run_survives_kill_9_of_the_simulator_in_navigation() {
    survive_kill("vg-driver-sim", "sim", Phase::Navigation);
}

#[test]
fn realtime_wheels_stop_within_250_ms_of_the_graph_dying() {
    let prefix = unique_prefix("deadman");
    let dir = temp(&prefix);
    // The graph is not restarted, so that the stop is not hidden by its return.
    let file = launch_file(&dir, "realtime.toml", |t| {
        let (head, graph) = t.split_at(t.find("name = \"graph\"").expect("graph process"));
        format!(
            "{head}{}",
            graph.replacen("restart = \"on-failure\"", "restart = \"never\"", 1)
        )
    });
    let launch = launch(s(&file), "realtime", &prefix, &dir.join("out"));
    let bus = Bus::open(&prefix, "test-deadman").expect("bus");
    let poses = bus
        .subscriber(&topics::SIM_POSE)
        .expect("the pose subscriber");
    let mut seen = Vec::new();
    let take = |until: Instant, seen: &mut Vec<(u64, [f64; 3])>| {
        while Instant::now() < until {
            if let Some(p) = poses
                .receive_timeout(Duration::from_millis(20))
                .expect("receive")
            {
                seen.push((p.header.capture_ns, [p.x_m, p.y_m, p.heading_rad]));
            }
        }
    };
    // Wait for the deployment (vg launch calibrates first), then let the robot get
    // going (homing and graph start within a second or so).
    let deadline = Instant::now() + Duration::from_secs(180);
    let graph = loop {
        if let Some(c) = launch.children().into_iter().find(|c| c.1 == "vg-graph") {
            break c.0;
        }
        assert!(Instant::now() < deadline, "vg-graph never started");
        take(Instant::now() + Duration::from_millis(200), &mut seen);
    };
    take(Instant::now() + Duration::from_secs(4), &mut seen);
    let moving_since = monotonic_ns() - 1_000_000_000;
    let killed_ns = monotonic_ns();
    kill(Pid::from_raw(graph as i32), Signal::SIGKILL).expect("kill -9");
    take(Instant::now() + Duration::from_millis(1500), &mut seen);
    let before: Vec<[f64; 3]> = seen
        .iter()
        .filter(|(t, _)| *t > moving_since && *t < killed_ns)
        .map(|s| s.1)
        .collect();
    assert!(
        before.len() >= 20,
        "{} frames in the last second",
        before.len()
    );
    assert!(
        before.windows(2).any(|w| w[0] != w[1]),
        "the robot was not moving before the kill"
    );
    // 250 ms after the last command, plus the frame in which the stop falls.
    let stop_ns = killed_ns + 250_000_000 + 40_000_000;
    let after: Vec<[f64; 3]> = seen
        .iter()
        .filter(|(t, _)| *t >= stop_ns)
        .map(|s| s.1)
        .collect();
    assert!(after.len() >= 20, "{} frames after the stop", after.len());
    assert!(
        after.windows(2).all(|w| w[0] == w[1]),
        "the robot moved more than 250 ms after the graph died"
    );
    drop(launch);
}

/// CPU seconds process `pid` has used, summed over its threads, from the scheduler's
/// nanosecond count (`/proc/PID/task/TID/schedstat`), not the 10 ms ticks of `stat`.
fn cpu_s(pid: u32) -> f64 {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return 0.0;
    };
    let ns: u64 = tasks
        .filter_map(|t| t.ok())
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| {
            s.split_whitespace()
                .next()
                .and_then(|f| f.parse::<u64>().ok())
        })
        .sum();
    ns as f64 * 1e-9
}

#[test]
fn realtime_processes_wait_instead_of_polling() {
    let prefix = unique_prefix("idle");
    let dir = temp(&prefix);
    let launch = launch("launch/sim.toml", "realtime", &prefix, &dir);
    wait_for_frame(&prefix, 30, Duration::from_secs(60));
    let mut pids: Vec<(u32, String)> = launch.children();
    pids.push((launch.pid(), "vg".to_owned()));
    let usage = |pids: &[(u32, String)]| -> Vec<(String, f64)> {
        let before: Vec<f64> = pids.iter().map(|p| cpu_s(p.0)).collect();
        std::thread::sleep(Duration::from_secs(3));
        pids.iter()
            .zip(before)
            .map(|(p, b)| (p.1.clone(), (cpu_s(p.0) - b) / 3.0))
            .collect()
    };
    // At 30 frames a second each stage works well under a millisecond per frame (the
    // simulator, the heaviest, ≈ 0.3 ms: 1 % of a core) and sleeps in its WaitSet the
    // rest of the time. A loaded machine may make that work 2–3 × slower (caches,
    // frequency): 25 % leaves a margin of 8 × beyond that, and still fails a process
    // that polls (100 %).
    for (name, share) in usage(&pids) {
        assert!(
            share < 0.25,
            "{name} used {:.0} % of a core at 30 Hz",
            100.0 * share
        );
    }
    // Paused, nothing arrives: every process must be asleep. 3 % of 3 s is 90 ms of
    // CPU: the diagnostics, a supervisor's 100 ms wait and the lockstep resend cost a
    // few ms; a polling loop costs all of it.
    let bus = Bus::open(&prefix, "test-idle").expect("bus");
    let control = bus.control_client().expect("the control client");
    let paused = control
        .request(
            vg_interfaces::messages::SimControlRequest::simple(
                vg_interfaces::messages::SimCommand::Pause,
            ),
            Duration::from_secs(5),
        )
        .expect("pause");
    assert_eq!(paused.paused, 1);
    for (name, share) in usage(&pids) {
        assert!(
            share < 0.03,
            "{name} used {:.1} % of a core while idle",
            100.0 * share
        );
    }
}

#[test]
fn topic_list_hz_echo_and_trace_see_the_running_loop() {
    let prefix = unique_prefix("intro");
    let dir = temp(&prefix);
    let _launch = launch("launch/sim.toml", "realtime", &prefix, &dir);
    wait_for_frame(&prefix, 10, Duration::from_secs(60));
    // launch/sim.toml holds a CPU latency request of 0 µs while it runs
    // (`cpu_latency_us`): where this test may open the kernel's device, as the
    // supervisor may, the kernel keeps 0.
    if vg_node::idle::CpuLatency::open().is_ok() {
        assert_eq!(vg_node::idle::CpuLatency::current_us().ok(), Some(0));
    }
    let t = Duration::from_secs(60);
    let (status, out, err) = run("vg", &["topic", "list", "--prefix", &prefix, "--json"], t);
    assert!(status.success(), "{err}");
    let list: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let rows = list["topics"].as_array().expect("topics");
    let row = |name: &str| {
        rows.iter()
            .find(|r| r["topic"] == name)
            .unwrap_or_else(|| panic!("{name} missing from {out}"))
    };
    assert_eq!(row(topics::CAMERA_FRAME.name)["publishers"], 1);
    assert_eq!(
        row(topics::VISION_RING.name)["subscribers"],
        2,
        "homing and graph"
    );
    assert_eq!(row(topics::ROBOT_MOTION.name)["publishers"], 1);
    assert!(err.is_empty(), "nothing on stderr: {err}");

    let (status, out, err) = run(
        "vg",
        &[
            "topic",
            "hz",
            topics::CAMERA_FRAME.name,
            "--prefix",
            &prefix,
            "--seconds",
            "2",
            "--json",
        ],
        t,
    );
    assert!(status.success(), "{err}");
    let hz: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let rate = hz["hz"].as_f64().expect("hz");
    assert!((20.0..40.0).contains(&rate), "camera at {rate} Hz");

    let (status, out, err) = topic_echo(&prefix, topics::SIM_POSE.name, &["--count", "3"], t);
    assert!(status.success(), "{err}");
    assert_eq!(out.lines().count(), 3, "{out}");
    assert!(
        out.lines().all(
            |l| l.starts_with(&format!("{} seq ", topics::SIM_POSE.name)) && l.contains(" x ")
        )
    );

    // Each service counts what it answered, once a second, on the diagnostics topic.
    let (status, out, err) = topic_echo(&prefix, topics::DIAGNOSTICS.name, &["--seconds", "3"], t);
    assert!(status.success(), "{err}");
    for stage in ["unwarp", "homing", "graph"] {
        let line = out
            .lines()
            .find(|l| l.contains(&format!(": {stage}: ")))
            .unwrap_or_else(|| panic!("no counters of {stage} in {out}"));
        let frames: u64 = line
            .split(&format!("{stage}: "))
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no frame count in {line}"));
        assert!(frames > 0, "{line}");
        assert!(line.contains(" 0 rejected, "), "{line}");
    }

    let png = dir.join("trace.png");
    let perfetto = dir.join("trace.json");
    let (status, out, err) = run(
        "vg",
        &[
            "trace",
            "--prefix",
            &prefix,
            "--seconds",
            "2",
            "--json",
            "--png",
            s(&png),
            "--perfetto",
            s(&perfetto),
        ],
        t,
    );
    assert!(status.success(), "{err}");
    let tr: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert!(tr["frames"].as_u64().expect("frames") >= 30, "{out}");
    assert_eq!(
        stage_names(&tr["stages"]),
        ["sim", "unwarp", "homing", "graph"]
    );
    for key in ["p50_us", "p99_us", "max_us"] {
        assert!(tr["end_to_end"][key].as_f64().expect(key) > 0.0);
    }
    // Each stage's CPU time per frame: measured (some frame costs a µs or more) and a
    // part of its compute time (one thread; the clocks' 1 ms of slack).
    for st in tr["stages"].as_array().expect("stages") {
        let cpu = st["cpu"]["p50_us"].as_f64().expect("cpu");
        let compute = st["compute"]["p50_us"].as_f64().expect("compute");
        assert!(st["cpu"]["max_us"].as_f64().expect("cpu max") > 0.0, "{st}");
        assert!(cpu <= compute + 1000.0, "{st}");
    }
    let share = tr["transport_share"].as_f64().expect("transport_share");
    assert!((0.0..=1.0).contains(&share) && share > 0.0, "{share}");
    let typical = tr["transport_p50_share"]
        .as_f64()
        .expect("transport_p50_share");
    assert!((0.0..=1.0).contains(&typical) && typical > 0.0, "{typical}");
    // launch/sim.toml spins in realtime (spin_us): what it costs is reported per stage,
    // and never more than a quarter of a core (the window's bound), a part of the CPU
    // time the process used.
    for c in tr["counters"].as_array().expect("counters") {
        let cpu = c["cpu_share"].as_f64().expect("cpu_share");
        let spin = c["spin_share"].as_f64().expect("spin_share");
        assert!((0.0..=0.25).contains(&spin) && spin <= cpu + 0.01, "{c}");
    }
    // Frames homing to a new goal and to a held one: classes of the frames heard.
    let classed: u64 = ["new_goal", "held_goal"]
        .iter()
        .map(|c| {
            tr["goal_change"][c]["frames"]
                .as_u64()
                .expect("class frames")
        })
        .sum();
    assert!(classed <= tr["frames"].as_u64().expect("frames"), "{out}");
    // The same classes in the flat form, frame for frame.
    for (flat, class) in [("new_goal", "new_goal"), ("goal_active", "held_goal")] {
        assert_eq!(
            tr["homing"][flat]["frames"], tr["goal_change"][class]["frames"],
            "{out}"
        );
    }
    assert!(png.exists());
    // The Chrome trace: each frame's slices run from the sim's compute to the graph's,
    // back to back, one frame per motion sample the trace heard.
    let chrome: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&perfetto).expect("trace file"))
            .expect("Chrome trace JSON");
    let mut by_frame: std::collections::BTreeMap<u64, Vec<(f64, f64, String)>> = Default::default();
    for e in chrome["traceEvents"].as_array().expect("events") {
        if e["ph"] == "X" {
            by_frame
                .entry(e["args"]["seq"].as_u64().expect("seq"))
                .or_default()
                .push((
                    e["ts"].as_f64().expect("ts"),
                    e["dur"].as_f64().expect("dur"),
                    e["name"].as_str().expect("name").to_owned(),
                ));
        }
    }
    assert_eq!(
        by_frame.len() as u64,
        tr["frames"].as_u64().expect("frames")
    );
    for (seq, mut slices) in by_frame {
        slices.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(slices[0].2, "compute sim", "frame {seq}");
        assert_eq!(slices[slices.len() - 1].2, "compute graph", "frame {seq}");
        for w in slices.windows(2) {
            assert!((w[0].0 + w[0].1 - w[1].0).abs() < 1.0, "frame {seq}: {w:?}");
        }
    }

    let wrong = format!("{}s", topics::CAMERA_FRAME.name);
    let (status, _, err) = run("vg", &["topic", "echo", &wrong, "--prefix", &prefix], t);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("unknown topic {wrong:?}")), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");

    // iceoryx2's own tool sees the same services, where it is installed
    // (`cargo install iceoryx2-cli`).
    if let Ok(o) = std::process::Command::new("iox2")
        .args(["service", "list"])
        .output()
    {
        let text = String::from_utf8_lossy(&o.stdout);
        for r in rows {
            let service = r["service"].as_str().expect("service");
            assert!(
                text.contains(service),
                "iox2 does not list {service}: {text}"
            );
        }
    } else {
        eprintln!("iox2 is not installed: `cargo install iceoryx2-cli` to check it too");
    }
}

/// Starts a short `vg run` (lockstep, `duration_s` of exploration, a quick calibration
/// given, `trials` navigation trials) on a fresh prefix named after `tag`; the process,
/// the prefix and the run's --out folder.
fn short_run(tag: &str, duration_s: u32, trials: usize) -> (Proc, String, PathBuf) {
    let prefix = unique_prefix(tag);
    let dir = temp(&prefix);
    let out = dir.join("run");
    let calibration = vg_tests::quick_calibration(&dir);
    let (duration, trials) = (duration_s.to_string(), trials.to_string());
    let vg = Proc::start(
        "vg",
        &[
            "run",
            "--duration",
            &duration,
            "--trials",
            &trials,
            "--calibration",
            s(&calibration),
            "--prefix",
            &prefix,
            "--out",
            s(&out),
        ],
    );
    (vg, prefix, out)
}

/// Ctrl-C or SIGTERM to `vg run` after exploration (in the link test): a clean shutdown,
/// the exit status a shell gives a process the signal ended (130, 143), and a run.json
/// beside the graph so that `vg eval navigation --dir` takes the graph learnt so far.
#[test]
fn an_interrupted_run_exits_130_or_143_and_keeps_an_evaluable_graph() {
    for (signal, code) in [(Signal::SIGINT, 130), (Signal::SIGTERM, 143)] {
        let (vg, prefix, out) = short_run(&format!("interrupt-{code}"), 300, 3);
        wait_for_frame(&prefix, 3300, Duration::from_secs(120));
        vg.signal(signal);
        let (status, _, stderr) = vg.wait_output(Duration::from_secs(60));
        assert_eq!(status.code(), Some(code), "{signal:?}: {stderr}");
        assert!(out.join("run.json").exists(), "{signal:?}: {stderr}");
        assert!(services(&prefix).expect("list").is_empty());
        assert_evaluable(&out);
        if let Some(dir) = out.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// SIGSTOP then SIGCONT (Ctrl-Z and `fg`, a debugger, `vg chaos`) wakes every blocking
/// wait with EINTR — epoll and sleeps are never restarted after a stop — and must not
/// read as a request to stop: every process, and `vg launch` itself, goes on.
#[test]
fn a_stopped_and_continued_process_goes_on() {
    let prefix = unique_prefix("stopcont");
    let dir = temp(&prefix);
    let launch = launch("launch/sim.toml", "lockstep", &prefix, &dir);
    wait_for_frame(&prefix, 20, Duration::from_secs(60));
    let mut pids: Vec<(u32, String)> = launch.children();
    pids.push((launch.pid(), "vg".to_owned()));
    for (pid, name) in &pids {
        let p = Pid::from_raw(*pid as i32);
        kill(p, Signal::SIGSTOP).expect("SIGSTOP");
        std::thread::sleep(Duration::from_millis(300));
        kill(p, Signal::SIGCONT).expect("SIGCONT");
        std::thread::sleep(Duration::from_millis(300));
        assert!(alive(*pid), "{name} ended after SIGSTOP and SIGCONT");
    }
    let seen = wait_for_frame(&prefix, 0, Duration::from_secs(10));
    wait_for_frame(&prefix, seen + 20, Duration::from_secs(60));
    for (pid, name) in &pids {
        assert!(alive(*pid), "{name} ended");
    }
    assert_eq!(launch.children().len(), pids.len() - 1, "nothing restarted");
}

/// `vg run` (lockstep, a calibration given) with `exe` killed at frame 1000 of
/// exploration, or not at all; graph.bin's bytes.
fn graph_after_kill(exe: Option<&str>) -> Vec<u8> {
    let (vg, prefix, out) = short_run(&format!("same-{}", exe.unwrap_or("none")), 300, 1);
    if let Some(exe) = exe {
        wait_for_frame(&prefix, 1000, Duration::from_secs(120));
        let pid = child_pid(&vg, exe);
        kill(Pid::from_raw(pid as i32), Signal::SIGKILL).expect("kill -9");
    }
    let (status, _, stderr) = vg.wait_output(Duration::from_secs(600));
    assert!(status.success(), "{stderr}");
    if let Some(exe) = exe {
        assert!(stderr.contains("killed by SIGKILL"), "{exe}: {stderr}");
    }
    if exe == Some("vg-graph") {
        assert!(
            stderr.contains("vg-graph: restarted: going on from frame"),
            "the learner's state was not taken up: {stderr}"
        );
    }
    std::fs::read(out.join("graph.bin")).expect("graph.bin")
}

/// The stages that keep state (the simulator its robot, the unwarper its temporal
/// filter, the graph process its learner) save it and go on from it, and homing holds
/// none across frames: killed during exploration, the run learns the graph the
/// uninterrupted run learns, byte for byte.
#[test]
fn a_stage_killed_in_exploration_leaves_the_graph_unchanged() {
    let clean = graph_after_kill(None);
    for exe in ["vg-graph", "vg-driver-sim", "vg-unwarp", "vg-homing"] {
        assert!(
            graph_after_kill(Some(exe)) == clean,
            "kill -9 of {exe} changed graph.bin"
        );
    }
}

/// An exploration too short to give two nodes 3 links apart still ends in a summary,
/// with no navigation trials and a line saying why (it used to exit 2, as if the input
/// were wrong).
#[test]
fn a_run_too_short_to_navigate_ends_with_its_summary() {
    let (vg, _, out) = short_run("tiny", 5, 3);
    let (status, _, stderr) = vg.wait_output(Duration::from_secs(300));
    assert!(status.success(), "{stderr}");
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("summary JSON");
    assert_eq!(summary["navigation"]["trials"], 0, "{text}");
    assert!(stderr.contains("no navigation trials"), "{stderr}");
    assert!(out.join("graph.bin").exists());
}
