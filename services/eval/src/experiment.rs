//! `vg experiment strategies`: every exploration strategy on every world and seed, run
//! in parallel on all cores, with a table of nodes, links, link-test rate, coverage and
//! navigation success: where we show which strategy works best (the paper describes its
//! strategies only qualitatively).

use std::path::{Path, PathBuf};

use anyhow::Result;
use crossbeam::channel;
use serde::Serialize;
use vg_graph::{Strategy, ViewGraph};
use vg_sim::World;

use crate::explore::{ExploreConfig, explore};
use crate::navigation::run_on;
use crate::run_info::RunInfo;

/// The strategies compared when none are named.
pub const STRATEGIES: [&str; 7] = [
    "brownian",
    "kinesis",
    "fixed:60",
    "open-angle",
    "max-links:4",
    "nonlinks",
    "default",
];

/// One run of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Run {
    /// World file.
    pub world: String,
    /// Strategy spec.
    pub strategy: String,
    /// Seed.
    pub seed: u64,
    /// Nodes.
    pub nodes: usize,
    /// Links.
    pub links: usize,
    /// Link-test success rate.
    pub link_test_rate: f64,
    /// Fraction of free space within t_d of a node.
    pub coverage: f64,
    /// Navigation success rate.
    pub navigation: f64,
}

/// A strategy's means over worlds and seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Strategy spec.
    pub strategy: String,
    /// Mean nodes.
    pub nodes: f64,
    /// Mean links.
    pub links: f64,
    /// Mean link-test rate.
    pub link_test_rate: f64,
    /// Mean coverage.
    pub coverage: f64,
    /// Mean navigation success.
    pub navigation: f64,
}

/// The whole experiment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Experiment {
    /// Simulated seconds per run.
    pub duration_s: f64,
    /// Every run.
    pub runs: Vec<Run>,
    /// Means per strategy, in the order asked for.
    pub summary: Vec<Summary>,
}

/// Fraction of the free space (for the robot) within `radius` of some node.
pub fn coverage(world: &World, graph: &ViewGraph, radius: f64) -> f64 {
    let h = world.diagonal_m() / 100.0;
    let nodes: Vec<[f64; 3]> = graph.nodes().filter_map(|n| n.pose).collect();
    let (mut free, mut covered) = (0usize, 0usize);
    let mut y = 0.5 * h;
    while y < world.depth_m {
        let mut x = 0.5 * h;
        while x < world.width_m {
            if world.is_free(vg_sim::Pose::new(x, y, 0.0).position(), 0.0275) {
                free += 1;
                if nodes.iter().any(|p| (p[0] - x).hypot(p[1] - y) <= radius) {
                    covered += 1;
                }
            }
            x += h;
        }
        y += h;
    }
    if free == 0 {
        0.0
    } else {
        covered as f64 / free as f64
    }
}

struct Job {
    world_path: PathBuf,
    world: World,
    strategy: Strategy,
    seed: u64,
}

/// How each run of an experiment goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Seeds per world and strategy (1…N).
    pub seeds: u64,
    /// Simulated seconds of exploration per run.
    pub duration_s: f64,
    /// Navigation trials per run.
    pub trials: usize,
    /// Segments of each run's calibration drive.
    pub calibration_segments: usize,
}

fn one(job: &Job, settings: &Settings) -> Result<Run> {
    let (duration_s, trials) = (settings.duration_s, settings.trials);
    let config = ExploreConfig {
        duration_s,
        strategy: job.strategy.clone(),
        seed: job.seed,
        ideal_views: false,
        rate_hz: 10.0,
        close: None,
        calibration: None,
        classifier: crate::explore::ClassifierKind::Learned,
        calibration_segments: settings.calibration_segments,
        t_d: crate::harness::LOOP_T_D,
    };
    let (result, graph) = explore(&job.world, &config, &mut |_| {})?;
    let info = RunInfo {
        world: job.world_path.display().to_string(),
        seed: job.seed,
        close_threshold: result.close_threshold,
        rate_hz: config.rate_hz,
        ideal_views: false,
        strategy: job.strategy.spec.clone(),
        t_d_m: Some(result.t_d_m),
    };
    let navigation = if graph.node_count() >= 2 {
        run_on(&info, &job.world, &graph, trials, job.seed)?.success_rate
    } else {
        0.0
    };
    Ok(Run {
        world: job.world_path.display().to_string(),
        strategy: job.strategy.spec.clone(),
        seed: job.seed,
        nodes: result.nodes,
        links: result.links,
        link_test_rate: result.link_test.rate,
        coverage: coverage(&job.world, &graph, job.world.diagonal_m() / 10.0),
        navigation,
    })
}

