//! Golden outputs: `vg explore` for {triangles, hall, open} × seeds 1–2 × 600 s, and 30
//! navigation trials on the first, must write the very graph.bin and print the very
//! JSON pinned here, byte for byte. A refactor keeps them; a deliberate change of the science regenerates them in its own
//! commit, saying why:
//!
//! ```text
//! VG_GOLDEN_PRINT=1 cargo nextest run -p vg-tests --test golden --no-capture
//! ```
//!
//! prints the table to paste below (and still fails while it differs).

use std::path::Path;
use std::time::Duration;

use sha2::{Digest, Sha256};
use vg_tests::{run, unique_prefix, world};

/// `vg eval navigation --trials 30 --json` on the triangles seed-1 folder: the trials
/// drive the same machine, so they are pinned too.
const GOLDEN_NAVIGATION: &str = "3ef6a5ac302bd635c70e91e953b90e0d1001fecb9f759e5656be407e1991cc43";

/// (world, seed, sha256 of graph.bin, sha256 of the `--json` output).
const GOLDEN: &[(&str, u64, &str, &str)] = &[
    (
        "triangles",
        1,
        "79cdab5301f9e8f0ae7578afc863247719694e065a0d23180c19161cca95e365",
        "77bccb403df4db8d0ab8d7216affac88934ec9c97a1679d878184400ea06e7b1",
    ),
    (
        "triangles",
        2,
        "580b87e175738a73ec131857731d28bc2972183575ae9cfb64a56f20f45a3b55",
        "88f3419bbc6ae5e801e01969d0bd7c3063aa2bdf0050f96c87df0fe51ddfc42c",
    ),
    (
        "hall",
        1,
        "ee3c3db37950d44778c5a098dd3574487330ceeec989b08a2948099fcd2e0516",
        "2e73d123cd7f9aff3214715a5165f318a85625d292413649c3c939ec6fc0b93e",
    ),
    (
        "hall",
        2,
        "2de3294bb6664e4d203535373c84b161ce0ffaeae71a4fc3c68058bdad21e0ba",
        "4db575672d385fdc5d9139544842dcf7a9b9ca0e38d68bd0f217aeb386e651cc",
    ),
    (
        "open",
        1,
        "c46dc6af07a538b3fb4de982e40ef10eff502d08b41088dd958b83069af8a483",
        "c6959e74573fb3a74558efdc3fc9e76d651d403543b58ceb2ae8516e027645f9",
    ),
    (
        "open",
        2,
        "61feeca885580fa57b3aa1e1cf9fb95347e5b6e084b126e326b25cf805291213",
        "75b2124fa6abffc1b15e65936f2eaaabd4d337c20c95f4bd596210424e2a1b64",
    ),
];

fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Runs one golden exploration; returns the two digests.
fn explore(name: &str, seed: u64, dir: &Path) -> (String, String) {
    let world = world(&format!("{name}.toml"));
    let seed = seed.to_string();
    let (status, out, err) = run(
        "vg",
        &[
            "explore",
            "--world",
            world.to_str().expect("utf-8"),
            "--duration",
            "600",
            "--seed",
            &seed,
            "--out",
            dir.to_str().expect("utf-8"),
            "--json",
        ],
        Duration::from_secs(900),
    );
    assert!(status.success(), "{name} seed {seed}: {err}");
    let graph = std::fs::read(dir.join("graph.bin")).expect("graph.bin written");
    (sha256(&graph), sha256(out.as_bytes()))
}

#[test]
fn explore_writes_the_golden_graphs_and_json() {
    let base = std::env::temp_dir().join(unique_prefix("golden"));
    let mut table = String::new();
    let mut wrong = Vec::new();
    for &(name, seed, graph, json) in GOLDEN {
        let (g, j) = explore(name, seed, &base.join(format!("{name}{seed}")));
        table += &format!(
            "    (\n        \"{name}\",\n        {seed},\n        \"{g}\",\n        \"{j}\",\n    ),\n"
        );
        if g != graph {
            wrong.push(format!("{name} seed {seed}: graph.bin {g}, pinned {graph}"));
        }
        if j != json {
            wrong.push(format!("{name} seed {seed}: JSON {j}, pinned {json}"));
        }
    }
    let dir = base.join("triangles1");
    let (status, out, err) = run(
        "vg",
        &[
            "eval",
            "navigation",
            "--dir",
            dir.to_str().expect("utf-8"),
            "--trials",
            "30",
            "--json",
        ],
        Duration::from_secs(600),
    );
    assert!(status.success(), "vg eval navigation: {err}");
    let n = sha256(out.as_bytes());
    table += &format!("navigation: {n}\n");
    if n != GOLDEN_NAVIGATION {
        wrong.push(format!("navigation JSON {n}, pinned {GOLDEN_NAVIGATION}"));
    }
    let _ = std::fs::remove_dir_all(&base);
    if std::env::var_os("VG_GOLDEN_PRINT").is_some() {
        println!("{table}");
    }
    assert!(
        wrong.is_empty(),
        "golden outputs changed:\n{}",
        wrong.join("\n")
    );
}
