//! `vg eval navigation`: plan and drive between random node pairs of a learned graph,
//! drawn uniformly among all pairs at least [`MIN_TRIAL_HOPS`] links apart (a pair in
//! different components is a `no_path` failure). A path of links is planned (shortest
//! on the graph), then the robot homes node to node; a hop is retried once, then its
//! link is marked, the robot finds the node whose snapshot is nearest its view (place
//! recognition), homes to it and replans. Success is the link test's rule: the robot
//! declares arrival at the goal node and ends within min(0.5 × the last planned link's
//! length, 0.05 × diagonal) of its recorded position.
//!
//! With [`StartFrom::Explored`] (`--from random`) a trial starts anywhere instead: a pose
//! drawn uniformly over the free space within t_d of some node's recorded position (the
//! explored area; [`StartFrom::Anywhere`]: all free space), a random heading, and a goal
//! node at least [`MIN_TRIAL_HOPS`] links from the node nearest the start. The robot is
//! told nothing but the goal: it recognises its start from the view
//! ([`vg_graph::place`]), then plans and drives. Recognition is correct when the node
//! it settles on is the true nearest node, or one recorded within 0.5 × t_d of where
//! the robot stood when it decided (ground truth, here only).

use std::collections::BinaryHeap;
use std::path::Path;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_graph::learner::LearnerConfig;
use vg_graph::machine::{Machine, MachineConfig, Report, Trial};
use vg_graph::{RouteEnd, Strategy, ViewGraph};
use vg_sim::{Pose, World};

use crate::harness::{PAPER_T_D, Robot, off_by, run_trial, run_trial_with};
use crate::run_info::{RunInfo, load};
use vg_node::process::{input, invalid};

/// Where trials start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartFrom {
    /// On a node's recorded pose, told the node (the default).
    Node,
    /// Anywhere within t_d of a node, told nothing (`random`).
    Explored,
    /// Anywhere in the free space, told nothing (`anywhere`).
    Anywhere,
}

impl StartFrom {
    /// Parses `node`, `random` or `anywhere`.
    pub fn parse(s: &str) -> std::result::Result<StartFrom, String> {
        match s {
            "node" => Ok(StartFrom::Node),
            "random" => Ok(StartFrom::Explored),
            "anywhere" => Ok(StartFrom::Anywhere),
            _ => Err(format!("unknown start {s:?}: use node, random or anywhere")),
        }
    }

    /// The name `parse` takes.
    pub fn name(self) -> &'static str {
        match self {
            StartFrom::Node => "node",
            StartFrom::Explored => "random",
            StartFrom::Anywhere => "anywhere",
        }
    }
}

/// `vg eval navigation`'s JSON (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NavigationResult {
    /// Where trials started: `node`, `random` or `anywhere`.
    pub from: &'static str,
    /// Trials run.
    pub trials: usize,
    /// Trials that reached the goal.
    pub succeeded: usize,
    /// succeeded / trials.
    pub success_rate: f64,
    /// Mean over successful trials of shortest free-space path length / driven length.
    pub path_efficiency: f64,
    /// Links marked as failed and replanned around.
    pub replans: usize,
    /// Times a route found its views no longer fitted its hop and re-localised.
    pub relocalised: usize,
    /// Share of trials whose start the robot recognised correctly (trials from random
    /// poses only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recognition_rate: Option<f64>,
    /// The baseline: the share of those trials a node drawn at random would have counted
    /// as recognised correctly (near zero).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub random_recognition_rate: Option<f64>,
    /// Failed trials by cause.
    pub failures: Failures,
}

/// Why trials failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Failures {
    /// The robot could not tell from its views which node it was at.
    pub not_recognised: usize,
    /// No path of links was left.
    pub no_path: usize,
    /// A hop and the way back to a known node both failed.
    pub lost: usize,
    /// The robot judged itself at the goal but was off by more than the tolerance.
    pub off_target: usize,
}

