//! `vg-graph`: graph learning on the bus. vision/ring, homing/vector and robot/sensors
//! in (joined by sequence number), robot/motion, homing/goal and graph/event out, one
//! motion command per frame. With `--record-poses` (simulation only), sim/pose is
//! recorded in new nodes for evaluation and read for nothing else.
//!
//! With `--calibration FILE` and no such file, the robot first drives the classifier's
//! protocol (`vg_graph::drive`), trains the classifier on what it saw, writes FILE and
//! says `Calibrated` on `graph/event`; a FILE that exists is the classifier to run.
//!
//! Exploration runs for `--explore-s` from its first frame (said as `Exploring` on
//! `graph/event` and kept in `exploring.json` in `--out`, so that a restarted process
//! ends it on time), counted as `vg explore` counts them; then
//! the graph is saved, `graph/event` says `Explored`, and the process holds the robot
//! still and takes trials from `graph/command` — a homing run to a node (the link test)
//! or a planned route (navigation) — reporting on `graph/trial`.
//!
//! The graph lives in `--out`: graph.bin plus a journal of every change since, so a
//! restarted process resumes with every node and link it had committed. So do the links
//! trials gave up (`given-up.json`, written as a trial ends), which later routes plan
//! round: a restarted process, or one started again on the explored graph, keeps them.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use vg_graph::calibration::Calibration;
use vg_graph::learner::{Event, GoalOut, LearnerConfig, LearnerState};
use vg_graph::machine::{
    Calibrate, CommandReply, FrameJoin, Machine, MachineConfig, Report, TrialRequest,
};
use vg_graph::route::GivenUp;
use vg_graph::{Strategy, ViewGraph};
use vg_interfaces::codec::{FileKind, read_state};
use vg_interfaces::messages::{
    GraphEvent, GraphEventKind, HomingGoal, MotionCommand, NO_NODE, TrialReport,
};
use vg_interfaces::{Header, StageId, monotonic_ns, topics};
use vg_node::bus::{Bus, Publisher};
use vg_node::process::{Counters, OnePerSeq, exit_with, input, parse_args};

/// Graph learning on the bus.
#[derive(Debug, Parser)]
#[command(name = "vg-graph", version)]
struct Args {
    /// Service-name prefix of the deployment.
    #[arg(long)]
    prefix: Option<String>,
    /// Folder of graph.bin and its journal (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// The calibration file (`calibration.json`, as `vg run` and `vg explore` write it):
    /// the classifier that decides "close" and t_d. If it does not exist, the robot
    /// drives the calibration first (t_d from --t-d-m) and writes it.
    #[arg(long, conflicts_with = "close")]
    calibration: Option<PathBuf>,
    /// Segments of the calibration drive (two training pairs each).
    #[arg(long, default_value_t = vg_graph::drive::DEFAULT_SEGMENTS)]
    calibration_segments: usize,
    /// Instead of a calibration: the threshold classifier alone, on the aligned view
    /// distance (with --t-d-m).
    #[arg(long, required_unless_present = "calibration")]
    close: Option<f32>,
    /// Exploration rules (see `vg explore --help`).
    #[arg(long, default_value = "default", value_parser = Strategy::parse)]
    strategy: Strategy,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Control rate, Hz: frame k happens at k / rate seconds.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// With --close, or when calibrating: the classifier's spatial scale t_d as a
    /// distance, m ("close" means nearer; it sets the homing time budget, 3 t_d /
    /// cruise speed + 10 s); the default is the loop's, a twentieth of the default
    /// arena's diagonal.
    #[arg(long, default_value_t = 0.0707)]
    t_d_m: f64,
    /// Ring samples.
    #[arg(long, default_value_t = 72)]
    samples: usize,
    /// Simulated seconds of exploration ("inf": explore until stopped).
    #[arg(long, default_value_t = f64::INFINITY)]
    explore_s: f64,
    /// Stop after answering this many frames (checkpointing the graph first).
    #[arg(long)]
    max_frames: Option<u64>,
    /// Record sim/pose in new nodes (evaluation in simulation): each frame then waits
    /// for its pose too. Never set it where no simulator publishes poses.
    #[arg(long)]
    record_poses: bool,
    /// Keep the learner's state during exploration in this file (its mode, random
    /// stream, route in flight and the last frame's answer), written after each frame's
    /// changes are journaled and before its answer goes out. When the supervisor
    /// restarts the process (`VG_RESTARTS` ≥ 1) mid-exploration it goes on from there
    /// as if it had never stopped; without it, a restarted learner keeps every
    /// committed node and link but explores on afresh.
    #[arg(long)]
    state: Option<PathBuf>,
    #[command(flatten)]
    spin: vg_node::spin::SpinArgs,
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-graph");
    vg_node::log::init("vg-graph");
    exit_with("vg-graph", run(&args))
}

