//! The graph learner's step function: one call per frame, the current ring, the home
//! vector computed for it and the sensors in; a wheel command, a homing goal and graph
//! events out. The `vg-graph` process and the in-process harness (`vg explore`) run
//! exactly this.
//!
//! Behaviour, after the paper: route learning (a snapshot when the classifier finds
//! every node far, linked to the last one); link verification (home to a node the
//! classifier finds close and not yet linked to the last one; a link on success; on
//! failure the robot is lost and its next snapshot starts a new component, a non-link
//! recorded under the `nonlinks` rule); homing to an already-linked node that lies
//! ahead; emergency behaviours (back off and turn away on contact ahead or at the
//! sides; no snapshots while an obstacle is near); and the exploration rules of
//! [`Strategy`]. Two additions, each for a failure measured without it (see
//! `docs/graph-learning.md`): while lost, the robot re-localises by homing to a node
//! found close; and when the last node drops out of view, a node linked to it in view
//! becomes the last one, or, with none, the route goes on with a snapshot, so that no
//! link is learnt from a node left far behind.
//!
//! [`HomeRun`], the homing run of the link test and of navigation, goes round an
//! obstacle met on the way ([`Follow`]: follow its edge until the way home is open).

use std::collections::{BTreeMap, BTreeSet};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_interfaces::messages::{IR_BEARINGS_DEG, IR_SENSORS, WHEEL_BASE_M};
use vg_vision::classifier::{Learned, features};
use vg_vision::homing::{HomingGrid, WarpModel};
use vg_vision::view::aligned_distance;

use crate::calibration::Calibration;

use crate::graph::{EdgeKind, GraphError, SnapshotRule, ViewGraph};
use crate::strategy::Strategy;

/// How the learner is tuned.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerConfig {
    /// Aligned view distance below which two views are "close" (the paper's threshold
    /// classifier).
    pub close: f32,
    /// The learned classifier: where present, a node the threshold finds close counts as
    /// close (for the snapshot rule and as a homing target) only if this confirms it.
    pub learned: Option<Learned>,
    /// Aligned distance to the target below which homing has arrived.
    pub arrive: f32,
    /// The classifier's spatial scale t_d as a distance, m: "close" means nearer than
    /// this. It sets the homing time budget (never a true pose).
    pub t_d_m: f64,
    /// Cruising speed, m/s.
    pub cruise_mps: f64,
    /// Wheel base, m.
    pub wheel_base_m: f64,
    /// Turning rate on the spot, rad/s.
    pub turn_rad_s: f64,
    /// Wheel speed of place recognition's moves and turns, m/s: faster than cruising,
    /// as a turn weighs no view and a move only watches for a snapshot's arrival
    /// distance (at 10 Hz, a view every 1.5 cm). Three times the cruise speed by
    /// default (docs/navigation.md says what that was measured against).
    pub localise_mps: f64,
    /// No snapshots while any IR reading is at or above this.
    pub ir_near: u16,
    /// Back off and turn away at or above this (or on any bumper).
    pub ir_escape: u16,
    /// Seconds of backing off.
    pub backup_s: f64,
    /// With `open-angle`, a node whose largest open angle between links is below this
    /// counts as fully explored (the paper's limited connectivity), rad.
    pub min_open_angle_rad: f64,
    /// An already-linked node found close lies "in the next exploration direction" when
    /// its home direction is within this of straight ahead, rad.
    pub ahead_rad: f64,
    /// The exploration rules.
    pub strategy: Strategy,
    /// Seed of every random choice.
    pub seed: u64,
}

impl LearnerConfig {
    /// A configuration with the given classifier threshold, its spatial scale `t_d_m`
    /// and strategy, the rest at values suited to a Khepera in a 1 m arena.
    pub fn new(close: f32, t_d_m: f64, strategy: Strategy, seed: u64) -> LearnerConfig {
        LearnerConfig {
            close,
            learned: None,
            arrive: 0.45 * close,
            t_d_m,
            cruise_mps: 0.05,
            wheel_base_m: WHEEL_BASE_M,
            turn_rad_s: 1.2,
            localise_mps: 0.15,
            ir_near: 60,
            ir_escape: 250,
            backup_s: 0.6,
            min_open_angle_rad: 100f64.to_radians(),
            ahead_rad: 45f64.to_radians(),
            strategy,
            seed,
        }
    }

    /// A configuration whose classifier the calibration drive will train
    /// ([`LearnerConfig::calibrated`] once it has): t_d and the robot's settings, no
    /// threshold yet.
    pub fn uncalibrated(t_d_m: f64, strategy: Strategy, seed: u64) -> LearnerConfig {
        LearnerConfig::new(0.0, t_d_m, strategy, seed)
    }

    /// A configuration running `calibration`'s classifiers (the learned one confirming
    /// what the threshold finds close, where it has one), the rest as
    /// [`LearnerConfig::new`].
    pub fn from_calibration(
        calibration: &Calibration,
        strategy: Strategy,
        seed: u64,
    ) -> LearnerConfig {
        LearnerConfig::new(calibration.threshold, calibration.t_d_m, strategy, seed)
            .calibrated(calibration)
    }

    /// This configuration with `calibration`'s classifiers and t_d (the arrival
    /// threshold follows the close threshold as in [`LearnerConfig::new`]).
    pub fn calibrated(mut self, calibration: &Calibration) -> LearnerConfig {
        self.close = calibration.threshold;
        self.arrive = 0.45 * calibration.threshold;
        self.learned = calibration.learned.clone();
        self.t_d_m = calibration.t_d_m;
        self
    }

    /// Which classifiers decide "close", in a word (for reports): `threshold`, or
    /// `threshold+learned` (the learned one confirms what the threshold finds close).
    pub fn classifier_name(&self) -> &'static str {
        if self.learned.is_some() {
            "threshold+learned"
        } else {
            "threshold"
        }
    }

    /// Time allowed for one homing run, s: three times the time to drive t_d straight,
    /// plus 10 s for turning and escapes. Computed from the classifier's scale alone:
    /// no pose goes into it.
    pub fn home_budget_s(&self) -> f64 {
        3.0 * self.t_d_m / self.cruise_mps + 10.0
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

/// One frame's input: what the robot senses, and nothing else. The true pose of a
/// simulation is not here: evaluation code stores it with a new node through
/// [`Learner::record_pose`], and no control decision can read it.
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
}

