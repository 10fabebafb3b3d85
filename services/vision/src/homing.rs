//! Warping homing (the paper's matched filter), in two implementations that search the
//! same grid and return the same answer.
//!
//! The model: displaced from home by d in direction α and rotated by ψ, a point at
//! snapshot bearing θ appears at θ + δ − ψ, with δ = atan2(ρ sin(θ−α), 1 − ρ cos(θ−α))
//! and ρ = d/R under the equal-distance assumption ([`WarpModel::Exact`]); the paper's
//! Eq. (4) is the small-ρ form δ = atan(ρ sin(θ−α)) ([`WarpModel::Approx`]). For every
//! (ρ, α, ψ) of the grid the current view is warped back and compared with the snapshot
//! by the sum of squared differences; the home direction in the robot's frame is
//! β = α − ψ + π.
//!
//! [`reference()`] is the plain nested loop, obviously right. [`PreparedSnapshot::search`]
//! is the fast exhaustive one. With α and ψ on the ring's own grid, the warp for α is the
//! warp for α = 0 shifted by α, so for each (ρ, α) the ψ loop is a circular correlation
//! of the current view with a warp table of the snapshot. Those tables are computed once
//! per snapshot; a frame is then one small matrix product (AVX2 + FMA where the CPU has
//! them), a table of squared terms per ρ, and an exact re-scoring of the best few cells
//! with the reference's own arithmetic, so both implementations return the same cell.
//! At ρ = 0 the direction is undefined; the grid holds a single α there.

use std::f64::consts::{PI, TAU};

use crate::view::{ViewError, check_pair};
use crate::wrap_pi;

/// Which warp equation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WarpModel {
    /// δ = atan2(ρ sin(θ−α), 1 − ρ cos(θ−α)).
    Exact,
    /// The paper's Eq. (4): δ = atan(ρ sin(θ−α)).
    Approx,
}

impl WarpModel {
    /// The bearing change δ of a point at bearing φ = θ − α from the displacement, ρ = d/R.
    #[inline]
    pub fn delta(self, phi: f64, rho: f64) -> f64 {
        match self {
            WarpModel::Exact => (rho * phi.sin()).atan2(1.0 - rho * phi.cos()),
            WarpModel::Approx => (rho * phi.sin()).atan(),
        }
    }
}

/// The search grid: ρ values, and how many α and ψ values (evenly spaced over 360°).
#[derive(Debug, Clone, PartialEq)]
pub struct HomingGrid {
    /// ρ = d/R values, ascending; the first is where "arrived" is read off.
    pub rho: Vec<f64>,
    /// Number of home directions α.
    pub alphas: usize,
    /// Number of rotations ψ.
    pub psis: usize,
}

impl HomingGrid {
    /// The default for rings of `n` samples: 20 ρ from 0 to 0.95, n α, n ψ.
    pub fn for_ring(n: usize) -> HomingGrid {
        HomingGrid::with_rho(n, 20, 0.95)
    }

    /// `steps` ρ values evenly from 0 to `rho_max` (every deployment builds its grid
    /// here, so that the same settings give the same values to the bit), n α, n ψ.
    pub fn with_rho(n: usize, steps: usize, rho_max: f64) -> HomingGrid {
        let last = steps.saturating_sub(1).max(1) as f64;
        HomingGrid {
            rho: (0..steps).map(|r| rho_max * r as f64 / last).collect(),
            alphas: n,
            psis: n,
        }
    }

    /// Cells searched (ρ = 0 counts one α).
    pub fn cells(&self) -> usize {
        self.rho
            .iter()
            .map(|&r| if r == 0.0 { 1 } else { self.alphas })
            .sum::<usize>()
            * self.psis
    }

    fn alphas_at(&self, r: usize) -> usize {
        if self.rho[r] == 0.0 { 1 } else { self.alphas }
    }

    fn validate(&self, n: usize) -> Result<(), HomingError> {
        if self.rho.is_empty() || self.alphas == 0 || self.psis == 0 {
            return Err(HomingError::EmptyGrid);
        }
        if let Some(r) = self
            .rho
            .iter()
            .find(|r| !(r.is_finite() && **r >= 0.0 && **r < 1.0))
        {
            return Err(HomingError::Grid(format!(
                "ρ = {r}: values must lie in [0, 1)"
            )));
        }
        if self.rho.windows(2).any(|w| w[0] >= w[1]) {
            return Err(HomingError::Grid(
                "ρ values must be strictly ascending".into(),
            ));
        }
        if !n.is_multiple_of(self.alphas) || !n.is_multiple_of(self.psis) {
            return Err(HomingError::Grid(format!(
                "{} α and {} ψ values must each divide the ring's {n} samples",
                self.alphas, self.psis
            )));
        }
        Ok(())
    }
}

/// Why homing cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomingError {
    /// The views are unusable (sizes differ, NaN, empty).
    #[error(transparent)]
    View(#[from] ViewError),
    /// The grid has no cells.
    #[error("the homing grid is empty")]
    EmptyGrid,
    /// The grid does not fit the ring.
    #[error("homing grid: {0}")]
    Grid(String),
    /// `VG_SEARCH_THREADS` is set to something other than 1 or 2.
    #[error(transparent)]
    Threads(#[from] vg_helper::BadThreads),
}

/// The best cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Index into the ρ list.
    pub rho_index: usize,
    /// Index of α.
    pub alpha_index: usize,
    /// Index of ψ.
    pub psi_index: usize,
    /// ρ = d/R.
    pub rho: f64,
    /// Direction of the displacement from home, snapshot frame, rad.
    pub alpha_rad: f64,
    /// Rotation of the robot relative to the snapshot, rad.
    pub psi_rad: f64,
    /// Sum of squared differences at this cell.
    pub error: f64,
}

impl Estimate {
    /// Home direction in the robot's frame, β = α − ψ + π, in (−π, π].
    pub fn home_direction_rad(&self) -> f64 {
        wrap_pi(self.alpha_rad - self.psi_rad + PI)
    }
}

/// The reference's objective at one cell: warp the current view back by (ρ, α, ψ)
/// with linear interpolation and sum the squared differences to the snapshot, in f64.
fn cell_error(
    snapshot: &[f32],
    current: &[f32],
    model: WarpModel,
    rho: f64,
    alpha: f64,
    psi: f64,
) -> f64 {
    let n = snapshot.len();
    let step = TAU / n as f64;
    let mut e = 0.0;
    for (j, &s) in snapshot.iter().enumerate() {
        let theta = j as f64 * step;
        let u = (theta + model.delta(theta - alpha, rho) - psi) / step;
        let fl = u.floor();
        let f = u - fl;
        let a = (fl as i64).rem_euclid(n as i64) as usize;
        let b = (a + 1) % n;
        let c = (1.0 - f) * f64::from(current[a]) + f * f64::from(current[b]);
        e += (c - f64::from(s)) * (c - f64::from(s));
    }
    e
}

fn estimate(grid: &HomingGrid, r: usize, i: usize, k: usize, error: f64) -> Estimate {
    Estimate {
        rho_index: r,
        alpha_index: i,
        psi_index: k,
        rho: grid.rho[r],
        alpha_rad: TAU * i as f64 / grid.alphas as f64,
        psi_rad: TAU * k as f64 / grid.psis as f64,
        error,
    }
}

/// The plain exhaustive search: every (ρ, α, ψ) of the grid, every sample, in f64.
/// Ties go to the first cell in (ρ, α, ψ) order.
pub fn reference(
    snapshot: &[f32],
    current: &[f32],
    grid: &HomingGrid,
    model: WarpModel,
) -> Result<Estimate, HomingError> {
    check_pair(snapshot, current)?;
    grid.validate(snapshot.len())?;
    let mut best: Option<Estimate> = None;
    for r in 0..grid.rho.len() {
        for i in 0..grid.alphas_at(r) {
            for k in 0..grid.psis {
                let c = estimate(grid, r, i, k, 0.0);
                let e = cell_error(snapshot, current, model, c.rho, c.alpha_rad, c.psi_rad);
                if best.is_none_or(|b| e < b.error) {
                    best = Some(Estimate { error: e, ..c });
                }
            }
        }
    }
    best.ok_or(HomingError::EmptyGrid)
}

