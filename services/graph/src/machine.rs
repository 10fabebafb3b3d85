//! The graph's state machine: calibrate → explore → hold → trial, fed one joined frame
//! at a time,
//! returning what to send. The `vg-graph` process and the in-process harness run this
//! one machine; the process adds only the bus (joining the topics into frames, sending
//! the reply), the harness only the lockstep robot.
//!
//! ```
//! use vg_graph::machine::{Frame, Machine, MachineConfig, Phase, Trial, TrialRequest};
//! use vg_graph::{LearnerConfig, Strategy, ViewGraph};
//! use vg_interfaces::Header;
//! use vg_interfaces::messages::{SensorReading, TrialState};
//!
//! let learner = LearnerConfig::new(0.1, 0.07, Strategy::parse("default")?, 1);
//! let config = MachineConfig::new(learner, 10.0, 1.0); // one simulated second
//! let mut machine = Machine::new(config, ViewGraph::new(8));
//! let sensors = SensorReading::at_rest(Header::new(0, 0));
//! let ring = [0.5f32; 8];
//! for seq in 0..10 {
//!     let frame = Frame { seq, ring: &ring, vector: None, sensors: &sensors, pose: None };
//!     let reply = machine.frame(&frame)?;
//!     assert_eq!(reply.explored, seq == 9); // the last frame of exploration
//! }
//! assert_eq!(machine.phase(), Phase::Holding);
//! // A trial to a node the graph lacks is refused, with the reason.
//! let request = TrialRequest { trial: 7, start_seq: 10, trial_kind: Trial::Home { target: 99 } };
//! let answer = machine.command(&request);
//! assert_eq!(answer.report.state, TrialState::Refused);
//! assert!(answer.refused.is_some());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;

use vg_interfaces::Header;
use vg_interfaces::messages::{
    GraphCommand, HomingVector, SensorReading, TrialKind, TrialState, WHEEL_BASE_M,
};

use crate::calibration::{Calibration, CalibrationError};
use crate::drive::Drive;
use crate::graph::{GraphError, ViewGraph};
use crate::learner::{
    Event, GoalOut, Input, Learner, LearnerConfig, LearnerState, VectorIn, exploration_frames,
};
use crate::route::{GivenUp, Route, RouteEnd};

/// How the machine runs.
#[derive(Debug, Clone, PartialEq)]
pub struct MachineConfig {
    /// The learner's settings (trials home with them too).
    pub learner: LearnerConfig,
    /// Control rate, Hz: frame k happens at k / rate seconds.
    pub rate_hz: f64,
    /// Frames 0…N−1 explore ([`exploration_frames`]); `u64::MAX`: until stopped.
    pub explore_frames: u64,
    /// The robot's wheel base, m: the odometric heading is (right − left) / base.
    pub wheel_base_m: f64,
    /// Drive the calibration first ([`crate::drive`]); `None`: the learner's classifier
    /// is given (a calibration file, or a threshold).
    pub calibrate: Option<Calibrate>,
}

/// The calibration phase's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Calibrate {
    /// Segments to drive ([`crate::drive::DEFAULT_SEGMENTS`] in the loop).
    pub segments: usize,
    /// Train the learned classifier beside the threshold.
    pub learned: bool,
}

/// Why a frame could not be stepped.
#[derive(Debug, thiserror::Error)]
pub enum MachineError {
    /// The graph could not be changed or journaled.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// The calibration drive's pairs could not train a classifier.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

impl MachineConfig {
    /// Exploring for `explore_s` simulated seconds at `rate_hz` (`inf`: until stopped),
    /// on a Khepera's wheel base.
    pub fn new(learner: LearnerConfig, rate_hz: f64, explore_s: f64) -> MachineConfig {
        MachineConfig {
            learner,
            rate_hz,
            explore_frames: exploration_frames(explore_s, rate_hz),
            wheel_base_m: WHEEL_BASE_M,
            calibrate: None,
        }
    }

