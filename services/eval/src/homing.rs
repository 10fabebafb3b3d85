//! `vg eval homing`: the paper's Fig. 4 protocol. Random pairs of free locations with
//! random headings; a snapshot at one, the current view at the other; the homeward
//! component (cosine between estimated and true home direction) per distance bin, the
//! distance a fraction of the arena's diagonal; the catchment radius where it falls
//! below 0.5.

use std::f64::consts::TAU;
use std::time::Instant;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_sim::{Pose, World};
use vg_vision::baselines;
use vg_vision::homing::{HomingGrid, PreparedSnapshot, WarpModel};

use crate::views::{ViewMaker, ViewSource};
use vg_node::process::invalid;

/// Width of a distance bin, as a fraction of the diagonal.
pub const BIN_WIDTH: f64 = 0.02;
/// Bins with fewer pairs than this are reported but do not decide the catchment radius.
pub const MIN_BIN_COUNT: usize = 10;
/// Clearance of sampled locations from walls and obstacles, m (the robot's radius and a
/// little more).
const CLEARANCE_M: f64 = 0.03;

/// A homing method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Warping with the exact warp.
    Warping,
    /// Warping with the paper's Eq. (4).
    WarpingApprox,
    /// Average landmark vector.
    Alv,
    /// Matched-filter descent in image distances.
    Did,
}

impl Method {
    /// Every method.
    pub const ALL: [Method; 4] = [
        Method::Warping,
        Method::WarpingApprox,
        Method::Alv,
        Method::Did,
    ];

    /// The method's name on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Method::Warping => "warping",
            Method::WarpingApprox => "warping-approx",
            Method::Alv => "alv",
            Method::Did => "did",
        }
    }

    /// Parses a comma-separated list of method names.
    pub fn parse_list(s: &str) -> Result<Vec<Method>, String> {
        s.split(',')
            .map(|m| {
                let m = m.trim();
                Method::ALL
                    .into_iter()
                    .find(|x| x.name() == m)
                    .ok_or_else(|| {
                        format!("unknown method `{m}` (warping, warping-approx, alv, did)")
                    })
            })
            .collect()
    }
}

/// One distance bin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bin {
    /// Bin centre, fraction of the diagonal.
    pub distance: f64,
    /// Mean homeward component.
    pub homeward: f64,
    /// Pairs in the bin.
    pub count: usize,
}

/// One method's result (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodResult {
    /// The method.
    pub method: &'static str,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Average angular error, degrees, over all pairs.
    pub aae_deg: f64,
    /// Catchment radius, fraction of the diagonal.
    pub catchment_radius: f64,
    /// Mean time to compute one home vector, µs (for warping: the search, with the
    /// snapshot's tables prepared once per goal as in the loop).
    pub us_per_vector: f64,
    /// Homeward component per distance bin.
    pub bins: Vec<Bin>,
    /// Whether views went through the camera and unwarping.
    pub through_camera: bool,
}

/// The evaluation's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct HomingEval {
    /// Number of pairs.
    pub pairs: usize,
    /// Seed of the pairs (and of the pixel noise).
    pub seed: u64,
    /// How views are made.
    pub source: ViewSource,
}

/// The distance at which the binned homeward component first falls below 0.5,
/// interpolated between the last bin at or above and the first below. Bins with fewer
/// than [`MIN_BIN_COUNT`] pairs are skipped. When it never falls below, the largest
/// distance seen; when it starts below, 0.
pub fn catchment_radius(bins: &[Bin]) -> f64 {
    let mut prev: Option<&Bin> = None;
    for b in bins.iter().filter(|b| b.count >= MIN_BIN_COUNT) {
        if b.homeward < 0.5 {
            return match prev {
                None => 0.0,
                Some(p) => {
                    let t = (p.homeward - 0.5) / (p.homeward - b.homeward);
                    p.distance + t * (b.distance - p.distance)
                }
            };
        }
        prev = Some(b);
    }
    prev.map_or(0.0, |p| p.distance)
}

struct Pair {
    home: Pose,
    at: Pose,
}

fn random_pose(world: &World, rng: &mut ChaCha8Rng) -> Pose {
    loop {
        let p = Pose::new(
            rng.random_range(0.0..world.width_m),
            rng.random_range(0.0..world.depth_m),
            rng.random_range(0.0..TAU),
        );
        if world.is_free(p.position(), CLEARANCE_M) {
            return p;
        }
    }
}

