//! The link test, one rule for `vg explore` and `vg run`: every link is tried in both
//! directions. The robot is placed at the source node's recorded pose (position and
//! heading) and homes to the target with the running system; a try succeeds only if the
//! robot declares arrival within the homing budget **and** ends within
//! min(0.5 × link length, 0.05 × diagonal) of the target's recorded position.
//!
//! Two baselines are scored beside it, and both must be near zero for the rate to mean
//! anything: `start_declared_rate`, the share of tries in which arrival was declared
//! within [`START_FRAMES`] frames at the source (arrival before moving), and
//! `random_rate`, the same budget driven straight in a random direction from the source
//! pose and scored by the same rule.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_graph::{EdgeKind, ViewGraph};
use vg_sim::{Pose, SimConfig, Simulation, World};

use crate::harness::Growth;

/// Frames at the source within which a declared arrival counts as "before moving".
pub const START_FRAMES: u64 = 5;

/// One directed try of a link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkTry {
    /// Source node.
    pub from: u64,
    /// Target node.
    pub to: u64,
    /// The source node's recorded pose: where the robot is placed.
    pub start: Pose,
    /// The target node's recorded position, m.
    pub goal: [f64; 2],
    /// The link's length (between the recorded positions), m.
    pub link_m: f64,
}

impl LinkTry {
    /// How close to the goal the robot must end: min(0.5 × link length, 0.05 × diagonal).
    pub fn tolerance_m(&self, diagonal_m: f64) -> f64 {
        (0.5 * self.link_m).min(0.05 * diagonal_m)
    }
}

/// How one try ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TryOutcome {
    /// The robot declared arrival within the budget.
    pub declared: bool,
    /// Frames the try took (the declaring frame included).
    pub frames: u64,
    /// Distance of the final position from the goal, m.
    pub off_m: f64,
}

/// The link test's result (`link_test` in the JSON of `vg explore` and `vg run`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkTest {
    /// Directed tries: 2 × links.
    pub tried: usize,
    /// Tries that declared arrival and ended within tolerance.
    pub succeeded: usize,
    /// succeeded / tried.
    pub rate: f64,
    /// Median link length, m.
    pub median_link_m: f64,
    /// Median over tries of final error / link length.
    pub median_final_error_ratio: f64,
    /// Baseline: share of tries declared arrived within [`START_FRAMES`] at the source.
    pub start_declared_rate: f64,
    /// Baseline: share of random straight drives of the same budget within tolerance.
    pub random_rate: f64,
    /// The tries that failed, as `[from, to]` node ids, in the order tried (what
    /// `vg graph show` draws in red).
    pub failed: Vec<[u64; 2]>,
}

/// The directed tries of `graph`'s links, in graph order, both directions of each link
/// one after the other. Links without recorded poses are skipped.
pub fn tries(graph: &ViewGraph) -> Vec<LinkTry> {
    let mut out = Vec::new();
    for &(a, b, kind) in graph.edges() {
        if kind != EdgeKind::Link {
            continue;
        }
        let (Some(pa), Some(pb)) = (
            graph.node(a).and_then(|n| n.pose),
            graph.node(b).and_then(|n| n.pose),
        ) else {
            continue;
        };
        let link_m = (pa[0] - pb[0]).hypot(pa[1] - pb[1]);
        for (p, q, from, to) in [(pa, pb, a, b), (pb, pa, b, a)] {
            out.push(LinkTry {
                from,
                to,
                start: Pose::new(p[0], p[1], p[2]),
                goal: [q[0], q[1]],
                link_m,
            });
        }
    }
    out
}

/// Whether a try succeeded by the rule of the module documentation.
pub fn succeeded(t: &LinkTry, o: &TryOutcome, diagonal_m: f64) -> bool {
    o.declared && o.off_m <= t.tolerance_m(diagonal_m)
}

/// Scores `outcomes` (one per try, in order; `None`: the try could not be run, a
/// failure) and the random baseline.
pub fn score(
    tries: &[LinkTry],
    outcomes: &[Option<TryOutcome>],
    random_rate: f64,
    diagonal_m: f64,
) -> LinkTest {
    let n = tries.len();
    let failed: Vec<[u64; 2]> = tries
        .iter()
        .enumerate()
        .filter(|&(k, t)| {
            !outcomes
                .get(k)
                .copied()
                .flatten()
                .is_some_and(|o| succeeded(t, &o, diagonal_m))
        })
        .map(|(_, t)| [t.from, t.to])
        .collect();
    let ok = n - failed.len();
    let early = outcomes
        .iter()
        .filter(|o| o.is_some_and(|o| o.declared && o.frames <= START_FRAMES))
        .count();
    let ratios: Vec<f64> = tries
        .iter()
        .zip(outcomes)
        .map(|(t, o)| o.map_or(f64::INFINITY, |o| o.off_m / t.link_m.max(1e-9)))
        .collect();
    let lengths: Vec<f64> = tries.iter().step_by(2).map(|t| t.link_m).collect();
    LinkTest {
        tried: n,
        succeeded: ok,
        rate: share(ok, n),
        median_link_m: median(&lengths),
        median_final_error_ratio: median(&ratios),
        start_declared_rate: share(early, n),
        random_rate,
        failed,
    }
}