    /// This configuration, driving the calibration phase first: the learner's
    /// classifier comes from it (its t_d and speeds from the learner's settings).
    pub fn calibrating(mut self, calibrate: Calibrate) -> MachineConfig {
        self.calibrate = Some(calibrate);
        self
    }
}

/// One joined frame: this sequence number's ring, its home vector and the sensors.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Sequence number (the frame's time is seq / rate).
    pub seq: u64,
    /// The ring view.
    pub ring: &'a [f32],
    /// The home vector computed for this ring (`None`: homing inactive).
    pub vector: Option<VectorIn>,
    /// The robot's sensors.
    pub sensors: &'a SensorReading,
    /// The true pose of a simulation (evaluation only): recorded in the nodes this frame
    /// adds, after the step, and read by nothing else.
    pub pose: Option<[f64; 3]>,
}

impl Frame<'_> {
    /// The learner's input: the time since frame `origin` (the start of exploration),
    /// (seq − origin) × (1 / rate) — as the simulator counts it, to the bit — and the
    /// odometry as distance and heading.
    pub fn input(&self, origin: u64, rate_hz: f64, wheel_base_m: f64) -> Input<'_> {
        let s = self.sensors;
        Input {
            t_s: self.seq.saturating_sub(origin) as f64 * (1.0 / rate_hz),
            ring: self.ring,
            vector: self.vector,
            bumpers: s.bumpers,
            ir: s.ir_proximity,
            odometry_m: 0.5 * (s.left_odometry_m + s.right_odometry_m),
            odometry_heading_rad: (s.right_odometry_m - s.left_odometry_m) / wheel_base_m,
        }
    }
}

impl VectorIn {
    /// The vector of a `homing/vector` sample (`None` when homing is inactive).
    pub fn from_message(v: &HomingVector) -> Option<VectorIn> {
        (v.active == 1).then_some(VectorIn {
            goal_id: v.goal_id,
            direction_rad: f64::from(v.direction_rad),
            arrived: v.arrived == 1,
        })
    }
}

/// What a trial asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trial {
    /// Home to `target` from wherever the robot is (the link test).
    Home {
        /// Target node.
        target: u64,
    },
    /// Plan a route of links from `from` to `target` and drive it.
    Navigate {
        /// Start node.
        from: u64,
        /// Target node.
        target: u64,
    },
    /// Find the start node from the view (place recognition), then navigate to `target`.
    Goto {
        /// Target node.
        target: u64,
    },
}

/// A trial request (`graph/command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialRequest {
    /// The trial's id, chosen by the tool.
    pub trial: u64,
    /// Its first frame.
    pub start_seq: u64,
    /// What it asks for.
    pub trial_kind: Trial,
}

impl TrialRequest {
    /// The request a `graph/command` sample carries; an unknown kind is the reason why not.
    pub fn from_message(c: &GraphCommand) -> Result<TrialRequest, String> {
        let trial_kind = match TrialKind::from_u32(c.kind) {
            Some(TrialKind::Home) => Trial::Home { target: c.target },
            Some(TrialKind::Navigate) => Trial::Navigate {
                from: c.from,
                target: c.target,
            },
            Some(TrialKind::Goto) => Trial::Goto { target: c.target },
            None => return Err(format!("unknown trial kind {}", c.kind)),
        };
        Ok(TrialRequest {
            trial: c.trial,
            start_seq: c.start_seq,
            trial_kind,
        })
    }
}

/// How a trial stands (`graph/trial`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// The trial's id.
    pub trial: u64,
    /// Its state.
    pub state: TrialState,
    /// Links marked failed and planned around so far.
    pub replans: u32,
    /// Distance driven so far by odometry, m.
    pub driven_m: f64,
    /// The node the trial started from, given or recognised.
    pub start: Option<u64>,
    /// Times the route re-localised.
    pub relocalised: u32,
    /// Frames the last localisation took.
    pub localize_frames: u32,
    /// The node homed to now.
    pub toward: Option<u64>,
}

