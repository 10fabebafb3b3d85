//! `vg run` and `vg launch`: the deployment as separate processes.
//!
//! `vg run` starts the processes of a launch file under a supervisor, watches the robot
//! explore for `--duration` simulated seconds (the graph process saves graph.bin and
//! says `Explored` when the time is up), then runs the link test and navigation trials
//! through the running processes: it pauses the simulator, teleports the robot with
//! `sim/control`, hands the graph process a trial on `graph/command` and waits for the
//! trial's end on `graph/trial`. The trials are the same [`vg_graph::Route`]s the
//! in-process harness drives, and success is judged the same way, from the simulator's
//! true pose. Restarts are survived: a trial during which any process restarted is run
//! again.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use serde::Serialize;
use vg_graph::calibration::Calibration;
use vg_graph::learner::exploration_frames;
use vg_graph::{RouteEnd, ViewGraph};
use vg_interfaces::messages::{
    GraphCommand, GraphEvent, GraphEventKind, MotionCommand, SimCommand, SimControlRequest,
    SimControlResponse, SimPose, TrialKind, TrialReport, TrialState,
};
use vg_interfaces::{Header, monotonic_ns, topics};
use vg_node::bus::{Bus, ControlClient, Publisher, Subscriber, Waiter, wait_timeout_or_stop};
use vg_sim::{Pose, World};

use crate::latency::{Latency, LatencyLog};
use crate::launch::{Clock, Launch, LogSink, ProcessStatus, Supervisor, Values};
use crate::prefix::{OutLock, PrefixLock};
use vg_eval::harness::{Growth, LOOP_T_D, RING, Snapshots, off_by};
use vg_eval::link_test::{self, LinkTest, TryOutcome};
use vg_eval::navigation::{NavigationResult, Outcome, trial_pairs};
use vg_eval::run_info::RunInfo;
use vg_node::process::{input, invalid};

/// The name of `vg run`'s last phase, the navigation trials, as its progress reports it
/// (`vg run: navigation` on a stderr that is no terminal; `vg chaos` watches for it).
pub const NAVIGATION_PHASE: &str = "navigation";

/// The default deployment.
pub const DEFAULT_LAUNCH: &str = "launch/sim.toml";

/// What `vg launch` and `vg run` start from.
#[derive(Debug, Clone, PartialEq)]
pub struct DeployOptions {
    /// The launch file.
    pub launch: PathBuf,
    /// `{world}`.
    pub world: PathBuf,
    /// `{seed}`.
    pub seed: u64,
    /// `{out}`.
    pub out: PathBuf,
    /// `{prefix}`; default: the user's (`vg launch`) or one of this run's own (`vg run`).
    pub prefix: Option<String>,
    /// Overrides the launch file's clock.
    pub clock: Option<Clock>,
    /// Overrides the launch file's `spin_us` (`{spin_us}` in realtime).
    pub spin_us: Option<u32>,
    /// Overrides the launch file's `spin_mode` (`{spin_mode}`).
    pub spin_mode: Option<vg_node::spin::SpinMode>,
    /// Overrides the launch file's `cpu_latency_us` (`Some(None)`: hold none).
    pub cpu_latency_us: Option<Option<u32>>,
    /// `{duration}`, simulated seconds of exploration.
    pub duration_s: f64,
    /// A calibration to reuse; `None`: the robot drives the calibration first (unless
    /// `{out}` holds one from an earlier `vg launch` of the same deployment).
    pub calibration: Option<PathBuf>,
    /// `{calibration_segments}`: segments of the calibration drive.
    pub calibration_segments: usize,
    /// Across hosts: which hosts to start here, and the Zenoh endpoints given.
    pub hosts: crate::hosts::HostStart,
}

impl DeployOptions {
    /// `launch` with these placeholder values and nothing overridden: the launch file's
    /// prefix, clock, spinning and CPU latency; the calibration driven first, with the
    /// default number of segments; every host started here. Callers set the fields they
    /// override (`DeployOptions { clock: Some(…), ..DeployOptions::new(…) }`).
    pub fn new(
        launch: PathBuf,
        world: PathBuf,
        seed: u64,
        out: PathBuf,
        duration_s: f64,
    ) -> DeployOptions {
        DeployOptions {
            launch,
            world,
            seed,
            out,
            prefix: None,
            clock: None,
            spin_us: None,
            spin_mode: None,
            cpu_latency_us: None,
            duration_s,
            calibration: None,
            calibration_segments: vg_graph::drive::DEFAULT_SEGMENTS,
            hosts: crate::hosts::HostStart::default(),
        }
    }
}

/// What a deployment holds while it runs: its prefix and its output folder (dropped,
/// both are let go).
#[derive(Debug)]
pub struct Held {
    _prefix: PrefixLock,
    _out: OutLock,
}

