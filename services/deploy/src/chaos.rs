//! `vg chaos`: the main job — `vg run`, started as a child process as a user starts it —
//! again and again until the time is spent, with a process of the run's deployment
//! killed at random moments — `SIGKILL`, or one time in five `SIGSTOP` for 2 s then
//! `SIGCONT` — and what a user must be able to trust checked after every run:
//!
//! - **completed**: every run finished (the restarts survived, no wait left hanging);
//! - **lost**: before each kill, the nodes and links committed so far (graph.bin plus
//!   the journal, read from a copy of the bytes, never touching the files) must all be
//!   in that run's final graph, with the same views;
//! - **services left**: no iceoryx2 service of the run's prefix after it ended;
//! - **memory**: `RssAnon` of every process that was not killed — `vg run`, which
//!   supervises, and its children — sampled every 10 s from 10 s into a run, and of
//!   this one after each run (shared-memory pages are not anonymous and do not count).
//!   A process's working set grows the first time it meets each phase (the graph
//!   process's at the start of the trials, homing's with its first goal), so a leak is
//!   judged on the samples taken once every phase has begun — from 10 s into the
//!   navigation trials on, and 10 s into the life of a process restarted there: their largest
//!   last/first ratio is `rss_growth_max`; the ratio over all samples is
//!   `rss_growth_run_max`.
//!
//! With `kill_every_s` 0 nothing is killed: a soak.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsString;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::Result;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_eval::harness::RING;
use vg_graph::{EdgeKind, ViewGraph};

use crate::run::RunOptions;

/// What `vg chaos` runs.
#[derive(Debug, Clone)]
pub struct ChaosOptions {
    /// The `vg` binary each run is started with (`vg run`).
    pub vg: PathBuf,
    /// Each run, as `vg run` is told to do it (its prefix is chosen per run).
    pub run: RunOptions,
    /// Runs start until this many wall-clock seconds are spent.
    pub seconds: f64,
    /// Mean wall-clock seconds between kills (each interval drawn from 0.5–1.5 × this);
    /// 0: no kills.
    pub kill_every_s: f64,
    /// Seed of the kills' timing, targets and kinds.
    pub seed: u64,
}

/// One process's anonymous memory over a run (`vg chaos --json`, `rss`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RssSeries {
    /// The process: its command name (`vg-graph`, …), `vg run` for a run's supervisor,
    /// `vg chaos` for this one.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// RssAnon at the first sample after the warm-up, KiB.
    pub first_kib: u64,
    /// RssAnon at the last sample, KiB.
    pub last_kib: u64,
    /// Samples taken.
    pub samples: u32,
    /// RssAnon at the first sample once every phase of the run had begun (10 s into
    /// the navigation trials; `vg chaos`: as `first_kib`), KiB; 0 without one.
    pub steady_first_kib: u64,
    /// RssAnon at the last of those samples, KiB.
    pub steady_last_kib: u64,
    /// Those samples.
    pub steady_samples: u32,
}

impl RssSeries {
    fn new(name: String, pid: u32, kib: u64, steady: bool) -> RssSeries {
        RssSeries {
            name,
            pid,
            first_kib: kib,
            last_kib: kib,
            samples: 1,
            steady_first_kib: if steady { kib } else { 0 },
            steady_last_kib: if steady { kib } else { 0 },
            steady_samples: u32::from(steady),
        }
    }

    fn add(&mut self, kib: u64, steady: bool) {
        self.last_kib = kib;
        self.samples += 1;
        if steady {
            if self.steady_samples == 0 {
                self.steady_first_kib = kib;
            }
            self.steady_last_kib = kib;
            self.steady_samples += 1;
        }
    }
}

