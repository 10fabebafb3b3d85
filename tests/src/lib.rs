//! Helpers for tests that start viewgraph's real binaries.
//!
//! The binaries are the ones cargo built into this target folder (`cargo build
//! --workspace --bins` first; `.ci/run` does). Each test gets its own service-name prefix,
//! so tests never see each other's samples, and every process a test starts is killed by
//! pid when its [`Proc`] is dropped, pass or fail; the dead nodes it leaves in iceoryx2
//! are cleaned up then.

#![warn(missing_docs)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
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

/// A process started by a test; killed (by pid) when dropped.
#[derive(Debug)]
pub struct Proc {
    name: String,
    child: Option<Child>,
}

impl Proc {
    /// Starts binary `name` with `args`; its stderr is captured for [`Proc::wait_output`].
    pub fn start(name: &str, args: &[&str]) -> Proc {
        let child = Command::new(bin(name))
            .args(args)
            .current_dir(workspace())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.to_owned(),
            child: Some(child),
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
                    panic!("{} did not exit within {timeout:?}", self.name);
                }
            }
        };
        let mut out = String::new();
        let mut err = String::new();
        if let Some(mut s) = child.stdout.take() {
            let _ = s.read_to_string(&mut out);
        }
        if let Some(mut s) = child.stderr.take() {
            let _ = s.read_to_string(&mut err);
        }
        (status, out, err)
    }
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
        if let Ok(bus) = vg_interfaces::bus::Bus::open("vgt-cleanup", "cleanup") {
            bus.cleanup_dead_nodes();
        }
    }
}

/// Runs binary `name` to completion (at most `timeout`); returns status, stdout, stderr.
pub fn run(name: &str, args: &[&str], timeout: Duration) -> (ExitStatus, String, String) {
    Proc::start(name, args).wait_output(timeout)
}