/// Cells the fast search re-scores exactly.
const RESCORE: usize = 8;

/// The warp geometry of one grid and model for rings of `n` samples — where each
/// snapshot sample lands in the current view for every ρ — which every snapshot homed
/// to on that grid shares. Compute it once ([`WarpTables::new`]) and prepare each new
/// goal from it ([`PreparedSnapshot::with_tables`]): the trigonometry is then not paid
/// again per goal.
#[derive(Debug, Clone)]
pub struct WarpTables {
    grid: HomingGrid,
    model: WarpModel,
    n: usize,
    /// Samples per α step and per ψ step.
    a_step: usize,
    b_step: usize,
    /// Row of (ρ, α = 0) in a snapshot's table; rows of one ρ are consecutive.
    row_of_rho: Vec<usize>,
    /// Rows padded to a multiple of 4 for the kernel.
    padded_rows: usize,
    /// Per ρ and relative sample j: floor of the warped position (wrapped into 0..N)
    /// and its fraction.
    base: Vec<usize>,
    frac: Vec<f32>,
    /// ψ columns padded to what the kernel consumes.
    psi_pad: usize,
    kernel: Kernel,
}

impl WarpTables {
    /// The tables of `grid` and `model` for rings of `n` samples.
    pub fn new(grid: &HomingGrid, model: WarpModel, n: usize) -> Result<WarpTables, HomingError> {
        grid.validate(n)?;
        let kernel = Kernel::detect();
        let step = TAU / n as f64;
        let mut base = Vec::with_capacity(grid.rho.len() * n);
        let mut frac = Vec::with_capacity(grid.rho.len() * n);
        for &rho in &grid.rho {
            for j in 0..n {
                let theta = j as f64 * step;
                let u = (theta + model.delta(theta, rho)) / step;
                let fl = u.floor();
                // The floor wrapped into 0..N once, for the table loops.
                base.push((fl as i64).rem_euclid(n as i64) as usize);
                frac.push((u - fl) as f32);
            }
        }
        let mut row_of_rho = Vec::with_capacity(grid.rho.len());
        let mut rows = 0;
        for r in 0..grid.rho.len() {
            row_of_rho.push(rows);
            rows += grid.alphas_at(r);
        }
        Ok(WarpTables {
            grid: grid.clone(),
            model,
            n,
            a_step: n / grid.alphas,
            b_step: n / grid.psis,
            row_of_rho,
            padded_rows: rows.div_ceil(4) * 4,
            base,
            frac,
            psi_pad: kernel.pad(grid.psis),
            kernel,
        })
    }

    /// Ring samples these tables are for.
    pub fn ring_len(&self) -> usize {
        self.n
    }

    /// The grid.
    pub fn grid(&self) -> &HomingGrid {
        &self.grid
    }

    /// The warp model.
    pub fn model(&self) -> WarpModel {
        self.model
    }
}

/// The warped snapshot: row (ρ, α) holds, at each current-view sample, the snapshot
/// rotated by α and warped by ρ — where each of its samples lands, split linearly
/// between the two current samples around it.
///
/// Computed column-wise: for each ρ and snapshot sample j, one multiply-add over all α
/// at once (the α rotations of the snapshot are one matrix, S[j][i] = s[j + i·step]), so
/// the inner loop runs over contiguous memory; then each ρ's block is transposed into
/// the kernel's row layout, rotated by α. Every table entry sums the same terms in the
/// same order (j ascending) as the direct loop, so the numbers are the same bit for bit
/// (tested against it).
fn warped_table(snapshot: &[f32], t: &WarpTables) -> Vec<f32> {
    let mut w = Vec::new();
    warped_table_into(snapshot, t, &mut w);
    w
}

/// [`warped_table`] into `w`, reusing its allocation (a new goal on the same grid):
/// 8-wide with AVX2 where the CPU has it (no fused multiply-add is formed, so the
/// numbers are the portable loops' bit for bit).
fn warped_table_into(snapshot: &[f32], t: &WarpTables, w: &mut Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { warped_table_avx2(snapshot, t, w) };
        return;
    }
    warped_table_kernel::<false>(snapshot, t, w);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn warped_table_avx2(snapshot: &[f32], t: &WarpTables, w: &mut Vec<f32>) {
    warped_table_kernel::<true>(snapshot, t, w);
}

/// The table's loops; `AVX`: transpose the tiles with AVX shuffles (only where the CPU
/// has AVX2: `warped_table_avx2`).
#[inline(always)]
fn warped_table_kernel<const AVX: bool>(snapshot: &[f32], t: &WarpTables, w: &mut Vec<f32>) {
    let n = t.n;
    let alphas = t.grid.alphas;
    // S[j][i]: the snapshot under every α rotation.
    let mut rotations = vec![0.0f32; n * alphas];
    if t.a_step == 1 {
        // Row j is the snapshot from sample j on, wrapped: a run of the doubled ring.
        let doubled: Vec<f32> = snapshot.iter().chain(snapshot).copied().collect();
        for (j, row) in rotations.chunks_exact_mut(alphas).enumerate() {
            row.copy_from_slice(&doubled[j..j + alphas]);
        }
    } else {
        for (j, row) in rotations.chunks_exact_mut(alphas).enumerate() {
            let mut idx = j;
            for x in row.iter_mut() {
                *x = snapshot[idx];
                idx += t.a_step;
                if idx >= n {
                    idx -= n;
                }
            }
        }
    }
    // Every row of every ρ is written below: only the padding rows need zeros (a
    // table refilled in place is not cleared first).
    w.resize(t.padded_rows * n, 0.0);
    let used = t
        .row_of_rho
        .last()
        .map_or(0, |&r| r + t.grid.alphas_at(t.grid.rho.len() - 1));
    w[used * n..].fill(0.0);
    let mut block = vec![0.0f32; n * alphas];
    for r in 0..t.grid.rho.len() {
        let a_count = t.grid.alphas_at(r);
        let (base, frac) = (&t.base[r * n..(r + 1) * n], &t.frac[r * n..(r + 1) * n]);
        // block[m][i]: row (ρ, α_i) at current sample m − shift_i.
        let block = &mut block[..n * a_count];
        block.fill(0.0);
        for ((&b, &f), s) in base.iter().zip(frac).zip(rotations.chunks_exact(alphas)) {
            let s = &s[..a_count];
            let b1 = if b + 1 == n { 0 } else { b + 1 };
            for (x, &v) in block[b * a_count..(b + 1) * a_count].iter_mut().zip(s) {
                *x += v * (1.0 - f);
            }
            for (x, &v) in block[b1 * a_count..(b1 + 1) * a_count].iter_mut().zip(s) {
                *x += v * f;
            }
        }
        let rows = &mut w[t.row_of_rho[r] * n..(t.row_of_rho[r] + a_count) * n];
        transpose_rotated::<AVX>(block, rows, n, a_count, t.a_step);
    }
}

