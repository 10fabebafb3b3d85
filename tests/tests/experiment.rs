//! `vg experiment strategies` as a user runs it: every run reported, bad input refused.

use std::time::Duration;

use serde_json::Value;
use vg_tests::run;

#[test]
fn every_strategy_world_and_seed_is_run() {
    let (status, out, err) = run(
        "vg",
        &[
            "experiment",
            "strategies",
            "--worlds",
            "worlds/triangles.toml,worlds/open.toml",
            "--seeds",
            "1",
            "--calibration-segments",
            "40",
            "--duration",
            "200",
            "--strategies",
            "brownian,fixed:60+open-angle",
            "--trials",
            "3",
            "--json",
        ],
        Duration::from_secs(600),
    );
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(out.trim()).expect("one JSON object");
    let runs = v["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 4, "2 worlds × 2 strategies × 1 seed");
    for r in runs {
        for key in [
            "world",
            "strategy",
            "seed",
            "nodes",
            "links",
            "link_test_rate",
            "coverage",
            "navigation",
        ] {
            assert!(r.get(key).is_some(), "{key} missing");
        }
        let c = r["coverage"].as_f64().expect("coverage");
        assert!(c > 0.0 && c <= 1.0, "{c}");
    }
    let summary = v["summary"].as_array().expect("summary");
    assert_eq!(summary.len(), 2);
    assert_eq!(summary[1]["strategy"], "fixed:60+open-angle");
}

#[test]
fn bad_input_exits_2_with_one_line() {
    for (args, want) in [
        (
            vec![
                "experiment",
                "strategies",
                "--strategies",
                "brownian,spiral",
            ],
            "spiral",
        ),
        (
            vec![
                "experiment",
                "strategies",
                "--worlds",
                "worlds/triangles.toml,nowhere.toml",
            ],
            "nowhere.toml",
        ),
        (vec!["experiment", "strategies", "--seeds", "0"], "--seeds"),
    ] {
        let (status, _, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