/// `vg chaos`'s report (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChaosReport {
    /// Every run finished.
    pub completed: bool,
    /// Runs started.
    pub runs: u64,
    /// Signals that ended a process (SIGKILL).
    pub kills: u64,
    /// SIGSTOP–SIGCONT pauses of 2 s.
    pub stops: u64,
    /// Restarts the supervisor made, over all runs that finished.
    pub restarts: u64,
    /// Nodes and links committed before a kill and missing (or changed) after.
    pub lost: u64,
    /// iceoryx2 services of a run's prefix left after it ended.
    pub services_left: u64,
    /// The largest last/first ratio of a series' steady samples (taken once every phase
    /// had begun; 1 when no series has two).
    pub rss_growth_max: f64,
    /// Series with at least two steady samples: what `rss_growth_max` is judged on.
    pub rss_steady_series: u64,
    /// The largest last/first ratio over all of a series' samples (1 when none has two).
    pub rss_growth_run_max: f64,
    /// The memory series, of processes never killed.
    pub rss: Vec<RssSeries>,
    /// This process's heap in use after each run, KiB (glibc's count of allocated
    /// bytes: a leak of `vg chaos` grows it; empty where the C library is not glibc).
    pub chaos_heap_kib: Vec<u64>,
    /// How the runs that did not finish failed.
    pub failures: Vec<String>,
    /// Wall-clock seconds spent.
    pub seconds: f64,
}

/// Seconds of a run before its processes' memory is first sampled.
const WARM_UP: Duration = Duration::from_secs(10);
/// Wall-clock seconds of chaos before this process's own memory is first sampled: glibc
/// hands each new thread an arena, and the first runs' threads grow the heap to where it
/// stays.
const OWN_WARM_UP: Duration = Duration::from_secs(30);
/// Between two memory samples.
const SAMPLE_EVERY: Duration = Duration::from_secs(10);
/// How long a SIGSTOP lasts.
const STOP_FOR: Duration = Duration::from_secs(2);
/// How long a run may take to stop once this process has passed it a SIGINT or
/// SIGTERM (it ends its deployment and writes its summary) before it is killed.
const STOP_DEADLINE: Duration = Duration::from_secs(60);

/// The direct children of process `pid`: (pid, command name).
fn children(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in tasks.flatten() {
        let Ok(list) = std::fs::read_to_string(t.path().join("children")) else {
            continue;
        };
        for pid in list
            .split_whitespace()
            .filter_map(|p| p.parse::<u32>().ok())
        {
            let name = std::fs::read_to_string(format!("/proc/{pid}/comm"))
                .map(|n| n.trim().to_owned())
                .unwrap_or_default();
            out.push((pid, name));
        }
    }
    out
}

/// This process between runs: hands the heap the run freed back to the system and
/// returns the heap still in use, KiB. glibc keeps freed memory for reuse, so without
/// the trim RssAnon reads the heap's high-water mark (measured: 2.6–2.9 MiB resident
/// with 0.4–0.6 MiB in use; 6.3–6.7 MiB resident in other runs), which says nothing
/// about a leak.
fn settle_heap() -> Option<u64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim and mallinfo2 take no pointers and only walk glibc's own
        // arenas under their locks; any thread may call them at any time.
        let in_use = unsafe {
            libc::malloc_trim(0);
            libc::mallinfo2().uordblks
        };
        Some(in_use as u64 / 1024)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

/// Puts every thread of this process on glibc's main malloc arena. `vg chaos` starts a
/// few threads per run (the killer, the memory sampler, the readers of the run's
/// output); each would take an arena of its own, whose top `malloc_trim` never hands
/// back, and this process's own memory would grow by a few pages a run although
/// nothing it holds does (measured: 1 120 → 1 196 KiB over three 8-s runs, flat from
/// the fourth run on with one arena). None of them allocates enough for a shared arena
/// to cost anything.
fn one_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt takes no pointers; it sets one of glibc's allocator parameters
    // under the allocator's own lock and only bounds the arenas created after it.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// `RssAnon` of process `pid` (`self` for this one), KiB.