impl Report {
    /// How `route` stands in trial `trial`.
    pub fn of(trial: u64, state: TrialState, route: &Route) -> Report {
        Report {
            trial,
            state,
            replans: route.replans(),
            driven_m: route.driven_m(),
            start: route.start(),
            relocalised: route.relocalised(),
            localize_frames: route.localize_frames(),
            toward: route.toward(),
        }
    }
}

impl From<RouteEnd> for TrialState {
    fn from(end: RouteEnd) -> TrialState {
        match end {
            RouteEnd::Arrived => TrialState::Arrived,
            RouteEnd::TimedOut => TrialState::TimedOut,
            RouteEnd::NoPath => TrialState::NoPath,
            RouteEnd::Lost => TrialState::Lost,
            RouteEnd::NotRecognised => TrialState::NotRecognised,
        }
    }
}

impl RouteEnd {
    /// How a trial in `state` ended (`None`: under way, or refused).
    pub fn from_state(state: TrialState) -> Option<RouteEnd> {
        match state {
            TrialState::Arrived => Some(RouteEnd::Arrived),
            TrialState::TimedOut => Some(RouteEnd::TimedOut),
            TrialState::NoPath => Some(RouteEnd::NoPath),
            TrialState::Lost => Some(RouteEnd::Lost),
            TrialState::NotRecognised => Some(RouteEnd::NotRecognised),
            TrialState::Started | TrialState::Refused => None,
        }
    }
}

/// The answer to a trial request.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandReply {
    /// A first goal for homing, to apply before the trial's first frame.
    pub goal: Option<GoalOut>,
    /// The report to send (`Started`, `Refused`, or a repeat of the last one).
    pub report: Report,
    /// Why the request was refused.
    pub refused: Option<String>,
}

impl CommandReply {
    /// A refusal of trial `trial`, saying why.
    pub fn refusal(trial: u64, why: String) -> CommandReply {
        CommandReply {
            goal: None,
            report: Report {
                trial,
                state: TrialState::Refused,
                replans: 0,
                driven_m: 0.0,
                start: None,
                relocalised: 0,
                localize_frames: 0,
                toward: None,
            },
            refused: Some(why),
        }
    }
}

/// A change of the graph with the component its first node is in after the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Change {
    /// What changed.
    pub event: Event,
    /// The component of its (first) node.
    pub component: u64,
}

/// One frame's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    /// Left wheel, m/s.
    pub left_mps: f64,
    /// Right wheel, m/s.
    pub right_mps: f64,
    /// A goal for homing, sent before the wheels (homing applies it from the next ring).
    pub goal: Option<GoalOut>,
    /// What changed in the graph.
    pub changes: Vec<Change>,
    /// A trial ended on this frame.
    pub report: Option<Report>,
    /// Exploration ended on this frame (or had ended before a restart): save the graph
    /// and announce it.
    pub explored: bool,
    /// The calibration drive ended on this frame: its classifiers, which the learner
    /// now runs (save them).
    pub calibrated: Option<Box<Calibration>>,
    /// Exploration starts at this frame (said once, on its first frame): node times
    /// count from it, and it ends `explore_frames` later.
    pub exploring_from: Option<u64>,
}

impl Reply {
    fn still() -> Reply {
        Reply {
            left_mps: 0.0,
            right_mps: 0.0,
            goal: None,
            changes: Vec::new(),
            report: None,
            explored: false,
            calibrated: None,
            exploring_from: None,
        }
    }
}

/// What the machine is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Driving the classifier's protocol before exploring.
    Calibrating,
    /// Learning the graph.
    Exploring,
    /// Exploration over: holding still between trials.
    Holding,
    /// Trial `id` under way.
    Trial(u64),
}

enum Mode {
    Calibrating(Box<Drive>),
    Exploring,
    Holding,
    Trial {
        id: u64,
        route: Box<Route>,
        start_seq: u64,
    },
}