/// Writes `block` (n rows of `a` columns: sample m of row α_i) into `rows` (a rows of
/// n), row i rotated by i·`step`: rows[i][(m + i·step) mod n] = block[m][i]. Whole
/// 8 × 8 tiles go through a small local array, so that both sides are read and written
/// a run of 8 at a time; the edges go one by one.
#[inline(always)]
fn transpose_rotated<const AVX: bool>(
    block: &[f32],
    rows: &mut [f32],
    n: usize,
    a: usize,
    step: usize,
) {
    const T: usize = 8;
    let one = |rows: &mut [f32], m: usize, i: usize| {
        let e = (m + i * step) % n;
        rows[i * n + e] = block[m * a + i];
    };
    let (full_m, full_i) = (n - n % T, a - a % T);
    for i0 in (0..full_i).step_by(T) {
        // Where row i's sample 0 lands, once per row (not a division per tile).
        let mut shift = [0usize; T];
        for (di, s) in shift.iter_mut().enumerate() {
            *s = (i0 + di) * step % n;
        }
        for m0 in (0..full_m).step_by(T) {
            let mut src = [[0.0f32; T]; T];
            for (dm, s) in src.iter_mut().enumerate() {
                s.copy_from_slice(&block[(m0 + dm) * a + i0..(m0 + dm) * a + i0 + T]);
            }
            let tile = if AVX {
                #[cfg(target_arch = "x86_64")]
                {
                    // SAFETY: AVX is true only in `warped_table_avx2`, which runs only on
                    // a CPU with AVX2 (checked in `warped_table_into`).
                    unsafe { transpose8_avx(&src) }
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    transpose8(&src)
                }
            } else {
                transpose8(&src)
            };
            for (di, run) in tile.iter().enumerate() {
                let i = i0 + di;
                // m0 < n and shift < n: one subtraction wraps it.
                let start = match m0 + shift[di] {
                    e if e >= n => e - n,
                    e => e,
                };
                let row = &mut rows[i * n..(i + 1) * n];
                if start + T <= n {
                    row[start..start + T].copy_from_slice(run);
                } else {
                    for (d, &x) in run.iter().enumerate() {
                        let e = start + d;
                        row[if e >= n { e - n } else { e }] = x;
                    }
                }
            }
        }
        for m in full_m..n {
            for i in i0..i0 + T {
                one(rows, m, i);
            }
        }
    }
    for i in full_i..a {
        for m in 0..n {
            one(rows, m, i);
        }
    }
}

/// An 8 × 8 tile transposed.
#[inline(always)]
fn transpose8(src: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
    let mut tile = [[0.0f32; 8]; 8];
    for (di, t) in tile.iter_mut().enumerate() {
        for (dm, x) in t.iter_mut().enumerate() {
            *x = src[dm][di];
        }
    }
    tile
}

/// [`transpose8`] in AVX registers: the same values moved, nothing computed.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn transpose8_avx(src: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
    use std::arch::x86_64::{
        __m256, _mm256_loadu_ps, _mm256_permute2f128_ps, _mm256_shuffle_ps, _mm256_storeu_ps,
        _mm256_unpackhi_ps, _mm256_unpacklo_ps,
    };
    // SAFETY: each load and store reads or writes the 8 floats of one row of `src` or
    // of `tile`, both [f32; 8] arrays, unaligned access allowed.
    unsafe {
        let r: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(src[k].as_ptr()));
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        let out = [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ];
        let mut tile = [[0.0f32; 8]; 8];
        for (t, v) in tile.iter_mut().zip(out) {
            _mm256_storeu_ps(t.as_mut_ptr(), v);
        }
        tile
    }
}

/// The buffers of a search ([`PreparedSnapshot::search_with`]), kept by whoever
/// searches every frame so that a search allocates nothing (the cross table alone is
/// ~400 KB on the default grid).
///
/// A scratch made by [`SearchScratch::shared`] also keeps a second thread
/// ([`vg_helper::Helper`]) that joins in each search's matrix product, rows taken from a
/// shared counter: the same numbers, on two cores where the second is free.
#[derive(Debug, Clone, Default)]
pub struct SearchScratch {
    cross: Vec<f32>,
    rotated: Vec<f32>,
    energy: Vec<f32>,
    doubled: Vec<f32>,
    err: Vec<f32>,
    reversed: Vec<f32>,
    helper: Option<std::sync::Arc<vg_helper::Helper>>,
    helper_cpu_ns: u64,
}

impl SearchScratch {
    /// Buffers for searches whose product two threads share: this one and a helper it
    /// starts ([`search_threads_from_env`] says whether). A system that will not start
    /// the thread gets a scratch that searches on one.
    pub fn shared() -> Result<SearchScratch, HomingError> {
        let mut scratch = SearchScratch::default();
        if search_threads_from_env()? > 1 {
            scratch.helper = vg_helper::Helper::spawn("search-helper").map(std::sync::Arc::new);
        }
        Ok(scratch)
    }

    /// Threads the searches in this scratch run on: 2 with a helper, else 1.
    pub fn threads(&self) -> usize {
        1 + usize::from(self.helper.is_some())
    }

    /// CPU time the helper spent on the last search, ns: its cost beyond the calling
    /// thread's (0 when the helper did not join in).
    pub fn helper_cpu_ns(&self) -> u64 {
        self.helper_cpu_ns
    }
}

/// The environment variable that sets the threads of a shared search
/// ([`SearchScratch::shared`]): 1 or 2.
pub const SEARCH_THREADS_ENV: &str = "VG_SEARCH_THREADS";

/// The search threads `VG_SEARCH_THREADS` asks for (`None`: it is not set), the one
/// reading of the variable.
pub fn search_threads_asked() -> Result<Option<usize>, HomingError> {
    Ok(vg_helper::threads_asked(SEARCH_THREADS_ENV)?)
}

/// The search threads `VG_SEARCH_THREADS` asks for, else 2 where the machine has two
/// CPUs or more.
pub fn search_threads_from_env() -> Result<usize, HomingError> {
    Ok(vg_helper::threads_from_env(SEARCH_THREADS_ENV)?)
}

/// A snapshot with its warp tables, ready to be homed to at frame rate.
#[derive(Debug, Clone)]
pub struct PreparedSnapshot {
    snapshot: Vec<f32>,
    tables: std::sync::Arc<WarpTables>,
    /// The warped snapshot: one row of N per (ρ, α), `tables.padded_rows` rows.
    w: Vec<f32>,
    snapshot_sq: f32,
}

impl PreparedSnapshot {
    /// Computes the warp tables of `snapshot` for `grid` and `model`.
    pub fn new(snapshot: &[f32], grid: &HomingGrid, model: WarpModel) -> Result<Self, HomingError> {
        crate::view::check(snapshot)?;
        let tables = WarpTables::new(grid, model, snapshot.len())?;
        PreparedSnapshot::with_tables(snapshot, &std::sync::Arc::new(tables))
    }

    /// Prepares `snapshot` on tables computed before (a new goal on the same grid):
    /// only the warped snapshot is computed, the same numbers as [`PreparedSnapshot::new`]
    /// gives.
    pub fn with_tables(
        snapshot: &[f32],
        tables: &std::sync::Arc<WarpTables>,
    ) -> Result<Self, HomingError> {
        crate::view::check(snapshot)?;
        let t = tables.as_ref();
        let n = t.n;
        if snapshot.len() != n {
            return Err(HomingError::View(ViewError::SizeMismatch(
                n,
                snapshot.len(),
            )));
        }
        let w = warped_table(snapshot, t);
        Ok(PreparedSnapshot {
            snapshot: snapshot.to_vec(),
            tables: std::sync::Arc::clone(tables),
            w,
            snapshot_sq: snapshot.iter().map(|x| x * x).sum(),
        })
    }

    /// Prepares `snapshot` in place of the one held, on the same tables, reusing the
    /// buffers (no allocation): the same numbers as [`PreparedSnapshot::with_tables`].
    pub fn prepare(&mut self, snapshot: &[f32]) -> Result<(), HomingError> {
        crate::view::check(snapshot)?;
        let n = self.tables.n;
        if snapshot.len() != n {
            return Err(HomingError::View(ViewError::SizeMismatch(
                n,
                snapshot.len(),
            )));
        }
        warped_table_into(snapshot, &self.tables, &mut self.w);
        self.snapshot.clear();
        self.snapshot.extend_from_slice(snapshot);
        self.snapshot_sq = snapshot.iter().map(|x| x * x).sum();
        Ok(())
    }

    /// The tables the snapshot was prepared on.
    pub fn tables(&self) -> &std::sync::Arc<WarpTables> {
        &self.tables
    }

    /// The snapshot.
    pub fn snapshot(&self) -> &[f32] {
        &self.snapshot
    }