fn rss_anon_kib(pid: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("RssAnon:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// What graph.bin and the journal in `dir` hold now (the live files read, never
/// written: resuming would cut a record being appended).
fn committed(dir: &Path) -> Option<ViewGraph> {
    ViewGraph::read_committed(&dir.join("graph.bin"), &dir.join("graph.journal"), RING).ok()
}

/// The nodes and links of `before` that `after` lacks or holds changed.
/// What a run had committed before its kills: every node (its id and ring) and every
/// edge seen in any snapshot — bounded by the graph's size, not by the number of kills
/// (a whole graph kept per kill made the supervisor's heap grow with them).
#[derive(Debug, Default)]
struct Committed {
    nodes: BTreeMap<u64, Vec<f32>>,
    edges: BTreeSet<(u64, u64, EdgeKind)>,
}

impl Committed {
    /// Adds what `g` holds.
    fn add(&mut self, g: &ViewGraph) {
        for n in g.nodes() {
            self.nodes.entry(n.id).or_insert_with(|| n.ring.clone());
        }
        self.edges.extend(g.edges().copied());
    }

    /// What `after` lacks of it: a node gone or whose view changed, an edge gone.
    fn missing(&self, after: &ViewGraph) -> u64 {
        let nodes = self
            .nodes
            .iter()
            .filter(|(id, ring)| after.node(**id).is_none_or(|m| &m.ring != *ring))
            .count();
        let edges = self
            .edges
            .iter()
            .filter(|&&(a, b, kind)| !after.has(a, b, kind))
            .count();
        (nodes + edges) as u64
    }
}

/// What the killer thread shares with the runs.
struct Shared {
    stop: AtomicBool,
    kills: AtomicU64,
    stops: AtomicU64,
    /// What the current run had committed before its kills.
    committed: Mutex<Committed>,
    /// Pids killed (their memory series are left out).
    killed: Mutex<Vec<u32>>,
    /// The run's navigation trials have begun.
    navigating: AtomicBool,
}

/// Kills a random child of the run's supervisor (`run`, the `vg run` process) now and
/// then until told to stop.
///
/// `schedule` carries the next signal's time from run to run, so that signals come every
/// 0.5–1.5 × `every_s` over the whole session, however short the runs: a signal due
/// between two runs, or before a run has started its processes, goes to the next
/// process there is.
fn killer(
    shared: &Shared,
    run: u32,
    out: &Path,
    every_s: f64,
    seed: u64,
    schedule: &Mutex<Option<Instant>>,
    say: &(dyn Fn(&str) + Sync),
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let interval =
        |rng: &mut ChaCha8Rng| Duration::from_secs_f64(every_s * rng.random_range(0.5..1.5));
    let mut next = {
        let mut carried = schedule.lock().unwrap_or_else(PoisonError::into_inner);
        *carried.get_or_insert_with(|| Instant::now() + interval(&mut rng))
    };
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
        if Instant::now() < next {
            continue;
        }
        let live = children(run);
        if live.is_empty() {
            continue;
        }
        next = Instant::now() + interval(&mut rng);
        *schedule.lock().unwrap_or_else(PoisonError::into_inner) = Some(next);
        let (pid, name) = live[rng.random_range(0..live.len())].clone();
        if let Some(g) = committed(out)
            && let Ok(mut c) = shared.committed.lock()
        {
            c.add(&g);
        }
        let target = Pid::from_raw(pid as i32);
        if rng.random_range(0..5) == 0 {
            if kill(target, Signal::SIGSTOP).is_ok() {
                shared.stops.fetch_add(1, Ordering::Relaxed);
                say(&format!("[chaos] SIGSTOP {name} (pid {pid}) for 2 s"));
                std::thread::sleep(STOP_FOR);
                let _ = kill(target, Signal::SIGCONT);
            }
        } else if kill(target, Signal::SIGKILL).is_ok() {
            shared.kills.fetch_add(1, Ordering::Relaxed);
            if let Ok(mut k) = shared.killed.lock() {
                k.push(pid);
            }
            say(&format!("[chaos] SIGKILL {name} (pid {pid})"));
        }
    }
}

/// Whether a line of `vg run`'s stderr says its navigation trials, its last phase,
/// have begun (it prints each phase as a line when stderr is no terminal).
fn navigation_began(line: &str) -> bool {
    line.contains(&format!("vg run: {}", crate::run::NAVIGATION_PHASE))
}

/// Samples the memory of the run's supervisor (`run`, the `vg run` process) and its
/// children every [`SAMPLE_EVERY`] after [`WARM_UP`], until told to stop. A sample is
/// steady once the run's navigation trials, its last phase, have gone on for
/// [`WARM_UP`] and its process has run for as long: a process restarted then meets its
/// phases afresh (a restarted homing process gains its search buffers, 0.9 MiB, at its
/// first goal). The link test before them is a phase of its own: `vg run` gains
/// ~0.5 MiB when the trials begin (measured in realtime, where the link test lasts
/// minutes), and judged from the link test on, that step read as growth.
fn sampler(shared: &Shared, series: &Mutex<Vec<RssSeries>>, run: u32) {
    let began = Instant::now();
    let mut next = began + WARM_UP;
    let mut trials_since: Option<Instant> = None;
    // When each process was first seen (looked for every 100 ms).
    let mut seen: BTreeMap<u32, Instant> = BTreeMap::from([(run, began)]);
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
        let now = Instant::now();
        for (pid, _) in children(run) {
            seen.entry(pid).or_insert(now);
        }
        if trials_since.is_none() && shared.navigating.load(Ordering::Relaxed) {
            trials_since = Some(now);
        }
        if now < next {
            continue;
        }
        next += SAMPLE_EVERY;
        let trials = trials_since.is_some_and(|t| t.elapsed() >= WARM_UP);
        let now: Vec<(u32, String, u64, bool)> = std::iter::once((run, "vg run".to_owned()))
            .chain(children(run))
            .filter_map(|(pid, name)| {
                let old = seen.get(&pid).is_some_and(|t| t.elapsed() >= WARM_UP);
                rss_anon_kib(&pid.to_string()).map(|r| (pid, name, r, trials && old))
            })
            .collect();
        let Ok(mut series) = series.lock() else {
            return;
        };
        for (pid, name, kib, steady) in now {
            match series.iter_mut().find(|s| s.pid == pid && s.name == name) {
                Some(s) => s.add(kib, steady),
                None => series.push(RssSeries::new(name, pid, kib, steady)),
            }
        }
    }
}

