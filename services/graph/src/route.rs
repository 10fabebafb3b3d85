//! Trials on a learned graph as a step function: one homing run to a node (the link
//! test) and a planned route, node to node (navigation). The in-process harness and the
//! graph process drive the very same [`Route`], one frame at a time.
//!
//! Navigation plans the shortest path of links, then homes node to node. A hop gets one
//! retry; then its link is given up, the robot finds the node whose snapshot is nearest
//! its view (place recognition), homes to it and plans again from there, six plans at
//! most. Links given up are remembered beyond the route ([`GivenUp`]): later routes
//! plan round them unless the detour costs more than [`GIVEN_UP_COST`] links a time
//! given up — a map that learns where its links fail, from the robot's own homing
//! (never the true pose). With no way left but through links given up on this route,
//! they are tried again.
//!
//! A route can also start from wherever the robot stands ([`Route::goto`]): the
//! [`crate::place::Localizer`] finds the start node from the view (homing to it first
//! when the view is only near it), then the route plans; a localisation that
//! recognises nothing starts again from where its moves ended, up to
//! [`LOCALIZE_TRIES`] in a row. While a hop is under way, a
//! jump of the view from one frame to the next (whatever it jumps to: a place carried
//! to can look like an end of the hop), or a view that fits neither end of the hop's
//! link for [`MISFIT_FRAMES`] frames in a row, means the robot is no longer where the
//! route thinks (it was carried off, or slid): the route re-localises and plans again
//! from the place it finds.

use std::collections::BTreeSet;

use crate::graph::{EdgeKind, GraphError, ViewGraph};
use crate::learner::{GoalOut, HomeRun, HomeState, Input, LearnerConfig};
use crate::place::{LocalizeStep, Localizer, Place};

/// How a route ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteEnd {
    /// The robot judged itself at the target.
    Arrived,
    /// A single homing run ran out of time.
    TimedOut,
    /// No path of links to the target is left.
    NoPath,
    /// A hop and the way back to a known node both failed.
    Lost,
    /// The view matched no node: the route could not start (or go on).
    NotRecognised,
}

/// One frame's output of a [`Route`].
#[derive(Debug, Clone, PartialEq)]
pub struct RouteStep {
    /// Left wheel, m/s.
    pub left_mps: f64,
    /// Right wheel, m/s.
    pub right_mps: f64,
    /// A goal for homing, when it changes.
    pub goal: Option<GoalOut>,
    /// Set once the route has ended (and on every step after).
    pub end: Option<RouteEnd>,
}

/// Plans a route can make before it gives up.
const MAX_PLANS: u32 = 6;
/// Homing runs a hop gets before its link is given up.
const HOP_TRIES: u32 = 2;
/// Nearest snapshots tried when lost.
const RECOVERY_CANDIDATES: usize = 3;
/// Frames in a row whose view fits neither end of the hop's link before the route
/// re-localises (a third of a second at 30 Hz: a hop's views stay close to one end or
/// the other, so only a robot carried off sees that many).
pub const MISFIT_FRAMES: u32 = 10;
/// A view fits a node when its aligned distance is below this many times the close
/// threshold: along a link, the view is never much further from both ends than one
/// classifier step.
const FIT_RATIO: f32 = 1.5;
/// A view that differs from the last frame's by more than the close threshold has
/// jumped: a frame's motion changes the view by a small fraction of what t_d does, so
/// only a robot carried off (or a camera knocked) sees that.
const JUMP_RATIO: f32 = 1.0;
/// Re-localisations a route makes at most.
const MAX_RELOCALISATIONS: u32 = 3;
/// Localisations in a row that recognise nothing before the route gives up: each starts
/// afresh from where the last one's moves ended, with other views.
pub const LOCALIZE_TRIES: u32 = 3;

/// What a link costs a plan, in links, for each time a route gave it up (on top of its
/// own one): a link given up once is still taken when going round it costs more than
/// this many links.
pub const GIVEN_UP_COST: u32 = 4;

/// Links routes gave up (their hop failed twice), and how many times: the navigation
/// experience a graph process keeps between trials, so that a link that fails is
/// planned round next time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GivenUp {
    count: std::collections::BTreeMap<(u64, u64), u32>,
}

impl GivenUp {
    /// Takes in the links `route` gave up.
    pub fn record(&mut self, route: &Route) {
        for &(a, b) in &route.avoid_all {
            self.give_up(a, b);
        }
    }

    /// Counts link `a`–`b` given up once more.
    pub fn give_up(&mut self, a: u64, b: u64) {
        let times = self.count.entry((a.min(b), a.max(b))).or_default();
        *times = times.saturating_add(1);
    }

