//! `vg graph export` as a user runs it: a learnt graph in networkx's node-link JSON (read
//! back by networkx itself where it is installed; `.ci/run` installs it), DOT and GraphML,
//! and bad input.

use std::time::Duration;

use serde_json::Value;
use vg_tests::{run, unique_prefix};

const T: Duration = Duration::from_secs(300);

#[test]
fn an_explored_graph_exports_to_json_dot_and_graphml() {
    let dir = std::env::temp_dir().join(unique_prefix("export"));
    let d = dir.to_str().expect("utf-8");
    let (status, out, err) = run(
        "vg",
        &[
            "explore",
            "--calibration-segments",
            "40",
            "--duration",
            "300",
            "--seed",
            "2",
            "--out",
            d,
            "--json",
        ],
        T,
    );
    assert!(status.success(), "{err}");
    let explored: Value = serde_json::from_str(out.trim()).expect("JSON");
    let (status, json, err) = run("vg", &["graph", "export", d, "--format", "json"], T);
    assert!(status.success(), "{err}");
    let v: Value = serde_json::from_str(&json).expect("node-link JSON");
    assert_eq!(v["directed"], false);
    let nodes = v["nodes"].as_array().expect("nodes");
    let links = v["links"].as_array().expect("links");
    assert_eq!(
        nodes.len() as u64,
        explored["nodes"].as_u64().expect("nodes")
    );
    let count = |kind: &str| links.iter().filter(|l| l["kind"] == kind).count() as u64;
    assert_eq!(count("link"), explored["links"].as_u64().expect("links"));
    assert_eq!(
        count("nonlink"),
        explored["nonlinks"].as_u64().expect("nonlinks")
    );
    for n in nodes {
        for key in [
            "id",
            "component",
            "t_s",
            "x_m",
            "y_m",
            "heading_deg",
            "rule",
        ] {
            assert!(n.get(key).is_some(), "{key} missing: {n}");
        }
    }
    // Every node is the learner's, so each names its rule, and the JSON of `vg explore`
    // counts them as the export does (the last third: after 200 of the 300 s).
    for rule in ["all_far", "learned_far", "reanchor"] {
        let taken = |late: bool| {
            nodes
                .iter()
                .filter(|n| n["rule"] == rule && (!late || n["t_s"].as_f64() > Some(200.0)))
                .count() as u64
        };
        let snapshots = &explored["snapshots"];
        assert_eq!(Some(taken(false)), snapshots[rule].as_u64(), "{rule}");
        assert_eq!(
            Some(taken(true)),
            snapshots["last_third"][rule].as_u64(),
            "{rule}"
        );
    }
    // The outside check: networkx reads what we wrote.
    let file = dir.join("graph.json");
    std::fs::write(&file, &json).expect("write");
    let script = format!(
        "import json, networkx as nx\n\
         g = nx.node_link_graph(json.load(open({:?})), edges='links')\n\
         print(g.number_of_nodes(), sum(1 for *_, k in g.edges(data='kind') if k == 'link'))",
        file.display().to_string()
    );
    match std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
    {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            let want = format!("{} {}", explored["nodes"], explored["links"]);
            assert_eq!(text.trim(), want, "networkx reads the graph");
        }
        Ok(o) => eprintln!(
            "networkx check skipped: {}",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => eprintln!("networkx check skipped: {e}"),
    }
    node_growth_counts_each_node_once(&dir, nodes);
    let out_file = dir.join("graph.graphml");
    let (status, _, err) = run(
        "vg",
        &[
            "graph",
            "export",
            d,
            "--format",
            "graphml",
            "--out",
            out_file.to_str().expect("utf-8"),
        ],
        T,
    );
    assert!(status.success(), "{err}");
    let xml = std::fs::read_to_string(&out_file).expect("graphml");
    assert_eq!(xml.matches("<node ").count(), nodes.len());
    assert_eq!(xml.matches("<edge ").count(), links.len());
    let (status, dot, err) = run("vg", &["graph", "export", d, "--format", "dot"], T);
    assert!(status.success(), "{err}");
    assert_eq!(dot.matches(" -- ").count(), links.len());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `scripts/node-growth.sh` on the explored folder: every node in one window, and as
/// many within t_d (and t_d / 2) of an earlier node as the exported poses give.
fn node_growth_counts_each_node_once(dir: &std::path::Path, nodes: &[Value]) {
    let run_json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).expect("run.json"))
            .expect("run.json is JSON");
    let t_d = run_json["t_d_m"].as_f64().expect("t_d_m");
    let mut by_time: Vec<(f64, f64, f64)> = nodes
        .iter()
        .map(|n| {
            let f = |k: &str| n[k].as_f64().expect("a recorded pose");
            (f("t_s"), f("x_m"), f("y_m"))
        })
        .collect();
    by_time.sort_by(|a, b| a.0.total_cmp(&b.0));
    let within = |limit: f64| {
        (1..by_time.len())
            .filter(|&k| {
                by_time[..k]
                    .iter()
                    .any(|m| (by_time[k].1 - m.1).hypot(by_time[k].2 - m.2) < limit)
            })
            .count()
    };
    let out = node_growth(&["100", dir.to_str().expect("utf-8")]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // "DIR: 0-100 s: N nodes; nearest earlier node: median M cm, within t_d A, within t_d / 2 B;
    //  taken by all_far C, learned_far D, reanchor E"
    let field = |line: &str, key: &str| -> usize {
        let rest = &line[line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len()..];
        let digits: String = rest
            .trim_start()
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        digits
            .parse()
            .unwrap_or_else(|_| panic!("a count after {key} in {line}"))
    };
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        !lines.is_empty() && lines.len() <= 4,
        "300 s in windows of 100 s (a node at 300 s in a fourth): {text}"
    );
    let sum = |key: &str| lines.iter().map(|l| field(l, key)).sum::<usize>();
    assert_eq!(sum(" s: "), nodes.len(), "{text}");
    assert_eq!(sum("within t_d "), within(t_d), "{text}");
    assert_eq!(sum("within t_d / 2 "), within(t_d / 2.0), "{text}");
    let taken = |rule: &str| nodes.iter().filter(|n| n["rule"] == rule).count();
    for rule in ["all_far", "learned_far", "reanchor"] {
        assert_eq!(sum(&format!("{rule} ")), taken(rule), "{rule}: {text}");
    }
}