impl HomingEval {
    /// Whether the settings can run ([`run`] checks them first too).
    pub fn check(&self) -> Result<()> {
        if self.pairs == 0 {
            return Err(invalid("pairs", "be at least 1"));
        }
        if !(self.source.noise.is_finite() && self.source.noise >= 0.0) {
            return Err(invalid("noise", "be a non-negative number"));
        }
        Ok(())
    }
}

/// Runs the protocol for each of `methods` on the same pairs.
pub fn run(world: &World, eval: &HomingEval, methods: &[Method]) -> Result<Vec<MethodResult>> {
    eval.check()?;
    let mut maker = ViewMaker::new(world.clone(), &eval.source, eval.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(eval.seed);
    let pairs: Vec<Pair> = (0..eval.pairs)
        .map(|_| Pair {
            home: random_pose(world, &mut rng),
            at: random_pose(world, &mut rng),
        })
        .collect();
    let diag = world.diagonal_m();
    let grid = HomingGrid::for_ring(eval.source.samples);
    let mut results = Vec::new();
    for &method in methods {
        let mut sum_err = 0.0;
        let mut spent = std::time::Duration::ZERO;
        let nbins = (1.0 / BIN_WIDTH).ceil() as usize + 1;
        let mut acc = vec![(0.0f64, 0usize); nbins];
        for pair in &pairs {
            let snapshot = maker.view(&pair.home)?;
            let current = maker.view(&pair.at)?;
            let (est, took) = match method {
                Method::Warping | Method::WarpingApprox => {
                    let model = if method == Method::Warping {
                        WarpModel::Exact
                    } else {
                        WarpModel::Approx
                    };
                    let prepared = PreparedSnapshot::new(&snapshot, &grid, model)?;
                    let t = Instant::now();
                    let e = prepared.search(&current)?;
                    (e.home_direction_rad(), t.elapsed())
                }
                Method::Alv => {
                    let t = Instant::now();
                    let d = baselines::alv(&snapshot, &current)?;
                    (d, t.elapsed())
                }
                Method::Did => {
                    let t = Instant::now();
                    let d = baselines::did(&snapshot, &current)?;
                    (d, t.elapsed())
                }
            };
            spent += took;
            let d = pair.home.position() - pair.at.position();
            let truth = d.y.atan2(d.x) - pair.at.heading_rad;
            let err = vg_vision::wrap_pi(est - truth);
            sum_err += err.abs();
            let dist = d.norm() / diag;
            let bin = ((dist / BIN_WIDTH) as usize).min(nbins - 1);
            acc[bin].0 += err.cos();
            acc[bin].1 += 1;
        }
        let bins: Vec<Bin> = acc
            .iter()
            .enumerate()
            .filter(|(_, a)| a.1 > 0)
            .map(|(i, a)| Bin {
                distance: (i as f64 + 0.5) * BIN_WIDTH,
                homeward: a.0 / a.1 as f64,
                count: a.1,
            })
            .collect();
        results.push(MethodResult {
            method: method.name(),
            pairs: pairs.len(),
            aae_deg: (sum_err / pairs.len() as f64).to_degrees(),
            catchment_radius: catchment_radius(&bins),
            us_per_vector: spent.as_secs_f64() * 1e6 / pairs.len() as f64,
            bins,
            through_camera: maker.through_camera(),
        });
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catchment_is_interpolated_and_ignores_sparse_bins() {
        let b = |d: f64, h: f64, c: usize| Bin {
            distance: d,
            homeward: h,
            count: c,
        };
        let r = catchment_radius(&[b(0.01, 0.2, 3), b(0.03, 0.8, 20), b(0.05, 0.4, 20)]);
        assert!((r - (0.03 + 0.02 * 0.75)).abs() < 1e-12, "{r}");
        assert_eq!(
            catchment_radius(&[b(0.01, 0.9, 20), b(0.03, 0.8, 20)]),
            0.03
        );
        assert_eq!(catchment_radius(&[b(0.01, 0.1, 20)]), 0.0);
        assert_eq!(
            Method::parse_list("warping,did").expect("list"),
            vec![Method::Warping, Method::Did]
        );
        assert!(Method::parse_list("warping,magic").is_err());
    }
}
