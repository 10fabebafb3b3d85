//! The Khepera driver against the emulator over a pseudo-terminal, with the real
//! binaries: the loop runs through the serial line, the odometry follows the true
//! motion, each injected fault (garbled bytes, dropped replies, latency, a hang-up) is
//! survived, the deadman stops the wheels, a missing port (or a pty link the emulator
//! cannot make) exits 2, and `vg run` through the serial driver tests links as well as
//! through the simulation driver.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vg_interfaces::messages::MotionCommand;
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::Bus;
use vg_tests::{Proc, run, unique_prefix};

fn temp(prefix: &str) -> PathBuf {
    let d = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&d).expect("temp folder");
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

struct Rig {
    emu: Proc,
    driver: Proc,
    prefix: String,
}

fn rig(name: &str, faults: &[&str], clock: &str) -> Rig {
    rig_of("k1", name, faults, clock)
}

/// The emulator and the driver, both told the Khepera is `model`.
fn rig_of(model: &str, name: &str, faults: &[&str], clock: &str) -> Rig {
    let prefix = unique_prefix(name);
    let dir = temp(&prefix);
    let link = dir.join("khepera.tty");
    let mut args = vec![
        "--prefix",
        &prefix,
        "--link",
        s(&link),
        "--clock",
        clock,
        "--rate-hz",
        "10",
        "--model",
        model,
    ];
    args.extend_from_slice(faults);
    let emu = Proc::start("vg-khepera-emu", &args);
    let driver = Proc::start(
        "vg-driver-khepera",
        &[
            "--port",
            s(&link),
            "--prefix",
            &prefix,
            "--wait-for-port-s",
            "20",
            "--timeout-ms",
            "40",
            "--model",
            model,
        ],
    );
    Rig {
        emu,
        driver,
        prefix,
    }
}

/// Plays the graph: answers every new robot/sensors frame with `speed` on both wheels
/// until `frames` frames; returns (frames answered, odometry at the end, distance the
/// true pose moved).
fn drive(prefix: &str, speed: f32, frames: u64, timeout: Duration) -> (u64, f64, f64) {
    let bus = Bus::open(prefix, "test-graph").expect("bus");
    let sensors = bus.subscriber(&topics::ROBOT_SENSORS).expect("sensors");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("poses");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    let deadline = Instant::now() + timeout;
    let (mut answered, mut last_seq) = (0u64, None);
    let mut odometry = 0.0;
    let (mut first_pose, mut last_pose) = (None, [0.0f64; 2]);
    while answered < frames && Instant::now() < deadline {
        while let Some(p) = poses.receive().expect("pose") {
            first_pose.get_or_insert([p.x_m, p.y_m]);
            last_pose = [p.x_m, p.y_m];
        }
        let Some(r) = sensors
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
        else {
            continue;
        };
        if last_seq.is_some_and(|l| r.header.seq <= l) {
            continue;
        }
        last_seq = Some(r.header.seq);
        odometry = 0.5 * (r.left_odometry_m + r.right_odometry_m);
        motion
            .send(MotionCommand::new(
                Header::new(r.header.seq, 0),
                speed,
                speed,
            ))
            .expect("send");
        answered += 1;
    }
    let moved = first_pose.map_or(0.0, |f: [f64; 2]| {
        (last_pose[0] - f[0]).hypot(last_pose[1] - f[1])
    });
    (answered, odometry, moved)
}

#[test]
fn the_loop_runs_over_the_serial_line_and_odometry_follows_the_wheels() {
    for model in ["k1", "k2"] {
        the_robot_drives_as_commanded(model);
    }
}

/// Each model at the speed commanded: the emulator states the robot's physics on its
/// own (pulse size, speeds in pulses per 10 ms), so a driver that converts speeds wrongly
/// drives it too fast or too slow.
fn the_robot_drives_as_commanded(model: &str) {
    let r = rig_of(model, &format!("khepera-clean-{model}"), &[], "lockstep");
    // Turn-free driving from the start pose into open floor at 16 mm/s for 60 frames of
    // 0.1 s: 96 mm. Speed commands are whole units (8 mm/s on the Khepera I, 8.3 mm/s
    // on the II: 4 % off at most) and the first and last frames count half (2 %).
    let (speed, frames_asked) = (0.016, 60);
    let (frames, odometry, moved) = drive(
        &r.prefix,
        speed as f32,
        frames_asked,
        Duration::from_secs(60),
    );
    assert_eq!(
        frames,
        60,
        "{model}: driver stderr: {}",
        r.driver.stderr_so_far()
    );
    let commanded = speed * frames_asked as f64 / 10.0;
    assert!(
        (moved - commanded).abs() < 0.1 * commanded,
        "{model}: moved {moved} m, commanded {commanded} m"
    );
    assert!(
        (odometry - moved).abs() < 0.1 * moved + 0.002,
        "{model}: odometry {odometry} m against {moved} m driven"
    );
    assert!(
        r.driver.stderr_so_far().is_empty(),
        "{}",
        r.driver.stderr_so_far()
    );
    drop(r.emu);
}