    /// The grid.
    pub fn grid(&self) -> &HomingGrid {
        &self.tables.grid
    }

    /// The fast exhaustive search of the whole grid; returns the same cell as
    /// [`reference()`].
    pub fn search(&self, current: &[f32]) -> Result<Estimate, HomingError> {
        self.search_with(current, &mut SearchScratch::default())
    }

    /// [`PreparedSnapshot::search`] in buffers kept from call to call: a homer that
    /// searches every frame allocates nothing after its first.
    pub fn search_with(
        &self,
        current: &[f32],
        scratch: &mut SearchScratch,
    ) -> Result<Estimate, HomingError> {
        check_pair(&self.snapshot, current)?;
        let SearchScratch {
            cross,
            rotated,
            energy,
            doubled,
            err,
            reversed,
            helper,
            helper_cpu_ns,
        } = scratch;
        self.rotations(current, rotated);
        let rows = self.w.len() / self.tables.n;
        cross.clear();
        cross.resize(rows * self.tables.psi_pad, 0.0);
        *helper_cpu_ns = gemm_shared(
            helper.as_deref(),
            self.tables.kernel,
            &self.w,
            rotated,
            cross,
            rows,
            self.tables.n,
            self.tables.psi_pad,
        );
        self.energies(current, doubled, energy);
        let best = self.best_cells(cross, energy, err, reversed);
        self.rescore(current, &best)
    }

    /// V[c][k] = C[(c − k·b) mod N]: the current view under every rotation ψ_k.
    fn rotations(&self, current: &[f32], v: &mut Vec<f32>) {
        let (n, pp, psis) = (self.tables.n, self.tables.psi_pad, self.tables.grid.psis);
        v.clear();
        v.resize(n * pp, 0.0);
        for c in 0..n {
            let row = &mut v[c * pp..c * pp + psis];
            let mut idx = c;
            for x in row.iter_mut() {
                *x = current[idx];
                idx = if idx >= self.tables.b_step {
                    idx - self.tables.b_step
                } else {
                    idx + n - self.tables.b_step
                };
            }
        }
    }

    /// T1[ρ][m] = Σ_j ((1−f) C[e + m] + f C[e + 1 + m])²: the warped current view's
    /// energy, which depends on ρ and on m = α-shift − ψ-shift only.
    fn energies(&self, current: &[f32], doubled: &mut Vec<f32>, t1: &mut Vec<f32>) {
        let n = self.tables.n;
        doubled.clear();
        for _ in 0..3 {
            doubled.extend_from_slice(current);
        }
        doubled.extend_from_slice(&current[..2.min(n)]);
        t1.clear();
        t1.resize(self.tables.grid.rho.len() * n, 0.0);
        energy_rows(t1, doubled, &self.tables.base, &self.tables.frac, n);
    }

    /// The [`RESCORE`] lowest cells by their f32 error, as (error, ρ, α, ψ) indices.
    fn best_cells(
        &self,
        cross: &[f32],
        t1: &[f32],
        err: &mut Vec<f32>,
        reversed: &mut Vec<f32>,
    ) -> Vec<(f32, usize, usize, usize)> {
        let (n, pp, psis) = (self.tables.n, self.tables.psi_pad, self.tables.grid.psis);
        let mut best: [(f32, usize, usize, usize); RESCORE] =
            [(f32::INFINITY, usize::MAX, 0, 0); RESCORE];
        err.clear();
        err.resize(psis, 0.0);
        reversed.clear();
        reversed.resize(2 * n, 0.0);
        for r in 0..self.tables.grid.rho.len() {
            let t1r = &t1[r * n..(r + 1) * n];
            // With one sample per ψ step, T1[(m0 − k) mod N] for k = 0, 1, … is a
            // contiguous run of T1 reversed and doubled.
            if self.tables.b_step == 1 {
                for (x, slot) in reversed.iter_mut().enumerate() {
                    *slot = t1r[(2 * n - 1 - x) % n];
                }
            }
            for i in 0..self.tables.grid.alphas_at(r) {
                let at = (self.tables.row_of_rho[r] + i) * pp;
                let row = &cross[at..at + psis];
                let m0 = (i * self.tables.a_step) % n;
                let lowest = if self.tables.b_step == 1 {
                    let run = &reversed[n - 1 - m0..n - 1 - m0 + psis];
                    row_errors(run, row, err)
                } else {
                    // m = (α shift − ψ shift) mod N, stepped down by one ψ step per k.
                    let mut m = m0;
                    for (e, &x) in err.iter_mut().zip(row) {
                        *e = t1r[m] - 2.0 * x;
                        m = if m >= self.tables.b_step {
                            m - self.tables.b_step
                        } else {
                            m + n - self.tables.b_step
                        };
                    }
                    err.iter()
                        .fold(f32::INFINITY, |a, &e| if e < a { e } else { a })
                };
                if lowest >= best[RESCORE - 1].0 - self.snapshot_sq {
                    continue;
                }
                for (k, &e) in err.iter().enumerate() {
                    let e = e + self.snapshot_sq;
                    if e < best[RESCORE - 1].0 {
                        let mut at = RESCORE - 1;
                        while at > 0 && best[at - 1].0 > e {
                            best[at] = best[at - 1];
                            at -= 1;
                        }
                        best[at] = (e, r, i, k);
                    }
                }
            }
        }
        best.into_iter().filter(|b| b.1 != usize::MAX).collect()
    }

    /// Exact re-scoring with the reference's arithmetic; ties to the first cell.
    fn rescore(
        &self,
        current: &[f32],
        best: &[(f32, usize, usize, usize)],
    ) -> Result<Estimate, HomingError> {
        let mut chosen: Option<Estimate> = None;
        for &(_, r, i, k) in best {
            let c = estimate(&self.tables.grid, r, i, k, 0.0);
            let e = cell_error(
                &self.snapshot,
                current,
                self.tables.model,
                c.rho,
                c.alpha_rad,
                c.psi_rad,
            );
            let better = match chosen {
                None => true,
                Some(b) => {
                    e < b.error
                        || (e == b.error && (r, i, k) < (b.rho_index, b.alpha_index, b.psi_index))
                }
            };
            if better {
                chosen = Some(Estimate { error: e, ..c });
            }
        }
        chosen.ok_or(HomingError::EmptyGrid)
    }
}

/// Warping searches to one snapshot after another, in buffers kept from call to call:
/// the tables of one grid, the warped tables of the [`KEPT_SNAPSHOTS`] snapshots searched to
/// last, and the search's scratch. Each table is 0.4–0.9 MB on the grids in use; made
/// afresh for every search, they are mapped and unmapped each time and a process's
/// resident memory rises and falls with its searches. A snapshot searched to again (the
/// learner's candidate nodes, frame after frame; the current view against several
/// nodes in one frame) is not prepared again. The same numbers as
/// [`PreparedSnapshot::new`] and [`PreparedSnapshot::search`] give.
#[derive(Debug, Clone)]
pub struct WarpSearch {
    tables: std::sync::Arc<WarpTables>,
    /// The snapshots prepared, the most recently searched to first.
    prepared: Vec<PreparedSnapshot>,
    scratch: SearchScratch,
}

/// Snapshots a [`WarpSearch`] keeps prepared.
pub const KEPT_SNAPSHOTS: usize = 4;

impl WarpSearch {
    /// Searches on `grid` and `model` for rings of `n` samples.
    pub fn new(grid: &HomingGrid, model: WarpModel, n: usize) -> Result<WarpSearch, HomingError> {
        Ok(WarpSearch::with_tables(std::sync::Arc::new(
            WarpTables::new(grid, model, n)?,
        )))
    }

    /// Searches on tables computed before, their product shared with a helper thread
    /// ([`SearchScratch::shared`]; one thread where `VG_SEARCH_THREADS` is not 1 or 2,
    /// which the commands refuse before they search).
    pub fn with_tables(tables: std::sync::Arc<WarpTables>) -> WarpSearch {
        WarpSearch {
            tables,
            prepared: Vec::new(),
            scratch: SearchScratch::shared().unwrap_or_default(),
        }
    }

