//! `vg explore`: the in-process harness. The simulated robot, unwarping, homing and the
//! graph learner are stepped in lockstep in one process, with no bus: the very step
//! functions the deployment's processes run. Then the link test: from each link's start
//! node (teleported there) home to its end node.

use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use vg_driver_sim::SimDriver;
use vg_graph::calibration::Calibration;
use vg_graph::learner::{Event, LearnerConfig, VectorIn};
use vg_graph::machine::{Frame, Machine, MachineConfig, Reply, Report, Trial, TrialRequest};
use vg_graph::{GoalOut, Strategy, ViewGraph};
use vg_interfaces::Header;
use vg_interfaces::camera::MirrorCalibration;
use vg_interfaces::messages::{SensorReading, TrialState};
use vg_sim::{CameraConfig, Pose, SimConfig, Simulation, World};
use vg_vision::homer::{ArrivalConfig, Homer};
use vg_vision::homing::{HomingGrid, WarpModel};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};
use vg_vision::view::contrast_stretch;

use crate::error::input;
use crate::link_test::{self, LinkTest, LinkTry, TryOutcome};

/// Ring samples of the robot's views.
pub const RING: usize = 72;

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
    /// Classifier threshold (the threshold classifier alone); `None`: calibrate in this
    /// world first, or take `calibration`.
    pub close: Option<f32>,
    /// A calibration to reuse (`--calibration F`).
    pub calibration: Option<Calibration>,
    /// Which classifier decides "close" when calibrating here.
    pub classifier: ClassifierKind,
    /// The classifier's spatial scale t_d as a fraction of the arena's diagonal (the
    /// paper's Fig. 2: 0.1).
    pub t_d: f64,
}

/// The paper's t_d, a tenth of the arena's diagonal (Fig. 2).
pub const PAPER_T_D: f64 = 0.1;

/// The t_d graph learning runs with by default, as a fraction of the diagonal: half the
/// paper's, which gave the best link test and navigation of 0.03, 0.05, 0.07 and 0.1
/// (the README's t_d table).
pub const LOOP_T_D: f64 = 0.05;

/// Training pairs of the calibration before exploring.
pub const CALIBRATION_PAIRS: usize = 1000;

/// Which classifier decides "close" in graph learning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ClassifierKind {
    /// Within the threshold and confirmed by the learned classifier.
    Learned,
    /// The paper's threshold on the aligned distance alone.
    Threshold,
}

/// The calibration a run in `world` starts from: [`CALIBRATION_PAIRS`] pairs on the
/// paper's protocol with "close" nearer than `t_d_m`, on the robot's own views.
pub fn calibrate(
    world: &World,
    t_d_m: f64,
    ideal_views: bool,
    classifier: ClassifierKind,
    seed: u64,
) -> Result<Calibration> {
    crate::eval_classifier::calibrate(
        world,
        &crate::views::ViewSource {
            samples: RING,
            through_camera: !ideal_views,
            ..crate::views::ViewSource::default()
        },
        CALIBRATION_PAIRS,
        t_d_m,
        classifier == ClassifierKind::Learned,
        seed,
    )
}

/// One point of the growth curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Growth {
    /// Time, s.
    pub t_s: f64,
    /// Nodes then.
    pub nodes: usize,
    /// Links then.
    pub links: usize,
}

/// `vg explore`'s JSON (DESIGN §8).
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
    /// Nodes and links over time.
    pub growth: Vec<Growth>,
    /// The classifier threshold used.
    pub close_threshold: f32,
    /// The classifier's spatial scale t_d, m.
    pub t_d_m: f64,
    /// Which classifier decided "close": `learned` or `threshold`.
    pub classifier: String,
    /// The calibration explored with (written to calibration.json).
    #[serde(skip)]
    pub calibration: Calibration,
    /// The strategy spec.
    pub strategy: String,
    /// Frames stepped (exploration and link test).
    pub frames: u64,
}

/// The robot and its vision pipeline, stepped in lockstep.
pub struct Robot {
    driver: SimDriver,
    unwarp: Option<Unwarper>,
    homer: Homer,
    image: Vec<u8>,
}