/// The graph's state machine (see the module doc).
pub struct Machine {
    config: MachineConfig,
    learner: Learner,
    mode: Mode,
    /// The last report of the trial that ended last, so that a repeated request is
    /// answered again.
    last_report: Option<Report>,
    /// The first frame of exploration, once known.
    explore_from: Option<u64>,
    /// Whether `explore_from` was said.
    announced: bool,
    /// Links the trials' routes gave up, planned round by the routes after them.
    given_up: GivenUp,
}

impl Machine {
    /// A machine starting on `graph` (empty, or resumed after a restart): with the
    /// calibration phase first if the configuration asks for it, else exploring from
    /// its first frame.
    pub fn new(config: MachineConfig, graph: ViewGraph) -> Machine {
        let learner = Learner::new(config.learner.clone(), graph);
        let mode = match config.calibrate {
            Some(c) => {
                Mode::Calibrating(Box::new(Drive::new(&config.learner, c.segments, c.learned)))
            }
            None => Mode::Exploring,
        };
        Machine {
            config,
            learner,
            mode,
            last_report: None,
            explore_from: None,
            announced: false,
            given_up: GivenUp::default(),
        }
    }

    /// A machine resumed after a restart whose exploration had started at frame
    /// `explore_from` (the configuration's learner already calibrated).
    pub fn resume(mut config: MachineConfig, graph: ViewGraph, explore_from: u64) -> Machine {
        config.calibrate = None;
        let mut m = Machine::new(config, graph);
        m.explore_from = Some(explore_from);
        m.announced = true;
        m
    }

    /// A machine resumed after a restart in the middle of exploration, going on exactly
    /// as the one that saved `state` ([`Machine::exploring_state`]) would have.
    pub fn resume_exploring(
        config: MachineConfig,
        graph: ViewGraph,
        explore_from: u64,
        state: LearnerState,
    ) -> Machine {
        let mut m = Machine::resume(config, graph, explore_from);
        m.learner.restore(state);
        m
    }

    /// The learner's state while exploring (none in calibration, holding or a trial:
    /// a restart there starts those afresh — calibration from its start, a trial
    /// retried by the tool that sent it).
    pub fn exploring_state(&self) -> Option<LearnerState> {
        match self.mode {
            Mode::Exploring if self.announced => Some(self.learner.state()),
            _ => None,
        }
    }

    /// A machine on a learnt graph, holding for trials from the start (the harness's
    /// evaluations of a saved graph).
    pub fn for_trials(config: MachineConfig, graph: ViewGraph) -> Machine {
        let mut m = Machine::resume(config, graph, 0);
        m.mode = Mode::Holding;
        m
    }

    /// The links the trials' routes gave up so far, and how often.
    pub fn given_up(&self) -> &GivenUp {
        &self.given_up
    }

    /// Takes up links given up by an earlier process on this graph (kept by the graph
    /// process in `given-up.json`), planned round from the next trial on.
    pub fn remember_given_up(&mut self, given_up: GivenUp) {
        self.given_up = given_up;
    }

    /// The graph so far.
    pub fn graph(&self) -> &ViewGraph {
        self.learner.graph()
    }

    /// How the trial under way stands (`Started`), for progress reports.
    pub fn trial_progress(&self) -> Option<Report> {
        match &self.mode {
            Mode::Trial { id, route, .. } => Some(Report::of(*id, TrialState::Started, route)),
            _ => None,
        }
    }

    /// The route of the trial under way (evaluation watches it).
    pub fn trial_route(&self) -> Option<&Route> {
        match &self.mode {
            Mode::Trial { route, .. } => Some(route),
            _ => None,
        }
    }

    /// The settings.
    pub fn config(&self) -> &MachineConfig {
        &self.config
    }

    /// What the machine is doing.
    pub fn phase(&self) -> Phase {
        match &self.mode {
            Mode::Calibrating(_) => Phase::Calibrating,
            Mode::Exploring => Phase::Exploring,
            Mode::Holding => Phase::Holding,
            Mode::Trial { id, .. } => Phase::Trial(*id),
        }
    }

