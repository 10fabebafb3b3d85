//! Place recognition: which node the robot is at, from its view alone — no pose, no
//! odometry across places.
//!
//! [`recognise`] ranks the graph's snapshots by the rotation-aligned distance to the
//! current view (the pruned search of [`vg_vision::view::ViewIndex::nearest_k`]) and
//! decides: *at* node k (the view is within the homer's arrival distance of k's
//! snapshot), *near* node k (the classifier calls k close: home to it first), or *not
//! recognised* (no snapshot is close). Where close snapshots nearly as near as the
//! nearest (within [`RIVAL_RATIO`] of its distance) belong to places far apart on the
//! graph (more than [`NEIGHBOURHOOD_HOPS`] links), one view cannot tell which: the
//! answer is *ambiguous*.
//!
//! [`Localizer`] finds the place from the views of a few moves: one view settles it
//! only when it is within the arrival distance of a snapshot, where views are
//! unmistakable (a few centimetres off, a snapshot nearby and one across the room look
//! alike). Otherwise the robot makes up to [`MAX_MOVES`] straight moves of at most
//! t_d / 2, each towards the close snapshot the belief favours, in the direction
//! warping homes to it (turning on the spot first tells nothing: the distances are
//! rotation-aligned), and ends a move as soon as a view on the way reaches a snapshot.
//! An approach that did not bring the view nearer its snapshot (a look-alike, or a way
//! the robot cannot go) is not made again, and a move anywhere after one driven
//! backwards goes on backwards (ahead would drive back over the ground just seen):
//! otherwise the robot went back and forth between two spots, or stood at an obstacle,
//! on every move left.
//! Turns and moves run at the configuration's `localise_mps` (three times the cruise
//! speed by default): a turn weighs no view, and a move only watches for an arrival.
//! The belief is the standard one of topological localisation, a discrete Bayes filter
//! over the nodes: each view weighs every node by how well its snapshot matches, and
//! after a move it spreads along the graph's links, as a move of that length can carry
//! the robot to a neighbouring node. After a move the filter decides once one node
//! holds [`DECIDE_BELIEF`] of the belief, or after the last move — then, should the
//! view still be ambiguous, the place is not recognised rather than guessed (a caller
//! may start again from where the moves ended). A move that ends at an obstacle makes
//! the next move anywhere turn away from it first.
//!
//! ```
//! use vg_graph::place::{Place, recognise};
//! use vg_graph::{EdgeKind, LearnerConfig, Strategy, ViewGraph};
//!
//! let mut g = ViewGraph::new(4);
//! let a = g.add_node(&[1.0, -1.0, 0.5, -0.5], 0.0, None)?;
//! let b = g.add_node(&[-1.0, 1.0, 1.0, -1.0], 1.0, None)?;
//! g.add_edge(a, b, EdgeKind::Link)?;
//! let config = LearnerConfig::new(0.5, 0.1, Strategy::parse("default").expect("strategy"), 1);
//! // Node b's snapshot, turned by one sample: the robot is at b, facing elsewhere.
//! let view = [-1.0, -1.0, 1.0, 1.0];
//! assert_eq!(recognise(&g, &view, &config)?.place, Place::At(b));
//! assert_eq!(recognise(&g, &[0.0, 0.0, 0.0, 0.9], &config)?.place, Place::NotRecognised);
//! # Ok::<(), vg_graph::GraphError>(())
//! ```

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_vision::homing::{Estimate, HomingGrid, WarpModel};

use crate::graph::{GraphError, ViewGraph};
use crate::learner::{Input, LearnerConfig, blocked_ahead, learned_close, rear_clear};

/// Snapshots ranked for each view.
pub const CANDIDATES: usize = 5;
/// Close snapshots further apart than this many links make a view ambiguous.
pub const NEIGHBOURHOOD_HOPS: usize = 2;
/// Close snapshots whose distance is within this factor of the nearest one's are its
/// rivals: only rivals far apart on the graph make a view ambiguous.
pub const RIVAL_RATIO: f32 = 1.25;
/// Belief one node must hold for the filter to decide.
pub const DECIDE_BELIEF: f64 = 0.9;
/// The ρ grid of [`nearest_by_warping`]: steps from 0 to the largest ρ.
const RHO_STEPS: usize = 41;
const RHO_MAX: f64 = 0.4;
/// The exact warping search from `current` to `snapshot` on `grid`, in buffers this
/// thread keeps ([`vg_vision::homing::search_kept`]).
fn warp_search(
    grid: &HomingGrid,
    snapshot: &[f32],
    current: &[f32],
) -> Result<Estimate, GraphError> {
    Ok(vg_vision::homing::search_kept(
        grid,
        WarpModel::Exact,
        snapshot,
        current,
    )?)
}

