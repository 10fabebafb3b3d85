//! `vg explore`: exploration in the in-process harness ([`crate::harness`]), then the
//! link test: from each link's start node (teleported there) home to its end node.

use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use vg_graph::calibration::Calibration;
use vg_graph::learner::{Event, LearnerConfig};
use vg_graph::machine::{Calibrate, Machine, MachineConfig, Trial};
use vg_graph::{Strategy, ViewGraph};
use vg_interfaces::messages::TrialState;
use vg_sim::World;

use crate::harness::{Growth, RING, Robot, Snapshots, off_by, run_trial, step_frame};
use crate::link_test::{self, LinkTest, LinkTry, TryOutcome};
use vg_node::process::invalid;

/// The settings of one exploration.
#[derive(Debug, Clone, PartialEq)]
pub struct ExploreConfig {
    /// Simulated seconds of exploration.
    pub duration_s: f64,
    /// The exploration rules.
    pub strategy: Strategy,
    /// Seed of the run.
    pub seed: u64,
    /// Skip the camera: ideal rings straight from the world (faster, less real).
    pub ideal_views: bool,
    /// Control rate, Hz (simulated time per frame is its inverse).
    pub rate_hz: f64,
    /// Classifier threshold (the threshold classifier alone); `None`: drive the
    /// calibration first, or take `calibration`.
    pub close: Option<f32>,
    /// A calibration to reuse (`--calibration F`).
    pub calibration: Option<Calibration>,
    /// Which classifier decides "close" when calibrating here.
    pub classifier: ClassifierKind,
    /// Segments of the calibration drive ([`vg_graph::drive::DEFAULT_SEGMENTS`]).
    pub calibration_segments: usize,
    /// The classifier's spatial scale t_d as a fraction of the arena's diagonal (the
    /// paper's Fig. 2: 0.1).
    pub t_d: f64,
}

/// Which classifier decides "close" in graph learning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ClassifierKind {
    /// Within the threshold and confirmed by the learned classifier.
    Learned,
    /// The paper's threshold on the aligned distance alone.
    Threshold,
}

/// `vg explore`'s JSON (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExploreResult {
    /// Nodes.
    pub nodes: usize,
    /// Links.
    pub links: usize,
    /// Non-links.
    pub nonlinks: usize,
    /// Components.
    pub components: usize,
    /// Simulated seconds explored.
    pub duration_s: f64,
    /// The link test.
    pub link_test: LinkTest,
    /// The longest stretch of exploration with no node and no link added, s.
    pub longest_stall_s: f64,
    /// The nodes by the rule that took their snapshot, over the whole exploration and
    /// in its last third.
    pub snapshots: Snapshots,
    /// Nodes and links over time.
    pub growth: Vec<Growth>,
    /// The classifier threshold used.
    pub close_threshold: f32,
    /// The classifier's spatial scale t_d, m.
    pub t_d_m: f64,
    /// Simulated seconds the calibration drive took before exploring (0: given).
    pub calibration_s: f64,
    /// Which classifier decided "close": `learned` or `threshold`.
    pub classifier: String,
    /// The calibration explored with (written to calibration.json).
    #[serde(skip)]
    pub calibration: Calibration,
    /// The strategy spec.
    pub strategy: String,
    /// Frames stepped (calibration, exploration and link test).
    pub frames: u64,
}

/// The calibration phase alone, in the harness: the robot at `world`'s start drives
/// `segments` segments with "close" nearer than `t_d_m` and trains on what its camera
/// saw (as [`explore`] does before exploring, and the graph process in a deployment).
pub fn drive_calibration(
    world: &World,
    t_d_m: f64,
    segments: usize,
    classifier: ClassifierKind,
    seed: u64,
) -> Result<Calibration> {
    if segments < 2 {
        return Err(invalid("calibration_segments", "be at least 2"));
    }
    let rate_hz = 10.0;
    let mut robot = Robot::new(world.clone(), seed, rate_hz, false)?;
    let strategy = Strategy::parse("default").map_err(anyhow::Error::msg)?;
    let learner = LearnerConfig::uncalibrated(t_d_m, strategy, seed);
    let config = MachineConfig::new(learner, rate_hz, f64::INFINITY).calibrating(Calibrate {
        segments,
        learned: classifier == ClassifierKind::Learned,
    });
    let mut machine = Machine::new(config, ViewGraph::new(RING));
    loop {
        if let Some(c) = step_frame(&mut robot, &mut machine)?.calibrated {
            return Ok(*c);
        }
    }
}