    /// Steps one frame.
    pub fn frame(&mut self, frame: &Frame<'_>) -> Result<Reply, MachineError> {
        if let Mode::Calibrating(drive) = &mut self.mode {
            let input = frame.input(0, self.config.rate_hz, self.config.wheel_base_m);
            let step = drive.step(&input);
            let mut reply = Reply::still();
            reply.left_mps = step.left_mps;
            reply.right_mps = step.right_mps;
            if step.done {
                let calibration = drive.calibration()?;
                let config = self.config.learner.clone().calibrated(&calibration);
                let empty = ViewGraph::new(self.learner.graph().ring_len());
                let graph =
                    std::mem::replace(&mut self.learner, Learner::new(config.clone(), empty));
                self.learner = Learner::new(config.clone(), graph.into_graph());
                self.config.learner = config;
                self.mode = Mode::Exploring;
                self.explore_from = Some(frame.seq + 1);
                reply.calibrated = Some(Box::new(calibration));
            }
            return Ok(reply);
        }
        let origin = *self.explore_from.get_or_insert(frame.seq);
        let input = frame.input(origin, self.config.rate_hz, self.config.wheel_base_m);
        let until = origin.saturating_add(self.config.explore_frames);
        let mut explored = false;
        let exploring_from = (!self.announced).then(|| {
            self.announced = true;
            origin
        });
        if matches!(self.mode, Mode::Exploring) && frame.seq >= until {
            // A restart after exploration had ended: the graph is as it was saved.
            self.mode = Mode::Holding;
            explored = true;
        }
        let mut reply = match &mut self.mode {
            Mode::Exploring => {
                let step = self.learner.step(&input)?;
                if let Some(p) = frame.pose {
                    for e in &step.events {
                        if let Event::NodeAdded(n) = *e {
                            self.learner.record_pose(n, p)?;
                        }
                    }
                }
                // Components only on frames that change the graph (most change nothing).
                let components = if step.events.is_empty() {
                    Vec::new()
                } else {
                    self.learner.graph().components()
                };
                let changes = step
                    .events
                    .iter()
                    .map(|&event| {
                        let first = match event {
                            Event::NodeAdded(n) | Event::NewComponent(n) => n,
                            Event::LinkAdded(a, _) | Event::NonLink(a, _) => a,
                        };
                        Change {
                            event,
                            component: components.get(first as usize).copied().unwrap_or(first),
                        }
                    })
                    .collect();
                if frame.seq + 1 >= until {
                    self.mode = Mode::Holding;
                    explored = true;
                }
                Reply {
                    left_mps: step.left_mps,
                    right_mps: step.right_mps,
                    goal: step.goal,
                    changes,
                    report: None,
                    explored: false,
                    calibrated: None,
                    exploring_from: None,
                }
            }
            Mode::Trial {
                id,
                route,
                start_seq,
            } if frame.seq >= *start_seq => {
                let step = route.step(self.learner.graph(), &input)?;
                let report = step.end.map(|end| Report::of(*id, end.into(), route));
                if report.is_some() {
                    self.given_up.record(route);
                    self.last_report = report;
                    self.mode = Mode::Holding;
                }
                Reply {
                    left_mps: step.left_mps,
                    right_mps: step.right_mps,
                    goal: step.goal,
                    changes: Vec::new(),
                    report,
                    explored: false,
                    calibrated: None,
                    exploring_from: None,
                }
            }
            Mode::Holding | Mode::Trial { .. } | Mode::Calibrating(_) => Reply::still(),
        };
        reply.explored = explored;
        reply.exploring_from = exploring_from;
        Ok(reply)
    }