impl Robot {
    /// A robot in `world`.
    pub fn new(world: World, seed: u64, rate_hz: f64, ideal_views: bool) -> Result<Robot> {
        let camera = CameraConfig {
            mirror: MirrorCalibration::for_square_image(256),
            ..CameraConfig::default()
        };
        let config = SimConfig {
            camera: camera.clone(),
            ..SimConfig::default()
        };
        let sim = Simulation::new(world, config, seed).map_err(|e| input(e.to_string()))?;
        let unwarp = if ideal_views {
            None
        } else {
            Some(Unwarper::new(
                &camera.mirror,
                256,
                256,
                UnwarpConfig::default(),
            )?)
        };
        let driver = SimDriver::new(sim, 1.0 / rate_hz);
        let image = vec![0u8; driver.image_len()];
        Ok(Robot {
            driver,
            unwarp,
            homer: Homer::new(
                HomingGrid::for_ring(RING),
                WarpModel::Exact,
                ArrivalConfig::default(),
            ),
            image,
        })
    }

    /// The simulation.
    pub fn sim(&self) -> &Simulation {
        self.driver.sim()
    }

    /// Simulated time, s.
    pub fn t_s(&self) -> f64 {
        self.driver.sim().time_s()
    }

    /// This frame's ring and home vector (what vg-unwarp and vg-homing publish).
    pub fn sense(&mut self) -> Result<(Vec<f32>, Option<VectorIn>)> {
        let ring = match &mut self.unwarp {
            Some(u) => {
                self.driver.render_frame(&mut self.image)?;
                u.step(&self.image, 256, 256)?
            }
            None => {
                let p = self.driver.sim().pose();
                let mut r = self.driver.sim_mut().ideal_ring_at(&p);
                contrast_stretch(&mut r);
                r
            }
        };
        let v = self.homer.step(&ring)?;
        // At the precision homing/vector carries (f32), so that this harness and the
        // processes compute the same.
        let vector = v.goal_id.map(|id| VectorIn {
            goal_id: id,
            direction_rad: f64::from(v.direction_rad as f32),
            arrived: v.arrived,
        });
        Ok((ring, vector))
    }

    /// The true pose as a node records it (evaluation only).
    pub fn pose(&self) -> [f64; 3] {
        let p = self.driver.sim().pose();
        [p.x_m, p.y_m, p.heading_rad]
    }

    /// Sequence number of the current frame.
    pub fn seq(&self) -> u64 {
        self.driver.seq()
    }

    /// The current frame's sensors, as the driver publishes them on `robot/sensors`.
    pub fn sensors(&self) -> SensorReading {
        self.driver
            .sensor_reading(Header::new(self.driver.seq(), 0))
    }

    /// Applies a goal command to homing (effective from the next frame, as over the bus).
    pub fn goal(&mut self, goal: &GoalOut) -> Result<()> {
        match goal {
            GoalOut::Home { id, snapshot } => self.homer.set_goal(*id, snapshot)?,
            GoalOut::Cancel => self.homer.cancel(),
        }
        Ok(())
    }

    /// Drives the wheels for one frame, at the precision robot/motion carries (f32).
    pub fn advance(&mut self, left: f64, right: f64) {
        self.driver
            .advance(f64::from(left as f32), f64::from(right as f32));
    }

    /// Teleports the robot (and forgets the unwarping filter's past).
    pub fn teleport(&mut self, pose: Pose) -> Result<()> {
        self.driver
            .sim_mut()
            .teleport(pose)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(u) = &mut self.unwarp {
            u.reset();
        }
        self.homer.cancel();
        Ok(())
    }
}

/// One lockstep frame: the robot senses (camera, unwarping, homing), the graph's
/// machine steps — as in the `vg-graph` process, with the true pose for new nodes
/// (evaluation) — the goal goes to homing for the next frame, and the wheel command
/// moves the robot, unless a trial ended on this frame: the robot is then left where
/// it ended.
pub fn step_frame(robot: &mut Robot, machine: &mut Machine) -> Result<Reply> {
    let (ring, vector) = robot.sense()?;
    let sensors = robot.sensors();
    let reply = machine.frame(&Frame {
        seq: robot.seq(),
        ring: &ring,
        vector,
        sensors: &sensors,
        pose: Some(robot.pose()),
    })?;
    if let Some(g) = &reply.goal {
        robot.goal(g)?;
    }
    if reply.report.is_none() {
        robot.advance(reply.left_mps, reply.right_mps);
    }
    Ok(reply)
}

