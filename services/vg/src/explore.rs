//! `vg explore`: the in-process harness. The simulated robot, unwarping, homing and the
//! graph learner are stepped in lockstep in one process, with no bus: the very step
//! functions the deployment's processes run. Then the link test: from each link's start
//! node (teleported there) home to its end node.

use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use vg_driver_sim::SimDriver;
use vg_graph::learner::{Event, Input, Learner, LearnerConfig, VectorIn};
use vg_graph::{EdgeKind, GoalOut, Route, RouteEnd, Strategy, ViewGraph};
use vg_interfaces::camera::MirrorCalibration;
use vg_sim::{CameraConfig, Pose, SimConfig, Simulation, World};
use vg_vision::homer::{ArrivalConfig, Homer};
use vg_vision::homing::{HomingGrid, WarpModel};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};
use vg_vision::view::contrast_stretch;

use crate::error::input;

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
    /// Classifier threshold; `None`: calibrate it in this world first.
    pub close: Option<f32>,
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

/// The link test's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinkTest {
    /// Links tried.
    pub tried: usize,
    /// Links whose homing arrived near the end node.
    pub succeeded: usize,
    /// succeeded / tried.
    pub rate: f64,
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
    /// Nodes and links over time.
    pub growth: Vec<Growth>,
    /// The classifier threshold used.
    pub close_threshold: f32,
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

    /// The sensors and pose as the learner's input.
    pub fn input<'a>(&self, ring: &'a [f32], vector: Option<VectorIn>) -> Input<'a> {
        let s = self.driver.sensors();
        let p = self.driver.sim().pose();
        Input {
            // Frame time, as the processes count it: sequence number over rate.
            t_s: self.driver.seq() as f64 * self.driver.dt_s(),
            ring,
            vector,
            bumpers: s.bumpers,
            ir: s.ir,
            odometry_m: 0.5 * (s.left_odometry_m + s.right_odometry_m),
            odometry_heading_rad: (s.right_odometry_m - s.left_odometry_m)
                / vg_sim::BodyConfig::default().wheel_base_m,
            pose: Some([p.x_m, p.y_m, p.heading_rad]),
        }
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