/// A homing goal command.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
enum Purpose {
    /// Link verification from the last node `from`.
    Verify { from: u64 },
    /// Moving on to a less explored node (limited connectivity), or to an already
    /// linked node that lies ahead.
    Travel,
    /// Lost: homing to a node found close to know where the robot is again (no link).
    Relocalise,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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

/// Whether `model` finds the view `ring` close to the snapshot `node_ring`.
pub fn learned_close(
    model: &Learned,
    node_ring: &[f32],
    ring: &[f32],
    grid: &HomingGrid,
) -> Result<bool, GraphError> {
    let f = features(node_ring, ring, grid)?;
    Ok(model.close(&f))
}

/// Seconds for which the learned classifier's answer about a node is reused.
pub const RECHECK_S: f64 = 1.0;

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

/// What a learner holds beyond its configuration and its graph: all it needs to go on
/// after a restart exactly as it would have (the graph itself comes back from
/// graph.bin and the journal). `vg-graph --state` keeps it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearnerState {
    rng_word_pos: u128,
    walk: Walk,
    nav_committed: f64,
    nav_recent: Vec<(f64, f64)>,
}

/// The learner's own state from frame to frame (beside its random stream and the
/// steering's memory, which live in their own types).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Walk {
    mode: Mode,
    last: Option<u64>,
    /// The direction explored from `last`, in its snapshot's frame.
    heading_from_last: f64,
    /// Directions known to fail, per node, in the node's frame.
    blocked: BTreeMap<u64, Vec<f64>>,
    prev_ring: Option<Vec<f32>>,
    prev_t: Option<f64>,
    /// Already-linked nodes whose direction was checked since the last node was left.
    ahead_checked: BTreeSet<u64>,
    /// Lost: nodes re-localising on failed since.
    relocalise_failed: BTreeSet<u64>,
    /// The learned classifier's last answer per node (time asked, close), reused for
    /// [`RECHECK_S`].
    asked: BTreeMap<u64, (f64, bool)>,
    /// The node the robot last left, and how many travels it made in a row.
    travelled_from: Option<u64>,
    travels_in_row: u32,
}

