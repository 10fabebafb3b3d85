//! Hostile samples: malformed samples on every topic of a running realtime deployment,
//! at ten times each topic's rate, from `vg topic inject` as a user runs it. No process
//! crashes or restarts, the loop keeps its frame rate, and every stage counts what it
//! refused on the diagnostics topic, which `vg trace` shows.

use std::time::Duration;

use vg_tests::{Proc, alive, launch, run, unique_prefix};

/// `vg trace --seconds S --json` on `prefix`.
fn trace(prefix: &str, seconds: &str) -> serde_json::Value {
    let (status, out, err) = run(
        "vg",
        &["trace", "--prefix", prefix, "--seconds", seconds, "--json"],
        Duration::from_secs(120),
    );
    assert!(status.success(), "vg trace: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("trace JSON {e}: {out}"))
}

fn stage<'a>(trace: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    trace["counters"]
        .as_array()
        .and_then(|rows| rows.iter().find(|r| r["stage"] == name))
        .unwrap_or_else(|| panic!("no counters of {name} in {trace}"))
}

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn realtime_loop_survives_malformed_samples_on_every_topic() {
    let prefix = unique_prefix("hostile");
    let dir = std::env::temp_dir().join(&prefix);
    let deployment = launch("launch/sim.toml", "realtime", &prefix, &dir);
    // The loop running: a clean trace is the baseline.
    std::thread::sleep(Duration::from_secs(5));
    let clean = trace(&prefix, "8");
    let children = deployment.children();
    assert_eq!(
        children.len(),
        4,
        "sim, unwarp, homing, graph: {children:?}"
    );

    let injector = Proc::start(
        "vg",
        &[
            "topic",
            "inject",
            "--prefix",
            &prefix,
            "--seconds",
            "60",
            "--factor",
            "10",
            "--seed",
            "7",
            "--json",
        ],
    );
    std::thread::sleep(Duration::from_secs(15));
    let during = trace(&prefix, "8");
    let (status, out, err) = injector.wait_output(Duration::from_secs(180));
    assert!(status.success(), "vg topic inject: {err}");
    let report: serde_json::Value = serde_json::from_str(&out).expect("inject JSON");
    // The figure: at least 100 000 malformed samples across all topics.
    let sent = num(&report["sent"]);
    assert!(sent >= 100_000.0, "only {sent} samples injected");
    let sent_on = |topics: &[&str]| -> f64 {
        report["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .filter(|t| topics.iter().any(|n| t["topic"] == *n))
            .map(|t| num(&t["sent"]))
            .sum()
    };
    let after = trace(&prefix, "3");

    // No process crashed or was restarted.
    for (pid, name) in &children {
        assert!(alive(*pid), "{name} ({pid}) died");
    }
    assert_eq!(deployment.children(), children, "a process was restarted");
    for name in ["sim", "unwarp", "homing", "graph"] {
        assert_eq!(
            num(&stage(&after, name)["restarts"]),
            0.0,
            "{name} restarted"
        );
    }

    // The loop kept its rate: within 10 % of the clean run's (the figure), and
    // dropped no more frames than that.
    let (r0, r1) = (num(&clean["rate_hz"]), num(&during["rate_hz"]));
    assert!(r0 > 20.0, "the clean loop ran at {r0} Hz");
    assert!(
        (r1 - r0).abs() <= 0.1 * r0,
        "{r1} Hz under garbage, {r0} Hz clean"
    );
    let (f0, f1) = (num(&clean["frames"]), num(&during["frames"]));
    assert!(f1 >= 0.9 * f0, "{f1} frames under garbage, {f0} clean");
    assert!(num(&during["dropped"]) <= 0.1 * f1, "{during}");

    // Every stage counted what it refused. Two thirds of the garbage (every byte
    // random, or all but the version) can never pass a check; a sample goes uncounted
    // only when it was overwritten in a full queue before the stage looked, which is
    // why the bound is half of what was sent on the stage's inputs, not two thirds.
    // A stage's inputs are the topics the table says its process subscribes to.
    let stages = [
        ("sim", "vg-driver-sim"),
        ("unwarp", "vg-unwarp"),
        ("homing", "vg-homing"),
        ("graph", "vg-graph"),
    ];
    let inputs = stages.map(|(name, exe)| {
        let topics: Vec<&str> = vg_interfaces::topics::TABLE
            .iter()
            .filter(|t| t.subscribers.contains(&exe))
            .map(|t| t.name)
            .collect();
        (name, topics)
    });
    for (name, topics) in inputs {
        let s = stage(&after, name);
        let rejected = num(&s["rejected"]);
        let on_inputs = sent_on(&topics);
        assert!(
            rejected >= 0.5 * on_inputs,
            "{name} counted {rejected} refused of {on_inputs} sent on {topics:?}"
        );
        assert!(
            num(&stage(&during, name)["rejected_during"]) > 0.0,
            "{during}"
        );
    }
    drop(deployment);
}
