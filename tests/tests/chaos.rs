//! `vg chaos` as a user runs it: the main job again and again with processes killed
//! (and stopped) at random moments; every run completes, nothing committed is lost,
//! nothing is left in iceoryx2.

use std::time::Duration;

use vg_tests::{quick_calibration, run, unique_prefix};

#[test]
fn chaos_kills_processes_and_every_run_completes_with_nothing_lost() {
    let dir = std::env::temp_dir().join(unique_prefix("chaos"));
    let calibration = quick_calibration(&dir);
    let (status, out, err) = run(
        "vg",
        &[
            "chaos",
            "--seconds",
            "60",
            "--kill-every",
            "3",
            "--duration",
            "100",
            "--trials",
            "3",
            "--seed",
            "3",
            "--calibration",
            calibration.to_str().expect("utf-8"),
            "--out",
            dir.join("out").to_str().expect("utf-8"),
            "--json",
        ],
        Duration::from_secs(600),
    );
    assert!(status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(r["completed"], true, "{err}");
    assert_eq!(r["lost"], 0, "{err}");
    assert_eq!(r["services_left"], 0, "{err}");
    let signals = r["kills"].as_u64().expect("kills") + r["stops"].as_u64().expect("stops");
    assert!(
        signals >= 3,
        "a signal every 3 s for 60 s: {signals}; {err}"
    );
    // Two runs at least, on a loaded machine too: a run of 150 simulated seconds took
    // all of 40 s with two other simulations beside the test suite (session 25), so
    // 60 s for runs of 100.
    assert!(r["runs"].as_u64().expect("runs") >= 2, "{err}");
    // Each run is a vg run process: its supervisor's restarts come through, in its
    // summary and on stderr (a kill while a run shuts down is not restarted, so only
    // three kills or more must have made one).
    let restarts = r["restarts"].as_u64().expect("restarts");
    if r["kills"].as_u64().expect("kills") >= 3 {
        assert!(restarts > 0, "{err}");
    }
    if restarts > 0 {
        assert!(err.contains("[launch] restarting"), "{err}");
    }
    assert!(r["rss_growth_max"].as_f64().expect("rss") >= 1.0);
    assert!(r["rss_growth_run_max"].as_f64().expect("rss over runs") >= 1.0);
    // vg chaos's own heap in use, one figure per run that ended (glibc).
    let heap = r["chaos_heap_kib"].as_array().expect("heap");
    assert!(
        heap.len() as u64 <= r["runs"].as_u64().expect("runs"),
        "{out}"
    );
    assert!(
        heap.iter().all(|h| h.as_u64().is_some_and(|k| k > 0)),
        "{out}"
    );
    // The supervisor's series is steady from its first sample on (after 30 s).
    assert!(r["rss_steady_series"].as_u64().is_some(), "{out}");
}

#[test]
fn chaos_refuses_bad_flags_with_exit_2() {
    for bad in [["--seconds", "0"], ["--kill-every", "-1"]] {
        let (status, _, err) = run("vg", &["chaos", bad[0], bad[1]], Duration::from_secs(30));
        assert_eq!(status.code(), Some(2), "{bad:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
}

/// Ctrl-C stops the whole of `vg chaos`, not just the run under way (it used to start
/// the next run).
#[test]
fn chaos_stops_on_ctrl_c_with_exit_130() {
    let dir = std::env::temp_dir().join(unique_prefix("chaos-int"));
    let calibration = quick_calibration(&dir);
    let chaos = vg_tests::Proc::start(
        "vg",
        &[
            "chaos",
            "--seconds",
            "600",
            "--kill-every",
            "0",
            "--duration",
            "3000",
            "--calibration",
            calibration.to_str().expect("utf-8"),
            "--out",
            dir.join("out").to_str().expect("utf-8"),
        ],
    );
    // Past start-up, into the first run's exploration.
    std::thread::sleep(Duration::from_secs(8));
    chaos.signal(nix::sys::signal::Signal::SIGINT);
    let (status, _, err) = chaos.wait_output(Duration::from_secs(60));
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        !err.contains("[chaos] run 2"),
        "a second run started: {err}"
    );
}
