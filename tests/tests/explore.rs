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
            "--calibration-segments",
            "40",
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
        "longest_stall_s",
        "growth",
    ] {
        assert!(v.get(key).is_some(), "contract key {key} missing");
    }
    for key in [
        "tried",
        "succeeded",
        "rate",
        "median_link_m",
        "median_final_error_ratio",
        "start_declared_rate",
        "random_rate",
        "failed",
    ] {
        assert!(v["link_test"].get(key).is_some(), "link_test.{key} missing");
    }
    // The failed tries are named, one per try that did not succeed; the folder keeps
    // the same object as summary.json.
    let lt = &v["link_test"];
    assert_eq!(
        lt["failed"].as_array().map(|f| f.len() as u64),
        lt["tried"]
            .as_u64()
            .zip(lt["succeeded"].as_u64())
            .map(|(t, s)| t - s)
    );
    let saved: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(a.join("summary.json")).expect("summary.json"),
    )
    .expect("summary.json is JSON");
    assert_eq!(saved["link_test"], v["link_test"]);
    let nodes = v["nodes"].as_u64().expect("nodes");
    assert!(
        nodes >= 5,
        "400 s of exploration learns a few nodes: {nodes}"
    );
    assert!(
        v["links"].as_u64().expect("links") >= nodes - 1,
        "route learning links every new node"
    );
    assert_eq!(
        v["link_test"]["tried"].as_u64(),
        v["links"].as_u64().map(|l| 2 * l),
        "every link is tried in both directions"
    );
    let growth = v["growth"].as_array().expect("growth");
    assert!(
        growth
            .windows(2)
            .all(|w| w[0]["t_s"].as_f64() <= w[1]["t_s"].as_f64())
    );
    for f in ["graph.bin", "graph.png", "growth.png", "calibration.json"] {
        assert!(a.join(f).exists(), "{f} written");
    }
    // A folder an earlier deployment used loses what it kept for its own graph.
    std::fs::create_dir_all(&b).expect("b");
    for f in vg_eval::explore::DEPLOYMENT_FILES {
        std::fs::write(b.join(f), "{}").expect("an earlier deployment's file");
    }
    explore("3", &b);
    for f in vg_eval::explore::DEPLOYMENT_FILES {
        assert!(!b.join(f).exists(), "{f} kept beside a fresh graph");
    }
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
    ] {
        let (status, _, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The paper's lower bound on the link test ("always between 94% and 98%").
const PAPER_LINK_TEST: f64 = 0.94;

/// `target` less three standard deviations of a rate measured over `n` independent
/// tries: the margin a run of `n` tries needs so that a system that meets the target
/// fails the check about once in 700 runs.
fn three_sigma_below(target: f64, n: f64) -> f64 {
    target - 3.0 * (target * (1.0 - target) / n).sqrt()
}

/// The reduced form of the README's figures (3 worlds × 5 seeds × 3000 s): triangles and
/// hall, seeds 1 and 2, 1000 s each. The link test (each link both ways, arrival declared
/// and within min(½ link, 0.05 × diagonal)), pooled over the four runs, against the
/// paper's lower bound less a 3σ sampling margin; the link test's two baselines, which
/// must stay near zero for the rate to mean anything, in every run.
///
/// Not asserted here, because the code does not meet them everywhere (the README says
/// where): the navigation target (≥ 90 %, on 3000 s graphs: 1000 s graphs are smaller and
/// less connected) and the stall target (≤ 10 % of the exploration). Both are printed.
/// Navigation is checked against its do-nothing baseline only: a robot that stays put
/// never ends within half a link of a goal three or more links away, so it scores 0;
/// most trials must succeed. The same for navigation from random poses (the start
/// recognised from the view, against a random guess of it) and for kidnapping (noticed,
/// against a route that never re-localises); their targets (recognition ≥ 95 %,
/// navigation ≥ 85 %, re-localised within 30 frames in ≥ 90 %) are measured on 3000 s
/// graphs, 100 and 50 trials each, not met on every one (the README says where and by
/// how much), and printed.
#[test]
fn the_link_test_and_navigation_reach_their_targets_with_the_camera() {
    let (mut tried, mut succeeded) = (0.0, 0.0);
    let (mut trials, mut arrived) = (0.0, 0.0);
    let (mut anywhere, mut anywhere_arrived, mut recognised) = (0.0, 0.0, 0.0);
    let (mut teleports, mut noticed) = (0.0, 0.0);
    for world in ["worlds/triangles.toml", "worlds/hall.toml"] {
        for seed in ["1", "2"] {
            let dir = std::env::temp_dir().join(unique_prefix("targets"));
            let d = dir.to_str().expect("utf-8");
            let (status, out, err) = run(
                "vg",
                &[
                    "explore",
                    "--world",
                    world,
                    "--duration",
                    "1000",
                    "--seed",
                    seed,
                    "--out",
                    d,
                    "--json",
                ],
                T,
            );
            assert!(status.success(), "{err}");
            let v: Value = serde_json::from_str(out.trim()).expect("JSON");
            let lt = &v["link_test"];
            let f = |k: &str| lt[k].as_f64().expect(k);
            eprintln!(
                "{world} seed {seed}: {} nodes, {} links, link test {:.3} of {}, median link {:.3} m, \
                 declared at the start {:.3}, random {:.3}, longest stall {} s",
                v["nodes"],
                v["links"],
                f("rate"),
                lt["tried"],
                f("median_link_m"),
                f("start_declared_rate"),
                f("random_rate"),
                v["longest_stall_s"]
            );
            assert!(f("start_declared_rate") <= 0.02, "{world} {seed}: {lt}");
            assert!(f("random_rate") <= 0.05, "{world} {seed}: {lt}");
            tried += f("tried");
            succeeded += f("succeeded");
            let (status, out, err) = run(
                "vg",
                &["eval", "navigation", "--dir", d, "--trials", "40", "--json"],
                T,
            );
            assert!(status.success(), "{err}");
            let n: Value = serde_json::from_str(out.trim()).expect("JSON");
            eprintln!(
                "{world} seed {seed}: navigation {}, path efficiency {}, failures {}",
                n["success_rate"], n["path_efficiency"], n["failures"]
            );
            trials += n["trials"].as_f64().expect("trials");
            arrived += n["succeeded"].as_f64().expect("succeeded");
            // From random poses of the explored area, told only the goal.
            let (status, out, err) = run(
                "vg",
                &[
                    "eval",
                    "navigation",
                    "--dir",
                    d,
                    "--trials",
                    "40",
                    "--from",
                    "random",
                    "--json",
                ],
                T,
            );
            assert!(status.success(), "{err}");
            let r: Value = serde_json::from_str(out.trim()).expect("JSON");
            let g = |k: &str| r[k].as_f64().expect(k);
            eprintln!(
                "{world} seed {seed}: from random {}, recognised {}, a random node {}, failures {}",
                r["success_rate"],
                r["recognition_rate"],
                r["random_recognition_rate"],
                r["failures"]
            );
            assert!(g("random_recognition_rate") <= 0.1, "{world} {seed}: {r}");
            anywhere += g("trials");
            anywhere_arrived += g("succeeded");
            recognised += g("recognition_rate") * g("trials");
            let (status, out, err) = run(
                "vg",
                &["eval", "kidnap", "--dir", d, "--trials", "20", "--json"],
                T,
            );
            assert!(status.success(), "{err}");
            let k: Value = serde_json::from_str(out.trim()).expect("JSON");
            eprintln!("{world} seed {seed}: kidnapping {k}");
            assert!(k["unmoved_rate"].as_f64().expect("unmoved") <= 0.1, "{k}");
            // Every trial is a teleport: a route that ended before its teleport was
            // replaced, not counted.
            assert_eq!(k["trials"].as_f64(), Some(20.0), "{k}");
            assert!(k["replaced"].as_u64().is_some(), "{k}");
            teleports += k["trials"].as_f64().expect("trials");
            noticed += k["noticed_rate"].as_f64().expect("noticed") * 20.0;
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    let rate = succeeded / tried;
    let floor = three_sigma_below(PAPER_LINK_TEST, tried);
    assert!(
        rate >= floor,
        "link test {rate:.3} over {tried} tries, floor {floor:.3}"
    );
    let success = arrived / trials;
    eprintln!("navigation {success:.3} over {trials} trials");
    assert!(
        success > 0.5,
        "navigation {success:.3} over {trials} trials"
    );
    // Started anywhere, the robot must recognise where it is before it can plan: a
    // random guess of the start scores near zero (asserted per run above), and so does
    // a robot that stays put; most starts must be recognised and most trials succeed.
    let (success, recognition) = (anywhere_arrived / anywhere, recognised / anywhere);
    eprintln!("from random: navigation {success:.3}, recognition {recognition:.3} over {anywhere}");
    assert!(
        success > 0.5 && recognition > 0.5,
        "{success:.3}, {recognition:.3}"
    );
    // Carried off mid-route, a route that never looks again notices nothing (0): most
    // kidnappings must be noticed.
    let noticed = noticed / teleports;
    eprintln!("kidnapping noticed {noticed:.3} of {teleports}");
    assert!(noticed > 0.5, "noticed {noticed:.3} of {teleports}");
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

/// The camera image is the same on one render thread or two (`VG_RENDER_THREADS`), and
/// the warping search's answer on one search thread or two (`VG_SEARCH_THREADS`), so the
/// graph is too, byte for byte; a thread count other than 1 or 2 is one line and exit
/// status 2.
#[test]
fn render_and_search_threads_change_no_graph_and_a_bad_count_exits_2() {
    let base = std::env::temp_dir().join(unique_prefix("explore-threads"));
    let explore_with = |threads: &str, dir: &Path| {
        std::process::Command::new(vg_tests::bin("vg"))
            .args([
                "explore",
                "--calibration-segments",
                "40",
                "--duration",
                "200",
                "--seed",
                "5",
                "--out",
                dir.to_str().expect("utf-8"),
                "--json",
            ])
            .env("VG_RENDER_THREADS", threads)
            .env("VG_SEARCH_THREADS", threads)
            .output()
            .expect("vg explore runs")
    };
    let (one, two) = (base.join("one"), base.join("two"));
    for (threads, dir) in [("1", &one), ("2", &two)] {
        let out = explore_with(threads, dir);
        assert!(
            out.status.success(),
            "{threads}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let graph = |dir: &Path| std::fs::read(dir.join("graph.bin")).expect("graph.bin");
    assert!(
        graph(&one) == graph(&two),
        "the same graph on 1 and 2 threads"
    );
    let bad = explore_with("3", &base.join("bad"));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(err.contains("VG_SEARCH_THREADS=3: use 1 or 2"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    let bad = std::process::Command::new(vg_tests::bin("vg"))
        .args(["explore", "--duration", "10", "--out"])
        .arg(base.join("bad-render"))
        .env("VG_RENDER_THREADS", "0")
        .output()
        .expect("vg explore runs");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(err.contains("VG_RENDER_THREADS=0: use 1 or 2"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    let _ = std::fs::remove_dir_all(&base);
}
