//! `vg bench homing`: the fast exhaustive homing search against the plain reference, on
//! the same inputs, in one run; `vg bench place`: place recognition's pruned search
//! against computing every distance.

use crate::stats::median;
use std::f64::consts::TAU;
use std::time::Instant;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use vg_sim::{Pose, World};
use vg_vision::homing::{
    HomingGrid, PreparedSnapshot, SearchScratch, WarpModel, WarpTables, reference,
};
use vg_vision::view::{ViewIndex, aligned_distance};

use crate::views::{ViewMaker, ViewSource};

/// The result (docs/json.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HomingBench {
    /// Ring samples N.
    pub ring: usize,
    /// The grid, ρ × α × ψ.
    pub grid: String,
    /// Median time of one reference search, µs.
    pub naive_us: f64,
    /// Median time of one fast search, µs.
    pub fast_us: f64,
    /// naive_us / fast_us.
    pub speedup: f64,
    /// Whether both returned the same (ρ, α, ψ) cell on every input.
    pub same_result: bool,
    /// Inputs (snapshot, current view pairs) timed.
    pub inputs: usize,
    /// Median time to prepare a snapshot from nothing (its warp geometry and its
    /// warped table), µs.
    pub prepare_us: f64,
    /// Median time to prepare a new goal on the grid's warp geometry computed before
    /// (what `vg-homing` paid on a goal change before it kept its buffers), µs.
    pub goal_us: f64,
    /// Median time of preparing a new snapshot in the buffers of the last (what
    /// `vg-homing` pays on a goal change), µs.
    pub goal_in_place_us: f64,
    /// Median time of one fast search in buffers kept from search to search (what
    /// `vg-homing` pays per frame), µs; `fast_us` allocates them each time. The two
    /// are timed alternately.
    pub fast_kept_us: f64,
    /// Median time of the same kept search with its product shared by a helper thread
    /// (`SearchScratch::shared`, what `vg-homing` and the graph's learned classifier run
    /// in lockstep), µs, timed alternately with `fast_kept_us`.
    pub fast_shared_us: f64,
    /// Threads of that search: 2, or 1 where `VG_SEARCH_THREADS=1` or the machine has
    /// one CPU.
    pub shared_threads: usize,
}

/// Random free poses of `world` (3 cm from walls and obstacles), any heading.
fn free_poses(world: &World, seed: u64) -> impl FnMut() -> Pose + '_ {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move || loop {
        let p = Pose::new(
            rng.random_range(0.0..world.width_m),
            rng.random_range(0.0..world.depth_m),
            rng.random_range(0.0..TAU),
        );
        if world.is_free(p.position(), 0.03) {
            return p;
        }
    }
}

