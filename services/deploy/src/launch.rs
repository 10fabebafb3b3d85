//! Launch files (docs/launch.md) and the supervisor that starts, watches and restarts the
//! processes they name.
//!
//! Every fault of a launch file — a key it does not know, an exec that cannot be found,
//! two processes of one name, a placeholder nobody fills — is an input error found
//! before anything starts.
//!
//! The supervisor runs in the caller's thread: [`Supervisor::poll`] reaps processes that
//! ended and restarts them per policy, with a backoff that doubles from 0.5 s to 8 s
//! (reset once a process has stayed up for 10 s). Before a restart the iceoryx2
//! resources the dead process left are cleaned up. Each child runs in its own process
//! group (a Ctrl-C in the terminal reaches the supervisor only, which shuts the others
//! down in order) and is sent SIGTERM if the supervisor itself dies. Children's output
//! lines are prefixed with their name, by one relay thread for all of them
//! ([`crate::relay`]).

use std::collections::BTreeSet;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};

use vg_node::process::input;

/// The clock a deployment runs on (docs/launch.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Frame k+1 only after the motion command for frame k: exploration is
    /// deterministic (one graph.bin per seed); trials `vg run` starts over the bus are
    /// not repeatable to the frame.
    Lockstep,
    /// The camera at its rate against the wall clock.
    Realtime,
}

impl Clock {
    /// The name used in files and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

/// When a process that ended is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Never.
    Never,
    /// When it ended with a failure status or was killed by a signal.
    OnFailure,
    /// Whenever it ended.
    Always,
}

fn default_clock() -> Clock {
    Clock::Lockstep
}
fn default_rate() -> f64 {
    30.0
}
fn default_lockstep_rate() -> f64 {
    10.0
}
fn default_restart() -> Restart {
    Restart::OnFailure
}

/// A launch file as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// The clock (`--clock` overrides it).
    #[serde(default = "default_clock")]
    pub clock: Clock,
    /// Camera rate in realtime mode, Hz.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Frames per simulated second in lockstep mode.
    #[serde(default = "default_lockstep_rate")]
    pub lockstep_rate_hz: f64,
    /// In realtime: µs each loop stage spins for its next sample around the time it
    /// is due (`{spin_us}`; 0 in lockstep; docs/launch.md "Spinning").
    #[serde(default)]
    pub spin_us: u32,
    /// How the stages spend that window (`{spin_mode}`): `"yield"` spins in the stage,
    /// `"idle"` blocks with the idle CPUs kept polling (docs/launch.md "Spinning").
    #[serde(default)]
    pub spin_mode: vg_node::spin::SpinMode,
    /// While the deployment runs, the supervisor holds a CPU latency request of this
    /// many µs (0: idle CPUs poll instead of halting; docs/launch.md "Spinning").
    pub cpu_latency_us: Option<u32>,
    /// The processes, in start order.
    #[serde(default)]
    pub process: Vec<ProcessSpec>,
    /// Across hosts: the host the tools (`vg run`, `vg view`, …) run on; default the
    /// host of the graph process, else the first host.
    pub operator: Option<String>,
    /// Across hosts: how each host's bridge reaches the others (`[host.NAME]`).
    #[serde(default)]
    pub host: std::collections::BTreeMap<String, crate::placement::HostSpec>,
}

impl LaunchFile {
    /// Parses and checks launch-file `text` (named `path` in messages): the processes,
    /// their names, rates and placeholders; not yet whether their binaries exist.
    pub fn parse(text: &str, path: &Path) -> Result<LaunchFile> {
        let file: LaunchFile = toml::from_str(text).map_err(|e| {
            let at = vg_interfaces::codec::position_suffix(text, e.span());
            input(format!(
                "{}{at}: {}",
                path.display(),
                e.message().trim().replace('\n', " ")
            ))
        })?;
        let bad = |what: String| input(format!("{}: {what}", path.display()));
        if file.process.is_empty() {
            return Err(bad("no [[process]] to start".into()));
        }
        for (key, v) in [
            ("rate_hz", file.rate_hz),
            ("lockstep_rate_hz", file.lockstep_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 10_000.0) {
                return Err(bad(format!("{key} = {v}: must be in (0, 10000]")));
            }
        }
        if file.spin_us > vg_node::spin::MAX_SPIN_US {
            return Err(bad(format!(
                "spin_us = {}: must be at most {}",
                file.spin_us,
                vg_node::spin::MAX_SPIN_US
            )));
        }
        let mut names = BTreeSet::new();
        for p in &file.process {
            let valid = !p.name.is_empty()
                && p.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !valid {
                return Err(bad(format!(
                    "process name {:?}: use letters, digits, - and _",
                    p.name
                )));
            }
            if !names.insert(p.name.as_str()) {
                return Err(bad(format!("two processes are named {:?}", p.name)));
            }
            if let Some(cpus) = &p.cpu {
                let list = cpus.list();
                if list.is_empty() {
                    return Err(bad(format!("process {}: cpu = []: name a CPU", p.name)));
                }
                if let Some(c) = list.iter().find(|&&c| c > MAX_CPU) {
                    return Err(bad(format!(
                        "process {}: cpu {c}: must be at most {MAX_CPU}",
                        p.name
                    )));
                }
            }
            if let Some(prio) = p.priority
                && !(1..=99).contains(&prio)
            {
                return Err(bad(format!(
                    "process {}: priority = {prio}: SCHED_FIFO priorities are 1 to 99",
                    p.name
                )));
            }
            for a in &p.args {
                for name in placeholders(a).map_err(|e| bad(format!("process {}: {e}", p.name)))? {
                    if !PLACEHOLDERS.contains(&name) {
                        return Err(bad(format!(
                            "process {}: unknown placeholder {{{name}}} (known: {})",
                            p.name,
                            PLACEHOLDERS.map(|n| format!("{{{n}}}")).join(" ")
                        )));
                    }
                }
            }
        }
        file.check_hosts().map_err(bad)?;
        Ok(file)
    }