/// What was sent for a frame, sent again if the frame comes again.
#[derive(Debug, Clone, Copy)]
struct Answer {
    motion: MotionCommand,
    goal: Option<HomingGoal>,
}

/// The `--state` file.
const STATE_FILE: FileKind = FileKind {
    magic: *b"VGGRAPHS",
    version: 1,
    what: "graph learner state",
};

/// What the `--state` file holds: the learner's state after frame `seq`, the graph's
/// size then (a restart checks that graph.bin and the journal hold exactly that), and
/// the frame's answer (sent again if the frame comes again).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct SavedState {
    seq: u64,
    explore_from: u64,
    nodes: u64,
    links: u64,
    nonlinks: u64,
    answered: u64,
    learner: LearnerState,
    motion: MotionCommand,
    goal: Option<(Header, GoalOut)>,
}

impl SavedState {
    /// Whether this state was saved on `graph` as it is now, in the exploration that
    /// started at `explore_from`; why not, if not.
    fn fits(&self, graph: &ViewGraph, explore_from: u64) -> Result<(), String> {
        let now = (
            graph.node_count() as u64,
            graph.link_count() as u64,
            graph.nonlink_count() as u64,
        );
        if self.explore_from != explore_from {
            return Err(format!(
                "saved in the exploration from frame {}, not {explore_from}",
                self.explore_from
            ));
        }
        if now != (self.nodes, self.links, self.nonlinks) {
            return Err(format!(
                "saved with {} nodes, {} links, {} non-links; the graph has {}, {}, {}",
                self.nodes, self.links, self.nonlinks, now.0, now.1, now.2
            ));
        }
        Ok(())
    }
}

/// The learner's saved state, if the supervisor restarted this process in the middle
/// of the exploration that started at `explore_from` and the state fits the graph; a
/// state that does not fit (the process died between journaling a frame's changes and
/// saving) is said and set aside.
fn saved_state(args: &Args, graph: &ViewGraph, explore_from: u64) -> Option<SavedState> {
    if vg_node::process::restarts() == 0 {
        return None;
    }
    let path = args.state.as_ref()?;
    let verdict = match read_state::<SavedState>(&STATE_FILE, path) {
        Ok(None) => return None,
        Ok(Some(s)) => s.fits(graph, explore_from).map(|()| s),
        Err(e) => Err(e.to_string()),
    };
    match verdict {
        Ok(s) => {
            tracing::info!(
                "restarted: going on from frame {} ({})",
                s.seq,
                path.display()
            );
            Some(s)
        }
        Err(why) => {
            tracing::warn!(
                "restarted: {} not used ({why}); exploring on from the graph alone",
                path.display()
            );
            None
        }
    }
}

struct Ports {
    motion: Publisher<MotionCommand>,
    goals: Publisher<HomingGoal>,
    events: Publisher<GraphEvent>,
    reports: Publisher<TrialReport>,
}

/// The `homing/goal` message of a goal.
fn goal_message(header: Header, goal: &GoalOut) -> Result<HomingGoal> {
    Ok(match goal {
        GoalOut::Home { id, snapshot } => HomingGoal::home(header, *id, snapshot)?,
        GoalOut::Cancel => HomingGoal::cancel(header, 0),
    })
}

impl Ports {
    fn goal(&self, header: Header, goal: &GoalOut) -> Result<HomingGoal> {
        let g = goal_message(header, goal)?;
        self.goals.send(g)?;
        Ok(g)
    }

    fn report(&self, header: Header, r: &Report) -> Result<()> {
        self.reports.send(TrialReport {
            header,
            trial: r.trial,
            state: r.state as u32,
            replans: r.replans,
            driven_m: r.driven_m,
            start_node: r.start.unwrap_or(NO_NODE),
            relocalised: r.relocalised,
            localize_frames: r.localize_frames,
            toward_node: r.toward.unwrap_or(NO_NODE),
        })?;
        Ok(())
    }