#[test]
fn every_injected_fault_is_survived() {
    for (name, faults, says) in [
        ("garble", vec!["--garble", "0.5"], "garbled"),
        ("drop", vec!["--drop", "0.15"], ""),
        ("latency", vec!["--latency-ms", "15"], ""),
        ("hangup", vec!["--disconnect-every", "60"], "answers again"),
    ] {
        let mut r = rig(&format!("khepera-{name}"), &faults, "lockstep");
        let (frames, _, moved) = drive(&r.prefix, 0.016, 60, Duration::from_secs(120));
        let err = r.driver.stderr_so_far();
        assert_eq!(frames, 60, "{name}: the loop stalled: {err}");
        assert!(moved > 0.02, "{name}: moved {moved} m");
        assert!(r.driver.running(), "{name}: the driver died: {err}");
        assert!(err.contains(says), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        drop(r.emu);
    }
}

#[test]
fn the_driver_stops_the_wheels_250_ms_after_the_last_command() {
    let r = rig("khepera-deadman", &[], "realtime");
    let bus = Bus::open(&r.prefix, "test-deadman").expect("bus");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("poses");
    let motion = bus.publisher(&topics::ROBOT_MOTION).expect("motion");
    // Drive for two seconds, then say nothing. Each command answers the newest frame
    // (the driver applies no command for a frame the camera has not sent).
    let until = Instant::now() + Duration::from_secs(2);
    let mut k = 0;
    let mut poses_before = Vec::new();
    while Instant::now() < until {
        while let Some(p) = poses.receive().expect("pose") {
            poses_before.push([p.x_m, p.y_m]);
            k = p.header.seq;
        }
        motion
            .send(MotionCommand::new(Header::new(k, 0), 0.016, 0.016))
            .expect("send");
        std::thread::sleep(Duration::from_millis(50));
    }
    let last_command = vg_interfaces::monotonic_ns();
    let mut seen = Vec::new();
    let end = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < end {
        if let Some(p) = poses
            .receive_timeout(Duration::from_millis(20))
            .expect("pose")
        {
            seen.push((p.header.capture_ns, [p.x_m, p.y_m]));
        }
    }
    // The deadman fires within 250 ms plus the driver's 50 ms tick and a frame.
    let still: Vec<[f64; 2]> = seen
        .iter()
        .filter(|(t, _)| *t > last_command + 450_000_000)
        .map(|p| p.1)
        .collect();
    assert!(still.len() >= 5, "{} poses after the stop", still.len());
    assert!(
        still.windows(2).all(|w| w[0] == w[1]),
        "still moving: {still:?}"
    );
    let before = poses_before.first().copied().expect("poses while driving");
    let moved = (still[0][0] - before[0]).hypot(still[0][1] - before[1]);
    assert!(moved > 0.005, "the robot never moved ({moved} m)");
    drop(r.emu);
}

/// The emulator publishes its counters as every service does: frames sent, and the
/// serial lines and control requests it could not take as rejected.
#[test]
fn the_emulator_counts_its_frames_on_the_diagnostics_topic() {
    let r = rig("khepera-diag", &[], "realtime");
    let bus = Bus::open(&r.prefix, "test-diag").expect("bus");
    let diagnostics = bus.subscriber(&topics::DIAGNOSTICS).expect("subscriber");
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(d) = diagnostics
            .receive_timeout(Duration::from_millis(100))
            .expect("receive")
            && d.stage == StageId::Emulator as u32
        {
            last = Some(*d);
            if d.frames >= 10 {
                break;
            }
        }
    }
    let d = last.expect("no counters from the emulator in 20 s");
    assert!(d.frames >= 10, "{d:?}");
    // A clean driver sends no garbage.
    assert_eq!(d.rejected, 0, "{d:?}");
    drop(r.driver);
}

#[test]
fn a_missing_port_exits_2_naming_it() {
    let (status, out, err) = run(
        "vg-driver-khepera",
        &["--port", "/dev/ttyNoSuchKhepera", "--prefix", "vgt-none"],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(out.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("/dev/ttyNoSuchKhepera"), "{err}");
    let (status, _, err) = run(
        "vg-driver-khepera",
        &["--port", "/dev/null", "--baud", "115200"],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("9600 or 38400"), "{err}");
    // The emulator links its pty only once it answers on it: a link it could not make
    // is still said before anything starts.
    let (status, out, err) = run(
        "vg-khepera-emu",
        &[
            "--link",
            "/no/such/folder/khepera.tty",
            "--prefix",
            "vgt-none",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(out.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("/no/such/folder"), "{err}");
}

fn link_rate(launch: &str, dir: &Path, prefix: &str) -> (f64, f64) {
    let (status, _, err) = run(
        "vg",
        &[
            "run",
            "--launch",
            launch,
            "--calibration-segments",
            "40",
            "--duration",
            "600",
            "--trials",
            "3",
            "--seed",
            "2",
            "--prefix",
            prefix,
            "--out",
            s(dir),
            "--json",
        ],
        Duration::from_secs(600),
    );
    assert!(status.success(), "{launch}: {err}");
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary");
    let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert!(
        v["link_test"]["tried"].as_u64().expect("tried") >= 50,
        "{v}"
    );
    (
        v["link_test"]["rate"].as_f64().expect("rate"),
        v["link_test"]["tried"].as_f64().expect("tried"),
    )
}

#[test]
fn vg_run_through_the_serial_driver_tests_links_as_the_sim_driver_does() {
    let prefix = unique_prefix("kemu-run");
    let dir = temp(&prefix);
    let serial = link_rate("launch/khepera-emu.toml", &dir.join("emu"), &prefix);
    let sim = link_rate(
        "launch/sim.toml",
        &dir.join("sim"),
        &format!("{prefix}-sim"),
    );
    // The two drivers learn different graphs (the serial link quantises speeds), so
    // the rates differ by sampling alone: three standard deviations of the difference
    // of two rates over these many tries.
    let ((serial, n1), (sim, n2)) = (serial, sim);
    let p = 0.5 * (serial + sim);
    let margin = 3.0 * (p * (1.0 - p) * (1.0 / n1 + 1.0 / n2)).sqrt();
    assert!(
        (serial - sim).abs() <= margin.max(0.01),
        "link test {serial:.3} through the serial driver, {sim:.3} through the sim driver \
         (3σ: {margin:.3})"
    );
}