    /// Times link `a`–`b` was given up.
    pub fn times(&self, a: u64, b: u64) -> u32 {
        self.count.get(&(a.min(b), a.max(b))).copied().unwrap_or(0)
    }

    /// Links given up at least once.
    pub fn len(&self) -> usize {
        self.count.len()
    }

    /// The links given up, `(a, b, times)` with `a < b`, in order.
    pub fn links(&self) -> impl Iterator<Item = (u64, u64, u32)> + '_ {
        self.count.iter().map(|(&(a, b), &times)| (a, b, times))
    }

    /// Times any link was given up, in all.
    pub fn total(&self) -> u64 {
        self.count.values().map(|&t| u64::from(t)).sum()
    }

    /// Whether no link was ever given up.
    pub fn is_empty(&self) -> bool {
        self.count.is_empty()
    }

    /// What link `a`–`b` costs a plan.
    fn cost(&self, a: u64, b: u64) -> u32 {
        GIVEN_UP_COST
            .saturating_mul(self.times(a, b))
            .saturating_add(1)
    }

    /// The counts as the graph process keeps them in `given-up.json` (docs/formats.md):
    /// `{"given_up": [{"a": 3, "b": 7, "times": 2}, …]}`, links in order, `a < b`.
    pub fn to_json(&self) -> serde_json::Result<String> {
        let file = GivenUpFile {
            given_up: self
                .links()
                .map(|(a, b, times)| GivenUpLink { a, b, times })
                .collect(),
        };
        serde_json::to_string(&file)
    }

    /// The counts of [`GivenUp::to_json`]'s text; why not, for text that does not parse
    /// or names a link twice, a link from a node to itself or a count of 0.
    pub fn from_json(text: &str) -> Result<GivenUp, String> {
        let file: GivenUpFile = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let mut given_up = GivenUp::default();
        for GivenUpLink { a, b, times } in file.given_up {
            if a == b {
                return Err(format!("link {a}–{b} joins a node to itself"));
            }
            if times == 0 {
                return Err(format!("link {a}–{b} given up 0 times"));
            }
            if given_up.count.insert((a.min(b), a.max(b)), times).is_some() {
                return Err(format!("link {a}–{b} is named twice"));
            }
        }
        Ok(given_up)
    }

    /// Whether every link given up is a link of `graph`; why not, for the first that is
    /// not (a `given-up.json` kept beside another graph would plan round links this one
    /// does not have, and not round the ones it gave up).
    pub fn check(&self, graph: &ViewGraph) -> Result<(), String> {
        match self
            .links()
            .find(|&(a, b, _)| !graph.has(a, b, EdgeKind::Link))
        {
            Some((a, b, _)) => Err(format!(
                "link {a}–{b} is not a link of the graph beside it ({} nodes, {} links)",
                graph.node_count(),
                graph.link_count()
            )),
            None => Ok(()),
        }
    }
}

/// `given-up.json`: the links given up, each once.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct GivenUpFile {
    given_up: Vec<GivenUpLink>,
}

/// A link of `given-up.json` and the times it was given up.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct GivenUpLink {
    a: u64,
    b: u64,
    times: u32,
}

#[derive(Debug, Clone)]
struct Leg {
    run: HomeRun,
    deadline_s: Option<f64>,
}

#[derive(Debug, Clone)]
enum State {
    /// Plan from `at` on this frame.
    Plan,
    /// Homing to `path[index]`, try `tries` (from 1).
    Hop {
        path: Vec<u64>,
        index: usize,
        tries: u32,
        leg: Leg,
    },
    /// Lost: homing to `candidates[index]` to find a known place.
    Recover {
        candidates: Vec<u64>,
        index: usize,
        leg: Leg,
    },
    /// A single homing run (the link test).
    Single {
        leg: Leg,
    },
    /// Finding the node the robot is at from its views; `frames` so far.
    Localize {
        filter: Box<Localizer>,
        frames: u32,
    },
    Done(RouteEnd),
}

impl State {
    /// A fresh localisation over `graph`, `frames` already counted towards it.
    fn localize(graph: &ViewGraph, config: LearnerConfig, frames: u32) -> State {
        State::Localize {
            filter: Box::new(Localizer::new(graph, config)),
            frames,
        }
    }
}

/// A trial under way: see the module documentation.
#[derive(Debug, Clone)]
pub struct Route {
    config: LearnerConfig,
    target: u64,
    at: u64,
    avoid: BTreeSet<(u64, u64)>,
    /// Every link this route gave up (`avoid` is forgiven when it cuts the way).
    avoid_all: BTreeSet<(u64, u64)>,
    /// Links earlier routes gave up.
    given_up: GivenUp,
    plans: u32,
    replans: u32,
    driven_m: f64,
    last_odometry: Option<f64>,
    state: State,
    cancelled: bool,
    start: Option<u64>,
    located: Option<u64>,
    misfits: u32,
    /// Localisations in a row that recognised nothing.
    unrecognised: u32,
    last_ring: Option<Vec<f32>>,
    relocalised: u32,
    localize_frames: u32,
}

