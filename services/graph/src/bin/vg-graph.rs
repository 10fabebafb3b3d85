//! `vg-graph`: graph learning on the bus. vision/ring, homing/vector and robot/sensors
//! in (joined by sequence number), robot/motion, homing/goal and graph/event out, one
//! motion command per frame. With `--record-poses` (simulation only), sim/pose is
//! recorded in new nodes for evaluation and read for nothing else.
//!
//! Exploration runs for `--explore-s` (frames 0…N−1, as `vg explore` counts them); then
//! the graph is saved, `graph/event` says `Explored`, and the process holds the robot
//! still and takes trials from `graph/command` — a homing run to a node (the link test)
//! or a planned route (navigation) — reporting on `graph/trial`.
//!
//! The graph lives in `--out`: graph.bin plus a journal of every change since, so a
//! restarted process resumes with every node and link it had committed.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use vg_graph::calibration::Calibration;
use vg_graph::learner::{
    Event, GoalOut, Input, Learner, LearnerConfig, VectorIn, exploration_frames,
};
use vg_graph::{Route, RouteEnd, Strategy, ViewGraph};
use vg_interfaces::bus::{Bus, Publisher, wait};
use vg_interfaces::messages::{
    GraphCommand, GraphEvent, GraphEventKind, HomingGoal, MotionCommand, SensorReading, TrialKind,
    TrialReport, TrialState,
};
use vg_interfaces::process::{OnePerSeq, exit_with, input, parse_args};
use vg_interfaces::{Header, StageId, monotonic_ns, topics};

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
    /// the classifier that decides "close" and t_d.
    #[arg(long, conflicts_with = "close")]
    calibration: Option<PathBuf>,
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
    /// With --close: the classifier's spatial scale t_d as a distance, m (it sets the
    /// homing time budget: 3 t_d / cruise speed + 10 s); the default is the loop's,
    /// a twentieth of the default arena's diagonal.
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
}

fn main() -> ExitCode {
    let args = parse_args::<Args>("vg-graph");
    exit_with("vg-graph", run(&args))
}

#[derive(Debug, Default)]
struct Frame {
    ring: Option<Vec<f32>>,
    vector: Option<Option<VectorIn>>,
    vector_header: Option<Header>,
    sensors: Option<SensorReading>,
    pose: Option<[f64; 3]>,
}

#[derive(Debug, Clone, Copy)]
struct Answer {
    motion: MotionCommand,
    goal: Option<HomingGoal>,
}

/// What the process is doing.
enum Mode {
    /// Learning the graph, until frame `until` (exclusive).
    Exploring { until: u64 },
    /// Exploration over: holding still between trials.
    Holding,
    /// A trial under way from frame `start_seq`.
    Trial {
        id: u64,
        route: Box<Route>,
        start_seq: u64,
    },
}

struct Ports {
    motion: Publisher<MotionCommand>,
    goals: Publisher<HomingGoal>,
    events: Publisher<GraphEvent>,
    reports: Publisher<TrialReport>,
}

impl Ports {
    fn goal(&self, header: Header, goal: &GoalOut) -> Result<HomingGoal> {
        let g = match goal {
            GoalOut::Home { id, snapshot } => HomingGoal::home(header, *id, snapshot)?,
            GoalOut::Cancel => HomingGoal::cancel(header, 0),
        };
        self.goals.send(g)?;
        Ok(g)
    }

    fn report(
        &self,
        header: Header,
        id: u64,
        state: TrialState,
        route: &Route,
    ) -> Result<TrialReport> {
        let r = TrialReport {
            header,
            trial: id,
            state: state as u32,
            replans: route.replans(),
            driven_m: route.driven_m(),
        };
        self.reports.send(r)?;
        Ok(r)
    }

    fn event(
        &self,
        header: Header,
        kind: GraphEventKind,
        a: u64,
        b: u64,
        component: u64,
    ) -> Result<()> {
        self.events.send(GraphEvent {
            header,
            kind: kind as u32,
            reserved: 0,
            node_a: a,
            node_b: b,
            component,
        })?;
        Ok(())
    }
}

