//! Helpers for tests that start viewgraph's real binaries.
//!
//! The binaries are the ones cargo built into this target folder (`cargo build
//! --workspace --bins` first; `.ci/run` does). Each test gets its own service-name prefix,
//! so tests never see each other's samples, and every process a test starts is killed by
//! pid when its [`Proc`] is dropped, pass or fail; the dead nodes it leaves in iceoryx2
//! are cleaned up then.
//!
//! ```
//! let a = vg_tests::unique_prefix("doc");
//! let b = vg_tests::unique_prefix("doc");
//! assert!(a.starts_with("vgt-") && a.ends_with("-doc"));
//! assert_ne!(a, b, "no two tests share a prefix");
//! ```

#![warn(missing_docs)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// A world file of `worlds/`.
pub fn world(name: &str) -> PathBuf {
    workspace().join("worlds").join(name)
}

/// The path of binary `name` built beside this test executable.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("current_exe: {e}"));
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .unwrap_or_else(|| panic!("test executable {} has no target folder", exe.display()));
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --workspace --bins` first",
        path.display()
    );
    path
}

/// A service-name prefix no other test or deployment uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("vgt-{}-{n}-{nanos:x}-{test}", std::process::id())
}

/// A process started by a test; killed (by pid) when dropped. Its stdout and stderr are
/// read as they come (a full pipe never blocks it) and kept.
#[derive(Debug)]
pub struct Proc {
    name: String,
    child: Option<Child>,
    out: Arc<Mutex<String>>,
    err: Arc<Mutex<String>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

fn collect(
    stream: impl Read + Send + 'static,
    into: Arc<Mutex<String>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut stream = stream;
        let mut buf = [0u8; 4096];
        while let Ok(n) = stream.read(&mut buf) {
            if n == 0 {
                break;
            }
            if let Ok(mut s) = into.lock() {
                s.push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        }
    })
}

impl Proc {
    /// Starts binary `name` with `args` in the workspace folder.
    pub fn start(name: &str, args: &[&str]) -> Proc {
        Proc::start_env(name, args, &[])
    }

    /// As [`Proc::start`], with environment variables `env` set.
    pub fn start_env(name: &str, args: &[&str], env: &[(&str, &str)]) -> Proc {
        Proc::start_at(name, args, env, &workspace())
    }

    /// As [`Proc::start_env`], in folder `dir`.
    pub fn start_at(name: &str, args: &[&str], env: &[(&str, &str)], dir: &Path) -> Proc {
        Proc::start_program(name, &bin(name), args, env, dir)
    }

    /// Starts `program` (a path, or a name on PATH such as `ip`) with `args` and `env`
    /// in folder `dir`; `name` names it in messages.
    pub fn start_program(
        name: &str,
        program: &Path,
        args: &[&str],
        env: &[(&str, &str)],
        dir: &Path,
    ) -> Proc {
        let mut child = Command::new(program)
            .args(args)
            .envs(env.iter().copied())
            .current_dir(dir)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        let out = Arc::new(Mutex::new(String::new()));
        let err = Arc::new(Mutex::new(String::new()));
        let mut readers = Vec::new();
        if let Some(s) = child.stdout.take() {
            readers.push(collect(s, out.clone()));
        }
        if let Some(s) = child.stderr.take() {
            readers.push(collect(s, err.clone()));
        }
        Proc {
            name: name.to_owned(),
            child: Some(child),
            out,
            err,
            readers,
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Sends `signal` to the process.
    pub fn signal(&self, signal: Signal) {
        if let Ok(pid) = i32::try_from(self.pid()) {
            let _ = kill(Pid::from_raw(pid), signal);
        }
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    /// What it has written to stderr so far.
    pub fn stderr_so_far(&self) -> String {
        self.err.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Its direct children: (pid, command name).
    pub fn children(&self) -> Vec<(u32, String)> {
        children_of(self.pid())
    }

    /// Waits up to `timeout` for the process to end; returns its status, stdout and
    /// stderr. Panics (after killing it) if it does not end in time.
    pub fn wait_output(mut self, timeout: Duration) -> (ExitStatus, String, String) {
        let mut child = self
            .child
            .take()
            .unwrap_or_else(|| panic!("{} already reaped", self.name));
        let deadline = Instant::now() + timeout;
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break s,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    panic!(
                        "{} did not exit within {timeout:?}; stderr:\n{}",
                        self.name,
                        self.stderr_so_far()
                    );
                }
            }
        };
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        let out = self.out.lock().map(|s| s.clone()).unwrap_or_default();
        (status, out, self.stderr_so_far())
    }
}

/// Starts `vg launch FILE --clock CLOCK --prefix PREFIX --out OUT` (FILE relative to the
/// workspace, as the launch files' own relative paths are).
///
/// The deployment starts at once with a ready threshold-only calibration
/// ([`quick_calibration`]) instead of calibrating the classifier first.
pub fn launch(file: &str, clock: &str, prefix: &str, out: &Path) -> Proc {
    let calibration = quick_calibration(out);
    let out = out.to_string_lossy();
    Proc::start(
        "vg",
        &[
            "launch",
            file,
            "--clock",
            clock,
            "--prefix",
            prefix,
            "--out",
            &out,
            "--calibration",
            &calibration.to_string_lossy(),
        ],
    )
}

/// Writes a threshold-only calibration (the threshold a calibration in the default
/// world gives, t_d a twentieth of its diagonal) into `dir` and returns its path: for
/// tests of the runtime, which need a classifier but not a calibrated one.
pub fn quick_calibration(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).expect("calibration folder");
    let path = dir.join("test-calibration.json");
    vg_graph::calibration::Calibration::threshold_only(3.9, 0.0707, "fixed for tests")
        .save(&path)
        .expect("calibration written");
    path
}

/// The direct children of process `pid`: (pid, command name).
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in tasks.flatten() {
        let Ok(list) = std::fs::read_to_string(t.path().join("children")) else {
            continue;
        };
        for c in list
            .split_whitespace()
            .filter_map(|c| c.parse::<u32>().ok())
        {
            let comm = std::fs::read_to_string(format!("/proc/{c}/comm")).unwrap_or_default();
            out.push((c, comm.trim().to_owned()));
        }
    }
    out
}

/// Whether process `pid` exists (and is not a zombie).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rsplit(')').next().map(|r| r.trim_start().to_owned()))
        .is_some_and(|r| !r.starts_with('Z'))
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            // SIGTERM lets it clean up its shared memory; SIGKILL if it does not go.
            if let Ok(pid) = i32::try_from(child.id()) {
                let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
            }
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline {
                if matches!(child.try_wait(), Ok(Some(_))) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        // Whatever a killed process left in iceoryx2 is removed by the next node that
        // looks; look now so that nothing outlives the test.
        if let Ok(bus) = vg_node::bus::Bus::open("vgt-cleanup", "cleanup") {
            bus.cleanup_dead_nodes();
        }
    }
}

/// Runs `vg topic echo TOPIC --prefix PREFIX EXTRA…` to completion (at most
/// `timeout`); returns status, stdout, stderr.
pub fn topic_echo(
    prefix: &str,
    topic: &str,
    extra: &[&str],
    timeout: Duration,
) -> (ExitStatus, String, String) {
    let mut args = vec!["topic", "echo", topic, "--prefix", prefix];
    args.extend_from_slice(extra);
    run("vg", &args, timeout)
}

/// Runs binary `name` to completion (at most `timeout`); returns status, stdout, stderr.
pub fn run(name: &str, args: &[&str], timeout: Duration) -> (ExitStatus, String, String) {
    Proc::start(name, args).wait_output(timeout)
}