impl Route {
    /// Navigation on `graph` from node `from` (where the robot stands) to node
    /// `target`, planned at once, round the links earlier routes gave up.
    pub fn navigate(
        graph: &ViewGraph,
        from: u64,
        target: u64,
        config: LearnerConfig,
        given_up: &GivenUp,
    ) -> Result<Route, GraphError> {
        let mut route = Route::new(from, target, config, State::Plan);
        route.given_up = given_up.clone();
        route.state = route.plan(graph)?.0;
        // The cancel `plan` may have issued is the first step's to send.
        route.cancelled = false;
        Ok(route)
    }

    /// One homing run to node `target` of `graph`, with no retry: the link test.
    pub fn home(
        graph: &ViewGraph,
        target: u64,
        config: LearnerConfig,
    ) -> Result<Route, GraphError> {
        let ring = &graph.node(target).ok_or(GraphError::NoNode(target))?.ring;
        let leg = Leg {
            run: HomeRun::new(target, ring, config.clone()),
            deadline_s: None,
        };
        Ok(Route::new(target, target, config, State::Single { leg }))
    }

    /// Navigation to node `target` of `graph` from wherever the robot stands: the start
    /// node is found from the view first (place recognition), then the route plans
    /// (round the links earlier routes gave up).
    pub fn goto(
        graph: &ViewGraph,
        target: u64,
        config: LearnerConfig,
        given_up: &GivenUp,
    ) -> Result<Route, GraphError> {
        graph.node(target).ok_or(GraphError::NoNode(target))?;
        let localize = State::localize(graph, config.clone(), 0);
        let mut route = Route::new(target, target, config, State::Plan);
        route.given_up = given_up.clone();
        route.state = localize;
        route.start = None;
        route.located = None;
        Ok(route)
    }

    fn new(at: u64, target: u64, config: LearnerConfig, state: State) -> Route {
        Route {
            config,
            target,
            at,
            avoid: BTreeSet::new(),
            avoid_all: BTreeSet::new(),
            given_up: GivenUp::default(),
            plans: 0,
            replans: 0,
            driven_m: 0.0,
            last_odometry: None,
            state,
            cancelled: false,
            start: Some(at),
            located: Some(at),
            misfits: 0,
            unrecognised: 0,
            last_ring: None,
            relocalised: 0,
            localize_frames: 0,
        }
    }

    /// The node the route started from: given, or recognised (`None` while localising,
    /// or when the view matched none).
    pub fn start(&self) -> Option<u64> {
        self.start
    }

    /// The node the route last found itself at (given or recognised); `None` while
    /// localising.
    pub fn located(&self) -> Option<u64> {
        match self.state {
            State::Localize { .. } => None,
            _ => self.located,
        }
    }

    /// The node the route is homing to now, if any.
    pub fn toward(&self) -> Option<u64> {
        match &self.state {
            State::Hop { path, index, .. } => path.get(*index).copied(),
            State::Recover {
                candidates, index, ..
            } => candidates.get(*index).copied(),
            State::Single { leg } => Some(leg.run.target()),
            State::Plan | State::Localize { .. } | State::Done(_) => None,
        }
    }

    /// Times the route found its views no longer fitted and re-localised.
    pub fn relocalised(&self) -> u32 {
        self.relocalised
    }

    /// Frames the last localisation took, from the first frame of misfit (or of the
    /// route) to the decision.
    pub fn localize_frames(&self) -> u32 {
        self.localize_frames
    }

    /// The target node.
    pub fn target(&self) -> u64 {
        self.target
    }

    /// Links given up and replanned round so far.
    pub fn replans(&self) -> u32 {
        self.replans
    }

    /// Distance driven so far by wheel odometry, m.
    pub fn driven_m(&self) -> f64 {
        self.driven_m
    }

    /// How the route ended, if it has.
    pub fn end(&self) -> Option<RouteEnd> {
        match self.state {
            State::Done(e) => Some(e),
            _ => None,
        }
    }

    /// The goal to send before the route's first frame, so that homing has it for
    /// that frame: the first node to home to.
    pub fn first_goal(&self, graph: &ViewGraph) -> Option<GoalOut> {
        let to = match &self.state {
            State::Single { leg } | State::Hop { leg, .. } => leg.run.target(),
            _ => return None,
        };
        graph.node(to).map(|n| GoalOut::Home {
            id: n.id,
            snapshot: n.ring.clone(),
        })
    }