/// Straight moves the filter makes at most before it decides.
pub const MAX_MOVES: u32 = 3;
/// A guess (after the last move, no node at [`DECIDE_BELIEF`]) is named only when the
/// warping search explains the view: its residual after the best warp of the guessed
/// snapshot stays below this share of close² ([`explained_by_warping`]).
pub const GUESS_RESIDUAL: f64 = 0.5;
/// A turn before a move ends within this of its heading, rad (3°).
const TURN_DONE_RAD: f64 = 0.05;

/// Where the robot is, as far as its view says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Place {
    /// At node k: within the homer's arrival distance of its snapshot.
    At(u64),
    /// Near node k: the classifier calls it close; home to it first.
    Near(u64),
    /// Close snapshots of places far apart on the graph: more views are needed.
    Ambiguous,
    /// No snapshot is close.
    NotRecognised,
}

/// A ranked snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Node id.
    pub node: u64,
    /// Aligned view distance to the node's snapshot.
    pub distance: f32,
    /// The classifier calls it close.
    pub close: bool,
}

/// What one view says.
#[derive(Debug, Clone, PartialEq)]
pub struct Recognition {
    /// The decision.
    pub place: Place,
    /// The nearest snapshots, nearest first ([`CANDIDATES`] at most).
    pub candidates: Vec<Candidate>,
}

/// The nearest snapshots to `ring`, each judged by the configuration's classifier (the
/// threshold, confirmed by the learned one where there is one).
pub fn candidates(
    graph: &ViewGraph,
    ring: &[f32],
    config: &LearnerConfig,
    k: usize,
) -> Result<Vec<Candidate>, GraphError> {
    let grid = HomingGrid::for_ring(graph.ring_len());
    let found = graph.index().nearest_k(ring, k)?;
    found
        .into_iter()
        .map(|m| {
            let node = m.index as u64;
            let mut close = m.distance < config.close;
            if close && let (Some(model), Some(n)) = (&config.learned, graph.node(node)) {
                close = learned_close(model, &n.ring, ring, &grid)?;
            }
            Ok(Candidate {
                node,
                distance: m.distance,
                close,
            })
        })
        .collect()
}

/// Recognises the place of `ring` on `graph`: see the module documentation.
pub fn recognise(
    graph: &ViewGraph,
    ring: &[f32],
    config: &LearnerConfig,
) -> Result<Recognition, GraphError> {
    let candidates = candidates(graph, ring, config, CANDIDATES)?;
    let close: Vec<u64> = candidates
        .iter()
        .filter(|c| c.close)
        .map(|c| c.node)
        .collect();
    let place = match nearest_by_warping(graph, ring, &close)? {
        None => Place::NotRecognised,
        Some(best) => {
            let hops = graph.hops_from(best);
            let nearest = candidates.first().map_or(0.0, |c| c.distance);
            let together = candidates
                .iter()
                .filter(|c| c.close && c.distance <= RIVAL_RATIO * nearest)
                .all(|c| {
                    hops.get(c.node as usize)
                        .is_some_and(|&h| h <= NEIGHBOURHOOD_HOPS)
                });
            if !together {
                Place::Ambiguous
            } else if candidates
                .iter()
                .any(|c| c.node == best && c.distance < config.arrive)
            {
                Place::At(best)
            } else {
                Place::Near(best)
            }
        }
    };
    Ok(Recognition { place, candidates })
}

/// Of the snapshots `close`, the one the warping search puts nearest: the smallest
/// estimated ρ = d / R (ties: the order given, nearest view first). The image distance
/// ranks snapshots by how much the view changed, which near an obstacle grows faster
/// than elsewhere; ρ is the displacement itself, in units of the distance to the
/// landmarks — and for candidates seen from the one place, those are the same.
pub fn nearest_by_warping(
    graph: &ViewGraph,
    ring: &[f32],
    close: &[u64],
) -> Result<Option<u64>, GraphError> {
    if close.len() < 2 {
        return Ok(close.first().copied());
    }
    // Finer in ρ than homing's grid (0.05): neighbouring candidates differ by less.
    let grid = HomingGrid::with_rho(graph.ring_len(), RHO_STEPS, RHO_MAX);
    let mut best: Option<(f64, u64)> = None;
    for &id in close {
        let node = graph.node(id).ok_or(GraphError::NoNode(id))?;
        let rho = warp_search(&grid, &node.ring, ring)?.rho;
        if best.is_none_or(|(r, _)| rho < r) {
            best = Some((rho, id));
        }
    }
    Ok(best.map(|b| b.1))
}

