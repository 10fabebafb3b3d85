//! What every viewgraph process shares: argument errors as one line and status 2, input
//! errors told apart from the rest, and the one-output-per-sequence-number rule of the
//! lockstep loop.

use std::fmt;
use std::process::ExitCode;

/// An error in the user's input (a file, a flag, a device): exit status 2.
#[derive(Debug)]
pub struct InputError(pub String);

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// Shorthand: an input error with this message, as an `anyhow::Error`.
pub fn input(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(InputError(message.into()))
}

/// The `--state` file `path`, if given, opened for saving (see
/// [`vg_interfaces::codec::StateFile`]); one that cannot be is an input error naming it.
pub fn state_file<'a>(
    kind: &vg_interfaces::codec::FileKind,
    path: Option<&'a std::path::Path>,
) -> anyhow::Result<Option<(&'a std::path::Path, vg_interfaces::codec::StateFile)>> {
    let Some(path) = path else {
        return Ok(None);
    };
    let file = vg_interfaces::codec::StateFile::open(kind, path)
        .map_err(|e| input(format!("{}: {e}", path.display())))?;
    Ok(Some((path, file)))
}

/// A parameter a library cannot work with: an input error naming the parameter as the
/// library knows it (a field of its settings, `duration_s`), so that a front end can
/// name it as its user wrote it (`vg` prints the flag, `--duration`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidParam {
    /// The parameter, as the library names it.
    pub param: &'static str,
    /// What it must be ("be a positive number of seconds").
    pub must: String,
}

impl fmt::Display for InvalidParam {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} must {}", self.param, self.must)
    }
}

impl std::error::Error for InvalidParam {}

/// Shorthand: parameter `param` must `must`, as an `anyhow::Error`.
pub fn invalid(param: &'static str, must: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(InvalidParam {
        param,
        must: must.into(),
    })
}

/// Whether `e` is the user's fault: an [`InputError`] or an [`InvalidParam`].
pub fn is_input(e: &anyhow::Error) -> bool {
    e.downcast_ref::<InputError>().is_some() || e.downcast_ref::<InvalidParam>().is_some()
}

/// Parses the command line; a bad flag prints one line and exits with status 2 (help and
/// version print as usual).
pub fn parse_args<T: clap::Parser>(bin: &str) -> T {
    T::try_parse().unwrap_or_else(|e| {
        use clap::error::ErrorKind;
        match e.kind() {
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
                let _ = e.print();
                std::process::exit(0);
            }
            ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                let _ = e.print();
                std::process::exit(2);
            }
            _ => {
                // clap's message runs over several lines (what is missing on the next
                // one, then usage and hints): keep what comes before the usage, on one.
                let text = e.to_string();
                let line = text
                    .lines()
                    .take_while(|l| {
                        !l.starts_with("Usage:") && !l.starts_with("For more information")
                    })
                    .map(str::trim)
                    .filter(|l| !l.is_empty())
                    .collect::<Vec<_>>()
                    .join(" ");
                let line = if line.is_empty() {
                    "bad arguments".to_owned()
                } else {
                    line
                };
                eprintln!("{bin}: {}", line.trim_start_matches("error: "));
                std::process::exit(2);
            }
        }
    })
}

/// The process was asked to stop, by Ctrl-C (SIGINT) or SIGTERM, before its work was
/// done. [`exit_with`] exits with 128 + the signal's number, as a shell reports a
/// process the signal ended (130, 143), so scripts can tell it from a failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Interrupted {
    /// Ctrl-C.
    #[error("interrupted (SIGINT)")]
    Sigint,
    /// SIGTERM.
    #[error("terminated (SIGTERM)")]
    Sigterm,
}

impl Interrupted {
    /// The exit status: 130 for SIGINT, 143 for SIGTERM.
    pub fn exit_code(self) -> u8 {
        match self {
            Interrupted::Sigint => 130,
            Interrupted::Sigterm => 143,
        }
    }
}

/// The exit status of a service that cannot write its output — the disk is full, the
/// folder read-only, the quota spent (sysexits' `EX_IOERR`). The supervisor does not
/// restart such a process (it would fail again) and stops the deployment with one line.
pub const EXIT_CANNOT_WRITE: u8 = 74;

