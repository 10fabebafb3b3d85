//! View operations: rotation, rotation-aligned distance, and a rotation-invariant lower
//! bound that lets graph learning skip the nodes that cannot be close.
//!
//! A view is a ring of N grey samples counter-clockwise from the heading. Rotating the
//! robot by one sample spacing shifts the ring by one sample, so "the distance after
//! rotating one view to best overlap the other" is the minimum over the N circular
//! shifts.

use std::f64::consts::TAU;

/// Why two views cannot be compared.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ViewError {
    /// The views have different numbers of samples.
    #[error("views of different sizes: {0} and {1} samples")]
    SizeMismatch(usize, usize),
    /// A view has no samples.
    #[error("a view has no samples")]
    Empty,
    /// A sample is NaN or infinite.
    #[error("sample {0} of a view is not a finite number")]
    NotFinite(usize),
}

/// Checks that `v` is usable: non-empty, finite.
pub fn check(v: &[f32]) -> Result<(), ViewError> {
    if v.is_empty() {
        return Err(ViewError::Empty);
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(ViewError::NotFinite(i)),
        None => Ok(()),
    }
}

/// Checks that `a` and `b` are usable and of one size.
pub fn check_pair(a: &[f32], b: &[f32]) -> Result<(), ViewError> {
    check(a)?;
    check(b)?;
    if a.len() != b.len() {
        return Err(ViewError::SizeMismatch(a.len(), b.len()));
    }
    Ok(())
}

/// `v` rotated by `shift` samples: `out[j] = v[(j + shift) mod N]`. Rotating the robot
/// counter-clockwise by `shift` sample spacings turns its view of `v` into this.
pub fn rotate(v: &[f32], shift: isize) -> Vec<f32> {
    let n = v.len() as isize;
    (0..n)
        .map(|j| v[(j + shift).rem_euclid(n) as usize])
        .collect()
}

/// Euclidean distance between two views as they are.
pub fn distance(a: &[f32], b: &[f32]) -> Result<f32, ViewError> {
    check_pair(a, b)?;
    Ok(sq_distance_at(a, b, 0).sqrt())
}