    /// Takes a trial request: refused while exploring or for nodes the graph lacks; a
    /// repeat of the trial under way or of the one just ended is answered with its
    /// report again.
    pub fn command(&mut self, request: &TrialRequest) -> CommandReply {
        let refuse = |why: String| CommandReply::refusal(request.trial, why);
        let started = |route: &Route| Report::of(request.trial, TrialState::Started, route);
        match &self.mode {
            Mode::Calibrating(_) => return refuse("the calibration has not ended".into()),
            Mode::Exploring => return refuse("exploration has not ended".into()),
            Mode::Trial { id, route, .. } if *id == request.trial => {
                return CommandReply {
                    goal: None,
                    report: started(route),
                    refused: None,
                };
            }
            _ => {}
        }
        if let Some(r) = self.last_report.filter(|r| r.trial == request.trial) {
            return CommandReply {
                goal: None,
                report: r,
                refused: None,
            };
        }
        let graph = self.learner.graph();
        let config = self.config.learner.clone();
        let route = match request.trial_kind {
            Trial::Home { target } => Route::home(graph, target, config),
            Trial::Navigate { from, .. } if graph.node(from).is_none() => {
                return refuse(format!("the graph has no node {from}"));
            }
            Trial::Navigate { from, target } => {
                Route::navigate(graph, from, target, config, &self.given_up)
            }
            Trial::Goto { target } => Route::goto(graph, target, config, &self.given_up),
        };
        let route = match route {
            Ok(r) => r,
            Err(e) => return refuse(e.to_string()),
        };
        let reply = CommandReply {
            goal: route.first_goal(graph),
            report: started(&route),
            refused: None,
        };
        self.mode = Mode::Trial {
            id: request.trial,
            route: Box::new(route),
            start_seq: request.start_seq,
        };
        reply
    }
}

/// A frame the join has completed.
#[derive(Debug, Clone)]
pub struct Joined {
    /// Sequence number.
    pub seq: u64,
    /// The ring view.
    pub ring: Vec<f32>,
    /// The home vector (`None`: inactive).
    pub vector: Option<VectorIn>,
    /// The vector's header: the hop trace the answer continues.
    pub vector_header: Header,
    /// The sensors.
    pub sensors: SensorReading,
    /// The true pose, where the join waits for one.
    pub pose: Option<[f64; 3]>,
}

impl Joined {
    /// The frame for [`Machine::frame`].
    pub fn frame(&self) -> Frame<'_> {
        Frame {
            seq: self.seq,
            ring: &self.ring,
            vector: self.vector,
            sensors: &self.sensors,
            pose: self.pose,
        }
    }
}

#[derive(Debug, Default)]
struct Partial {
    ring: Option<Vec<f32>>,
    vector: Option<(Option<VectorIn>, Header)>,
    sensors: Option<SensorReading>,
    pose: Option<[f64; 3]>,
}

/// Joins the ring, the home vector, the sensors (and, when asked, the pose) of one
/// sequence number into a frame. Frames far behind the newest — which a restart
/// upstream left incomplete — are dropped.
#[derive(Debug)]
pub struct FrameJoin {
    frames: BTreeMap<u64, Partial>,
    with_pose: bool,
    dropped: u64,
}

/// How far behind the newest sequence number an incomplete frame is kept.
const JOIN_WINDOW: u64 = 64;

impl FrameJoin {
    /// A join; with `with_pose`, each frame waits for its true pose too.
    pub fn new(with_pose: bool) -> FrameJoin {
        FrameJoin {
            frames: BTreeMap::new(),
            with_pose,
            dropped: 0,
        }
    }

    /// A ring for frame `seq`.
    pub fn ring(&mut self, seq: u64, ring: &[f32]) {
        self.frames.entry(seq).or_default().ring = Some(ring.to_vec());
    }

    /// A `homing/vector` sample.
    pub fn vector(&mut self, v: &HomingVector) {
        self.frames.entry(v.header.seq).or_default().vector =
            Some((VectorIn::from_message(v), v.header));
    }

    /// A `robot/sensors` sample.
    pub fn sensors(&mut self, s: &SensorReading) {
        self.frames.entry(s.header.seq).or_default().sensors = Some(*s);
    }

    /// A true pose for frame `seq` (kept only when the join waits for poses).
    pub fn pose(&mut self, seq: u64, pose: [f64; 3]) {
        if self.with_pose {
            self.frames.entry(seq).or_default().pose = Some(pose);
        }
    }