/// Where [`explore`] is, for a progress report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stage {
    /// Driving the calibration, this many simulated seconds in.
    Calibrating {
        /// Simulated seconds since the start.
        simulated_s: f64,
    },
    /// Exploring: this fraction of the duration done.
    Exploring(f64),
}

/// Drives the calibration (unless one is given), explores `world` for
/// `config.duration_s` and runs the link test.
pub fn explore(
    world: &World,
    config: &ExploreConfig,
    progress: &mut dyn FnMut(Stage),
) -> Result<(ExploreResult, ViewGraph)> {
    if !(config.duration_s.is_finite() && config.duration_s > 0.0) {
        return Err(invalid("duration_s", "be a positive number of seconds"));
    }
    if !(config.t_d.is_finite() && config.t_d > 0.0 && config.t_d <= 1.0) {
        return Err(invalid("t_d", "be a fraction of the diagonal in (0, 1]"));
    }
    if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return Err(invalid("rate_hz", "be in (0, 1000]"));
    }
    if config.close.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
        return Err(invalid("close", "be a positive number"));
    }
    if config.calibration.is_none() && config.close.is_none() && config.calibration_segments < 2 {
        return Err(invalid("calibration_segments", "be at least 2"));
    }
    let t_d_m = config.t_d * world.diagonal_m();
    let given = match (&config.calibration, config.close) {
        (Some(c), _) => Some(c.clone()),
        (None, Some(close)) => Some(Calibration::threshold_only(close, t_d_m, "--close")),
        (None, None) => None,
    };
    let mut robot = Robot::new(
        world.clone(),
        config.seed,
        config.rate_hz,
        config.ideal_views,
    )?;
    let strategy = config.strategy.clone();
    let machine_config = match &given {
        Some(c) => MachineConfig::new(
            LearnerConfig::from_calibration(c, strategy, config.seed),
            config.rate_hz,
            config.duration_s,
        ),
        None => MachineConfig::new(
            LearnerConfig::uncalibrated(t_d_m, strategy, config.seed),
            config.rate_hz,
            config.duration_s,
        )
        .calibrating(Calibrate {
            segments: config.calibration_segments,
            learned: config.classifier == ClassifierKind::Learned,
        }),
    };
    let mut machine = Machine::new(machine_config, ViewGraph::new(RING));
    let mut calibration = given;
    let mut growth = vec![Growth {
        t_s: 0.0,
        nodes: 0,
        links: 0,
    }];
    let mut frames = 0u64;
    let mut origin = None;
    let mut next_growth = 10.0;
    loop {
        let reply = step_frame(&mut robot, &mut machine)?;
        frames += 1;
        if let Some(c) = reply.calibrated {
            calibration = Some(*c);
        }
        if let Some(from) = reply.exploring_from {
            origin = Some(from);
        }
        let Some(from) = origin else {
            // Not exploring yet: calibrating.
            if frames.is_multiple_of(1000) {
                progress(Stage::Calibrating {
                    simulated_s: robot.t_s(),
                });
            }
            continue;
        };
        let changed = reply
            .changes
            .iter()
            .any(|c| matches!(c.event, Event::NodeAdded(_) | Event::LinkAdded(..)));
        let t = robot.seq().saturating_sub(from) as f64 * (1.0 / config.rate_hz);
        if changed || t >= next_growth {
            let g = machine.graph();
            growth.push(Growth {
                t_s: t,
                nodes: g.node_count(),
                links: g.link_count(),
            });
            if t >= next_growth {
                next_growth += 10.0;
                progress(Stage::Exploring(t / config.duration_s));
            }
        }
        if reply.explored {
            break;
        }
    }
    let calibration_s = origin.unwrap_or(0) as f64 * (1.0 / config.rate_hz);
    let calibration =
        calibration.ok_or_else(|| anyhow::anyhow!("exploration ended without a calibration"))?;
    let learner_config = machine.config().learner.clone();
    let (close, t_d_m) = (calibration.threshold, calibration.t_d_m);
    let graph = machine.graph().clone();
    let (link_test, test_frames) = link_test(&mut machine, &mut robot, world)?;
    let result = ExploreResult {
        nodes: graph.node_count(),
        links: graph.link_count(),
        nonlinks: graph.nonlink_count(),
        components: graph.component_count(),
        duration_s: config.duration_s,
        link_test,
        longest_stall_s: link_test::longest_stall_s(&growth, config.duration_s),
        snapshots: Snapshots::of(&graph, config.duration_s),
        growth,
        close_threshold: close,
        t_d_m,
        calibration_s,
        classifier: learner_config.classifier_name().to_owned(),
        calibration,
        strategy: config.strategy.spec.clone(),
        frames: frames + test_frames,
    };
    Ok((result, graph))
}