/// Runs trial `id` on the machine, frame by frame as the graph process does: the
/// request, its first goal before the first frame, then [`step_frame`] until the trial
/// ends. Returns its final report and the frames used.
pub fn run_trial(
    robot: &mut Robot,
    machine: &mut Machine,
    id: u64,
    trial: Trial,
) -> Result<(Report, u64)> {
    let reply = machine.command(&TrialRequest {
        trial: id,
        start_seq: robot.seq(),
        trial_kind: trial,
    });
    if let Some(why) = reply.refused {
        return Err(anyhow::anyhow!("trial {id} refused: {why}"));
    }
    if let Some(g) = &reply.goal {
        robot.goal(g)?;
    }
    let mut frames = 0;
    loop {
        let reply = step_frame(robot, machine)?;
        frames += 1;
        if let Some(report) = reply.report {
            return Ok((report, frames));
        }
    }
}

/// Explores `world` for `config.duration_s` and runs the link test.
pub fn explore(
    world: &World,
    config: &ExploreConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<(ExploreResult, ViewGraph)> {
    if !(config.duration_s.is_finite() && config.duration_s > 0.0) {
        return Err(input("--duration must be a positive number of seconds"));
    }
    if !(config.t_d.is_finite() && config.t_d > 0.0 && config.t_d <= 1.0) {
        return Err(input("--t-d must be a fraction of the diagonal in (0, 1]"));
    }
    let calibration = match (&config.calibration, config.close) {
        (Some(c), _) => c.clone(),
        (None, Some(close)) => {
            Calibration::threshold_only(close, config.t_d * world.diagonal_m(), "--close")
        }
        (None, None) => calibrate(
            world,
            config.t_d * world.diagonal_m(),
            config.ideal_views,
            config.classifier,
            config.seed,
        )?,
    };
    let (close, t_d_m) = (calibration.threshold, calibration.t_d_m);
    let mut robot = Robot::new(
        world.clone(),
        config.seed,
        config.rate_hz,
        config.ideal_views,
    )?;
    let learner_config =
        LearnerConfig::from_calibration(&calibration, config.strategy.clone(), config.seed);
    let machine_config =
        MachineConfig::new(learner_config.clone(), config.rate_hz, config.duration_s);
    let explore_frames = machine_config.explore_frames;
    let mut machine = Machine::new(machine_config, ViewGraph::new(RING));
    let mut growth = vec![Growth {
        t_s: 0.0,
        nodes: 0,
        links: 0,
    }];
    let mut frames = 0u64;
    let mut next_growth = 10.0;
    for _ in 0..explore_frames {
        let reply = step_frame(&mut robot, &mut machine)?;
        let changed = reply
            .changes
            .iter()
            .any(|c| matches!(c.event, Event::NodeAdded(_) | Event::LinkAdded(..)));
        frames += 1;
        let t = robot.t_s();
        if changed || t >= next_growth {
            let g = machine.graph();
            growth.push(Growth {
                t_s: t,
                nodes: g.node_count(),
                links: g.link_count(),
            });
            if t >= next_growth {
                next_growth += 10.0;
                progress(t / config.duration_s);
            }
        }
    }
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
        growth,
        close_threshold: close,
        t_d_m,
        classifier: learner_config.classifier_name().to_owned(),
        calibration,
        strategy: config.strategy.spec.clone(),
        frames: frames + test_frames,
    };
    Ok((result, graph))
}

/// The link test (see [`link_test`](crate::link_test)): each link in both directions,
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

/// How far `pose` is from `xy`, m.
pub fn off_by(pose: Pose, xy: [f64; 2]) -> f64 {
    (pose.x_m - xy[0]).hypot(pose.y_m - xy[1])
}

/// Writes graph.bin, graph.png, growth.png and run.json (what later commands need to
/// know of this run) into `dir`.
pub fn write_outputs(
    dir: &Path,
    world_path: &Path,
    world: &World,
    config: &ExploreConfig,
    graph: &ViewGraph,
    result: &ExploreResult,
) -> Result<()> {
    graph.save(&dir.join("graph.bin"))?;
    result.calibration.save(&dir.join("calibration.json"))?;
    let info = crate::navigation::RunInfo {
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
    crate::graph_plot::draw_graph(&dir.join("graph.png"), world, graph)?;
    crate::graph_plot::draw_growth(&dir.join("growth.png"), &result.growth)?;
    Ok(())
}