    /// The frames now complete, oldest first.
    pub fn take_ready(&mut self) -> Vec<Joined> {
        let ready: Vec<u64> = self
            .frames
            .iter()
            .filter(|(_, f)| {
                f.ring.is_some()
                    && f.vector.is_some()
                    && f.sensors.is_some()
                    && (!self.with_pose || f.pose.is_some())
            })
            .map(|(k, _)| *k)
            .collect();
        let mut out = Vec::with_capacity(ready.len());
        for seq in ready {
            if let Some(Partial {
                ring: Some(ring),
                vector: Some((vector, vector_header)),
                sensors: Some(sensors),
                pose,
            }) = self.frames.remove(&seq)
            {
                out.push(Joined {
                    seq,
                    ring,
                    vector,
                    vector_header,
                    sensors,
                    pose,
                });
            }
        }
        if let Some(&newest) = self.frames.keys().next_back() {
            let before = self.frames.len();
            self.frames.retain(|&k, _| k + JOIN_WINDOW > newest);
            self.dropped += (before - self.frames.len()) as u64;
        }
        out
    }

    /// Frames dropped incomplete so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Strategy;

    fn machine(explore_s: f64) -> Machine {
        let learner =
            LearnerConfig::new(0.1, 0.07, Strategy::parse("default").expect("strategy"), 1);
        Machine::new(
            MachineConfig::new(learner, 10.0, explore_s),
            ViewGraph::new(8),
        )
    }

    #[test]
    fn a_restart_after_exploration_announces_it_once_and_holds() {
        let learner =
            LearnerConfig::new(0.1, 0.07, Strategy::parse("default").expect("strategy"), 1);
        // Exploration had started at frame 0 and lasts 10 frames: frame 50 is after it.
        let mut m = Machine::resume(MachineConfig::new(learner, 10.0, 1.0), ViewGraph::new(8), 0);
        let sensors = SensorReading::at_rest(Header::new(0, 0));
        let ring = [0.5f32; 8];
        let f = |seq| Frame {
            seq,
            ring: &ring,
            vector: None,
            sensors: &sensors,
            pose: None,
        };
        let first = m.frame(&f(50)).expect("step");
        assert!(first.explored);
        assert_eq!((first.left_mps, first.right_mps), (0.0, 0.0));
        assert!(!m.frame(&f(51)).expect("step").explored);
        assert_eq!(m.phase(), Phase::Holding);
    }

    #[test]
    fn the_calibration_drive_comes_first_and_exploration_counts_from_its_end() {
        let learner =
            LearnerConfig::uncalibrated(0.07, Strategy::parse("default").expect("strategy"), 1);
        let config = MachineConfig::new(learner, 10.0, 2.0).calibrating(Calibrate {
            segments: 4,
            learned: false,
        });
        let mut m = Machine::new(config, ViewGraph::new(8));
        assert_eq!(m.phase(), Phase::Calibrating);
        let refused = m.command(&TrialRequest {
            trial: 1,
            start_seq: 0,
            trial_kind: Trial::Home { target: 0 },
        });
        assert_eq!(
            refused.refused.as_deref(),
            Some("the calibration has not ended")
        );
        // An ideal body under the wheels, a ring that changes with the distance driven.
        let mut sensors = SensorReading::at_rest(Header::new(0, 0));
        let (mut calibrated_at, mut from, mut explored_at) = (None, None, None);
        for seq in 0..5000u64 {
            sensors.header.seq = seq;
            let d = 0.5 * (sensors.left_odometry_m + sensors.right_odometry_m);
            let ring: Vec<f32> = (0..8).map(|i| (i as f64 + 30.0 * d).sin() as f32).collect();
            let reply = m
                .frame(&Frame {
                    seq,
                    ring: &ring,
                    vector: None,
                    sensors: &sensors,
                    pose: None,
                })
                .expect("step");
            if let Some(c) = &reply.calibrated {
                assert!(calibrated_at.is_none(), "calibrated once");
                assert_eq!(c.pairs, 8, "two pairs per segment");
                assert!(c.threshold > 0.0);
                calibrated_at = Some(seq);
            }
            if let Some(f) = reply.exploring_from {
                assert!(from.is_none(), "said once");
                from = Some(f);
                assert_eq!(m.phase(), Phase::Exploring);
            }
            if reply.explored {
                explored_at = Some(seq);
                break;
            }
            sensors.left_odometry_m += 0.1 * reply.left_mps;
            sensors.right_odometry_m += 0.1 * reply.right_mps;
        }
        let c = calibrated_at.expect("the drive ended");
        assert_eq!(from, Some(c + 1), "exploration starts on the next frame");
        // Two simulated seconds of exploration from there: frames c+1 … c+20.
        assert_eq!(explored_at, Some(c + 20));
        assert_eq!(m.phase(), Phase::Holding);
        // The learner runs the drive's threshold.
        assert!(m.config().learner.close > 0.0);
        for n in m.graph().nodes() {
            assert!(
                n.t_s < 2.0,
                "node times count from the start of exploration"
            );
        }
    }

