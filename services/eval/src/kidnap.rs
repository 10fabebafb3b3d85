//! `vg eval kidnap`: the robot is carried off in the middle of a route, and must notice.
//!
//! Each trial navigates between two random nodes at least
//! [`crate::navigation::MIN_TRIAL_HOPS`] links apart, starting on the first one's
//! recorded pose. [`KIDNAP_AFTER_FRAMES`] frames into the route the simulator teleports
//! the robot (as `sim/control` does) to a random free pose of the explored area (within
//! t_d of a node) at least [`MIN_CARRY_T_D`] × t_d from where it stood, with a random
//! heading. The route is told nothing. A trial counts as *re-localised* when the route
//! noticed the misfit, localised again and settled on a correct node (the nearest
//! recorded one, or one within 0.5 × t_d — the rule of `--from random`), and `frames`
//! is the number of frames from the teleport to that decision. A route that ends
//! before its teleport (a short one, driven in under [`KIDNAP_AFTER_FRAMES`] frames) is
//! no kidnapping: the next pair takes its place, and `replaced` counts them.

use std::path::Path;

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_graph::machine::Trial;
use vg_graph::{RouteEnd, ViewGraph};
use vg_sim::{Pose, World};

use crate::harness::{off_by, run_trial_with};
use crate::navigation::{
    Outcome, StartFrom, random_start, recognised_correctly, trial_pairs, trial_rig,
};
use crate::run_info::{RunInfo, load};
use vg_node::process::{input, invalid};

/// Frames of the route before the robot is carried off.
pub const KIDNAP_AFTER_FRAMES: u64 = 30;
/// The robot is carried at least this many t_d.
pub const MIN_CARRY_T_D: f64 = 3.0;
/// Frames after the teleport within which a re-localisation counts (the bound).
pub const RELOCALISE_WITHIN_FRAMES: u64 = 30;
/// Pairs drawn per teleport asked for, so that routes that end before their teleport
/// can be replaced.
const PAIRS_PER_TRIAL: usize = 4;

/// `vg eval kidnap`'s JSON (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KidnapResult {
    /// Teleports made.
    pub trials: usize,
    /// Share of teleports after which the route re-localised on a correct node within
    /// [`RELOCALISE_WITHIN_FRAMES`] frames.
    pub relocalised_rate: f64,
    /// Median frames from the teleport to the re-localisation, over the trials that
    /// re-localised at all (`null`: none did).
    pub median_frames: Option<f64>,
    /// Share of teleports the route noticed at all (re-localised, right or wrong, at
    /// any time).
    pub noticed_rate: f64,
    /// Share of trials that still reached their goal by the navigation rule.
    pub arrived_rate: f64,
    /// The baseline: the share of teleports after which the node the route believed it
    /// was at before the teleport would have counted as a correct re-localisation
    /// (a route that never re-localises scores this).
    pub unmoved_rate: f64,
    /// The teleports that did not re-localise in time, by cause.
    pub failures: KidnapFailures,
    /// Routes that ended before their teleport, each replaced by the next pair.
    pub replaced: usize,
}

/// Why a teleport did not count as re-localised: each failed teleport counts once, under
/// the first of these that applies.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct KidnapFailures {
    /// The route never noticed it had been carried off.
    pub unnoticed: usize,
    /// It noticed, but no localisation settled on a node.
    pub unsettled: usize,
    /// It settled on a node that is not a correct one.
    pub wrong: usize,
    /// It settled on a correct node, after more than [`RELOCALISE_WITHIN_FRAMES`] frames.
    pub late: usize,
}

/// Runs `trials` kidnappings on the graph in `dir`.
pub fn run(dir: &Path, trials: usize, seed: u64) -> Result<KidnapResult> {
    if trials == 0 {
        return Err(invalid("trials", "be at least 1"));
    }
    let (info, world, graph) = load(dir)?;
    run_on(&info, &world, &graph, trials, seed)
}

