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

#[inline(always)]
fn sq_distance_at(a: &[f32], b: &[f32], shift: usize) -> f32 {
    let n = a.len();
    let (head, tail) = b.split_at(shift % n);
    // `a` against b[shift..] and then b[..shift]: one sum, in order, in two loops (a
    // chained iterator would test which half it is in at every sample).
    let (a_tail, a_head) = a.split_at(tail.len());
    let sum = a_tail
        .iter()
        .zip(tail)
        .fold(0.0f32, |acc, (x, y)| acc + (x - y) * (x - y));
    a_head
        .iter()
        .zip(head)
        .fold(sum, |acc, (x, y)| acc + (x - y) * (x - y))
}

/// Squared distance of `a` to `b` rotated by each shift, and the best shift.
fn best_shift(a: &[f32], b: &[f32]) -> (f32, usize) {
    best_shift_below(a, b, f32::INFINITY).unwrap_or((f32::INFINITY, 0))
}

/// As [`best_shift`], but gives up (None) as soon as no shift can come under `limit`
/// (a squared distance): sums of squares only grow, so once every shift's partial sum
/// exceeds it, so will its whole sum. Every sum runs over `j` in order, so each equals
/// the plain sequential sum bit for bit; the work runs over all shifts at once, from a
/// doubled copy of `b` in which shift `s` of sample `j` is `twice[j + s]` — contiguous
/// across shifts, so the inner loop vectorises.
#[inline(always)]
fn best_shift_below(a: &[f32], b: &[f32], limit: f32) -> Option<(f32, usize)> {
    const MAX: usize = vg_interfaces::messages::MAX_RING;
    let n = a.len();
    if n > MAX {
        let best = slow_best_shift(a, b);
        return (best.0 <= limit).then_some(best);
    }
    let mut doubled = [0.0f32; 2 * MAX];
    let twice = &mut doubled[..2 * n];
    twice[..n].copy_from_slice(b);
    twice[n..].copy_from_slice(b);
    let mut sums = [0.0f32; MAX];
    let sums = &mut sums[..n];
    for (j, &x) in a.iter().enumerate() {
        for (d, y) in sums.iter_mut().zip(&twice[j..j + n]) {
            let e = x - y;
            *d += e * e;
        }
        if limit.is_finite() && j % 8 == 7 && sums.iter().all(|&d| d > limit) {
            return None;
        }
    }
    let mut best = (f32::INFINITY, 0);
    for (s, &d) in sums.iter().enumerate() {
        if d < best.0 {
            best = (d, s);
        }
    }
    (best.0 <= limit || !limit.is_finite()).then_some(best)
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
///
/// The plan for the view's size is kept by the thread from call to call (its twiddle
/// factors cost 2 × 37 × 72 `sin`/`cos` on 72 samples, far more than the spectrum).
pub fn spectrum(v: &[f32]) -> Vec<f32> {
    thread_local! {
        static PLAN: std::cell::RefCell<Option<SpectrumPlan>> =
            const { std::cell::RefCell::new(None) };
    }
    PLAN.with_borrow_mut(|kept| match kept {
        Some(plan) if plan.n == v.len() => plan.magnitudes(v),
        _ => kept.insert(SpectrumPlan::new(v.len())).magnitudes(v),
    })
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
    #[inline(always)]
    pub fn magnitudes(&self, v: &[f32]) -> Vec<f32> {
        let n = self.n;
        self.weight
            .iter()
            .enumerate()
            .map(|(f, w)| {
                let c = &self.cos[f * n..(f + 1) * n];
                let s = &self.sin[f * n..(f + 1) * n];
                // Sums in eight lanes: a spectrum only ever bounds, its rounding allowed for.
                let (re, im) = (dot(v, c), dot(v, s));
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

/// Harmonics of the cheaper bound that orders the views (a view that passes it gets
/// the full band's bound, shift by shift).
const KEY_BAND: usize = 2;

/// Views [`ViewIndex::nearest_k`] searches first, those of the lowest rotation-invariant
/// bound: the k-th distance they give passes most other views over.
const FRONT: usize = 64;

/// Harmonics of the bound tried before the whole band's.
const MID_BAND: usize = 5;

/// Harmonics of the band-limited bound of [`ViewIndex::nearest_k`].
const BAND: usize = 10;

/// The low harmonics of views of one size: what the band-limited bound needs of a view.
#[derive(Debug, Clone, Default)]
struct Band {
    n: usize,
    /// Harmonics 1…K kept (K ≤ BAND, < N/2).
    k: usize,
    /// `cos[h][s]`, `sin[h][s]` of 2π(h+1)s/N.
    cos: Vec<f32>,
    sin: Vec<f32>,
}

/// One view's share of the bound: its energy ‖v‖², its DC sum and harmonics 1…K
/// (re, im); its spectrum's magnitudes give the harmonics above K.
#[derive(Debug, Clone, Copy, Default)]
struct BandView {
    energy: f32,
    dc: f32,
    re: [f32; BAND],
    im: [f32; BAND],
}

impl Band {
    fn new(n: usize) -> Band {
        let k = BAND.min(n.saturating_sub(1) / 2);
        let (mut cos, mut sin) = (Vec::with_capacity(k * n), Vec::with_capacity(k * n));
        for h in 1..=k {
            for s in 0..n {
                let a = TAU * ((h * s) % n) as f64 / n as f64;
                cos.push(a.cos() as f32);
                sin.push(a.sin() as f32);
            }
        }
        Band { n, k, cos, sin }
    }

    /// A view's harmonics, `A_h = Σ_j v_j e^{−2πi hj/N}`, and its energy.
    #[inline(always)]
    fn view(&self, v: &[f32]) -> BandView {
        let n = self.n;
        let mut out = BandView {
            energy: v.iter().map(|x| x * x).sum(),
            dc: v.iter().sum(),
            ..BandView::default()
        };
        for h in 0..self.k {
            // cos/sin of 2π(h+1)j/N, the same table indexed by j.
            let c = &self.cos[h * n..(h + 1) * n];
            let s = &self.sin[h * n..(h + 1) * n];
            out.re[h] = dot(v, c);
            out.im[h] = -dot(v, s);
        }
        out
    }

    /// Lower bounds of the squared distance of `a` to `b` rotated by each shift, into
    /// `bounds`. With `c(s) = Σ_j a_j b_{j+s} = (1/N) Σ_h conj(A_h) B_h e^{2πi hs/N}`,
    /// `d²(s) = ‖a‖² + ‖b‖² − 2c(s)`; harmonic h above K adds at most `(w_h/N)|A_h||B_h|`
    /// to `c(s)` whatever the shift — the product of the two spectra's weighted
    /// magnitudes — so harmonics 0…K and those products bound `d²(s)` from below.
    #[inline(always)]
    fn bounds(
        &self,
        a: &BandView,
        b: &BandView,
        spec_a: &[f32],
        spec_b: &[f32],
        harmonics: usize,
        bounds: &mut [f32],
    ) {
        let mut acc = vec![0.0f32; self.n];
        self.accumulate(a, b, 0, harmonics, &mut acc);
        self.finish(a, b, spec_a, spec_b, harmonics, &acc, bounds);
    }

    /// Adds harmonics `from…to` (0-based, below K) of the shift-dependent sum
    /// `Σ_h Re(conj(A_h) B_h e^{2πi hs/N})` to `acc`, shift by shift.
    #[inline(always)]
    fn accumulate(&self, a: &BandView, b: &BandView, from: usize, to: usize, acc: &mut [f32]) {
        for h in from..to.min(self.k) {
            // conj(A_h) B_h
            let x = a.re[h] * b.re[h] + a.im[h] * b.im[h];
            let y = a.re[h] * b.im[h] - a.im[h] * b.re[h];
            let c = &self.cos[h * self.n..(h + 1) * self.n];
            let s = &self.sin[h * self.n..(h + 1) * self.n];
            if h == 0 {
                // The first harmonic starts the sums (no clearing pass).
                for ((d, c), s) in acc.iter_mut().zip(c).zip(s) {
                    *d = x * c - y * s;
                }
            } else {
                for ((d, c), s) in acc.iter_mut().zip(c).zip(s) {
                    *d += x * c - y * s;
                }
            }
        }
    }

    /// The bounds from `acc`, the sum of harmonics 1…`harmonics` ([`Band::accumulate`]),
    /// into `out`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn finish(
        &self,
        a: &BandView,
        b: &BandView,
        spec_a: &[f32],
        spec_b: &[f32],
        harmonics: usize,
        acc: &[f32],
        out: &mut [f32],
    ) {
        let n = self.n as f32;
        let k = harmonics.min(self.k);
        // Harmonic h above K adds at most (w_h/N)|A_h||B_h| = spec_a[h]·spec_b[h].
        let high = dot(&spec_a[k + 1..], &spec_b[k + 1..]);
        let base = a.energy + b.energy - 2.0 * (a.dc * b.dc / n) - 2.0 * high;
        for (d, &sum) in out.iter_mut().zip(acc) {
            *d = base - 4.0 * sum / n;
        }
    }
}

impl Band {
    /// The lowest over all shifts of the bound from harmonics 0…2 alone (those above
    /// added as magnitude products): the cheap key views are ordered and passed over by.
    /// `row` (N long) is scratch space.
    #[inline(always)]
    fn key(
        &self,
        a: &BandView,
        b: &BandView,
        spec_a: &[f32],
        spec_b: &[f32],
        row: &mut [f32],
    ) -> f32 {
        let n = self.n;
        if self.k < KEY_BAND {
            self.bounds(a, b, spec_a, spec_b, KEY_BAND, row);
            return lowest(row);
        }
        let p = |h: usize| {
            (
                a.re[h] * b.re[h] + a.im[h] * b.im[h],
                a.re[h] * b.im[h] - a.im[h] * b.re[h],
            )
        };
        let ((x1, y1), (x2, y2)) = (p(0), p(1));
        let high = dot(&spec_a[KEY_BAND + 1..], &spec_b[KEY_BAND + 1..]);
        let nf = n as f32;
        let base = a.energy + b.energy - 2.0 * (a.dc * b.dc / nf) - 2.0 * high;
        let scale = 4.0 / nf;
        let (c1, s1) = (&self.cos[..n], &self.sin[..n]);
        let (c2, s2) = (&self.cos[n..2 * n], &self.sin[n..2 * n]);
        // The bound falls as the shift's sum g(s) rises, rounding included (each step
        // is monotone): the lowest bound is the one of the highest g, found in eight
        // lanes without storing the row.
        let mut lanes = [f32::NEG_INFINITY; 8];
        let (q1, r1) = (c1.chunks_exact(8), s1.chunks_exact(8));
        let (q2, r2) = (c2.chunks_exact(8), s2.chunks_exact(8));
        let tail = q1
            .remainder()
            .iter()
            .zip(r1.remainder())
            .zip(q2.remainder())
            .zip(r2.remainder())
            .fold(f32::NEG_INFINITY, |m, (((c1, s1), c2), s2)| {
                m.max(x1 * c1 - y1 * s1 + x2 * c2 - y2 * s2)
            });
        for (((c1, s1), c2), s2) in q1.zip(r1).zip(q2).zip(r2) {
            for l in 0..8 {
                let v = x1 * c1[l] - y1 * s1[l] + x2 * c2[l] - y2 * s2[l];
                lanes[l] = if v > lanes[l] { v } else { lanes[l] };
            }
        }
        let top = lanes.iter().fold(tail, |m, &v| m.max(v));
        base - scale * top
    }
}

/// Nearest first, ties by index.
fn ranks(a: &Match, b: &Match) -> std::cmp::Ordering {
    a.distance
        .total_cmp(&b.distance)
        .then(a.index.cmp(&b.index))
}

/// Σ term(x_i, y_i) in eight lanes (a bound's sum: its rounding is allowed for where it
/// is used).
#[inline(always)]
fn lane_sum(x: &[f32], y: &[f32], term: impl Fn(f32, f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let tail: f32 = xc
        .remainder()
        .iter()
        .zip(yc.remainder())
        .map(|(&a, &b)| term(a, b))
        .sum();
    for (a, b) in xc.zip(yc) {
        for l in 0..8 {
            lanes[l] += term(a[l], b[l]);
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// Σ x·y in eight lanes.
#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    lane_sum(x, y, |a, b| a * b)
}

/// Σ (x − y)² in eight lanes: the squared rotation-invariant bound.
#[inline(always)]
fn sq_diff(x: &[f32], y: &[f32]) -> f32 {
    lane_sum(x, y, |a, b| (a - b) * (a - b))
}

/// The smallest of `v`, in eight lanes.
#[inline(always)]
fn lowest(v: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let chunks = v.chunks_exact(8);
    let tail = chunks
        .remainder()
        .iter()
        .fold(f32::INFINITY, |m, &d| m.min(d));
    for c in chunks {
        for l in 0..8 {
            lanes[l] = if c[l] < lanes[l] { c[l] } else { lanes[l] };
        }
    }
    lanes.iter().fold(tail, |m, &d| m.min(d))
}

/// [`best_shift_below`] pruned by the band-limited bound: only shifts whose bound is
/// under `limit` and under the best exact distance found so far are summed exactly, in
/// the same order as everywhere, so the result is [`best_shift_below`]'s bit for bit.
/// The bound is rounded in f32 from sums of the size of ‖a‖² + ‖b‖² (`energy`): a
/// shift is skipped only when it clears the limit by more than that rounding.
#[inline(always)]
fn best_shift_banded(
    a: &[f32],
    b: &[f32],
    bounds: &[f32],
    energy: f32,
    limit: f32,
) -> Option<(f32, usize)> {
    let slack = 1e-4 * (energy + 1.0);
    let clears = |bound: f32, limit: f32| bound - slack > limit;
    // The lowest bound, and the first shift that has it.
    let lowest_bound = lowest(bounds);
    if clears(lowest_bound, limit) {
        return None;
    }
    let first = bounds.iter().position(|&d| d == lowest_bound).unwrap_or(0);
    let mut best = (sq_distance_at(a, b, first), first);
    for (s, &bound) in bounds.iter().enumerate() {
        if s == first || clears(bound, best.0.min(limit)) {
            continue;
        }
        let d = sq_distance_at(a, b, s);
        if d < best.0 || (d == best.0 && s < best.1) {
            best = (d, s);
        }
    }
    (best.0 <= limit || !limit.is_finite()).then_some(best)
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
    band: Band,
    banded: Vec<BandView>,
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
            self.band = Band::new(v.len());
        }
        self.spectra.extend(self.plan.magnitudes(v));
        self.views.push(v.to_vec());
        self.banded.push(self.band.view(v));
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
        Ok(self.nearest_k(query, 1)?.into_iter().next())
    }

    /// The `k` nearest stored views, nearest first (ties by index): place recognition
    /// over a whole graph. The views the cheapest bound ranks first are tried in the
    /// order of a dearer bound, until it exceeds the `k`-th best distance found; every
    /// other view is then passed over as soon as one of its bounds exceeds the `k`-th
    /// distance so far, or summed exactly. The answer is the brute force's, bit for bit.
    pub fn nearest_k(&self, query: &[f32], k: usize) -> Result<Vec<Match>, ViewError> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { self.nearest_k_avx2(query, k) };
        }
        self.nearest_k_kernel(query, k)
    }

    /// [`ViewIndex::nearest_k`] compiled 8-wide (no fused multiply-add is formed and
    /// no sum reordered, so it answers as the portable build does, bit for bit).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn nearest_k_avx2(&self, query: &[f32], k: usize) -> Result<Vec<Match>, ViewError> {
        self.nearest_k_kernel(query, k)
    }

    #[inline(always)]
    fn nearest_k_kernel(&self, query: &[f32], k: usize) -> Result<Vec<Match>, ViewError> {
        check(query)?;
        if self.views.is_empty() || k == 0 {
            return Ok(Vec::new());
        }
        if query.len() != self.n {
            return Err(ViewError::SizeMismatch(query.len(), self.n));
        }
        let q = self.plan.magnitudes(query);
        let q_band = self.band.view(query);
        // Each view's key: a lower bound of its squared distance over all shifts — the
        // band-limited bound of harmonics 0–2 (or, for rings too short to have them, the
        // rotation-invariant spectral bound).
        let n = self.n;
        let (mut row, mut acc) = (vec![0.0f32; n], vec![0.0f32; n]);
        let energy = |i: usize| self.banded.get(i).map_or(0.0, |b| b.energy) + q_band.energy;
        // The bounds are rounded in f32: a view is passed over only when its bound clears
        // the k-th distance by more than that.
        let clears = |bound: f32, i: usize, best: &[Match]| {
            best.len() == k && {
                let worst = best[k - 1].distance;
                bound - 1e-4 * (energy(i) + 1.0) > worst * worst * (1.0 + 1e-4) + 1e-4
            }
        };
        // First the cheapest bound of all, rotation-invariant (the spectra's
        // magnitudes): the views it ranks first are searched, and the k-th distance
        // they give passes over every view whose cheap bound clears it, before the
        // dearer key is computed for it.
        let mut cheap: Vec<(f32, usize)> = self
            .spectra
            .chunks_exact(self.bins)
            .enumerate()
            .map(|(i, spec)| (sq_diff(&q, spec), i))
            .collect();
        let by_key = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        let seed = FRONT.min(cheap.len());
        if seed < cheap.len() {
            cheap.select_nth_unstable_by(seed, by_key);
        }
        let mut best: Vec<Match> = Vec::with_capacity(k + 1);
        // The front, in the order of their keys: the k-th distance falls fastest.
        let mut keyed: Vec<(f32, usize)> = cheap[..seed]
            .iter()
            .map(|&(lb2, i)| (self.key_of(&q_band, &q, lb2, i, &mut row), i))
            .collect();
        keyed.sort_unstable_by(by_key);
        for &(key, i) in &keyed {
            if clears(key, i, &best) {
                break;
            }
            self.visit(
                query,
                (&q, &q_band),
                (i, k),
                &mut best,
                (&mut acc, &mut row),
            );
        }
        // The rest as they come: each bound is checked against the k-th distance found
        // so far, and by then it rarely moves (ordering them by key cost more than it
        // saved).
        for &(lb2, i) in &cheap[seed..] {
            if clears(lb2, i, &best) || clears(self.key_of(&q_band, &q, lb2, i, &mut row), i, &best)
            {
                continue;
            }
            self.visit(
                query,
                (&q, &q_band),
                (i, k),
                &mut best,
                (&mut acc, &mut row),
            );
        }
        Ok(best)
    }

    /// View `i`'s key: the band-limited bound of harmonics 0–2 (or, for rings too short
    /// to have them, the rotation-invariant bound `lb2`).
    #[inline(always)]
    fn key_of(&self, q_band: &BandView, q: &[f32], lb2: f32, i: usize, row: &mut [f32]) -> f32 {
        if self.band.k > 0 {
            let spec = &self.spectra[i * self.bins..(i + 1) * self.bins];
            self.band.key(q_band, &self.banded[i], q, spec, row)
        } else {
            lb2
        }
    }

    /// Sums view `i` to the end if it could rank among the `best` (the bounds of half
    /// the band, then of the whole band, pass it over otherwise), and ranks it.
    #[inline(always)]
    fn visit(
        &self,
        query: &[f32],
        (q, q_band): (&[f32], &BandView),
        (i, k): (usize, usize),
        best: &mut Vec<Match>,
        (acc, row): (&mut [f32], &mut [f32]),
    ) {
        let limit = match best.get(k - 1) {
            Some(worst) if best.len() == k => {
                worst.distance * worst.distance * (1.0 + 1e-5) + 1e-12
            }
            _ => f32::INFINITY,
        };
        let found = if self.band.k > 0 {
            let spec = &self.spectra[i * self.bins..(i + 1) * self.bins];
            let b = &self.banded[i];
            let energy = b.energy + q_band.energy;
            // Half the band first: most views it passes over. Then the rest of the band,
            // added to the same sums.
            self.band.accumulate(q_band, b, 0, MID_BAND, acc);
            self.band.finish(q_band, b, q, spec, MID_BAND, acc, row);
            if limit.is_finite() && lowest(row) - 1e-4 * (energy + 1.0) > limit {
                return;
            }
            self.band.accumulate(q_band, b, MID_BAND, BAND, acc);
            self.band.finish(q_band, b, q, spec, BAND, acc, row);
            best_shift_banded(query, &self.views[i], row, energy, limit)
        } else {
            best_shift_below(query, &self.views[i], limit)
        };
        let Some((d2, shift)) = found else {
            return;
        };
        let m = Match {
            index: i,
            distance: d2.max(0.0).sqrt(),
            shift,
        };
        if best.len() < k || ranks(&m, &best[k - 1]).is_lt() {
            let at = best.partition_point(|b| ranks(b, &m).is_lt());
            best.insert(at, m);
            best.truncate(k);
        }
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
        let mut all: Vec<(f32, usize)> = views
            .iter()
            .enumerate()
            .map(|(i, v)| (aligned_distance(&q, v).expect("pair").0, i))
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for k in [1, 5, 30, 500] {
            let got: Vec<usize> = idx
                .nearest_k(&q, k)
                .expect("query")
                .iter()
                .map(|m| m.index)
                .collect();
            let want: Vec<usize> = all.iter().take(k).map(|w| w.1).collect();
            assert_eq!(got, want, "k = {k}");
        }
        assert!(idx.nearest_k(&q, 0).expect("query").is_empty());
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

        #[test]
        fn the_shift_search_is_the_plain_sum_bit_for_bit(a in prop::collection::vec(-1.0f32..1.0, 1..80), seed in 0u32..1000) {
            let b: Vec<f32> = a.iter().enumerate().map(|(j, x)| (x * 3.0 + ((j as u32 * 5 + seed) % 11) as f32).sin()).collect();
            let fast = best_shift(&a, &b);
            let slow = slow_best_shift(&a, &b);
            prop_assert_eq!(fast.0.to_bits(), slow.0.to_bits());
            prop_assert_eq!(fast.1, slow.1);
        }

        #[test]
        fn the_k_nearest_are_brute_force_s_bit_for_bit(
            n in prop::sample::select(vec![3usize, 5, 8, 12, 36, 72, 90]),
            // Beyond FRONT, so that both stages of the search run.
            count in 1usize..(3 * FRONT),
            k in 1usize..8,
            seed in 0u64..1000,
        ) {
            // Views near one another and far, some rotated copies: ties and near-ties.
            let view = |i: u64| -> Vec<f32> {
                (0..n).map(|j| ((j as f32) * 0.4 + (i % 7) as f32 + ((i * 31 + seed) % 5) as f32 * 0.03 * j as f32).sin()).collect()
            };
            let mut idx = ViewIndex::new();
            let views: Vec<Vec<f32>> = (0..count as u64).map(|i| rotate(&view(i), (i * 13 % n as u64) as isize)).collect();
            for v in &views {
                idx.push(v).expect("push");
            }
            let q = view(seed % 11);
            let mut all: Vec<(f32, usize, usize)> = views
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    let (d, s) = aligned_distance(&q, v).expect("pair");
                    (d, i, s)
                })
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let bits = |found: Vec<Match>| -> Vec<(u32, usize, usize)> {
                found.iter().map(|m| (m.distance.to_bits(), m.index, m.shift)).collect()
            };
            let got = bits(idx.nearest_k(&q, k).expect("query"));
            let want: Vec<(u32, usize, usize)> = all.iter().take(k).map(|w| (w.0.to_bits(), w.1, w.2)).collect();
            // The portable loops answer as this CPU's path does.
            let portable = bits(idx.nearest_k_kernel(&q, k).expect("query"));
            prop_assert_eq!(&portable, &want);
            prop_assert_eq!(got, want);
        }
    }
}