/// One lockstep frame: the robot senses (camera, unwarping, homing), the learner steps,
/// its goal goes to homing for the next frame, its wheel command moves the robot.
pub fn step_frame(robot: &mut Robot, learner: &mut Learner) -> Result<vg_graph::Output> {
    let (ring, vector) = robot.sense()?;
    let out = learner.step(&robot.input(&ring, vector))?;
    if let Some(g) = &out.goal {
        robot.goal(g)?;
    }
    robot.advance(out.left_mps, out.right_mps);
    Ok(out)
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
    let close = match config.close {
        Some(c) => c,
        None => crate::eval_classifier::calibrate_threshold(
            world,
            &crate::views::ViewSource {
                samples: RING,
                through_camera: !config.ideal_views,
                ..crate::views::ViewSource::default()
            },
            1000,
            config.seed,
        )?,
    };
    let mut robot = Robot::new(
        world.clone(),
        config.seed,
        config.rate_hz,
        config.ideal_views,
    )?;
    let mut learner_config = LearnerConfig::new(close, config.strategy.clone(), config.seed);
    // The protocol's t_d, which the calibration also used: a tenth of the diagonal.
    learner_config.max_spacing_m = 0.7 * world.diagonal_m() / 10.0;
    let mut learner = Learner::new(learner_config.clone(), ViewGraph::new(RING));
    let mut growth = vec![Growth {
        t_s: 0.0,
        nodes: 0,
        links: 0,
    }];
    let mut frames = 0u64;
    let mut next_growth = 10.0;
    for _ in 0..vg_graph::learner::exploration_frames(config.duration_s, config.rate_hz) {
        let out = step_frame(&mut robot, &mut learner)?;
        let changed = out
            .events
            .iter()
            .any(|e| matches!(e, Event::NodeAdded(_) | Event::LinkAdded(..)));
        frames += 1;
        let t = robot.t_s();
        if changed || t >= next_growth {
            let g = learner.graph();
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
    let graph = learner.graph().clone();
    let (link_test, test_frames) =
        link_test(&graph, &mut robot, &learner_config, world.diagonal_m())?;
    let result = ExploreResult {
        nodes: graph.node_count(),
        links: graph.link_count(),
        nonlinks: graph.nonlink_count(),
        components: graph.component_count(),
        duration_s: config.duration_s,
        link_test,
        growth,
        close_threshold: close,
        strategy: config.strategy.spec.clone(),
        frames: frames + test_frames,
    };
    Ok((result, graph))
}

/// Homes from each link's start node (teleported to its true pose) to its end node.
/// Success: the run judges itself arrived within 3× the straight-line travel time + 10 s,
/// and is then within 0.05 × diagonal of the end node's true position.
pub fn link_test(
    graph: &ViewGraph,
    robot: &mut Robot,
    config: &LearnerConfig,
    diagonal_m: f64,
) -> Result<(LinkTest, u64)> {
    let links = test_links(graph);
    let mut succeeded = 0;
    let mut frames = 0;
    for &(_, b, start, goal) in &links {
        robot.teleport(start)?;
        let mut route = Route::home(graph, b, config.clone())?;
        let (end, f) = run_route(robot, graph, &mut route)?;
        frames += f;
        if end == RouteEnd::Arrived && off_by(robot.sim().pose(), goal) <= 0.05 * diagonal_m {
            succeeded += 1;
        }
    }
    Ok((LinkTest::new(links.len(), succeeded), frames))
}

/// The links the link test tries, in graph order, each as (start node, end node, the
/// start node's true pose, the end node's true position). Links without recorded poses
/// are skipped.
pub fn test_links(graph: &ViewGraph) -> Vec<(u64, u64, Pose, [f64; 2])> {
    graph
        .edges()
        .filter(|e| e.2 == EdgeKind::Link)
        .filter_map(|&(a, b, _)| {
            let pa = graph.node(a)?.pose?;
            let pb = graph.node(b)?.pose?;
            Some((a, b, Pose::new(pa[0], pa[1], pa[2]), [pb[0], pb[1]]))
        })
        .collect()
}

/// How far `pose` is from `xy`, m.
pub fn off_by(pose: Pose, xy: [f64; 2]) -> f64 {
    (pose.x_m - xy[0]).hypot(pose.y_m - xy[1])
}

impl LinkTest {
    /// The result of `succeeded` out of `tried`.
    pub fn new(tried: usize, succeeded: usize) -> LinkTest {
        LinkTest {
            tried,
            succeeded,
            rate: if tried == 0 {
                0.0
            } else {
                succeeded as f64 / tried as f64
            },
        }
    }
}

/// Drives `route` on the robot until it ends, frame by frame as the graph process does:
/// its first goal before the first frame, then sense, step, goal, wheels. The robot is
/// left where the route ended. Returns the end and the frames used.
pub fn run_route(
    robot: &mut Robot,
    graph: &ViewGraph,
    route: &mut Route,
) -> Result<(RouteEnd, u64)> {
    if let Some(g) = route.first_goal(graph) {
        robot.goal(&g)?;
    }
    let mut frames = 0;
    loop {
        let (ring, vector) = robot.sense()?;
        frames += 1;
        let step = route.step(graph, &robot.input(&ring, vector))?;
        if let Some(g) = &step.goal {
            robot.goal(g)?;
        }
        if let Some(end) = step.end {
            return Ok((end, frames));
        }
        robot.advance(step.left_mps, step.right_mps);
    }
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
    let info = crate::navigation::RunInfo {
        world: world_path.display().to_string(),
        seed: config.seed,
        close_threshold: result.close_threshold,
        rate_hz: config.rate_hz,
        ideal_views: config.ideal_views,
        strategy: config.strategy.spec.clone(),
    };
    vg_interfaces::codec::write_atomic(
        &dir.join("run.json"),
        serde_json::to_string_pretty(&info)?.as_bytes(),
    )?;
    crate::graph_plot::draw_graph(&dir.join("graph.png"), world, graph)?;
    crate::graph_plot::draw_growth(&dir.join("growth.png"), &result.growth)?;
    Ok(())
}