    fn event(
        &self,
        header: Header,
        kind: GraphEventKind,
        ab: (u64, u64),
        component: u64,
    ) -> Result<()> {
        tracing::debug!(
            frame = header.seq,
            a = ab.0,
            b = ab.1,
            component,
            "graph event {kind:?}"
        );
        self.events.send(GraphEvent {
            header,
            kind: kind as u32,
            reserved: 0,
            node_a: ab.0,
            node_b: ab.1,
            component,
        })?;
        Ok(())
    }
}

/// Where exploration started, and whether it has ended, kept across restarts.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Exploring {
    from_seq: u64,
    #[serde(default)]
    explored: bool,
}

/// The machine's settings, and the frame exploration started at if it had (a restart).
fn config(args: &Args) -> Result<(MachineConfig, Option<Exploring>)> {
    if args.close.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
        return Err(input("--close must be a positive number"));
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        return Err(input("--rate-hz must be positive"));
    }
    if args.explore_s.is_nan() || args.explore_s < 0.0 {
        return Err(input("--explore-s must be a number of seconds or inf"));
    }
    if !(args.t_d_m.is_finite() && args.t_d_m > 0.0) {
        return Err(input("--t-d-m must be a positive distance"));
    }
    if args.calibration_segments < 2 {
        return Err(input("--calibration-segments must be at least 2"));
    }
    let (strategy, seed) = (args.strategy.clone(), args.seed);
    let phase = args.out.join(EXPLORING);
    let learner = match (&args.calibration, args.close) {
        (Some(file), _) if !file.exists() => {
            // A calibration to drive: exploration has not started.
            if phase.exists() {
                std::fs::remove_file(&phase)
                    .map_err(|e| input(format!("{}: cannot remove: {e}", phase.display())))?;
            }
            let learner = LearnerConfig::uncalibrated(args.t_d_m, strategy, seed);
            let calibrate = Calibrate {
                segments: args.calibration_segments,
                learned: true,
            };
            let config = MachineConfig::new(learner, args.rate_hz, args.explore_s);
            return Ok((config.calibrating(calibrate), None));
        }
        (Some(file), _) => {
            let c = Calibration::load(file).map_err(|e| input(e.to_string()))?;
            LearnerConfig::from_calibration(&c, strategy, seed)
        }
        (None, close) => LearnerConfig::new(close.unwrap_or_default(), args.t_d_m, strategy, seed),
    };
    let from = if phase.exists() {
        let text = std::fs::read_to_string(&phase)
            .map_err(|e| input(format!("{}: cannot read: {e}", phase.display())))?;
        let e: Exploring =
            serde_json::from_str(&text).map_err(|e| input(format!("{}: {e}", phase.display())))?;
        Some(e)
    } else {
        None
    };
    Ok((
        MachineConfig::new(learner, args.rate_hz, args.explore_s),
        from,
    ))
}

/// The file in `--out` that keeps where exploration started.
const EXPLORING: &str = "exploring.json";