/// Runs `trials` kidnappings on `graph`, learnt in `world` with `info`'s settings.
pub fn run_on(
    info: &RunInfo,
    world: &World,
    graph: &ViewGraph,
    trials: usize,
    seed: u64,
) -> Result<KidnapResult> {
    let (t_d_m, mut robot, mut machine) = trial_rig(info, world, graph, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6b1d_0a90);
    let (mut relocalised, mut noticed, mut arrived, mut unmoved) = (0, 0, 0, 0);
    let mut failures = KidnapFailures::default();
    let mut frames_taken = Vec::new();
    let (mut made, mut replaced) = (0, 0);
    // The same pairs, in the same order, as before replacements were drawn: the first
    // `trials` of a longer draw.
    let pairs = trial_pairs(graph, trials * PAIRS_PER_TRIAL, seed)?;
    for (id, (a, b)) in pairs.into_iter().enumerate() {
        if made == trials {
            break;
        }
        let Some((outcome, start)) = Outcome::undriven(graph, a, b, world.diagonal_m()) else {
            continue;
        };
        robot.teleport(start)?;
        let mut teleported_at: Option<u64> = None;
        let mut decided: Option<Decision> = None;
        let mut believed_before: Option<u64> = None;
        let mut carried_to: Option<[f64; 2]> = None;
        let (report, frames_used) = run_trial_with(
            &mut robot,
            &mut machine,
            id as u64,
            Trial::Navigate { from: a, target: b },
            |robot, machine, frame| {
                let route = machine.trial_route();
                if teleported_at.is_none() && frame == KIDNAP_AFTER_FRAMES {
                    let here = robot.sim().pose();
                    believed_before = route.and_then(|r| r.located());
                    let to = carry(world, graph, t_d_m, here, &mut rng)?;
                    robot.carry(to)?;
                    teleported_at = Some(frame);
                    carried_to = Some([to.x_m, to.y_m]);
                } else if let (Some(t0), None, Some(route)) = (teleported_at, decided, route)
                    && route.relocalised() > 0
                    && let Some(k) = route.located()
                {
                    let p = robot.sim().pose();
                    decided = Some(Decision {
                        node: k,
                        frames: frame - t0,
                        at: [p.x_m, p.y_m],
                    });
                }
                Ok(())
            },
        )?;
        let end = RouteEnd::from_state(report.state);
        let last = robot.sim().pose();
        let seen = Seen {
            teleported_at,
            decided,
            relocalised: report.relocalised > 0,
            arrived: end == Some(RouteEnd::Arrived),
            frames_used,
            at: [last.x_m, last.y_m],
        };
        let Some(verdict) = verdict(&seen, b, |k, at| recognised_correctly(graph, k, at, t_d_m))
        else {
            // The route ended before its teleport: the next pair takes its place.
            replaced += 1;
            continue;
        };
        made += 1;
        if let (Some(before), Some(to)) = (believed_before, carried_to)
            && recognised_correctly(graph, before, to, t_d_m)
        {
            unmoved += 1;
        }
        if seen.relocalised {
            noticed += 1;
        }
        match verdict {
            Verdict::Relocalised { frames } => {
                frames_taken.push(frames as f64);
                relocalised += 1;
            }
            Verdict::Late { frames } => {
                frames_taken.push(frames as f64);
                failures.late += 1;
            }
            Verdict::Wrong => failures.wrong += 1,
            Verdict::Unsettled => failures.unsettled += 1,
            Verdict::Unnoticed => failures.unnoticed += 1,
        }
        if seen.arrived && off_by(last, outcome.goal) <= outcome.tolerance_m {
            arrived += 1;
        }
    }
    let median = (!frames_taken.is_empty()).then(|| crate::stats::median(&frames_taken));
    if made < trials {
        return Err(input(format!(
            "only {made} of {} routes lasted the {KIDNAP_AFTER_FRAMES} frames before their \
             teleport: the graph's routes are too short for {trials} kidnappings",
            made + replaced
        )));
    }
    let share = |k: usize| k as f64 / trials as f64;
    Ok(KidnapResult {
        trials,
        relocalised_rate: share(relocalised),
        median_frames: median,
        noticed_rate: share(noticed),
        arrived_rate: share(arrived),
        unmoved_rate: share(unmoved),
        failures,
        replaced,
    })
}

/// A re-localisation the route settled on after the teleport: the node, the frames
/// since the teleport, and where the robot truly was then.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Decision {
    node: u64,
    frames: u64,
    at: [f64; 2],
}

/// What one trial's route did, as the kidnapping loop saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    /// The frame the robot was carried off at (`None`: the route ended first).
    teleported_at: Option<u64>,
    /// The first re-localisation after the teleport seen between frames.
    decided: Option<Decision>,
    /// Whether the route re-localised at all.
    relocalised: bool,
    /// Whether it ended arrived.
    arrived: bool,
    /// Frames the trial ran.
    frames_used: u64,
    /// Where the robot truly was when it ended.
    at: [f64; 2],
}

/// How a kidnapping counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// Settled on a correct node within [`RELOCALISE_WITHIN_FRAMES`] frames.
    Relocalised { frames: u64 },
    /// Settled on a correct node, later.
    Late { frames: u64 },
    /// Settled on a node that is not a correct one.
    Wrong,
    /// Noticed, but no localisation settled.
    Unsettled,
    /// Never noticed.
    Unnoticed,
}

