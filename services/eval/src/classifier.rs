//! `vg eval classifier`: the paper's Fig. 2 protocol. The robot explores in straight
//! segments of random direction and of length U[0, 2·t_d] (t_d = diagonal / 10),
//! stopping early where an obstacle is in the way, and takes a snapshot after each.
//! Consecutive snapshots make a pair, "close" when they are less than t_d apart. The
//! first pairs train, the pairs recorded after them test.

use std::f64::consts::TAU;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_sim::{Pose, World};
use vg_vision::classifier::{FEATURES, Learned, Threshold, features};
use vg_vision::homing::HomingGrid;
use vg_vision::view::aligned_distance;

use crate::views::{ViewMaker, ViewSource};
use vg_node::process::{input, invalid};

/// Clearance kept from walls and obstacles while exploring, m.
const CLEARANCE_M: f64 = 0.03;

/// The settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassifierEval {
    /// Training pairs.
    pub n_train: usize,
    /// Test pairs.
    pub n_test: usize,
    /// Seed of the exploration.
    pub seed: u64,
    /// How views are made (the paper: 32 samples).
    pub source: ViewSource,
    /// Samples of the robot's rings, which the learned classifier sees.
    pub robot_samples: usize,
}

/// The result (the keys of docs/json.md first).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassifierResult {
    /// Training pairs.
    pub n_train: usize,
    /// Test pairs.
    pub n_test: usize,
    /// The trained aligned-distance threshold.
    pub threshold: f64,
    /// Test error of the threshold classifier.
    pub threshold_error: f64,
    /// Test error of the learned classifier.
    pub learned_error: f64,
    /// The views each classifier saw: the threshold classifier the paper's
    /// (`samples`-sample rings), the learned one the robot's (`robot_samples`), on the
    /// same pairs.
    pub protocol: String,
    /// t_d, m.
    pub t_d_m: f64,
    /// Fraction of test pairs that are close.
    pub close_fraction: f64,
    /// Training error of the threshold classifier.
    pub threshold_train_error: f64,
    /// An experiment on why the threshold errs: its test error when each pair's view
    /// distance is first divided by the scene's mean inverse depth at the pair's two
    /// poses (ground truth, which no robot has). Views change with displacement ÷
    /// depth, so where this is far below `threshold_error`, the plain threshold's error
    /// comes from how much the depth of the scene varies over the arena.
    pub depth_normalised_error: f64,
    /// Training error of the learned classifier.
    pub learned_train_error: f64,
    /// Ring samples of the views the threshold classifier sees.
    pub samples: usize,
    /// Ring samples of the views the learned classifier sees.
    pub robot_samples: usize,
    /// The learned model.
    pub model: Learned,
}

/// The pairs of one exploration, with their features and labels.
pub struct Pairs {
    /// Feature rows.
    pub rows: Vec<[f64; FEATURES]>,
    /// Close (true) or far.
    pub close: Vec<bool>,
}

fn free_travel(world: &World, from: &Pose, dir: f64, want: f64) -> f64 {
    let step = 0.005;
    let mut s = 0.0;
    while s + step <= want {
        let p = Pose::new(
            from.x_m + (s + step) * dir.cos(),
            from.y_m + (s + step) * dir.sin(),
            dir,
        );
        if !world.is_free(p.position(), CLEARANCE_M) {
            return s;
        }
        s += step;
    }
    let p = Pose::new(
        from.x_m + want * dir.cos(),
        from.y_m + want * dir.sin(),
        dir,
    );
    if world.is_free(p.position(), CLEARANCE_M) {
        want
    } else {
        s
    }
}

/// The snapshots' poses of an exploration of `count` segments.
pub fn explore(world: &World, count: usize, t_d: f64, rng: &mut ChaCha8Rng) -> Vec<Pose> {
    let mut at = world.start;
    let mut poses = vec![at];
    while poses.len() < count {
        let want = rng.random_range(0.0..2.0 * t_d);
        // Draw directions until the whole segment is free, so that lengths stay
        // U[0, 2·t_d] as the protocol says; boxed in, take the longest one found.
        let mut dir = rng.random_range(0.0..TAU);
        let mut go = free_travel(world, &at, dir, want);
        for _ in 0..50 {
            if go >= want {
                break;
            }
            let d = rng.random_range(0.0..TAU);
            let g = free_travel(world, &at, d, want);
            if g > go {
                (dir, go) = (d, g);
            }
        }
        at = Pose::new(at.x_m + go * dir.cos(), at.y_m + go * dir.sin(), dir);
        poses.push(at);
    }
    poses
}

/// Labels, paper-resolution distances and learned-model features of the consecutive
/// pairs `range` of `poses`.
fn pairs(
    paper: &mut ViewMaker,
    robot: &mut ViewMaker,
    poses: &[Pose],
    range: std::ops::Range<usize>,
    t_d: f64,
    grid: &HomingGrid,
) -> Result<(Pairs, Vec<f64>, Vec<f64>)> {
    let mut out = Pairs {
        rows: Vec::new(),
        close: Vec::new(),
    };
    let mut distances = Vec::new();
    let mut scales = Vec::new();
    let (mut prev_paper, mut prev_robot) = (
        paper.view(&poses[range.start])?,
        robot.view(&poses[range.start])?,
    );
    for i in range {
        let (next_paper, next_robot) = (paper.view(&poses[i + 1])?, robot.view(&poses[i + 1])?);
        distances.push(f64::from(aligned_distance(&prev_paper, &next_paper)?.0));
        scales.push(0.5 * (inverse_depth(paper, &poses[i]) + inverse_depth(paper, &poses[i + 1])));
        out.rows.push(features(&prev_robot, &next_robot, grid)?);
        out.close
            .push((poses[i + 1].position() - poses[i].position()).norm() < t_d);
        (prev_paper, prev_robot) = (next_paper, next_robot);
    }
    Ok((out, distances, scales))
}

