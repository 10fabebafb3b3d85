//! The close/far classifier: is this view spatially close to that one?
//!
//! Two forms. [`Threshold`] is the paper's: a threshold on the rotation-aligned
//! distance. [`Learned`] is logistic regression on richer features of the view pair
//! ([`features`]): the aligned distance and its rotation-invariant lower bound, the
//! warping match (best score and best ρ, which says how far the views look apart once
//! parallax is explained), the correlation after alignment, and quantiles of the
//! aligned difference image. It is trained by Newton's method (iteratively reweighted
//! least squares) with a small ridge penalty.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::homing::{HomingError, HomingGrid, WarpModel, search_kept};
use crate::view::{
    aligned_distance, check_pair, correlation, lower_bound, resample, rotate, spectrum,
};

/// Number of features of a view pair.
pub const FEATURES: usize = 18;

/// Names of the features, in order (for reports).
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "aligned_distance",
    "lower_bound",
    "warp_error",
    "warp_rho",
    "warp_gain",
    "aligned_correlation",
    "diff_q50",
    "diff_q90",
    "diff_max",
    "spectrum_low",
    "spectrum_mid",
    "spectrum_high",
    "coarse_half",
    "coarse_quarter",
    "mean_difference",
    "spread_difference",
    "reverse_warp_error",
    "reverse_warp_rho",
];

