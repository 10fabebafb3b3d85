//! `vg eval classifier` as a user runs it: the Fig. 2 protocol's targets and bad input.

use std::time::Duration;

use serde_json::Value;
use vg_tests::{run, unique_prefix};

const T: Duration = Duration::from_secs(900);

#[test]
fn the_learned_classifier_beats_the_papers_fifteen_percent() {
    let png = std::env::temp_dir().join(format!("{}.png", unique_prefix("fig2")));
    let png_arg = png.to_str().expect("utf-8");
    let (status, out, err) = run(
        "vg",
        &[
            "eval",
            "classifier",
            "--seed",
            "1",
            "--json",
            "--png",
            png_arg,
        ],
        T,
    );
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(out.trim()).expect("one JSON object");
    for key in [
        "n_train",
        "n_test",
        "threshold",
        "threshold_error",
        "learned_error",
    ] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    assert_eq!(
        (v["n_train"].as_u64(), v["n_test"].as_u64()),
        (Some(5000), Some(5000))
    );
    let threshold_error = v["threshold_error"].as_f64().expect("number");
    let learned_error = v["learned_error"].as_f64().expect("number");
    eprintln!("threshold {threshold_error}, learned {learned_error}");
    assert!(learned_error <= 0.15, "learned error {learned_error}");
    let close = v["close_fraction"].as_f64().expect("number");
    assert!(
        (0.4..0.6).contains(&close),
        "segments U[0, 2 t_d] make about half the pairs close: {close}"
    );
    // The do-nothing baselines, one answer for every pair, err on the pairs of the
    // other class. In this arena the threshold is well short of the paper's 15 % (the
    // test below is where it reaches it), but it must still beat them.
    assert!(
        threshold_error < close.min(1.0 - close),
        "threshold {threshold_error} against a constant answer's {close}"
    );
    // The separation profile: ten bins of 0.2 t_d. Pairs under 0.2 t_d apart look more
    // alike than pairs twice t_d apart in any world with something to see, so a profile
    // that does not rise from its first bin to its last is wrong.
    let profile: Vec<f64> = v["median_distance_by_separation"]
        .as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("every bin holds pairs"))
        .collect();
    assert_eq!(profile.len(), 10);
    assert!(profile[0] < profile[9], "{profile:?}");
    let ratio = v["near_far_ratio"].as_f64().expect("number");
    assert!((profile[4] / profile[9] - ratio).abs() < 1e-9, "{ratio}");
    assert_eq!(v["sigma_deg"].as_f64(), Some(360.0 / 32.0 / 2.0));
    let bytes = std::fs::read(&png).expect("Fig. 2 written");
    assert!(bytes.starts_with(b"\x89PNG"));
    let _ = std::fs::remove_file(&png);
}

/// The paper's Fig. 2 figure, 15 % (the issue asks for ≤ 17 %), in `worlds/fig7-waves.toml`:
/// an arena built like the paper's Fig. 7 (random triangles as tall as the walls), whose
/// walls are shaded smoothly along their length instead of striped.
#[test]
fn the_threshold_classifier_reaches_the_papers_figure_in_an_arena_of_smooth_walls() {
    let (status, out, err) = run(
        "vg",
        &[
            "eval",
            "classifier",
            "--world",
            "worlds/fig7-waves.toml",
            "--seed",
            "1",
            "--json",
        ],
        T,
    );
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(out.trim()).expect("one JSON object");
    let threshold_error = v["threshold_error"].as_f64().expect("number");
    let close = v["close_fraction"].as_f64().expect("number");
    eprintln!("threshold {threshold_error}, close fraction {close}");
    assert!(threshold_error <= 0.17, "threshold error {threshold_error}");
    assert!(
        (0.4..0.6).contains(&close),
        "the do-nothing baseline, always \"far\", errs on {close} of the pairs"
    );
}

#[test]
fn bad_input_exits_2_with_one_line() {
    for (args, want) in [
        (vec!["eval", "classifier", "--train", "1"], "--train"),
        (vec!["eval", "classifier", "--samples", "2"], "--samples"),
        (
            vec!["eval", "classifier", "--world", "nowhere.toml"],
            "nowhere.toml",
        ),
        (vec!["eval", "classifier", "--seed", "x"], "x"),
        (
            vec!["eval", "classifier", "--sigma-deg", "0"],
            "--sigma-deg",
        ),
        (
            vec!["eval", "classifier", "--sigma-deg", "5", "--through-camera"],
            "--sigma-deg",
        ),
    ] {
        let (status, _, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