fn sq_distance_at(a: &[f32], b: &[f32], shift: usize) -> f32 {
    let n = a.len();
    let (head, tail) = b.split_at(shift % n);
    let rotated = tail.iter().chain(head);
    a.iter().zip(rotated).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Squared distance of `a` to `b` rotated by each shift, from a doubled copy of `b` so
/// that every shift is a contiguous, vectorisable slice.
fn best_shift(a: &[f32], b: &[f32]) -> (f32, usize) {
    let n = a.len();
    let mut doubled = [0.0f32; 2 * vg_interfaces::messages::MAX_RING];
    let twice: &mut [f32] = if n <= vg_interfaces::messages::MAX_RING {
        &mut doubled[..2 * n]
    } else {
        return slow_best_shift(a, b);
    };
    twice[..n].copy_from_slice(b);
    twice[n..].copy_from_slice(b);
    let mut best = (f32::INFINITY, 0);
    for s in 0..n {
        let d: f32 = a
            .iter()
            .zip(&twice[s..s + n])
            .map(|(x, y)| (x - y) * (x - y))
            .sum();
        if d < best.0 {
            best = (d, s);
        }
    }
    best
}

fn slow_best_shift(a: &[f32], b: &[f32]) -> (f32, usize) {
    let mut best = (f32::INFINITY, 0);
    for s in 0..a.len() {
        let d = sq_distance_at(a, b, s);
        if d < best.0 {
            best = (d, s);
        }
    }
    best
}

/// Rotation-aligned distance: the minimum over circular shifts `s` of ‖a − rotate(b, s)‖.
/// Returns the distance and the best shift.
pub fn aligned_distance(a: &[f32], b: &[f32]) -> Result<(f32, usize), ViewError> {
    check_pair(a, b)?;
    Ok(aligned_unchecked(a, b))
}

fn aligned_unchecked(a: &[f32], b: &[f32]) -> (f32, usize) {
    let (d, s) = best_shift(a, b);
    (d.max(0.0).sqrt(), s)
}

/// The magnitudes of a view's discrete Fourier transform, frequencies 0…N/2, scaled so
/// that ‖a − rotate(b, s)‖ ≥ ‖spectrum(a) − spectrum(b)‖ for every shift s (Parseval, and
/// a shift only changes phases). This is what [`lower_bound`] compares.
pub fn spectrum(v: &[f32]) -> Vec<f32> {
    SpectrumPlan::new(v.len()).magnitudes(v)
}

/// Precomputed twiddle factors for the spectra of views of one size.
#[derive(Debug, Clone, Default)]
pub struct SpectrumPlan {
    n: usize,
    cos: Vec<f32>,
    sin: Vec<f32>,
    weight: Vec<f32>,
}

impl SpectrumPlan {
    /// A plan for views of `n` samples.
    pub fn new(n: usize) -> SpectrumPlan {
        let half = n / 2;
        let mut cos = Vec::with_capacity((half + 1) * n);
        let mut sin = Vec::with_capacity((half + 1) * n);
        for f in 0..=half {
            for j in 0..n {
                let a = TAU * ((f * j) % n.max(1)) as f64 / n as f64;
                cos.push(a.cos() as f32);
                sin.push(a.sin() as f32);
            }
        }
        // Each frequency but DC and (for even N) Nyquist stands for itself and its mirror
        // image; 1/N is Parseval's factor.
        let weight = (0..=half)
            .map(|f| {
                let mirror = if f == 0 || (n.is_multiple_of(2) && f == half) {
                    1.0
                } else {
                    2.0
                };
                (mirror / n.max(1) as f64) as f32
            })
            .collect();
        SpectrumPlan {
            n,
            cos,
            sin,
            weight,
        }
    }

    /// Number of magnitudes a spectrum has (N/2 + 1).
    pub fn bins(&self) -> usize {
        self.weight.len()
    }

    /// The spectrum of `v` (which must have the plan's size).
    pub fn magnitudes(&self, v: &[f32]) -> Vec<f32> {
        let n = self.n;
        self.weight
            .iter()
            .enumerate()
            .map(|(f, w)| {
                let c = &self.cos[f * n..(f + 1) * n];
                let s = &self.sin[f * n..(f + 1) * n];
                let re: f32 = v.iter().zip(c).map(|(x, c)| x * c).sum();
                let im: f32 = v.iter().zip(s).map(|(x, s)| x * s).sum();
                ((re * re + im * im) * w).sqrt()
            })
            .collect()
    }
}

/// A lower bound of the aligned distance from two spectra, without trying any shift.
pub fn lower_bound(spec_a: &[f32], spec_b: &[f32]) -> f32 {
    spec_a
        .iter()
        .zip(spec_b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// A set of views (the graph's snapshots) to test one view against at frame rate.
///
/// Each stored view keeps its spectrum; a query computes the aligned distance only for
/// views whose lower bound is under the radius asked for.
#[derive(Debug, Clone, Default)]
pub struct ViewIndex {
    n: usize,
    views: Vec<Vec<f32>>,
    spectra: Vec<f32>,
    bins: usize,
    plan: SpectrumPlan,
}

/// A view found close to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index of the stored view (in insertion order).
    pub index: usize,
    /// Aligned distance to the query.
    pub distance: f32,
    /// Best shift: the query is closest to `rotate(stored, shift)`.
    pub shift: usize,
}

impl ViewIndex {
    /// An empty index.
    pub fn new() -> ViewIndex {
        ViewIndex::default()
    }

    /// Number of stored views.
    pub fn len(&self) -> usize {
        self.views.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// Stored view `i`.
    pub fn view(&self, i: usize) -> Option<&[f32]> {
        self.views.get(i).map(Vec::as_slice)
    }

    /// Adds a view; returns its index. All views of an index have one size.
    pub fn push(&mut self, v: &[f32]) -> Result<usize, ViewError> {
        check(v)?;
        if let Some(first) = self.views.first() {
            check_pair(first, v)?;
        } else {
            self.n = v.len();
            self.plan = SpectrumPlan::new(v.len());
            self.bins = self.plan.bins();
        }
        self.spectra.extend(self.plan.magnitudes(v));
        self.views.push(v.to_vec());
        Ok(self.views.len() - 1)
    }

    /// Every stored view within aligned distance `radius` of `query`, nearest first.
    pub fn within(&self, query: &[f32], radius: f32) -> Result<Vec<Match>, ViewError> {
        let mut out = Vec::new();
        self.scan(query, radius, |m| out.push(m))?;
        out.sort_by(|a, b| {
            a.distance
                .total_cmp(&b.distance)
                .then(a.index.cmp(&b.index))
        });
        Ok(out)
    }

    /// The nearest stored view, if any. Views are tried in order of their lower bound,
    /// and the search stops once the bound exceeds the best distance found.
    pub fn nearest(&self, query: &[f32]) -> Result<Option<Match>, ViewError> {
        check(query)?;
        if self.views.is_empty() {
            return Ok(None);
        }
        if query.len() != self.n {
            return Err(ViewError::SizeMismatch(query.len(), self.n));
        }
        let q = self.plan.magnitudes(query);
        let mut order: Vec<(f32, usize)> = self
            .spectra
            .chunks_exact(self.bins)
            .map(|s| lower_bound(&q, s))
            .enumerate()
            .map(|(i, lb)| (lb, i))
            .collect();
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best: Option<Match> = None;
        for (lb, i) in order {
            if best.is_some_and(|b| lb > b.distance * (1.0 + 1e-4) + 1e-4) {
                break;
            }
            let (d, shift) = aligned_unchecked(query, &self.views[i]);
            if best.is_none_or(|b| d < b.distance || (d == b.distance && i < b.index)) {
                best = Some(Match {
                    index: i,
                    distance: d,
                    shift,
                });
            }
        }
        Ok(best)
    }

    fn scan(&self, query: &[f32], r: f32, mut found: impl FnMut(Match)) -> Result<(), ViewError> {
        check(query)?;
        if self.views.is_empty() {
            return Ok(());
        }
        if query.len() != self.n {
            return Err(ViewError::SizeMismatch(query.len(), self.n));
        }
        let q = self.plan.magnitudes(query);
        for (i, s) in self.spectra.chunks_exact(self.bins).enumerate() {
            let lb = lower_bound(&q, s);
            // The bound is computed in f32: allow for its rounding, so that it never
            // prunes a view the exact distance would keep.
            if lb > r * (1.0 + 1e-4) + 1e-4 {
                continue;
            }
            let (d, shift) = aligned_unchecked(query, &self.views[i]);
            if d <= r {
                found(Match {
                    index: i,
                    distance: d,
                    shift,
                });
            }
        }
        Ok(())
    }
}

/// Stretches a view to [−1, 1] (minimum to −1, maximum to 1): the paper's "contrast
/// maximised". A flat view becomes all zeros.
pub fn contrast_stretch(v: &mut [f32]) {
    let (lo, hi) = v
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    let span = hi - lo;
    if !(span.is_finite() && span > 1e-6) {
        v.iter_mut().for_each(|x| *x = 0.0);
        return;
    }
    v.iter_mut().for_each(|x| *x = 2.0 * (*x - lo) / span - 1.0);
}

/// Resamples a ring to `m` samples by averaging (box filter over each output sample's
/// share of the circle), as the classifier protocol's 32-sample views need.
pub fn resample(v: &[f32], m: usize) -> Vec<f32> {
    let n = v.len();
    if m == 0 || n == 0 {
        return Vec::new();
    }
    (0..m)
        .map(|k| {
            // Output sample k covers [k·n/m − n/2m, k·n/m + n/2m) in input samples, input
            // sample j covering [j − ½, j + ½); shifted by ½ so that cells start at whole
            // numbers.
            let centre = k as f64 * n as f64 / m as f64 + 0.5;
            let half = 0.5 * n as f64 / m as f64;
            let (a, b) = (centre - half, centre + half);
            let mut sum = 0.0;
            let mut x = a;
            while x < b - 1e-12 {
                let cell = x.floor();
                let next = (cell + 1.0).min(b);
                let j = (cell as isize).rem_euclid(n as isize) as usize;
                sum += f64::from(v[j]) * (next - x);
                x = next;
            }
            (sum / (b - a)) as f32
        })
        .collect()
}

/// Pearson correlation of two views (1 for identical shapes).
pub fn correlation(a: &[f32], b: &[f32]) -> Result<f64, ViewError> {
    check_pair(a, b)?;
    let n = a.len() as f64;
    let ma = a.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let mb = b.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (f64::from(x) - ma, f64::from(y) - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa == 0.0 || sbb == 0.0 {
        return Ok(0.0);
    }
    Ok(sab / (saa * sbb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ring(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|j| {
                let x = j as f32 * 0.37 + seed as f32;
                (x.sin() * 0.6 + (2.3 * x).cos() * 0.3).clamp(-1.0, 1.0)
            })
            .collect()
    }

    #[test]
    fn rotation_and_alignment() {
        let a = ring(72, 1);
        let r = rotate(&a, 5);
        assert_eq!(r[0], a[5]);
        let (d, s) = aligned_distance(&r, &a).expect("same size");
        assert!(d < 1e-6);
        assert_eq!(s, 5);
        assert!(distance(&r, &a).expect("same size") > 0.1);
    }

    #[test]
    fn bad_views_are_typed_errors() {
        let a = ring(72, 1);
        assert_eq!(
            aligned_distance(&a, &a[..36]),
            Err(ViewError::SizeMismatch(72, 36))
        );
        let mut nan = a.clone();
        nan[3] = f32::NAN;
        assert_eq!(aligned_distance(&a, &nan), Err(ViewError::NotFinite(3)));
        assert_eq!(aligned_distance(&[], &[]), Err(ViewError::Empty));
        let mut idx = ViewIndex::new();
        idx.push(&a).expect("first");
        assert!(idx.push(&a[..10]).is_err());
        assert!(idx.within(&a[..10], 1.0).is_err());
    }

    #[test]
    fn the_index_finds_exactly_what_brute_force_finds() {
        let mut idx = ViewIndex::new();
        let views: Vec<Vec<f32>> = (0..200)
            .map(|k| rotate(&ring(72, k % 17), k as isize))
            .collect();
        for v in &views {
            idx.push(v).expect("push");
        }
        let q = ring(72, 3);
        for radius in [0.0, 0.5, 2.0, 5.0, 100.0] {
            let got: Vec<usize> = idx
                .within(&q, radius)
                .expect("query")
                .iter()
                .map(|m| m.index)
                .collect();
            let mut want: Vec<(f32, usize)> = views
                .iter()
                .enumerate()
                .map(|(i, v)| (aligned_distance(&q, v).expect("pair").0, i))
                .filter(|(d, _)| *d <= radius)
                .collect();
            want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            assert_eq!(
                got,
                want.iter().map(|w| w.1).collect::<Vec<_>>(),
                "radius {radius}"
            );
        }
        let nearest = idx.nearest(&q).expect("query").expect("non-empty");
        assert!(
            nearest.distance < 1e-5,
            "a rotated copy of ring 3 is stored"
        );
    }

    #[test]
    fn stretch_resample_and_correlate() {
        let mut v = vec![0.2, 0.4, 0.6];
        contrast_stretch(&mut v);
        assert!(
            v.iter()
                .zip([-1.0, 0.0, 1.0])
                .all(|(x, y)| (x - y).abs() < 1e-6),
            "{v:?}"
        );
        let mut flat = vec![0.3; 5];
        contrast_stretch(&mut flat);
        assert_eq!(flat, vec![0.0; 5]);
        // Output sample k is centred on input sample k·N/M: here on samples 0 and 2,
        // each averaging its own sample and half of each neighbour.
        let r = resample(&[1.0, 1.0, 3.0, 3.0], 2);
        assert!(
            (r[0] - 1.5).abs() < 1e-6 && (r[1] - 2.5).abs() < 1e-6,
            "{r:?}"
        );
        let r = resample(&[0.0, 4.0, 0.0, 0.0, 0.0, 0.0], 3);
        assert!(
            (r[0] - 1.0).abs() < 1e-6 && (r[1] - 1.0).abs() < 1e-6 && r[2] == 0.0,
            "{r:?}"
        );
        let ring72 = ring(72, 4);
        let r = resample(&ring72, 32);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!((mean(&r) - mean(&ring72)).abs() < 1e-5);
        assert!(
            (correlation(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]).expect("pair") - 1.0).abs() < 1e-12
        );
    }

    proptest! {
        #[test]
        fn aligned_distance_is_symmetric(a in prop::collection::vec(-1.0f32..1.0, 36), b in prop::collection::vec(-1.0f32..1.0, 36)) {
            let (ab, _) = aligned_distance(&a, &b).expect("pair");
            let (ba, _) = aligned_distance(&b, &a).expect("pair");
            prop_assert!((ab - ba).abs() <= 1e-4 * (1.0 + ab));
        }

        #[test]
        fn zero_against_a_rotated_copy(a in prop::collection::vec(-1.0f32..1.0, 1..80), s in 0isize..200) {
            let (d, _) = aligned_distance(&a, &rotate(&a, s)).expect("pair");
            prop_assert!(d <= 1e-5);
        }

        #[test]
        fn the_lower_bound_never_exceeds_the_aligned_distance(a in prop::collection::vec(-1.0f32..1.0, 1..80), seed in 0u32..1000) {
            let b: Vec<f32> = a.iter().enumerate().map(|(j, x)| (x + ((j as u32 * 7 + seed) % 13) as f32 * 0.1).sin()).collect();
            let lb = lower_bound(&spectrum(&a), &spectrum(&b));
            let (d, _) = aligned_distance(&a, &b).expect("pair");
            prop_assert!(lb <= d * (1.0 + 1e-4) + 1e-4, "lb {} > d {}", lb, d);
        }
    }
}
