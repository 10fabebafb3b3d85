//! `vg explore` as a user runs it: the files and JSON it writes, determinism of
//! graph.bin for a seed, and bad input.

use std::path::Path;
use std::time::Duration;

use serde_json::Value;
use vg_tests::{run, unique_prefix};

const T: Duration = Duration::from_secs(600);

fn explore(seed: &str, dir: &Path) -> Value {
    let (status, out, err) = run(
        "vg",
        &[
            "explore",
            "--duration",
            "400",
            "--seed",
            seed,
            "--out",
            dir.to_str().expect("utf-8"),
            "--json",
        ],
        T,
    );
    assert!(status.success(), "{err}");
    serde_json::from_str(out.trim()).expect("one JSON object")
}

#[test]
fn explore_writes_its_files_and_a_seed_gives_the_same_graph() {
    let base = std::env::temp_dir().join(unique_prefix("explore"));
    let (a, b, c) = (base.join("a"), base.join("b"), base.join("c"));
    let v = explore("3", &a);
    for key in [
        "nodes",
        "links",
        "nonlinks",
        "components",
        "duration_s",
        "link_test",
        "growth",
    ] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    for key in ["tried", "succeeded", "rate"] {
        assert!(v["link_test"].get(key).is_some(), "link_test.{key} missing");
    }
    let nodes = v["nodes"].as_u64().expect("nodes");
    assert!(
        nodes >= 5,
        "400 s of exploration learns a few nodes: {nodes}"
    );
    assert!(
        v["links"].as_u64().expect("links") >= nodes - 1,
        "route learning links every new node"
    );
    assert_eq!(v["link_test"]["tried"], v["links"]);
    let growth = v["growth"].as_array().expect("growth");
    assert!(
        growth
            .windows(2)
            .all(|w| w[0]["t_s"].as_f64() <= w[1]["t_s"].as_f64())
    );
    for f in ["graph.bin", "graph.png", "growth.png"] {
        assert!(a.join(f).exists(), "{f} written");
    }
    explore("3", &b);
    let (ga, gb) = (
        std::fs::read(a.join("graph.bin")).expect("a"),
        std::fs::read(b.join("graph.bin")).expect("b"),
    );
    assert!(ga == gb, "the same seed gives a byte-identical graph.bin");
    explore("4", &c);
    let gc = std::fs::read(c.join("graph.bin")).expect("c");
    assert!(ga != gc, "another seed explores differently");
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn bad_input_exits_2_with_one_line() {
    let dir = std::env::temp_dir().join(unique_prefix("explore-bad"));
    let d = dir.to_str().expect("utf-8");
    for (args, want) in [
        (
            vec!["explore", "--out", d, "--strategy", "spiral"],
            "spiral",
        ),
        (
            vec!["explore", "--out", d, "--strategy", "fixed:0"],
            "fixed:0",
        ),
        (
            vec!["explore", "--out", d, "--duration", "-5"],
            "--duration",
        ),
        (
            vec!["explore", "--out", d, "--world", "worlds/none.toml"],
            "none.toml",
        ),
        (vec!["explore", "--duration", "5"], "--out"),
    ] {
        let (status, _, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_link_test_and_navigation_reach_their_targets_with_the_camera() {
    for world in ["worlds/triangles.toml", "worlds/hall.toml"] {
        let dir = std::env::temp_dir().join(unique_prefix("targets"));
        let d = dir.to_str().expect("utf-8");
        let (status, out, err) = run(
            "vg",
            &[
                "explore",
                "--world",
                world,
                "--duration",
                "3000",
                "--seed",
                "1",
                "--out",
                d,
                "--json",
            ],
            T,
        );
        assert!(status.success(), "{err}");
        let v: Value = serde_json::from_str(out.trim()).expect("JSON");
        let rate = v["link_test"]["rate"].as_f64().expect("rate");
        eprintln!(
            "{world}: {} nodes, {} links, link test {rate}",
            v["nodes"], v["links"]
        );
        assert!(rate >= 0.98, "{world}: link test {rate}");
        let (status, out, err) = run(
            "vg",
            &["eval", "navigation", "--dir", d, "--trials", "40", "--json"],
            T,
        );
        assert!(status.success(), "{err}");
        let n: Value = serde_json::from_str(out.trim()).expect("JSON");
        let success = n["success_rate"].as_f64().expect("rate");
        eprintln!(
            "{world}: navigation {success}, path efficiency {}",
            n["path_efficiency"]
        );
        assert!(success >= 0.95, "{world}: navigation {success}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn navigation_reports_and_refuses_bad_graphs() {
    let dir = std::env::temp_dir().join(unique_prefix("nav"));
    explore("5", &dir);
    let d = dir.to_str().expect("utf-8");
    let (status, out, err) = run(
        "vg",
        &["eval", "navigation", "--dir", d, "--trials", "5", "--json"],
        T,
    );
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(out.trim()).expect("JSON");
    for key in ["trials", "succeeded", "success_rate", "path_efficiency"] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    assert_eq!(v["trials"], 5);
    let rate = v["success_rate"].as_f64().expect("rate");
    assert!((0.0..=1.0).contains(&rate));

    let graph = dir.join("graph.bin");
    let good = std::fs::read(&graph).expect("graph.bin");
    let mut cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..good.len() / 3].to_vec(), "truncated"),
        (b"NOTAGRPH-and-more-bytes-here".to_vec(), "wrong magic"),
    ];
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x55;
    cases.push((flipped, "corrupted"));
    let mut newer = good.clone();
    newer[8] = 9;
    cases.push((newer, "version 9"));
    for (bytes, want) in cases {
        std::fs::write(&graph, &bytes).expect("write");
        let (status, _, err) = run(
            "vg",
            &["eval", "navigation", "--dir", d, "--trials", "1"],
            Duration::from_secs(60),
        );
        assert_eq!(status.code(), Some(2), "{want}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{want}: {err}");
        assert!(
            err.contains("graph.bin") && err.contains(want),
            "{want}: {err}"
        );
    }
    let (status, _, err) = run(
        "vg",
        &["eval", "navigation", "--dir", "/no/such/dir"],
        Duration::from_secs(60),
    );
    assert_eq!(status.code(), Some(2), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