    fn leg(&self, graph: &ViewGraph, to: u64) -> Result<(Leg, GoalOut), GraphError> {
        let node = graph.node(to).ok_or(GraphError::NoNode(to))?;
        Ok((
            Leg {
                run: HomeRun::new(to, &node.ring, self.config.clone()),
                deadline_s: None,
            },
            GoalOut::Home {
                id: to,
                snapshot: node.ring.clone(),
            },
        ))
    }

    fn track(&mut self, input: &Input<'_>) {
        if let Some(o) = self.last_odometry {
            self.driven_m += (input.odometry_m - o).abs();
        }
        self.last_odometry = Some(input.odometry_m);
    }

    /// One frame.
    pub fn step(&mut self, graph: &ViewGraph, input: &Input<'_>) -> Result<RouteStep, GraphError> {
        self.track(input);
        let still = |goal, end| RouteStep {
            left_mps: 0.0,
            right_mps: 0.0,
            goal,
            end,
        };
        // Each pass either drives, or changes state and sends a goal (standing still
        // this frame: the vector for the new goal comes with the next one).
        let state = std::mem::replace(&mut self.state, State::Done(RouteEnd::Lost));
        let (next, out) = match state {
            State::Done(end) => {
                let goal = (!self.cancelled).then_some(GoalOut::Cancel);
                self.cancelled = true;
                (State::Done(end), still(goal, Some(end)))
            }
            State::Plan => self.plan(graph)?,
            State::Single { mut leg } => match self.drive(&mut leg, input)? {
                Some(HomeState::Driving(l, r)) => (State::Single { leg }, drive(l, r)),
                Some(HomeState::Arrived) => self.finish(RouteEnd::Arrived),
                None => self.finish(RouteEnd::TimedOut),
            },
            State::Hop {
                ref path, index, ..
            } if self.misfit(graph, path, index, input)? => {
                if self.relocalised >= MAX_RELOCALISATIONS {
                    self.finish(RouteEnd::Lost)
                } else {
                    self.relocalised += 1;
                    // The frames of misfit so far count towards the localisation's.
                    let next = State::localize(graph, self.config.clone(), self.misfits);
                    (next, still(Some(GoalOut::Cancel), None))
                }
            }
            State::Localize { mut filter, frames } => {
                let frames = frames + 1;
                match filter.step(graph, input)? {
                    LocalizeStep::Drive(l, r) => (State::Localize { filter, frames }, drive(l, r)),
                    LocalizeStep::Decided(place) => {
                        self.localize_frames = frames;
                        self.misfits = 0;
                        // The views of the localisation's moves were not compared: the
                        // next hop's first view must not count as a jump from the last
                        // one before it.
                        self.last_ring = None;
                        if matches!(place, Place::At(_) | Place::Near(_)) {
                            self.unrecognised = 0;
                        }
                        match place {
                            Place::At(k) => {
                                self.at = k;
                                self.located = Some(k);
                                self.start.get_or_insert(k);
                                self.plan(graph)?
                            }
                            Place::Near(k) => {
                                self.located = Some(k);
                                self.start.get_or_insert(k);
                                self.try_candidate(graph, vec![k], 0)?
                            }
                            Place::Ambiguous | Place::NotRecognised
                                if self.unrecognised + 1 < LOCALIZE_TRIES =>
                            {
                                self.unrecognised += 1;
                                // Other random turns than the last try's.
                                let config = LearnerConfig {
                                    seed: self
                                        .config
                                        .seed
                                        .wrapping_add(u64::from(self.unrecognised)),
                                    ..self.config.clone()
                                };
                                (State::localize(graph, config, frames), still(None, None))
                            }
                            Place::Ambiguous | Place::NotRecognised => {
                                self.finish(RouteEnd::NotRecognised)
                            }
                        }
                    }
                }
            }
            State::Hop {
                path,
                index,
                tries,
                mut leg,
            } => match self.drive(&mut leg, input)? {
                Some(HomeState::Driving(l, r)) => (
                    State::Hop {
                        path,
                        index,
                        tries,
                        leg,
                    },
                    drive(l, r),
                ),
                Some(HomeState::Arrived) if index + 1 == path.len() => {
                    self.finish(RouteEnd::Arrived)
                }
                Some(HomeState::Arrived) => {
                    let (leg, goal) = self.leg(graph, path[index + 1])?;
                    let next = State::Hop {
                        path,
                        index: index + 1,
                        tries: 1,
                        leg,
                    };
                    (next, still(Some(goal), None))
                }
                None if tries < HOP_TRIES => {
                    let (leg, goal) = self.leg(graph, path[index])?;
                    let next = State::Hop {
                        path,
                        index,
                        tries: tries + 1,
                        leg,
                    };
                    (next, still(Some(goal), None))
                }
                None => {
                    let (from, to) = (path[index - 1], path[index]);
                    self.avoid.insert((from.min(to), from.max(to)));
                    self.avoid_all.insert((from.min(to), from.max(to)));
                    self.replans += 1;
                    self.recover(graph, input)?
                }
            },
            State::Recover {
                candidates,
                index,
                mut leg,
            } => match self.drive(&mut leg, input)? {
                Some(HomeState::Driving(l, r)) => (
                    State::Recover {
                        candidates,
                        index,
                        leg,
                    },
                    drive(l, r),
                ),
                Some(HomeState::Arrived) => {
                    self.at = candidates[index];
                    self.plan(graph)?
                }
                None => self.try_candidate(graph, candidates, index + 1)?,
            },
        };
        self.state = next;
        Ok(out)
    }

