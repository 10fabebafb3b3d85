//! The graph learner's step function: one call per frame, the current ring, the home
//! vector computed for it and the sensors in; a wheel command, a homing goal and graph
//! events out. The `vg-graph` process and the in-process harness (`vg explore`) run
//! exactly this.
//!
//! Behaviour, after the paper: route learning (a snapshot when the classifier finds
//! every node far, linked to the last one); link verification (home to a node the
//! classifier finds close and not yet linked to the last one; a link on success, a
//! non-link and a new component on failure); emergency behaviours (back off and turn
//! away on bumper or IR contact; no snapshots while an obstacle is near); and the
//! exploration rules of [`Strategy`].

use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_interfaces::messages::{IR_BEARINGS_DEG, IR_SENSORS};
use vg_vision::homing::{HomingGrid, PreparedSnapshot, WarpModel};
use vg_vision::view::aligned_distance;

use crate::graph::{EdgeKind, GraphError, ViewGraph};
use crate::strategy::Strategy;

/// How the learner is tuned.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerConfig {
    /// Aligned view distance below which two views are "close" (the classifier).
    pub close: f32,
    /// Aligned distance to the target below which homing has arrived.
    pub arrive: f32,
    /// Cruising speed, m/s.
    pub cruise_mps: f64,
    /// Wheel base, m.
    pub wheel_base_m: f64,
    /// Turning rate on the spot, rad/s.
    pub turn_rad_s: f64,
    /// No snapshots while any IR reading is at or above this.
    pub ir_near: u16,
    /// Back off and turn away at or above this (or on any bumper).
    pub ir_escape: u16,
    /// Seconds of backing off.
    pub backup_s: f64,
    /// Give up homing to a node after this long, s.
    pub home_timeout_s: f64,
    /// Take a snapshot after this much travel since the last node whatever the views
    /// say, m (odometry): keeps links inside the homing catchment where views change
    /// slowly.
    pub max_spacing_m: f64,
    /// Verify only nodes whose view distance is below this fraction of `close`.
    pub verify_fraction: f32,
    /// Take a snapshot once the view is this fraction of `close` away from the last node.
    pub route_fraction: f32,
    /// The exploration rules.
    pub strategy: Strategy,
    /// Seed of every random choice.
    pub seed: u64,
}

impl LearnerConfig {
    /// A configuration with the given classifier threshold and strategy, the rest at
    /// values suited to a Khepera in a 1 m arena.
    pub fn new(close: f32, strategy: Strategy, seed: u64) -> LearnerConfig {
        LearnerConfig {
            close,
            arrive: 0.45 * close,
            cruise_mps: 0.05,
            wheel_base_m: 0.053,
            turn_rad_s: 1.2,
            ir_near: 60,
            ir_escape: 250,
            backup_s: 0.6,
            home_timeout_s: 40.0,
            max_spacing_m: f64::INFINITY,
            verify_fraction: 0.7,
            route_fraction: 0.75,
            strategy,
            seed,
        }
    }
}

/// Frames an exploration of `duration_s` at `rate_hz` takes: frames 0…N−1, at times
/// k / rate, are the ones before `duration_s`. The harness and the graph process both
/// stop exploring there.
pub fn exploration_frames(duration_s: f64, rate_hz: f64) -> u64 {
    if duration_s.is_finite() {
        (duration_s * rate_hz - 1e-6).ceil().max(0.0) as u64
    } else {
        u64::MAX
    }
}

/// The home vector computed for this frame's ring, as the learner needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VectorIn {
    /// The goal it points to.
    pub goal_id: u64,
    /// Home direction, robot frame, rad.
    pub direction_rad: f64,
    /// Whether homing judged the goal reached.
    pub arrived: bool,
}

/// One frame's input.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    /// Time, s.
    pub t_s: f64,
    /// The current ring view.
    pub ring: &'a [f32],
    /// The home vector for this ring (`None`: inactive).
    pub vector: Option<VectorIn>,
    /// Bumper bits.
    pub bumpers: u8,
    /// IR proximity readings.
    pub ir: [u16; IR_SENSORS],
    /// Distance travelled since start (mean of the two wheels' odometry), m.
    pub odometry_m: f64,
    /// Heading change since start from the wheels' odometry ((right − left) / base), rad.
    pub odometry_heading_rad: f64,
    /// Ground-truth pose, recorded in new nodes for evaluation only.
    pub pose: Option<[f64; 3]>,
}

