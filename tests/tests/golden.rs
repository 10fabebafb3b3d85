//! Golden outputs: `vg explore` for {triangles, hall, open} × seeds 1–2 × 600 s (after a
//! 100-segment calibration drive), and 30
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
const GOLDEN_NAVIGATION: &str = "02ecd93204f1ee585f526039e3b92b14bb9b6273881ecdf94cbbe0f8d19e8860";

/// (world, seed, sha256 of graph.bin, sha256 of the `--json` output).
const GOLDEN: &[(&str, u64, &str, &str)] = &[
    (
        "triangles",
        1,
        "2873b75bdab5503b9053d8bef1c1cdbac97ff9f0eb821f7de4768c0c5bdfcb66",
        "92201852cdd83334de3ba61e93a06f95448294e7c6e216e54c3275400199360d",
    ),
    (
        "triangles",
        2,
        "640883b85953210cf7613ad14481ed57e620b2bfa3dc99ba7815d17de9e8e5d0",
        "f85a8574d950b10187460f08a95ae86611f6c25d34d6b517e499a2960e3ff3ff",
    ),
    (
        "hall",
        1,
        "0a58b079203cfa63d8021ea9a297451930c957a6eebfaec3220fcae012ef8c2c",
        "65aa536a2be13d38e568b41ba8360dba3a66b7e4a40dc8bdf6d14d744883b382",
    ),
    (
        "hall",
        2,
        "9f4b964b18f573a59174aaea38b18cdfe0c20fd7b8b28b222dc48811b113fef4",
        "f816f7833c08bad48d0664f83c16370d8a733fea0452eded065e1d0edc9e220b",
    ),
    (
        "open",
        1,
        "f26aca6aad2b6e4da5f99473565defa3aa4af58c903cf188355751c1213e42b2",
        "48f5532e8f62c1da6ce66e020b8625acfe742eaa00b49542ee36cde33388ca6d",
    ),
    (
        "open",
        2,
        "36cb872f310ccd06f627c418c1469e56397b2a41e564ec5af9356cb0dd041fc1",
        "cc42fccb15d44f49ab2421c14a00d657b3becfc45ad6b05f7699c0874c8f46db",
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
            "--calibration-segments",
            "100",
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