/// Whether the warping search explains `ring` as a view from near `node`'s snapshot:
/// the sum of squared differences left after the best warp (on
/// [`nearest_by_warping`]'s grid) is below [`GUESS_RESIDUAL`] × `close`². A view
/// from a few centimetres off the snapshot is the snapshot seen from elsewhere, and
/// warping takes most of the difference away; a look-alike from across the room is
/// close by the raw distance alone, and warping leaves nearly all of it (session 25:
/// of the guesses after the last move on triangles, hall and open, seeds 1–3, the
/// wrong ones left 0.47–0.92 × close², the right ones 0.07–0.49 ×, all but one ≤ 0.40 ×).
pub fn explained_by_warping(
    graph: &ViewGraph,
    node: u64,
    ring: &[f32],
    close: f32,
) -> Result<bool, GraphError> {
    let grid = HomingGrid::with_rho(graph.ring_len(), RHO_STEPS, RHO_MAX);
    let snapshot = graph.node(node).ok_or(GraphError::NoNode(node))?;
    let residual = warp_search(&grid, &snapshot.ring, ring)?.error;
    Ok(residual < GUESS_RESIDUAL * f64::from(close).powi(2))
}

/// One frame's output of a [`Localizer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LocalizeStep {
    /// Drive these wheels (m/s): a move between views.
    Drive(f64, f64),
    /// Decided: at, near or not recognised (never ambiguous).
    Decided(Place),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Leg {
    /// Weigh this frame's view.
    Look,
    /// Turning on the spot to an odometric heading, then a straight move.
    Turn { heading_rad: f64, toward: Toward },
    /// A straight move from odometry `from_m`, given up at `until_s`.
    Straight {
        from_m: f64,
        until_s: f64,
        toward: Toward,
    },
    /// Backing off an obstacle until `until_s`, then a turn away from it.
    Backup { until_s: f64 },
}

/// Where a straight move goes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Toward {
    /// The node homed to: the move ends early once the view is within the arrival
    /// distance of its snapshot. None: a move anywhere.
    node: Option<u64>,
    /// Driven backwards (the home direction behind, the rear clear): half the turn.
    backward: bool,
}

impl Toward {
    const AHEAD: Toward = Toward {
        node: None,
        backward: false,
    };

    /// Both wheels' speed on the move: `mps`, backwards or forwards.
    fn speed(self, mps: f64) -> f64 {
        if self.backward { -mps } else { mps }
    }
}

/// The discrete Bayes filter over the graph's nodes, as a step function that also drives
/// the moves between its views: see the module documentation.
#[derive(Debug, Clone)]
pub struct Localizer {
    config: LearnerConfig,
    belief: Vec<f64>,
    moves: u32,
    leg: Leg,
    rng: ChaCha8Rng,
    prev_t: Option<f64>,
    looked: bool,
    /// The last move ended at an obstacle: the next move anywhere turns away first.
    bumped: bool,
    /// The last move was driven backwards: the next move anywhere goes on backwards
    /// (ahead would drive back over the ground just seen).
    backward: bool,
    /// The node the last move approached, and its snapshot's distance when it began.
    approached: Option<(u64, f32)>,
    /// Nodes an approach did not bring the view nearer to: not approached again.
    futile: Vec<u64>,
}

