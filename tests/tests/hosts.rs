//! A deployment across hosts with the real binaries: `vg run --launch
//! launch/two-hosts.toml` learns, byte for byte, the graph one host learns; the two
//! hosts run in network namespaces of their own joined by a veth pair, each with its own
//! service prefix and bus space, so that nothing crosses but through the bridges —
//! stopping a bridge stalls the loop, taking the link down pauses it (lockstep) or stops
//! the wheels within 250 ms (realtime); a bridge refuses another build's samples and
//! says in one line that it has no peer.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use vg_interfaces::messages::{AnyBits, RingView};
use vg_interfaces::{Header, StageId, topics};
use vg_node::bus::{Bus, SPACE_ENV};
use vg_tests::{Proc, bin, children_of, quick_calibration, run, unique_prefix, workspace};
use zenoh::Wait;

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn temp(prefix: &str) -> PathBuf {
    let d = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&d).expect("temp folder");
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The flags of the short exploration every test here compares (as tests/runtime.rs's).
const EXPLORE: [&str; 6] = [
    "--calibration-segments",
    "40",
    "--duration",
    "150",
    "--seed",
    "3",
];

/// graph.bin of `vg explore` with [`EXPLORE`]: the graph one host learns
/// (tests/runtime.rs proves `vg run` on one host writes the same).
fn one_host_graph(dir: &Path) -> Vec<u8> {
    let out = dir.join("explore");
    let mut args = vec!["explore"];
    args.extend(EXPLORE);
    args.extend(["--out", s(&out)]);
    let (status, _, stderr) = run("vg", &args, Duration::from_secs(300));
    assert!(status.success(), "{stderr}");
    std::fs::read(out.join("graph.bin")).expect("explore graph.bin")
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary JSON")
}

#[test]
fn two_hosts_on_one_machine_learn_the_graph_one_host_learns() {
    let prefix = unique_prefix("twohosts");
    let dir = temp(&prefix);
    let out = dir.join("run");
    let mut args = vec!["run", "--launch", "launch/two-hosts.toml", "--trials", "3"];
    args.extend(EXPLORE);
    args.extend(["--prefix", &prefix, "--out", s(&out)]);
    let (status, stdout, stderr) = run("vg", &args, Duration::from_secs(400));
    assert!(status.success(), "{stderr}");
    assert!(
        stdout.contains("bridge-robot") && stdout.contains("bridge-base"),
        "{stdout}"
    );
    let two = std::fs::read(out.join("graph.bin")).expect("graph.bin");
    assert!(
        two == one_host_graph(&dir),
        "two hosts wrote another graph.bin"
    );
    // The bridge's hop is its own stage in the latency table, between homing and graph.
    let sum = summary(&out);
    let stages: Vec<&str> = sum["latency"]["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .filter_map(|s| s["stage"].as_str())
        .collect();
    assert_eq!(stages, ["sim", "unwarp", "homing", "bridge", "graph"]);
    // The trials ran through the bridges' sim/control (teleports on the robot's host).
    assert_eq!(sum["navigation"]["trials"].as_u64(), Some(3), "{sum}");
    assert!(stderr.contains("control requests"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two network namespaces joined by a veth pair with addresses of their own; removed
/// when dropped.
struct Namespaces {
    robot: String,
    base: String,
    robot_if: String,
    robot_ip: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = std::process::Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Namespaces {
    fn create(tag: u32) -> Result<Namespaces, String> {
        let n = tag % 200 + 20;
        let ns = Namespaces {
            robot: format!("vgt{tag}r"),
            base: format!("vgt{tag}b"),
            robot_if: format!("vgr{tag}"),
            robot_ip: format!("10.211.{n}.1"),
        };
        let base_if = format!("vgb{tag}");
        let base_ip = format!("10.211.{n}.2");
        ip(&["netns", "add", &ns.robot])?;
        ip(&["netns", "add", &ns.base])?;
        ip(&[
            "link",
            "add",
            &ns.robot_if,
            "type",
            "veth",
            "peer",
            "name",
            &base_if,
        ])?;
        ip(&["link", "set", &ns.robot_if, "netns", &ns.robot])?;
        ip(&["link", "set", &base_if, "netns", &ns.base])?;
        let robot_cidr = format!("{}/24", ns.robot_ip);
        let base_cidr = format!("{base_ip}/24");
        for (space, dev, cidr) in [
            (&ns.robot, &ns.robot_if, &robot_cidr),
            (&ns.base, &base_if, &base_cidr),
        ] {
            ip(&["-n", space, "addr", "add", cidr, "dev", dev])?;
            ip(&["-n", space, "link", "set", dev, "up"])?;
            ip(&["-n", space, "link", "set", "lo", "up"])?;
        }
        Ok(ns)
    }

    /// Takes the robot's end of the link down (`false`) or up.
    fn link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.robot, "link", "set", &self.robot_if, state]).expect("link set");
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.robot]);
        let _ = ip(&["netns", "del", &self.base]);
    }
}

/// Whether the namespace variant can run: root and `ip`. Under `CI=true` it must.
fn namespaces_or_skip(tag: u32) -> Option<Namespaces> {
    // /proc/self belongs to the process's effective user.
    let root =
        std::fs::metadata("/proc/self").is_ok_and(|m| std::os::unix::fs::MetadataExt::uid(&m) == 0);
    let made = if root {
        Namespaces::create(tag)
    } else {
        Err("not root".into())
    };
    match made {
        Ok(ns) => Some(ns),
        Err(why) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true: the two-host test must run in network namespaces, and cannot: {why}"
            );
            eprintln!(
                "two-host test: no network namespaces ({why}); falling back to loopback on this machine, with bus spaces of their own"
            );
            None
        }
    }
}