/// A homing goal command.
#[derive(Debug, Clone, PartialEq)]
pub enum GoalOut {
    /// Home to node `id`, whose snapshot this is.
    Home {
        /// Node id.
        id: u64,
        /// Its snapshot.
        snapshot: Vec<f32>,
    },
    /// Stop homing.
    Cancel,
}

/// A change of the graph, for `graph/event`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A node was added.
    NodeAdded(u64),
    /// A link was added.
    LinkAdded(u64, u64),
    /// A non-link was recorded.
    NonLink(u64, u64),
    /// A node started a new component.
    NewComponent(u64),
}

/// One frame's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// Left wheel, m/s.
    pub left_mps: f64,
    /// Right wheel, m/s.
    pub right_mps: f64,
    /// A goal to send homing, if it changes.
    pub goal: Option<GoalOut>,
    /// What changed in the graph.
    pub events: Vec<Event>,
}

/// Why homing to a node.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Purpose {
    /// Link verification from `from` (None: lost).
    Verify { from: Option<u64> },
    /// Moving on to a less explored node (limited connectivity).
    Travel,
}

#[derive(Debug, Clone, PartialEq)]
enum Mode {
    Straight,
    Turn {
        remaining: f64,
        then: Box<Mode>,
    },
    Backup {
        until_s: f64,
        then: Box<Mode>,
    },
    Home {
        target: u64,
        purpose: Purpose,
        started_s: f64,
    },
}

/// Steering towards a home direction: turn on the spot when it is behind, otherwise
/// drive with a turn rate proportional to the bearing. A turn on the spot keeps its
/// direction until the goal is in front: a goal straight behind would otherwise flip
/// between ±π and the robot would rock on the spot for ever.
#[derive(Debug, Clone, PartialEq)]
pub struct Navigator {
    /// Cruising speed, m/s.
    pub cruise_mps: f64,
    /// Wheel base, m.
    pub wheel_base_m: f64,
    /// Largest turn rate, rad/s.
    pub turn_rad_s: f64,
    /// The sign of the turn on the spot under way (0: none).
    committed: f64,
    /// Recent home directions in the odometry frame (unit vectors).
    recent: std::collections::VecDeque<(f64, f64)>,
}

/// Frames of home directions the navigator averages.
const SMOOTHING: usize = 5;

impl Navigator {
    /// A navigator with these parameters.
    pub fn new(cruise_mps: f64, wheel_base_m: f64, turn_rad_s: f64) -> Navigator {
        Navigator {
            cruise_mps,
            wheel_base_m,
            turn_rad_s,
            committed: 0.0,
            recent: std::collections::VecDeque::new(),
        }
    }

    /// Forgets past directions (a new goal).
    pub fn reset(&mut self) {
        self.recent.clear();
        self.committed = 0.0;
    }

    /// Wheel speeds for home direction `beta` (robot frame), averaged with the last
    /// few frames' directions: each is kept in the odometry frame (`heading_rad` is the
    /// robot's odometric heading), so turning does not blur them.
    pub fn steer_smoothed(&mut self, beta: f64, heading_rad: f64) -> (f64, f64) {
        let world = beta + heading_rad;
        self.recent.push_back((world.cos(), world.sin()));
        while self.recent.len() > SMOOTHING {
            self.recent.pop_front();
        }
        let (x, y) = self
            .recent
            .iter()
            .fold((0.0, 0.0), |(x, y), (a, b)| (x + a, y + b));
        self.steer(y.atan2(x) - heading_rad)
    }

    /// Wheel speeds (left, right) for home direction `beta` (robot frame, rad).
    pub fn steer(&mut self, beta: f64) -> (f64, f64) {
        let beta = vg_vision::wrap_pi(beta);
        let behind = beta.abs() > PI / 3.0;
        if !behind {
            self.committed = 0.0;
        } else if self.committed == 0.0 {
            self.committed = if beta >= 0.0 { 1.0 } else { -1.0 };
        }
        let (v, w) = if behind {
            (0.0, self.committed * self.turn_rad_s)
        } else {
            (
                self.cruise_mps * beta.cos(),
                (2.0 * beta).clamp(-self.turn_rad_s, self.turn_rad_s),
            )
        };
        let half = 0.5 * self.wheel_base_m * w;
        (v - half, v + half)
    }
}