/// Runs every strategy on every world and seed on `threads` threads; `progress` is told
/// of each finished run.
pub fn run(
    worlds: &[(PathBuf, World)],
    strategies: &[Strategy],
    settings: &Settings,
    threads: usize,
    progress: &(dyn Fn(&Run) + Sync),
) -> Result<Experiment> {
    let Settings {
        seeds,
        duration_s,
        trials,
        ..
    } = *settings;
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(vg_node::process::invalid(
            "duration_s",
            "be a positive number of seconds",
        ));
    }
    if seeds == 0 {
        return Err(vg_node::process::invalid("seeds", "be at least 1"));
    }
    if trials == 0 {
        return Err(vg_node::process::invalid("trials", "be at least 1"));
    }
    let mut jobs = Vec::new();
    for (path, world) in worlds {
        for s in strategies {
            for seed in 1..=seeds {
                jobs.push(Job {
                    world_path: path.clone(),
                    world: world.clone(),
                    strategy: s.clone(),
                    seed,
                });
            }
        }
    }
    let (todo_tx, todo_rx) = channel::unbounded::<(usize, &Job)>();
    let (done_tx, done_rx) = channel::unbounded::<(usize, Result<Run>)>();
    for j in jobs.iter().enumerate() {
        // The receiver lives until the scope below ends: sending cannot fail here.
        let _ = todo_tx.send(j);
    }
    drop(todo_tx);
    crossbeam::scope(|scope| {
        for _ in 0..threads.max(1) {
            let (rx, tx) = (todo_rx.clone(), done_tx.clone());
            scope.spawn(move |_| {
                while let Ok((i, job)) = rx.recv() {
                    let r = one(job, settings);
                    if let Ok(run) = &r {
                        progress(run);
                    }
                    if tx.send((i, r)).is_err() {
                        return;
                    }
                }
            });
        }
    })
    .map_err(|_| anyhow::anyhow!("an experiment thread panicked"))?;
    drop(done_tx);
    let mut results: Vec<(usize, Run)> = Vec::with_capacity(jobs.len());
    for (i, r) in done_rx.iter() {
        results.push((i, r?));
    }
    results.sort_by_key(|r| r.0);
    let runs: Vec<Run> = results.into_iter().map(|r| r.1).collect();
    let summary = strategies
        .iter()
        .map(|s| {
            let mine: Vec<&Run> = runs.iter().filter(|r| r.strategy == s.spec).collect();
            let n = mine.len().max(1) as f64;
            let mean = |f: &dyn Fn(&Run) -> f64| mine.iter().map(|r| f(r)).sum::<f64>() / n;
            Summary {
                strategy: s.spec.clone(),
                nodes: mean(&|r| r.nodes as f64),
                links: mean(&|r| r.links as f64),
                link_test_rate: mean(&|r| r.link_test_rate),
                coverage: mean(&|r| r.coverage),
                navigation: mean(&|r| r.navigation),
            }
        })
        .collect();
    Ok(Experiment {
        duration_s,
        runs,
        summary,
    })
}

/// The table as text.
pub fn table(e: &Experiment) -> String {
    let mut out = format!(
        "{:<42} {:>7} {:>7} {:>10} {:>9} {:>11}\n",
        "strategy", "nodes", "links", "link test", "coverage", "navigation"
    );
    for s in &e.summary {
        out.push_str(&format!(
            "{:<42} {:>7.1} {:>7.1} {:>9.1}% {:>8.1}% {:>10.1}%\n",
            s.strategy,
            s.nodes,
            s.links,
            100.0 * s.link_test_rate,
            100.0 * s.coverage,
            100.0 * s.navigation
        ));
    }
    out
}

/// Loads the comma-separated world files of `--worlds`.
pub fn load_worlds(list: &str) -> Result<Vec<(PathBuf, World)>> {
    list.split(',')
        .map(|w| {
            let p = PathBuf::from(w.trim());
            let world = crate::world::load_world(Path::new(&p))?;
            Ok((p, world))
        })
        .collect()
}