    /// The hosts the processes name, in order of first appearance (none: one host).
    pub fn hosts(&self) -> Vec<String> {
        let mut hosts: Vec<String> = Vec::new();
        for p in &self.process {
            if let Some(h) = &p.host
                && !hosts.contains(h)
            {
                hosts.push(h.clone());
            }
        }
        hosts
    }

    /// The host the tools run on (hosts named only).
    pub fn operator(&self) -> Option<String> {
        if let Some(o) = &self.operator {
            return Some(o.clone());
        }
        let graph = self
            .process
            .iter()
            .find(|p| exec_name(&p.exec) == "vg-graph")
            .and_then(|p| p.host.clone());
        graph.or_else(|| self.hosts().into_iter().next())
    }

    /// Which host runs which exec, and where the tools are (hosts named only).
    pub fn placement(&self) -> Option<crate::placement::Placement> {
        Some(crate::placement::Placement {
            processes: self
                .process
                .iter()
                .map(|p| {
                    (
                        exec_name(&p.exec).to_owned(),
                        p.host.clone().unwrap_or_default(),
                    )
                })
                .collect(),
            operator: self.operator()?,
        })
    }

    fn check_hosts(&self) -> Result<(), String> {
        let named = self.process.iter().filter(|p| p.host.is_some()).count();
        if named == 0 {
            if self.operator.is_some() || !self.host.is_empty() {
                return Err("`operator` and [host.*] need processes placed with `host = …`".into());
            }
            return Ok(());
        }
        if let Some(p) = self.process.iter().find(|p| p.host.is_none()) {
            return Err(format!(
                "process {} has no `host` while others have one: place every process or none",
                p.name
            ));
        }
        let hosts = self.hosts();
        for h in &hosts {
            if !vg_interfaces::topics::valid_host(h) {
                return Err(format!(
                    "host {h:?}: use letters, digits, - and _ (at most 32)"
                ));
            }
        }
        if let Some(o) = &self.operator
            && !hosts.contains(o)
        {
            return Err(format!(
                "operator = {o:?} runs no process (hosts: {})",
                hosts.join(", ")
            ));
        }
        for h in self.host.keys() {
            if !hosts.contains(h) {
                return Err(format!(
                    "[host.{h}] is no process's host (hosts: {})",
                    hosts.join(", ")
                ));
            }
        }
        for p in &self.process {
            if exec_name(&p.exec) == BRIDGE {
                return Err(format!(
                    "process {}: the bridges are started for each host, not listed",
                    p.name
                ));
            }
        }
        Ok(())
    }
}

/// The bridge between hosts' buses.
pub const BRIDGE: &str = "vg-bridge";

/// The file name of an exec (`vg-graph` of `../target/debug/vg-graph`).
fn exec_name(exec: &str) -> &str {
    exec.rsplit('/').next().unwrap_or(exec)
}

/// One `[[process]]` of a launch file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Unique name; the prefix of its log lines.
    pub name: String,
    /// The binary: next to `vg` first, then on PATH (or a path, if it has a slash).
    pub exec: String,
    /// Arguments, with placeholders.
    #[serde(default)]
    pub args: Vec<String>,
    /// Restart policy.
    #[serde(default = "default_restart")]
    pub restart: Restart,
    /// The host it runs on, across hosts (docs/launch.md, "Hosts").
    pub host: Option<String>,
    /// The CPUs it may run on (`cpu = 1` or `cpu = [0, 1]`); any, by default. Where
    /// some are not online, one line says so and it runs on those that are (on any, if
    /// none is).
    pub cpu: Option<Cpus>,
    /// Real-time priority, `SCHED_FIFO` 1–99; normal scheduling by default. Where it is
    /// not permitted (no `CAP_SYS_NICE`, no rtprio limit), one line says so and it runs
    /// at normal priority.
    pub priority: Option<u8>,
}

/// A launch file's `cpu`: one CPU or several.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum Cpus {
    /// `cpu = 1`.
    One(usize),
    /// `cpu = [0, 1]`.
    Many(Vec<usize>),
}

