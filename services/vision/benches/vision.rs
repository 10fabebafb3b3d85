//! Vision hot paths: one view against 1000 nodes, the fast homing search (and, for
//! scale, one reference search), and unwarping one camera frame.
//!
//! `cargo bench -p vg-vision --bench vision`. Targets: 1000 nodes at N = 72 in ≤ 100 µs;
//! the fast homing search under 350 µs and ≥ 20× faster than the reference
//! (`vg bench homing` measures that ratio in one run).

use std::f64::consts::TAU;
use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_sim::{Pose, SimConfig, Simulation, World};
use vg_vision::homing::{HomingGrid, PreparedSnapshot, WarpModel, reference};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};
use vg_vision::view::{ViewIndex, contrast_stretch};

fn sim() -> Simulation {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../worlds/triangles.toml");
    let world = World::load(&path).unwrap_or_else(|e| panic!("{e}"));
    Simulation::new(world, SimConfig::default(), 1).unwrap_or_else(|e| panic!("{e}"))
}

fn random_free_pose(sim: &Simulation, rng: &mut ChaCha8Rng) -> Pose {
    loop {
        let p = Pose::new(
            rng.random_range(0.0..1.0),
            rng.random_range(0.0..1.0),
            rng.random_range(0.0..TAU),
        );
        if sim.world().is_free(p.position(), 0.03) {
            return p;
        }
    }
}

fn ring(sim: &mut Simulation, p: &Pose) -> Vec<f32> {
    let mut r = sim.ideal_ring_at(p);
    contrast_stretch(&mut r);
    r
}

fn bench(c: &mut Criterion) {
    let mut sim = sim();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut index = ViewIndex::new();
    for _ in 0..1000 {
        let p = random_free_pose(&sim, &mut rng);
        index
            .push(&ring(&mut sim, &p))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    let queries: Vec<Vec<f32>> = (0..32)
        .map(|_| {
            let p = random_free_pose(&sim, &mut rng);
            ring(&mut sim, &p)
        })
        .collect();
    let mut k = 0;
    // The classifier's threshold region: a radius that keeps a handful of nodes.
    c.bench_function("view_vs_1000_nodes_within", |b| {
        b.iter(|| {
            k = (k + 1) % queries.len();
            black_box(index.within(&queries[k], 1.5).unwrap_or_default());
        })
    });
    c.bench_function("view_vs_1000_nodes_nearest", |b| {
        b.iter(|| {
            k = (k + 1) % queries.len();
            black_box(index.nearest(&queries[k]).ok());
        })
    });

    let grid = HomingGrid::for_ring(72);
    let home = Pose::new(0.5, 0.5, 0.0);
    let snapshot = ring(&mut sim, &home);
    let prepared =
        PreparedSnapshot::new(&snapshot, &grid, WarpModel::Exact).unwrap_or_else(|e| panic!("{e}"));
    c.bench_function("homing_fast_20x72x72", |b| {
        b.iter(|| {
            k = (k + 1) % queries.len();
            black_box(prepared.search(&queries[k]).ok());
        })
    });
    c.bench_function("homing_prepare_snapshot", |b| {
        b.iter(|| black_box(PreparedSnapshot::new(&snapshot, &grid, WarpModel::Exact).ok()))
    });
    // A new goal on the grid's geometry, in the buffers of the last (what `vg-homing`
    // pays on a goal change).
    let mut in_place = prepared.clone();
    c.bench_function("homing_goal_in_place", |b| {
        b.iter(|| black_box(in_place.prepare(&snapshot).ok()))
    });
    let mut group = c.benchmark_group("slow");
    group.sample_size(10);
    group.bench_function("homing_reference_20x72x72", |b| {
        b.iter(|| black_box(reference(&snapshot, &queries[0], &grid, WarpModel::Exact).ok()))
    });
    group.finish();

    let cam = sim.camera().config().clone();
    let mut unwarp = Unwarper::new(
        &cam.mirror,
        cam.width_px,
        cam.height_px,
        UnwarpConfig::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut image = vec![0u8; sim.camera().image_len()];
    sim.render_camera_at(&home, &mut image)
        .unwrap_or_else(|e| panic!("{e}"));
    c.bench_function("unwarp_256x256_to_72", |b| {
        b.iter(|| black_box(unwarp.step(&image, cam.width_px, cam.height_px).ok()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