/// Times both searches on `inputs` random pairs of views of `world`.
pub fn homing(world: &World, inputs: usize, fast_repeats: usize, seed: u64) -> Result<HomingBench> {
    let source = ViewSource::default();
    let mut maker = ViewMaker::new(world.clone(), &source, seed)?;
    let mut free = free_poses(world, seed);
    let grid = HomingGrid::for_ring(source.samples);
    let (mut naive, mut fast, mut prep, mut goal) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut in_place, mut kept) = (Vec::new(), Vec::new());
    let mut scratch = SearchScratch::default();
    let mut shared_scratch = SearchScratch::shared()?;
    let mut shared = Vec::new();
    let mut reused: Option<PreparedSnapshot> = None;
    let tables = std::sync::Arc::new(WarpTables::new(&grid, WarpModel::Exact, source.samples)?);
    let mut same = true;
    for _ in 0..inputs.max(1) {
        let (a, b) = (free(), free());
        let snapshot = maker.view(&a)?;
        let current = maker.view(&b)?;
        let t = Instant::now();
        let want = reference(&snapshot, &current, &grid, WarpModel::Exact)?;
        naive.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let prepared = PreparedSnapshot::new(&snapshot, &grid, WarpModel::Exact)?;
        prep.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let on_tables = PreparedSnapshot::with_tables(&snapshot, &tables)?;
        goal.push(t.elapsed().as_secs_f64() * 1e6);
        same &= on_tables.search(&current)? == prepared.search(&current)?;
        if let Some(r) = &mut reused {
            let t = Instant::now();
            r.prepare(&snapshot)?;
            in_place.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let r = reused.get_or_insert(on_tables);
        for _ in 0..fast_repeats.max(1) {
            let t = Instant::now();
            let got = prepared.search(&current)?;
            fast.push(t.elapsed().as_secs_f64() * 1e6);
            let t = Instant::now();
            let again = r.search_with(&current, &mut scratch)?;
            kept.push(t.elapsed().as_secs_f64() * 1e6);
            let t = Instant::now();
            let two = r.search_with(&current, &mut shared_scratch)?;
            shared.push(t.elapsed().as_secs_f64() * 1e6);
            same &= (got.rho_index, got.alpha_index, got.psi_index)
                == (want.rho_index, want.alpha_index, want.psi_index)
                && again == got
                && two == got;
        }
    }
    let (naive_us, fast_us) = (median(&naive), median(&fast));
    Ok(HomingBench {
        ring: source.samples,
        grid: format!("{}x{}x{}", grid.rho.len(), grid.alphas, grid.psis),
        naive_us,
        fast_us,
        speedup: naive_us / fast_us,
        same_result: same,
        inputs: inputs.max(1),
        prepare_us: median(&prep),
        goal_us: median(&goal),
        goal_in_place_us: median(&in_place),
        fast_kept_us: median(&kept),
        fast_shared_us: median(&shared),
        shared_threads: shared_scratch.threads(),
    })
}

/// `vg bench place`: place recognition's search — the `k` nearest of `nodes` stored
/// views by the rotation-aligned distance — pruned by the spectral lower bound
/// ([`ViewIndex::nearest_k`]) against computing every distance, same queries, one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlaceBench {
    /// Ring samples N.
    pub ring: usize,
    /// Stored views (nodes).
    pub nodes: usize,
    /// Neighbours asked for.
    pub k: usize,
    /// Queries timed.
    pub queries: usize,
    /// Median time of one pruned search, µs.
    pub pruned_us: f64,
    /// Median time of one search computing every aligned distance, µs.
    pub brute_us: f64,
    /// brute_us / pruned_us.
    pub speedup: f64,
    /// Whether both found the same `k` views, in the same order, on every query.
    pub same_result: bool,
}

/// Stores the views at `nodes` random free poses of `world` and times the `k` nearest
/// of each of `queries` views at other random poses, both ways.
pub fn place(
    world: &World,
    nodes: usize,
    queries: usize,
    k: usize,
    seed: u64,
) -> Result<PlaceBench> {
    let source = ViewSource::default();
    let mut maker = ViewMaker::new(world.clone(), &source, seed)?;
    let mut free = free_poses(world, seed);
    let (nodes, queries, k) = (nodes.max(1), queries.max(1), k.max(1));
    let mut index = ViewIndex::new();
    for _ in 0..nodes {
        index.push(&maker.view(&free())?)?;
    }
    let (mut pruned, mut brute) = (Vec::new(), Vec::new());
    let mut same = true;
    for _ in 0..queries {
        let q = maker.view(&free())?;
        let t = Instant::now();
        let got = index.nearest_k(&q, k)?;
        pruned.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let mut all = Vec::with_capacity(nodes);
        for i in 0..index.len() {
            let v = index.view(i).unwrap_or_default();
            let (d, _) = aligned_distance(&q, v)?;
            all.push((d, i));
        }
        all.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        brute.push(t.elapsed().as_secs_f64() * 1e6);
        same &= got.iter().map(|m| m.index).eq(all.iter().map(|a| a.1));
    }
    let (pruned_us, brute_us) = (median(&pruned), median(&brute));
    Ok(PlaceBench {
        ring: source.samples,
        nodes,
        k,
        queries,
        pruned_us,
        brute_us,
        speedup: brute_us / pruned_us,
        same_result: same,
    })
}