fn run(args: &Args) -> Result<()> {
    if args.close.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
        return Err(input("--close must be a positive number"));
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        return Err(input("--rate-hz must be positive"));
    }
    if args.explore_s.is_nan() || args.explore_s < 0.0 {
        return Err(input("--explore-s must be a number of seconds or inf"));
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| input(format!("{}: cannot create: {e}", args.out.display())))?;
    let (file, journal) = (args.out.join("graph.bin"), args.out.join("graph.journal"));
    let graph =
        ViewGraph::resume(&file, &journal, args.samples).map_err(|e| input(e.to_string()))?;
    if !(args.t_d_m.is_finite() && args.t_d_m > 0.0) {
        return Err(input("--t-d-m must be a positive distance"));
    }
    let config = match (&args.calibration, args.close) {
        (Some(file), _) => {
            let c = Calibration::load(file).map_err(|e| input(e.to_string()))?;
            LearnerConfig::from_calibration(&c, args.strategy.clone(), args.seed)
        }
        (None, close) => LearnerConfig::new(
            close.unwrap_or_default(),
            args.t_d_m,
            args.strategy.clone(),
            args.seed,
        ),
    };
    let wheel_base = config.wheel_base_m;
    let mut learner = Learner::new(config.clone(), graph);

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
    let waitset = bus.waitset()?;
    let attach = |e| anyhow!("attaching to the WaitSet: {e:?}");
    let _g1 = waitset.attach_notification(&rings).map_err(attach)?;
    let _g2 = waitset.attach_notification(&vectors).map_err(attach)?;
    let _g3 = waitset.attach_notification(&sensors).map_err(attach)?;
    let _g4 = waitset.attach_notification(&poses).map_err(attach)?;
    let _g5 = waitset.attach_notification(&commands).map_err(attach)?;

    let mut mode = Mode::Exploring {
        until: exploration_frames(args.explore_s, args.rate_hz),
    };
    // The last report of each trial, so that a repeated command is answered again.
    let mut last_report: Option<TrialReport> = None;
    let mut frames: BTreeMap<u64, Frame> = BTreeMap::new();
    let mut once = OnePerSeq::<Answer>::new();
    let mut answered = 0u64;
    loop {
        if !wait(&waitset)? {
            break;
        }
        while let Some(c) = commands.receive()? {
            take_command(
                &c,
                &mut mode,
                &mut last_report,
                learner.graph(),
                &config,
                &ports,
            )?;
        }
        while let Some(p) = poses.receive()? {
            frames.entry(p.header.seq).or_default().pose = Some([p.x_m, p.y_m, p.heading_rad]);
        }
        while let Some(s) = sensors.receive()? {
            frames.entry(s.header.seq).or_default().sensors = Some(*s);
        }
        while let Some(r) = rings.receive()? {
            frames.entry(r.header.seq).or_default().ring = Some(r.samples().to_vec());
        }
        while let Some(v) = vectors.receive()? {
            let f = frames.entry(v.header.seq).or_default();
            f.vector = Some((v.active == 1).then_some(VectorIn {
                goal_id: v.goal_id,
                direction_rad: f64::from(v.direction_rad),
                arrived: v.arrived == 1,
            }));
            f.vector_header = Some(v.header);
        }
        let ready: Vec<u64> = frames
            .iter()
            .filter(|(_, f)| {
                f.ring.is_some()
                    && f.vector.is_some()
                    && f.sensors.is_some()
                    && (!args.record_poses || f.pose.is_some())
            })
            .map(|(k, _)| *k)
            .collect();
        for seq in ready {
            let Some(frame) = frames.remove(&seq) else {
                continue;
            };
            let received = monotonic_ns();
            let resend = |a: &Answer| {
                if let Some(g) = a.goal {
                    ports.goals.send(g)?;
                }
                ports.motion.send(a.motion)
            };
            if !once.is_new(seq, resend)? {
                continue;
            }
            let (Some(ring), Some(vector), Some(s), Some(vh)) =
                (frame.ring, frame.vector, frame.sensors, frame.vector_header)
            else {
                continue;
            };
            let input = Input {
                // seq × (1 / rate), as the simulator and the harness count it, to the bit.
                t_s: seq as f64 * (1.0 / args.rate_hz),
                ring: &ring,
                vector,
                bumpers: s.bumpers,
                ir: s.ir_proximity,
                odometry_m: 0.5 * (s.left_odometry_m + s.right_odometry_m),
                odometry_heading_rad: (s.right_odometry_m - s.left_odometry_m) / wheel_base,
            };
            let pose = if args.record_poses { frame.pose } else { None };
            // The hop is stamped once the step is done, so that its send time closes
            // the stage's compute.
            let stamp = || Header::forward(&vh, StageId::Graph, received);
            if let Mode::Exploring { until } = mode
                && seq >= until
            {
                // A restart after exploration had ended: the graph is as it was saved.
                end_exploration(&learner, &file, &ports, stamp())?;
                mode = Mode::Holding;
            }
            let (wheels, goal) = match &mut mode {
                Mode::Exploring { until } => {
                    let last = seq + 1 >= *until;
                    let step = learner.step(&input)?;
                    // Evaluation only: the true pose goes into the new node after the
                    // step that made it, never into the step.
                    if let Some(p) = pose {
                        for e in &step.events {
                            if let Event::NodeAdded(n) = *e {
                                learner.record_pose(n, p)?;
                            }
                        }
                    }
                    let header = stamp();
                    // The goal first: homing applies it before the next frame's ring.
                    let goal = match &step.goal {
                        Some(g) => Some(ports.goal(header, g)?),
                        None => None,
                    };
                    let components = learner.graph().components();
                    for e in &step.events {
                        let (kind, a, b) = match *e {
                            Event::NodeAdded(n) => (GraphEventKind::NodeAdded, n, 0),
                            Event::LinkAdded(a, b) => (GraphEventKind::LinkAdded, a, b),
                            Event::NonLink(a, b) => (GraphEventKind::NonLink, a, b),
                            Event::NewComponent(n) => (GraphEventKind::NewComponent, n, 0),
                        };
                        let component = components.get(a as usize).copied().unwrap_or(a);
                        ports.event(header, kind, a, b, component)?;
                    }
                    if last {
                        end_exploration(&learner, &file, &ports, header)?;
                        mode = Mode::Holding;
                    }
                    ((step.left_mps, step.right_mps), goal)
                }
                Mode::Trial {
                    id,
                    route,
                    start_seq,
                } if seq >= *start_seq => {
                    let step = route.step(learner.graph(), &input)?;
                    let header = stamp();
                    let goal = match &step.goal {
                        Some(g) => Some(ports.goal(header, g)?),
                        None => None,
                    };
                    if let Some(end) = step.end {
                        let state = match end {
                            RouteEnd::Arrived => TrialState::Arrived,
                            RouteEnd::TimedOut => TrialState::TimedOut,
                            RouteEnd::NoPath => TrialState::NoPath,
                            RouteEnd::Lost => TrialState::Lost,
                        };
                        last_report = Some(ports.report(header, *id, state, route)?);
                        mode = Mode::Holding;
                    }
                    ((step.left_mps, step.right_mps), goal)
                }
                Mode::Holding | Mode::Trial { .. } => ((0.0, 0.0), None),
            };
            let m = MotionCommand::new(stamp(), wheels.0 as f32, wheels.1 as f32);
            ports.motion.send(m)?;
            once.done(seq, Answer { motion: m, goal });
            answered += 1;
            if args.max_frames.is_some_and(|max| answered >= max) {
                learner.graph().checkpoint(&file)?;
                return Ok(());
            }
        }
        // Frames far behind the newest can no longer complete (a restart upstream).
        if let Some(&newest) = frames.keys().next_back() {
            frames.retain(|&k, _| k + 64 > newest);
        }
    }
    learner.graph().checkpoint(&file)?;
    Ok(())
}