/// Whether `vg chaos` passes on a line of a run's stderr: the supervisor's restarts and
/// the trials' retries, in either log format (the rest is the run's progress).
fn passed_on(line: &str) -> bool {
    line.contains("[launch]") || line.contains("[run] trial")
}

/// `vg run`'s command line for one run of `opts`.
fn run_command(vg: &Path, opts: &RunOptions) -> Result<Command> {
    let d = &opts.deploy;
    // vg run takes the launch file's loop settings as they are: it has no flag for them.
    for (key, flag, set) in [
        ("spin_us", "--spin-us", d.spin_us.is_some()),
        ("spin_mode", "--spin-mode", d.spin_mode.is_some()),
        (
            "cpu_latency_us",
            "--cpu-latency-us",
            d.cpu_latency_us.is_some(),
        ),
    ] {
        if set {
            return Err(vg_node::process::invalid(
                key,
                format!("be left to the launch file (vg run has no {flag})"),
            ));
        }
    }
    let mut args: Vec<OsString> = vec!["run".into(), "--launch".into(), d.launch.clone().into()];
    let mut flag = |name: &str, value: OsString| {
        args.push(format!("--{name}").into());
        args.push(value);
    };
    flag("world", d.world.clone().into());
    flag("duration", d.duration_s.to_string().into());
    flag("seed", d.seed.to_string().into());
    flag("out", d.out.clone().into());
    flag("trials", opts.trials.to_string().into());
    flag(
        "calibration-segments",
        d.calibration_segments.to_string().into(),
    );
    if let Some(prefix) = &d.prefix {
        flag("prefix", prefix.into());
    }
    if let Some(c) = &d.calibration {
        flag("calibration", c.clone().into());
    }
    if let Some(clock) = d.clock {
        flag("clock", clock.name().into());
    }
    if let Some(host) = &d.hosts.only {
        flag("host", host.into());
    }
    for l in &d.hosts.listen {
        flag("zenoh-listen", l.into());
    }
    for c in &d.hosts.connect {
        flag("zenoh-connect", c.into());
    }
    if let Some(k) = &d.hosts.key_prefix {
        flag("zenoh-prefix", k.into());
    }
    args.push("--json".into());
    let mut cmd = Command::new(vg);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    Ok(cmd)
}