/// A launch file checked and its placeholders' values worked out: everything that can
/// be wrong with the input is found here, before any process starts. The prefix and the
/// output folder are held ([`Held`]) until the caller drops it.
pub fn prepare(
    opts: &DeployOptions,
    default_prefix: String,
) -> Result<(Launch, Values, World, Held)> {
    let launch = Launch::load(&opts.launch)?;
    let world = vg_eval::world::load_world(&opts.world)?;
    if opts.duration_s.is_nan() || opts.duration_s <= 0.0 {
        return Err(invalid("duration_s", "be a positive number of seconds"));
    }
    let prefix = opts.prefix.clone().unwrap_or(default_prefix);
    let valid = !prefix.is_empty()
        && prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_/.".contains(c));
    if !valid {
        return Err(input(format!(
            "--prefix {prefix:?}: use letters, digits and - _ / ."
        )));
    }
    let (prefix, prefix_lock) = free_prefix(prefix, opts.prefix.is_some())?;
    // Before anything in the folder is read, written or removed.
    let out_lock = OutLock::hold(&opts.out)?;
    let lock = Held {
        _prefix: prefix_lock,
        _out: out_lock,
    };
    let clock = opts.clock.unwrap_or(launch.file.clock);
    let rate_hz = match clock {
        Clock::Lockstep => launch.file.lockstep_rate_hz,
        Clock::Realtime => launch.file.rate_hz,
    };
    if opts.calibration_segments < 2 {
        return Err(invalid("calibration_segments", "be at least 2"));
    }
    // Spinning only pays in realtime: in lockstep a stage spinning for its input takes
    // the core the stage before it needs.
    let spin_us = match clock {
        Clock::Lockstep => 0,
        Clock::Realtime => opts.spin_us.unwrap_or(launch.file.spin_us),
    };
    if spin_us > 0
        && let Some(p) = launch.file.process.iter().find(|p| p.priority.is_some())
    {
        return Err(input(format!(
            "{}: process {} has a priority and the deployment spins (spin_us {spin_us}): a real-time stage spinning for its input can keep the stage before it off the core; set one or the other (docs/launch.md)",
            launch.path.display(),
            p.name,
        )));
    }
    // The graph process reads {out}/calibration.json, or drives the calibration and
    // writes it there: a given calibration is copied in.
    let calibration_file = opts.out.join("calibration.json");
    let t_d_m = match &opts.calibration {
        Some(file) => {
            let c = Calibration::load(file).map_err(|e| input(e.to_string()))?;
            c.save(&calibration_file)?;
            c.t_d_m
        }
        None => LOOP_T_D * world.diagonal_m(),
    };
    let values = Values {
        world: opts.world.clone(),
        seed: opts.seed,
        out: opts.out.clone(),
        prefix,
        calibration: calibration_file,
        calibration_segments: opts.calibration_segments,
        t_d_m,
        duration_s: opts.duration_s,
        clock,
        rate_hz,
        spin_us,
        spin_mode: opts.spin_mode.unwrap_or(launch.file.spin_mode),
    };
    Ok((launch, values, world, lock))
}

/// Two deployments on one prefix would see each other's samples: a prefix asked for
/// that a running deployment holds is refused (one line, exit 2); the default prefix,
/// when taken, gives way to the first free `{prefix}-2`, `-3`, … (said on stderr).
fn free_prefix(prefix: String, asked: bool) -> Result<(String, PrefixLock)> {
    let holder = match PrefixLock::take(&prefix)? {
        Ok(lock) => return Ok((prefix, lock)),
        Err(holder) => holder,
    };
    if asked {
        return Err(input(format!(
            "--prefix {prefix}: a running deployment holds it (pid {holder}); stop it or give another prefix"
        )));
    }
    for k in 2..100 {
        let candidate = format!("{prefix}-{k}");
        if let Ok(lock) = PrefixLock::take(&candidate)? {
            say(&format!(
                "[launch] prefix {prefix} is held by a running deployment (pid {holder}): this one is {candidate} (give --prefix {candidate} to vg topic, trace, navigate)"
            ));
            return Ok((candidate, lock));
        }
    }
    Err(input(format!(
        "prefixes {prefix} to {prefix}-99 are all held by running deployments: give --prefix"
    )))
}

/// A line of the supervisor's on stderr, in the log format (`vg_node::log`).
fn say(line: &str) {
    eprintln!("{}", vg_node::log::supervisor_line(line));
}

/// Starts the deployment's processes, and holds the CPU latency request its options
/// or launch file ask for (`cpu_latency_us`) for as long as they are supervised.
fn supervise(
    commands: Vec<crate::launch::ProcessCommand>,
    opts: &DeployOptions,
    launch: &Launch,
    values: &Values,
    log: LogSink,
) -> Result<Supervisor> {
    let mut sup = Supervisor::start(commands, &values.prefix, log)?;
    if let Some(us) = opts.cpu_latency_us.unwrap_or(launch.file.cpu_latency_us) {
        sup.hold_cpu_latency(us);
    }
    Ok(sup)
}

