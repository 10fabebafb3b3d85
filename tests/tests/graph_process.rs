//! The whole loop as four processes (sim, unwarp, homing, graph) against the same loop
//! stepped in this process by `vg explore`'s harness: after the same frames — the
//! calibration drive, then exploration — the same calibration and the same graph, byte
//! for byte.

use std::time::Duration;

use vg_eval::harness::{LOOP_T_D, RING, Robot, step_frame};
use vg_graph::calibration::Calibration;
use vg_graph::machine::Calibrate;
use vg_graph::{LearnerConfig, Machine, MachineConfig, Strategy, ViewGraph};
use vg_sim::World;
use vg_tests::{Proc, unique_prefix, world};

/// Frames stepped: the calibration drive (about 1150 frames for 20 segments), then
/// exploration.
const FRAMES: u64 = 2100;
/// Segments of the calibration drive.
const SEGMENTS: usize = 20;

#[test]
fn four_processes_learn_the_graph_the_harness_learns() {
    let prefix = unique_prefix("graph");
    let out = std::env::temp_dir().join(&prefix);
    let o = out.to_str().expect("utf-8");
    let frames = FRAMES.to_string();
    let segments = SEGMENTS.to_string();
    std::fs::create_dir_all(&out).expect("out");
    let w = World::load(&world("triangles.toml")).expect("world");
    let t_d_m = LOOP_T_D * w.diagonal_m();
    // No calibration file yet: the graph process drives the calibration and writes it.
    let file = out.join("calibration.json");
    let _sim = Proc::start(
        "vg-driver-sim",
        &["--prefix", &prefix, "--seed", "2", "--rate-hz", "10"],
    );
    let _unwarp = Proc::start("vg-unwarp", &["--prefix", &prefix]);
    let _homing = Proc::start("vg-homing", &["--prefix", &prefix]);
    let graph = Proc::start(
        "vg-graph",
        &[
            "--prefix",
            &prefix,
            "--out",
            o,
            "--calibration",
            file.to_str().expect("utf-8"),
            "--calibration-segments",
            &segments,
            "--t-d-m",
            &t_d_m.to_string(),
            "--seed",
            "2",
            "--rate-hz",
            "10",
            "--max-frames",
            &frames,
            "--record-poses",
        ],
    );
    let (status, _, err) = graph.wait_output(Duration::from_secs(300));
    assert!(status.success(), "{err}");
    let from_processes = std::fs::read(out.join("graph.bin")).expect("graph.bin");

    let mut robot = Robot::new(w, 2, 10.0, false).expect("robot");
    let learner = LearnerConfig::uncalibrated(t_d_m, Strategy::parse("default").expect("s"), 2);
    let config = MachineConfig::new(learner, 10.0, f64::INFINITY).calibrating(Calibrate {
        segments: SEGMENTS,
        learned: true,
    });
    let mut machine = Machine::new(config, ViewGraph::new(RING));
    let mut calibration = None;
    for _ in 0..FRAMES {
        if let Some(c) = step_frame(&mut robot, &mut machine)
            .expect("frame")
            .calibrated
        {
            calibration = Some(*c);
        }
    }
    // The same drive, the same classifiers: the learned one included.
    let here_calibration = calibration.expect("the harness calibrated");
    assert!(
        here_calibration.learned.is_some(),
        "the learned classifier runs"
    );
    let there = Calibration::load(&file).expect("the graph process wrote its calibration");
    assert_eq!(here_calibration, there, "the calibrations differ");
    let here = machine.graph();
    assert!(here.node_count() >= 5, "{} nodes", here.node_count());
    let bytes = here.to_bytes().expect("bytes");
    let back = ViewGraph::load(&out.join("graph.bin"), RING).expect("load");
    assert_eq!(
        (back.node_count(), back.link_count()),
        (here.node_count(), here.link_count())
    );
    for (a, b) in here.nodes().zip(back.nodes()) {
        assert_eq!(a.t_s, b.t_s, "node {} time", a.id);
        assert_eq!(a.pose, b.pose, "node {} pose", a.id);
        assert_eq!(a.ring, b.ring, "node {} ring", a.id);
    }
    assert_eq!(
        here.edges().collect::<Vec<_>>(),
        back.edges().collect::<Vec<_>>()
    );
    assert!(
        bytes == from_processes,
        "graph.bin differs between the deployments"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// The links trials gave up are kept beside the graph (`given-up.json`): a graph process
/// started on the folder takes them up, and refuses a damaged file, or one naming links
/// the graph beside it does not have, with one line and exit 2, before it joins the bus,
/// leaving the file as it was.
#[test]
fn the_links_given_up_are_taken_up_from_the_folder_and_a_damaged_file_is_refused() {
    let prefix = unique_prefix("given-up");
    let out = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&out).expect("out");
    let file = out.join("given-up.json");
    let args = [
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
        "--close",
        "0.1",
    ];
    let kept = r#"{"given_up":[{"a":1,"b":4,"times":2},{"a":2,"b":3,"times":1}]}"#;
    // Damaged, and whole but another graph's (this folder has no graph yet).
    for (damaged, why) in [
        (r#"{"given_up":[{"a":4,"b":4,"times":1}]}"#, "to itself"),
        (
            kept,
            "link 1–4 is not a link of the graph beside it (0 nodes, 0 links)",
        ),
    ] {
        std::fs::write(&file, damaged).expect("write");
        let (status, _, stderr) =
            Proc::start("vg-graph", &args).wait_output(Duration::from_secs(30));
        assert_eq!(status.code(), Some(2), "{stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{stderr}");
        assert!(
            lines[0].contains("given-up.json") && lines[0].contains(why),
            "{stderr}"
        );
        assert_eq!(std::fs::read_to_string(&file).expect("kept"), damaged);
    }

    // The graph they were given up on: links 1–4 and 2–3.
    let mut g = ViewGraph::new(RING);
    for k in 0..5u8 {
        let ring: Vec<f32> = (0..RING)
            .map(|i| (f32::from(k) + 1.0) * (i as f32 * 0.1).sin())
            .collect();
        g.add_node(&ring, f64::from(k), None).expect("node");
    }
    g.add_edge(1, 4, vg_graph::EdgeKind::Link).expect("link");
    g.add_edge(2, 3, vg_graph::EdgeKind::Link).expect("link");
    g.save(&out.join("graph.bin")).expect("graph.bin");
    std::fs::write(&file, kept).expect("write");
    let graph = Proc::start_env("vg-graph", &args, &[("RUST_LOG", "info")]);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while std::time::Instant::now() < deadline
        && vg_node::bus::services(&prefix).map_or(true, |s| s.is_empty())
    {
        std::thread::sleep(Duration::from_millis(100));
    }
    graph.signal(nix::sys::signal::Signal::SIGINT);
    let (status, _, stderr) = graph.wait_output(Duration::from_secs(30));
    assert!(status.success(), "{stderr}");
    assert!(
        stderr.contains("2 links given up by earlier trials on this graph"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&out).ok();
}