/// The verdict on a trial to `goal`, `correct` saying whether a node is a correct one
/// for a true position; none for a route that ended before its teleport (no
/// kidnapping: the next pair takes its place). A localisation that settles *at* the goal ends the trial on that
/// very frame, which the loop's between-frames look never sees: a route that
/// re-localised and ended arrived with no decision seen settled on the goal on its last
/// frame. (Counted as never settled until session 25: 5 of 300 teleports on triangles
/// and hall, seeds 1–3.)
fn verdict(seen: &Seen, goal: u64, correct: impl Fn(u64, [f64; 2]) -> bool) -> Option<Verdict> {
    let t0 = seen.teleported_at?;
    let decided = seen.decided.or_else(|| {
        (seen.relocalised && seen.arrived).then(|| Decision {
            node: goal,
            frames: seen.frames_used.saturating_sub(t0),
            at: seen.at,
        })
    });
    Some(match decided {
        Some(d) if correct(d.node, d.at) => {
            if d.frames <= RELOCALISE_WITHIN_FRAMES {
                Verdict::Relocalised { frames: d.frames }
            } else {
                Verdict::Late { frames: d.frames }
            }
        }
        Some(_) => Verdict::Wrong,
        None if seen.relocalised => Verdict::Unsettled,
        None => Verdict::Unnoticed,
    })
}

/// A pose of the explored area at least [`MIN_CARRY_T_D`] × t_d from `here`.
fn carry(
    world: &World,
    graph: &ViewGraph,
    t_d_m: f64,
    here: Pose,
    rng: &mut ChaCha8Rng,
) -> Result<Pose> {
    for _ in 0..1000 {
        let Some((p, _)) = random_start(world, graph, t_d_m, StartFrom::Explored, rng) else {
            break;
        };
        if (p.x_m - here.x_m).hypot(p.y_m - here.y_m) >= MIN_CARRY_T_D * t_d_m {
            return Ok(p);
        }
    }
    Err(vg_node::process::input(format!(
        "no pose of the explored area lies {MIN_CARRY_T_D} t_d from the robot to carry it to"
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A trial teleported at frame 30 that ran 80 frames.
    fn seen(decided: Option<Decision>, relocalised: bool, arrived: bool) -> Seen {
        Seen {
            teleported_at: Some(KIDNAP_AFTER_FRAMES),
            decided,
            relocalised,
            arrived,
            frames_used: 80,
            at: [0.5, 0.5],
        }
    }

    fn decision(node: u64, frames: u64) -> Option<Decision> {
        Some(Decision {
            node,
            frames,
            at: [0.2, 0.2],
        })
    }

    /// Node 7 is the correct one wherever the robot is.
    fn seven(node: u64, _at: [f64; 2]) -> bool {
        node == 7
    }

    #[test]
    fn a_route_that_ends_before_its_teleport_is_replaced_whatever_it_did() {
        let short = Seen {
            teleported_at: None,
            ..seen(decision(7, 3), true, true)
        };
        assert_eq!(verdict(&short, 7, seven), None);
        // Carried off on its last frame: a kidnapping, not a replacement.
        let last = Seen {
            frames_used: KIDNAP_AFTER_FRAMES,
            ..seen(None, false, false)
        };
        assert_eq!(verdict(&last, 7, seven), Some(Verdict::Unnoticed));
    }

    #[test]
    fn a_correct_node_counts_within_the_bound_and_is_late_after_it() {
        let bound = RELOCALISE_WITHIN_FRAMES;
        assert_eq!(
            verdict(&seen(decision(7, bound), true, false), 3, seven),
            Some(Verdict::Relocalised { frames: bound })
        );
        assert_eq!(
            verdict(&seen(decision(7, bound + 1), true, false), 3, seven),
            Some(Verdict::Late { frames: bound + 1 })
        );
        assert_eq!(
            verdict(&seen(decision(4, 5), true, true), 7, seven),
            Some(Verdict::Wrong)
        );
    }

    #[test]
    fn a_localisation_on_the_last_frame_of_an_arrival_settled_on_the_goal() {
        // Re-localised and arrived with no decision seen between frames: it settled on
        // the goal on its last frame, 50 frames after the teleport.
        assert_eq!(
            verdict(&seen(None, true, true), 7, seven),
            Some(Verdict::Late { frames: 50 })
        );
        assert_eq!(
            verdict(&seen(None, true, true), 4, seven),
            Some(Verdict::Wrong)
        );
        // Not re-localised, or not arrived: nothing is inferred.
        assert_eq!(
            verdict(&seen(None, false, true), 7, seven),
            Some(Verdict::Unnoticed)
        );
        assert_eq!(
            verdict(&seen(None, true, false), 7, seven),
            Some(Verdict::Unsettled)
        );
        // A decision seen between frames is the one that counts.
        assert_eq!(
            verdict(&seen(decision(7, 12), true, true), 4, seven),
            Some(Verdict::Relocalised { frames: 12 })
        );
    }
}