    /// Whether the robot is no longer on the hop from `path[index − 1]` to
    /// `path[index]`: the view jumped from the last frame's (even to one that fits an
    /// end: carried to a place that looks like it), or fits neither end for the
    /// [`MISFIT_FRAMES`]-th frame in a row.
    fn misfit(
        &mut self,
        graph: &ViewGraph,
        path: &[u64],
        index: usize,
        input: &Input<'_>,
    ) -> Result<bool, GraphError> {
        let distance = |a: &[f32], b: &[f32]| {
            Ok::<f32, GraphError>(vg_vision::view::aligned_distance(a, b)?.0)
        };
        let jumped = match self.last_ring.replace(input.ring.to_vec()) {
            Some(last) => distance(&last, input.ring)? > JUMP_RATIO * self.config.close,
            None => false,
        };
        let limit = FIT_RATIO * self.config.close;
        let mut fits = false;
        for id in [path[index.saturating_sub(1)], path[index]] {
            let node = graph.node(id).ok_or(GraphError::NoNode(id))?;
            fits |= distance(&node.ring, input.ring)? < limit;
        }
        self.misfits = if fits { 0 } else { self.misfits + 1 };
        Ok(self.misfits >= MISFIT_FRAMES || jumped)
    }

    /// Steps the leg's homing run; `None` once its time (the configuration's homing
    /// budget, from the leg's first frame) is up.
    fn drive(&self, leg: &mut Leg, input: &Input<'_>) -> Result<Option<HomeState>, GraphError> {
        let deadline = *leg
            .deadline_s
            .get_or_insert_with(|| input.t_s + self.config.home_budget_s());
        if input.t_s >= deadline {
            return Ok(None);
        }
        leg.run.step(input).map(Some)
    }

    fn finish(&mut self, end: RouteEnd) -> (State, RouteStep) {
        self.cancelled = true;
        (
            State::Done(end),
            RouteStep {
                left_mps: 0.0,
                right_mps: 0.0,
                goal: Some(GoalOut::Cancel),
                end: Some(end),
            },
        )
    }

    fn plan(&mut self, graph: &ViewGraph) -> Result<(State, RouteStep), GraphError> {
        if self.plans >= MAX_PLANS {
            return Ok(self.finish(RouteEnd::Lost));
        }
        self.plans += 1;
        // Links given up cut the graph: with no other way left, they are tried again
        // (a hop that failed once — started off its node, or pushed off by a wall — may
        // well succeed from the node recovery found).
        let cost = |a, b| self.given_up.cost(a, b);
        let mut path = graph.path_costed(self.at, self.target, &self.avoid, cost);
        if path.is_none() && !self.avoid.is_empty() {
            path = graph.path_costed(self.at, self.target, &BTreeSet::new(), cost);
            if path.is_some() {
                self.avoid.clear();
            }
        }
        let Some(path) = path else {
            return Ok(self.finish(RouteEnd::NoPath));
        };
        if path.len() < 2 {
            return Ok(self.finish(RouteEnd::Arrived));
        }
        let (leg, goal) = self.leg(graph, path[1])?;
        let next = State::Hop {
            path,
            index: 1,
            tries: 1,
            leg,
        };
        Ok((
            next,
            RouteStep {
                left_mps: 0.0,
                right_mps: 0.0,
                goal: Some(goal),
                end: None,
            },
        ))
    }

    /// Lost: the nearest snapshots to this frame's view, in the target's component, that
    /// the learned classifier (where the configuration has one) confirms close.
    fn recover(
        &mut self,
        graph: &ViewGraph,
        input: &Input<'_>,
    ) -> Result<(State, RouteStep), GraphError> {
        let mut found = graph.index().within(input.ring, 1.5 * self.config.close)?;
        if found.is_empty() {
            found.extend(graph.index().nearest(input.ring)?);
        }
        let components = graph.components();
        let component = |id: u64| components.get(id as usize).copied();
        let grid = vg_vision::homing::HomingGrid::for_ring(graph.ring_len());
        let mut candidates = Vec::new();
        for m in &found {
            let id = m.index as u64;
            if candidates.len() == RECOVERY_CANDIDATES || component(id) != component(self.target) {
                continue;
            }
            let confirmed = match (&self.config.learned, graph.node(id)) {
                (Some(model), Some(node)) => {
                    crate::learner::learned_close(model, &node.ring, input.ring, &grid)?
                }
                _ => true,
            };
            if confirmed {
                candidates.push(id);
            }
        }
        self.try_candidate(graph, candidates, 0)
    }