/// `vg launch`: starts the deployment and supervises it until Ctrl-C or SIGTERM (or
/// until every process has ended for good).
pub fn launch(opts: &DeployOptions) -> Result<()> {
    let (launch, values, _, _lock) = prepare(opts, topics::default_prefix())?;
    let log: LogSink = Arc::new(|line: &str| say(line));
    let commands = crate::hosts::commands(&launch, &values, &opts.hosts)?;
    let started = commands.len();
    let mut sup = supervise(commands, opts, &launch, &values, log)?;
    say(&format!(
        "[launch] {started} processes from {} on prefix {} ({}); Ctrl-C stops them",
        launch.path.display(),
        values.prefix,
        values.clock.name()
    ));
    let node = Bus::open(&values.prefix, "launch-wait").context("joining the bus")?;
    // Its folder gets a run.json as vg run's has, so its graph can be evaluated.
    let keep = || {
        if let Some(said) = keep_run_info(
            &values.out,
            &mut run_info(&launch, &values),
            &values.calibration,
        ) {
            say(&said.replacen("[run]", "[launch]", 1));
        }
    };
    loop {
        if vg_node::bus::sleep_or_stop(node.node(), Duration::from_millis(100)) {
            say("[launch] stopping");
            sup.shutdown();
            keep();
            return Ok(());
        }
        sup.poll()?;
        if sup.all_done() {
            say("[launch] every process has ended");
            sup.shutdown();
            keep();
            return Ok(());
        }
    }
}

/// `vg run`'s settings beyond the deployment's.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// The deployment.
    pub deploy: DeployOptions,
    /// Navigation trials.
    pub trials: usize,
}

/// `vg run`'s summary.json (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Nodes of the explored graph.
    pub nodes: usize,
    /// Links.
    pub links: usize,
    /// The link test through the processes.
    pub link_test: LinkTest,
    /// Navigation trials through the processes.
    pub navigation: NavigationResult,
    /// Latency of the loop (robot/motion's hop traces).
    pub latency: Latency,
    /// Every process: name, pid, restarts.
    pub processes: Vec<ProcessStatus>,
    /// Non-links.
    pub nonlinks: usize,
    /// Components.
    pub components: usize,
    /// Simulated seconds explored.
    pub duration_s: f64,
    /// Frames of exploration.
    pub exploration_frames: u64,
    /// The longest stretch of exploration with no node and no link added, s.
    pub longest_stall_s: f64,
    /// The nodes by the rule that took their snapshot, over the whole exploration and
    /// in its last third.
    pub snapshots: Snapshots,
    /// Nodes and links over time.
    pub growth: Vec<Growth>,
    /// The classifier threshold.
    pub close_threshold: f32,
    /// The classifier's spatial scale t_d, m.
    pub t_d_m: f64,
    /// The deployment's service-name prefix.
    pub prefix: String,
    /// The clock.
    pub clock: Clock,
    /// Wall-clock seconds of the whole run.
    pub wall_s: f64,
    /// Trial attempts run again: a process restarted during one, or a report it waited
    /// for did not come in time.
    pub trials_retried: u64,
    /// Trials none of whose attempts got through (each said on stderr with what was
    /// waited for); they count as failures.
    pub trials_abandoned: u64,
}

/// Progress reports of a run, for the bar.
pub trait Progress {
    /// A new phase of `len` steps.
    fn phase(&self, name: &str, len: u64);
    /// Steps done in the phase.
    fn set(&self, done: u64);
    /// A log line (a process's output, a restart).
    fn line(&self, line: &str);
}

/// Frames without progress after which the loop counts as stalled.
const STALL: Duration = Duration::from_secs(90);
/// Attempts per trial (a restart during one makes it void).
const ATTEMPTS: u64 = 3;

struct Session<'a> {
    sup: Supervisor,
    waitset: &'a Waiter,
    poses: &'a Subscriber<SimPose>,
    events: &'a Subscriber<GraphEvent>,
    reports: &'a Subscriber<TrialReport>,
    motion: &'a Subscriber<MotionCommand>,
    commands: Publisher<GraphCommand>,
    control: ControlClient,
    latency: LatencyLog,
    pose: Option<SimPose>,
    last_progress: Instant,
    pending_reports: Vec<TrialReport>,
    events_seen: Vec<GraphEvent>,
    progress: &'a dyn Progress,
    /// Trial attempts run again.
    retried: u64,
    /// Trials given up after every attempt.
    abandoned: u64,
    /// The processes' output lines, queued by the supervisor's reader threads.
    log_lines: Arc<std::sync::Mutex<Vec<String>>>,
}