/// Shortest path length (m) between two points through the free space of `world` (for a
/// disc of the robot's radius), on a 1 cm grid with 8-neighbour moves.
pub fn free_space_distance(world: &World, a: [f64; 2], b: [f64; 2], radius: f64) -> Option<f64> {
    let h = 0.01;
    let (nx, ny) = (
        (world.width_m / h).ceil() as usize + 1,
        (world.depth_m / h).ceil() as usize + 1,
    );
    let cell = |p: [f64; 2]| {
        (
            ((p[0] / h).round() as usize).min(nx - 1),
            ((p[1] / h).round() as usize).min(ny - 1),
        )
    };
    let free: Vec<bool> = (0..nx * ny)
        .map(|i| {
            world.is_free(
                Pose::new((i % nx) as f64 * h, (i / nx) as f64 * h, 0.0).position(),
                radius,
            )
        })
        .collect();
    let (s, t) = (cell(a), cell(b));
    let idx = |c: (usize, usize)| c.1 * nx + c.0;
    let mut dist = vec![f64::INFINITY; nx * ny];
    let mut heap = BinaryHeap::new();
    dist[idx(s)] = 0.0;
    heap.push((std::cmp::Reverse(0u64), idx(s)));
    while let Some((std::cmp::Reverse(dq), i)) = heap.pop() {
        let d = dq as f64 / 1e6;
        if d > dist[i] + 1e-12 {
            continue;
        }
        if i == idx(t) {
            // The ends are off the grid by up to half a cell each.
            let end = |p: [f64; 2], c: (usize, usize)| {
                (p[0] - c.0 as f64 * h).hypot(p[1] - c.1 as f64 * h)
            };
            return Some(d + end(a, s) + end(b, t));
        }
        let (x, y) = ((i % nx) as i64, (i / nx) as i64);
        for (dx, dy) in [
            (1i64, 0i64),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (qx, qy) = (x + dx, y + dy);
            if qx < 0 || qy < 0 || qx >= nx as i64 || qy >= ny as i64 {
                continue;
            }
            let j = qy as usize * nx + qx as usize;
            if !free[j] && j != idx(t) {
                continue;
            }
            let nd = d + h * ((dx * dx + dy * dy) as f64).sqrt();
            if nd < dist[j] {
                dist[j] = nd;
                heap.push((std::cmp::Reverse((nd * 1e6) as u64), j));
            }
        }
    }
    None
}

/// Runs `trials` navigation trials on the graph in `dir`, starting `from`.
pub fn run(dir: &Path, trials: usize, seed: u64, from: StartFrom) -> Result<NavigationResult> {
    if trials == 0 {
        return Err(invalid("trials", "be at least 1"));
    }
    let (info, world, graph) = load(dir)?;
    match from {
        StartFrom::Node => run_on(&info, &world, &graph, trials, seed),
        _ => run_from_random(&info, &world, &graph, trials, seed, from),
    }
}

/// The robot's radius for start poses, with a margin, m.
const START_CLEARANCE_M: f64 = 0.035;

/// A random start pose for `from` (explored area or all free space) and the node
/// nearest it by recorded position; `None` after many draws found none.
pub fn random_start(
    world: &World,
    graph: &ViewGraph,
    t_d_m: f64,
    from: StartFrom,
    rng: &mut ChaCha8Rng,
) -> Option<(Pose, u64)> {
    let recorded: Vec<(u64, [f64; 3])> = graph
        .nodes()
        .filter_map(|n| Some((n.id, n.pose?)))
        .collect();
    for _ in 0..100_000 {
        let (x, y) = (
            rng.random_range(0.0..world.width_m),
            rng.random_range(0.0..world.depth_m),
        );
        let heading = rng.random_range(0.0..std::f64::consts::TAU);
        let pose = Pose::new(x, y, heading);
        if !world.is_free(pose.position(), START_CLEARANCE_M) {
            continue;
        }
        let (id, d) = nearest_recorded(&recorded, [x, y])?;
        if from == StartFrom::Anywhere || d <= t_d_m {
            return Some((pose, id));
        }
    }
    None
}