fn run(args: &Args) -> Result<()> {
    vg_vision::homing::search_threads_asked().map_err(|e| input(e.to_string()))?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| input(format!("{}: cannot create: {e}", args.out.display())))?;
    let (config, explore_from) = config(args)?;
    let (file, journal) = (args.out.join("graph.bin"), args.out.join("graph.journal"));
    let graph =
        ViewGraph::resume(&file, &journal, args.samples).map_err(|e| input(e.to_string()))?;
    // A restart after exploration holds for trials at once (a trial request may come
    // before any frame); one during exploration goes on from where it started.
    let mut restored = None;
    let mut machine = match explore_from {
        Some(e) if e.explored => Machine::for_trials(config, graph),
        Some(e) => match saved_state(args, &graph, e.from_seq) {
            Some(s) => {
                let learner = s.learner.clone();
                restored = Some(s);
                Machine::resume_exploring(config, graph, e.from_seq, learner)
            }
            None => Machine::resume(config, graph, e.from_seq),
        },
        None => Machine::new(config, graph),
    };
    // The links trials gave up on this graph, kept across restarts.
    machine.remember_given_up(load_given_up(&args.out, machine.graph())?);
    let mut exploring = explore_from;
    let mut state_file = vg_node::process::state_file(&STATE_FILE, args.state.as_deref())?;

    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "graph").context("joining the bus")?;
    let rings = bus.subscriber(&topics::VISION_RING)?;
    let vectors = bus.subscriber(&topics::HOMING_VECTOR)?;
    let sensors = bus.subscriber(&topics::ROBOT_SENSORS)?;
    let poses = bus.subscriber(&topics::SIM_POSE)?;
    let commands = bus.subscriber(&topics::GRAPH_COMMAND)?;
    let ports = Ports {
        motion: bus.publisher(&topics::ROBOT_MOTION)?,
        goals: bus.publisher(&topics::HOMING_GOAL)?,
        events: bus.publisher(&topics::GRAPH_EVENT)?,
        reports: bus.publisher(&topics::GRAPH_TRIAL)?,
    };
    let diagnostics = bus.publisher(&topics::DIAGNOSTICS)?;
    let mut counters = Counters::new(StageId::Graph);
    let waitset = bus.waitset()?;
    let _g1 = vg_node::bus::attach(&waitset, &rings)?;
    let _g2 = vg_node::bus::attach(&waitset, &vectors)?;
    let _g3 = vg_node::bus::attach(&waitset, &sensors)?;
    let _g4 = vg_node::bus::attach(&waitset, &poses)?;
    let _g5 = vg_node::bus::attach(&waitset, &commands)?;

    let mut join = FrameJoin::new(args.record_poses);
    let mut once = OnePerSeq::<Answer>::new();
    let mut answered = 0u64;
    if let Some(s) = restored {
        let goal = match &s.goal {
            Some((h, g)) => Some(goal_message(*h, g)?),
            None => None,
        };
        once.done(
            s.seq,
            Answer {
                motion: s.motion,
                goal,
            },
        );
        answered = s.answered;
    }
    let mut progress: Option<(u64, Option<u64>, Option<u64>)> = None;
    // The home vector closes a frame's join: its arrivals set the window. Within it,
    // any input ends the spin, so that the frame's other parts are taken as they come
    // and only the vector is left to take when it lands.
    let mut spin = vg_node::spin::ArrivalSpin::from_args(args.spin);
    let any = || {
        vectors.has_samples()
            || rings.has_samples()
            || sensors.has_samples()
            || poses.has_samples()
            || commands.has_samples()
    };
    // Each wake-up is two passes. The first takes what has come without draining the
    // inputs' wake-ups (`Subscriber::take`: no system call) and answers the frames it
    // completes; the second, after the answers are out, receives as a WaitSet wait
    // needs (draining the wake-ups, then looking once more), and answers whatever came
    // meanwhile. An empty receive costs a `recvfrom` an input: five of them before the
    // motion command were in the graph's compute.
    let mut settle = false;
    loop {
        if !settle && !spin.wait(&waitset, any)? {
            break;
        }
        // The home vector first, stamped as it is taken: it closes its frame's join, so
        // its receipt is when the frame reached this stage (draining the other inputs
        // is this stage's work, not the bus's).
        let mut vector_received = None;
        // The frame parts (pose, sensors, ring) this turn takes: with the vector, the
        // ones still waiting when it came, whose taking is then part of the frame's
        // compute (the `vg_graph::turn` debug event says how many, and what it cost).
        let mut taken = [Taken::default(); 3];
        while let Some(v) = next(&vectors, settle)? {
            vector_received = Some((v.header.seq, spin.received()));
            join.vector(&v);
        }
        while let Some(c) = next(&commands, settle)? {
            let header = Header::new(c.start_seq, monotonic_ns());
            let reply = match TrialRequest::from_message(&c) {
                Ok(request) => machine.command(&request),
                Err(why) => CommandReply::refusal(c.trial, why),
            };
            if let Some(why) = &reply.refused {
                tracing::warn!("trial {} refused: {why}", c.trial);
            }
            // Homing gets the first goal before the trial's first frame exists.
            if let Some(g) = &reply.goal {
                ports.goal(header, g)?;
            }
            ports.report(header, &reply.report)?;
        }
        while let Some(p) = next(&poses, settle)? {
            taken[0].add(p.header.seq);
            join.pose(p.header.seq, [p.x_m, p.y_m, p.heading_rad]);
        }
        while let Some(s) = next(&sensors, settle)? {
            taken[1].add(s.header.seq);
            join.sensors(&s);
        }
        while let Some(r) = next(&rings, settle)? {
            taken[2].add(r.header.seq);
            join.ring(r.header.seq, r.samples());
        }
        for frame in join.take_ready() {
            let received = match vector_received {
                Some((seq, at)) if seq == frame.seq => at,
                _ => vg_interfaces::Receipt::now(),
            };
            let resend = |a: &Answer| {
                if let Some(g) = a.goal {
                    ports.goals.send(g)?;
                }
                ports.motion.send(a.motion)
            };
            if !once.is_new(frame.seq, resend)? {
                counters.now.repeats += 1;
                continue;
            }
            let step_from = monotonic_ns();
            let helper_from = vg_vision::homing::helper_cpu_ns_so_far();
            let reply = machine.frame(&frame.frame())?;
            let step_to = monotonic_ns();
            let helper_ns = vg_vision::homing::helper_cpu_ns_so_far().saturating_sub(helper_from);
            // The hop is stamped once the step is done, so that its send time closes
            // the stage's compute; its CPU time counts the search helper's part.
            let header =
                Header::forward_helped(&frame.vector_header, StageId::Graph, &received, helper_ns);
            // The goal first: homing applies it before the next frame's ring.
            let goal = match &reply.goal {
                Some(g) => Some(ports.goal(header, g)?),
                None => None,
            };
            for c in &reply.changes {
                let (kind, ab) = match c.event {
                    Event::NodeAdded(n) => (GraphEventKind::NodeAdded, (n, 0)),
                    Event::LinkAdded(a, b) => (GraphEventKind::LinkAdded, (a, b)),
                    Event::NonLink(a, b) => (GraphEventKind::NonLink, (a, b)),
                    Event::NewComponent(n) => (GraphEventKind::NewComponent, (n, 0)),
                };
                ports.event(header, kind, ab, c.component)?;
            }
            if let Some(c) = &reply.calibrated
                && let Some(path) = &args.calibration
            {
                c.save(path)?;
                tracing::info!(
                    "calibrated on {} pairs (threshold {:.4}): {}",
                    c.pairs,
                    c.threshold,
                    path.display()
                );
                ports.event(header, GraphEventKind::Calibrated, (c.pairs as u64, 0), 0)?;
            }
            if let Some(from) = reply.exploring_from {
                let e = Exploring {
                    from_seq: from,
                    explored: false,
                };
                save_exploring(&args.out, e)?;
                exploring = Some(e);
                ports.event(header, GraphEventKind::Exploring, (from, 0), 0)?;
            }
            if reply.explored {
                end_exploration(machine.graph(), &file, &ports, header)?;
                if let Some(e) = &mut exploring {
                    e.explored = true;
                    save_exploring(&args.out, *e)?;
                }
            }
            if let Some(r) = &reply.report {
                // The links the trial gave up (one for each replan) are kept before its
                // end is said.
                if r.replans > 0 {
                    save_given_up(&args.out, machine.given_up())?;
                }
                ports.report(header, r)?;
            } else if let Some(r) = machine.trial_progress() {
                // Under way: a report each time the route heads for another node, or
                // knows its start, so that a tool can follow it hop by hop.
                let now = (r.trial, r.toward, r.start);
                if progress != Some(now) {
                    progress = Some(now);
                    ports.report(header, &r)?;
                }
            }
            let m = MotionCommand::new(header, reply.left_mps as f32, reply.right_mps as f32);
            // The state after this frame, its changes already journaled, before its
            // answer goes out: a process killed after the answer comes back at this
            // frame, never one behind it.
            if let (Some((path, file)), Some(learner), Some(e)) =
                (&mut state_file, machine.exploring_state(), exploring)
                && !e.explored
            {
                let g = machine.graph();
                let saved = SavedState {
                    seq: frame.seq,
                    explore_from: e.from_seq,
                    nodes: g.node_count() as u64,
                    links: g.link_count() as u64,
                    nonlinks: g.nonlink_count() as u64,
                    answered: answered + 1,
                    learner,
                    motion: m,
                    goal: reply.goal.clone().map(|g| (header, g)),
                };
                file.save(&saved)
                    .with_context(|| format!("saving the state to {}", path.display()))?;
            }
            ports.motion.send(m)?;
            tracing::debug!(
                target: "vg_graph::turn",
                seq = frame.seq,
                parts = taken.iter().filter(|t| t.contains(frame.seq)).count(),
                take_us = step_from.saturating_sub(received.wall_ns) / 1000,
                step_us = step_to.saturating_sub(step_from) / 1000,
                "frame answered"
            );
            once.done(frame.seq, Answer { motion: m, goal });
            answered += 1;
            counters.now.frames = answered;
            counters.now.dropped = join.dropped();
            counters.refused(
                rings.refused()
                    + vectors.refused()
                    + sensors.refused()
                    + poses.refused()
                    + commands.refused(),
            );
            counters.spun(&spin);
            if let Some(d) = counters.due(frame.seq) {
                diagnostics.send(d)?;
            }
            if args.max_frames.is_some_and(|max| answered >= max) {
                break;
            }
        }
        if args.max_frames.is_some_and(|max| answered >= max) {
            break;
        }
        settle = !settle;
    }
    machine.graph().checkpoint(&file)?;
    Ok(())
}

