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
        "bc02aac78a94471d4fe593a074667f71544e35d54ed4c7fa28e4afacf3d027e6",
        "5162ae7843994a99fa04606eb1b5c2646c5a98eef7dd462736e6ac8fac5eb9ff",
    ),
    (
        "triangles",
        2,
        "31f5390a5044e0766f203e939780b729e115786c3d691400d8684b176df7c219",
        "4973e86953caabcf00039e4531bff4abfbef1f63ffcab4cdaa4bef20b4c80761",
    ),
    (
        "hall",
        1,
        "449d2e087c97f5bcf6bf269dbb9559b1d027d9ad72bf90d8cd72cfaaead3cfa8",
        "518a8b60ff32e36629ce11b4e60f5ac7646a6fdb444121fbc6f11f2796477165",
    ),
    (
        "hall",
        2,
        "505e21c5e73a673c089d53e282d452e1df476d47a166d2f731c22b222eb1fb35",
        "4f101c3714dac4b76c376fcf216b8268e766189db149b8791c0a5085e7d058d5",
    ),
    (
        "open",
        1,
        "0a82777d2561da973985a02fc1a1514745fb1110cafd338f5ca22ff53f695e71",
        "0052bfbaf6dbabd2704391c19d0f5e3ed32115864e517895ab8da55dff7c6f60",
    ),
    (
        "open",
        2,
        "10c980fd9b9e3fb5045cff9c87842941d6fc943293a84537378d2f85e64876a0",
        "3504808e6761b2f8261bd1cf87049e0ee8d1c970976873a05ccfe539111acfe1",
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