/// The learner.
#[derive(Debug, Clone)]
pub struct Learner {
    config: LearnerConfig,
    graph: ViewGraph,
    rng: ChaCha8Rng,
    mode: Mode,
    last: Option<u64>,
    /// The direction explored from `last`, in its snapshot's frame.
    heading_from_last: f64,
    /// Directions known to fail, per node, in the node's frame.
    blocked: BTreeMap<u64, Vec<f64>>,
    prev_ring: Option<Vec<f32>>,
    prev_t: Option<f64>,
    grid: HomingGrid,
    /// Path travelled (sum of odometry steps) since the last node was left, m.
    path_since_last: f64,
    /// Odometry of the current frame, m.
    odometry_now: f64,
    nav: Navigator,
    /// The node the robot last left, and how many travels it made in a row.
    travelled_from: Option<u64>,
    travels_in_row: u32,
}

impl Learner {
    /// A learner starting from `graph` (empty, or resumed).
    pub fn new(config: LearnerConfig, graph: ViewGraph) -> Learner {
        let grid = HomingGrid::for_ring(graph.ring_len());
        let nav = Navigator::new(config.cruise_mps, config.wheel_base_m, config.turn_rad_s);
        Learner {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            graph,
            mode: Mode::Straight,
            last: None,
            heading_from_last: 0.0,
            blocked: BTreeMap::new(),
            prev_ring: None,
            prev_t: None,
            grid,
            path_since_last: 0.0,
            odometry_now: 0.0,
            nav,
            travelled_from: None,
            travels_in_row: 0,
        }
    }

    /// The graph as it stands.
    pub fn graph(&self) -> &ViewGraph {
        &self.graph
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// What the learner is doing, in a word (for logs and diagnostics).
    pub fn mode_name(&self) -> &'static str {
        match &self.mode {
            Mode::Straight => "explore",
            Mode::Turn { .. } => "turn",
            Mode::Backup { .. } => "escape",
            Mode::Home {
                purpose: Purpose::Verify { .. },
                ..
            } => "verify",
            Mode::Home {
                purpose: Purpose::Travel,
                ..
            } => "travel",
        }
    }

    /// The step function.
    pub fn step(&mut self, input: &Input<'_>) -> Result<Output, GraphError> {
        let dt = self.prev_t.map_or(0.0, |p| (input.t_s - p).max(0.0));
        let change_rate = match (&self.prev_ring, dt > 0.0) {
            (Some(prev), true) => f64::from(aligned_distance(prev, input.ring)?.0) / dt,
            _ => 0.0,
        };
        self.prev_t = Some(input.t_s);
        self.prev_ring = Some(input.ring.to_vec());
        self.path_since_last += (input.odometry_m - self.odometry_now).abs();
        self.odometry_now = input.odometry_m;
        let mut out = Output {
            left_mps: 0.0,
            right_mps: 0.0,
            goal: None,
            events: Vec::new(),
        };

        // Emergency: contact or an obstacle very near: back off, turn away, go on.
        let ir_max = input.ir.iter().copied().max().unwrap_or(0);
        let contact = input.bumpers != 0 || ir_max >= self.config.ir_escape;
        if contact && !matches!(self.mode, Mode::Backup { .. } | Mode::Turn { .. }) {
            let away = escape_turn(input, self.config.ir_escape);
            let resume = match &self.mode {
                Mode::Home { .. } => self.mode.clone(),
                _ => {
                    if self.config.strategy.nonlinks
                        && let Some(last) = self.last
                    {
                        self.blocked
                            .entry(last)
                            .or_default()
                            .push(self.heading_from_last);
                    }
                    Mode::Straight
                }
            };
            let turn = Mode::Turn {
                remaining: away,
                then: Box::new(resume),
            };
            self.mode = if rear_clear(input, self.config.ir_escape) {
                Mode::Backup {
                    until_s: input.t_s + self.config.backup_s,
                    then: Box::new(turn),
                }
            } else {
                turn
            };
        }

        let mode = std::mem::replace(&mut self.mode, Mode::Straight);
        self.mode = match mode {
            Mode::Backup { until_s, then } => {
                out.left_mps = -self.config.cruise_mps;
                out.right_mps = -self.config.cruise_mps;
                if input.t_s >= until_s {
                    *then
                } else {
                    Mode::Backup { until_s, then }
                }
            }
            Mode::Turn { remaining, then } => {
                let step = self.config.turn_rad_s * dt;
                if remaining.abs() <= step || dt == 0.0 && remaining.abs() < 1e-9 {
                    *then
                } else {
                    let w = self.config.turn_rad_s * remaining.signum();
                    let half = 0.5 * self.config.wheel_base_m * w;
                    out.left_mps = -half;
                    out.right_mps = half;
                    Mode::Turn {
                        remaining: remaining - step * remaining.signum(),
                        then,
                    }
                }
            }
            Mode::Straight => self.straight(input, ir_max, change_rate, dt, &mut out)?,
            Mode::Home {
                target,
                purpose,
                started_s,
            } => self.home(input, target, purpose, started_s, &mut out)?,
        };
        Ok(out)
    }

