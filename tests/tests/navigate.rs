//! `vg navigate` against a running deployment (`vg launch`, lockstep): refused while the
//! graph is still being explored, then to a node, a place named with `vg graph label`
//! a camera picture and a ring view, from wherever the robot stands — it recognises its start first; bad
//! goals exit 2 with one line and nothing moves; a view like no node's exits 1.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use vg_graph::place::{Place, recognise};
use vg_graph::{LearnerConfig, Strategy, ViewGraph};
use vg_node::bus::services;
use vg_tests::{Proc, quick_calibration, run, unique_prefix};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn explored(out: &Path) -> bool {
    std::fs::read_to_string(out.join("exploring.json"))
        .is_ok_and(|t| t.contains("\"explored\":true"))
}

fn navigate(prefix: &str, out: Option<&Path>, goal: &[&str]) -> (i32, String, String) {
    let mut args = vec!["navigate", "--prefix", prefix, "--timeout", "120"];
    if let Some(out) = out {
        args.extend(["--dir", s(out)]);
    }
    args.extend_from_slice(goal);
    let (status, stdout, stderr) = run("vg", &args, Duration::from_secs(180));
    (status.code().unwrap_or(-1), stdout, stderr)
}

fn ring_file(dir: &Path, name: &str, ring: &[f32]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string(ring).expect("json")).expect("ring file");
    path
}

#[test]
fn navigate_goes_to_nodes_names_and_views_and_refuses_bad_goals() {
    let prefix = unique_prefix("navigate");
    let dir = std::env::temp_dir().join(&prefix);
    let out = dir.join("out");
    let calibration = quick_calibration(&dir);
    let start = |prefix: &str, out: &Path, duration: &str| {
        Proc::start(
            "vg",
            &[
                "launch",
                "launch/sim.toml",
                "--duration",
                duration,
                "--calibration",
                s(&calibration),
                "--prefix",
                prefix,
                "--out",
                s(out),
            ],
        )
    };
    // A deployment that explores until stopped refuses, with the reason (exit 1).
    let forever = format!("{prefix}-forever");
    let exploring = start(&forever, &dir.join("forever"), "inf");
    let (code, _, stderr) = navigate(&forever, None, &["--to", "0"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("exploring"), "{stderr}");
    exploring.signal(Signal::SIGINT);
    let (status, _, stderr) = exploring.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");

    let launch = start(&prefix, &out, "600");
    let deadline = Instant::now() + Duration::from_secs(300);
    while !explored(&out) {
        assert!(Instant::now() < deadline, "exploration never ended");
        std::thread::sleep(Duration::from_millis(200));
    }
    let graph = ViewGraph::read_committed(&out.join("graph.bin"), &out.join("graph.journal"), 72)
        .expect("the deployment's graph");
    assert!(graph.node_count() >= 5, "{} nodes", graph.node_count());

    // Bad goals: exit 2, one line, before anything is sent.
    let missing = graph.node_count().to_string();
    for goal in [
        vec!["--to", missing.as_str()],
        vec!["--to", "nowhere"],
        vec!["--to-ring", s(&ring_file(&dir, "short.json", &[0.5; 10]))],
    ] {
        let (code, _, stderr) = navigate(&prefix, Some(&out), &goal);
        assert_eq!(code, 2, "{goal:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{goal:?}: {stderr}");
    }
    let notfile = dir.join("not-json.json");
    std::fs::write(&notfile, "a ring, honest").expect("file");
    assert_eq!(
        navigate(&prefix, Some(&out), &["--to-ring", s(&notfile)]).0,
        2
    );

    // A place named, then gone to: the last node, the one the robot explored last.
    let dock = graph.node_count() as u64 - 1;
    let (status, stdout, stderr) = run(
        "vg",
        &["graph", "label", s(&out), &dock.to_string(), "dock"],
        Duration::from_secs(30),
    );
    assert!(status.success(), "{stderr}");
    assert!(stdout.contains(&format!("dock is node {dock}")), "{stdout}");
    let (code, stdout, stderr) = navigate(&prefix, Some(&out), &["--to", "dock"]);
    assert_eq!(code, 0, "{stdout}{stderr}");
    assert!(stdout.contains("recognised: at node"), "{stdout}");
    assert!(
        stdout.contains(&format!("arrived at node {dock}")),
        "{stdout}"
    );

    // A view: node 0's snapshot, turned, resolves to node 0 — the route goes there (or
    // says why it gave up on node 0).
    let turned: Vec<f32> = vg_vision::view::rotate(&graph.node(0).expect("node 0").ring, 17);
    let ring = ring_file(&dir, "node0.json", &turned);
    let (code, stdout, stderr) = navigate(&prefix, Some(&out), &["--to-ring", s(&ring)]);
    assert!(code == 0 || code == 1, "{code}: {stdout}{stderr}");
    assert!(
        stdout.contains("arrived at node 0") || stderr.contains("gave up on node 0"),
        "{stdout}{stderr}"
    );

    // A picture: the bare camera frame rendered at node 1's recorded pose, unwarped as
    // launch/sim.toml's vg-unwarp does, resolves to a node recorded within 0.5 t_d of
    // that pose (issue 17's rule for a correct recognition).
    let at = graph
        .node(1)
        .and_then(|n| n.pose)
        .expect("node 1's recorded pose");
    let png = dir.join("node1.png");
    let pose = format!("{},{},{}", at[0], at[1], at[2].to_degrees());
    let (status, _, stderr) = run(
        "vg",
        &["world", "render", "--at", &pose, "--camera-png", s(&png)],
        Duration::from_secs(30),
    );
    assert!(status.success(), "{stderr}");
    let (code, stdout, stderr) = navigate(&prefix, Some(&out), &["--to-image", s(&png)]);
    assert!(code == 0 || code == 1, "{code}: {stdout}{stderr}");
    let said = format!("{stdout}{stderr}");
    let target: u64 = ["arrived at node ", "gave up on node "]
        .iter()
        .find_map(|p| said.split(p).nth(1))
        .and_then(|rest| rest.split(':').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no target in {said}"));
    let p = graph
        .node(target)
        .and_then(|n| n.pose)
        .expect("target's pose");
    let off = (p[0] - at[0]).hypot(p[1] - at[1]);
    let t_d = vg_graph::calibration::Calibration::load(&calibration)
        .expect("calibration")
        .t_d_m;
    assert!(
        off <= 0.5 * t_d,
        "node {target} is {off:.3} m from node 1: {said}"
    );
    // A file that is not an image: exit 2, one line.
    let (code, _, stderr) = navigate(&prefix, Some(&out), &["--to-image", s(&notfile)]);
    assert_eq!(code, 2, "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("not a PNG"), "{stderr}");

    // A view like nothing the graph holds (the library says so too): exit 1, and no
    // request goes out.
    let config = LearnerConfig::new(
        3.9,
        0.0707,
        Strategy::parse("default").expect("strategy"),
        0,
    );
    let blank = vec![0.0f32; 72];
    assert_eq!(
        recognise(&graph, &blank, &config).expect("recognise").place,
        Place::NotRecognised
    );
    let (code, _, stderr) = navigate(
        &prefix,
        Some(&out),
        &["--to-ring", s(&ring_file(&dir, "blank.json", &blank))],
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("not recognised"), "{stderr}");

    launch.signal(Signal::SIGINT);
    let (status, _, stderr) = launch.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    assert!(services(&prefix).expect("list").is_empty());
    // vg launch leaves a run.json beside its graph, as vg run does.
    assert!(out.join("run.json").exists(), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