impl Session<'_> {
    /// Waits up to `timeout` for samples, takes them in, and lets the supervisor reap
    /// and restart. Fails on Ctrl-C / SIGTERM and on a fatal process error.
    fn tick(&mut self, timeout: Duration) -> Result<()> {
        if let Some(signal) = wait_timeout_or_stop(self.waitset, timeout)? {
            return Err(signal.into());
        }
        self.flush();
        while let Some(p) = self.poses.receive()? {
            if self.pose.is_none_or(|q| q.header.seq != p.header.seq) {
                self.last_progress = Instant::now();
            }
            self.pose = Some(*p);
        }
        while let Some(m) = self.motion.receive()? {
            self.latency.add(&m.header);
        }
        // A loop that runs without a simulator (hardware) has no true poses to judge
        // trials by.
        if self.pose.is_none() && self.latency.frames() >= 50 {
            return Err(input(format!(
                "the deployment runs ({} flows) but nothing publishes {}: vg run judges \
                 its trials by the simulator's true pose, so it needs launch/sim.toml or \
                 launch/khepera-emu.toml; run hardware with vg launch",
                topics::ROBOT_MOTION.name,
                topics::SIM_POSE.name
            )));
        }
        while let Some(e) = self.events.receive()? {
            self.events_seen.push(*e);
        }
        while let Some(r) = self.reports.receive()? {
            self.pending_reports.push(*r);
        }
        self.sup.poll()?;
        if self.last_progress.elapsed() > STALL {
            let status: Vec<String> = self
                .sup
                .status()
                .iter()
                .map(|s| {
                    format!(
                        "{} {}",
                        s.name,
                        if s.running {
                            "running".to_owned()
                        } else {
                            s.last_exit.clone().unwrap_or_default()
                        }
                    )
                })
                .collect();
            return Err(anyhow!(
                "the loop made no progress for {} s (last frame {}): {}",
                STALL.as_secs(),
                self.pose.map_or(0, |p| p.header.seq),
                status.join(", ")
            ));
        }
        Ok(())
    }

    /// Prints the processes' queued lines through the progress display.
    fn flush(&self) {
        if let Ok(mut l) = self.log_lines.lock() {
            for line in l.drain(..) {
                self.progress.line(&line);
            }
        }
    }

    fn restarts(&self) -> u32 {
        self.sup.status().iter().map(|s| s.restarts).sum()
    }

    /// A sim/control request, retried while the simulator is down or restarting.
    fn control(&mut self, req: SimControlRequest) -> Result<SimControlResponse> {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            match self.control.request(req, Duration::from_millis(500)) {
                Ok(r) => return Ok(r),
                Err(e) if Instant::now() >= deadline => {
                    return Err(anyhow!("the simulator does not answer: {e}"));
                }
                Err(_) => {
                    self.last_progress = Instant::now();
                    self.tick(Duration::from_millis(50))?;
                }
            }
        }
    }

    /// Waits for a report of `trial` whose state `want` accepts, re-sending `command`
    /// every second if `resend`; `None` after `timeout`.
    fn report(
        &mut self,
        trial: u64,
        command: &GraphCommand,
        resend: bool,
        want: impl Fn(TrialState) -> bool,
        timeout: Duration,
        restarts: u32,
    ) -> Result<Option<TrialReport>> {
        let deadline = Instant::now() + timeout;
        let mut sent = Instant::now();
        while Instant::now() < deadline {
            // A process restarted: the trial it was part of will never report (a
            // restarted graph process holds, its trial gone); give up on it now.
            if self.restarts() != restarts {
                return Ok(None);
            }
            let found = self
                .pending_reports
                .iter()
                .position(|r| r.trial == trial && TrialState::from_u32(r.state).is_some_and(&want));
            if let Some(i) = found {
                let r = self.pending_reports.remove(i);
                self.pending_reports.retain(|r| r.trial != trial);
                return Ok(Some(r));
            }
            if resend && sent.elapsed() >= Duration::from_secs(1) {
                self.commands.send(*command)?;
                sent = Instant::now();
            }
            self.tick(Duration::from_millis(100))?;
        }
        Ok(None)
    }

    /// The true pose at frame `seq` or later (the robot stands still once a trial has
    /// ended).
    fn pose_from(&mut self, seq: u64) -> Result<Option<SimPose>> {
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Some(p) = self.pose.filter(|p| p.header.seq >= seq) {
                return Ok(Some(p));
            }
            self.tick(Duration::from_millis(50))?;
        }
        Ok(None)
    }

    /// One trial through the processes: pause, teleport to `start`, command, resume,
    /// wait for the end. Returns the final report, the true pose and the trial's first
    /// frame, or `None` if no attempt got through. An attempt that a restart voided or
    /// whose report did not come in time is run again (counted); a trial given up says
    /// what it waited for.
    fn trial(
        &mut self,
        id: u64,
        kind: TrialKind,
        from: u64,
        target: u64,
        start: Pose,
    ) -> Result<Option<(TrialReport, SimPose, u64)>> {
        let mut why = String::new();
        for attempt in 0..ATTEMPTS {
            if attempt > 0 {
                self.retried += 1;
                self.progress
                    .line(&format!("[run] trial {id}: {why}; running it again"));
            }
            match self.attempt(id * ATTEMPTS + attempt, kind, from, target, start)? {
                Attempt::Done(done) => return Ok(Some(*done)),
                Attempt::Refused(reason) => {
                    self.progress.line(&format!("[run] trial {id}: {reason}"));
                    return Ok(None);
                }
                Attempt::Void(reason) => why = reason,
            }
        }
        self.abandoned += 1;
        self.progress.line(&format!(
            "[run] trial {id}: given up after {ATTEMPTS} attempts (the last: {why})"
        ));
        Ok(None)
    }

    /// One attempt of a trial, numbered `trial` on the bus.
    fn attempt(
        &mut self,
        trial: u64,
        kind: TrialKind,
        from: u64,
        target: u64,
        start: Pose,
    ) -> Result<Attempt> {
        const START_WAIT: Duration = Duration::from_secs(30);
        const END_WAIT: Duration = Duration::from_secs(600);
        let restarted = |s: &Self, restarts: u32| s.restarts() != restarts;
        let restarts = self.restarts();
        self.control(SimControlRequest::simple(SimCommand::Pause))?;
        let placed = self.control(SimControlRequest::teleport(
            start.x_m,
            start.y_m,
            start.heading_rad,
        ))?;
        if placed.ok == 0 {
            self.control(SimControlRequest::simple(SimCommand::Resume))?;
            return Ok(Attempt::Refused(format!(
                "the simulator refused the start pose ({:.3}, {:.3})",
                start.x_m, start.y_m
            )));
        }
        // Frame next_seq went out before the teleport; the next one shows the start.
        let start_seq = placed.next_seq + 1;
        let command = GraphCommand {
            header: Header::new(start_seq, monotonic_ns()),
            trial,
            kind: kind as u32,
            reserved: 0,
            from,
            target,
            start_seq,
        };
        self.commands.send(command)?;
        let started = self.report(trial, &command, true, |_| true, START_WAIT, restarts)?;
        self.control(SimControlRequest::simple(SimCommand::Resume))?;
        if restarted(self, restarts) {
            return Ok(Attempt::Void(
                "a process restarted while it started".to_owned(),
            ));
        }
        let Some(started) = started else {
            return Ok(Attempt::Void(format!(
                "the graph process did not take it up within {} s",
                START_WAIT.as_secs()
            )));
        };
        let end = match TrialState::from_u32(started.state) {
            Some(TrialState::Refused) => {
                return Ok(Attempt::Refused("refused by the graph process".to_owned()));
            }
            Some(TrialState::Started) => {
                let end = self.report(
                    trial,
                    &command,
                    false,
                    |s| s != TrialState::Started,
                    END_WAIT,
                    restarts,
                )?;
                if restarted(self, restarts) {
                    return Ok(Attempt::Void("a process restarted during it".to_owned()));
                }
                let Some(end) = end else {
                    return Ok(Attempt::Void(format!(
                        "the graph process reported no end within {} s",
                        END_WAIT.as_secs()
                    )));
                };
                end
            }
            // Ended before we saw it start.
            _ => started,
        };
        let Some(pose) = self.pose_from(end.header.seq)? else {
            return Ok(Attempt::Void(format!(
                "the simulator published no pose of frame {} or later within 10 s",
                end.header.seq
            )));
        };
        if restarted(self, restarts) {
            return Ok(Attempt::Void("a process restarted as it ended".to_owned()));
        }
        Ok(Attempt::Done(Box::new((end, pose, start_seq))))
    }
}

