//! Trials on a learned graph as a step function: one homing run to a node (the link
//! test) and a planned route, node to node (navigation). The in-process harness and the
//! graph process drive the very same [`Route`], one frame at a time.
//!
//! Navigation plans the shortest path of links, then homes node to node. A hop gets one
//! retry; then its link is given up, the robot finds the node whose snapshot is nearest
//! its view (place recognition), homes to it and plans again from there, six plans at
//! most.

use std::collections::BTreeSet;

use crate::graph::{GraphError, ViewGraph};
use crate::learner::{GoalOut, HomeRun, HomeState, Input, LearnerConfig};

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
    Done(RouteEnd),
}

/// A trial under way: see the module documentation.
#[derive(Debug, Clone)]
pub struct Route {
    config: LearnerConfig,
    target: u64,
    at: u64,
    avoid: BTreeSet<(u64, u64)>,
    plans: u32,
    replans: u32,
    driven_m: f64,
    last_odometry: Option<f64>,
    state: State,
    cancelled: bool,
}

impl Route {
    /// Navigation on `graph` from node `from` (where the robot stands) to node
    /// `target`, planned at once.
    pub fn navigate(
        graph: &ViewGraph,
        from: u64,
        target: u64,
        config: LearnerConfig,
    ) -> Result<Route, GraphError> {
        let mut route = Route::new(from, target, config, State::Plan);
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

    fn new(at: u64, target: u64, config: LearnerConfig, state: State) -> Route {
        Route {
            config,
            target,
            at,
            avoid: BTreeSet::new(),
            plans: 0,
            replans: 0,
            driven_m: 0.0,
            last_odometry: None,
            state,
            cancelled: false,
        }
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
        let Some(path) = graph.path(self.at, self.target, &self.avoid) else {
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
