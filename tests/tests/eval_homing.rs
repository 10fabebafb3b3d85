//! `vg eval homing` and `vg bench homing` as a user runs them: the targets of the Fig. 4
//! protocol, and bad input.

use std::time::Duration;

use serde_json::Value;
use vg_tests::run;

const T: Duration = Duration::from_secs(600);

fn eval(world: &str, pairs: &str) -> Value {
    let (status, out, err) = run(
        "vg",
        &[
            "eval",
            "homing",
            "--world",
            world,
            "--pairs",
            pairs,
            "--method",
            "warping,alv,did",
            "--seed",
            "1",
            "--json",
        ],
        T,
    );
    assert!(status.success(), "{err}");
    serde_json::from_str(out.trim()).expect("one JSON object on stdout")
}

fn catchments(v: &Value) -> Vec<(String, f64)> {
    v["methods"]
        .as_array()
        .expect("methods")
        .iter()
        .map(|m| {
            (
                m["method"].as_str().expect("name").to_owned(),
                m["catchment_radius"].as_f64().expect("radius"),
            )
        })
        .collect()
}

#[test]
fn warping_homes_from_as_far_as_the_loop_links_on_the_default_world() {
    let v = eval("worlds/triangles.toml", "10000");
    for key in [
        "method",
        "pairs",
        "aae_deg",
        "catchment_radius",
        "us_per_vector",
        "bins",
    ] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    assert_eq!(v["method"], "warping");
    assert_eq!(v["pairs"], 10000);
    let bins = v["bins"].as_array().expect("bins");
    assert!(
        bins.iter()
            .all(|b| b["distance"].is_f64() && b["homeward"].is_f64() && b["count"].is_u64())
    );
    let c = catchments(&v);
    eprintln!("catchment radii: {c:?}");
    let warping = c[0].1;
    // The paper gives no figure, only that the catchment is "much larger" than Eq. (3)
    // suggests; its graph needs every node "in the catchment areas of [its]
    // neighbours", and the loop links nodes up to t_d apart (diagonal / 20 by
    // default): a catchment under that would strand the links. (Seeds 1–5 read
    // 0.093–0.112, README.)
    assert!(warping >= 0.05, "warping catchment {warping}");
    assert!(c[1..].iter().all(|(_, r)| *r < warping), "{c:?}");
}

#[test]
fn warping_has_the_largest_catchment_on_other_worlds_too() {
    for world in ["worlds/hall.toml", "worlds/open.toml"] {
        let c = catchments(&eval(world, "4000"));
        eprintln!("{world}: {c:?}");
        assert!(c[1..].iter().all(|(_, r)| *r < c[0].1), "{world}: {c:?}");
    }
}

#[test]
fn the_fast_search_returns_the_references_cells() {
    let (status, out, err) = run(
        "vg",
        &[
            "bench",
            "homing",
            "--inputs",
            "3",
            "--repeats",
            "5",
            "--json",
        ],
        T,
    );
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(out.trim()).expect("JSON");
    for key in [
        "ring",
        "grid",
        "naive_us",
        "fast_us",
        "speedup",
        "same_result",
    ] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    assert_eq!(v["same_result"], true);
    assert_eq!(v["grid"], "20x72x72");
}

#[test]
fn bad_input_exits_2_with_one_line() {
    for (args, want) in [
        (vec!["eval", "homing", "--method", "magic"], "magic"),
        (vec!["eval", "homing", "--pairs", "0"], "--pairs"),
        (
            vec!["eval", "homing", "--world", "worlds/none.toml"],
            "none.toml",
        ),
        (
            vec![
                "eval",
                "homing",
                "--pairs",
                "10",
                "--png",
                "/no/such/dir/f.png",
            ],
            "/no/such/dir",
        ),
        (
            vec!["eval", "homing", "--pairs", "10", "--noise", "-3"],
            "noise",
        ),
    ] {
        let (status, _, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