/// How one attempt of a trial went.
enum Attempt {
    /// Through: the final report, the true pose, the first frame.
    Done(Box<(TrialReport, SimPose, u64)>),
    /// Not to be tried again (the start pose or the trial was refused), and why.
    Refused(String),
    /// Voided, to be tried again, and why.
    Void(String),
}

/// The strategy the launch file gives the graph process (`--strategy`), for run.json.
fn strategy_of(launch: &Launch) -> String {
    launch
        .file
        .process
        .iter()
        .find_map(|p| {
            p.args
                .iter()
                .position(|a| a == "--strategy")
                .and_then(|i| p.args.get(i + 1).cloned())
        })
        .unwrap_or_else(|| "default".to_owned())
}

/// `vg run`: see the module documentation. Writes everything into `--out`.
pub fn run(opts: &RunOptions, progress: &dyn Progress) -> Result<Finished> {
    let began = Instant::now();
    let d = &opts.deploy;
    if !d.duration_s.is_finite() {
        return Err(invalid("duration_s", "be a finite number of seconds"));
    }
    if opts.trials == 0 {
        return Err(invalid("trials", "be at least 1"));
    }
    let own = format!("{}-run{}", topics::default_prefix(), std::process::id());
    let (launch, values, world, _lock) = prepare(d, own)?;
    // Which hosts start here: every fault found before anything of an earlier run is
    // removed.
    let operator = launch.file.operator();
    if let (Some(only), Some(operator)) = (&d.hosts.only, &operator)
        && only != operator
    {
        return Err(input(format!(
            "--host {only}: vg run runs on the operator host ({operator}); start {only}'s share there with vg launch {} --host {only}",
            launch.path.display()
        )));
    }
    // Every host here: vg run joins the operator's bus space.
    let space = match (&d.hosts.only, &operator) {
        (None, Some(o)) => Some(crate::hosts::space_name(&values.prefix, o)),
        _ => vg_node::bus::space_from_env(),
    };
    let to_start = crate::hosts::commands(&launch, &values, &d.hosts)?;
    // A fresh run: no graph, journal, calibration or simulator state of an earlier one
    // is resumed.
    let mut stale = vec!["graph.bin"];
    stale.extend(vg_eval::explore::DEPLOYMENT_FILES);
    if d.calibration.is_none() {
        stale.push("calibration.json");
    }
    vg_eval::explore::remove_files(&d.out, &stale).map_err(|e| input(e.to_string()))?;
    let bus = Bus::open_in(&values.prefix, "run", space.as_deref()).context("joining the bus")?;
    let poses = bus.subscriber(&topics::SIM_POSE)?;
    let events = bus.subscriber(&topics::GRAPH_EVENT)?;
    let reports = bus.subscriber(&topics::GRAPH_TRIAL)?;
    let motion = bus.subscriber(&topics::ROBOT_MOTION)?;
    let commands = bus.publisher(&topics::GRAPH_COMMAND)?;
    let control = bus.control_client()?;
    let waitset = bus.waitset()?;
    let _g1 = vg_node::bus::attach(&waitset, &poses)?;
    let _g2 = vg_node::bus::attach(&waitset, &events)?;
    let _g3 = vg_node::bus::attach(&waitset, &reports)?;
    let _g4 = vg_node::bus::attach(&waitset, &motion)?;

    let frames = exploration_frames(d.duration_s, values.rate_hz);
    progress.line(&format!(
        "[run] {} on prefix {} (vg trace --prefix {} watches it); report in {}",
        launch.path.display(),
        values.prefix,
        values.prefix,
        d.out.display()
    ));
    let calibrating = d.calibration.is_none();
    if calibrating {
        progress.phase("calibrating", 1);
    } else {
        progress.phase("exploring", frames);
    }
    let log_lines = Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let sink = log_lines.clone();
    let log: LogSink = Arc::new(move |line: &str| {
        if let Ok(mut l) = sink.lock() {
            l.push(line.to_owned());
        }
    });
    let sup = supervise(to_start, d, &launch, &values, log)?;
    let mut s = Session {
        sup,
        waitset: &waitset,
        poses: &poses,
        events: &events,
        reports: &reports,
        motion: &motion,
        commands,
        control,
        latency: LatencyLog::new(),
        pose: None,
        last_progress: Instant::now(),
        pending_reports: Vec::new(),
        events_seen: Vec::new(),
        progress,
        retried: 0,
        abandoned: 0,
        log_lines,
    };
    // The classifier's threshold comes once the graph process has it.
    let mut info = run_info(&launch, &values);
    let result = (|| -> Result<RunSummary> {
        // Exploration: until the graph process says it has saved the explored graph.
        let mut growth = vec![Growth {
            t_s: 0.0,
            nodes: 0,
            links: 0,
        }];
        let (mut nodes, mut links) = (0usize, 0usize);
        let mut next_growth = 10.0;
        // The frame exploration starts at (after the calibration drive, if any).
        let mut origin: Option<u64> = None;
        let explored = loop {
            s.tick(Duration::from_millis(200))?;
            let seq = s.pose.map_or(0, |p| p.header.seq);
            let mut done = None;
            for e in s.events_seen.drain(..) {
                let kind = GraphEventKind::from_u32(e.kind);
                if kind == Some(GraphEventKind::Exploring) {
                    origin = Some(e.header.seq);
                    if calibrating {
                        progress.phase("exploring", frames);
                    }
                    continue;
                }
                let at = e.header.seq.saturating_sub(origin.unwrap_or(0)) as f64 / values.rate_hz;
                match kind {
                    Some(GraphEventKind::NodeAdded) => nodes += 1,
                    Some(GraphEventKind::LinkAdded) => links += 1,
                    Some(GraphEventKind::Explored) => {
                        done = Some(e);
                        continue;
                    }
                    _ => continue,
                }
                growth.push(Growth {
                    t_s: at,
                    nodes,
                    links,
                });
            }
            let Some(from) = origin else {
                if let Some(e) = done {
                    break e;
                }
                continue;
            };
            progress.set(seq.saturating_sub(from).min(frames));
            let t = seq.saturating_sub(from) as f64 / values.rate_hz;
            if t >= next_growth && done.is_none() {
                growth.push(Growth {
                    t_s: t,
                    nodes,
                    links,
                });
                next_growth = (t / 10.0).floor() * 10.0 + 10.0;
            }
            if let Some(e) = done {
                break e;
            }
        };
        s.control(SimControlRequest::simple(SimCommand::Pause))?;
        let calibration = Calibration::load(&values.calibration)
            .map_err(|e| anyhow!("the graph process's {e}"))?;
        info.close_threshold = calibration.threshold;
        let graph_file = d.out.join("graph.bin");
        let graph = ViewGraph::load(&graph_file, RING)?;
        growth.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        growth.push(Growth {
            t_s: frames as f64 / values.rate_hz,
            nodes: graph.node_count(),
            links: graph.link_count(),
        });
        if explored.node_a as usize != graph.node_count() {
            progress.line(&format!(
                "[run] graph.bin holds {} nodes, the graph process reported {}",
                graph.node_count(),
                explored.node_a
            ));
        }

        // The link test, as `vg explore` runs it, through the processes.
        let diag = world.diagonal_m();
        let tries = link_test::tries(&graph);
        progress.phase("link test", tries.len() as u64);
        let mut outcomes = Vec::with_capacity(tries.len());
        let mut id = 0u64;
        for (k, t) in tries.iter().enumerate() {
            id += 1;
            outcomes.push(s.trial(id, TrialKind::Home, 0, t.to, t.start)?.map(
                |(r, p, start_seq)| TryOutcome {
                    declared: r.state == TrialState::Arrived as u32,
                    frames: (r.header.seq + 1).saturating_sub(start_seq),
                    off_m: off_by(Pose::new(p.x_m, p.y_m, p.heading_rad), t.goal),
                },
            ));
            progress.set(k as u64 + 1);
        }
        let config = vg_eval::navigation::trial_config(&info, &world, d.seed)?;
        let random = link_test::random_baseline(
            &world,
            &tries,
            config.home_budget_s(),
            config.cruise_mps,
            config.seed,
        )?;
        let link_test = link_test::score(&tries, &outcomes, random, diag);

        // Navigation between random node pairs, as `vg eval navigation` runs it.
        // A graph too small to navigate in (an exploration that learnt little) ends
        // the run with no navigation trials, not without its summary.
        let pairs = match trial_pairs(&graph, opts.trials, d.seed) {
            Ok(p) => p,
            Err(e) => {
                progress.line(&format!(
                    "[run] no navigation trials: {}",
                    vg_node::process::one_line(&e)
                ));
                Vec::new()
            }
        };
        progress.phase(NAVIGATION_PHASE, pairs.len() as u64);
        let mut outcomes = Vec::new();
        for (k, &(a, b)) in pairs.iter().enumerate() {
            id += 1;
            let Some((mut outcome, start)) = Outcome::undriven(&graph, a, b, diag) else {
                continue;
            };
            // Nodes of different components: no path, nothing to drive.
            if graph.path(a, b, &Default::default()).is_some() {
                outcome.end = RouteEnd::Lost;
                if let Some((r, p, _)) = s.trial(id, TrialKind::Navigate, a, b, start)? {
                    outcome.end = TrialState::from_u32(r.state)
                        .and_then(RouteEnd::from_state)
                        .unwrap_or(RouteEnd::Lost);
                    outcome.off_m = off_by(Pose::new(p.x_m, p.y_m, p.heading_rad), outcome.goal);
                    outcome.driven_m = r.driven_m;
                    outcome.replans = r.replans;
                }
            }
            outcomes.push(outcome);
            progress.set(k as u64 + 1);
        }
        let navigation = NavigationResult::from_outcomes(&world, &outcomes);
        s.sup.shutdown();
        s.flush();
        Ok(RunSummary {
            nodes: graph.node_count(),
            links: graph.link_count(),
            link_test,
            navigation,
            latency: s.latency.report(),
            processes: s.sup.status(),
            nonlinks: graph.nonlink_count(),
            components: graph.component_count(),
            duration_s: d.duration_s,
            exploration_frames: frames,
            longest_stall_s: link_test::longest_stall_s(&growth, d.duration_s),
            snapshots: Snapshots::of(&graph, d.duration_s),
            growth,
            close_threshold: info.close_threshold,
            t_d_m: values.t_d_m,
            prefix: values.prefix.clone(),
            clock: values.clock,
            wall_s: began.elapsed().as_secs_f64(),
            trials_retried: s.retried,
            trials_abandoned: s.abandoned,
        })
    })();
    s.sup.shutdown();
    s.flush();
    let summary = match result {
        Ok(summary) => summary,
        Err(e) => {
            // An interrupted or failed run keeps its work: the graph the graph process
            // committed can be evaluated (vg eval navigation --dir) with this run.json.
            if let Some(said) = keep_run_info(&d.out, &mut info, &values.calibration) {
                progress.line(&said);
            }
            return Err(e);
        }
    };
    let graph = ViewGraph::load(&d.out.join("graph.bin"), RING)?;
    write_outputs(&d.out, &summary, &info)?;
    Ok(Finished {
        summary,
        graph,
        world,
        latency: std::mem::take(&mut s.latency),
    })
}

