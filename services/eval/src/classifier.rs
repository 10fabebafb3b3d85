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

use crate::stats::median;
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
    /// σ of the threshold's views' receptive fields in azimuth, degrees.
    pub sigma_deg: f64,
    /// Median view distance of the test pairs (the threshold's views) by their true
    /// separation, in ten bins of 0.2 t_d from 0 to 2 t_d (ground truth, evaluation only).
    /// Where it stops rising before t_d, pairs just inside and well outside t_d look
    /// alike to any threshold.
    pub median_distance_by_separation: Vec<f64>,
    /// The bin 0.8–1.0 t_d of `median_distance_by_separation` over the bin 1.8–2.0 t_d:
    /// near 1 where views have stopped changing by t_d, the lower the better a threshold
    /// at t_d can do.
    pub near_far_ratio: f64,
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

/// What [`pairs`] measures of each pair.
struct Measured {
    /// The learned model's features and the labels.
    pairs: Pairs,
    /// Aligned distances of the paper-resolution views.
    distances: Vec<f64>,
    /// Mean inverse depth at the pair's two poses, 1/m (ground truth).
    scales: Vec<f64>,
    /// True separation of the pair, m (ground truth).
    separations: Vec<f64>,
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
) -> Result<Measured> {
    let mut out = Pairs {
        rows: Vec::new(),
        close: Vec::new(),
    };
    let mut distances = Vec::new();
    let mut scales = Vec::new();
    let mut separations = Vec::new();
    let (mut prev_paper, mut prev_robot) = (
        paper.view(&poses[range.start])?,
        robot.view(&poses[range.start])?,
    );
    for i in range {
        let (next_paper, next_robot) = (paper.view(&poses[i + 1])?, robot.view(&poses[i + 1])?);
        distances.push(f64::from(aligned_distance(&prev_paper, &next_paper)?.0));
        scales.push(0.5 * (inverse_depth(paper, &poses[i]) + inverse_depth(paper, &poses[i + 1])));
        out.rows.push(features(&prev_robot, &next_robot, grid)?);
        let separation = (poses[i + 1].position() - poses[i].position()).norm();
        out.close.push(separation < t_d);
        separations.push(separation);
        (prev_paper, prev_robot) = (next_paper, next_robot);
    }
    Ok(Measured {
        pairs: out,
        distances,
        scales,
        separations,
    })
}

/// Bins of the separation profile: 0.2 t_d each, 0 to 2 t_d.
const SEPARATION_BINS: usize = 10;

/// The median of `distances` in each of [`SEPARATION_BINS`] bins of `separations`
/// (0.2 t_d each); NaN for an empty bin.
fn median_by_separation(distances: &[f64], separations: &[f64], t_d: f64) -> Vec<f64> {
    let mut bins = vec![Vec::new(); SEPARATION_BINS];
    for (d, s) in distances.iter().zip(separations) {
        let k = (s / t_d * SEPARATION_BINS as f64 / 2.0).floor();
        if k >= 0.0 && (k as usize) < SEPARATION_BINS {
            bins[k as usize].push(*d);
        }
    }
    bins.iter()
        .map(|b| if b.is_empty() { f64::NAN } else { median(b) })
        .collect()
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
    /// How the threshold's ideal views sample the panorama.
    fn ring(&self) -> vg_sim::RingConfig {
        vg_sim::RingConfig {
            samples: self.source.samples,
            sigma_deg: self.source.sigma_deg,
        }
    }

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
        if self.source.sigma_deg.is_some() {
            // The samples are checked above: what the ring refuses now is σ.
            self.ring()
                .validate()
                .map_err(|_| invalid("sigma_deg", "be a number of degrees in (0, 90]"))?;
            if self.source.through_camera {
                return Err(invalid(
                    "sigma_deg",
                    "be left out with --through-camera: it shapes ideal views only",
                ));
            }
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
        sigma_deg: None,
        ..eval.source.clone()
    };
    let mut robot = ViewMaker::new(world.clone(), &robot_source, eval.seed)?;
    let grid = HomingGrid::for_ring(eval.robot_samples);
    let train_range = 0..eval.n_train;
    let test_range = eval.n_train..eval.n_train + eval.n_test;
    let Measured {
        pairs: train,
        distances: train_d,
        scales: train_g,
        ..
    } = pairs(&mut paper, &mut robot, &poses, train_range, t_d, &grid)?;
    let Measured {
        pairs: test,
        distances: test_d,
        scales: test_g,
        separations: test_s,
    } = pairs(&mut paper, &mut robot, &poses, test_range, t_d, &grid)?;
    let profile = median_by_separation(&test_d, &test_s, t_d);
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
        sigma_deg: eval.ring().sigma(),
        near_far_ratio: profile[4] / profile[SEPARATION_BINS - 1],
        median_distance_by_separation: profile,
        model,
    };
    Ok((result, test_d.into_iter().zip(test.close).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_separation_profile_takes_each_bins_median() {
        let t_d = 0.5;
        // Bin 0 (below 0.1): 1, 2, 3; bin 4 (0.4-0.5): 7, 9; 2 t_d and beyond: dropped.
        let s = [0.01, 0.05, 0.09, 0.41, 0.49, 1.0, 3.0];
        let d = [3.0, 1.0, 2.0, 9.0, 7.0, 100.0, 100.0];
        let p = median_by_separation(&d, &s, t_d);
        assert_eq!(p.len(), SEPARATION_BINS);
        assert_eq!((p[0], p[4]), (2.0, 8.0));
        assert!(p[1].is_nan() && p[9].is_nan());
    }
}