/// Mean inverse depth of the scene around `pose` over 64 azimuths, 1/m (ground truth).
fn inverse_depth(views: &ViewMaker, pose: &Pose) -> f64 {
    let n = 64;
    (0..n)
        .map(|k| 1.0 / views.range_m(pose, TAU * k as f64 / n as f64).max(1e-3))
        .sum::<f64>()
        / n as f64
}

impl ClassifierEval {
    /// Whether the settings can run ([`run`] checks them first too).
    pub fn check(&self) -> Result<()> {
        if self.n_train < 2 {
            return Err(invalid("n_train", "be at least 2"));
        }
        if self.n_test < 1 {
            return Err(invalid("n_test", "be at least 1"));
        }
        let max = vg_interfaces::messages::MAX_RING;
        if !(4..=max).contains(&self.source.samples) {
            return Err(invalid("samples", format!("be in 4…{max}")));
        }
        Ok(())
    }
}

/// Runs the protocol. The threshold classifier sees the paper's views (`source`,
/// 32 samples by default); the learned one sees the robot's own rings of the same
/// pairs (`robot_samples`, 72 by default), as it will in graph learning.
pub fn run(world: &World, eval: &ClassifierEval) -> Result<(ClassifierResult, Vec<(f64, bool)>)> {
    eval.check()?;
    let mut rng = ChaCha8Rng::seed_from_u64(eval.seed);
    let poses = explore(
        world,
        eval.n_train + eval.n_test + 1,
        world.diagonal_m() / 10.0,
        &mut rng,
    );
    let t_d = world.diagonal_m() / 10.0;
    let mut paper = ViewMaker::new(world.clone(), &eval.source, eval.seed)?;
    let robot_source = ViewSource {
        samples: eval.robot_samples,
        ..eval.source.clone()
    };
    let mut robot = ViewMaker::new(world.clone(), &robot_source, eval.seed)?;
    let grid = HomingGrid::for_ring(eval.robot_samples);
    let train_range = 0..eval.n_train;
    let test_range = eval.n_train..eval.n_train + eval.n_test;
    let (train, train_d, train_g) = pairs(&mut paper, &mut robot, &poses, train_range, t_d, &grid)?;
    let (test, test_d, test_g) = pairs(&mut paper, &mut robot, &poses, test_range, t_d, &grid)?;
    let threshold = Threshold::train(&train_d, &train.close).map_err(|e| input(e.to_string()))?;
    let per_depth = |d: &[f64], g: &[f64]| d.iter().zip(g).map(|(d, g)| d / g).collect::<Vec<_>>();
    let (train_n, test_n) = (per_depth(&train_d, &train_g), per_depth(&test_d, &test_g));
    let normalised = Threshold::train(&train_n, &train.close).map_err(|e| input(e.to_string()))?;
    let model = Learned::train(&train.rows, &train.close).map_err(|e| input(e.to_string()))?;
    let rate = |wrong: usize, n: usize| wrong as f64 / n as f64;
    let th_err = |d: &[f64], c: &[bool]| {
        rate(
            d.iter()
                .zip(c)
                .filter(|(d, c)| threshold.close(**d) != **c)
                .count(),
            c.len(),
        )
    };
    let lr_err = |p: &Pairs| {
        rate(
            p.rows
                .iter()
                .zip(&p.close)
                .filter(|(r, c)| model.close(r) != **c)
                .count(),
            p.close.len(),
        )
    };
    let result = ClassifierResult {
        n_train: eval.n_train,
        n_test: eval.n_test,
        threshold: threshold.threshold,
        threshold_error: th_err(&test_d, &test.close),
        learned_error: lr_err(&test),
        protocol: format!(
            "threshold: {}-sample views{}, in [-1, 1]; learned: the robot's {}-sample rings of \
             the same pairs; consecutive segments U[0, 2 t_d], t_d = {t_d:.4} m",
            eval.source.samples,
            if eval.source.through_camera {
                " through the camera"
            } else {
                " (ideal)"
            },
            eval.robot_samples
        ),
        t_d_m: t_d,
        close_fraction: test.close.iter().filter(|c| **c).count() as f64 / test.close.len() as f64,
        threshold_train_error: th_err(&train_d, &train.close),
        depth_normalised_error: rate(
            test_n
                .iter()
                .zip(&test.close)
                .filter(|(d, c)| normalised.close(**d) != **c)
                .count(),
            test.close.len(),
        ),
        learned_train_error: lr_err(&train),
        samples: eval.source.samples,
        robot_samples: eval.robot_samples,
        model,
    };
    Ok((result, test_d.into_iter().zip(test.close).collect()))
}