impl Cpus {
    /// The CPUs, in the order written.
    pub fn list(&self) -> Vec<usize> {
        match self {
            Cpus::One(c) => vec![*c],
            Cpus::Many(v) => v.clone(),
        }
    }
}

/// The highest CPU number a `cpu` key may name (the kernel's `CPU_SETSIZE` − 1).
pub const MAX_CPU: usize = 1023;

/// The placeholders a launch file may use in `args`.
pub const PLACEHOLDERS: [&str; 12] = [
    "world",
    "seed",
    "out",
    "prefix",
    "calibration",
    "calibration_segments",
    "t_d_m",
    "duration",
    "clock",
    "rate_hz",
    "spin_us",
    "spin_mode",
];

/// A launch file checked: every exec found, every placeholder known.
#[derive(Debug, Clone, PartialEq)]
pub struct Launch {
    /// The file it came from.
    pub path: PathBuf,
    /// Its contents.
    pub file: LaunchFile,
    /// Each process's binary, resolved.
    pub execs: Vec<PathBuf>,
}

impl Launch {
    /// Reads and checks a launch file (a shipped one, `launch/….toml`, from any
    /// directory: [`vg_interfaces::bundled`]).
    pub fn load(path: &Path) -> Result<Launch> {
        let text = vg_interfaces::bundled::read(path)
            .map_err(|e| input(format!("{}: {e}", path.display())))?;
        Launch::parse(&text, path)
    }

    /// Checks launch-file `text` (named `path` in messages) and finds its binaries.
    pub fn parse(text: &str, path: &Path) -> Result<Launch> {
        let file = LaunchFile::parse(text, path)?;
        let bad = |what: String| input(format!("{}: {what}", path.display()));
        let mut execs = Vec::new();
        for p in &file.process {
            execs.push(find_exec(&p.exec).ok_or_else(|| {
                bad(format!(
                    "process {}: exec {:?} not found next to vg or on PATH",
                    p.name, p.exec
                ))
            })?);
        }
        Ok(Launch {
            path: path.to_owned(),
            file,
            execs,
        })
    }

    /// Whether any process's arguments use placeholder `name`.
    pub fn uses(&self, name: &str) -> bool {
        self.file.process.iter().any(|p| {
            p.args
                .iter()
                .any(|a| placeholders(a).is_ok_and(|v| v.contains(&name)))
        })
    }

    /// The command lines to start, with the placeholders filled in from `values`.
    pub fn commands(&self, values: &Values) -> Vec<ProcessCommand> {
        self.file
            .process
            .iter()
            .zip(&self.execs)
            .map(|(p, exec)| ProcessCommand {
                name: p.name.clone(),
                exec: exec.clone(),
                args: p.args.iter().map(|a| values.fill(a)).collect(),
                restart: p.restart,
                space: None,
                cpus: p.cpu.as_ref().map(Cpus::list).unwrap_or_default(),
                priority: p.priority,
            })
            .collect()
    }
}

/// The placeholders in `arg`, or why its braces do not parse.
fn placeholders(arg: &str) -> Result<Vec<&str>, String> {
    let mut out = Vec::new();
    let mut rest = arg;
    while let Some(open) = rest.find('{') {
        let after = &rest[open + 1..];
        let close = after
            .find('}')
            .ok_or_else(|| format!("argument {arg:?} has an unclosed {{"))?;
        out.push(&after[..close]);
        rest = &after[close + 1..];
    }
    if rest.contains('}') {
        return Err(format!("argument {arg:?} has a stray }}"));
    }
    Ok(out)
}

/// Finds `exec`: a path as given if it has a slash, else next to the running binary,
/// else on PATH.
pub fn find_exec(exec: &str) -> Option<PathBuf> {
    let runnable = |p: &Path| {
        use std::os::unix::fs::PermissionsExt;
        p.metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    if exec.is_empty() {
        return None;
    }
    if exec.contains('/') {
        let p = PathBuf::from(exec);
        return runnable(&p).then_some(p);
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join(exec)));
    if let Some(p) = beside.filter(|p| runnable(p)) {
        return Some(p);
    }
    std::env::var_os("PATH").and_then(|path| {
        std::env::split_paths(&path)
            .map(|d| d.join(exec))
            .find(|p| runnable(p))
    })
}

/// What the placeholders stand for.
#[derive(Debug, Clone, PartialEq)]
pub struct Values {
    /// `{world}`.
    pub world: PathBuf,
    /// `{seed}`.
    pub seed: u64,
    /// `{out}`.
    pub out: PathBuf,
    /// `{prefix}`.
    pub prefix: String,
    /// `{calibration}`: the calibration file (threshold, learned classifier, t_d),
    /// `{out}/calibration.json`: a given one copied there, or the one the graph process
    /// drives and writes.
    pub calibration: PathBuf,
    /// `{calibration_segments}`: segments of the calibration drive.
    pub calibration_segments: usize,
    /// `{t_d_m}`: the classifier's spatial scale t_d, m: a given calibration's, else a
    /// twentieth of the world's diagonal (the harness's setting).
    pub t_d_m: f64,
    /// `{duration}`: seconds of exploration (infinite: until stopped).
    pub duration_s: f64,
    /// `{clock}`.
    pub clock: Clock,
    /// `{rate_hz}`: the camera rate in realtime mode, frames per simulated second in
    /// lockstep.
    pub rate_hz: f64,
    /// `{spin_us}`: the launch file's `spin_us` (or `--spin-us`) in realtime, 0 in
    /// lockstep.
    pub spin_us: u32,
    /// `{spin_mode}`: the launch file's `spin_mode` (or `--spin-mode`).
    pub spin_mode: vg_node::spin::SpinMode,
}

