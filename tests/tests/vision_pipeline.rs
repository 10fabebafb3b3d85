//! sim → unwarp → homing as three processes, this test playing the graph: one ring and
//! one home vector per frame, and every one of them equal to what the same step
//! functions compute in this process.

use std::time::{Duration, Instant};

use vg_driver_sim::SimDriver;
use vg_interfaces::messages::{HomingGoal, MotionCommand};
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::Bus;
use vg_sim::{SimConfig, Simulation, World};
use vg_tests::{Proc, run, unique_prefix, world};
use vg_vision::homer::{ArrivalConfig, Homer};
use vg_vision::homing::{HomingGrid, WarpModel};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};

const WATCHDOG: Duration = Duration::from_secs(30);

#[test]
fn the_processes_compute_what_the_step_functions_compute() {
    let prefix = unique_prefix("pipeline");
    let bus = Bus::open(&prefix, "test-graph").expect("bus");
    let rings = bus.subscriber(&topics::VISION_RING).expect("rings");
    let vectors = bus.subscriber(&topics::HOMING_VECTOR).expect("vectors");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    let goals = bus.publisher(&topics::HOMING_GOAL).expect("goals");
    let _sim = Proc::start(
        "vg-driver-sim",
        &["--prefix", &prefix, "--seed", "3", "--noise", "2"],
    );
    let _unwarp = Proc::start("vg-unwarp", &["--prefix", &prefix]);
    let _homing = Proc::start("vg-homing", &["--prefix", &prefix]);

    let w = World::load(&world("triangles.toml")).expect("world");
    let mut cfg = SimConfig::default();
    cfg.camera.noise_sigma = 2.0;
    let mut sim = SimDriver::new(Simulation::new(w, cfg.clone(), 3).expect("sim"), 1.0 / 30.0);
    let mut unwarp =
        Unwarper::new(&cfg.camera.mirror, 256, 256, UnwarpConfig::default()).expect("unwarper");
    let mut homer = Homer::new(
        HomingGrid::for_ring(72),
        WarpModel::Exact,
        ArrivalConfig::default(),
    );
    let mut image = vec![0u8; sim.image_len()];

    let deadline = Instant::now() + WATCHDOG;
    let goal_at = 10;
    for k in 0..40u64 {
        let ring = loop {
            assert!(Instant::now() < deadline, "no ring for frame {k}");
            if let Some(r) = rings
                .receive_timeout(Duration::from_millis(500))
                .expect("receive")
                && r.header.seq == k
            {
                break r;
            }
        };
        sim.render_frame(&mut image).expect("render");
        let want_ring = unwarp.step(&image, 256, 256).expect("unwarp");
        assert_eq!(ring.samples(), want_ring.as_slice(), "ring {k}");

        let vector = loop {
            assert!(Instant::now() < deadline, "no home vector for frame {k}");
            if let Some(v) = vectors
                .receive_timeout(Duration::from_millis(500))
                .expect("receive")
                && v.header.seq == k
            {
                break v;
            }
        };
        let want = homer.step(&want_ring).expect("homing");
        assert_eq!(vector.active == 1, k > goal_at, "frame {k}");
        if let Some(e) = want.estimate {
            assert_eq!(vector.goal_id, 7);
            assert_eq!(vector.direction_rad, want.direction_rad as f32, "frame {k}");
            assert_eq!(
                (vector.rho, vector.psi_rad),
                (e.rho as f32, e.psi_rad as f32)
            );
            assert_eq!(vector.arrived == 1, want.arrived);
        }
        let stages: Vec<u32> = vector.header.hops().iter().map(|h| h.stage).collect();
        assert_eq!(
            stages,
            [
                StageId::Sim as u32,
                StageId::Unwarp as u32,
                StageId::Homing as u32
            ]
        );

        if k == goal_at {
            let goal = HomingGoal::home(Header::new(k, 0), 7, &want_ring).expect("goal");
            goals.send(goal).expect("send goal");
            homer.set_goal(7, &want_ring).expect("goal");
        }
        let turn = if k < 20 { 0.02 } else { -0.02 };
        motion
            .send(MotionCommand::new(vector.header, 0.05 - turn, 0.05 + turn))
            .expect("send");
        sim.advance(f64::from(0.05f32 - turn), f64::from(0.05f32 + turn));
    }
}

#[test]
fn bad_flags_exit_2_before_joining_the_bus() {
    let t = Duration::from_secs(30);
    for (bin, args, want) in [
        (
            "vg-unwarp",
            vec!["--samples", "1000", "--prefix", "vgt-never"],
            "1000",
        ),
        (
            "vg-unwarp",
            vec!["--mirror", "/no/such.toml", "--prefix", "vgt-never"],
            "/no/such.toml",
        ),
        (
            "vg-homing",
            vec!["--rho-max", "2", "--prefix", "vgt-never"],
            "rho",
        ),
        (
            "vg-homing",
            vec!["--samples", "1000", "--prefix", "vgt-never"],
            "1000",
        ),
        ("vg-homing", vec!["--model", "magic"], "magic"),
    ] {
        let (status, _, err) = run(bin, &args, t);
        assert_eq!(status.code(), Some(2), "{bin} {args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{bin} {args:?}: {err}");
        assert!(err.contains(want), "{bin} {args:?}: {err}");
    }
}