    /// The tables searched on.
    pub fn tables(&self) -> &std::sync::Arc<WarpTables> {
        &self.tables
    }

    /// The exhaustive search from view `current` to `snapshot`.
    pub fn search(&mut self, snapshot: &[f32], current: &[f32]) -> Result<Estimate, HomingError> {
        let kept = self
            .prepared
            .iter()
            .position(|p| same_bits(p.snapshot(), snapshot));
        match kept {
            Some(i) => self.prepared[..=i].rotate_right(1),
            None => {
                // With every place taken, the least recently searched to is prepared
                // again in place; one that refuses the snapshot is dropped, so that none
                // is kept half made.
                let reused = if self.prepared.len() >= KEPT_SNAPSHOTS {
                    self.prepared.pop()
                } else {
                    None
                };
                let p = match reused {
                    Some(mut p) => {
                        p.prepare(snapshot)?;
                        p
                    }
                    None => PreparedSnapshot::with_tables(snapshot, &self.tables)?,
                };
                self.prepared.insert(0, p);
            }
        }
        let found = self.prepared[0].search_with(current, &mut self.scratch);
        HELPER_CPU_NS.set(HELPER_CPU_NS.get() + self.scratch.helper_cpu_ns());
        found
    }
}

thread_local! {
    /// CPU time the helpers of this thread's [`WarpSearch`]es have spent, ns.
    static HELPER_CPU_NS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// CPU time the search helpers of the calling thread's [`WarpSearch`]es (and so of its
/// [`search_kept`] searches) have spent so far, ns: what a stage adds to its own thread's
/// CPU time to give a frame's whole cost.
pub fn helper_cpu_ns_so_far() -> u64 {
    HELPER_CPU_NS.get()
}

/// Whether two views are the same to the bit (the key of a kept snapshot).
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

thread_local! {
    /// The warping searches this thread made through [`search_kept`], with their
    /// buffers: one per grid, model and ring length.
    static KEPT: std::cell::RefCell<Vec<WarpSearch>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

/// The exhaustive search from view `current` to `snapshot` on `grid` and `model`, in a
/// [`WarpSearch`] this thread keeps for them: for code that searches now and then, to
/// one snapshot after another, and has nowhere to keep a search of its own.
pub fn search_kept(
    grid: &HomingGrid,
    model: WarpModel,
    snapshot: &[f32],
    current: &[f32],
) -> Result<Estimate, HomingError> {
    let n = snapshot.len();
    KEPT.with_borrow_mut(|kept| {
        let found = kept.iter().position(|s| {
            let t = s.tables();
            t.grid() == grid && t.ring_len() == n && t.model() == model
        });
        let i = match found {
            Some(i) => i,
            None => {
                kept.push(WarpSearch::new(grid, model, n)?);
                kept.len() - 1
            }
        };
        kept[i].search(snapshot, current)
    })
}

/// err = t1 − 2·cross, lane by lane; returns the smallest. Eight independent minima so
/// that the compiler can keep them in one vector register.
fn row_errors(t1: &[f32], cross: &[f32], err: &mut [f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let mut t = t1.chunks_exact(8);
    let mut c = cross.chunks_exact(8);
    let mut e = err.chunks_exact_mut(8);
    for ((t, c), e) in (&mut t).zip(&mut c).zip(&mut e) {
        for l in 0..8 {
            e[l] = t[l] - 2.0 * c[l];
            lanes[l] = if e[l] < lanes[l] { e[l] } else { lanes[l] };
        }
    }
    let mut lowest = lanes
        .iter()
        .fold(f32::INFINITY, |a, &x| if x < a { x } else { a });
    for ((&t, &c), e) in t
        .remainder()
        .iter()
        .zip(c.remainder())
        .zip(e.into_remainder())
    {
        *e = t - 2.0 * c;
        lowest = if *e < lowest { *e } else { lowest };
    }
    lowest
}

/// Fills the energy table (see [`PreparedSnapshot::energies`]), vectorised with AVX2
/// where the CPU has it.
fn energy_rows(t1: &mut [f32], doubled: &[f32], base: &[usize], frac: &[f32], n: usize) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        unsafe { energy_rows_avx2(t1, doubled, base, frac, n) };
        return;
    }
    energy_rows_kernel(t1, doubled, base, frac, n);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn energy_rows_avx2(t1: &mut [f32], doubled: &[f32], base: &[usize], frac: &[f32], n: usize) {
    energy_rows_kernel(t1, doubled, base, frac, n);
}

#[inline(always)]
fn energy_rows_kernel(t1: &mut [f32], doubled: &[f32], base: &[usize], frac: &[f32], n: usize) {
    for (r, acc) in t1.chunks_exact_mut(n).enumerate() {
        for jr in 0..n {
            let e = base[r * n + jr] + n;
            let f = frac[r * n + jr];
            let lo = &doubled[e..e + n];
            let hi = &doubled[e + 1..e + 1 + n];
            for ((a, &x), &y) in acc.iter_mut().zip(lo).zip(hi) {
                let c = (1.0 - f) * x + f * y;
                *a += c * c;
            }
        }
    }
}

/// Columns of the portable and AVX2 kernels' register block.
const BLOCK: usize = 24;

/// The matrix kernel this CPU runs best.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    /// AVX-512: 16-wide FMA, ψ columns padded to a multiple of 16.
    Avx512,
    /// AVX2 + FMA: 8-wide, tiles of 6 rows × 16 columns, ψ columns padded as the
    /// portable kernel's.
    Avx2,
    /// Whatever the compiler makes of the portable loops.
    Portable,
}

impl Kernel {
    fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Kernel::Avx2;
            }
        }
        Kernel::Portable
    }

    /// ψ columns padded to what the kernel consumes.
    fn pad(self, psis: usize) -> usize {
        match self {
            Kernel::Avx512 => psis.div_ceil(16) * 16,
            Kernel::Avx2 | Kernel::Portable => psis.div_ceil(BLOCK) * BLOCK,
        }
    }
}

/// Rows of the product a thread takes at a time in [`gemm_shared`]: a multiple of the
/// kernels' row tiles (4 and 6), so that each part runs the same tiles as the whole.
const SHARED_ROWS: usize = 48;

/// [`gemm`] with `helper`, when there is one, taking [`SHARED_ROWS`] rows at a time from
/// the same counter as this thread; every output is the same chain of operations
/// whichever thread computed it, so the product is the same to the bit. Returns the CPU
/// time the helper spent, ns.
#[allow(clippy::too_many_arguments)]
fn gemm_shared(
    helper: Option<&vg_helper::Helper>,
    kernel: Kernel,
    w: &[f32],
    v: &[f32],
    out: &mut [f32],
    rows: usize,
    n: usize,
    m: usize,
) -> u64 {
    let Some(helper) = helper else {
        gemm(kernel, w, v, out, rows, n, m);
        return 0;
    };
    assert!(w.len() >= rows * n && out.len() >= rows * m && rows.is_multiple_of(4));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let parts = SharedRows(out.as_mut_ptr());
    let job = || {
        loop {
            let from = next.fetch_add(SHARED_ROWS, std::sync::atomic::Ordering::Relaxed);
            if from >= rows {
                break;
            }
            let to = (from + SHARED_ROWS).min(rows);
            // SAFETY: the counter hands each `from` out once, so no two threads hold the
            // same rows; `to <= rows` and `out.len() >= rows * m` (asserted above) keep
            // the part inside `out`, which outlives the job (`Helper::run` returns only
            // when no thread runs it).
            let part = unsafe { parts.rows(from * m, (to - from) * m) };
            gemm(kernel, &w[from * n..to * n], v, part, to - from, n, m);
        }
    };
    helper.run(&job)
}

/// The output of [`gemm_shared`], which its threads write disjoint rows of.
struct SharedRows(*mut f32);