#[test]
fn exporting_a_missing_or_damaged_graph_exits_2_with_one_line() {
    let dir = std::env::temp_dir().join(unique_prefix("export-bad"));
    std::fs::create_dir_all(&dir).expect("dir");
    std::fs::write(dir.join("graph.bin"), b"not a graph").expect("write");
    for args in [
        vec!["graph", "export", "/no/such/dir"],
        vec!["graph", "export", dir.to_str().expect("utf-8")],
        vec!["graph", "export", "/tmp", "--format", "svg"],
    ] {
        let (status, out, err) = run("vg", &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `scripts/node-growth.sh` given a wrong window, a folder that is no run's, a run.json
/// without t_d or a damaged graph (`vg graph export`'s own line): one line and status 2.
#[test]
fn node_growth_refuses_bad_input_with_one_line() {
    let dir = std::env::temp_dir().join(unique_prefix("growth-bad"));
    std::fs::create_dir_all(&dir).expect("dir");
    std::fs::write(dir.join("graph.bin"), b"not a graph").expect("write");
    let d = dir.to_str().expect("utf-8");
    let cases: [(&[&str], Option<&str>); 6] = [
        (&[], None),
        (&["x", d], None),
        (&["0", d], None),
        (&["100", "/no/such/dir"], None),
        (&["100", d], Some("{\"world\": \"w\"}")),
        (&["100", d], Some("{\"t_d_m\": 0.07}")),
    ];
    for (args, run_json) in cases {
        if let Some(text) = run_json {
            std::fs::write(dir.join("run.json"), text).expect("write");
        }
        let out = node_growth(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `scripts/node-growth.sh ARGS` with this build's `vg`.
fn node_growth(args: &[&str]) -> std::process::Output {
    std::process::Command::new("bash")
        .arg(vg_tests::workspace().join("scripts/node-growth.sh"))
        .args(args)
        .env("VG", vg_tests::bin("vg"))
        .output()
        .expect("bash")
}
