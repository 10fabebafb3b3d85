//! `vg-graph`: graph learning on the bus. vision/ring, homing/vector and robot/sensors
//! in (joined by sequence number), robot/motion, homing/goal and graph/event out, one
//! motion command per frame. With `--record-poses` (simulation only), sim/pose is
//! recorded in new nodes for evaluation and read for nothing else.
//!
//! The graph lives in `--out`: graph.bin plus a journal of every change since, so a
//! restarted process resumes with every node and link it had committed.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use vg_graph::learner::{Event, GoalOut, Input, Learner, LearnerConfig, VectorIn};
use vg_graph::{Strategy, ViewGraph};
use vg_interfaces::bus::{Bus, wait};
use vg_interfaces::messages::{
    GraphEvent, GraphEventKind, HomingGoal, MotionCommand, SensorReading,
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
    /// Classifier threshold on the aligned view distance.
    #[arg(long)]
    close: f32,
    /// Exploration rules (see `vg explore --help`).
    #[arg(long, default_value = "default", value_parser = Strategy::parse)]
    strategy: Strategy,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Control rate, Hz: frame k happens at k / rate seconds.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// Snapshot after this much travel since the last node, m.
    #[arg(long, default_value_t = 0.099)]
    max_spacing_m: f64,
    /// Ring samples.
    #[arg(long, default_value_t = 72)]
    samples: usize,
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

fn run(args: &Args) -> Result<()> {
    if !(args.close.is_finite() && args.close > 0.0) {
        return Err(input("--close must be a positive number"));
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        return Err(input("--rate-hz must be positive"));
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| input(format!("{}: cannot create: {e}", args.out.display())))?;
    let (file, journal) = (args.out.join("graph.bin"), args.out.join("graph.journal"));
    let graph =
        ViewGraph::resume(&file, &journal, args.samples).map_err(|e| input(e.to_string()))?;
    let mut config = LearnerConfig::new(args.close, args.strategy.clone(), args.seed);
    config.max_spacing_m = args.max_spacing_m;
    let wheel_base = config.wheel_base_m;
    let mut learner = Learner::new(config, graph);

    let prefix = args.prefix.clone().unwrap_or_else(topics::default_prefix);
    let bus = Bus::open(&prefix, "graph").context("joining the bus")?;
    let rings = bus.subscriber(&topics::VISION_RING)?;
    let vectors = bus.subscriber(&topics::HOMING_VECTOR)?;
    let sensors = bus.subscriber(&topics::ROBOT_SENSORS)?;
    let poses = bus.subscriber(&topics::SIM_POSE)?;
    let motion = bus.publisher(&topics::ROBOT_MOTION)?;
    let goals = bus.publisher(&topics::HOMING_GOAL)?;
    let events = bus.publisher(&topics::GRAPH_EVENT)?;
    let waitset = bus.waitset()?;
    let attach = |e| anyhow!("attaching to the WaitSet: {e:?}");
    let _g1 = waitset.attach_notification(&rings).map_err(attach)?;
    let _g2 = waitset.attach_notification(&vectors).map_err(attach)?;
    let _g3 = waitset.attach_notification(&sensors).map_err(attach)?;
    let _g4 = waitset.attach_notification(&poses).map_err(attach)?;

    let mut frames: BTreeMap<u64, Frame> = BTreeMap::new();
    let mut once = OnePerSeq::<Answer>::new();
    let mut answered = 0u64;
    loop {
        if !wait(&waitset)? {
            break;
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
                    goals.send(g)?;
                }
                motion.send(a.motion)
            };
            if !once.is_new(seq, resend)? {
                continue;
            }
            let (Some(ring), Some(vector), Some(s), Some(vh)) =
                (frame.ring, frame.vector, frame.sensors, frame.vector_header)
            else {
                continue;
            };
            let step = learner.step(&Input {
                // seq × (1 / rate), as the simulator and the harness count it, to the bit.
                t_s: seq as f64 * (1.0 / args.rate_hz),
                ring: &ring,
                vector,
                bumpers: s.bumpers,
                ir: s.ir_proximity,
                odometry_m: 0.5 * (s.left_odometry_m + s.right_odometry_m),
                odometry_heading_rad: (s.right_odometry_m - s.left_odometry_m) / wheel_base,
                pose: if args.record_poses { frame.pose } else { None },
            })?;
            let header = Header::forward(&vh, StageId::Graph, received);
            let goal = match &step.goal {
                Some(GoalOut::Home { id, snapshot }) => {
                    Some(HomingGoal::home(header, *id, snapshot)?)
                }
                Some(GoalOut::Cancel) => Some(HomingGoal::cancel(header, 0)),
                None => None,
            };
            // The goal first: homing applies it before the next frame's ring.
            if let Some(g) = goal {
                goals.send(g)?;
            }
            for e in &step.events {
                let (kind, a, b) = match *e {
                    Event::NodeAdded(n) => (GraphEventKind::NodeAdded, n, 0),
                    Event::LinkAdded(a, b) => (GraphEventKind::LinkAdded, a, b),
                    Event::NonLink(a, b) => (GraphEventKind::NonLink, a, b),
                    Event::NewComponent(n) => (GraphEventKind::NewComponent, n, 0),
                };
                events.send(GraphEvent {
                    header,
                    kind: kind as u32,
                    reserved: 0,
                    node_a: a,
                    node_b: b,
                    component: learner
                        .graph()
                        .components()
                        .get(a as usize)
                        .copied()
                        .unwrap_or(a),
                })?;
            }
            let m = MotionCommand::new(header, step.left_mps as f32, step.right_mps as f32);
            motion.send(m)?;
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