/// Whether `e` comes from the file system refusing a write it will go on refusing: no
/// space, a read-only file system, a spent quota.
pub fn cannot_write(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .and_then(std::io::Error::raw_os_error)
            .map(nix::errno::Errno::from_raw)
            .is_some_and(|code| {
                use nix::errno::Errno;
                [Errno::ENOSPC, Errno::EROFS, Errno::EDQUOT].contains(&code)
            })
    })
}

/// Checks that files can be written into `dir` (a probe written, synced and removed),
/// so that a read-only or full output folder is said before any work is done. The
/// error is the file system's (status 1, or [`EXIT_CANNOT_WRITE`] from a service).
pub fn check_writable(dir: &std::path::Path) -> anyhow::Result<()> {
    use std::io::Write;
    let probe = dir.join(format!(".vg-write-probe-{}", std::process::id()));
    let written = std::fs::File::create(&probe)
        .and_then(|mut f| f.write_all(&[0u8; 4096]).and_then(|()| f.sync_all()));
    let _ = std::fs::remove_file(&probe);
    written.map_err(|e| {
        anyhow::Error::new(e).context(format!("{}: cannot write there", dir.display()))
    })
}

/// Creates the output folder `dir` if need be and checks it can be written
/// ([`check_writable`]). A path that cannot be a folder is an input error (status 2); a
/// disk that refuses the write is not (status 1).
pub fn prepare_out(dir: &std::path::Path) -> anyhow::Result<()> {
    create_out(dir)?;
    check_writable(dir)
}

/// Creates the output folder `dir` if need be, writing nothing in it (the first half of
/// [`prepare_out`], for a caller that must take the folder's lock before it writes
/// there). A path that cannot be a folder is an input error (status 2).
pub fn create_out(dir: &std::path::Path) -> anyhow::Result<()> {
    if let Err(e) = std::fs::create_dir_all(dir) {
        let e = anyhow::Error::new(e).context(format!("{}: cannot create", dir.display()));
        return Err(if cannot_write(&e) {
            e
        } else {
            input(one_line(&e))
        });
    }
    Ok(())
}

/// Runs a service's `main` and turns its error into one line on stderr and the exit
/// status: 2 for input errors, 130/143 when interrupted ([`Interrupted`]),
/// [`EXIT_CANNOT_WRITE`] when the disk refuses its output ([`cannot_write`]), 1 for
/// anything else.
pub fn exit_with(bin: &str, result: anyhow::Result<()>) -> ExitCode {
    exit_as(bin, result, EXIT_CANNOT_WRITE)
}

/// [`exit_with`] for the command line, where a disk that refuses the output is a
/// failure like any other: status 1.
pub fn exit_with_cli(bin: &str, result: anyhow::Result<()>) -> ExitCode {
    exit_as(bin, result, 1)
}

fn exit_as(bin: &str, result: anyhow::Result<()>, cannot_write_status: u8) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{bin}: {}", one_line(&e));
            if let Some(i) = e.downcast_ref::<Interrupted>() {
                ExitCode::from(i.exit_code())
            } else if is_input(&e) {
                ExitCode::from(2)
            } else if cannot_write(&e) {
                ExitCode::from(cannot_write_status)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// An error and its causes on one line, each cause said once: a cause whose text the
/// message so far already holds (an error that prints its source, as most here do) is
/// left out.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string().replace('\n', " ");
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

/// What to do with an input of a given sequence number.
#[derive(Debug, PartialEq)]
pub enum Arrival<'a, T> {
    /// Not seen before: compute, then [`OnePerSeq::done`].
    New,
    /// The input of the last output again (a re-send): publish this cached output again.
    Again(&'a T),
    /// Older than the last one handled: drop it.
    Stale,
}

/// Enforces one output per input sequence number. A re-sent input (the lockstep driver
/// re-sends a frame nobody answered, for instance because a stage restarted) gets the
/// output computed the first time, so stateful stages never step twice on one frame.
/// A sequence number far below the last one means the upstream restarted its count:
/// it starts afresh.
#[derive(Debug, Clone)]
pub struct OnePerSeq<T> {
    last: Option<(u64, T)>,
    /// A stale sequence number and how often it came in a row.
    stale: Option<(u64, u32)>,
}

impl<T> Default for OnePerSeq<T> {
    fn default() -> Self {
        OnePerSeq {
            last: None,
            stale: None,
        }
    }
}

/// A stale sequence number re-sent this often in a row means the upstream went back
/// (it restarted from an older state): it starts afresh from there.
const STALE_REPEATS: u32 = 3;

/// How far back a sequence number may jump before it counts as a restart upstream.
const RESTART_GAP: u64 = 1000;

impl<T> OnePerSeq<T> {
    /// A fresh tracker.
    pub fn new() -> Self {
        Self::default()
    }

    /// Classifies input `seq`.
    pub fn arrive(&mut self, seq: u64) -> Arrival<'_, T> {
        let behind = self
            .last
            .as_ref()
            .is_some_and(|(last, _)| seq < *last && last - seq < RESTART_GAP);
        if behind {
            let n = match self.stale {
                Some((s, n)) if s == seq => n + 1,
                _ => 1,
            };
            if n < STALE_REPEATS {
                self.stale = Some((seq, n));
                return Arrival::Stale;
            }
            self.stale = None;
            return Arrival::New;
        }
        self.stale = None;
        match &self.last {
            Some((last, out)) if seq == *last => Arrival::Again(out),
            _ => Arrival::New,
        }
    }

    /// The whole rule for input `seq` in one call: `Ok(true)` when it is new (compute its
    /// output, then [`OnePerSeq::done`]); for a repeat, the cached output is handed to
    /// `resend` and `Ok(false)` returned; a stale one is `Ok(false)` too.
    pub fn is_new<E>(
        &mut self,
        seq: u64,
        resend: impl FnOnce(&T) -> Result<(), E>,
    ) -> Result<bool, E> {
        match self.arrive(seq) {
            Arrival::New => Ok(true),
            Arrival::Again(out) => resend(out).map(|()| false),
            Arrival::Stale => Ok(false),
        }
    }

    /// Records the output of input `seq`.
    pub fn done(&mut self, seq: u64, output: T) {
        self.last = Some((seq, output));
    }

    /// The sequence number last handled.
    pub fn last_seq(&self) -> Option<u64> {
        self.last.as_ref().map(|l| l.0)
    }
}