/// The next sample of `input`: taken as it is on a turn's first pass, received (its
/// wake-ups drained) on the settling pass.
fn next<T: vg_interfaces::messages::Message>(
    input: &vg_node::bus::Subscriber<T>,
    settle: bool,
) -> Result<Option<vg_node::bus::Received<T>>, vg_node::bus::BusError> {
    if settle {
        input.receive()
    } else {
        input.take()
    }
}

/// The sequence numbers of the samples of one input a turn took, first to last (one a
/// frame, in order).
#[derive(Clone, Copy, Debug, Default)]
struct Taken(Option<(u64, u64)>);

impl Taken {
    /// A sample of frame `seq` taken.
    fn add(&mut self, seq: u64) {
        self.0 = Some(match self.0 {
            Some((first, last)) => (first.min(seq), last.max(seq)),
            None => (seq, seq),
        });
    }

    /// Whether frame `seq`'s sample was among them.
    fn contains(&self, seq: u64) -> bool {
        self.0
            .is_some_and(|(first, last)| (first..=last).contains(&seq))
    }
}

/// The file in `--out` that keeps the links trials gave up, and how often.
const GIVEN_UP: &str = "given-up.json";

/// The links earlier trials on `graph` gave up (none without the file); a file that
/// does not parse, or names a link `graph` does not have, is refused with one line
/// (exit 2), and left as it is.
fn load_given_up(out: &Path, graph: &ViewGraph) -> Result<GivenUp> {
    let path = out.join(GIVEN_UP);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(GivenUp::default()),
        Err(e) => return Err(input(format!("{}: cannot read: {e}", path.display()))),
    };
    let given_up = GivenUp::from_json(&text)
        .and_then(|g| g.check(graph).map(|()| g))
        .map_err(|e| input(format!("{}: {e}", path.display())))?;
    if !given_up.is_empty() {
        tracing::info!(
            "{} links given up by earlier trials on this graph ({})",
            given_up.len(),
            path.display()
        );
    }
    Ok(given_up)
}

/// Keeps the links trials gave up in `--out`.
fn save_given_up(out: &Path, given_up: &GivenUp) -> Result<()> {
    let path = out.join(GIVEN_UP);
    vg_interfaces::codec::write_atomic(&path, given_up.to_json()?.as_bytes())
        .with_context(|| format!("saving {}", path.display()))
}

/// Keeps where exploration stands in `--out`.
fn save_exploring(out: &Path, e: Exploring) -> Result<()> {
    let text = serde_json::to_string(&e)?;
    vg_interfaces::codec::write_atomic(&out.join(EXPLORING), text.as_bytes())?;
    Ok(())
}

/// Saves the explored graph and says so on `graph/event`.
fn end_exploration(g: &ViewGraph, file: &Path, ports: &Ports, header: Header) -> Result<()> {
    g.checkpoint(file)?;
    let counts = (g.node_count() as u64, g.link_count() as u64);
    ports.event(
        header,
        GraphEventKind::Explored,
        counts,
        g.component_count() as u64,
    )
}