/// The learner.
#[derive(Debug, Clone)]
pub struct Learner {
    config: LearnerConfig,
    graph: ViewGraph,
    rng: ChaCha8Rng,
    walk: Walk,
    grid: HomingGrid,
    nav: Navigator,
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
            walk: Walk {
                mode: Mode::Straight,
                last: None,
                heading_from_last: 0.0,
                blocked: BTreeMap::new(),
                prev_ring: None,
                prev_t: None,
                ahead_checked: BTreeSet::new(),
                relocalise_failed: BTreeSet::new(),
                asked: BTreeMap::new(),
                travelled_from: None,
                travels_in_row: 0,
            },
            grid,
            nav,
        }
    }

    /// The learner's state beyond its configuration and graph (see [`LearnerState`]).
    pub fn state(&self) -> LearnerState {
        LearnerState {
            rng_word_pos: self.rng.get_word_pos(),
            walk: self.walk.clone(),
            nav_committed: self.nav.committed,
            nav_recent: self.nav.recent.iter().copied().collect(),
        }
    }

    /// Goes on from `state`, saved by a learner of the same configuration on the same
    /// graph (the random stream is the configuration's seed at the saved position).
    pub fn restore(&mut self, state: LearnerState) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        rng.set_word_pos(state.rng_word_pos);
        self.rng = rng;
        self.walk = state.walk;
        self.nav.committed = state.nav_committed;
        self.nav.recent = state.nav_recent.into_iter().collect();
    }

    /// The graph, giving the learner up.
    pub fn into_graph(self) -> ViewGraph {
        self.graph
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
        match &self.walk.mode {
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
            Mode::Home {
                purpose: Purpose::Relocalise,
                ..
            } => "relocalise",
        }
    }

    /// The step function.
    pub fn step(&mut self, input: &Input<'_>) -> Result<Output, GraphError> {
        let dt = self.walk.prev_t.map_or(0.0, |p| (input.t_s - p).max(0.0));
        let change_rate = match (&self.walk.prev_ring, dt > 0.0) {
            (Some(prev), true) => f64::from(aligned_distance(prev, input.ring)?.0) / dt,
            _ => 0.0,
        };
        self.walk.prev_t = Some(input.t_s);
        self.walk.prev_ring = Some(input.ring.to_vec());
        let mut out = Output {
            left_mps: 0.0,
            right_mps: 0.0,
            goal: None,
            events: Vec::new(),
        };

        // Emergency: contact or an obstacle very near ahead: back off, turn away, go on.
        // Contact behind needs nothing: driving on takes the robot away.
        let ir_max = input.ir.iter().copied().max().unwrap_or(0);
        let contact = blocked_ahead(input, self.config.ir_escape);
        if contact && !matches!(self.walk.mode, Mode::Backup { .. } | Mode::Turn { .. }) {
            let away = escape_turn(input, self.config.ir_escape);
            let resume = match &self.walk.mode {
                Mode::Home { .. } => self.walk.mode.clone(),
                _ => {
                    if self.config.strategy.nonlinks
                        && let Some(last) = self.walk.last
                    {
                        self.walk
                            .blocked
                            .entry(last)
                            .or_default()
                            .push(self.walk.heading_from_last);
                    }
                    Mode::Straight
                }
            };
            let turn = Mode::Turn {
                remaining: away,
                then: Box::new(resume),
            };
            self.walk.mode = if rear_clear(input, self.config.ir_escape) {
                Mode::Backup {
                    until_s: input.t_s + self.config.backup_s,
                    then: Box::new(turn),
                }
            } else {
                turn
            };
        }

        let mode = std::mem::replace(&mut self.walk.mode, Mode::Straight);
        self.walk.mode = match mode {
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
        // Near an obstacle the view changes fast: no snapshot, no verification there.
        if ir_max >= self.config.ir_near {
            return Ok(Mode::Straight);
        }
        // The classifier: within the threshold (the pruned search), and, with a learned
        // classifier, confirmed by it.
        let (mut close, mut indistinct, mut within) = (Vec::new(), false, false);
        for m in self.graph.index().within(input.ring, self.config.close)? {
            within = true;
            indistinct |= m.distance < self.config.arrive;
            if self.confirmed(m.index as u64, input.ring, input.t_s)? {
                close.push(m);
            }
        }
        // Route learning: a snapshot when the classifier finds every node far; lost (no
        // last node), it starts a new component. Never where a node's view is nearer
        // than homing's arrival distance, whatever the learned classifier says: homing
        // could not tell the new node from that one.
        if close.is_empty() {
            if indistinct {
                return self.kinesis(change_rate, dt);
            }
            let rule = if within {
                SnapshotRule::LearnedFar
            } else {
                SnapshotRule::AllFar
            };
            return self.snapshot(input, rule, out);
        }
        let Some(last) = self.walk.last else {
            // Lost: home to the nearest node found close (that has not failed since)
            // to know where the robot is again; it links nothing.
            if let Some(m) = close
                .iter()
                .find(|m| !self.walk.relocalise_failed.contains(&(m.index as u64)))
            {
                let target = m.index as u64;
                return Ok(self.start_homing(target, Purpose::Relocalise, input.t_s, out));
            }
            return self.kinesis(change_rate, dt);
        };
        // The last node out of view: if one linked to it is in view, the robot is moving
        // along a known link and goes on from that node; if none is, the way from the
        // last node goes on with a snapshot here (nodes in view then are verified from
        // it). Either way a link learnt next starts from a node near the robot, never
        // from one left far behind.
        let last = if close.iter().any(|m| m.index as u64 == last) {
            last
        } else if let Some(m) = close
            .iter()
            .find(|m| self.graph.has(last, m.index as u64, EdgeKind::Link))
        {
            let now = m.index as u64;
            self.walk.last = Some(now);
            self.walk.ahead_checked.clear();
            now
        } else {
            return self.snapshot(input, SnapshotRule::Reanchor, out);
        };
        // Link verification: the nearest node the classifier finds close whose link to
        // the last node is not yet known (nor known to fail).
        for m in &close {
            let n = m.index as u64;
            if n != last
                && !self.graph.has(last, n, EdgeKind::Link)
                && !self.graph.has(last, n, EdgeKind::NonLink)
            {
                return Ok(self.start_homing(n, Purpose::Verify { from: last }, input.t_s, out));
            }
        }
        // An already-linked node found close in the direction of travel: home to it as
        // well, so that links crossing known ones are less likely.
        for m in &close {
            let n = m.index as u64;
            if n == last
                || !self.graph.has(last, n, EdgeKind::Link)
                || !self.walk.ahead_checked.insert(n)
            {
                continue;
            }
            if let Some(bearing) = self.home_direction(n, input.ring)?
                && crate::angle_between(bearing, 0.0) < self.config.ahead_rad
            {
                return Ok(self.start_homing(n, Purpose::Travel, input.t_s, out));
            }
        }
        self.kinesis(change_rate, dt)
    }

    /// Kinesis: turn more often where the view changes fast.
    fn kinesis(&mut self, change_rate: f64, dt: f64) -> Result<Mode, GraphError> {
        let p = self.config.strategy.turn_rate(change_rate) * dt;
        if p > 0.0 && self.rng.random::<f64>() < p {
            let turn = self.rng.random_range(-PI..PI);
            self.walk.heading_from_last = vg_vision::wrap_pi(self.walk.heading_from_last + turn);
            return Ok(Mode::Turn {
                remaining: turn,
                then: Box::new(Mode::Straight),
            });
        }
        Ok(Mode::Straight)
    }

    /// Whether the learned classifier confirms node `id` (found within the threshold)
    /// close to `ring`; always, without one. Its answer for a node is reused for
    /// [`RECHECK_S`]: features cost ≈ 1 ms, and only the few nodes within the threshold
    /// are asked.
    fn confirmed(&mut self, id: u64, ring: &[f32], t_s: f64) -> Result<bool, GraphError> {
        let Some(model) = &self.config.learned else {
            return Ok(true);
        };
        if let Some(&(at, close)) = self.walk.asked.get(&id)
            && t_s - at < RECHECK_S
        {
            return Ok(close);
        }
        let node = self.graph.node(id).ok_or(GraphError::NoNode(id))?;
        let close = learned_close(model, &node.ring, ring, &self.grid)?;
        self.walk.asked.insert(id, (t_s, close));
        Ok(close)
    }

    /// Takes a snapshot here by `rule`, linked to the last node (route learning) or
    /// starting a new component, and leaves it.
    fn snapshot(
        &mut self,
        input: &Input<'_>,
        rule: SnapshotRule,
        out: &mut Output,
    ) -> Result<Mode, GraphError> {
        let id = self.graph.add_node(input.ring, input.t_s, None)?;
        self.graph.set_rule(id, rule)?;
        out.events.push(Event::NodeAdded(id));
        match self.walk.last {
            Some(last) => {
                self.graph.add_edge(last, id, EdgeKind::Link)?;
                out.events.push(Event::LinkAdded(last, id));
            }
            None => out.events.push(Event::NewComponent(id)),
        }
        self.walk.last = Some(id);
        self.leave_node(id, input.ring, out)
    }

    /// The home direction (robot frame) to node `id` from the view `ring`, by the
    /// warping search.
    fn home_direction(&self, id: u64, ring: &[f32]) -> Result<Option<f64>, GraphError> {
        let Some(node) = self.graph.node(id) else {
            return Ok(None);
        };
        let est = vg_vision::homing::search_kept(&self.grid, WarpModel::Exact, &node.ring, ring)?;
        Ok(Some(est.home_direction_rad()))
    }

    /// Stores the true pose of node `id`: evaluation only (`--record-poses`), called by
    /// the harness or the graph process after the node was added. Nothing the learner
    /// decides reads it.
    pub fn record_pose(&mut self, id: u64, pose: [f64; 3]) -> Result<(), GraphError> {
        self.graph.set_pose(id, pose)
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
            if let Purpose::Verify { from } = purpose
                && self.graph.add_edge(from, target, EdgeKind::Link)?
            {
                out.events.push(Event::LinkAdded(from, target));
            }
            self.walk.last = Some(target);
            return self.leave_node(target, input.ring, out);
        }
        if input.t_s - started_s > self.config.home_budget_s() {
            out.goal = Some(GoalOut::Cancel);
            // A failed verification is remembered as a non-link by the `nonlinks` rule
            // only, so that the rule's effect can be measured.
            if let Purpose::Verify { from } = purpose
                && self.config.strategy.nonlinks
                && self.graph.add_edge(from, target, EdgeKind::NonLink)?
            {
                out.events.push(Event::NonLink(from, target));
            }
            // Lost: the next snapshot starts a new component.
            self.walk.last = None;
            if purpose == Purpose::Relocalise {
                self.walk.relocalise_failed.insert(target);
            }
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
        self.walk.ahead_checked.clear();
        self.walk.relocalise_failed.clear();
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
        // The home directions to the linked nodes, for the open angle and for avoiding
        // directions already linked.
        let link_bearings = if strategy.open_angle || strategy.nonlinks {
            let mut b = Vec::with_capacity(links.len());
            for &n in &links {
                b.extend(self.home_direction(n, ring)?);
            }
            b
        } else {
            Vec::new()
        };
        let blocked: Vec<f64> = self
            .walk
            .blocked
            .get(&id)
            .map(|v| v.iter().map(|d| vg_vision::wrap_pi(d + shift)).collect())
            .unwrap_or_default();
        // Limited connectivity: a node with enough links, or whose largest open angle
        // is small, is done; move on to the neighbour with the fewest links, never
        // straight back, and explore after two moves.
        let done = strategy.max_links.is_some_and(|max| links.len() >= max)
            || strategy.open_angle
                && link_bearings.len() >= 2
                && crate::strategy::largest_gap(&link_bearings).0 < self.config.min_open_angle_rad;
        let came_from = self.walk.travelled_from.replace(id);
        if done
            && self.walk.travels_in_row < 2
            && let Some(&next) = links
                .iter()
                .filter(|&&n| Some(n) != came_from)
                .min_by_key(|&&n| (self.graph.linked(n).len(), n))
        {
            self.walk.travels_in_row += 1;
            return Ok(self.start_homing(
                next,
                Purpose::Travel,
                self.walk.prev_t.unwrap_or(0.0),
                out,
            ));
        }
        self.walk.travels_in_row = 0;
        let turn = strategy.next_turn(&link_bearings, &blocked, &mut self.rng);
        self.walk.heading_from_last = vg_vision::wrap_pi(turn - shift);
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

/// The rear bumper sectors: 135°, 180° and 225° (sector i is i × 45° counter-clockwise
/// from the front).
pub const REAR_BUMPERS: u8 = 0b0011_1000;

/// Whether driving on is blocked: a bumper anywhere but the rear sectors, or an IR
/// sensor looking forward (less than 90° off the heading) at or above `ir_escape`.
/// Contact behind alone is cleared by driving on.
pub fn blocked_ahead(input: &Input<'_>, ir_escape: u16) -> bool {
    input.bumpers & !REAR_BUMPERS != 0
        || input
            .ir
            .iter()
            .zip(IR_BEARINGS_DEG)
            .any(|(&v, deg)| deg.abs() < 90.0 && v >= ir_escape)
}

/// Whether nothing is close behind (the two rear IR sensors and the rear bumpers).
pub(crate) fn rear_clear(input: &Input<'_>, ir_escape: u16) -> bool {
    input.ir[6] < ir_escape / 2 && input.ir[7] < ir_escape / 2 && input.bumpers & REAR_BUMPERS == 0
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

// Going round an obstacle on the way home (`Follow`).
//
// Homing drives straight at its goal, and a link learnt while the robot went round an
// obstacle (an escape between two snapshots, or a wall that kept the robot from taking
// one) has an obstacle across it. Backing off and turning towards free space, then
// homing on, sends the robot straight back at the obstacle until the homing budget is
// spent. So after a contact the robot turns to put the obstacle abeam, on the side that
// sends it round towards the goal, and follows the obstacle's edge by its IR sensors
// until the way to the goal is open (as in the "bug" algorithms of motion planning):
// no sensor within 50° of the home direction sees anything near, and the home direction
// is in the front half. Only the robot's own senses and the homing vector go into it.
//
// Measured on triangles seeds 2 and 4 before this was written (README): every failed
// try of the link test had run out of budget, 41–47 % of the tries that met an
// obstacle failed and 0.2–0.5 % of the others.

/// Seconds of following before the way to the goal is looked at: the robot first moves
/// off the point of contact (≈ 1 cm at the following speed).
const FOLLOW_MIN_S: f64 = 0.3;
/// Following speed as a share of the cruising speed: slower, as the robot turns more.
const FOLLOW_SPEED: f64 = 0.7;
/// Turn rate while keeping to the edge, as a share of the turn rate on the spot.
const FOLLOW_EDGE_TURN: f64 = 0.6;
/// Sensors within this of the home direction must see nothing near for the way to be
/// open, rad (across the front the IR sensors are at most 45° apart: at least one
/// always looks that way).
const FOLLOW_OPEN_CONE_RAD: f64 = 50.0 * PI / 180.0;
/// A side reading above this is too close to the edge (≈ 1.7 cm in the simulator's IR
/// model): steer away. Below `ir_near` (≈ 2.8 cm) the edge is lost: steer back towards
/// it (round a corner).
const FOLLOW_EDGE_HIGH: u16 = 180;

/// Going round an obstacle met on the way home: after a contact, the obstacle's edge
/// followed by the IR sensors until the way to the goal is open (the comment before
/// the `FOLLOW_` constants says why).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Follow {
    /// +1: the obstacle on the left; −1: on the right.
    side: f64,
    /// When following began (its first step), s.
    since_s: Option<f64>,
}

impl Follow {
    /// At a contact: the turn on the spot (rad, counter-clockwise) that puts the
    /// obstacle abeam, and the following that goes on from there. The obstacle is kept
    /// on the side away from the goal (`goal_rad`, the home direction in the robot
    /// frame, where homing gave one), so that the robot goes round on the goal's side;
    /// without one, on the side that needs the smaller turn.
    pub fn at_contact(input: &Input<'_>, goal_rad: Option<f64>) -> (f64, Follow) {
        let obstacle = obstacle_bearing(input);
        let goal_left = match goal_rad {
            Some(goal) => vg_vision::wrap_pi(goal - obstacle) > 0.0,
            None => obstacle < 0.0,
        };
        let side = if goal_left { -1.0 } else { 1.0 };
        let turn = vg_vision::wrap_pi(obstacle - side * FRAC_PI_2);
        (
            turn,
            Follow {
                side,
                since_s: None,
            },
        )
    }

    /// One frame: the wheel speeds (left, right) that keep to the obstacle's edge, or
    /// `None` once the way to the goal is open or following has lasted the time to
    /// drive 2 t_d at the following speed (round an obstacle up to t_d across).
    pub fn step(
        &mut self,
        input: &Input<'_>,
        goal_rad: Option<f64>,
        config: &LearnerConfig,
    ) -> Option<(f64, f64)> {
        let since = *self.since_s.get_or_insert(input.t_s);
        let speed = FOLLOW_SPEED * config.cruise_mps;
        let max_s = 2.0 * config.t_d_m / speed;
        let open = goal_rad.is_some_and(|goal| {
            goal.abs() < FRAC_PI_2
                && input.ir.iter().zip(IR_BEARINGS_DEG).all(|(&r, deg)| {
                    crate::angle_between(deg.to_radians(), goal) > FOLLOW_OPEN_CONE_RAD
                        || r < config.ir_near
                })
        });
        let elapsed = input.t_s - since;
        if elapsed > FOLLOW_MIN_S && open || elapsed > max_s {
            return None;
        }
        let ir = &input.ir;
        let (v, w) = if blocked_ahead(input, config.ir_escape)
            || ir[2].max(ir[3]) >= config.ir_near.saturating_mul(2)
        {
            // Something ahead: turn away from the edge on the spot.
            (0.0, -self.side * config.turn_rad_s)
        } else {
            let edge = if self.side < 0.0 {
                ir[5].max(ir[4])
            } else {
                ir[0].max(ir[1])
            };
            let w = if edge > FOLLOW_EDGE_HIGH {
                -self.side * FOLLOW_EDGE_TURN * config.turn_rad_s
            } else if edge < config.ir_near {
                self.side * FOLLOW_EDGE_TURN * config.turn_rad_s
            } else {
                0.0
            };
            (speed, w)
        };
        let half = 0.5 * config.wheel_base_m * w;
        Some((v - half, v + half))
    }
}

/// Homing to one node as a step function, with the engineering the plain loop lacks:
/// going round obstacles on the way ([`Follow`]: back off, put the obstacle abeam,
/// follow its edge until the way to the goal is open), and arrival judged by both the
/// homing process's flag and the view distance to the target. Used by the link test
/// and navigation. Exploration's own homing runs (verification, travel) back off and
/// turn to free space instead: following there made the graphs worse (README).
#[derive(Debug, Clone)]
pub struct HomeRun {
    target: u64,
    target_ring: Vec<f32>,
    config: LearnerConfig,
    backup_until: Option<f64>,
    turn_left: f64,
    /// Following an obstacle's edge once the turn after a contact is done.
    follow: Option<Follow>,
    /// The following that starts when the turn after a contact ends.
    after_turn: Option<Follow>,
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
            follow: None,
            after_turn: None,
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
        let vector = input.vector.filter(|v| v.goal_id == self.target);
        let goal_rad = vector.map(|v| v.direction_rad);
        if let Some(follow) = self.after_turn.take() {
            self.follow = Some(follow);
        }
        if let Some(follow) = &mut self.follow {
            if let Some((l, r)) = follow.step(input, goal_rad, &self.config) {
                return Ok(HomeState::Driving(l, r));
            }
            self.follow = None;
            self.nav.reset();
        }
        if blocked_ahead(input, self.config.ir_escape) {
            // Back off if the way back is clear, turn to put the obstacle abeam, follow
            // its edge until the way to the goal is open, and home on from there.
            let (turn, follow) = Follow::at_contact(input, goal_rad);
            self.turn_left = turn;
            self.after_turn = Some(follow);
            if rear_clear(input, self.config.ir_escape) {
                self.backup_until = Some(input.t_s + self.config.backup_s);
                return Ok(HomeState::Driving(
                    -self.config.cruise_mps,
                    -self.config.cruise_mps,
                ));
            }
            return Ok(HomeState::Driving(0.0, 0.0));
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 72;
    /// Threshold of the tests' classifier; arrival is at 0.45 of it.
    const CLOSE: f32 = 5.0;

    /// A ring of one spatial frequency: two of different frequencies are
    /// √(N/2 + N/2) ≈ 8.5 apart at every rotation, far beyond `CLOSE`; their mean is
    /// ≈ 4.2 from each, within it.
    fn ring(freq: f64) -> Vec<f32> {
        (0..N)
            .map(|k| (freq * std::f64::consts::TAU * k as f64 / N as f64).sin() as f32)
            .collect()
    }

    /// `base` moved by `by` in aligned distance (a cosine of another frequency added).
    fn near(base: &[f32], by: f64) -> Vec<f32> {
        let unit = (N as f64 / 2.0).sqrt();
        base.iter()
            .enumerate()
            .map(|(k, &v)| {
                v + (by / unit * (11.0 * std::f64::consts::TAU * k as f64 / N as f64).cos()) as f32
            })
            .collect()
    }

    fn mean(a: &[f32], b: &[f32]) -> Vec<f32> {
        a.iter().zip(b).map(|(x, y)| 0.5 * (x + y)).collect()
    }

    fn input(t_s: f64, ring: &[f32]) -> Input<'_> {
        Input {
            t_s,
            ring,
            vector: None,
            bumpers: 0,
            ir: [0; IR_SENSORS],
            odometry_m: 0.0,
            odometry_heading_rad: 0.0,
        }
    }

    struct Run {
        learner: Learner,
        t: f64,
    }

    impl Run {
        fn new(strategy: &str) -> Run {
            let config =
                LearnerConfig::new(CLOSE, 0.07, Strategy::parse(strategy).expect("strategy"), 1);
            Run {
                learner: Learner::new(config, ViewGraph::new(N)),
                t: 0.0,
            }
        }

        fn step(&mut self, ring: &[f32]) -> Output {
            self.t += 0.1;
            self.learner.step(&input(self.t, ring)).expect("step")
        }

        /// Steps with `ring` until the learner explores straight again (turns done).
        fn settle(&mut self, ring: &[f32]) -> Vec<Event> {
            let mut events = Vec::new();
            for _ in 0..200 {
                events.extend(self.step(ring).events);
                if self.learner.mode_name() == "explore" {
                    return events;
                }
            }
            panic!("still {} after 20 s", self.learner.mode_name());
        }
    }

    #[test]
    fn no_snapshot_where_homing_could_not_tell_it_from_a_node_whatever_the_learned_classifier_says()
    {
        use vg_vision::classifier::FEATURES;
        let mut run = Run::new("brownian");
        // A learned classifier that finds every node far.
        run.learner.config.learned = Some(Learned {
            mean: vec![0.0; FEATURES],
            scale: vec![1.0; FEATURES],
            weights: std::iter::once(-1e6)
                .chain(std::iter::repeat_n(
                    0.0,
                    FEATURES + FEATURES * (FEATURES + 1) / 2,
                ))
                .collect(),
        });
        let a = ring(1.0);
        assert_eq!(
            run.step(&a).events,
            vec![Event::NodeAdded(0), Event::NewComponent(0)]
        );
        run.settle(&a);
        // Within homing's arrival distance of node 0 (0.45 × the threshold): no node,
        // although the learned classifier calls node 0 far.
        let there = near(&a, 0.3 * f64::from(CLOSE));
        for _ in 0..50 {
            assert!(run.step(&there).events.is_empty());
        }
        // Beyond it (still within the threshold), the learned classifier decides: far,
        // so a snapshot.
        let beyond = near(&a, 0.7 * f64::from(CLOSE));
        let events = run.step(&beyond).events;
        assert_eq!(events.first(), Some(&Event::NodeAdded(1)), "{events:?}");
        assert_eq!(
            run.learner.graph().rule(1),
            Some(SnapshotRule::LearnedFar),
            "a node within the threshold, found far by the learned classifier"
        );
    }

    #[test]
    fn a_snapshot_is_taken_when_every_node_is_far_and_never_near_the_last() {
        let mut run = Run::new("brownian");
        let a = ring(1.0);
        assert_eq!(
            run.step(&a).events,
            vec![Event::NodeAdded(0), Event::NewComponent(0)]
        );
        assert!(run.settle(&a).is_empty());
        // Still close to node 0 (just under the threshold): no snapshot, however long.
        let still = near(&a, 0.95 * f64::from(CLOSE));
        for _ in 0..100 {
            assert!(run.step(&still).events.is_empty());
        }
        // Far from every node: a snapshot at once, linked to the last one.
        let b = ring(3.0);
        assert_eq!(
            run.step(&b).events,
            vec![Event::NodeAdded(1), Event::LinkAdded(0, 1)]
        );
        let g = run.learner.graph();
        assert_eq!(
            (g.rule(0), g.rule(1)),
            (Some(SnapshotRule::AllFar), Some(SnapshotRule::AllFar)),
            "the threshold found every node far"
        );
    }

    #[test]
    fn with_the_last_node_out_of_view_and_no_linked_one_in_view_the_route_goes_on() {
        let mut run = Run::new("brownian");
        let (a, b, c) = (ring(1.0), ring(3.0), ring(5.0));
        for r in [&a, &b, &c] {
            run.step(r);
            run.settle(r);
        }
        // Only node 0 in view, which is not linked to the last node (2): no homing from
        // a node left behind, but the next node of the route, here.
        let out = run.step(&near(&a, 0.8 * f64::from(CLOSE)));
        assert_eq!(
            out.events,
            vec![Event::NodeAdded(3), Event::LinkAdded(2, 3)]
        );
        assert_eq!(
            run.learner.graph().rule(3),
            Some(SnapshotRule::Reanchor),
            "node 0 was in view: the paper's rule did not take it"
        );
    }

    #[test]
    fn a_node_linked_to_the_last_one_in_view_becomes_the_last() {
        let mut run = Run::new("brownian");
        let (a, b, c) = (ring(1.0), ring(3.0), ring(5.0));
        for r in [&a, &b] {
            run.step(r);
            run.settle(r);
        }
        // Back near node 0 (linked to the last, 1), then where 0 and a new view meet:
        // the route goes on from node 0, so the new node links to 0, not to 1.
        for _ in 0..3 {
            assert!(
                run.step(&near(&a, 0.5 * f64::from(CLOSE)))
                    .events
                    .is_empty()
            );
        }
        let out = run.step(&c);
        assert_eq!(
            out.events,
            vec![Event::NodeAdded(2), Event::LinkAdded(0, 2)]
        );
    }

    #[test]
    fn no_snapshot_is_taken_while_an_obstacle_is_near() {
        let mut run = Run::new("brownian");
        let a = ring(1.0);
        run.step(&a);
        run.settle(&a);
        let b = ring(3.0);
        let mut i = input(run.t + 0.1, &b);
        i.ir[2] = run.learner.config().ir_near;
        let out = run.learner.step(&i).expect("step");
        assert!(out.events.is_empty(), "{:?}", out.events);
    }

    #[test]
    fn a_failed_verification_starts_a_new_component() {
        let mut run = Run::new("nonlinks");
        let (a, b, c) = (ring(1.0), ring(3.0), ring(5.0));
        run.step(&a);
        run.settle(&a);
        run.step(&b);
        run.settle(&b);
        run.step(&c);
        run.settle(&c);
        assert_eq!(run.learner.graph().node_count(), 3);
        // Node 0 looks close again (above the arrival distance) and is not linked to
        // the last node, 2, which is in view too: verification homes to it.
        let looks_like_a = mean(&a, &c);
        let out = run.step(&looks_like_a);
        assert!(
            matches!(out.goal, Some(GoalOut::Home { id: 0, .. })),
            "{:?}",
            out.goal
        );
        assert_eq!(run.learner.mode_name(), "verify");
        // Homing never judges it reached: the budget runs out, a non-link is recorded.
        let budget = run.learner.config().home_budget_s();
        let mut events = Vec::new();
        let frames = (budget / 0.1) as usize + 2;
        for _ in 0..frames {
            events.extend(run.step(&looks_like_a).events);
        }
        assert_eq!(events, vec![Event::NonLink(2, 0)]);
        // Lost: the next snapshot (where every node is far) starts a new component.
        let d = ring(7.0);
        let events = run.settle(&d);
        let events = if events.is_empty() {
            run.step(&d).events
        } else {
            events
        };
        assert_eq!(events, vec![Event::NodeAdded(3), Event::NewComponent(3)]);
        assert_eq!(run.learner.graph().component_count(), 2);
    }

    #[test]
    fn a_verification_that_arrives_adds_the_link() {
        let mut run = Run::new("brownian");
        let (a, b, c) = (ring(1.0), ring(3.0), ring(5.0));
        for r in [&a, &b, &c] {
            run.step(r);
            run.settle(r);
        }
        run.step(&mean(&a, &c));
        assert_eq!(run.learner.mode_name(), "verify");
        // Within half the arrival distance: arrived, whatever homing says.
        let out = run.step(&near(&a, 0.2));
        assert_eq!(out.events, vec![Event::LinkAdded(2, 0)]);
        assert_eq!(out.goal, Some(GoalOut::Cancel));
    }

    fn contact(bumpers: u8) -> Input<'static> {
        static RING: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
        let r = RING.get_or_init(|| ring(1.0));
        Input {
            bumpers,
            ..input(1.0, r)
        }
    }

    #[test]
    fn the_rear_bumpers_are_the_sectors_behind() {
        // Sector i points i × 45° counter-clockwise from the front.
        for sector in 0..8u8 {
            let bearing = f64::from(sector) * 45.0;
            let behind = (135.0..=225.0).contains(&bearing);
            assert_eq!(REAR_BUMPERS & (1 << sector) != 0, behind, "sector {sector}");
        }
    }

    #[test]
    fn contact_behind_drives_on_and_only_contact_behind_stops_backing_off() {
        let ir_escape =
            LearnerConfig::new(CLOSE, 0.07, Strategy::parse("brownian").expect("s"), 1).ir_escape;
        // Rear contact alone: no escape, driving on clears it.
        assert!(!blocked_ahead(&contact(1 << 4), ir_escape));
        assert!(!blocked_ahead(&contact(REAR_BUMPERS), ir_escape));
        // Front or side contact: escape; backing off only when nothing is behind.
        for sector in [0u8, 1, 2, 6, 7] {
            assert!(blocked_ahead(&contact(1 << sector), ir_escape), "{sector}");
            assert!(rear_clear(&contact(1 << sector), ir_escape), "{sector}");
        }
        assert!(!rear_clear(&contact(1 | 1 << 4), ir_escape));
        // In the learner: a front contact with the rear clear backs off first.
        let mut run = Run::new("brownian");
        run.step(&ring(1.0));
        run.settle(&ring(1.0));
        let out = run.learner.step(&Input {
            t_s: run.t + 0.1,
            ..contact(1)
        });
        assert!(out.expect("step").left_mps < 0.0);
        assert_eq!(run.learner.mode_name(), "escape");
        // With the rear blocked too it turns on the spot instead.
        let mut run = Run::new("brownian");
        run.step(&ring(1.0));
        run.settle(&ring(1.0));
        run.learner
            .step(&Input {
                t_s: run.t + 0.1,
                ..contact(1 | 1 << 4)
            })
            .expect("step");
        assert_eq!(run.learner.mode_name(), "turn");
    }

    #[test]
    fn homing_that_meets_an_obstacle_goes_round_it_and_homes_on_when_the_way_is_open() {
        let config = LearnerConfig::new(CLOSE, 0.07, Strategy::parse("brownian").expect("s"), 1);
        let target = ring(1.0);
        let here = near(&target, 2.0 * f64::from(CLOSE));
        let mut home = HomeRun::new(3, &target, config.clone());
        let frame = |t: f64, ir: [u16; IR_SENSORS], goal: f64| Input {
            ir,
            vector: Some(VectorIn {
                goal_id: 3,
                direction_rad: goal,
                arrived: false,
            }),
            ..input(t, &here)
        };
        let dt = 0.1;
        let turn_rate = |(l, r): (f64, f64)| (r - l) / config.wheel_base_m;
        let driving = |s: HomeState| match s {
            HomeState::Driving(l, r) => (l, r),
            HomeState::Arrived => panic!("arrived"),
        };
        // Contact straight ahead, the goal a little to the left beyond it: back off.
        let mut t = 0.0;
        let wall = [0, 0, 600, 600, 0, 0, 0, 0];
        let w = driving(home.step(&frame(t, wall, 0.2)).expect("step"));
        assert!(w.0 < 0.0 && w.1 < 0.0, "{w:?}");
        // Backing off, then a quarter turn to the left (the obstacle to the right).
        let mut turned = 0.0;
        let mut following = None;
        for _ in 0..100 {
            t += dt;
            let w = driving(home.step(&frame(t, [0; IR_SENSORS], -1.4)).expect("step"));
            if w.0 + w.1 == 0.0 {
                turned += turn_rate(w) * dt;
            } else if w.0 > 0.0 && turned > 0.0 {
                following = Some(w);
                break;
            }
        }
        assert!(
            (turned - std::f64::consts::FRAC_PI_2).abs() < 0.2,
            "turned {turned}"
        );
        // The edge lost on the right (nothing seen): following curves back towards it,
        // where a plain homing run would turn on the spot to the goal behind it.
        let w = following.expect("following after the turn");
        assert!(turn_rate(w) < 0.0, "{w:?}");
        // The edge in its band and the goal now ahead, its way clear: homing drives
        // straight at the goal again.
        t += 1.0;
        let w = driving(
            home.step(&frame(t, [0, 0, 0, 0, 0, 100, 0, 0], 0.0))
                .expect("step"),
        );
        assert!(turn_rate(w).abs() < 1e-9 && w.0 > 0.0, "{w:?}");
        assert!(
            (w.0 - config.cruise_mps).abs() < 1e-9,
            "homing's speed, not following's"
        );
    }

    #[test]
    fn arrival_follows_the_documented_rule_and_never_at_a_links_start() {
        let config = LearnerConfig::new(CLOSE, 0.07, Strategy::parse("brownian").expect("s"), 1);
        let arrive = f64::from(config.arrive);
        let target = ring(1.0);
        let flag = |arrived| {
            Some(VectorIn {
                goal_id: 7,
                direction_rad: 0.0,
                arrived,
            })
        };
        let at =
            |by: f64, v| arrived(&near(&target, by), &target, v, config.arrive).expect("arrived");
        // Very close: arrived, whatever homing says.
        assert!(at(0.4 * arrive, None));
        // Close: arrived only with homing's judgement.
        assert!(!at(0.8 * arrive, None));
        assert!(!at(0.8 * arrive, flag(false)));
        assert!(at(0.8 * arrive, flag(true)));
        // Beyond the arrival distance homing's word is not enough.
        assert!(!at(1.2 * arrive, flag(true)));
        // A link made by the snapshot rule joins views at least the threshold apart,
        // beyond the arrival distance: at the link's start, no arrival is declared.
        let mut run = Run::new("brownian");
        let a = ring(1.0);
        run.step(&a);
        run.settle(&a);
        let b = near(&a, 1.01 * f64::from(CLOSE));
        assert_eq!(
            run.step(&b).events,
            vec![Event::NodeAdded(1), Event::LinkAdded(0, 1)]
        );
        let mut home = HomeRun::new(1, &b, config.clone());
        let mut i = input(0.0, &a);
        i.vector = Some(VectorIn {
            goal_id: 1,
            direction_rad: 0.0,
            arrived: true,
        });
        assert!(matches!(
            home.step(&i).expect("step"),
            HomeState::Driving(..)
        ));
    }
}

#[cfg(test)]
mod follow_tests {
    use super::*;

    const RING: [f32; 4] = [0.0; 4];

    fn config() -> LearnerConfig {
        LearnerConfig::new(1.0, 0.07, Strategy::parse("brownian").expect("strategy"), 1)
    }

    fn input(t_s: f64, ir: [u16; IR_SENSORS]) -> Input<'static> {
        Input {
            t_s,
            ring: &RING,
            vector: None,
            bumpers: 0,
            ir,
            odometry_m: 0.0,
            odometry_heading_rad: 0.0,
        }
    }

    /// The turn rate of wheel speeds (left, right), rad/s.
    fn rate(c: &LearnerConfig, (l, r): (f64, f64)) -> f64 {
        (r - l) / c.wheel_base_m
    }

    #[test]
    fn the_obstacle_is_put_abeam_on_the_side_away_from_the_goal() {
        // Straight ahead (the two front sensors alike).
        let ahead = input(0.0, [0, 0, 500, 500, 0, 0, 0, 0]);
        // Goal a little to the left: go round by the left, the obstacle on the right.
        let (turn, f) = Follow::at_contact(&ahead, Some(0.2));
        assert!((turn - FRAC_PI_2).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, -1.0);
        // A little to the right: round by the right.
        let (turn, f) = Follow::at_contact(&ahead, Some(-0.2));
        assert!((turn + FRAC_PI_2).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, 1.0);
        // No home vector: the smaller turn. An obstacle 45° to the left is put on the
        // left by turning 45° right.
        let left = input(0.0, [0, 500, 0, 0, 0, 0, 0, 0]);
        let (turn, f) = Follow::at_contact(&left, None);
        assert!((turn + PI / 4.0).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, 1.0);
    }

    #[test]
    fn the_edge_is_kept_between_near_and_too_close() {
        let c = config();
        // Obstacle on the right (side −1), home direction off to the right behind it.
        let mut f = Follow {
            side: -1.0,
            since_s: None,
        };
        let goal = Some(-1.2);
        let at = |t, edge| input(t, [0, 0, 0, 0, 0, edge, 0, 0]);
        // In the band: straight on at the following speed.
        let w = f.step(&at(0.0, 100), goal, &c).unwrap_or_default();
        assert!(rate(&c, w).abs() < 1e-12 && (w.0 - FOLLOW_SPEED * c.cruise_mps).abs() < 1e-12);
        // Too close: away from it (left, counter-clockwise).
        assert!(rate(&c, f.step(&at(0.1, 400), goal, &c).unwrap_or_default()) > 0.0);
        // Lost: back towards it (right), round its corner.
        assert!(rate(&c, f.step(&at(0.2, 10), goal, &c).unwrap_or_default()) < 0.0);
        // Something ahead: on the spot, away from the edge.
        let w = f
            .step(&input(0.3, [0, 0, 300, 300, 0, 100, 0, 0]), goal, &c)
            .unwrap_or_default();
        assert!(w.0 + w.1 == 0.0 && rate(&c, w) > 0.0, "{w:?}");
    }

    #[test]
    fn following_ends_when_the_way_home_is_open_and_not_before() {
        let c = config();
        let mut f = Follow {
            side: -1.0,
            since_s: None,
        };
        let edge = [0, 0, 0, 0, 0, 100, 0, 0];
        // The goal ahead and nothing near that way, but just after the contact: on.
        assert!(f.step(&input(1.0, edge), Some(0.1), &c).is_some());
        assert!(
            f.step(&input(1.0 + FOLLOW_MIN_S / 2.0, edge), Some(0.1), &c)
                .is_some()
        );
        // The goal's way seen blocked (the right-front sensor, 45° off, within the
        // cone of a goal 20° right): on.
        let blocked = [0, 0, 0, 0, 200, 100, 0, 0];
        assert!(f.step(&input(1.5, blocked), Some(-0.35), &c).is_some());
        // The goal behind: on.
        assert!(f.step(&input(1.6, edge), Some(2.5), &c).is_some());
        // No home vector: on.
        assert!(f.step(&input(1.7, edge), None, &c).is_some());
        // The goal ahead, its way clear (the edge at −90° is outside the cone): done.
        assert!(f.step(&input(1.8, edge), Some(0.1), &c).is_none());
    }

    #[test]
    fn following_ends_after_the_time_to_drive_two_t_d() {
        let c = config();
        let mut f = Follow {
            side: 1.0,
            since_s: None,
        };
        let max_s = 2.0 * c.t_d_m / (FOLLOW_SPEED * c.cruise_mps);
        let edge = [100, 0, 0, 0, 0, 0, 0, 0];
        assert!(f.step(&input(10.0, edge), None, &c).is_some());
        assert!(
            f.step(&input(10.0 + 0.99 * max_s, edge), None, &c)
                .is_some()
        );
        assert!(
            f.step(&input(10.0 + 1.01 * max_s, edge), None, &c)
                .is_none()
        );
    }
}