/// How a run ended.
enum Ended {
    /// It finished: its summary (`vg run --json`, docs/json.md).
    Finished(serde_json::Value),
    /// It stopped on a SIGINT or SIGTERM (this process's, passed on, or its own).
    Stopped(vg_node::process::Interrupted),
    /// It failed: why, in one line.
    Failed(String),
}

/// Waits for the run `child` to end, passing on a SIGINT or SIGTERM this process gets;
/// a run that has not stopped [`STOP_DEADLINE`] after one is killed. The status, and
/// the signal passed on.
fn wait_run(
    child: &mut std::process::Child,
    say: &(dyn Fn(&str) + Sync),
) -> std::io::Result<(
    std::process::ExitStatus,
    Option<vg_node::process::Interrupted>,
)> {
    use vg_node::process::Interrupted;
    let mut stop: Option<(Interrupted, Instant)> = None;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok((status, stop.map(|(s, _)| s)));
        }
        match stop {
            None => {
                if let Some(signal) = vg_node::bus::stop_signal() {
                    let passed = match signal {
                        Interrupted::Sigint => Signal::SIGINT,
                        Interrupted::Sigterm => Signal::SIGTERM,
                    };
                    let _ = kill(Pid::from_raw(child.id() as i32), passed);
                    stop = Some((signal, Instant::now()));
                }
            }
            Some((_, since)) if since.elapsed() > STOP_DEADLINE => {
                say(&format!(
                    "[chaos] vg run (pid {}) has not stopped {} s after the signal: SIGKILL",
                    child.id(),
                    STOP_DEADLINE.as_secs()
                ));
                let _ = child.kill();
                stop = stop.map(|(s, _)| (s, Instant::now()));
            }
            Some(_) => {}
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `vg chaos`: see the module documentation. `say` gets one line per event.
pub fn chaos(opts: &ChaosOptions, say: &(dyn Fn(&str) + Sync)) -> Result<ChaosReport> {
    if !(opts.seconds.is_finite() && opts.seconds > 0.0) {
        return Err(vg_node::process::invalid("seconds", "be a positive number"));
    }
    if !(opts.kill_every_s.is_finite() && opts.kill_every_s >= 0.0) {
        return Err(vg_node::process::invalid(
            "kill_every",
            "be 0 (no kills) or a positive number of seconds",
        ));
    }
    // Ctrl-C from here on is caught (and passed on to the run under way).
    if let Some(signal) = vg_node::bus::stop_signal() {
        return Err(signal.into());
    }
    one_arena();
    let began = Instant::now();
    let series = Mutex::new(Vec::<RssSeries>::new());
    let mut report = ChaosReport {
        completed: true,
        runs: 0,
        kills: 0,
        stops: 0,
        restarts: 0,
        lost: 0,
        services_left: 0,
        rss_growth_max: 1.0,
        rss_steady_series: 0,
        rss_growth_run_max: 1.0,
        rss: Vec::new(),
        chaos_heap_kib: Vec::new(),
        failures: Vec::new(),
        seconds: 0.0,
    };
    let mut killed_all = Vec::new();
    // When the next signal is due, carried from run to run (`killer`).
    let schedule = Mutex::new(None::<Instant>);
    while began.elapsed().as_secs_f64() < opts.seconds {
        // Ctrl-C between two runs: no run is started to be stopped at once.
        if let Some(signal) = vg_node::bus::stop_signal() {
            return Err(signal.into());
        }
        report.runs += 1;
        let k = report.runs;
        let mut run_opts = opts.run.clone();
        let prefix = format!(
            "{}-chaos{}-{k}",
            vg_interfaces::topics::default_prefix(),
            std::process::id()
        );
        run_opts.deploy.prefix = Some(prefix.clone());
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            kills: AtomicU64::new(0),
            stops: AtomicU64::new(0),
            committed: Mutex::new(Committed::default()),
            killed: Mutex::new(Vec::new()),
            navigating: AtomicBool::new(false),
        });
        let out = run_opts.deploy.out.clone();
        let mut child = run_command(&opts.vg, &run_opts)?.spawn().map_err(|e| {
            vg_node::process::input(format!("{}: cannot start: {e}", opts.vg.display()))
        })?;
        let pid = child.id();
        let (stdout, stderr) = (child.stdout.take(), child.stderr.take());
        let ended = std::thread::scope(|scope| {
            let shared_s = &shared;
            let out_s = &out;
            if opts.kill_every_s > 0.0 {
                let seed = opts.seed.wrapping_mul(1_000_003).wrapping_add(k);
                let schedule = &schedule;
                scope.spawn(move || {
                    killer(shared_s, pid, out_s, opts.kill_every_s, seed, schedule, say)
                });
            }
            let series_s = &series;
            scope.spawn(move || sampler(shared_s, series_s, pid));
            let summary = scope.spawn(move || {
                let mut text = String::new();
                if let Some(mut o) = stdout {
                    let _ = o.read_to_string(&mut text);
                }
                text
            });
            let last_line = scope.spawn(move || {
                let mut last = String::new();
                if let Some(e) = stderr {
                    for line in BufReader::new(e).lines().map_while(|l| l.ok()) {
                        if navigation_began(&line) {
                            shared_s.navigating.store(true, Ordering::Relaxed);
                        }
                        if passed_on(&line) {
                            say(&line);
                        }
                        if !line.trim().is_empty() {
                            last = line;
                        }
                    }
                }
                last
            });
            let waited = wait_run(&mut child, say);
            shared.stop.store(true, Ordering::Relaxed);
            let summary = summary.join().unwrap_or_default();
            let last_line = last_line.join().unwrap_or_default();
            match waited {
                Err(e) => Ended::Failed(format!("waiting for vg run (pid {pid}): {e}")),
                Ok((status, _)) if status.success() => {
                    match serde_json::from_str::<serde_json::Value>(&summary) {
                        Ok(v) => Ended::Finished(v),
                        Err(e) => Ended::Failed(format!("vg run's summary is not JSON: {e}")),
                    }
                }
                Ok((_, Some(signal))) => Ended::Stopped(signal),
                Ok((status, None)) => match status.code() {
                    Some(130) => Ended::Stopped(vg_node::process::Interrupted::Sigint),
                    Some(143) => Ended::Stopped(vg_node::process::Interrupted::Sigterm),
                    _ => Ended::Failed(format!("vg run {status}: {last_line}")),
                },
            }
        });
        report.kills += shared.kills.load(Ordering::Relaxed);
        report.stops += shared.stops.load(Ordering::Relaxed);
        if let Ok(k) = shared.killed.lock() {
            killed_all.extend(k.iter().copied());
        }
        let ended = match ended {
            Ended::Finished(summary) => match committed(&out) {
                Some(graph) => Ok((summary, graph)),
                None => Err(format!(
                    "{}: the run's graph cannot be read",
                    out.join("graph.bin").display()
                )),
            },
            Ended::Stopped(signal) => {
                // Ctrl-C or SIGTERM: the user stops the whole of chaos, not one run.
                return Err(signal.into());
            }
            Ended::Failed(why) => Err(why),
        };
        match ended {
            Ok((summary, graph)) => {
                let restarts: u64 = summary["processes"]
                    .as_array()
                    .map(|ps| ps.iter().filter_map(|p| p["restarts"].as_u64()).sum())
                    .unwrap_or(0);
                report.restarts += restarts;
                let lost: u64 = shared
                    .committed
                    .lock()
                    .map(|c| c.missing(&graph))
                    .unwrap_or(0);
                report.lost += lost;
                say(&format!(
                    "[chaos] run {k}: {} nodes, {} links, {restarts} restarts, lost {lost}",
                    summary["nodes"], summary["links"],
                ));
            }
            Err(why) => {
                report.completed = false;
                say(&format!("[chaos] run {k} failed: {why}"));
                report.failures.push(format!("run {k}: {why}"));
            }
        }
        // Every host's bus space, when the launch file runs several here.
        let mut spaces: Vec<Option<String>> = vec![vg_node::bus::space_from_env()];
        if let Ok(file) = crate::launch::Launch::load(&opts.run.deploy.launch) {
            spaces.extend(
                file.file
                    .hosts()
                    .iter()
                    .map(|h| Some(crate::hosts::space_name(&prefix, h))),
            );
        }
        let left: u64 = spaces
            .iter()
            .map(|space| {
                vg_node::bus::services_in(&prefix, space.as_deref()).map_or(0, |s| s.len() as u64)
            })
            .sum();
        if left > 0 {
            say(&format!(
                "[chaos] run {k}: {left} services left on {prefix}"
            ));
        }
        report.services_left += left;
        // This process between runs, after everything it does for one (the services
        // listed last: iceoryx2 sets up its own state the first time), everything of the
        // run dropped: what it holds for a run (what was committed before the kills, the
        // run's summary) is gone, a leak stays. Sampled after OWN_WARM_UP.
        drop(shared);
        let heap = settle_heap();
        report.chaos_heap_kib.extend(heap);
        let own = rss_anon_kib("self");
        if let Some(kib) = own {
            say(&format!(
                "[chaos] run {k}: vg chaos's RssAnon {kib} KiB{}",
                heap.map_or(String::new(), |h| format!(", heap in use {h} KiB"))
            ));
        }
        if began.elapsed() < OWN_WARM_UP {
            // Not yet.
        } else if let (Some(kib), Ok(mut series)) = (own, series.lock()) {
            match series.iter_mut().find(|s| s.name == "vg chaos") {
                Some(s) => s.add(kib, true),
                None => series.push(RssSeries::new(
                    "vg chaos".to_owned(),
                    std::process::id(),
                    kib,
                    true,
                )),
            }
        }
    }
    let rss: Vec<RssSeries> = series
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .filter(|s| !killed_all.contains(&s.pid))
        .collect();
    report.rss_growth_run_max = rss
        .iter()
        .filter(|s| s.samples >= 2 && s.first_kib > 0)
        .map(|s| s.last_kib as f64 / s.first_kib as f64)
        .fold(1.0, f64::max);
    let steady: Vec<f64> = rss
        .iter()
        .filter(|s| s.steady_samples >= 2 && s.steady_first_kib > 0)
        .map(|s| s.steady_last_kib as f64 / s.steady_first_kib as f64)
        .collect();
    report.rss_steady_series = steady.len() as u64;
    report.rss_growth_max = steady.into_iter().fold(1.0, f64::max);
    report.rss = rss;
    report.seconds = began.elapsed().as_secs_f64();
    Ok(report)
}