impl Values {
    fn fill(&self, arg: &str) -> String {
        let duration = if self.duration_s.is_finite() {
            self.duration_s.to_string()
        } else {
            "inf".to_owned()
        };
        arg.replace("{world}", &self.world.display().to_string())
            .replace("{seed}", &self.seed.to_string())
            .replace("{out}", &self.out.display().to_string())
            .replace("{prefix}", &self.prefix)
            .replace(
                "{calibration_segments}",
                &self.calibration_segments.to_string(),
            )
            .replace("{calibration}", &self.calibration.display().to_string())
            .replace("{t_d_m}", &self.t_d_m.to_string())
            .replace("{duration}", &duration)
            .replace("{clock}", self.clock.name())
            .replace("{rate_hz}", &self.rate_hz.to_string())
            .replace("{spin_us}", &self.spin_us.to_string())
            .replace("{spin_mode}", self.spin_mode.name())
    }
}

/// A process to start: its launch-file entry with everything filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessCommand {
    /// Its name.
    pub name: String,
    /// The binary.
    pub exec: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
    /// Restart policy.
    pub restart: Restart,
    /// The bus space it joins (`vg_node::bus::SPACE_ENV`): a host's own when several
    /// hosts run on one machine; `None`: the supervisor's.
    pub space: Option<String>,
    /// The CPUs it may run on; empty: any.
    pub cpus: Vec<usize>,
    /// Its `SCHED_FIFO` priority, if it has one.
    pub priority: Option<u8>,
}

pub use crate::relay::LogSink;

/// What the supervisor knows of one process.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessStatus {
    /// Its name.
    pub name: String,
    /// Its current pid (the last one, if it is not running).
    pub pid: u32,
    /// Times it was restarted.
    pub restarts: u32,
    /// Whether it is running.
    pub running: bool,
    /// How it last ended, if it has.
    pub last_exit: Option<String>,
}

struct Slot {
    command: ProcessCommand,
    child: Option<Child>,
    status: ProcessStatus,
    started: Instant,
    backoff: Duration,
    restart_at: Option<Instant>,
    ever_up: bool,
}

/// Where and how a process is to run (its `cpu` and `priority` keys), prepared before
/// the fork so that the child only makes the system calls.
#[derive(Clone, Copy)]
struct Placing {
    cpus: Option<libc::cpu_set_t>,
    priority: Option<libc::c_int>,
}

impl Placing {
    fn new(command: &ProcessCommand) -> Placing {
        let cpus = (!command.cpus.is_empty()).then(|| {
            // SAFETY: cpu_set_t is plain bits; all zeroes is the empty set.
            let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
            for &c in &command.cpus {
                // SAFETY: CPU_SET writes one bit of `set`, and ignores CPUs beyond the
                // set's size (the launch file's check keeps them within it).
                unsafe { libc::CPU_SET(c, &mut set) };
            }
            set
        });
        Placing {
            cpus,
            priority: command.priority.map(libc::c_int::from),
        }
    }

    /// In the child, before exec: asks for the CPUs and the priority, ignoring a
    /// refusal ([`Placing::check`] reports it from the parent). Both survive exec, and
    /// every thread the process starts inherits them.
    fn apply(&self) {
        if let Some(set) = &self.cpus {
            // SAFETY: a system call on this process, reading `set` (valid, sized).
            unsafe {
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
            }
        }
        if let Some(p) = self.priority {
            let param = libc::sched_param { sched_priority: p };
            // SAFETY: a system call on this process, reading `param`.
            unsafe {
                libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
            }
        }
    }

    /// What did not take in process `pid` (named `name`), one line each.
    fn check(&self, pid: u32, name: &str) -> Vec<String> {
        let mut lines = Vec::new();
        if let Some(want) = &self.cpus
            && let Some(got) = vg_node::spin::cpus_of(pid)
        {
            let want = cpus_in(want);
            if want != got {
                lines.push(format!(
                    "[launch] {name}: cpu {} asked, not all online (the machine has {} CPUs online): it runs on {}",
                    list_cpus(&want),
                    std::thread::available_parallelism().map_or(1, |n| n.get()),
                    list_cpus(&got)
                ));
            }
        }
        if let Some(p) = self.priority {
            // SAFETY: a system call reading nothing of ours.
            let policy = unsafe { libc::sched_getscheduler(pid as libc::pid_t) };
            if policy >= 0 && policy != libc::SCHED_FIFO {
                lines.push(format!(
                    "[launch] {name}: priority {p} not permitted (SCHED_FIFO needs CAP_SYS_NICE or an rtprio limit); it runs at normal priority"
                ));
            }
        }
        lines
    }
}