    fn straight(
        &mut self,
        input: &Input<'_>,
        ir_max: u16,
        change_rate: f64,
        dt: f64,
        out: &mut Output,
    ) -> Result<Mode, GraphError> {
        out.left_mps = self.config.cruise_mps;
        out.right_mps = self.config.cruise_mps;
        if ir_max >= self.config.ir_near {
            return Ok(Mode::Straight);
        }
        let close = self.graph.index().within(input.ring, self.config.close)?;
        let travelled = self.path_since_last;
        // Route learning: every node is far, or the way back to the last node is
        // getting long (in path or in view change) for homing to be sure of it.
        let drifted = match self.last.and_then(|l| self.graph.node(l)) {
            Some(last) => {
                travelled > self.config.max_spacing_m
                    || aligned_distance(input.ring, &last.ring)?.0
                        > self.config.route_fraction * self.config.close
            }
            None => false,
        };
        if close.is_empty() || drifted {
            // Route learning: every node is far.
            let id = self.graph.add_node(input.ring, input.t_s, input.pose)?;
            out.events.push(Event::NodeAdded(id));
            match self.last {
                Some(last) => {
                    self.graph.add_edge(last, id, EdgeKind::Link)?;
                    out.events.push(Event::LinkAdded(last, id));
                }
                None => out.events.push(Event::NewComponent(id)),
            }
            self.last = Some(id);
            return self.leave_node(id, input.ring, out);
        }
        // Link verification: a close node not yet linked to the last one.
        // Verify from near the last node only: the link learnt is last–target, and the
        // way homing takes from here must be the way from there.
        let verify_below = self.config.verify_fraction * self.config.close;
        let near_last = self.last.is_none() || travelled < 0.5 * self.config.max_spacing_m;
        if let Some(m) = close
            .iter()
            .filter(|m| near_last && m.distance < verify_below)
            .find(|m| {
                let n = m.index as u64;
                match self.last {
                    Some(last) => {
                        n != last
                            && !self.graph.has(last, n, EdgeKind::Link)
                            && !self.graph.has(last, n, EdgeKind::NonLink)
                    }
                    None => true,
                }
            })
        {
            let target = m.index as u64;
            return Ok(self.start_homing(
                target,
                Purpose::Verify { from: self.last },
                input.t_s,
                out,
            ));
        }
        // Kinesis: turn more often where the view changes fast.
        let p = self.config.strategy.turn_rate(change_rate) * dt;
        if p > 0.0 && self.rng.random::<f64>() < p {
            let turn = self.rng.random_range(-PI..PI);
            self.heading_from_last = vg_vision::wrap_pi(self.heading_from_last + turn);
            return Ok(Mode::Turn {
                remaining: turn,
                then: Box::new(Mode::Straight),
            });
        }
        Ok(Mode::Straight)
    }

    fn start_homing(&mut self, target: u64, purpose: Purpose, t_s: f64, out: &mut Output) -> Mode {
        self.nav.reset();
        if let Some(node) = self.graph.node(target) {
            out.goal = Some(GoalOut::Home {
                id: target,
                snapshot: node.ring.clone(),
            });
        }
        Mode::Home {
            target,
            purpose,
            started_s: t_s,
        }
    }

    fn home(
        &mut self,
        input: &Input<'_>,
        target: u64,
        purpose: Purpose,
        started_s: f64,
        out: &mut Output,
    ) -> Result<Mode, GraphError> {
        let Some(node) = self.graph.node(target) else {
            out.goal = Some(GoalOut::Cancel);
            return Ok(Mode::Straight);
        };
        let vector = input.vector.filter(|v| v.goal_id == target);
        if arrived(input.ring, &node.ring, vector, self.config.arrive)? {
            out.goal = Some(GoalOut::Cancel);
            if let Purpose::Verify { from: Some(from) } = purpose
                && from != target
                && self.graph.add_edge(from, target, EdgeKind::Link)?
            {
                out.events.push(Event::LinkAdded(from, target));
            }
            self.last = Some(target);
            return self.leave_node(target, input.ring, out);
        }
        if input.t_s - started_s > self.config.home_timeout_s {
            out.goal = Some(GoalOut::Cancel);
            if let Purpose::Verify { from: Some(from) } = purpose
                && from != target
                && self.graph.add_edge(from, target, EdgeKind::NonLink)?
            {
                out.events.push(Event::NonLink(from, target));
            }
            // Lost: the next snapshot starts a new component.
            self.last = None;
            let turn = self.rng.random_range(-PI..PI);
            return Ok(Mode::Turn {
                remaining: turn,
                then: Box::new(Mode::Straight),
            });
        }
        if let Some(v) = vector {
            (out.left_mps, out.right_mps) = self
                .nav
                .steer_smoothed(v.direction_rad, input.odometry_heading_rad);
        }
        Ok(Mode::Home {
            target,
            purpose,
            started_s,
        })
    }