// SAFETY: the threads of `gemm_shared` write through the pointer only rows the shared
// counter gave them, each to one thread.
unsafe impl Sync for SharedRows {}

impl SharedRows {
    /// `len` values from `at`.
    ///
    /// # Safety
    /// `at + len` is within the buffer, and no other live reference covers those values.
    #[allow(clippy::mut_from_ref)]
    unsafe fn rows(&self, at: usize, len: usize) -> &mut [f32] {
        // SAFETY: the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(at), len) }
    }
}

/// out (rows × m) = w (rows × n) · v (n × m); rows a multiple of 4, m padded for `kernel`.
fn gemm(kernel: Kernel, w: &[f32], v: &[f32], out: &mut [f32], rows: usize, n: usize, m: usize) {
    assert!(
        w.len() >= rows * n && v.len() >= n * m && out.len() >= rows * m && rows.is_multiple_of(4)
    );
    match kernel {
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => {
            assert!(m.is_multiple_of(16));
            // SAFETY: `Kernel::detect` chose this kernel only on a CPU with AVX-512F; the
            // slice lengths were checked above, and the kernel reads and writes within
            // rows × n, n × m and rows × m.
            unsafe { gemm_avx512(w, v, out, rows, n, m) }
        }
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => {
            assert!(m.is_multiple_of(8));
            // SAFETY: chosen only on a CPU with AVX2 and FMA; the slice lengths were
            // checked above, and the kernel reads and writes within them.
            unsafe { gemm_avx2_fma(w, v, out, rows, n, m) }
        }
        _ => gemm_kernel::<false>(w, v, out, rows, n, m),
    }
}

/// 4 rows × 32 columns (8 zmm accumulators), then a 16-column tail.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gemm_avx512(w: &[f32], v: &[f32], out: &mut [f32], rows: usize, n: usize, m: usize) {
    use std::arch::x86_64::*;
    let (wp, vp, op) = (w.as_ptr(), v.as_ptr(), out.as_mut_ptr());
    for rb in (0..rows).step_by(4) {
        let mut cb = 0;
        while cb + 32 <= m {
            // SAFETY: (the whole block) rb + 3 < rows, c < n and cb + 32 <= m keep every
            // pointer inside the slices whose lengths `gemm` checked.
            unsafe {
                let mut acc = [_mm512_setzero_ps(); 8];
                for c in 0..n {
                    let v0 = _mm512_loadu_ps(vp.add(c * m + cb));
                    let v1 = _mm512_loadu_ps(vp.add(c * m + cb + 16));
                    for r in 0..4 {
                        let wv = _mm512_set1_ps(*wp.add((rb + r) * n + c));
                        acc[2 * r] = _mm512_fmadd_ps(wv, v0, acc[2 * r]);
                        acc[2 * r + 1] = _mm512_fmadd_ps(wv, v1, acc[2 * r + 1]);
                    }
                }
                for r in 0..4 {
                    _mm512_storeu_ps(op.add((rb + r) * m + cb), acc[2 * r]);
                    _mm512_storeu_ps(op.add((rb + r) * m + cb + 16), acc[2 * r + 1]);
                }
            }
            cb += 32;
        }
        while cb + 16 <= m {
            // SAFETY: as above, with cb + 16 <= m.
            unsafe {
                let mut acc = [_mm512_setzero_ps(); 4];
                for c in 0..n {
                    let v0 = _mm512_loadu_ps(vp.add(c * m + cb));
                    for (r, a) in acc.iter_mut().enumerate() {
                        let wv = _mm512_set1_ps(*wp.add((rb + r) * n + c));
                        *a = _mm512_fmadd_ps(wv, v0, *a);
                    }
                }
                for (r, a) in acc.iter().enumerate() {
                    _mm512_storeu_ps(op.add((rb + r) * m + cb), *a);
                }
            }
            cb += 16;
        }
    }
}

/// The AVX2 product, tile by tile: `R` rows × `8·C` columns of accumulators in ymm
/// registers ([`avx2_tile`]), then narrower tiles for the columns and rows left over.
/// Each output is the same chain of fused multiply-adds over `c` as
/// `gemm_kernel::<true>`'s, so the two agree bit for bit (tested).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gemm_avx2_fma(w: &[f32], v: &[f32], out: &mut [f32], rows: usize, n: usize, m: usize) {
    let tile_rows = AVX2_TILE.0;
    let full = rows - rows % tile_rows;
    for rb in (0..full).step_by(tile_rows) {
        avx2_row_block::<{ AVX2_TILE.0 }>(w, v, out, rb, n, m);
    }
    // rows is a multiple of 4 (`gemm` checked), so what is left of 6-row tiles is 0, 2
    // or 4 rows.
    for rb in (full..rows).step_by(2) {
        avx2_row_block::<2>(w, v, out, rb, n, m);
    }
}

/// Rows × ymm columns of the AVX2 tile: 6 × 16, twelve accumulators, two registers for
/// the row of `v` and one for the broadcast weight, 15 of the 16 ymm registers. The
/// 4 × 24 block of the portable loops needs all 16, and the compiler kept one
/// accumulator on the stack — a store and a load on every step of its chain, 1.7 ×
/// slower (criterion's `homing_fast_20x72x72` on an AMD EPYC without AVX-512, 508 →
/// 301 µs); 4 × 16 and 4 × 24 with intrinsics measured 321 and 414 µs.
#[cfg(target_arch = "x86_64")]
const AVX2_TILE: (usize, usize) = (6, 2);

/// Rows `rb..rb + R` of the product, across all `m` columns (a multiple of 8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn avx2_row_block<const R: usize>(
    w: &[f32],
    v: &[f32],
    out: &mut [f32],
    rb: usize,
    n: usize,
    m: usize,
) {
    let mut cb = 0;
    while cb + 8 * AVX2_TILE.1 <= m {
        avx2_tile::<R, { AVX2_TILE.1 }>(w, v, out, rb, cb, n, m);
        cb += 8 * AVX2_TILE.1;
    }
    while cb + 8 <= m {
        avx2_tile::<R, 1>(w, v, out, rb, cb, n, m);
        cb += 8;
    }
}

