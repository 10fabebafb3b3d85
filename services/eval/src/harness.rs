//! The in-process harness: the simulated robot, unwarping and homing stepped in
//! lockstep with the graph's state machine ([`vg_graph::machine`]), the very step
//! functions the deployment's processes run, with no bus. `vg explore`, the link test
//! and `vg eval navigation` drive it.

use anyhow::Result;
use serde::Serialize;
use vg_driver_sim::SimDriver;
use vg_graph::learner::VectorIn;
use vg_graph::machine::{Frame, Machine, Reply, Report, Trial, TrialRequest};
use vg_graph::{GoalOut, SnapshotRule, ViewGraph};
use vg_interfaces::Header;
use vg_interfaces::camera::MirrorCalibration;
use vg_interfaces::messages::SensorReading;
use vg_sim::{CameraConfig, Pose, SimConfig, Simulation, World};
use vg_vision::homer::{ArrivalConfig, Homer};
use vg_vision::homing::{HomingGrid, WarpModel};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};
use vg_vision::view::contrast_stretch;

use vg_node::process::input;

/// Ring samples of the robot's views.
pub const RING: usize = 72;

/// The paper's t_d, a tenth of the arena's diagonal (Fig. 2).
pub const PAPER_T_D: f64 = 0.1;

/// The t_d graph learning runs with by default, as a fraction of the diagonal: half the
/// paper's, which gave the best link test and navigation of 0.03, 0.05, 0.07 and 0.1
/// (the README's t_d table).
pub const LOOP_T_D: f64 = 0.05;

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

/// Nodes by the rule that took their snapshot (`vg_graph::SnapshotRule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RuleCounts {
    /// The paper's rule, decided by the threshold: no node's view within it.
    pub all_far: usize,
    /// The paper's rule, decided by the learned classifier: every node within the
    /// threshold found far by it.
    pub learned_far: usize,
    /// Re-anchoring (an addition to the paper): the last node out of view, none linked
    /// to it in view.
    pub reanchor: usize,
}

impl RuleCounts {
    fn add(&mut self, rule: SnapshotRule) {
        match rule {
            SnapshotRule::AllFar => self.all_far += 1,
            SnapshotRule::LearnedFar => self.learned_far += 1,
            SnapshotRule::Reanchor => self.reanchor += 1,
        }
    }
}

/// Why the snapshots were taken: over the whole exploration, and in its last third (the
/// paper's Fig. 6 asks that few nodes come then).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Snapshots {
    /// Over the whole exploration.
    #[serde(flatten)]
    pub all: RuleCounts,
    /// Those taken after two thirds of `duration_s`.
    pub last_third: RuleCounts,
}

/// As `vg explore`'s line and `vg run`'s table say it: `120 all far, 30 learned far, 9
/// re-anchoring; in the last third 7 / 4 / 2`.
impl std::fmt::Display for Snapshots {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (all, late) = (&self.all, &self.last_third);
        write!(
            f,
            "{} all far, {} learned far, {} re-anchoring; in the last third {} / {} / {}",
            all.all_far,
            all.learned_far,
            all.reanchor,
            late.all_far,
            late.learned_far,
            late.reanchor
        )
    }
}

impl Snapshots {
    /// Counts `graph`'s nodes by their rule (nodes with none are left out), those taken
    /// after 2/3 of `duration_s` also apart.
    pub fn of(graph: &ViewGraph, duration_s: f64) -> Snapshots {
        let mut s = Snapshots::default();
        for n in graph.nodes() {
            let Some(rule) = graph.rule(n.id) else {
                continue;
            };
            s.all.add(rule);
            if n.t_s > duration_s * 2.0 / 3.0 {
                s.last_third.add(rule);
            }
        }
        s
    }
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

    /// Carries the robot off to `pose`, as a hand would (`sim/control`'s teleport): the
    /// pipeline is not told, so homing keeps its goal and unwarping its filter.
    pub fn carry(&mut self, pose: Pose) -> Result<()> {
        self.driver
            .sim_mut()
            .teleport(pose)
            .map_err(|e| anyhow::anyhow!("{e}"))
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
    run_trial_with(robot, machine, id, trial, |_, _, _| Ok(()))
}

/// [`run_trial`], calling `after(robot, machine, frame)` after each frame but the last:
/// evaluation code that watches the trial or acts on the world (a kidnapping).
pub fn run_trial_with(
    robot: &mut Robot,
    machine: &mut Machine,
    id: u64,
    trial: Trial,
    mut after: impl FnMut(&mut Robot, &Machine, u64) -> Result<()>,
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
        after(robot, machine, frames)?;
    }
}

/// How far `pose` is from `xy`, m.
pub fn off_by(pose: Pose, xy: [f64; 2]) -> f64 {
    (pose.x_m - xy[0]).hypot(pose.y_m - xy[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `vg explore`'s line and `vg run`'s table say the six counts alike, in this order.
    #[test]
    fn snapshots_read_whole_run_then_last_third_in_rule_order() {
        let s = Snapshots {
            all: RuleCounts {
                all_far: 120,
                learned_far: 30,
                reanchor: 9,
            },
            last_third: RuleCounts {
                all_far: 7,
                learned_far: 4,
                reanchor: 2,
            },
        };
        assert_eq!(
            s.to_string(),
            "120 all far, 30 learned far, 9 re-anchoring; in the last third 7 / 4 / 2"
        );
    }
}