impl Localizer {
    /// A filter over `graph`'s nodes with no belief yet; `config` gives the classifier,
    /// t_d, speeds and the seed of the move directions.
    pub fn new(graph: &ViewGraph, config: LearnerConfig) -> Localizer {
        let n = graph.node_count().max(1);
        Localizer {
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x10ca_112e_0000_0001),
            config,
            belief: vec![1.0 / n as f64; n],
            moves: 0,
            leg: Leg::Look,
            prev_t: None,
            looked: false,
            bumped: false,
            backward: false,
            approached: None,
            futile: Vec::new(),
        }
    }

    /// Straight moves made so far.
    pub fn moves(&self) -> u32 {
        self.moves
    }

    /// The belief over the nodes (sums to 1).
    pub fn belief(&self) -> &[f64] {
        &self.belief
    }

    /// One frame: weighs the view when the robot stands after a move, decides or drives.
    pub fn step(
        &mut self,
        graph: &ViewGraph,
        input: &Input<'_>,
    ) -> Result<LocalizeStep, GraphError> {
        let dt = self.prev_t.map_or(0.0, |p| (input.t_s - p).max(0.0));
        self.prev_t = Some(input.t_s);
        let cruise = self.config.cruise_mps;
        let fast = self.config.localise_mps;
        let (step, leg) = match self.leg {
            Leg::Look => {
                let recognition = recognise(graph, input.ring, &self.config)?;
                if let Place::At(_) = recognition.place {
                    // A view within the arrival distance of a snapshot settles it.
                    return Ok(LocalizeStep::Decided(recognition.place));
                }
                if self.looked {
                    self.spread(graph);
                }
                self.looked = true;
                self.weigh(graph, input.ring)?;
                if self.moves > 0
                    && let Some(place) = self.decision(graph, input.ring, &recognition)?
                {
                    return Ok(LocalizeStep::Decided(place));
                }
                self.moves += 1;
                let bumped = std::mem::take(&mut self.bumped);
                let backward = std::mem::take(&mut self.backward);
                match self.approach(graph, input, &recognition)? {
                    Some(leg) => (LocalizeStep::Drive(0.0, 0.0), leg),
                    // Nothing close after a move driven backwards: on backwards, to
                    // new ground, if the rear is clear.
                    None if backward && rear_clear(input, self.config.ir_escape) => {
                        let toward = Toward {
                            node: None,
                            backward: true,
                        };
                        self.backward = true;
                        let v = toward.speed(fast);
                        (LocalizeStep::Drive(v, v), self.straight(input, toward))
                    }
                    // Nothing close: straight ahead (the heading is as good as any,
                    // and turning costs time), unless something is in the way or the
                    // last move ended at it (straight ahead would drive back into it):
                    // then a turn away first.
                    None if bumped || blocked_ahead(input, self.config.ir_escape) => {
                        let by = self.rng.random_range(0.5 * PI..1.5 * PI);
                        let leg = Leg::Turn {
                            heading_rad: vg_vision::wrap_pi(input.odometry_heading_rad + by),
                            toward: Toward::AHEAD,
                        };
                        (LocalizeStep::Drive(0.0, 0.0), leg)
                    }
                    None => (
                        LocalizeStep::Drive(fast, fast),
                        self.straight(input, Toward::AHEAD),
                    ),
                }
            }
            Leg::Turn {
                heading_rad,
                toward,
            } => {
                let remaining = vg_vision::wrap_pi(heading_rad - input.odometry_heading_rad);
                // On the spot with the wheels at the moves' speed: the turn is dead
                // time in which no view is weighed. The last frame turns only what is
                // left, assuming the next frame comes as long after this one.
                if remaining.abs() <= TURN_DONE_RAD {
                    let v = toward.speed(fast);
                    (LocalizeStep::Drive(v, v), self.straight(input, toward))
                } else {
                    let turn =
                        (2.0 * fast / self.config.wheel_base_m).min(remaining.abs() / dt.max(1e-3));
                    let half = 0.5 * self.config.wheel_base_m * turn * remaining.signum();
                    (LocalizeStep::Drive(-half, half), self.leg)
                }
            }
            Leg::Straight {
                from_m,
                until_s,
                toward,
            } => {
                let blocked = if toward.backward {
                    !rear_clear(input, self.config.ir_escape)
                } else {
                    blocked_ahead(input, self.config.ir_escape)
                };
                // A view within the arrival distance of a snapshot settles it on any
                // frame of a move, not only at its end.
                if toward.node.is_some()
                    && let place @ Place::At(_) = recognise(graph, input.ring, &self.config)?.place
                {
                    return Ok(LocalizeStep::Decided(place));
                }
                if blocked && !toward.backward {
                    let leg = Leg::Backup {
                        until_s: input.t_s + self.config.backup_s,
                    };
                    (LocalizeStep::Drive(-cruise, -cruise), leg)
                } else if blocked
                    || (input.odometry_m - from_m).abs() >= 0.5 * self.config.t_d_m
                    || input.t_s >= until_s
                {
                    (LocalizeStep::Drive(0.0, 0.0), Leg::Look)
                } else {
                    let v = toward.speed(fast);
                    (LocalizeStep::Drive(v, v), self.leg)
                }
            }
            Leg::Backup { until_s } => {
                if input.t_s >= until_s {
                    self.bumped = true;
                    // Stopped short by an obstacle: look here, having moved less.
                    (LocalizeStep::Drive(0.0, 0.0), Leg::Look)
                } else {
                    (LocalizeStep::Drive(-cruise, -cruise), self.leg)
                }
            }
        };
        self.leg = leg;
        Ok(step)
    }

    /// A straight move of t_d / 2 starting on this frame.
    fn straight(&self, input: &Input<'_>, toward: Toward) -> Leg {
        let length = 0.5 * self.config.t_d_m;
        Leg::Straight {
            from_m: input.odometry_m,
            until_s: input.t_s + 3.0 * length / self.config.localise_mps.max(1e-3) + 5.0,
            toward,
        }
    }

    /// The next move's leg when this view has close snapshots: towards the one the
    /// belief favours, in the direction warping homes to it (backwards when that is
    /// behind and the rear is clear, which halves the turn). If the guess is right the
    /// view reaches its snapshot within the move and settles the place; if not, the
    /// view after the move weighs against it.
    fn approach(
        &mut self,
        graph: &ViewGraph,
        input: &Input<'_>,
        recognition: &Recognition,
    ) -> Result<Option<Leg>, GraphError> {
        // An approach that did not bring the view nearer its snapshot (a look-alike, or
        // a way the robot cannot go) is not made again: the robot would go back and
        // forth, or stand at the obstacle, on every move left.
        if let Some((k, before)) = self.approached.take() {
            let node = graph.node(k).ok_or(GraphError::NoNode(k))?;
            // The view first, as the candidates' distances are computed: an unchanged
            // view gives the same distance to the bit.
            if vg_vision::view::aligned_distance(input.ring, &node.ring)?.0 >= before {
                self.futile.push(k);
            }
        }
        let Some(target) = recognition
            .candidates
            .iter()
            .filter(|c| c.close && !self.futile.contains(&c.node))
            .max_by(|a, b| {
                let belief = |c: &Candidate| self.belief.get(c.node as usize).copied();
                belief(a)
                    .partial_cmp(&belief(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
                    .then(b.distance.total_cmp(&a.distance))
            })
        else {
            return Ok(None);
        };
        if target.distance < self.config.arrive {
            // Already there by the view, yet a far place looks as alike (ambiguous):
            // homing to it would not move; a move anywhere tells more.
            return Ok(None);
        }
        let (distance, target) = (target.distance, target.node);
        let node = graph.node(target).ok_or(GraphError::NoNode(target))?;
        let grid = HomingGrid::for_ring(graph.ring_len());
        let home = warp_search(&grid, &node.ring, input.ring)?.home_direction_rad();
        let backward = home.abs() > 0.5 * PI && rear_clear(input, self.config.ir_escape);
        let by = if backward { home + PI } else { home };
        self.approached = Some((target, distance));
        self.backward = backward;
        Ok(Some(Leg::Turn {
            heading_rad: vg_vision::wrap_pi(input.odometry_heading_rad + by),
            toward: Toward {
                node: Some(target),
                backward,
            },
        }))
    }

    /// The motion update: a move of t_d / 2 keeps the robot at its node or carries it
    /// to a linked one (half the belief stays, half spreads evenly over the links), and
    /// a little spreads everywhere, for places the graph has not linked.
    fn spread(&mut self, graph: &ViewGraph) {
        let n = self.belief.len();
        let mut next = vec![0.0; n];
        for (i, &b) in self.belief.iter().enumerate() {
            let linked = graph.linked(i as u64);
            if linked.is_empty() {
                next[i] += b;
                continue;
            }
            next[i] += 0.5 * b;
            let share = 0.5 * b / linked.len() as f64;
            for j in linked {
                if let Some(x) = next.get_mut(j as usize) {
                    *x += share;
                }
            }
        }
        let floor = 0.01 / n as f64;
        next.iter_mut().for_each(|x| *x = 0.99 * *x + floor);
        self.belief = next;
    }

    /// The measurement update: node k weighs exp(−½ (d_k / σ)²) with σ = close / 2, d_k
    /// the aligned distance of its snapshot; nodes beyond the ranked few weigh as the
    /// last of them (an upper bound).
    fn weigh(&mut self, graph: &ViewGraph, ring: &[f32]) -> Result<(), GraphError> {
        let ranked = candidates(graph, ring, &self.config, 4 * CANDIDATES)?;
        let sigma = 0.5 * f64::from(self.config.close).max(1e-6);
        let weight = |d: f32| (-0.5 * (f64::from(d) / sigma).powi(2)).exp();
        let floor = ranked.last().map_or(1.0, |c| weight(c.distance));
        let mut w = vec![floor; self.belief.len()];
        for c in &ranked {
            if let Some(x) = w.get_mut(c.node as usize) {
                // A snapshot the learned classifier rejects is weighed as the floor.
                *x = if c.close || c.distance >= self.config.close {
                    weight(c.distance)
                } else {
                    floor
                };
            }
        }
        let total: f64 = self.belief.iter().zip(&w).map(|(b, w)| b * w).sum();
        if total > 0.0 && total.is_finite() {
            self.belief
                .iter_mut()
                .zip(&w)
                .for_each(|(b, w)| *b = *b * w / total);
        }
        Ok(())
    }

    /// The decision after a look, once one node holds [`DECIDE_BELIEF`] of the belief
    /// (or the moves are used up and the view is not ambiguous): the filter has found
    /// the region; of this view's close snapshots within [`NEIGHBOURHOOD_HOPS`] links of
    /// the believed node, the one the warping search puts nearest is the place. None
    /// close there, or no decision yet: look again after another move, or, with the
    /// moves used up, not recognised.
    fn decision(
        &self,
        graph: &ViewGraph,
        ring: &[f32],
        recognition: &Recognition,
    ) -> Result<Option<Place>, GraphError> {
        let Some((best, &b)) = self
            .belief
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
        else {
            return Ok(Some(Place::NotRecognised));
        };
        let last = self.moves >= MAX_MOVES;
        if b < DECIDE_BELIEF && (!last || recognition.place == Place::Ambiguous) {
            // After the last move, with no node that sure, the view's close snapshots
            // name the place unless they are of places far apart: then a guess would
            // name a wrong node more often than a right one, so none.
            return Ok(last.then_some(Place::NotRecognised));
        }
        let hops = graph.hops_from(best as u64);
        let region: Vec<u64> = recognition
            .candidates
            .iter()
            .filter(|c| {
                c.close
                    && hops
                        .get(c.node as usize)
                        .is_some_and(|&h| h <= NEIGHBOURHOOD_HOPS)
            })
            .map(|c| c.node)
            .collect();
        Ok(match nearest_by_warping(graph, ring, &region)? {
            Some(k) => {
                let at = recognition
                    .candidates
                    .iter()
                    .any(|c| c.node == k && c.distance < self.config.arrive);
                if at {
                    Some(Place::At(k))
                } else if b < DECIDE_BELIEF
                    && !explained_by_warping(graph, k, ring, self.config.close)?
                {
                    // A guess warping cannot explain is a look-alike far off more
                    // often than not: none.
                    Some(Place::NotRecognised)
                } else {
                    Some(Place::Near(k))
                }
            }
            None if last => Some(Place::NotRecognised),
            None => None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EdgeKind, Strategy};

    use crate::test_ring as ring;

    fn config(close: f32) -> LearnerConfig {
        LearnerConfig::new(close, 0.1, Strategy::parse("default").expect("strategy"), 5)
    }

    /// A chain 0 – 1 – … – (n−1) of nodes with the given snapshots.
    fn chain(snapshots: &[Vec<f32>]) -> ViewGraph {
        let mut g = ViewGraph::new(16);
        for (k, s) in snapshots.iter().enumerate() {
            g.add_node(s, k as f64, None).expect("node");
        }
        for k in 1..snapshots.len() as u64 {
            g.add_edge(k - 1, k, EdgeKind::Link).expect("link");
        }
        g
    }

    fn distance(a: &[f32], b: &[f32]) -> f32 {
        vg_vision::view::aligned_distance(a, b).expect("pair").0
    }

    /// Six snapshots in a chain, with close at half the smallest distance between two
    /// of them (a view can be close to one snapshot at most), and a view moved from
    /// snapshot 3 towards 4 by 0.7 × close: beyond arrival, still close.
    fn six_and_a_view_near_3() -> (Vec<Vec<f32>>, ViewGraph, LearnerConfig, Vec<f32>) {
        let snaps: Vec<Vec<f32>> = (0..6).map(ring).collect();
        let g = chain(&snaps);
        let c = config(0.5 * smallest_distance(&snaps));
        let between = moved_towards(&snaps[3], &snaps[4], 0.7 * c.close);
        (snaps, g, c, between)
    }

    /// The smallest distance between two of `snaps`.
    fn smallest_distance(snaps: &[Vec<f32>]) -> f32 {
        let n = snaps.len();
        (0..n)
            .flat_map(|a| ((a + 1)..n).map(move |b| (a, b)))
            .map(|(a, b)| distance(&snaps[a], &snaps[b]))
            .fold(f32::INFINITY, f32::min)
    }

    /// The view `from` moved by `by` straight towards the view `to`.
    fn moved_towards(from: &[f32], to: &[f32], by: f32) -> Vec<f32> {
        let step: Vec<f32> = from.iter().zip(to).map(|(a, b)| b - a).collect();
        let norm = step.iter().map(|x| x * x).sum::<f32>().sqrt();
        from.iter()
            .zip(&step)
            .map(|(a, e)| a + by * e / norm)
            .collect()
    }

    #[test]
    fn at_near_and_not_recognised_follow_the_arrival_and_close_distances() {
        let (snaps, g, c, between) = six_and_a_view_near_3();
        let turned = vg_vision::view::rotate(&snaps[3], 5);
        assert_eq!(
            recognise(&g, &turned, &c).expect("view").place,
            Place::At(3)
        );
        // Moved part of the way from snapshot 3 towards 4: beyond arrival, still close.
        let d = distance(&between, &snaps[3]);
        assert!(
            d > c.arrive && d < c.close,
            "{d} against {} / {}",
            c.arrive,
            c.close
        );
        assert_eq!(
            recognise(&g, &between, &c).expect("view").place,
            Place::Near(3)
        );
        let far = vec![0.0f32; 16];
        assert!(snaps.iter().all(|s| distance(&far, s) >= c.close));
        assert_eq!(
            recognise(&g, &far, &c).expect("view").place,
            Place::NotRecognised
        );
    }

    #[test]
    fn a_guess_is_named_only_where_warping_explains_the_view() {
        let (snaps, g, c, _) = six_and_a_view_near_3();
        // The snapshot itself, turned: warping explains all of it.
        let turned = vg_vision::view::rotate(&snaps[3], 5);
        assert!(explained_by_warping(&g, 3, &turned, c.close).expect("search"));
        // As close by the raw distance, but moved towards the view of another place
        // (the fixture's rings are random, so their difference is no displacement of
        // either place): warping leaves most of it (0.8 × close² here).
        let unlike = moved_towards(&snaps[3], &snaps[0], 0.9 * c.close);
        let d = distance(&unlike, &snaps[3]);
        assert!(d < c.close, "{d} against {}", c.close);
        assert!(!explained_by_warping(&g, 3, &unlike, c.close).expect("search"));
    }

    #[test]
    fn the_same_view_at_both_ends_of_a_chain_is_ambiguous() {
        let mut snaps: Vec<Vec<f32>> = (0..8).map(ring).collect();
        snaps[7] = snaps[0].clone();
        let g = chain(&snaps);
        let c = config(0.3);
        let r = recognise(&g, &snaps[0], &c).expect("view");
        assert_eq!(r.place, Place::Ambiguous, "{:?}", r.candidates);
        // Next to each other on the graph, two close snapshots are one place.
        let mut snaps2 = snaps.clone();
        snaps2[7] = ring(7);
        snaps2[1] = snaps2[0].clone();
        let g2 = chain(&snaps2);
        assert!(matches!(
            recognise(&g2, &snaps2[0], &c).expect("view").place,
            Place::At(0 | 1)
        ));
    }

    /// Steps `filter` on an ideal body: the view is `view(driven)` (the distance driven
    /// straight so far, forwards or backwards); returns the decision, the straight moves
    /// made and the distance driven.
    fn localise(
        g: &ViewGraph,
        c: &LearnerConfig,
        view: impl Fn(f64) -> Vec<f32>,
    ) -> (Place, u32, f64) {
        let mut filter = Localizer::new(g, c.clone());
        let (mut odometry, mut heading, mut driven) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..100_000 {
            let ring = view(driven);
            let input = Input {
                t_s: k as f64 * 0.1,
                ring: &ring,
                vector: None,
                bumpers: 0,
                ir: [0; 8],
                odometry_m: odometry,
                odometry_heading_rad: heading,
            };
            match filter.step(g, &input).expect("step") {
                LocalizeStep::Decided(p) => return (p, filter.moves(), driven),
                LocalizeStep::Drive(l, r) => {
                    odometry += 0.05 * (l + r);
                    driven += 0.05 * (l + r).abs();
                    heading += 0.1 * (r - l) / c.wheel_base_m;
                }
            }
        }
        panic!("the filter never decided");
    }

    #[test]
    fn the_filter_settles_an_ambiguous_start_with_the_views_after_a_move() {
        // Nodes 0 and 7 look alike; 1 and 6 do not. The robot stands at 0: after one
        // move of t_d / 2 it sees node 1's snapshot, which only a start at 0 explains.
        let mut snaps: Vec<Vec<f32>> = (0..8).map(ring).collect();
        snaps[7] = snaps[0].clone();
        let g = chain(&snaps);
        let c = config(0.3);
        let half = 0.5 * c.t_d_m;
        let (place, moves, _) = localise(&g, &c, |driven| {
            if driven >= half - 1e-9 {
                snaps[1].clone()
            } else {
                snaps[0].clone()
            }
        });
        assert_eq!(place, Place::At(1));
        assert_eq!(moves, 1);
        // Seeing node 6's snapshot instead, the start was node 7.
        let (place, _, _) = localise(&g, &c, |driven| {
            if driven >= half - 1e-9 {
                snaps[6].clone()
            } else {
                snaps[0].clone()
            }
        });
        assert_eq!(place, Place::At(6));
    }

    #[test]
    fn a_start_near_a_node_homes_to_it_and_decides_once_the_view_is_there() {
        // Part of the way from snapshot 3 towards 4: near 3, not at it.
        let (snaps, g, c, between) = six_and_a_view_near_3();
        assert_eq!(
            recognise(&g, &between, &c).expect("view").place,
            Place::Near(3)
        );
        // One view no longer settles a place it is only near: the robot homes to it,
        // and the move ends as soon as the view is within arrival of its snapshot.
        let reach = 0.2 * c.t_d_m;
        let (place, moves, driven) = localise(&g, &c, |driven| {
            if driven >= reach {
                vg_vision::view::rotate(&snaps[3], 3)
            } else {
                between.clone()
            }
        });
        assert_eq!((place, moves), (Place::At(3), 1));
        assert!(driven < 0.5 * c.t_d_m, "drove {driven} m");
        // A view that stays near, after a move as before: the belief holds on node 3.
        let (place, moves, _) = localise(&g, &c, |_| between.clone());
        assert_eq!((place, moves), (Place::Near(3), 1));
    }

    #[test]
    fn views_that_never_settle_end_as_not_recognised_after_three_moves() {
        let mut snaps: Vec<Vec<f32>> = (0..8).map(ring).collect();
        snaps[7] = snaps[0].clone();
        let g = chain(&snaps);
        let c = config(0.3);
        // The view never changes: the belief stays split between both ends, and a
        // split belief names neither.
        let (place, moves, _) = localise(&g, &c, |_| snaps[0].clone());
        assert_eq!((place, moves), (Place::NotRecognised, MAX_MOVES));
        // A view like no snapshot: nothing to settle on.
        let far = vec![0.0f32; 16];
        assert!(snaps.iter().all(|s| distance(&far, s) >= c.close));
        let (place, moves, _) = localise(&g, &c, |_| far.clone());
        assert_eq!((place, moves), (Place::NotRecognised, MAX_MOVES));
    }

    #[test]
    fn an_approach_that_brings_the_view_no_nearer_is_not_made_again() {
        // Nodes 0 and 7 look alike, far apart on the chain; the view is part of the way
        // from their snapshot towards node 1's: close to both, at neither — ambiguous.
        // It never changes, as where the robot cannot go or a look-alike lures it.
        let mut snaps: Vec<Vec<f32>> = (0..8).map(ring).collect();
        snaps[7] = snaps[0].clone();
        let g = chain(&snaps);
        // Node 7 is node 0's look-alike: the smallest distance among the others.
        let c = config(0.5 * smallest_distance(&snaps[..7]));
        let view = moved_towards(&snaps[0], &snaps[1], 0.7 * c.close);
        assert_eq!(
            recognise(&g, &view, &c).expect("view").place,
            Place::Ambiguous
        );
        let mut filter = Localizer::new(&g, c.clone());
        let mut approached = Vec::new();
        let (mut odometry, mut heading) = (0.0f64, 0.0f64);
        let mut frame = 0u32;
        let place = loop {
            frame += 1;
            assert!(frame < 100_000, "the filter never decided");
            let input = Input {
                t_s: f64::from(frame) * 0.1,
                ring: &view,
                vector: None,
                bumpers: 0,
                ir: [0; 8],
                odometry_m: odometry,
                odometry_heading_rad: heading,
            };
            let step = filter.step(&g, &input).expect("step");
            if let Some((k, _)) = filter.approached
                && approached.last() != Some(&k)
            {
                approached.push(k);
            }
            match step {
                LocalizeStep::Decided(p) => break p,
                LocalizeStep::Drive(l, r) => {
                    odometry += 0.05 * (l + r);
                    heading += 0.1 * (r - l) / c.wheel_base_m;
                }
            }
        };
        // Each look-alike is approached once; the last move goes elsewhere.
        approached.sort_unstable();
        assert_eq!(approached, vec![0, 7]);
        assert_eq!((place, filter.moves()), (Place::NotRecognised, MAX_MOVES));
        assert_eq!(filter.futile.len(), 2);
    }

    #[test]
    fn after_a_move_backwards_a_move_anywhere_goes_on_backwards_if_the_rear_is_clear() {
        let g = chain(&(0..4).map(ring).collect::<Vec<_>>());
        let c = config(0.3);
        let far = vec![0.0f32; 16];
        let first = |rear_ir: u16| {
            let mut filter = Localizer::new(&g, c.clone());
            // As after an approach driven backwards.
            filter.backward = true;
            let mut ir = [0; 8];
            ir[6] = rear_ir;
            let input = Input {
                t_s: 0.0,
                ring: &far,
                vector: None,
                bumpers: 0,
                ir,
                odometry_m: 0.0,
                odometry_heading_rad: 0.0,
            };
            match filter.step(&g, &input).expect("step") {
                LocalizeStep::Drive(l, r) => (l, r),
                LocalizeStep::Decided(p) => panic!("decided {p:?}"),
            }
        };
        let (l, r) = first(0);
        assert!(l < 0.0 && r < 0.0, "({l}, {r})");
        // Something close behind: ahead instead.
        let (l, r) = first(c.ir_escape);
        assert!(l > 0.0 && r > 0.0, "({l}, {r})");
    }

    #[test]
    fn a_move_stopped_by_an_obstacle_turns_away_before_the_next() {
        let g = chain(&(0..4).map(ring).collect::<Vec<_>>());
        let c = config(0.3);
        let far = vec![0.0f32; 16];
        let mut filter = Localizer::new(&g, c.clone());
        let mut commands = Vec::new();
        for k in 0..40 {
            // The front bumper touches on the move's first frame of driving.
            let bumpers = if k == 1 { 0b0000_0001 } else { 0 };
            let input = Input {
                t_s: k as f64 * 0.1,
                ring: &far,
                vector: None,
                bumpers,
                ir: [0; 8],
                odometry_m: 0.0,
                odometry_heading_rad: 0.0,
            };
            match filter.step(&g, &input).expect("step") {
                LocalizeStep::Drive(l, r) => commands.push((l, r)),
                LocalizeStep::Decided(p) => panic!("decided {p:?} at frame {k}"),
            }
        }
        assert!(commands[0].0 > 0.0, "the first move goes straight ahead");
        assert!(commands[1].0 < 0.0 && commands[1].1 < 0.0, "then backs off");
        // After the backing off and a look, the next motion is a turn on the spot.
        let next = commands[2..]
            .iter()
            .skip_while(|&&(l, r)| l < 0.0 && r < 0.0)
            .find(|&&(l, r)| l != 0.0 || r != 0.0)
            .expect("moves again");
        assert!(next.0 == -next.1 && next.0 != 0.0, "{next:?}: {commands:?}");
    }
}