/// The random baseline: from each try's source pose, turn to a uniformly random heading
/// and drive straight at `cruise_mps` for `budget_s` (stopped by obstacles as the
/// simulated body is), then "declare arrival"; the share within tolerance.
pub fn random_baseline(
    world: &World,
    tries: &[LinkTry],
    budget_s: f64,
    cruise_mps: f64,
    seed: u64,
) -> anyhow::Result<f64> {
    if tries.is_empty() {
        return Ok(0.0);
    }
    let mut sim = Simulation::new(world.clone(), SimConfig::default(), seed)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0bad_5eed);
    let dt = 0.1;
    let steps = (budget_s / dt).ceil() as usize;
    let mut ok = 0;
    for t in tries {
        let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        sim.teleport(Pose::new(t.start.x_m, t.start.y_m, heading))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        for _ in 0..steps {
            sim.step(cruise_mps, cruise_mps, dt);
        }
        let p = sim.pose();
        let off = (p.x_m - t.goal[0]).hypot(p.y_m - t.goal[1]);
        if off <= t.tolerance_m(world.diagonal_m()) {
            ok += 1;
        }
    }
    Ok(share(ok, tries.len()))
}

fn share(k: usize, n: usize) -> f64 {
    if n == 0 { 0.0 } else { k as f64 / n as f64 }
}

pub use crate::stats::median;

/// The longest stretch of exploration with no node and no link added, s: between the
/// points of `growth` (in time order) where the counts change, from 0 to `duration_s`.
pub fn longest_stall_s(growth: &[Growth], duration_s: f64) -> f64 {
    let mut t: Vec<f64> = growth
        .windows(2)
        .filter(|w| (w[0].nodes, w[0].links) != (w[1].nodes, w[1].links))
        .map(|w| w[1].t_s)
        .collect();
    t.push(0.0);
    t.push(duration_s);
    t.sort_by(f64::total_cmp);
    t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(link_m: f64) -> LinkTry {
        LinkTry {
            from: 0,
            to: 1,
            start: Pose::new(0.0, 0.0, 0.0),
            goal: [link_m, 0.0],
            link_m,
        }
    }

    #[test]
    fn the_tolerance_is_half_the_link_up_to_a_twentieth_of_the_diagonal() {
        assert!((one(0.04).tolerance_m(1.414) - 0.02).abs() < 1e-12);
        assert!((one(0.40).tolerance_m(1.414) - 0.0707).abs() < 1e-12);
    }

    #[test]
    fn staying_put_fails_and_declaring_at_the_start_is_counted() {
        let t = one(0.05);
        // Declared at once, at the source: off by the whole link.
        let stay = TryOutcome {
            declared: true,
            frames: 1,
            off_m: 0.05,
        };
        assert!(!succeeded(&t, &stay, 1.414));
        let s = score(&[t, t], &[Some(stay), None], 0.0, 1.414);
        assert_eq!((s.tried, s.succeeded), (2, 0));
        assert_eq!(s.start_declared_rate, 0.5);
        // Arrived near the goal, but only by luck without declaring: a failure too.
        let quiet = TryOutcome {
            declared: false,
            frames: 100,
            off_m: 0.001,
        };
        assert!(!succeeded(&t, &quiet, 1.414));
        let good = TryOutcome {
            declared: true,
            frames: 40,
            off_m: 0.01,
        };
        assert!(succeeded(&t, &good, 1.414));
    }

    #[test]
    fn the_failed_tries_are_named_in_order() {
        let (a, b) = (
            one(0.05),
            LinkTry {
                from: 1,
                to: 0,
                ..one(0.05)
            },
        );
        let c = LinkTry {
            from: 1,
            to: 2,
            ..one(0.05)
        };
        let good = TryOutcome {
            declared: true,
            frames: 40,
            off_m: 0.01,
        };
        let far = TryOutcome {
            off_m: 0.04,
            ..good
        };
        // A success, a try ending too far off, and one that could not be run.
        let s = score(&[a, b, c], &[Some(good), Some(far), None], 0.0, 1.414);
        assert_eq!(s.succeeded, 1);
        assert_eq!(s.failed, vec![[1, 0], [1, 2]]);
        // Fewer outcomes than tries: the missing ones failed.
        let s = score(&[a, b], &[Some(good)], 0.0, 1.414);
        assert_eq!((s.succeeded, s.failed.clone()), (1, vec![[1, 0]]));
    }

    /// A growth curve with a change at each of `at` (and unchanged points between).
    fn growth(at: &[f64]) -> Vec<Growth> {
        let mut g = vec![Growth {
            t_s: 0.0,
            nodes: 0,
            links: 0,
        }];
        for (k, &t) in at.iter().enumerate() {
            // A periodic point that changes nothing, then the change.
            g.push(Growth {
                t_s: t - 0.5,
                ..g[g.len() - 1]
            });
            g.push(Growth {
                t_s: t,
                nodes: k + 1,
                links: k,
            });
        }
        g
    }

    #[test]
    fn stalls_count_from_the_start_and_to_the_end() {
        assert_eq!(longest_stall_s(&growth(&[]), 100.0), 100.0);
        assert_eq!(longest_stall_s(&growth(&[10.0, 20.0, 70.0]), 100.0), 50.0);
        assert_eq!(longest_stall_s(&growth(&[5.0, 90.0]), 100.0), 85.0);
    }

    #[test]
    fn the_random_baseline_rarely_lands_on_a_link_end() {
        let world = World::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../worlds/triangles.toml"
        )))
        .expect("world");
        // Links of 5 cm from the arena's middle in all directions.
        let tries: Vec<LinkTry> = (0..200)
            .map(|k| {
                let a = k as f64 * 0.1;
                LinkTry {
                    from: 0,
                    to: 1,
                    start: Pose::new(0.5, 0.5, 0.0),
                    goal: [0.5 + 0.05 * a.cos(), 0.5 + 0.05 * a.sin()],
                    link_m: 0.05,
                }
            })
            .collect();
        let r = random_baseline(&world, &tries, 18.5, 0.05, 1).expect("baseline");
        assert!(r < 0.02, "{r}");
    }
}