/// One tile: rows `rb..rb + R`, columns `cb..cb + 8·C`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn avx2_tile<const R: usize, const C: usize>(
    w: &[f32],
    v: &[f32],
    out: &mut [f32],
    rb: usize,
    cb: usize,
    n: usize,
    m: usize,
) {
    use std::arch::x86_64::*;
    assert!((rb + R) * n <= w.len() && n * m <= v.len() && (rb + R) * m <= out.len());
    assert!(cb + 8 * C <= m);
    let (wp, vp, op) = (w.as_ptr(), v.as_ptr(), out.as_mut_ptr());
    // SAFETY: the asserts above keep rows rb..rb + R of w and out, rows 0..n of v, and
    // columns cb..cb + 8·C (≤ m) inside the slices.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); C]; R];
        for c in 0..n {
            let mut vr = [_mm256_setzero_ps(); C];
            for (j, x) in vr.iter_mut().enumerate() {
                *x = _mm256_loadu_ps(vp.add(c * m + cb + 8 * j));
            }
            for (r, a) in acc.iter_mut().enumerate() {
                let wv = _mm256_broadcast_ss(&*wp.add((rb + r) * n + c));
                for (x, &y) in a.iter_mut().zip(&vr) {
                    *x = _mm256_fmadd_ps(wv, y, *x);
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            for (j, x) in a.iter().enumerate() {
                _mm256_storeu_ps(op.add((rb + r) * m + cb + 8 * j), *x);
            }
        }
    }
}

/// Register-blocked 4 × 24 kernel, the portable one (`FMA` = false); with `FMA` it is
/// the arithmetic [`gemm_avx2_fma`] must reproduce, kept as its test's reference.
#[inline(always)]
fn gemm_kernel<const FMA: bool>(
    w: &[f32],
    v: &[f32],
    out: &mut [f32],
    rows: usize,
    n: usize,
    m: usize,
) {
    for rb in (0..rows).step_by(4) {
        let w0 = &w[rb * n..(rb + 1) * n];
        let w1 = &w[(rb + 1) * n..(rb + 2) * n];
        let w2 = &w[(rb + 2) * n..(rb + 3) * n];
        let w3 = &w[(rb + 3) * n..(rb + 4) * n];
        for cb in (0..m).step_by(BLOCK) {
            let mut acc = [[0.0f32; BLOCK]; 4];
            for c in 0..n {
                let Ok(vr) = <&[f32; BLOCK]>::try_from(&v[c * m + cb..c * m + cb + BLOCK]) else {
                    return;
                };
                let ws = [w0[c], w1[c], w2[c], w3[c]];
                for (a, &wv) in acc.iter_mut().zip(&ws) {
                    for l in 0..BLOCK {
                        a[l] = if FMA {
                            wv.mul_add(vr[l], a[l])
                        } else {
                            wv * vr[l] + a[l]
                        };
                    }
                }
            }
            for (r, a) in acc.iter().enumerate() {
                out[(rb + r) * m + cb..(rb + r) * m + cb + BLOCK].copy_from_slice(a);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The AVX tile transpose moves the values the portable one does.
    #[test]
    fn the_avx_tile_transpose_is_the_portable_one() {
        let src: [[f32; 8]; 8] =
            std::array::from_fn(|m| std::array::from_fn(|i| (m * 8 + i) as f32));
        let t = transpose8(&src);
        assert_eq!(t[2][5], src[5][2]);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            assert_eq!(unsafe { transpose8_avx(&src) }, t);
        }
    }

    fn random_view(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        // Smooth-ish random panorama.
        let raw: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        (0..n)
            .map(|j| (raw[j] + raw[(j + 1) % n] + raw[(j + n - 1) % n]) / 3.0)
            .collect()
    }

    /// The warped table as the direct loop computes it: row by row, sample by sample.
    fn warped_table_directly(snapshot: &[f32], t: &WarpTables) -> Vec<f32> {
        let n = t.n;
        let mut w = vec![0.0f32; t.padded_rows * n];
        for r in 0..t.grid.rho.len() {
            for i in 0..t.grid.alphas_at(r) {
                let row = &mut w[(t.row_of_rho[r] + i) * n..(t.row_of_rho[r] + i + 1) * n];
                let shift = i * t.a_step;
                for jr in 0..n {
                    let s = snapshot[(jr + shift) % n];
                    let e = (t.base[r * n + jr] + shift) % n;
                    let f = t.frac[r * n + jr];
                    row[e] += s * (1.0 - f);
                    row[(e + 1) % n] += s * f;
                }
            }
        }
        w
    }

    #[test]
    fn the_column_wise_table_is_the_direct_loops_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (n, alphas) in [(72, 72), (72, 36), (36, 12)] {
            let grid = HomingGrid {
                alphas,
                psis: n,
                ..HomingGrid::for_ring(n)
            };
            for model in [WarpModel::Exact, WarpModel::Approx] {
                let t = WarpTables::new(&grid, model, n).expect("tables");
                let s: Vec<f32> = (0..n).map(|_| rng.random::<f32>()).collect();
                let (got, want) = (warped_table(&s, &t), warped_table_directly(&s, &t));
                let same = |got: &[f32]| {
                    got.len() == want.len()
                        && got
                            .iter()
                            .zip(&want)
                            .all(|(a, b)| a.to_bits() == b.to_bits())
                };
                assert!(same(&got), "n {n}, {alphas} α, {model:?}");
                // Refilled over a table of garbage (every entry is written, none is left
                // from before), by this CPU's path and by the portable loops.
                let mut stale = vec![f32::NAN; want.len()];
                warped_table_into(&s, &t, &mut stale);
                assert!(same(&stale), "refilled: n {n}, {alphas} α, {model:?}");
                let mut portable = vec![f32::NAN; want.len()];
                warped_table_kernel::<false>(&s, &t, &mut portable);
                assert!(same(&portable), "portable: n {n}, {alphas} α, {model:?}");
            }
        }
    }

    #[test]
    fn prepared_in_place_with_kept_buffers_searches_as_prepared_afresh() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 72;
        let tables = default_tables(n);
        let first = random_view(&mut rng, n);
        let mut reused = PreparedSnapshot::with_tables(&first, &tables).expect("prepare");
        let mut scratch = SearchScratch::default();
        for _ in 0..3 {
            let s = random_view(&mut rng, n);
            reused.prepare(&s).expect("prepare in place");
            let fresh = PreparedSnapshot::with_tables(&s, &tables).expect("prepare");
            assert!(
                reused
                    .w
                    .iter()
                    .zip(&fresh.w)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
            );
            assert_eq!(reused.snapshot_sq.to_bits(), fresh.snapshot_sq.to_bits());
            for _ in 0..2 {
                let c = random_view(&mut rng, n);
                let want = fresh.search(&c).expect("search");
                assert_eq!(reused.search_with(&c, &mut scratch).expect("search"), want);
            }
        }
        // A bad snapshot leaves the prepared one as it was.
        let before = reused.snapshot().to_vec();
        assert!(reused.prepare(&vec![f32::NAN; n]).is_err());
        assert!(reused.prepare(&vec![0.5; n - 1]).is_err());
        assert_eq!(reused.snapshot(), &before[..]);
    }

    #[test]
    fn a_kept_warp_search_finds_what_a_fresh_snapshot_finds() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let n = 72;
        let grid = HomingGrid::with_rho(n, 41, 0.9);
        let mut kept = WarpSearch::new(&grid, WarpModel::Exact, n).expect("tables");
        for _ in 0..4 {
            let (s, c) = (random_view(&mut rng, n), random_view(&mut rng, n));
            let fresh = PreparedSnapshot::new(&s, &grid, WarpModel::Exact).expect("prepare");
            assert_eq!(kept.search(&s, &c), fresh.search(&c));
        }
        // A view of the wrong length is refused, and the next search is as fresh.
        assert!(kept.search(&vec![0.5; n - 1], &vec![0.5; n]).is_err());
        let (s, c) = (random_view(&mut rng, n), random_view(&mut rng, n));
        let fresh = PreparedSnapshot::new(&s, &grid, WarpModel::Exact).expect("prepare");
        assert_eq!(kept.search(&s, &c), fresh.search(&c));
    }

    /// Snapshots searched to again, in and out of the kept ones, in an order that
    /// hits, misses and replaces: every answer is a fresh snapshot's.
    #[test]
    fn snapshots_kept_prepared_search_as_prepared_afresh() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let n = 72;
        let grid = HomingGrid::for_ring(n);
        let mut kept = WarpSearch::new(&grid, WarpModel::Exact, n).expect("tables");
        let snapshots: Vec<Vec<f32>> = (0..KEPT_SNAPSHOTS + 2)
            .map(|_| random_view(&mut rng, n))
            .collect();
        let order = [0, 1, 0, 2, 3, 4, 0, 5, 1, 1, 5, 2, 0];
        for (k, &i) in order.iter().enumerate() {
            let c = random_view(&mut rng, n);
            let fresh = PreparedSnapshot::new(&snapshots[i], &grid, WarpModel::Exact)
                .expect("prepare")
                .search(&c);
            assert_eq!(
                kept.search(&snapshots[i], &c),
                fresh,
                "search {k}, snapshot {i}"
            );
            assert!(kept.prepared.len() <= KEPT_SNAPSHOTS);
            assert!(same_bits(kept.prepared[0].snapshot(), &snapshots[i]));
        }
        // A refused snapshot leaves no table half made behind it.
        assert!(kept.search(&vec![0.5; n - 1], &vec![0.5; n]).is_err());
        for &i in &[3, 0, 4] {
            let c = random_view(&mut rng, n);
            let fresh = PreparedSnapshot::new(&snapshots[i], &grid, WarpModel::Exact)
                .expect("prepare")
                .search(&c);
            assert_eq!(kept.search(&snapshots[i], &c), fresh);
        }
    }

    #[test]
    fn fast_and_reference_agree_on_random_views() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (n, model) in [
            (72, WarpModel::Exact),
            (36, WarpModel::Approx),
            (48, WarpModel::Exact),
        ] {
            let grid = HomingGrid::for_ring(n);
            for _ in 0..4 {
                let s = random_view(&mut rng, n);
                let c = random_view(&mut rng, n);
                let want = reference(&s, &c, &grid, model).expect("reference");
                let got = PreparedSnapshot::new(&s, &grid, model)
                    .expect("prepare")
                    .search(&c)
                    .expect("search");
                assert_eq!(got, want, "n = {n}, {model:?}");
            }
        }
    }

    #[test]
    fn a_warped_view_is_found_at_its_warp() {
        // Build the current view by warping a snapshot with a known (ρ, α, ψ) — on the
        // grid — and check that the search finds it.
        let n = 72;
        let grid = HomingGrid::for_ring(n);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // A band-limited panorama (up to 6 cycles round), which 72 samples represent.
        let waves: Vec<(f64, f64)> = (1..=6)
            .map(|_| (rng.random_range(0.2..1.0), rng.random_range(0.0..TAU)))
            .collect();
        let at = |bearing: f64| -> f32 {
            waves
                .iter()
                .enumerate()
                .map(|(f, (a, ph))| a * ((f + 1) as f64 * bearing + ph).cos())
                .sum::<f64>() as f32
        };
        let (rho, alpha, psi) = (0.3, TAU * 20.0 / 72.0, TAU * 7.0 / 72.0);
        let snapshot: Vec<f32> = (0..n).map(|j| at(TAU * j as f64 / n as f64)).collect();
        // A point at snapshot bearing θ appears at θ + δ − ψ: invert numerically by
        // sampling the world at the bearing that lands on each current sample.
        let current: Vec<f32> = (0..n)
            .map(|j| {
                let target = TAU * j as f64 / n as f64;
                let mut theta = target + psi;
                for _ in 0..50 {
                    theta = target + psi - WarpModel::Exact.delta(theta - alpha, rho);
                }
                at(theta)
            })
            .collect();
        let est = PreparedSnapshot::new(&snapshot, &grid, WarpModel::Exact)
            .expect("prepare")
            .search(&current)
            .expect("search");
        assert_eq!(
            (est.rho_index, est.alpha_index, est.psi_index),
            (6, 20, 7),
            "{est:?}"
        );
        let beta = est.home_direction_rad();
        assert!((beta - wrap_pi(alpha - psi + PI)).abs() < 1e-9);
    }

    /// The default grid's exact-model tables for rings of `n` samples.
    fn default_tables(n: usize) -> std::sync::Arc<WarpTables> {
        let grid = HomingGrid::for_ring(n);
        std::sync::Arc::new(WarpTables::new(&grid, WarpModel::Exact, n).expect("tables"))
    }

    /// Every kernel this CPU can run.
    fn kernels_here() -> Vec<Kernel> {
        let mut kernels = vec![Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                kernels.push(Kernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                kernels.push(Kernel::Avx512);
            }
        }
        kernels
    }

    #[test]
    fn every_kernel_this_cpu_has_computes_the_same_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (rows, n) = (12, 72);
        let w: Vec<f32> = (0..rows * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let kernels = kernels_here();
        for &k in &kernels {
            {
                let m = k.pad(72);
                let v: Vec<f32> = (0..n * m)
                    .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
                    .collect();
                let mut out = vec![0.0f32; rows * m];
                gemm(k, &w, &v, &mut out, rows, n, m);
                // Against the product written out, every column including the padding.
                for r in 0..rows {
                    for c in 0..m {
                        let want: f32 = (0..n).map(|i| w[r * n + i] * v[i * m + c]).sum();
                        assert!((out[r * m + c] - want).abs() < 1e-3, "{k:?} at ({r}, {c})");
                    }
                }
            }
        }
        assert!(!kernels.is_empty());
    }

    /// The product shared with a helper thread is the one thread's to the bit, whatever
    /// rows each thread took, for every kernel this CPU has and for row counts that are
    /// and are not a multiple of [`SHARED_ROWS`]; and over many products the helper
    /// takes part (else the comparison would test nothing).
    #[test]
    fn the_shared_product_is_the_one_threads_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let helper = vg_helper::Helper::spawn("test-search-helper").expect("a thread");
        let n = 72;
        let kernels = kernels_here();
        let mut helped = 0;
        for &k in &kernels {
            let m = k.pad(72);
            for rows in [4, 44, 48, 52, 100, 1444] {
                let w: Vec<f32> = (0..rows * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let v: Vec<f32> = (0..n * m).map(|_| rng.random_range(-1.0..1.0)).collect();
                let mut alone = vec![0.0f32; rows * m];
                gemm(k, &w, &v, &mut alone, rows, n, m);
                for _ in 0..40 {
                    let mut shared = vec![f32::NAN; rows * m];
                    let cpu = gemm_shared(Some(&helper), k, &w, &v, &mut shared, rows, n, m);
                    helped += usize::from(cpu > 0);
                    assert!(
                        alone
                            .iter()
                            .zip(&shared)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "{k:?}, {rows} rows"
                    );
                }
            }
        }
        assert!(helped > 0, "the helper never took part");
    }

    /// A search in a shared scratch finds what one in a plain scratch finds.
    #[test]
    fn a_shared_search_finds_what_a_plain_one_finds() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let n = 72;
        let tables = default_tables(n);
        let (mut plain, mut shared) = (
            SearchScratch::default(),
            SearchScratch::shared().expect("VG_SEARCH_THREADS unset or valid"),
        );
        for _ in 0..20 {
            let s = random_view(&mut rng, n);
            let p = PreparedSnapshot::with_tables(&s, &tables).expect("prepare");
            let c = random_view(&mut rng, n);
            assert_eq!(
                p.search_with(&c, &mut shared).expect("search"),
                p.search_with(&c, &mut plain).expect("search")
            );
        }
    }

    /// The AVX2 kernel's intrinsics compute what the portable loops with fused
    /// multiply-adds compute, to the bit, so a CPU's kernel changes no graph.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_kernel_is_the_fused_portable_loops_bit_for_bit() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (rows, n) = (16, 72);
        let m = Kernel::Avx2.pad(72);
        let w: Vec<f32> = (0..rows * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let v: Vec<f32> = (0..n * m).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut fast = vec![f32::NAN; rows * m];
        let mut plain = vec![f32::NAN; rows * m];
        gemm(Kernel::Avx2, &w, &v, &mut fast, rows, n, m);
        gemm_kernel::<true>(&w, &v, &mut plain, rows, n, m);
        let differ = fast
            .iter()
            .zip(&plain)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        assert_eq!(differ, 0, "{differ} of {} outputs differ", fast.len());
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let grid = HomingGrid::for_ring(72);
        let v = vec![0.1f32; 72];
        assert!(matches!(
            reference(&v, &v[..36], &grid, WarpModel::Exact),
            Err(HomingError::View(_))
        ));
        let mut nan = v.clone();
        nan[0] = f32::NAN;
        assert!(PreparedSnapshot::new(&nan, &grid, WarpModel::Exact).is_err());
        let empty = HomingGrid {
            rho: vec![],
            ..grid.clone()
        };
        assert_eq!(
            reference(&v, &v, &empty, WarpModel::Exact),
            Err(HomingError::EmptyGrid)
        );
        let odd = HomingGrid {
            alphas: 7,
            ..grid.clone()
        };
        assert!(matches!(
            PreparedSnapshot::new(&v, &odd, WarpModel::Exact),
            Err(HomingError::Grid(_))
        ));
        let far = HomingGrid {
            rho: vec![0.0, 1.5],
            ..grid
        };
        assert!(matches!(
            reference(&v, &v, &far, WarpModel::Exact),
            Err(HomingError::Grid(_))
        ));
    }
}