/// The CPUs of `set`.
fn cpus_in(set: &libc::cpu_set_t) -> Vec<usize> {
    (0..=MAX_CPU)
        // SAFETY: CPU_ISSET reads one bit of `set`, within its size.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, set) })
        .collect()
}

/// `cpus` as a launch file writes them: `0,1`.
fn list_cpus(cpus: &[usize]) -> String {
    let v: Vec<String> = cpus.iter().map(|c| c.to_string()).collect();
    v.join(",")
}

/// Backoff before the first restart.
const FIRST_BACKOFF: Duration = Duration::from_millis(500);
/// Longest backoff.
const MAX_BACKOFF: Duration = Duration::from_secs(8);
/// A process up this long gets its backoff reset.
const STABLE: Duration = Duration::from_secs(10);
/// How long processes get to end after SIGTERM before SIGKILL.
const GRACE: Duration = Duration::from_secs(5);

/// Starts and supervises a deployment's processes (see the module documentation).
pub struct Supervisor {
    slots: Vec<Slot>,
    /// The CPU latency request held for the deployment (`cpu_latency_us`), if any.
    latency: Option<vg_node::idle::CpuLatency>,
    log: LogSink,
    relay: crate::relay::Relay,
    /// One node in each bus space its processes join (to clean up after the dead).
    buses: Vec<vg_node::bus::Bus>,
}

impl Supervisor {
    /// Starts every process of `commands`, in order, on the deployment `prefix`.
    pub fn start(commands: Vec<ProcessCommand>, prefix: &str, log: LogSink) -> Result<Supervisor> {
        let mut spaces: Vec<Option<&str>> = Vec::new();
        for c in &commands {
            let space = c.space.as_deref();
            if !spaces.contains(&space) {
                spaces.push(space);
            }
        }
        if spaces.is_empty() {
            spaces.push(None);
        }
        let mut buses = Vec::new();
        for space in spaces {
            let own = vg_node::bus::space_from_env();
            let space = space.or(own.as_deref());
            buses.push(
                vg_node::bus::Bus::open_in(prefix, "launch", space).context("joining the bus")?,
            );
        }
        let relay = crate::relay::Relay::start(log.clone()).context("starting the output relay")?;
        let mut sup = Supervisor {
            slots: Vec::new(),
            latency: None,
            log,
            relay,
            buses,
        };
        for command in commands {
            let status = ProcessStatus {
                name: command.name.clone(),
                pid: 0,
                restarts: 0,
                running: false,
                last_exit: None,
            };
            sup.slots.push(Slot {
                command,
                child: None,
                status,
                started: Instant::now(),
                backoff: FIRST_BACKOFF,
                restart_at: None,
                ever_up: false,
            });
        }
        for i in 0..sup.slots.len() {
            if let Err(e) = sup.spawn(i) {
                sup.shutdown();
                return Err(e);
            }
        }
        Ok(sup)
    }

    /// Holds a CPU latency request of `us` µs for as long as the supervisor lives
    /// (`cpu_latency_us`), saying so in one line; where the kernel's device cannot be
    /// opened, one line says why and the deployment runs without it.
    pub fn hold_cpu_latency(&mut self, us: u32) {
        let device = vg_node::idle::DEVICE;
        match vg_node::idle::CpuLatency::request(us) {
            Ok(request) => {
                self.latency = Some(request);
                (self.log)(&format!(
                    "[launch] cpu_latency_us = {us}: held while the deployment runs ({device}{})",
                    if us == 0 { "; idle CPUs poll" } else { "" }
                ));
            }
            Err(e) => (self.log)(&format!(
                "[launch] cpu_latency_us = {us} not held ({device}: {e}); idle CPUs may sleep as deep as they will"
            )),
        }
    }

