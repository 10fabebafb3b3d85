//! Camera-image and ideal-ring render times on the default world.
//!
//! `cargo bench -p vg-sim --bench render`. The 256×256 camera image must stay well under
//! 1 ms: the lockstep loop is to run at ≥ 1000 frames/s. `camera_image_256x256` renders on
//! the threads the machine gives it (two where it has two CPUs), `…_one_thread` on one.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use vg_sim::{CameraConfig, Pose, SimConfig, Simulation, World};

fn world() -> World {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../worlds/triangles.toml");
    match World::load(&path) {
        Ok(w) => w,
        Err(e) => panic!("bench world: {e}"),
    }
}

/// Renders the camera image at each of `poses` in turn, as `name`.
fn bench_camera(c: &mut Criterion, name: &str, sim: &mut Simulation, poses: &[Pose]) {
    let mut image = vec![0u8; sim.camera().image_len()];
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            if let Err(e) = sim.render_camera_at(&poses[k], &mut image) {
                panic!("{e}");
            }
            black_box(&image);
        })
    });
}

fn bench(c: &mut Criterion) {
    let mut sim = match Simulation::new(world(), SimConfig::default(), 1) {
        Ok(s) => s,
        Err(e) => panic!("bench sim: {e}"),
    };
    let poses: Vec<Pose> = (0..16)
        .map(|k| {
            let a = k as f64 * 0.39;
            Pose::new(0.5 + 0.3 * a.cos(), 0.5 + 0.3 * a.sin(), a * 1.7)
        })
        .filter(|p| sim.world().is_free(p.position(), 0.03))
        .collect();
    bench_camera(c, "camera_image_256x256", &mut sim, &poses);
    // The same frames on the calling thread alone (`VG_RENDER_THREADS=1`).
    sim.set_render_threads(1);
    bench_camera(c, "camera_image_256x256_one_thread", &mut sim, &poses);
    let mut k = 0;
    c.bench_function("ideal_ring_72", |b| {
        b.iter(|| {
            k = (k + 1) % poses.len();
            black_box(sim.ideal_ring_at(&poses[k]));
        })
    });
    let mut noisy = match Simulation::new(
        world(),
        SimConfig {
            camera: CameraConfig {
                noise_sigma: 4.0,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        },
        1,
    ) {
        Ok(s) => s,
        Err(e) => panic!("bench sim: {e}"),
    };
    bench_camera(c, "camera_image_256x256_noisy", &mut noisy, &poses);
}

/// The share of the camera render spent casting its 1024 azimuth columns.
fn columns_only(c: &mut Criterion) {
    let sim = match Simulation::new(world(), SimConfig::default(), 1) {
        Ok(s) => s,
        Err(e) => panic!("bench sim: {e}"),
    };
    let mut col = vg_sim::raycast::Column::default();
    c.bench_function("columns_1024", |b| {
        b.iter(|| {
            for j in 0..1024 {
                sim.caster().column_into(
                    nalgebra::Point2::new(0.5, 0.5),
                    j as f64 * 0.0061,
                    0.07,
                    &mut col,
                );
                black_box(&col);
            }
        })
    });
}

criterion_group!(benches, bench, columns_only);
criterion_main!(benches);
