//! The whole loop as four processes (sim, unwarp, homing, graph) against the same loop
//! stepped in this process by `vg explore`'s harness: after the same frames, the same
//! graph, byte for byte.

use std::time::Duration;

use vg_eval::explore::{ClassifierKind, calibrate};
use vg_eval::harness::{LOOP_T_D, RING, Robot, step_frame};
use vg_graph::{LearnerConfig, Machine, MachineConfig, Strategy, ViewGraph};
use vg_sim::World;
use vg_tests::{Proc, unique_prefix, world};

const FRAMES: u64 = 900;

#[test]
fn four_processes_learn_the_graph_the_harness_learns() {
    let prefix = unique_prefix("graph");
    let out = std::env::temp_dir().join(&prefix);
    let o = out.to_str().expect("utf-8");
    let frames = FRAMES.to_string();
    // The classifiers the harness calibrates, the learned one included, through a file.
    std::fs::create_dir_all(&out).expect("out");
    let w = World::load(&world("triangles.toml")).expect("world");
    let calibration = calibrate(
        &w,
        LOOP_T_D * w.diagonal_m(),
        false,
        ClassifierKind::Learned,
        2,
    )
    .expect("calibration");
    let file = out.join("calibration.json");
    calibration.save(&file).expect("save");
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
    let config =
        LearnerConfig::from_calibration(&calibration, Strategy::parse("default").expect("s"), 2);
    assert!(config.learned.is_some(), "the learned classifier runs");
    let mut machine = Machine::new(
        MachineConfig::new(config, 10.0, f64::INFINITY),
        ViewGraph::new(RING),
    );
    for _ in 0..FRAMES {
        step_frame(&mut robot, &mut machine).expect("frame");
    }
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