    fn spawn(&mut self, i: usize) -> Result<()> {
        let slot = &mut self.slots[i];
        let mut cmd = Command::new(&slot.command.exec);
        cmd.args(&slot.command.args)
            .env("VG_PROCESS", &slot.command.name)
            .env("VG_RESTARTS", slot.status.restarts.to_string())
            .env(vg_node::log::FORMAT_ENV, vg_node::log::format().name())
            .envs(
                slot.command
                    .space
                    .as_ref()
                    .map(|space| (vg_node::bus::SPACE_ENV, space)),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        let placing = Placing::new(&slot.command);
        // SAFETY: `set_pdeathsig` is a single prctl call; `Placing::apply` makes two
        // system calls on memory prepared before the fork (a CPU set and a scheduling
        // parameter, copied into the closure). All are async-signal-safe, none
        // allocates or takes a lock.
        unsafe {
            cmd.pre_exec(move || {
                nix::sys::prctl::set_pdeathsig(Some(Signal::SIGTERM))
                    .map_err(std::io::Error::from)?;
                placing.apply();
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|e| {
            input(format!(
                "{}: cannot start {}: {e}",
                slot.command.name,
                slot.command.exec.display()
            ))
        })?;
        if slot.status.restarts == 0 {
            for line in placing.check(child.id(), &slot.command.name) {
                (self.log)(&line);
            }
        }
        if let Some(out) = child.stdout.take() {
            self.relay.add(&slot.command.name, out.into());
        }
        if let Some(err) = child.stderr.take() {
            self.relay.add(&slot.command.name, err.into());
        }
        slot.status.pid = child.id();
        slot.status.running = true;
        slot.started = Instant::now();
        slot.child = Some(child);
        slot.restart_at = None;
        Ok(())
    }

    /// Reaps processes that ended and restarts those due. A process that exits with
    /// status 2 (bad input) before it was ever up for a second is fatal: everything is
    /// shut down and the error returned. So is one that exits with
    /// [`EXIT_CANNOT_WRITE`](vg_node::process::EXIT_CANNOT_WRITE) at any time (a full
    /// disk, a read-only folder).
    pub fn poll(&mut self) -> Result<()> {
        let now = Instant::now();
        let mut cleaned = false;
        for i in 0..self.slots.len() {
            let ended = match self.slots[i].child.as_mut().map(Child::try_wait) {
                Some(Ok(Some(status))) => Some(status),
                Some(Ok(None)) | None => None,
                Some(Err(e)) => return Err(anyhow::anyhow!("waiting for a process: {e}")),
            };
            if let Some(status) = ended {
                let slot = &mut self.slots[i];
                slot.child = None;
                slot.status.running = false;
                let up = now.duration_since(slot.started);
                slot.ever_up |= up >= Duration::from_secs(1);
                let how = describe(status);
                (self.log)(&format!(
                    "[launch] {} (pid {}) {how}",
                    slot.command.name, slot.status.pid
                ));
                slot.status.last_exit = Some(how.clone());
                if status.code() == Some(2) && !slot.ever_up {
                    let name = slot.command.name.clone();
                    self.shutdown();
                    return Err(input(format!(
                        "{name} refused its arguments ({how}); see its line above"
                    )));
                }
                // The disk refuses its output: a restart would fail again.
                if status.code() == Some(i32::from(vg_node::process::EXIT_CANNOT_WRITE)) {
                    let name = slot.command.name.clone();
                    self.shutdown();
                    return Err(anyhow::anyhow!(
                        "{name} cannot write its output (the disk is full or read-only; its line above says which file): stopped"
                    ));
                }
                let again = match slot.command.restart {
                    Restart::Never => false,
                    Restart::OnFailure => !status.success(),
                    Restart::Always => true,
                };
                if again {
                    if up >= STABLE {
                        slot.backoff = FIRST_BACKOFF;
                    }
                    slot.restart_at = Some(now + slot.backoff);
                    (self.log)(&format!(
                        "[launch] restarting {} in {:.1} s",
                        slot.command.name,
                        slot.backoff.as_secs_f64()
                    ));
                    slot.backoff = (slot.backoff * 2).min(MAX_BACKOFF);
                }
            }
            if self.slots[i].restart_at.is_some_and(|t| now >= t) {
                if !cleaned {
                    for bus in &self.buses {
                        bus.cleanup_dead_nodes();
                    }
                    cleaned = true;
                }
                self.slots[i].status.restarts += 1;
                self.spawn(i)?;
            }
        }
        Ok(())
    }

    /// Where every process stands.
    pub fn status(&self) -> Vec<ProcessStatus> {
        self.slots.iter().map(|s| s.status.clone()).collect()
    }

    /// Whether every process has ended and none is due to restart.
    pub fn all_done(&self) -> bool {
        self.slots
            .iter()
            .all(|s| s.child.is_none() && s.restart_at.is_none())
    }

    /// Ends every process, the last started first (the services before the drivers
    /// they talk to): SIGTERM, a second for each to exit before the next is asked, 5 s
    /// in all, then SIGKILL; then cleans up what they left on the bus.
    pub fn shutdown(&mut self) {
        let deadline = Instant::now() + GRACE;
        for slot in self.slots.iter_mut().rev() {
            slot.restart_at = None;
            let Some(child) = &mut slot.child else {
                continue;
            };
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
            let own = (Instant::now() + Duration::from_secs(1)).min(deadline);
            while Instant::now() < own {
                if let Ok(Some(status)) = child.try_wait() {
                    slot.status.last_exit = Some(describe(status));
                    slot.status.running = false;
                    slot.child = None;
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        loop {
            let mut left = false;
            for slot in &mut self.slots {
                if let Some(child) = &mut slot.child {
                    match child.try_wait() {
                        Ok(Some(status)) => {
                            slot.status.last_exit = Some(describe(status));
                            slot.status.running = false;
                            slot.child = None;
                        }
                        Ok(None) if Instant::now() >= deadline => {
                            let _ = child.kill();
                            let _ = child.wait();
                            slot.status.last_exit = Some("killed after 5 s".to_owned());
                            slot.status.running = false;
                            slot.child = None;
                        }
                        Ok(None) => left = true,
                        Err(_) => slot.child = None,
                    }
                }
            }
            if !left {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        for bus in &self.buses {
            bus.cleanup_dead_nodes();
        }
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if self.slots.iter().any(|s| s.child.is_some()) {
            self.shutdown();
        }
    }
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(0), _) => "exited".to_owned(),
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!(
            "killed by {}",
            Signal::try_from(s).map_or_else(|_| format!("signal {s}"), |s| s.as_str().to_owned())
        ),
        (None, None) => "ended".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Launch> {
        Launch::parse(text, Path::new("t.toml"))
    }

    /// `launch/sim-pinned.toml` is `launch/sim.toml` at the camera's rate with every
    /// process pinned, over both CPUs of a 2-CPU machine; nothing else differs, so the
    /// two cannot drift apart.
    #[test]
    fn the_pinned_launch_file_is_sim_toml_pinned() {
        let read = |name: &str| {
            let path = Path::new(name);
            let text = vg_interfaces::bundled::shipped(path).expect("a shipped launch file");
            LaunchFile::parse(text, path).expect("it parses")
        };
        let sim = read("launch/sim.toml");
        let mut pinned = read("launch/sim-pinned.toml");
        assert_eq!(pinned.clock, Clock::Realtime);
        let mut cpus = Vec::new();
        for p in &mut pinned.process {
            match p.cpu.take() {
                Some(Cpus::One(c)) => cpus.push(c),
                other => panic!("{}: cpu {other:?}, not one CPU", p.name),
            }
        }
        cpus.sort_unstable();
        cpus.dedup();
        assert_eq!(cpus, [0, 1]);
        pinned.clock = sim.clock;
        assert_eq!(pinned, sim);
    }

    #[test]
    fn launch_files_are_checked_before_anything_starts() {
        let ok = parse("[[process]]\nname = \"a\"\nexec = \"sh\"\nargs = [\"{seed}\"]\n")
            .expect("valid");
        assert_eq!(ok.file.clock, Clock::Lockstep);
        assert_eq!(ok.file.process[0].restart, Restart::OnFailure);
        // No spinning mode and no CPU latency request unless asked for.
        assert_eq!(ok.file.spin_mode, vg_node::spin::SpinMode::Yield);
        assert_eq!(ok.file.cpu_latency_us, None);
        let asked = parse(
            "spin_mode = \"idle\"\ncpu_latency_us = 0\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
        )
        .expect("valid");
        assert_eq!(asked.file.spin_mode, vg_node::spin::SpinMode::Idle);
        assert_eq!(asked.file.cpu_latency_us, Some(0));
        for (text, says) in [
            (
                "colour = 1\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "colour",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\nretry = 3\n",
                "retry",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"no-such-binary-vg\"\n",
                "no-such-binary-vg",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "two processes",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\nargs = [\"{wrold}\"]\n",
                "{wrold}",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\nrestart = \"sometimes\"\n",
                "sometimes",
            ),
            (
                "clock = \"fast\"\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "fast",
            ),
            (
                "rate_hz = 0\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "rate_hz",
            ),
            (
                "spin_mode = \"fast\"\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "unknown variant `fast`, expected `yield` or `idle`",
            ),
            (
                "cpu_latency_us = -1\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "t.toml:1:18: invalid value: integer `-1`, expected u32",
            ),
            (
                "spin_us = 20000\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "spin_us = 20000: must be at most 10000",
            ),
            ("clock = \"lockstep\"\n", "no [[process]]"),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\nhost = \"r\"\n[[process]]\nname = \"b\"\nexec = \"sh\"\n",
                "place every process or none",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\nhost = \"r b\"\n",
                "host \"r b\"",
            ),
            (
                "operator = \"base\"\n[[process]]\nname = \"a\"\nexec = \"sh\"\nhost = \"r\"\n",
                "operator = \"base\" runs no process",
            ),
            (
                "[host.base]\nlisten = []\n[[process]]\nname = \"a\"\nexec = \"sh\"\nhost = \"r\"\n",
                "[host.base] is no process's host",
            ),
            (
                "[host.r]\nlisen = []\n[[process]]\nname = \"a\"\nexec = \"sh\"\nhost = \"r\"\n",
                "lisen",
            ),
            (
                "operator = \"r\"\n[[process]]\nname = \"a\"\nexec = \"sh\"\n",
                "need processes placed",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"vg-bridge\"\nhost = \"r\"\n",
                "the bridges are started for each host",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\npriority = 0\n",
                "process a: priority = 0: SCHED_FIFO priorities are 1 to 99",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\npriority = 100\n",
                "priority = 100",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\ncpu = []\n",
                "process a: cpu = []: name a CPU",
            ),
            (
                "[[process]]\nname = \"a\"\nexec = \"sh\"\ncpu = [0, 5000]\n",
                "process a: cpu 5000: must be at most 1023",
            ),
        ] {
            let e = parse(text).expect_err(text);
            let line = format!("{e:#}");
            assert!(line.contains(says), "{text:?} gave {line:?}");
            assert!(line.starts_with("t.toml"), "{line}");
            assert!(e.downcast_ref::<vg_node::process::InputError>().is_some());
        }
    }

    /// A process `sh` sleeping, placed as asked; the supervisor's lines collected.
    fn placed(cpus: Vec<usize>, priority: Option<u8>) -> (Supervisor, u32, Vec<String>) {
        let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = lines.clone();
        let log: LogSink = std::sync::Arc::new(move |l: &str| {
            if let Ok(mut v) = sink.lock() {
                v.push(l.to_owned());
            }
        });
        let command = ProcessCommand {
            name: "napper".into(),
            exec: "sh".into(),
            args: vec!["-c".into(), "sleep 30".into()],
            restart: Restart::Never,
            space: None,
            cpus,
            priority,
        };
        let prefix = format!("vg-test-placing-{}", std::process::id());
        let sup = Supervisor::start(vec![command], &prefix, log).expect("start");
        let pid = sup.slots[0].status.pid;
        let said = lines.lock().map(|v| v.clone()).unwrap_or_default();
        (sup, pid, said)
    }

    fn allowed_cpus(pid: u32) -> String {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .map(|v| v.trim().to_owned())
            .expect("Cpus_allowed_list")
    }

    #[test]
    fn a_process_runs_on_the_cpus_and_at_the_priority_asked_or_says_why_not() {
        // CPU 0 is always online: the process runs there, and nothing is said.
        let (mut sup, pid, said) = placed(vec![0], None);
        assert_eq!(allowed_cpus(pid), "0");
        assert!(said.is_empty(), "{said:?}");
        sup.shutdown();
        // A CPU that is not online: one line, and the process runs on the others asked.
        let (mut sup, pid, said) = placed(vec![0, MAX_CPU], None);
        assert_eq!(allowed_cpus(pid), "0");
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(
            said[0].starts_with("[launch] napper: cpu 0,1023 asked, not all online")
                && said[0].ends_with("it runs on 0"),
            "{}",
            said[0]
        );
        sup.shutdown();
        // A priority: SCHED_FIFO where this test may set it, else one line and normal
        // scheduling — either way the process runs.
        let (mut sup, pid, said) = placed(Vec::new(), Some(1));
        // SAFETY: a system call reading nothing of ours.
        let policy = unsafe { libc::sched_getscheduler(pid as libc::pid_t) };
        if policy == libc::SCHED_FIFO {
            assert!(said.is_empty(), "{said:?}");
        } else {
            assert_eq!(policy, libc::SCHED_OTHER);
            assert_eq!(
                said,
                [
                    "[launch] napper: priority 1 not permitted (SCHED_FIFO needs CAP_SYS_NICE or an rtprio limit); it runs at normal priority"
                ]
            );
        }
        assert!(sup.status().iter().all(|s| s.running));
        sup.shutdown();
    }

    #[test]
    fn hosts_and_the_operator_come_from_the_placement() {
        // vg-graph need not exist for the file to parse: the file, not the execs.
        let file = LaunchFile::parse(
            "[[process]]\nname = \"s\"\nexec = \"sh\"\nhost = \"robot\"\n[[process]]\nname = \"g\"\nexec = \"/bin/vg-graph\"\nhost = \"base\"\n",
            Path::new("t.toml"),
        )
        .expect("valid");
        assert_eq!(file.hosts(), ["robot", "base"]);
        // The graph's host runs the tools unless `operator` says otherwise.
        assert_eq!(file.operator().as_deref(), Some("base"));
        let p = file.placement().expect("hosts named");
        assert_eq!(p.processes[1], ("vg-graph".to_owned(), "base".to_owned()));
        let one = LaunchFile::parse("[[process]]\nname = \"s\"\nexec = \"sh\"\n", Path::new("t"))
            .expect("valid");
        assert!(one.hosts().is_empty() && one.placement().is_none());
    }

    #[test]
    fn placeholders_are_filled() {
        let l = parse(
            "[[process]]\nname = \"a\"\nexec = \"sh\"\nargs = [\"--w={world}\", \"{seed}{clock}\", \"{duration}\", \"{spin_us}\", \"{spin_mode}\"]\n",
        )
        .expect("valid");
        assert!(l.uses("world") && !l.uses("calibration"));
        let v = Values {
            world: "w.toml".into(),
            seed: 7,
            out: "o".into(),
            prefix: "p".into(),
            calibration: PathBuf::from("calibration.json"),
            calibration_segments: 40,
            t_d_m: 0.1,
            duration_s: f64::INFINITY,
            clock: Clock::Realtime,
            rate_hz: 30.0,
            spin_us: 300,
            spin_mode: vg_node::spin::SpinMode::Idle,
        };
        let c = &l.commands(&v)[0];
        assert_eq!(c.args, ["--w=w.toml", "7realtime", "inf", "300", "idle"]);
    }
}