/// Saves the explored graph and says so on `graph/event`.
fn end_exploration(
    learner: &Learner,
    file: &std::path::Path,
    ports: &Ports,
    header: Header,
) -> Result<()> {
    let g = learner.graph();
    g.checkpoint(file)?;
    ports.event(
        header,
        GraphEventKind::Explored,
        g.node_count() as u64,
        g.link_count() as u64,
        g.component_count() as u64,
    )
}

/// Takes a trial command: refused while exploring or for nodes the graph lacks; a repeat
/// of the trial under way or just ended is answered with its last report.
fn take_command(
    c: &GraphCommand,
    mode: &mut Mode,
    last_report: &mut Option<TrialReport>,
    graph: &ViewGraph,
    config: &LearnerConfig,
    ports: &Ports,
) -> Result<()> {
    let header = Header::new(c.start_seq, monotonic_ns());
    let refuse = |why: &str| -> Result<()> {
        eprintln!("vg-graph: trial {} refused: {why}", c.trial);
        ports.reports.send(TrialReport {
            header,
            trial: c.trial,
            state: TrialState::Refused as u32,
            replans: 0,
            driven_m: 0.0,
        })?;
        Ok(())
    };
    match mode {
        Mode::Exploring { .. } => return refuse("exploration has not ended"),
        Mode::Trial { id, route, .. } if *id == c.trial => {
            ports.report(header, c.trial, TrialState::Started, route)?;
            return Ok(());
        }
        _ => {}
    }
    if let Some(r) = last_report.filter(|r| r.trial == c.trial) {
        ports.reports.send(r)?;
        return Ok(());
    }
    let route = match TrialKind::from_u32(c.kind) {
        Some(TrialKind::Home) => Route::home(graph, c.target, config.clone()),
        Some(TrialKind::Navigate) if graph.node(c.from).is_some() => {
            Route::navigate(graph, c.from, c.target, config.clone())
        }
        Some(TrialKind::Navigate) => return refuse(&format!("the graph has no node {}", c.from)),
        None => return refuse(&format!("unknown trial kind {}", c.kind)),
    };
    let route = match route {
        Ok(r) => r,
        Err(e) => return refuse(&e.to_string()),
    };
    // Homing gets the first goal before the trial's first frame exists.
    if let Some(g) = route.first_goal(graph) {
        ports.goal(header, &g)?;
    }
    ports.report(header, c.trial, TrialState::Started, &route)?;
    *mode = Mode::Trial {
        id: c.trial,
        route: Box::new(route),
        start_seq: c.start_seq,
    };
    Ok(())
}
