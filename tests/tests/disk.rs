//! A disk that refuses the output: a full file system (a small tmpfs) or a read-only
//! `--out` (a read-only bind mount — CI runs as root, so `chmod` would prove nothing).
//! Each time: one line, exit 1, the last good files intact, no temporary file left,
//! and the graph committed so far readable. Mounting needs root; without it these
//! tests say so and pass vacuously.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use vg_graph::ViewGraph;
use vg_tests::{quick_calibration, run, unique_prefix};

/// Whether this process runs as root (`/proc/self` belongs to its effective uid).
fn is_root() -> bool {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").is_ok_and(|m| m.uid() == 0)
}

/// A mount point of this test, unmounted (lazily) when dropped.
struct Mount(PathBuf);

impl Mount {
    fn tmpfs(name: &str, size: &str) -> Option<Mount> {
        if !is_root() {
            eprintln!("skipped: mounting a tmpfs needs root");
            return None;
        }
        let dir = std::env::temp_dir().join(unique_prefix(name));
        std::fs::create_dir_all(&dir).expect("mount point");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .expect("mount")
            .success();
        assert!(ok, "mounting a tmpfs at {}", dir.display());
        Some(Mount(dir))
    }

    /// `source` seen read-only at a new mount point.
    fn read_only(name: &str, source: &Path) -> Option<Mount> {
        if !is_root() {
            eprintln!("skipped: a bind mount needs root");
            return None;
        }
        let dir = std::env::temp_dir().join(unique_prefix(name));
        std::fs::create_dir_all(&dir).expect("mount point");
        let bind = |args: &[&str]| {
            Command::new("mount")
                .args(args)
                .arg(source)
                .arg(&dir)
                .status()
                .expect("mount")
                .success()
        };
        assert!(bind(&["--bind"]), "bind mount");
        let m = Mount(dir);
        let ok = Command::new("mount")
            .args(["-o", "remount,ro,bind"])
            .arg(&m.0)
            .status()
            .expect("remount")
            .success();
        assert!(ok, "remount read-only");
        Some(m)
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Files of `dir` a writer left half-done.
fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(".tmp"))
                .collect()
        })
        .unwrap_or_default()
}

/// Fills the file system of `dir` to the last byte.
fn fill(dir: &Path) {
    use std::io::Write;
    let mut f = std::fs::File::create(dir.join("filler")).expect("filler");
    let block = vec![0u8; 4096];
    while f.write_all(&block).is_ok() {}
    while f.write_all(&[0]).is_ok() {}
}

fn explore(out: &Path, calibration: &Path, seconds: &str) -> (bool, i32, String) {
    let (status, _, stderr) = run(
        "vg",
        &[
            "explore",
            "--duration",
            seconds,
            "--calibration",
            s(calibration),
            "--out",
            s(out),
        ],
        Duration::from_secs(300),
    );
    (status.success(), status.code().unwrap_or(-1), stderr)
}

/// The last line of stderr (the command's own).
fn last_line(stderr: &str) -> &str {
    stderr.lines().last().unwrap_or("")
}

#[test]
fn vg_explore_on_a_full_disk_keeps_the_last_good_graph() {
    let Some(disk) = Mount::tmpfs("disk-full", "2m") else {
        return;
    };
    let calibration = quick_calibration(&std::env::temp_dir().join(unique_prefix("disk-cal")));
    let out = disk.0.join("out");
    let (ok, _, stderr) = explore(&out, &calibration, "100");
    assert!(ok, "with room: {stderr}");
    let good = std::fs::read(out.join("graph.bin")).expect("graph.bin");
    fill(&disk.0);
    // A longer exploration, a larger graph: its graph.bin cannot be written.
    let (ok, code, stderr) = explore(&out, &calibration, "300");
    assert!(!ok);
    assert_eq!(code, 1, "{stderr}");
    let line = last_line(&stderr);
    assert!(
        line.starts_with("vg: ") && line.contains("No space left"),
        "{stderr}"
    );
    assert_eq!(
        line.matches("No space left").count(),
        1,
        "said once: {line}"
    );
    assert_eq!(
        std::fs::read(out.join("graph.bin")).expect("graph.bin"),
        good,
        "the last good graph.bin is intact"
    );
    assert!(temporaries(&out).is_empty(), "{:?}", temporaries(&out));
    ViewGraph::load(&out.join("graph.bin"), 72).expect("and reads");
}

#[test]
fn a_read_only_out_is_refused_before_any_work_and_nothing_is_touched() {
    let source = std::env::temp_dir().join(unique_prefix("disk-ro-src"));
    let calibration = quick_calibration(&source);
    let (ok, _, stderr) = explore(&source.join("out"), &calibration, "60");
    assert!(ok, "{stderr}");
    let before = std::fs::read(source.join("out/graph.bin")).expect("graph.bin");
    let Some(ro) = Mount::read_only("disk-ro", &source) else {
        return;
    };
    let out = ro.0.join("out");
    let (ok, code, stderr) = explore(&out, &calibration, "60");
    assert!(!ok);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.lines().count() == 1 && stderr.contains("Read-only file system"),
        "one line, before any work: {stderr}"
    );
    let (status, _, stderr) = run(
        "vg",
        &[
            "run",
            "--duration",
            "60",
            "--calibration",
            s(&calibration),
            "--out",
            s(&out),
        ],
        Duration::from_secs(120),
    );
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.lines().count() == 1 && stderr.contains("Read-only file system"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(out.join("graph.bin")).expect("graph.bin"),
        before
    );
}

#[test]
fn vg_run_on_a_disk_that_fills_stops_with_one_line_and_keeps_what_was_committed() {
    // Room for the calibration, the state files and a journal of a few dozen nodes
    // (tmpfs counts 4 KiB pages), not for graph.bin and the pictures at the end.
    let Some(disk) = Mount::tmpfs("disk-fills", "32k") else {
        return;
    };
    let calibration = quick_calibration(&std::env::temp_dir().join(unique_prefix("disk-cal")));
    let out = disk.0.join("out");
    let prefix = unique_prefix("disk-run");
    let (status, _, stderr) = run(
        "vg",
        &[
            "run",
            "--duration",
            "300",
            "--calibration",
            s(&calibration),
            "--prefix",
            &prefix,
            "--out",
            s(&out),
        ],
        Duration::from_secs(240),
    );
    assert_eq!(status.code(), Some(1), "{stderr}");
    let line = last_line(&stderr);
    assert!(
        line.starts_with("vg: ") && line.contains("cannot write its output"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("restarting"),
        "a process the disk refuses is not restarted: {stderr}"
    );
    assert!(temporaries(&out).is_empty(), "{:?}", temporaries(&out));
    // Every node committed is in the journal, which reads to its end.
    let g = ViewGraph::read_committed(&out.join("graph.bin"), &out.join("graph.journal"), 72)
        .expect("what was committed reads");
    assert!(g.node_count() > 0, "{stderr}");
    assert!(
        vg_node::bus::services(&prefix).expect("list").is_empty(),
        "no service left"
    );
}