/// The report as a few lines.
pub fn table(r: &ChaosReport) -> String {
    format!(
        "completed        {}\nruns             {}\nkills            {} (and {} stops)\nrestarts         {}\nlost             {}\nservices left    {}\nrss growth max   {:.3} (steady, {} series; {:.3} over whole runs)\nseconds          {:.0}\n",
        r.completed,
        r.runs,
        r.kills,
        r.stops,
        r.restarts,
        r.lost,
        r.services_left,
        r.rss_growth_max,
        r.rss_steady_series,
        r.rss_growth_run_max,
        r.seconds
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use vg_graph::EdgeKind;

    fn ring(k: u32) -> Vec<f32> {
        (0..RING)
            .map(|j| 0.5 + 0.4 * ((j as f32) * 0.2 + k as f32).sin())
            .collect()
    }

    /// A run is `vg run` told everything the run's options say, its summary as JSON.
    #[test]
    fn a_run_is_vg_run_with_the_options_on_its_command_line() {
        let opts = RunOptions {
            deploy: crate::run::DeployOptions {
                prefix: Some("p-1".into()),
                clock: Some(crate::launch::Clock::Realtime),
                calibration: Some("c.json".into()),
                calibration_segments: 40,
                ..crate::run::DeployOptions::new(
                    "launch/khepera-emu.toml".into(),
                    "worlds/hall.toml".into(),
                    7,
                    "/tmp/o".into(),
                    150.0,
                )
            },
            trials: 3,
        };
        let cmd = run_command(Path::new("/bin/vg"), &opts).expect("command");
        assert_eq!(cmd.get_program(), "/bin/vg");
        let args: Vec<String> = cmd
            .get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let joined = args.join(" ");
        assert_eq!(
            joined,
            "run --launch launch/khepera-emu.toml --world worlds/hall.toml --duration 150 \
             --seed 7 --out /tmp/o --trials 3 --calibration-segments 40 --prefix p-1 \
             --calibration c.json --clock realtime --json"
        );
        // What vg run cannot be told is refused, not dropped.
        let mut spin = opts.clone();
        spin.deploy.spin_us = Some(50);
        assert!(run_command(Path::new("/bin/vg"), &spin).is_err());
        assert!(passed_on("[launch] restarting graph in 0.5 s"));
        assert!(passed_on(
            r#"{"level":"info","msg":"[run] trial 4: a process restarted during it"}"#
        ));
        assert!(!passed_on("vg run: exploring 40% (1200 of 3000)"));
        assert!(navigation_began("vg run: navigation"));
        assert!(!navigation_began("vg run: link test 10% (4 of 40)"));
    }

    /// Growth in a phase met for the first time is not judged; growth after it is.
    #[test]
    fn steady_samples_start_once_every_phase_has_begun() {
        let mut s = RssSeries::new("vg-graph".to_owned(), 7, 3600, false);
        s.add(3700, false);
        s.add(7400, true);
        s.add(7400, true);
        assert_eq!((s.first_kib, s.last_kib, s.samples), (3600, 7400, 4));
        assert_eq!(
            (s.steady_first_kib, s.steady_last_kib, s.steady_samples),
            (7400, 7400, 2)
        );
        s.add(8200, true);
        assert_eq!((s.steady_first_kib, s.steady_last_kib), (7400, 8200));
    }

    /// What `lost` counts: a node gone, a node whose view changed, a link gone — and
    /// nothing for a graph that only grew; what several snapshots hold counts once.
    #[test]
    fn missing_counts_what_a_later_graph_lacks() {
        let mut before = ViewGraph::new(RING);
        for k in 0..3 {
            before.add_node(&ring(k), 0.0, None).expect("node");
        }
        before.add_edge(0, 1, EdgeKind::Link).expect("link");
        let mut grown = before.clone();
        grown.add_node(&ring(9), 1.0, None).expect("node");
        grown.add_edge(1, 2, EdgeKind::Link).expect("link");
        let mut committed = Committed::default();
        committed.add(&before);
        assert_eq!(committed.missing(&grown), 0);
        let mut shorter = ViewGraph::new(RING);
        shorter.add_node(&ring(0), 0.0, None).expect("node");
        shorter.add_node(&ring(5), 0.0, None).expect("node");
        // Node 1 changed, node 2 and link 0–1 gone.
        assert_eq!(committed.missing(&shorter), 3);
        // The same graph snapshotted again, then the grown one: node 3 and link 1–2
        // join, nothing is counted twice.
        committed.add(&before);
        committed.add(&grown);
        assert_eq!(committed.missing(&grown), 0);
        assert_eq!(committed.missing(&shorter), 5);
    }
}