/// Which motion commands a motor driver applies: only one answering a frame the
/// camera has sent (its sequence number at most the newest frame's) and no older than
/// the last one applied. A command for a frame not yet taken, or from before the last,
/// is a stray (a replay, a garbled sample) and leaves the wheels alone. When the
/// camera's count goes back (it restarted without its state), the gate follows it.
#[derive(Debug, Clone, Copy, Default)]
pub struct MotionGate {
    last: Option<u64>,
}

impl MotionGate {
    /// A gate that has applied nothing yet.
    pub fn new() -> MotionGate {
        MotionGate::default()
    }

    /// Whether to apply a command for frame `seq`, the newest frame sent being
    /// `newest_frame`; an applied one becomes the last.
    pub fn admit(&mut self, seq: u64, newest_frame: u64) -> bool {
        let camera_went_back = self.last.is_some_and(|l| newest_frame < l);
        let in_order = self.last.is_none_or(|l| seq >= l) || camera_went_back;
        if seq <= newest_frame && in_order {
            self.last = Some(seq);
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_motion_gate_applies_answers_to_sent_frames_in_order() {
        let mut g = super::MotionGate::new();
        assert!(g.admit(5, 5));
        assert!(!g.admit(6, 5), "a frame not sent yet");
        assert!(!g.admit(4, 6), "older than the last applied");
        assert!(g.admit(5, 6), "a repeat of the last is applied again");
        assert!(g.admit(6, 6));
        assert!(!g.admit(u64::MAX, 6));
        // The camera restarted its count.
        assert!(g.admit(0, 1));
        assert!(g.admit(1, 1));
    }

    /// "graph.bin: No space left on device" once, not once per error in the chain that
    /// prints its source; a context that adds something keeps it.
    #[test]
    fn an_error_chain_says_each_cause_once() {
        let io = std::io::Error::other("No space left on device");
        let e = anyhow::Error::new(io).context("out/graph.bin: No space left on device");
        assert_eq!(
            super::one_line(&e),
            "out/graph.bin: No space left on device"
        );
        let e = anyhow::anyhow!("disk full").context("saving the graph");
        assert_eq!(super::one_line(&e), "saving the graph: disk full");
    }

    #[test]
    fn published_rejections_include_samples_of_another_version() {
        let mut c = Counters::new(vg_interfaces::StageId::Graph);
        c.now.rejected = 2;
        c.refused(3);
        let d = c.due(7).expect("the first sample is due at once");
        assert_eq!((d.rejected, d.header.seq), (5, 7));
        assert_eq!(c.now.rejected, 2);
        assert!(c.due(8).is_none(), "a second has not passed");
    }

    use super::*;

    #[test]
    fn one_output_per_sequence_number() {
        let mut t = OnePerSeq::new();
        assert_eq!(t.arrive(0), Arrival::New);
        t.done(0, "a");
        assert_eq!(t.arrive(0), Arrival::Again(&"a"));
        assert_eq!(t.arrive(1), Arrival::New);
        t.done(1, "b");
        assert_eq!(t.arrive(0), Arrival::Stale);
        t.done(5000, "c");
        assert_eq!(t.arrive(3), Arrival::New, "upstream restarted its count");
        assert_eq!(t.last_seq(), Some(5000));
        let mut resent = Vec::new();
        let again = t.is_new(5000, |o| {
            resent.push(*o);
            Ok::<(), ()>(())
        });
        assert_eq!((again, resent), (Ok(false), vec!["c"]));
        assert_eq!(
            t.is_new(4999, |_| Err(())),
            Ok(false),
            "stale: nothing re-sent"
        );
        assert_eq!(t.is_new(5001, |_| Err(())), Ok(true));
    }

    #[test]
    fn a_stale_number_sent_again_and_again_is_an_upstream_that_went_back() {
        let mut t = OnePerSeq::new();
        t.done(10, "a");
        assert_eq!(t.arrive(9), Arrival::Stale);
        assert_eq!(
            t.arrive(8),
            Arrival::Stale,
            "another number starts the count anew"
        );
        assert_eq!(t.arrive(8), Arrival::Stale);
        assert_eq!(t.arrive(8), Arrival::New, "the third time in a row");
        t.done(8, "b");
        assert_eq!(t.arrive(8), Arrival::Again(&"b"));
    }
}

/// How often the supervisor has restarted this process: `VG_RESTARTS` in its
/// environment (0 when started by hand). A process with a state file goes on from it
/// only when this is at least 1, so a fresh start never resumes a stale state.
pub fn restarts() -> u32 {
    std::env::var("VG_RESTARTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// A process's [`Diagnostics`](vg_interfaces::messages::Diagnostics) counters, published at most
/// once a second on the frames it answers.
#[derive(Debug, Clone)]
pub struct Counters {
    /// The counters as last updated (`rejected`: the samples the process itself
    /// refused; the published count adds [`Counters::refused`]'s).
    pub now: vg_interfaces::messages::Diagnostics,
    refused: u64,
    last_sent_ns: Option<u64>,
}

/// Nanoseconds between two diagnostics samples of one process.
const DIAGNOSTICS_PERIOD_NS: u64 = 1_000_000_000;

impl Counters {
    /// Counters of `stage`, with the restart count the supervisor passes in
    /// `VG_RESTARTS` (0 when started by hand).
    pub fn new(stage: vg_interfaces::StageId) -> Counters {
        let restarts = restarts();
        Counters {
            now: vg_interfaces::messages::Diagnostics {
                header: vg_interfaces::Header::new(0, 0),
                stage: stage as u32,
                restarts,
                frames: 0,
                repeats: 0,
                rejected: 0,
                dropped: 0,
                cpu_us: 0,
                spin_us: 0,
            },
            refused: 0,
            last_sent_ns: None,
        }
    }

    /// The samples the process's subscribers have dropped so far — another format
    /// version or malformed (the sum of their
    /// [`Subscriber::refused`](crate::bus::Subscriber::refused)): counted as rejected in
    /// what is published.
    pub fn refused(&mut self, dropped: u64) {
        self.refused = dropped;
    }

    /// The time `spin` has spun so far, for the next sample (`spin_us`).
    pub fn spun(&mut self, spin: &crate::spin::ArrivalSpin) {
        self.now.spin_us = spin.spun().as_micros() as u64;
    }

    /// The sample to publish after answering frame `seq`, if a second has passed since
    /// the last one (or none was sent yet).
    pub fn due(&mut self, seq: u64) -> Option<vg_interfaces::messages::Diagnostics> {
        let t = vg_interfaces::monotonic_ns();
        if self
            .last_sent_ns
            .is_some_and(|last| t.saturating_sub(last) < DIAGNOSTICS_PERIOD_NS)
        {
            return None;
        }
        self.last_sent_ns = Some(t);
        self.now.header = vg_interfaces::Header::new(seq, t);
        self.now.cpu_us = vg_interfaces::time::process_cpu_ns() / 1000;
        let mut d = self.now;
        d.rejected += self.refused;
        Some(d)
    }
}