/// What [`run`] leaves for its caller to report (the figures of the run are the
/// caller's: this crate draws nothing).
pub struct Finished {
    /// The summary, also in `summary.json`.
    pub summary: RunSummary,
    /// The learnt graph, as the graph process saved it.
    pub graph: ViewGraph,
    /// The world explored.
    pub world: World,
    /// The loop's latency distributions, every frame counted (bounded memory).
    pub latency: LatencyLog,
}

/// Writes `dir/run.json` for a run that did not finish (or a `vg launch`), once there
/// is a graph to evaluate and a calibration to read its classifier from; returns what it
/// did, to be said.
fn keep_run_info(dir: &Path, info: &mut RunInfo, calibration: &Path) -> Option<String> {
    if !dir.join("graph.bin").exists() {
        return None;
    }
    let c = Calibration::load(calibration).ok()?;
    info.close_threshold = c.threshold;
    let written = serde_json::to_string_pretty(info)
        .map_err(anyhow::Error::from)
        .and_then(|text| {
            vg_interfaces::codec::write_atomic(&dir.join("run.json"), text.as_bytes())
                .map_err(anyhow::Error::from)
        });
    Some(match written {
        Ok(()) => format!(
            "[run] {}/run.json written: the graph so far can be evaluated",
            dir.display()
        ),
        Err(e) => format!("[run] {}/run.json not written: {e}", dir.display()),
    })
}

