//! `vg world show` / `vg world render` as a user runs them: every shipped world renders,
//! and malformed worlds, wrong flags and unwritable paths exit 2 with one line.

use std::path::PathBuf;
use std::time::Duration;

use vg_tests::{run, unique_prefix, workspace};

const T: Duration = Duration::from_secs(60);

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(unique_prefix(name));
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

fn shipped_worlds() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(workspace().join("worlds"))
        .expect("worlds/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 1000)
}

#[test]
fn every_shipped_world_shows_and_renders() {
    let dir = scratch("worlds");
    let worlds = shipped_worlds();
    assert!(worlds.len() >= 3, "{worlds:?}");
    for w in worlds {
        let name = w
            .file_stem()
            .and_then(|s| s.to_str())
            .expect("name")
            .to_owned();
        let top = dir.join(format!("{name}-top.png"));
        let (status, out, err) = run(
            "vg",
            &[
                "world",
                "show",
                w.to_str().expect("utf-8"),
                "--png",
                top.to_str().expect("utf-8"),
                "--json",
            ],
            T,
        );
        assert!(status.success(), "{name}: {err}");
        assert!(is_png(&top), "{name}: no PNG");
        let summary: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
        assert!(summary["diagonal_m"].as_f64().is_some_and(|d| d > 0.0));
        // Render at the world's own start pose.
        let s = &summary["start"];
        let at = format!(
            "{},{},{}",
            s[0].as_f64().expect("x"),
            s[1].as_f64().expect("y"),
            s[2].as_f64().expect("deg")
        );
        let view = dir.join(format!("{name}-view.png"));
        let (status, _, err) = run(
            "vg",
            &[
                "world",
                "render",
                w.to_str().expect("utf-8"),
                "--at",
                &at,
                "--png",
                view.to_str().expect("utf-8"),
                "--noise",
                "3",
                "--tilt",
                "4",
            ],
            T,
        );
        assert!(status.success(), "{name}: {err}");
        assert!(is_png(&view), "{name}: no view PNG");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `vg world show` on `text` and returns its exit code and stderr.
fn show_text(text: &str) -> (Option<i32>, String) {
    let dir = scratch("bad");
    let file = dir.join("broken.toml");
    std::fs::write(&file, text).expect("write");
    let png = dir.join("x.png");
    let (status, _, err) = run(
        "vg",
        &[
            "world",
            "show",
            file.to_str().expect("utf-8"),
            "--png",
            png.to_str().expect("utf-8"),
        ],
        T,
    );
    assert!(!png.exists(), "nothing is written for a bad world");
    let _ = std::fs::remove_dir_all(&dir);
    (status.code(), err)
}

const ARENA: &str = "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\nwall_texture = \"plain\"\nfloor_grey = 0.25\nsky_grey = 0.9\n";

fn assert_one_clear_line(code: Option<i32>, err: &str, wants: &[&str]) {
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for w in wants {
        assert!(err.contains(w), "`{w}` missing from: {err}");
    }
}

#[test]
fn an_unknown_key_is_named_with_file_and_line() {
    let (code, err) = show_text(&format!("{ARENA}floor_gray = 0.3\n"));
    assert_one_clear_line(code, &err, &["broken.toml:9", "floor_gray"]);
}

#[test]
fn a_polygon_of_two_vertices_is_named() {
    let (code, err) = show_text(&format!(
        "{ARENA}\n[[obstacle]]\nvertices = [[0.2, 0.2], [0.3, 0.3]]\nheight = 0.1\ngrey = 0.5\n"
    ));
    assert_one_clear_line(
        code,
        &err,
        &["broken.toml:11", "obstacle[0].vertices", "3 vertices"],
    );
}

#[test]
fn broken_toml_is_named() {
    let (code, err) = show_text("[arena\nwidth = 1.0\n");
    assert_one_clear_line(code, &err, &["broken.toml:1:"]);
    let (code, err) = show_text(&format!("{ARENA}[start]\npose = [0.5, \"north\", 0]\n"));
    assert_one_clear_line(code, &err, &["broken.toml:10"]);
}

#[test]
fn missing_files_wrong_flags_and_bad_poses_exit_2() {
    let dir = scratch("flags");
    let png = dir.join("x.png");
    let png = png.to_str().expect("utf-8");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["world", "show", "worlds/nope.toml", "--png", png],
            "nope.toml",
        ),
        (
            vec!["world", "show", "--png", "/no/such/folder/x.png"],
            "/no/such/folder",
        ),
        (
            vec!["world", "render", "--at", "0.5,0.5", "--png", png],
            "--at",
        ),
        (
            vec!["world", "render", "--at", "0.01,0.5,0", "--png", png],
            "not free",
        ),
        (
            vec![
                "world",
                "render",
                "--at",
                "0.5,0.5,0",
                "--png",
                png,
                "--ring",
                "2",
            ],
            "ring",
        ),
        (
            vec![
                "world",
                "render",
                "--at",
                "0.5,0.5,0",
                "--png",
                png,
                "--tilt",
                "80",
            ],
            "tilt",
        ),
        (vec!["world", "frobnicate"], "frobnicate"),
    ];
    for (args, want) in cases {
        let (status, _, err) = run("vg", &args, T);
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