    /// At node `id` (just taken or just reached): pick the next direction by the
    /// strategy, or move on to a less explored neighbour.
    fn leave_node(&mut self, id: u64, ring: &[f32], out: &mut Output) -> Result<Mode, GraphError> {
        self.path_since_last = 0.0;
        let node_ring = self
            .graph
            .node(id)
            .map(|n| n.ring.clone())
            .unwrap_or_default();
        // The robot's frame against the node's: node ≈ rotate(current, shift).
        let shift =
            f64::from(aligned_distance(&node_ring, ring)?.1 as u32) * TAU / ring.len() as f64;
        let links = self.graph.linked(id);
        let strategy = self.config.strategy.clone();
        // Limited connectivity: a node with enough links is done; move on to the
        // neighbour with the fewest, never straight back, and explore after two moves.
        let came_from = self.travelled_from.replace(id);
        if let Some(max) = strategy.max_links
            && links.len() >= max
            && self.travels_in_row < 2
            && let Some(&next) = links
                .iter()
                .filter(|&&n| Some(n) != came_from)
                .min_by_key(|&&n| (self.graph.linked(n).len(), n))
        {
            self.travels_in_row += 1;
            return Ok(self.start_homing(next, Purpose::Travel, self.prev_t.unwrap_or(0.0), out));
        }
        self.travels_in_row = 0;
        let link_bearings = if strategy.open_angle && links.len() >= 2 {
            let mut b = Vec::new();
            for n in &links {
                if let Some(node) = self.graph.node(*n) {
                    let prepared = PreparedSnapshot::new(&node.ring, &self.grid, WarpModel::Exact)
                        .map_err(|e| GraphError::Inconsistent(e.to_string()))?;
                    let est = prepared
                        .search(ring)
                        .map_err(|e| GraphError::Inconsistent(e.to_string()))?;
                    b.push(est.home_direction_rad());
                }
            }
            b
        } else {
            Vec::new()
        };
        let blocked: Vec<f64> = self
            .blocked
            .get(&id)
            .map(|v| v.iter().map(|d| vg_vision::wrap_pi(d + shift)).collect())
            .unwrap_or_default();
        let turn = strategy.next_turn(&link_bearings, &blocked, &mut self.rng);
        self.heading_from_last = vg_vision::wrap_pi(turn - shift);
        Ok(Mode::Turn {
            remaining: turn,
            then: Box::new(Mode::Straight),
        })
    }
}

/// Arrival at a node: the view is close to its snapshot and homing judges it reached,
/// or the view is very close alone. Homing's judgement by itself is not enough: far from
/// the goal, where the views no longer match, the best warp can be "no displacement".
fn arrived(
    ring: &[f32],
    target: &[f32],
    vector: Option<VectorIn>,
    arrive: f32,
) -> Result<bool, GraphError> {
    let d = aligned_distance(ring, target)?.0;
    Ok(d < 0.5 * arrive || (d < arrive && vector.is_some_and(|v| v.arrived)))
}

/// Whether nothing is close behind (the two rear IR sensors and the rear bumpers).
fn rear_clear(input: &Input<'_>, ir_escape: u16) -> bool {
    input.ir[6] < ir_escape / 2 && input.ir[7] < ir_escape / 2 && input.bumpers & 0b0111_0000 == 0
}

/// The turn (rad) towards free space after a contact: towards the sensor direction that
/// sees least, straight back included when the rear is clear; ties go to the direction
/// farthest from the obstacle.
fn escape_turn(input: &Input<'_>, ir_escape: u16) -> f64 {
    let obstacle = obstacle_bearing(input);
    let mut candidates: Vec<(u16, f64)> = input
        .ir
        .iter()
        .zip(IR_BEARINGS_DEG)
        .map(|(&v, deg)| (v, deg.to_radians()))
        .collect();
    if rear_clear(input, ir_escape) {
        candidates.push((input.ir[6].max(input.ir[7]), PI));
    }
    candidates
        .into_iter()
        .min_by(|a, b| {
            a.0.cmp(&b.0).then(
                crate::angle_between(b.1, obstacle).total_cmp(&crate::angle_between(a.1, obstacle)),
            )
        })
        .map_or(PI, |c| c.1)
}

