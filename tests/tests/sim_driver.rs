//! The simulation driver as a process: frames received in another process intact and in
//! sequence, lockstep and its re-send, realtime and its deadman, sim/control, bad input.

use std::time::{Duration, Instant};

use vg_driver_sim::SimDriver;
use vg_interfaces::Header;
use vg_interfaces::messages::{MotionCommand, SimCommand, SimControlRequest};
use vg_interfaces::topics;
use vg_node::bus::Bus;
use vg_sim::{CameraConfig, SimConfig, Simulation, World};
use vg_tests::{Proc, unique_prefix, world};

/// Generous: these machines are shared and slow at times. Tests wait, never time.
const WATCHDOG: Duration = Duration::from_secs(20);

fn local_driver(seed: u64, noise: f64) -> SimDriver {
    let w = World::load(&world("triangles.toml")).expect("world");
    let config = SimConfig {
        camera: CameraConfig {
            noise_sigma: noise,
            ..CameraConfig::default()
        },
        ..SimConfig::default()
    };
    SimDriver::new(Simulation::new(w, config, seed).expect("sim"), 1.0 / 30.0)
}

/// A wheel command that varies from frame to frame, so the run explores and turns.
fn wheels(k: u64) -> (f32, f32) {
    let turn = if (k / 15).is_multiple_of(2) {
        0.01
    } else {
        -0.015
    };
    (0.05 - turn, 0.05 + turn)
}

#[test]
fn frames_reach_another_process_intact_and_in_sequence() {
    let prefix = unique_prefix("frames");
    let bus = Bus::open(&prefix, "test").expect("bus");
    let frames = bus.subscriber(&topics::CAMERA_FRAME).expect("frames");
    let sensors = bus.subscriber(&topics::ROBOT_SENSORS).expect("sensors");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("poses");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    let _sim = Proc::start(
        "vg-driver-sim",
        &[
            "--prefix",
            &prefix,
            "--world",
            "worlds/triangles.toml",
            "--seed",
            "5",
            "--noise",
            "3",
        ],
    );
    // The same robot, stepped in this process with the same commands: every frame the
    // driver sends must be the frame this one renders, pixel for pixel.
    let mut local = local_driver(5, 3.0);
    let mut expected = vec![0u8; local.image_len()];
    let deadline = Instant::now() + WATCHDOG;
    let frames_wanted = 90;
    let mut seq = 0u64;
    while seq < frames_wanted {
        assert!(Instant::now() < deadline, "stalled at frame {seq}");
        let Some(frame) = frames
            .receive_timeout(Duration::from_millis(500))
            .expect("receive")
        else {
            continue;
        };
        if frame.header.seq < seq {
            continue; // a re-send of a frame already answered
        }
        assert_eq!(frame.header.seq, seq, "sequence numbers are consecutive");
        assert_eq!((frame.width_px(), frame.height_px()), (256, 256));
        local.render_frame(&mut expected).expect("render");
        assert!(
            frame.image().expect("fits") == expected.as_slice(),
            "frame {seq} arrived altered"
        );
        let hops = frame.header.hops();
        assert_eq!(hops.len(), 1);
        assert!(
            hops[0].sent_ns >= hops[0].received_ns && hops[0].sent_ns >= frame.header.capture_ns
        );

        let reading = loop {
            let s = sensors
                .receive_timeout(WATCHDOG)
                .expect("receive")
                .expect("sensors arrive");
            if s.header.seq == seq {
                break s;
            }
        };
        assert_eq!(*reading, local.sensor_reading(reading.header));
        let pose = loop {
            let p = poses
                .receive_timeout(WATCHDOG)
                .expect("receive")
                .expect("poses arrive");
            if p.header.seq == seq {
                break p;
            }
        };
        assert_eq!(*pose, local.pose_message(pose.header));

        let (l, r) = wheels(seq);
        motion
            .send(MotionCommand::new(
                Header::new(seq, frame.header.capture_ns),
                l,
                r,
            ))
            .expect("send");
        local.advance(f64::from(l), f64::from(r));
        seq += 1;
    }
    // The robot really moved: 3 s at about 5 cm/s.
    let p = local.sim().pose();
    let start = local.sim().world().start;
    assert!((p.x_m - start.x_m).hypot(p.y_m - start.y_m) > 0.05);
}

