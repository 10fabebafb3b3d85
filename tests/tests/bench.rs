//! The benchmarks run as a user runs them, and say what they measured. Their
//! figures are not judged here (these machines are shared and noisy): the README quotes
//! release-build medians measured with the same commands.

use std::time::Duration;

use vg_tests::run;

#[test]
fn bench_bus_times_three_transports_with_intact_frames() {
    let (status, out, err) = run(
        "vg",
        &[
            "bench", "bus", "--bytes", "307200", "--frames", "100", "--json",
        ],
        Duration::from_secs(120),
    );
    // A frame arriving with other pixels than were sent fails the command.
    assert!(status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(r["bytes"], 307_200);
    for key in [
        "zero_copy_p50_us",
        "copy_p50_us",
        "raw_p50_us",
        "blocking_p50_us",
    ] {
        assert!(r[key].as_f64().expect(key) > 0.0, "{key}: {out}");
    }
    let ratio = r["ratio"].as_f64().expect("ratio");
    let expected =
        r["copy_p50_us"].as_f64().expect("copy") / r["zero_copy_p50_us"].as_f64().expect("zc");
    assert!((ratio - expected).abs() < 1e-9 * expected.max(1.0));
    assert!(r["frames"].as_u64().expect("frames") >= 50);

    let (status, _, err) = run(
        "vg",
        &["bench", "bus", "--bytes", "0"],
        Duration::from_secs(30),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("--bytes"), "{err}");
}

#[test]
fn bench_loop_measures_the_deployment_and_the_header_ring() {
    let (status, out, err) = run(
        "vg",
        &["bench", "loop", "--seconds", "1", "--json"],
        Duration::from_secs(180),
    );
    assert!(status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    let (lp, ring) = (
        r["loop_fps"].as_f64().expect("loop_fps"),
        r["ring_fps"].as_f64().expect("ring_fps"),
    );
    assert!(lp > 10.0 && ring > 10.0, "{out}");
    assert!((r["ratio"].as_f64().expect("ratio") - lp / ring).abs() < 1e-9);
}

#[test]
fn bench_place_finds_what_computing_every_distance_finds() {
    let (status, out, err) = run(
        "vg",
        &[
            "bench",
            "place",
            "--nodes",
            "300",
            "--queries",
            "20",
            "--json",
        ],
        Duration::from_secs(120),
    );
    assert!(status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(r["nodes"], 300);
    assert_eq!(r["k"], 5);
    // The pruned search is exact: the same five views, in the same order, every time.
    assert_eq!(r["same_result"], true, "{out}");
    for key in ["pruned_us", "brute_us", "speedup"] {
        assert!(r[key].as_f64().expect(key) > 0.0, "{key}: {out}");
    }
}