/// The bearing (robot frame) of what the IR sensors see, weighted by their readings;
/// straight ahead when only the bumpers know.
fn obstacle_bearing(input: &Input<'_>) -> f64 {
    let (mut x, mut y) = (0.0, 0.0);
    for (v, deg) in input.ir.iter().zip(IR_BEARINGS_DEG) {
        let w = f64::from(*v);
        x += w * deg.to_radians().cos();
        y += w * deg.to_radians().sin();
    }
    if x == 0.0 && y == 0.0 {
        for k in 0..8 {
            if input.bumpers & (1 << k) != 0 {
                let a = k as f64 * PI / 4.0;
                x += a.cos();
                y += a.sin();
            }
        }
    }
    if x == 0.0 && y == 0.0 {
        0.0
    } else {
        y.atan2(x)
    }
}

/// Homing to one node as a step function, with the engineering the plain loop lacks:
/// escape from obstacles on the way, and arrival judged by both the homing process's
/// flag and the view distance to the target. Used by the link test and navigation.
#[derive(Debug, Clone)]
pub struct HomeRun {
    target: u64,
    target_ring: Vec<f32>,
    config: LearnerConfig,
    backup_until: Option<f64>,
    turn_left: f64,
    prev_t: Option<f64>,
    nav: Navigator,
}

/// Where a [`HomeRun`] stands after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HomeState {
    /// Still on the way; drive these wheel speeds (left, right).
    Driving(f64, f64),
    /// Judged arrived.
    Arrived,
}

impl HomeRun {
    /// Homing to node `target` with snapshot `target_ring`.
    pub fn new(target: u64, target_ring: &[f32], config: LearnerConfig) -> HomeRun {
        HomeRun {
            target,
            target_ring: target_ring.to_vec(),
            nav: Navigator::new(config.cruise_mps, config.wheel_base_m, config.turn_rad_s),
            config,
            backup_until: None,
            turn_left: 0.0,
            prev_t: None,
        }
    }

    /// The target node.
    pub fn target(&self) -> u64 {
        self.target
    }

    /// One frame.
    pub fn step(&mut self, input: &Input<'_>) -> Result<HomeState, GraphError> {
        let dt = self.prev_t.map_or(0.0, |p| (input.t_s - p).max(0.0));
        self.prev_t = Some(input.t_s);
        if let Some(until) = self.backup_until {
            if input.t_s < until {
                return Ok(HomeState::Driving(
                    -self.config.cruise_mps,
                    -self.config.cruise_mps,
                ));
            }
            self.backup_until = None;
        }
        if self.turn_left.abs() > 1e-9 {
            let step = (self.config.turn_rad_s * dt).min(self.turn_left.abs());
            let w = self.config.turn_rad_s * self.turn_left.signum();
            self.turn_left -= step * self.turn_left.signum();
            let half = 0.5 * self.config.wheel_base_m * w;
            return Ok(HomeState::Driving(-half, half));
        }
        let ir_max = input.ir.iter().copied().max().unwrap_or(0);
        if input.bumpers != 0 || ir_max >= self.config.ir_escape {
            // Back off if the way back is clear, turn towards free space, and home on
            // from there.
            self.turn_left = escape_turn(input, self.config.ir_escape);
            if rear_clear(input, self.config.ir_escape) {
                self.backup_until = Some(input.t_s + self.config.backup_s);
                return Ok(HomeState::Driving(
                    -self.config.cruise_mps,
                    -self.config.cruise_mps,
                ));
            }
            return Ok(HomeState::Driving(0.0, 0.0));
        }
        let vector = input.vector.filter(|v| v.goal_id == self.target);
        if arrived(input.ring, &self.target_ring, vector, self.config.arrive)? {
            return Ok(HomeState::Arrived);
        }
        Ok(match vector {
            Some(v) => {
                let (l, r) = self
                    .nav
                    .steer_smoothed(v.direction_rad, input.odometry_heading_rad);
                HomeState::Driving(l, r)
            }
            None => HomeState::Driving(0.0, 0.0),
        })
    }
}