#[test]
fn lockstep_resends_an_unanswered_frame_unchanged() {
    let prefix = unique_prefix("resend");
    let bus = Bus::open(&prefix, "test").expect("bus");
    let frames = bus.subscriber(&topics::CAMERA_FRAME).expect("frames");
    let _sim = Proc::start(
        "vg-driver-sim",
        &[
            "--prefix",
            &prefix,
            "--seed",
            "2",
            "--noise",
            "5",
            "--resend-ms",
            "100",
        ],
    );
    let first = frames
        .receive_timeout(WATCHDOG)
        .expect("receive")
        .expect("a frame");
    let again = frames
        .receive_timeout(WATCHDOG)
        .expect("receive")
        .expect("a re-send");
    assert_eq!(first.header.seq, 0);
    assert_eq!(again.header.seq, 0, "no motion command, no new frame");
    assert!(first.image().expect("fits") == again.image().expect("fits"));
}

#[test]
fn sim_control_teleports_pauses_and_resets() {
    let prefix = unique_prefix("control");
    let bus = Bus::open(&prefix, "test").expect("bus");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("poses");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    let _sim = Proc::start("vg-driver-sim", &["--prefix", &prefix, "--resend-ms", "50"]);
    let client = bus.control_client().expect("client");
    let ask = |req| {
        let deadline = Instant::now() + WATCHDOG;
        loop {
            match client.request(req, Duration::from_millis(500)) {
                Ok(r) => return r,
                Err(e) if Instant::now() > deadline => panic!("no answer: {e}"),
                Err(_) => {}
            }
        }
    };
    let r = ask(SimControlRequest::teleport(0.15, 0.2, 1.0));
    assert_eq!(r.ok, 1);
    assert_eq!((r.x_m, r.y_m), (0.15, 0.2));
    let refused = ask(SimControlRequest::teleport(-1.0, 0.2, 1.0));
    assert_eq!(refused.ok, 0);
    // Answer the current frame: the next one shows the teleported pose.
    motion
        .send(MotionCommand::new(Header::new(r.next_seq, 0), 0.0, 0.0))
        .expect("send");
    let deadline = Instant::now() + WATCHDOG;
    loop {
        assert!(Instant::now() < deadline, "no frame after the teleport");
        if let Some(p) = poses
            .receive_timeout(Duration::from_millis(200))
            .expect("receive")
            && p.header.seq > r.next_seq
        {
            assert!((p.x_m - 0.15).abs() < 1e-9 && (p.y_m - 0.2).abs() < 1e-9);
            break;
        }
    }
    assert_eq!(ask(SimControlRequest::simple(SimCommand::Pause)).paused, 1);
    assert_eq!(ask(SimControlRequest::simple(SimCommand::Resume)).paused, 0);
    let reset = ask(SimControlRequest::simple(SimCommand::Reset));
    assert_eq!((reset.x_m, reset.y_m, reset.sim_time_s), (0.5, 0.5, 0.0));
}

#[test]
fn realtime_deadman_stops_the_wheels_after_250_ms() {
    let prefix = unique_prefix("deadman");
    let bus = Bus::open(&prefix, "test").expect("bus");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("poses");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    let _sim = Proc::start(
        "vg-driver-sim",
        &[
            "--prefix",
            &prefix,
            "--clock",
            "realtime",
            "--rate-hz",
            "50",
        ],
    );
    let first = poses
        .receive_timeout(WATCHDOG)
        .expect("receive")
        .expect("a pose");
    // One command, then silence: 0.1 m/s for at most 250 ms is at most 25 mm.
    motion
        .send(MotionCommand::new(
            Header::new(first.header.seq, 0),
            0.1,
            0.1,
        ))
        .expect("send");
    let sent = Instant::now();
    let mut last = *first;
    let mut after_deadline = Vec::new();
    while sent.elapsed() < Duration::from_millis(1200) {
        if let Some(p) = poses
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
        {
            last = *p;
            if sent.elapsed() > Duration::from_millis(400) {
                after_deadline.push(p.x_m);
            }
        }
    }
    let travel = last.x_m - first.x_m;
    assert!(travel > 0.005, "the command moved the robot: {travel}");
    assert!(
        travel <= 0.025 + 1e-6,
        "the wheels ran past the deadman: {travel} m"
    );
    assert!(after_deadline.len() > 5, "realtime frames keep coming");
    assert!(after_deadline.windows(2).all(|w| w[0] == w[1]), "stopped");
}

#[test]
fn a_malformed_world_exits_2_with_one_line() {
    let dir = std::env::temp_dir().join(unique_prefix("badworld"));
    std::fs::create_dir_all(&dir).expect("tmp");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[arena]\nwidth = 1.0\nwdith = 2.0\n").expect("write");
    let (status, _, err) = vg_tests::run(
        "vg-driver-sim",
        &[
            "--world",
            bad.to_str().expect("utf-8 path"),
            "--prefix",
            "vgt-never",
        ],
        WATCHDOG,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.toml:3") && err.contains("wdith"), "{err}");
    let (status, _, err) = vg_tests::run("vg-driver-sim", &["--rate-hz", "nope"], WATCHDOG);
    assert_eq!(status.code(), Some(2), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