/// A host's share: `vg ARGS` in network namespace `ns` (or here, without one), in bus
/// space `space`.
fn host(name: &str, ns: Option<&str>, space: &str, args: &[&str]) -> Proc {
    let vg = bin("vg");
    let env = [(SPACE_ENV, space)];
    match ns {
        Some(ns) => {
            let mut full = vec!["netns", "exec", ns, "env"];
            let set = format!("{SPACE_ENV}={space}");
            full.push(&set);
            full.push(s(&vg));
            full.extend(args);
            Proc::start_program(name, Path::new("ip"), &full, &[], &workspace())
        }
        None => Proc::start_program(name, &vg, args, &env, &workspace()),
    }
}

/// The newest sim/pose of the robot's bus within `within`: (seq, pose).
fn newest_pose(
    sub: &vg_node::bus::Subscriber<vg_interfaces::messages::SimPose>,
    within: Duration,
) -> Option<(u64, [f64; 3])> {
    let end = Instant::now() + within;
    let mut last = None;
    while Instant::now() < end {
        if let Some(p) = sub
            .receive_timeout(Duration::from_millis(20))
            .expect("receive")
        {
            last = Some((p.header.seq, [p.x_m, p.y_m, p.heading_rad]));
        }
    }
    last
}

#[test]
fn two_hosts_in_network_namespaces_cross_only_through_the_bridges() {
    let tag = std::process::id() % 10_000;
    let ns = namespaces_or_skip(tag);
    let prefix = unique_prefix("netns");
    let dir = temp(&prefix);
    let (robot_prefix, base_prefix) = (format!("{prefix}-r"), format!("{prefix}-b"));
    let (robot_space, base_space) = (format!("vgt{tag}-robot"), format!("vgt{tag}-base"));
    let endpoint = match &ns {
        Some(n) => format!("tcp/{}:{}", n.robot_ip, 7447),
        None => {
            let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
            format!("tcp/127.0.0.1:{}", l.local_addr().expect("port").port())
        }
    };
    let robot_out = dir.join("robot");
    let base_out = dir.join("base");
    let mut robot_args = vec![
        "launch",
        "launch/two-hosts.toml",
        "--host",
        "robot",
        "--prefix",
        &robot_prefix,
        "--zenoh-prefix",
        &prefix,
        "--zenoh-listen",
        &endpoint,
        "--out",
        s(&robot_out),
    ];
    robot_args.extend(EXPLORE);
    let robot = host(
        "robot",
        ns.as_ref().map(|n| n.robot.as_str()),
        &robot_space,
        &robot_args,
    );
    let mut base_args = vec![
        "run",
        "--launch",
        "launch/two-hosts.toml",
        "--host",
        "base",
        "--trials",
        "2",
        "--prefix",
        &base_prefix,
        "--zenoh-prefix",
        &prefix,
        "--zenoh-connect",
        &endpoint,
        "--out",
        s(&base_out),
    ];
    base_args.extend(EXPLORE);
    let base = host(
        "base",
        ns.as_ref().map(|n| n.base.as_str()),
        &base_space,
        &base_args,
    );
    // The robot's poses, read from its own bus space (shared memory is the machine's,
    // so the test can look; the base cannot, having another space and prefix).
    let bus = Bus::open_in(&robot_prefix, "test-netns", Some(&robot_space)).expect("bus");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("pose subscriber");
    // Exploration under way: the frames advance.
    let deadline = Instant::now() + Duration::from_secs(120);
    let started = loop {
        if let Some((seq, _)) = newest_pose(&poses, Duration::from_millis(500))
            && seq > 300
        {
            break seq;
        }
        assert!(
            Instant::now() < deadline,
            "the loop never ran across the hosts; robot:\n{}",
            robot.stderr_so_far()
        );
    };
    // The proof that nothing crosses but through the bridges: with the robot's bridge
    // stopped, the loop stalls; let go, it goes on.
    let bridge = children_of(robot.pid())
        .into_iter()
        .find(|c| c.1 == "vg-bridge")
        .expect("the robot's bridge")
        .0;
    let bridge_pid = nix::unistd::Pid::from_raw(bridge as i32);
    nix::sys::signal::kill(bridge_pid, Signal::SIGSTOP).expect("SIGSTOP");
    let _ = newest_pose(&poses, Duration::from_millis(500));
    let held = newest_pose(&poses, Duration::from_millis(1500)).map(|p| p.0);
    let held_after = newest_pose(&poses, Duration::from_millis(1000)).map(|p| p.0);
    nix::sys::signal::kill(bridge_pid, Signal::SIGCONT).expect("SIGCONT");
    assert!(
        held.is_none() || held == held_after || held_after.is_none(),
        "the loop went on with the bridge stopped: frame {held:?} then {held_after:?} (from {started})"
    );
    let resumed = newest_pose(&poses, Duration::from_secs(3)).map(|p| p.0);
    assert!(
        resumed > held.or(Some(started)),
        "the loop did not go on after the bridge did: {resumed:?} after {held:?}"
    );
    // In lockstep a link down for 2 s only pauses the loop (the same graph below).
    if let Some(n) = &ns {
        n.link(false);
        std::thread::sleep(Duration::from_secs(2));
        n.link(true);
    }
    let (status, stdout, stderr) = base.wait_output(Duration::from_secs(400));
    assert!(
        status.success(),
        "base: {stderr}\nrobot: {}",
        robot.stderr_so_far()
    );
    assert!(stdout.contains("link test"), "{stdout}");
    let two = std::fs::read(base_out.join("graph.bin")).expect("graph.bin");
    assert!(
        two == one_host_graph(&dir),
        "two hosts wrote another graph.bin"
    );
    drop(poses);
    drop(bus);
    robot.signal(Signal::SIGTERM);
    let (status, _, robot_err) = robot.wait_output(Duration::from_secs(20));
    assert!(status.success(), "robot: {robot_err}");
    assert!(
        vg_node::bus::services_in(&robot_prefix, Some(&robot_space))
            .expect("list")
            .is_empty(),
        "the robot's services are left"
    );
    drop(ns);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_across_hosts_the_wheels_stop_when_the_link_goes_down_and_the_run_goes_on() {
    let tag = std::process::id() % 10_000 + 1;
    let Some(ns) = namespaces_or_skip(tag) else {
        // Without namespaces there is no link to take down; the lockstep test above ran
        // on loopback instead.
        return;
    };
    let prefix = unique_prefix("linkdown");
    let dir = temp(&prefix);
    let (robot_prefix, base_prefix) = (format!("{prefix}-r"), format!("{prefix}-b"));
    let (robot_space, base_space) = (format!("vgt{tag}-robot"), format!("vgt{tag}-base"));
    let endpoint = format!("tcp/{}:7447", ns.robot_ip);
    let calibration = quick_calibration(&dir);
    let share = |who: &str, local: &str, zenoh: [&str; 2]| -> Vec<String> {
        [
            "launch",
            "launch/two-hosts.toml",
            "--host",
            who,
            "--clock",
            "realtime",
            "--prefix",
            local,
            "--zenoh-prefix",
            &prefix,
            zenoh[0],
            zenoh[1],
            "--calibration",
            s(&calibration),
            "--out",
            s(&dir.join(who)),
        ]
        .iter()
        .map(|a| (*a).to_owned())
        .collect()
    };
    let robot_args = share("robot", &robot_prefix, ["--zenoh-listen", &endpoint]);
    let base_args = share("base", &base_prefix, ["--zenoh-connect", &endpoint]);
    let robot = host("robot", Some(&ns.robot), &robot_space, &refs(&robot_args));
    let base = host("base", Some(&ns.base), &base_space, &refs(&base_args));
    let bus = Bus::open_in(&robot_prefix, "test-linkdown", Some(&robot_space)).expect("bus");
    let poses = bus.subscriber(&topics::SIM_POSE).expect("pose subscriber");
    let mut seen: Vec<(u64, [f64; 3])> = Vec::new();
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
    let moving = |from: u64, to: u64, seen: &[(u64, [f64; 3])]| {
        let w: Vec<[f64; 3]> = seen
            .iter()
            .filter(|(t, _)| *t >= from && *t < to)
            .map(|p| p.1)
            .collect();
        (w.len(), w.windows(2).any(|p| p[0] != p[1]))
    };
    // The robot under way: moving in the last second, commanded from the base.
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        take(Instant::now() + Duration::from_millis(500), &mut seen);
        let now = vg_interfaces::monotonic_ns();
        if moving(now - 1_000_000_000, now, &seen).1 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the robot never moved; robot:\n{}\nbase:\n{}",
            robot.stderr_so_far(),
            base.stderr_so_far()
        );
    }
    take(Instant::now() + Duration::from_secs(2), &mut seen);
    let down_ns = vg_interfaces::monotonic_ns();
    ns.link(false);
    take(Instant::now() + Duration::from_secs(2), &mut seen);
    let up_ns = vg_interfaces::monotonic_ns();
    ns.link(true);
    // 250 ms after the last command, plus the frame in which the stop falls.
    let stop_ns = down_ns + 250_000_000 + 40_000_000;
    let (frames, moved) = moving(stop_ns, up_ns, &seen);
    assert!(frames >= 30, "{frames} frames while the link was down");
    assert!(
        !moved,
        "the robot moved more than 250 ms after the link went down"
    );
    // The bridges find each other again and the run goes on.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        take(Instant::now() + Duration::from_millis(500), &mut seen);
        let now = vg_interfaces::monotonic_ns();
        if moving(up_ns, now, &seen).1 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the robot did not move again after the link came back; robot:\n{}\nbase:\n{}",
            robot.stderr_so_far(),
            base.stderr_so_far()
        );
    }
    drop(poses);
    drop(bus);
    for p in [base, robot] {
        p.signal(Signal::SIGTERM);
        let (status, _, err) = p.wait_output(Duration::from_secs(20));
        assert!(status.success(), "{err}");
    }
    drop(ns);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bridge_refuses_another_builds_samples_and_says_when_it_has_no_peer() {
    let prefix = unique_prefix("bridge");
    let space = format!("vgt{}-refuse", std::process::id());
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    let endpoint = format!("tcp/127.0.0.1:{}", l.local_addr().expect("port").port());
    drop(l);
    let mut bridge = Proc::start_env(
        "vg-bridge",
        &[
            "--prefix",
            &prefix,
            "--host",
            "base",
            "--receive",
            topics::VISION_RING.name,
            "--zenoh-listen",
            &endpoint,
        ],
        &[(SPACE_ENV, &space)],
    );
    // No peer yet: one line within 5 s, and it keeps running.
    let deadline = Instant::now() + Duration::from_secs(5);
    while !bridge.stderr_so_far().contains("no peer after") && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        bridge.stderr_so_far().contains("no peer after"),
        "{}",
        bridge.stderr_so_far()
    );
    assert!(bridge.running());
    // A peer of another build (a fingerprint not ours), then one of ours.
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("listen/endpoints", "[]".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
    ] {
        config.insert_json5(k, &v).expect("config");
    }
    let session = zenoh::open(config).wait().expect("zenoh session");
    let key = format!("{prefix}/{}", topics::VISION_RING.name);
    let bus = Bus::open_in(&prefix, "test-refuse", Some(&space)).expect("bus");
    let rings = bus.subscriber(&topics::VISION_RING).expect("subscriber");
    let row = topics::info(topics::VISION_RING.name).expect("row");
    let ours = vg_bridge::wire::fingerprint::<RingView>(row.name, row.payload);
    let mut h = Header::new(41, 1);
    h.push_hop(StageId::Sim, 1, 2);
    let ring = RingView::new(h, &[0.25; 72]).expect("ring");
    let deadline = Instant::now() + Duration::from_secs(20);
    let got = loop {
        for fingerprint in [ours ^ 0xff, ours] {
            let msg = vg_bridge::wire::encode(fingerprint, 7, 3, &ring);
            session.put(&key, msg).wait().expect("put");
        }
        if let Some(r) = rings
            .receive_timeout(Duration::from_millis(200))
            .expect("receive")
        {
            break *r;
        }
        assert!(Instant::now() < deadline, "{}", bridge.stderr_so_far());
    };
    assert_eq!(got.header.seq, 41);
    assert_eq!(got.samples(), ring.samples());
    assert_eq!(got.used_len(), ring.used_len());
    let hops = got.header.hops();
    assert_eq!(hops.len(), 2);
    assert_eq!(hops[1].stage, StageId::Bridge as u32);
    // The refusal reaches the test through a pipe and a reader thread, and the first
    // puts may have gone before the peers were linked: the other build's sample is sent
    // again until its line comes.
    let refused =
        |err: &str| err.contains("another build") && err.contains(&format!("{ours:#018x}"));
    let deadline = Instant::now() + Duration::from_secs(10);
    while !refused(&bridge.stderr_so_far()) && Instant::now() < deadline {
        let msg = vg_bridge::wire::encode(ours ^ 0xff, 7, 3, &ring);
        session.put(&key, msg).wait().expect("put");
        std::thread::sleep(Duration::from_millis(100));
    }
    let err = bridge.stderr_so_far();
    assert!(refused(&err), "{err}");
    bridge.signal(Signal::SIGTERM);
    let (status, _, err) = bridge.wait_output(Duration::from_secs(10));
    assert!(status.success(), "{err}");
    assert!(
        err.contains("refused") && !err.contains(" 0 refused"),
        "{err}"
    );
}

#[test]
fn a_bad_zenoh_setting_exits_2_naming_it() {
    let prefix = unique_prefix("badzenoh");
    let dir = temp(&prefix);
    let (status, _, err) = run(
        "vg-bridge",
        &[
            "--prefix",
            &prefix,
            "--host",
            "base",
            "--zenoh-set",
            "transport/no_such_key=1",
        ],
        Duration::from_secs(20),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("transport/no_such_key"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // The same through a launch file: vg run stops before exploring, naming the key.
    let text = std::fs::read_to_string(workspace().join("launch/two-hosts.toml"))
        .expect("two-hosts.toml")
        + "\n[host.base.zenoh]\n\"transport/no_such_key\" = 1\n";
    let file = dir.join("bad.toml");
    std::fs::write(&file, text).expect("launch file");
    let calibration = quick_calibration(&dir);
    let (status, _, err) = run(
        "vg",
        &[
            "run",
            "--launch",
            s(&file),
            "--calibration",
            s(&calibration),
            "--duration",
            "5",
            "--trials",
            "1",
            "--out",
            s(&dir.join("run")),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("transport/no_such_key"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