    fn try_candidate(
        &mut self,
        graph: &ViewGraph,
        candidates: Vec<u64>,
        index: usize,
    ) -> Result<(State, RouteStep), GraphError> {
        let Some(&to) = candidates.get(index) else {
            return Ok(self.finish(RouteEnd::Lost));
        };
        let (leg, goal) = self.leg(graph, to)?;
        Ok((
            State::Recover {
                candidates,
                index,
                leg,
            },
            RouteStep {
                left_mps: 0.0,
                right_mps: 0.0,
                goal: Some(goal),
                end: None,
            },
        ))
    }
}

fn drive(left_mps: f64, right_mps: f64) -> RouteStep {
    RouteStep {
        left_mps,
        right_mps,
        goal: None,
        end: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Strategy;

    use crate::test_ring as ring;

    /// A chain 0 – 1 – … – 5 of distinct snapshots, and a configuration whose close
    /// threshold is half the smallest distance between two of them.
    fn chain() -> (ViewGraph, LearnerConfig) {
        let mut g = ViewGraph::new(16);
        let snaps: Vec<Vec<f32>> = (0..6).map(ring).collect();
        for (k, s) in snaps.iter().enumerate() {
            g.add_node(s, k as f64, None).expect("node");
        }
        for k in 1..6u64 {
            g.add_edge(k - 1, k, EdgeKind::Link).expect("link");
        }
        let mut min = f32::INFINITY;
        for a in 0..6 {
            for b in a + 1..6 {
                let d = vg_vision::view::aligned_distance(&snaps[a], &snaps[b]).expect("pair");
                min = min.min(d.0);
            }
        }
        let config = LearnerConfig::new(0.5 * min, 0.1, Strategy::parse("default").expect("s"), 2);
        (g, config)
    }

    fn input<'a>(k: usize, ring: &'a [f32]) -> Input<'a> {
        Input {
            t_s: k as f64 / 30.0,
            ring,
            vector: None,
            bumpers: 0,
            ir: [0; 8],
            odometry_m: 0.0,
            odometry_heading_rad: 0.0,
        }
    }

    fn home_goal(step: &RouteStep) -> Option<u64> {
        match step.goal {
            Some(GoalOut::Home { id, .. }) => Some(id),
            _ => None,
        }
    }

    #[test]
    fn links_given_up_are_kept_in_json_and_damaged_counts_are_refused() {
        let mut given_up = GivenUp::default();
        given_up.give_up(7, 3);
        given_up.give_up(3, 7);
        given_up.give_up(1, 2);
        let text = given_up.to_json().expect("json");
        assert_eq!(
            text,
            r#"{"given_up":[{"a":1,"b":2,"times":1},{"a":3,"b":7,"times":2}]}"#
        );
        assert_eq!(GivenUp::from_json(&text), Ok(given_up));
        assert_eq!(
            GivenUp::from_json(r#"{"given_up":[]}"#),
            Ok(GivenUp::default())
        );
        for (bad, why) in [
            ("", "EOF"),
            (r#"{"given_up":[{"a":1,"b":2}]}"#, "times"),
            (
                r#"{"given_up":[{"a":1,"b":2,"times":-1}]}"#,
                "invalid value",
            ),
            (r#"{"given_up":[{"a":2,"b":2,"times":1}]}"#, "to itself"),
            (r#"{"given_up":[{"a":1,"b":2,"times":0}]}"#, "0 times"),
            (
                r#"{"given_up":[{"a":1,"b":2,"times":1},{"a":2,"b":1,"times":3}]}"#,
                "twice",
            ),
            (r#"{"given_up":[],"extra":1}"#, "unknown field"),
        ] {
            let err = GivenUp::from_json(bad).expect_err(bad);
            assert!(err.contains(why), "{bad}: {err}");
        }
    }

    #[test]
    fn links_given_up_must_be_links_of_the_graph_beside_them() {
        let (mut g, _) = chain();
        g.add_edge(0, 3, EdgeKind::NonLink).expect("non-link");
        let mut given_up = GivenUp::default();
        given_up.give_up(2, 1);
        assert_eq!(given_up.check(&g), Ok(()));
        for (a, b) in [(0, 3), (1, 3), (5, 9)] {
            let mut other = given_up.clone();
            other.give_up(a, b);
            let err = other.check(&g).expect_err("not a link");
            assert!(
                err.starts_with(&format!("link {}–{} is not a link", a.min(b), a.max(b))),
                "{err}"
            );
        }
    }

    #[test]
    fn a_link_given_up_before_is_planned_round_while_going_round_is_cheaper() {
        let (mut g, config) = chain();
        g.add_edge(0, 3, EdgeKind::Link).expect("shortcut");
        let first = |given_up: &GivenUp, target: u64| {
            let route = Route::navigate(&g, 0, target, config.clone(), given_up).expect("route");
            match route.first_goal(&g) {
                Some(GoalOut::Home { id, .. }) => id,
                other => panic!("no first hop: {other:?}"),
            }
        };
        let mut given_up = GivenUp::default();
        assert_eq!(first(&given_up, 3), 3, "fewest links: the shortcut");
        given_up.give_up(3, 0);
        assert_eq!(given_up.times(0, 3), 1);
        // 0 – 3 now costs 1 + GIVEN_UP_COST links; the way round costs 3.
        assert_eq!(first(&given_up, 3), 1, "round the link given up");
        // To node 5 the way round costs 5 links, the shortcut 1 + 4 + 2.
        assert_eq!(first(&given_up, 5), 1);
        let mut once_more = given_up.clone();
        once_more.give_up(0, 3);
        assert_eq!(once_more.times(3, 0), 2);
        assert_eq!(first(&once_more, 5), 1);
    }

    #[test]
    fn a_hop_that_fails_twice_is_given_up_tried_again_when_it_is_the_only_way_and_remembered() {
        let (g, config) = chain();
        let budget = config.home_budget_s();
        let mut route = Route::navigate(&g, 0, 5, config, &GivenUp::default()).expect("route");
        // The robot stays at node 0: homing to node 1 never arrives.
        let here = ring(0);
        let mut goals: Vec<u64> = route
            .first_goal(&g)
            .into_iter()
            .filter_map(|g| match g {
                GoalOut::Home { id, .. } => Some(id),
                GoalOut::Cancel => None,
            })
            .collect();
        let mut k = 0;
        while route.replans() == 0 || goals.len() < 4 {
            let t = k as f64 * 0.5;
            let step = route
                .step(
                    &g,
                    &Input {
                        t_s: t,
                        ..input(0, &here)
                    },
                )
                .expect("step");
            assert_eq!(step.end, None, "the route goes on at {t} s");
            goals.extend(home_goal(&step));
            k += 1;
            assert!(t < 10.0 * budget, "no replan after {t} s: goals {goals:?}");
        }
        // Node 1 twice (a retry), then recovery homes to node 0 (the view's own node),
        // and with no way to 5 but through 0 – 1, the plan takes it again.
        assert_eq!(goals, vec![1, 1, 0, 1]);
        assert_eq!(route.replans(), 1);
        let mut given_up = GivenUp::default();
        given_up.record(&route);
        assert_eq!((given_up.times(0, 1), given_up.len()), (1, 1));
    }

    #[test]
    fn a_jump_of_the_view_mid_hop_relocalises_and_plans_from_the_place_found() {
        let (g, config) = chain();
        let mut route = Route::navigate(&g, 0, 5, config, &GivenUp::default()).expect("route");
        assert_eq!(
            route.first_goal(&g).and_then(|g| match g {
                GoalOut::Home { id, .. } => Some(id),
                GoalOut::Cancel => None,
            }),
            Some(1)
        );
        let start = ring(0);
        for k in 0..5 {
            let step = route.step(&g, &input(k, &start)).expect("step");
            assert_eq!(step.end, None);
        }
        assert_eq!(route.relocalised(), 0);
        // Carried off to node 3: the view jumps, and fits neither end of hop 0 → 1.
        let carried = vg_vision::view::rotate(&ring(3), 4);
        let step = route.step(&g, &input(5, &carried)).expect("step");
        assert_eq!(step.goal, Some(GoalOut::Cancel), "homing stops at once");
        assert_eq!((route.relocalised(), route.located()), (1, None));
        // The first look recognises node 3; the route plans 3 → 4 → 5.
        let step = route.step(&g, &input(6, &carried)).expect("step");
        assert_eq!(route.located(), Some(3));
        assert_eq!(
            route.localize_frames(),
            2,
            "the jump's frame and the look's"
        );
        assert_eq!(home_goal(&step), Some(4));
        assert_eq!(route.start(), Some(0), "the start stays the start");
    }

    #[test]
    fn a_jump_to_a_view_that_fits_the_hop_still_relocalises() {
        let (g, config) = chain();
        let mut route = Route::navigate(&g, 0, 5, config, &GivenUp::default()).expect("route");
        let start = ring(0);
        for k in 0..5 {
            route.step(&g, &input(k, &start)).expect("step");
        }
        // Carried to a place that looks like the hop's end, node 1: the view fits it,
        // but no frame of driving changes the view that much.
        let look_alike = vg_vision::view::rotate(&ring(1), 3);
        let step = route.step(&g, &input(5, &look_alike)).expect("step");
        assert_eq!(step.goal, Some(GoalOut::Cancel));
        assert_eq!((route.relocalised(), route.located()), (1, None));
        let step = route.step(&g, &input(6, &look_alike)).expect("step");
        assert_eq!(route.located(), Some(1));
        assert_eq!(home_goal(&step), Some(2));
    }

    #[test]
    fn views_along_the_hop_never_relocalise_and_drifting_off_does_after_some_frames() {
        let (g, config) = chain();
        let (a, b) = (ring(0), ring(1));
        // A link joins views the classifier calls close: here the threshold is the
        // distance of the two snapshots of link 0 – 1.
        let norm = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f32>()
            .sqrt();
        let linked = LearnerConfig {
            close: norm,
            ..config.clone()
        };
        let mut route = Route::navigate(&g, 0, 5, linked, &GivenUp::default()).expect("route");
        // Forty frames sliding from snapshot 0 to snapshot 1.
        for k in 0..40 {
            let f = k as f32 / 39.0;
            let v: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x + f * (y - x)).collect();
            route.step(&g, &input(k, &v)).expect("step");
        }
        assert_eq!(route.relocalised(), 0);
        // Drifting off (no jump: each frame changes the view by a twentieth of the way)
        // to a view far from both ends: the route re-localises on the MISFIT_FRAMES-th
        // frame in a row that fits neither end by the margin, not before.
        let mut route =
            Route::navigate(&g, 0, 5, config.clone(), &GivenUp::default()).expect("route");
        let far = vec![0.0f32; 16];
        let limit = 1.5 * config.close;
        let fits = |v: &[f32]| {
            [&a, &b]
                .iter()
                .any(|s| vg_vision::view::aligned_distance(s, v).expect("pair").0 < limit)
        };
        let mut misfits = 0;
        for k in 0..60 {
            let f = (k as f32 / 20.0).min(1.0);
            let v: Vec<f32> = a.iter().zip(&far).map(|(x, y)| x + f * (y - x)).collect();
            misfits = if fits(&v) { 0 } else { misfits + 1 };
            route.step(&g, &input(k, &v)).expect("step");
            assert_eq!(
                route.relocalised(),
                u32::from(misfits >= MISFIT_FRAMES),
                "frame {k}, {misfits} misfits"
            );
            if route.relocalised() == 1 {
                return;
            }
        }
        panic!("never re-localised");
    }

    #[test]
    fn goto_recognises_the_start_from_the_view_and_plans_from_there() {
        let (g, config) = chain();
        let mut route = Route::goto(&g, 5, config.clone(), &GivenUp::default()).expect("route");
        assert_eq!((route.start(), route.first_goal(&g)), (None, None));
        let here = vg_vision::view::rotate(&ring(2), 7);
        let step = route.step(&g, &input(0, &here)).expect("step");
        assert_eq!(route.start(), Some(2));
        assert_eq!(home_goal(&step), Some(3));
        // A view like no snapshot: not recognised, after the moves of LOCALIZE_TRIES
        // localisations, each as long as one on its own.
        let far = vec![0.0f32; 16];
        let mut filter = Localizer::new(&g, config.clone());
        let one = (0..20_000)
            .position(|k| {
                let step = filter.step(&g, &input(k, &far)).expect("step");
                step == LocalizeStep::Decided(Place::NotRecognised)
            })
            .expect("decided")
            + 1;
        let mut route = Route::goto(&g, 5, config.clone(), &GivenUp::default()).expect("route");
        let mut end = None;
        for k in 0..20_000 {
            let step = route.step(&g, &input(k, &far)).expect("step");
            if let Some(e) = step.end {
                end = Some((e, k + 1));
                break;
            }
        }
        // Each try ends its moves by time (the odometry here never moves), and 1/30 s
        // steps are not exact in binary: a try started later may end a frame apart.
        let (end, frames) = end.expect("ended");
        assert_eq!(end, RouteEnd::NotRecognised);
        let tries = LOCALIZE_TRIES as usize;
        assert!(
            frames.abs_diff(tries * one) <= tries,
            "{frames} frames, one localisation {one}"
        );
        assert_eq!(route.start(), None);
        assert!(
            Route::goto(
                &g,
                99,
                LearnerConfig::uncalibrated(0.1, Strategy::parse("default").expect("s"), 1),
                &GivenUp::default()
            )
            .is_err()
        );
    }
}