/// The features of the pair (a, b); `grid` is the warping grid for the views' size.
pub fn features(a: &[f32], b: &[f32], grid: &HomingGrid) -> Result<[f64; FEATURES], HomingError> {
    check_pair(a, b)?;
    let (d, shift) = aligned_distance(a, b)?;
    let (sa, sb) = (spectrum(a), spectrum(b));
    let lb = lower_bound(&sa, &sb);
    // In the thread's kept search: the grid's tables are made once, not for every pair
    // (the same numbers as a snapshot prepared afresh).
    let warp = search_kept(grid, WarpModel::Exact, a, b)?;
    // The match is not symmetric: homing the other way is a second, partly independent
    // estimate of the same displacement.
    let reverse = search_kept(grid, WarpModel::Exact, b, a)?;
    let aligned = rotate(b, shift as isize);
    let corr = correlation(a, &aligned)?;
    let mut diffs: Vec<f64> = a
        .iter()
        .zip(&aligned)
        .map(|(x, y)| f64::from((x - y).abs()))
        .collect();
    diffs.sort_by(f64::total_cmp);
    let q = |f: f64| diffs[((diffs.len() - 1) as f64 * f).round() as usize];
    let d2 = f64::from(d) * f64::from(d);
    // Spectral distance by band: coarse structure changes slowly with distance, fine
    // detail quickly, and how quickly depends on how far away things are.
    let bins = sa.len();
    let band = |lo: usize, hi: usize| -> f64 {
        (lo.min(bins)..hi.min(bins))
            .map(|f| f64::from(sa[f] - sb[f]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let coarse = |m: usize| -> Result<f64, HomingError> {
        let (ca, cb) = (resample(a, m), resample(b, m));
        Ok(f64::from(aligned_distance(&ca, &cb)?.0))
    };
    let n = a.len();
    let stats = |v: &[f32]| {
        let m = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
        let s =
            (v.iter().map(|&x| (f64::from(x) - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        (m, s)
    };
    let ((ma, da), (mb, db)) = (stats(a), stats(b));
    Ok([
        f64::from(d),
        f64::from(lb),
        warp.error.sqrt(),
        warp.rho,
        // How much of the difference the warp explains.
        if d2 > 0.0 { 1.0 - warp.error / d2 } else { 0.0 },
        corr,
        q(0.5),
        q(0.9),
        q(1.0),
        band(1, 3),
        band(3, 7),
        band(7, bins),
        coarse((n / 2).max(4))?,
        coarse((n / 4).max(4))?,
        (ma - mb).abs(),
        (da - db).abs(),
        reverse.error.sqrt(),
        reverse.rho,
    ])
}

/// Why a classifier cannot be trained.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    /// No examples, or only one class.
    #[error("training needs examples of both classes (got {close} close, {far} far)")]
    OneClass {
        /// Close examples.
        close: usize,
        /// Far examples.
        far: usize,
    },
    /// Features and labels differ in number.
    #[error("{features} feature rows for {labels} labels")]
    Mismatch {
        /// Feature rows.
        features: usize,
        /// Labels.
        labels: usize,
    },
    /// A feature is NaN or infinite.
    #[error("feature row {0} is not finite")]
    NotFinite(usize),
}

/// The paper's classifier: close when the aligned distance is below the threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    /// The aligned-distance threshold.
    pub threshold: f64,
}

impl Threshold {
    /// The threshold with the fewest training errors (midway between neighbouring
    /// distances).
    pub fn train(distances: &[f64], close: &[bool]) -> Result<Threshold, TrainError> {
        check_examples(distances.len(), close)?;
        let mut order: Vec<(f64, bool)> = distances
            .iter()
            .copied()
            .zip(close.iter().copied())
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        let far_total = close.iter().filter(|c| !**c).count();
        // Threshold below everything: every close one is wrong.
        let mut errors = close.len() - far_total;
        let mut best = (errors, order[0].0 - 1e-9);
        for (i, &(d, is_close)) in order.iter().enumerate() {
            // Moving the threshold above example i flips its prediction to "close".
            if is_close {
                errors -= 1;
            } else {
                errors += 1;
            }
            let next = order.get(i + 1).map_or(d + 1e-9, |n| 0.5 * (d + n.0));
            if errors < best.0 {
                best = (errors, next);
            }
        }
        Ok(Threshold { threshold: best.1 })
    }

    /// Whether distance `d` counts as close.
    pub fn close(&self, d: f64) -> bool {
        d < self.threshold
    }
}

/// Logistic regression on standardised features and their second-order terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Learned {
    /// Feature means of the training set.
    pub mean: Vec<f64>,
    /// Feature standard deviations of the training set.
    pub scale: Vec<f64>,
    /// Weights: the bias, the features, then their squares and pairwise products.
    pub weights: Vec<f64>,
}

fn check_examples(n: usize, close: &[bool]) -> Result<(), TrainError> {
    if n != close.len() {
        return Err(TrainError::Mismatch {
            features: n,
            labels: close.len(),
        });
    }
    let c = close.iter().filter(|c| **c).count();
    if c == 0 || c == close.len() {
        return Err(TrainError::OneClass {
            close: c,
            far: close.len() - c,
        });
    }
    Ok(())
}

impl Learned {
    /// Trains on feature rows and labels (true = close).
    pub fn train(rows: &[[f64; FEATURES]], close: &[bool]) -> Result<Learned, TrainError> {
        check_examples(rows.len(), close)?;
        if let Some(i) = rows.iter().position(|r| r.iter().any(|x| !x.is_finite())) {
            return Err(TrainError::NotFinite(i));
        }
        let n = rows.len();
        let mut mean = vec![0.0; FEATURES];
        let mut scale = vec![0.0; FEATURES];
        for f in 0..FEATURES {
            mean[f] = rows.iter().map(|r| r[f]).sum::<f64>() / n as f64;
            let var = rows.iter().map(|r| (r[f] - mean[f]).powi(2)).sum::<f64>() / n as f64;
            scale[f] = if var > 1e-18 { var.sqrt() } else { 1.0 };
        }
        let expanded: Vec<Vec<f64>> = rows.iter().map(|r| expand(r, &mean, &scale)).collect();
        let dim = expanded[0].len();
        let x = DMatrix::from_fn(n, dim, |i, j| expanded[i][j]);
        let y = DVector::from_fn(n, |i, _| if close[i] { 1.0 } else { 0.0 });
        let mut w = DVector::zeros(dim);
        let ridge = 1e-3 * n as f64;
        for _ in 0..50 {
            let z = &x * &w;
            let p = z.map(sigmoid);
            let s = p.map(|p| (p * (1.0 - p)).max(1e-9));
            // Newton step: (Xᵀ S X + λI) Δ = Xᵀ (y − p) − λ w, with Xᵀ S X as (√S X)ᵀ (√S X):
            // n·d² work, never an n × n matrix.
            let mut xs = x.clone();
            for (i, mut row) in xs.row_iter_mut().enumerate() {
                row *= s[i].sqrt();
            }
            let mut h = xs.transpose() * &xs;
            for d in 1..dim {
                h[(d, d)] += ridge;
            }
            let mut g = x.transpose() * (&y - &p);
            for d in 1..dim {
                g[d] -= ridge * w[d];
            }
            let Some(step) = h.lu().solve(&g) else {
                break;
            };
            w += &step;
            if step.norm() < 1e-8 {
                break;
            }
        }
        Ok(Learned {
            mean,
            scale,
            weights: w.iter().copied().collect(),
        })
    }

    /// Probability that the pair of these features is close.
    pub fn probability(&self, f: &[f64; FEATURES]) -> f64 {
        let z: f64 = expand(f, &self.mean, &self.scale)
            .iter()
            .zip(&self.weights)
            .map(|(x, w)| x * w)
            .sum();
        sigmoid(z)
    }

    /// Whether the pair of these features is close.
    pub fn close(&self, f: &[f64; FEATURES]) -> bool {
        self.probability(f) >= 0.5
    }
}

/// The model's inputs: a bias, the standardised features, and their squares and
/// pairwise products (a quadratic decision boundary).
fn expand(f: &[f64; FEATURES], mean: &[f64], scale: &[f64]) -> Vec<f64> {
    let z: Vec<f64> = (0..FEATURES).map(|i| (f[i] - mean[i]) / scale[i]).collect();
    let mut out = Vec::with_capacity(1 + FEATURES + FEATURES * (FEATURES + 1) / 2);
    out.push(1.0);
    out.extend_from_slice(&z);
    for i in 0..FEATURES {
        for j in i..FEATURES {
            out.push(z[i] * z[j]);
        }
    }
    out
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threshold_training_finds_the_separating_cut() {
        let d = [0.1, 0.2, 0.3, 0.9, 1.0, 1.1];
        let c = [true, true, true, false, false, false];
        let t = Threshold::train(&d, &c).expect("train");
        assert!(t.threshold > 0.3 && t.threshold < 0.9, "{t:?}");
        assert!(t.close(0.25) && !t.close(0.95));
        assert!(Threshold::train(&d, &[true; 6]).is_err());
        assert!(Threshold::train(&d[..3], &c).is_err());
    }

    #[test]
    fn logistic_regression_learns_a_two_feature_rule() {
        // Close when x0 + x1 < 1: neither feature alone separates the classes.
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (a, b) = (i as f64 / 40.0, j as f64 / 40.0);
                let mut r = [0.0; FEATURES];
                r[0] = a;
                r[1] = b;
                rows.push(r);
                labels.push(a + b < 1.0);
            }
        }
        let m = Learned::train(&rows, &labels).expect("train");
        let errors = rows
            .iter()
            .zip(&labels)
            .filter(|(r, l)| m.close(r) != **l)
            .count();
        assert!(errors < rows.len() / 50, "{errors} errors");
        let mut bad = rows.clone();
        bad[3][2] = f64::NAN;
        assert_eq!(Learned::train(&bad, &labels), Err(TrainError::NotFinite(3)));
    }
}