fn nearest_recorded(recorded: &[(u64, [f64; 3])], xy: [f64; 2]) -> Option<(u64, f64)> {
    recorded
        .iter()
        .map(|(id, p)| (*id, (p[0] - xy[0]).hypot(p[1] - xy[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
}

/// Whether recognising node `named` at position `xy` is correct: it is the node
/// recorded nearest `xy`, or one recorded within 0.5 × t_d of it.
pub fn recognised_correctly(graph: &ViewGraph, named: u64, xy: [f64; 2], t_d_m: f64) -> bool {
    let recorded: Vec<(u64, [f64; 3])> = graph
        .nodes()
        .filter_map(|n| Some((n.id, n.pose?)))
        .collect();
    let nearest = nearest_recorded(&recorded, xy).map(|n| n.0);
    let near = graph
        .node(named)
        .and_then(|n| n.pose)
        .is_some_and(|p| (p[0] - xy[0]).hypot(p[1] - xy[1]) <= 0.5 * t_d_m);
    nearest == Some(named) || near
}

/// What trials on `graph` run on: the classifier's t_d (m), the simulated robot, and
/// the graph's state machine taking trials.
pub fn trial_rig(
    info: &RunInfo,
    world: &World,
    graph: &ViewGraph,
    seed: u64,
) -> Result<(f64, Robot, Machine)> {
    let config = trial_config(info, world, seed)?;
    let t_d_m = config.t_d_m;
    let robot = Robot::new(world.clone(), seed, info.rate_hz, info.ideal_views)?;
    let machine = Machine::for_trials(MachineConfig::new(config, info.rate_hz, 0.0), graph.clone());
    Ok((t_d_m, robot, machine))
}

/// Trials from random poses, the robot told only the goal: see the module
/// documentation.
pub fn run_from_random(
    info: &RunInfo,
    world: &World,
    graph: &ViewGraph,
    trials: usize,
    seed: u64,
    from: StartFrom,
) -> Result<NavigationResult> {
    let (t_d_m, mut robot, mut machine) = trial_rig(info, world, graph, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0f5a_2700);
    let mut outcomes = Vec::new();
    let (mut correct, mut guessed) = (0, 0);
    let mut guesses = ChaCha8Rng::seed_from_u64(seed ^ 0x9e55_0000_0000_0001);
    while outcomes.len() < trials {
        let Some((start, nearest)) = random_start(world, graph, t_d_m, from, &mut rng) else {
            return Err(input(
                "no free pose near the graph's recorded nodes to start from",
            ));
        };
        let hops = graph.hops_from(nearest);
        let goals: Vec<u64> = graph
            .nodes()
            .filter(|n| n.pose.is_some() && hops[n.id as usize] >= MIN_TRIAL_HOPS)
            .map(|n| n.id)
            .collect();
        if goals.is_empty() {
            continue;
        }
        let goal = goals[rng.random_range(0..goals.len())];
        let Some((mut outcome, _)) = Outcome::undriven(graph, nearest, goal, world.diagonal_m())
        else {
            continue;
        };
        outcome.start = [start.x_m, start.y_m];
        robot.teleport(start)?;
        let mut decided_at: Option<[f64; 2]> = None;
        let id = outcomes.len() as u64;
        let (report, _) = run_trial_with(
            &mut robot,
            &mut machine,
            id,
            Trial::Goto { target: goal },
            |robot, machine, _| {
                if decided_at.is_none() && machine.trial_route().and_then(|r| r.start()).is_some() {
                    let p = robot.sim().pose();
                    decided_at = Some([p.x_m, p.y_m]);
                }
                Ok(())
            },
        )?;
        let at = decided_at.unwrap_or_else(|| {
            let p = robot.sim().pose();
            [p.x_m, p.y_m]
        });
        if report
            .start
            .is_some_and(|k| recognised_correctly(graph, k, at, t_d_m))
        {
            correct += 1;
        }
        let guess = guesses.random_range(0..graph.node_count() as u64);
        if recognised_correctly(graph, guess, at, t_d_m) {
            guessed += 1;
        }
        outcome.ended(&report, robot.sim().pose());
        outcomes.push(outcome);
    }
    let mut result = NavigationResult::from_outcomes(world, &outcomes);
    result.from = from.name();
    result.recognition_rate = Some(correct as f64 / trials as f64);
    result.random_recognition_rate = Some(guessed as f64 / trials as f64);
    Ok(result)
}

/// Runs `trials` navigation trials on `graph`, learnt in `world` with `info`'s settings.
pub fn run_on(
    info: &RunInfo,
    world: &World,
    graph: &ViewGraph,
    trials: usize,
    seed: u64,
) -> Result<NavigationResult> {
    let (_, mut robot, mut machine) = trial_rig(info, world, graph, seed)?;
    let mut outcomes = Vec::new();
    for (id, (a, b)) in trial_pairs(graph, trials, seed)?.into_iter().enumerate() {
        let Some((mut outcome, start)) = Outcome::undriven(graph, a, b, world.diagonal_m()) else {
            continue;
        };
        // Nodes of different components: no path, nothing to drive.
        if graph.path(a, b, &Default::default()).is_some() {
            robot.teleport(start)?;
            let trial = Trial::Navigate { from: a, target: b };
            let (report, _) = run_trial(&mut robot, &mut machine, id as u64, trial)?;
            outcome.ended(&report, robot.sim().pose());
        }
        outcomes.push(outcome);
    }
    Ok(NavigationResult::from_outcomes(world, &outcomes))
}

/// The learner settings trials run with: the run's threshold, t_d and strategy.
pub fn trial_config(info: &RunInfo, world: &World, seed: u64) -> Result<LearnerConfig> {
    let strategy = Strategy::parse(&info.strategy).map_err(input)?;
    let t_d_m = info.t_d_m.unwrap_or(PAPER_T_D * world.diagonal_m());
    // (Folders from before t_d was recorded were explored with the paper's tenth.)
    Ok(LearnerConfig::new(
        info.close_threshold,
        t_d_m,
        strategy,
        seed,
    ))
}

/// Fewest links between a trial's start and goal nodes.
pub const MIN_TRIAL_HOPS: usize = 3;

/// `trials` random pairs of nodes with recorded poses, drawn uniformly from `seed` among
/// all pairs at least [`MIN_TRIAL_HOPS`] links apart; a pair in different components is
/// drawn too (and counts as a failure, `no_path`).
pub fn trial_pairs(graph: &ViewGraph, trials: usize, seed: u64) -> Result<Vec<(u64, u64)>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let hops: Vec<Vec<usize>> = (0..graph.node_count() as u64)
        .map(|i| graph.hops_from(i))
        .collect();
    let nodes: Vec<u64> = graph
        .nodes()
        .filter(|n| n.pose.is_some())
        .map(|n| n.id)
        .collect();
    let apart = |a: u64, b: u64| hops[a as usize][b as usize] >= MIN_TRIAL_HOPS;
    let candidates: Vec<(u64, u64)> = nodes
        .iter()
        .flat_map(|&a| nodes.iter().map(move |&b| (a, b)))
        .filter(|&(a, b)| apart(a, b))
        .collect();
    if candidates.is_empty() {
        return Err(input(format!(
            "the graph has no two nodes {MIN_TRIAL_HOPS} or more links apart to navigate between"
        )));
    }
    Ok((0..trials)
        .map(|_| candidates[rng.random_range(0..candidates.len())])
        .collect())
}

/// How close to goal `b` a trial from `a` must end: min(0.5 × the length of the last
/// link of the path planned from `a`, 0.05 × diagonal), from the recorded positions
/// (the link test's rule).
pub fn goal_tolerance_m(graph: &ViewGraph, a: u64, b: u64, diagonal_m: f64) -> f64 {
    let last_link = graph
        .path(a, b, &Default::default())
        .filter(|p| p.len() >= 2)
        .and_then(|p| {
            let q = graph.node(p[p.len() - 2])?.pose?;
            let g = graph.node(b)?.pose?;
            Some((q[0] - g[0]).hypot(q[1] - g[1]))
        })
        .unwrap_or(f64::INFINITY);
    (0.5 * last_link).min(0.05 * diagonal_m)
}

/// How one navigation trial ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// How the route ended.
    pub end: RouteEnd,
    /// Distance from the goal node's true position at the end, m.
    pub off_m: f64,
    /// Distance driven, m.
    pub driven_m: f64,
    /// Links given up on the way.
    pub replans: u32,
    /// Re-localisations on the way.
    pub relocalised: u32,
    /// The start node's true position.
    pub start: [f64; 2],
    /// The goal node's true position.
    pub goal: [f64; 2],
    /// How close to the goal counts as arrived, m ([`goal_tolerance_m`]).
    pub tolerance_m: f64,
}

impl Outcome {
    /// Takes in how the driven trial ended: its report, and the pose it left the robot in.
    pub fn ended(&mut self, report: &Report, at: Pose) {
        self.end = RouteEnd::from_state(report.state).unwrap_or(RouteEnd::Lost);
        self.off_m = off_by(at, self.goal);
        self.driven_m = report.driven_m;
        self.replans = report.replans;
        self.relocalised = report.relocalised;
    }

    /// A trial from node `a` to node `b` before it is driven (`NoPath`, infinitely far
    /// off), and the start pose: `a`'s recorded one. `None` when either node has no
    /// recorded pose.
    pub fn undriven(graph: &ViewGraph, a: u64, b: u64, diagonal_m: f64) -> Option<(Outcome, Pose)> {
        let pa = graph.node(a)?.pose?;
        let pb = graph.node(b)?.pose?;
        let outcome = Outcome {
            end: RouteEnd::NoPath,
            off_m: f64::INFINITY,
            driven_m: 0.0,
            replans: 0,
            relocalised: 0,
            start: [pa[0], pa[1]],
            goal: [pb[0], pb[1]],
            tolerance_m: goal_tolerance_m(graph, a, b, diagonal_m),
        };
        Some((outcome, Pose::new(pa[0], pa[1], pa[2])))
    }
}

impl NavigationResult {
    /// The result of these trials in `world`. Success: the route judged itself arrived
    /// within the trial's tolerance of the goal node's true position.
    pub fn from_outcomes(world: &World, outcomes: &[Outcome]) -> NavigationResult {
        let (mut succeeded, mut replans, mut relocalised) = (0, 0, 0);
        let mut failures = Failures::default();
        let mut efficiency = Vec::new();
        for o in outcomes {
            replans += o.replans as usize;
            relocalised += o.relocalised as usize;
            match o.end {
                RouteEnd::Arrived if o.off_m <= o.tolerance_m => {
                    succeeded += 1;
                    if let Some(shortest) = free_space_distance(world, o.start, o.goal, 0.0275)
                        && o.driven_m > 0.0
                    {
                        efficiency.push((shortest / o.driven_m).min(1.0));
                    }
                }
                RouteEnd::Arrived => failures.off_target += 1,
                RouteEnd::NoPath => failures.no_path += 1,
                RouteEnd::NotRecognised => failures.not_recognised += 1,
                RouteEnd::Lost | RouteEnd::TimedOut => failures.lost += 1,
            }
        }
        let trials = outcomes.len();
        NavigationResult {
            from: StartFrom::Node.name(),
            trials,
            succeeded,
            success_rate: if trials == 0 {
                0.0
            } else {
                succeeded as f64 / trials as f64
            },
            path_efficiency: if efficiency.is_empty() {
                0.0
            } else {
                efficiency.iter().sum::<f64>() / efficiency.len() as f64
            },
            replans,
            relocalised,
            recognition_rate: None,
            random_recognition_rate: None,
            failures,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_space_distance_goes_round_obstacles() {
        let w = World::parse(
            "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"plain\"\nfloor_grey = 0.25\nsky_grey = 0.9\n\
             [[obstacle]]\nvertices = [[0.45,0.0],[0.55,0.0],[0.55,0.8],[0.45,0.8]]\nheight = 0.1\ngrey = 0.5\n\
             [start]\npose = [0.2, 0.5, 0]\n",
            Path::new("t.toml"),
        )
        .expect("world");
        let open = free_space_distance(&w, [0.2, 0.9], [0.8, 0.9], 0.0).expect("path");
        assert!((open - 0.6).abs() < 0.02, "{open}");
        // Round the wall's end at y = 0.8: 2·√(0.25² + 0.6²) + 0.1 = 1.40 exactly; an
        // 8-neighbour grid overestimates straight runs by at most 1 / cos 22.5° (8.2 %).
        let round = free_space_distance(&w, [0.2, 0.2], [0.8, 0.2], 0.0).expect("path");
        let exact = 2.0 * 0.25f64.hypot(0.6) + 0.1;
        assert!(
            round >= exact - 0.02 && round <= exact * 1.083,
            "{round} against {exact}"
        );
    }
}