/// The run.json of a deployment: the classifier's threshold is filled in from its
/// calibration when there is one.
fn run_info(launch: &Launch, values: &Values) -> RunInfo {
    RunInfo {
        world: values.world.display().to_string(),
        seed: values.seed,
        close_threshold: f32::NAN,
        rate_hz: values.rate_hz,
        ideal_views: false,
        strategy: strategy_of(launch),
        t_d_m: Some(values.t_d_m),
    }
}

/// Writes run.json and summary.json into `dir` (graph.bin is the graph process's own).
fn write_outputs(dir: &Path, summary: &RunSummary, info: &RunInfo) -> Result<()> {
    vg_interfaces::codec::write_atomic(
        &dir.join("run.json"),
        serde_json::to_string_pretty(info)?.as_bytes(),
    )?;
    vg_interfaces::codec::write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(summary)?.as_bytes(),
    )?;
    Ok(())
}

/// The short table `vg run` prints at the end.
pub fn table(s: &RunSummary) -> String {
    let mut out = String::new();
    let mut row = |k: &str, v: String| out.push_str(&format!("{k:<22} {v}\n"));
    row(
        "graph",
        format!(
            "{} nodes, {} links, {} non-links, {} component{}",
            s.nodes,
            s.links,
            s.nonlinks,
            s.components,
            if s.components == 1 { "" } else { "s" }
        ),
    );
    row("snapshots", s.snapshots.to_string());
    row(
        "link test",
        format!(
            "{}/{} ({:.1} %)",
            s.link_test.succeeded,
            s.link_test.tried,
            100.0 * s.link_test.rate
        ),
    );
    row(
        "navigation",
        format!(
            "{}/{} ({:.1} %), path efficiency {:.2}",
            s.navigation.succeeded,
            s.navigation.trials,
            100.0 * s.navigation.success_rate,
            s.navigation.path_efficiency
        ),
    );
    row(
        "loop latency",
        format!(
            "p50 {:.0} µs, p99 {:.0} µs over {} frames",
            s.latency.end_to_end.p50_us, s.latency.end_to_end.p99_us, s.latency.frames
        ),
    );
    for p in &s.processes {
        row(
            &format!("process {}", p.name),
            format!("pid {}, {} restarts", p.pid, p.restarts),
        );
    }
    if s.trials_retried > 0 || s.trials_abandoned > 0 {
        row(
            "trials",
            format!(
                "{} attempts run again, {} given up",
                s.trials_retried, s.trials_abandoned
            ),
        );
    }
    row("wall time", format!("{:.1} s", s.wall_s));
    out
}