/// The link test (see [`crate::link_test`]): each link in both directions,
/// from the source node's recorded pose, through the same pipeline and machine as
/// exploration.
pub fn link_test(
    machine: &mut Machine,
    robot: &mut Robot,
    world: &World,
) -> Result<(LinkTest, u64)> {
    let tries = link_test::tries(machine.graph());
    let mut outcomes = Vec::with_capacity(tries.len());
    let mut frames = 0;
    for (id, t) in tries.iter().enumerate() {
        let o = try_link(machine, robot, id as u64, t)?;
        frames += o.frames;
        outcomes.push(Some(o));
    }
    let config = &machine.config().learner;
    let random = link_test::random_baseline(
        world,
        &tries,
        config.home_budget_s(),
        config.cruise_mps,
        config.seed,
    )?;
    Ok((
        link_test::score(&tries, &outcomes, random, world.diagonal_m()),
        frames,
    ))
}

/// One directed try of the link test in the harness: trial `id`, from the try's start.
pub fn try_link(
    machine: &mut Machine,
    robot: &mut Robot,
    id: u64,
    t: &LinkTry,
) -> Result<TryOutcome> {
    robot.teleport(t.start)?;
    let (report, frames) = run_trial(robot, machine, id, Trial::Home { target: t.to })?;
    Ok(TryOutcome {
        declared: report.state == TrialState::Arrived,
        frames,
        off_m: off_by(robot.sim().pose(), t.goal),
    })
}

/// The files a deployment keeps beside graph.bin in its `--out` folder, for a process
/// restarted on it (the journal, the exploration's phase, the links trials gave up, the
/// processes' states): they belong to that graph, so a folder given a fresh graph loses
/// them (`vg explore`, `vg run`).
pub const DEPLOYMENT_FILES: [&str; 7] = [
    "graph.journal",
    "exploring.json",
    "given-up.json",
    "sim.state",
    "khepera-emu.state",
    "unwarp.state",
    "graph.state",
];

/// Removes from `dir` the [`DEPLOYMENT_FILES`] an earlier deployment left there.
pub fn remove_deployment_files(dir: &Path) -> Result<()> {
    remove_files(dir, &DEPLOYMENT_FILES)
}

/// Removes the files `names` from `dir`, those that are there.
pub fn remove_files(dir: &Path, names: &[&str]) -> Result<()> {
    for name in names {
        let p = dir.join(name);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => anyhow::bail!("{}: cannot remove: {e}", p.display()),
        }
    }
    Ok(())
}

/// Writes graph.bin, calibration.json, run.json (what later commands need to know of
/// this run) and summary.json (the result, as `--json` prints it, as `vg run` leaves
/// its) into `dir`, removing what an earlier deployment kept there for its own graph
/// ([`DEPLOYMENT_FILES`]); the figures are the caller's.
pub fn write_outputs(
    dir: &Path,
    world_path: &Path,
    config: &ExploreConfig,
    graph: &ViewGraph,
    result: &ExploreResult,
) -> Result<()> {
    remove_deployment_files(dir)?;
    graph.save(&dir.join("graph.bin"))?;
    result.calibration.save(&dir.join("calibration.json"))?;
    let info = crate::run_info::RunInfo {
        world: world_path.display().to_string(),
        seed: config.seed,
        close_threshold: result.close_threshold,
        rate_hz: config.rate_hz,
        ideal_views: config.ideal_views,
        strategy: config.strategy.spec.clone(),
        t_d_m: Some(result.t_d_m),
    };
    vg_interfaces::codec::write_atomic(
        &dir.join("run.json"),
        serde_json::to_string_pretty(&info)?.as_bytes(),
    )?;
    vg_interfaces::codec::write_atomic(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(result)?.as_bytes(),
    )?;
    Ok(())
}