    #[test]
    fn links_given_up_by_an_earlier_process_are_planned_round() {
        // A chain 0 – 1 – 2 – 3 with a shortcut 0 – 3.
        let mut g = ViewGraph::new(16);
        for k in 0..4 {
            g.add_node(&crate::test_ring(k), k as f64, None)
                .expect("node");
        }
        for (a, b) in [(0, 1), (1, 2), (2, 3), (0, 3)] {
            g.add_edge(a, b, crate::EdgeKind::Link).expect("link");
        }
        let learner =
            LearnerConfig::new(0.1, 0.07, Strategy::parse("default").expect("strategy"), 1);
        let first_hop = |given_up: Option<&GivenUp>| {
            let mut m =
                Machine::for_trials(MachineConfig::new(learner.clone(), 10.0, 1.0), g.clone());
            if let Some(given_up) = given_up {
                m.remember_given_up(given_up.clone());
            }
            let reply = m.command(&TrialRequest {
                trial: 1,
                start_seq: 0,
                trial_kind: Trial::Navigate { from: 0, target: 3 },
            });
            match reply.goal {
                Some(GoalOut::Home { id, .. }) => id,
                other => panic!("no first hop: {other:?} ({:?})", reply.refused),
            }
        };
        assert_eq!(first_hop(None), 3, "a fresh process takes the shortcut");
        let mut given_up = GivenUp::default();
        given_up.give_up(0, 3);
        let kept = GivenUp::from_json(&given_up.to_json().expect("json")).expect("parse");
        assert_eq!(first_hop(Some(&kept)), 1, "round the link given up before");
    }

    #[test]
    fn requests_while_exploring_are_refused() {
        let mut m = machine(10.0);
        let r = m.command(&TrialRequest {
            trial: 1,
            start_seq: 0,
            trial_kind: Trial::Home { target: 0 },
        });
        assert_eq!(r.report.state, TrialState::Refused);
        assert_eq!(r.refused.as_deref(), Some("exploration has not ended"));
    }

    #[test]
    fn the_join_completes_frames_and_drops_stale_ones() {
        let mut j = FrameJoin::new(false);
        let mut s = SensorReading::at_rest(Header::new(0, 0));
        j.ring(3, &[1.0; 4]);
        s.header.seq = 3;
        j.sensors(&s);
        assert!(j.take_ready().is_empty(), "no vector yet");
        let mut v = HomingVector::inactive(Header::new(3, 0));
        v.header.seq = 3;
        j.vector(&v);
        let ready = j.take_ready();
        assert_eq!(ready.len(), 1);
        assert_eq!(ready[0].seq, 3);
        assert_eq!(ready[0].vector, None);
        j.ring(10, &[1.0; 4]);
        j.ring(10 + JOIN_WINDOW, &[1.0; 4]);
        j.take_ready();
        assert_eq!(j.frames.len(), 1, "frame 10 is too far behind");
        assert_eq!(j.dropped(), 1);
    }
}
