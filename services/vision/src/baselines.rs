//! The baselines warping is measured against, on the same views: the average landmark
//! vector (ALV) and the matched-filter descent in image distances (DID).
//!
//! Both need the current view turned into the snapshot's orientation first; neither has
//! a compass of its own, so both use the visual compass: the rotation that best aligns
//! the two views ([`crate::view::aligned_distance`]). Directions are in the robot's
//! frame, counter-clockwise from the heading, like warping's.

use std::f64::consts::TAU;

use crate::view::{ViewError, aligned_distance, rotate};

/// The rotation (in samples) that best aligns `current` with `snapshot`, and `current`
/// turned by it into the snapshot's frame.
fn compass(snapshot: &[f32], current: &[f32]) -> Result<(usize, Vec<f32>), ViewError> {
    // aligned_distance(snapshot, current) finds s with snapshot ≈ rotate(current, s).
    let (_, s) = aligned_distance(snapshot, current)?;
    Ok((s, rotate(current, s as isize)))
}

/// Turns a direction in the snapshot's frame into the robot's frame, given the compass
/// shift `s` (snapshot ≈ rotate(current, s): bearing θ in the snapshot's frame is bearing
/// θ + s·Δ in the robot's).
fn to_robot_frame(angle_snapshot: f64, shift: usize, n: usize) -> f64 {
    crate::wrap_pi(angle_snapshot + TAU * shift as f64 / n as f64)
}

/// Average landmark vector (Lambrinos et al.): the landmarks are the darker-than-average
/// stretches of the ring, each counted once, at its darkness-weighted centre; a view's
/// ALV is the mean of the landmarks' unit vectors, and the home vector is
/// ALV(current) − ALV(snapshot), both in the snapshot's frame.
pub fn alv(snapshot: &[f32], current: &[f32]) -> Result<f64, ViewError> {
    let (shift, aligned) = compass(snapshot, current)?;
    let n = snapshot.len();
    let (cx, cy) = landmark_vector(&aligned);
    let (sx, sy) = landmark_vector(snapshot);
    Ok(to_robot_frame((cy - sy).atan2(cx - sx), shift, n))
}

/// The average landmark vector of one view (see [`alv`]).
fn landmark_vector(v: &[f32]) -> (f64, f64) {
    let n = v.len();
    let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
    let dark = |j: usize| f64::from(v[j % n]) < mean;
    // Start the walk just after a bright sample, so no landmark is split at index 0.
    let Some(start) = (0..n).find(|&j| !dark(j)) else {
        return (0.0, 0.0);
    };
    let (mut sum_x, mut sum_y, mut count) = (0.0, 0.0, 0usize);
    let (mut lx, mut ly, mut inside) = (0.0, 0.0, false);
    for step in 1..=n {
        let j = (start + step) % n;
        if dark(j) {
            let w = mean - f64::from(v[j]);
            let a = TAU * j as f64 / n as f64;
            lx += w * a.cos();
            ly += w * a.sin();
            inside = true;
        } else if inside {
            let len = lx.hypot(ly);
            if len > 0.0 {
                sum_x += lx / len;
                sum_y += ly / len;
                count += 1;
            }
            (lx, ly, inside) = (0.0, 0.0, false);
        }
    }
    if count == 0 {
        (0.0, 0.0)
    } else {
        (sum_x / count as f64, sum_y / count as f64)
    }
}

/// Matched-filter descent in image distances (Möller & Vardy): the gradient of the
/// squared image distance to the snapshot, predicted from the current view alone with
/// the flow templates of translation (a point at bearing θ moves by sin θ / R per unit
/// step along x, by −cos θ / R along y, under the equal-distance assumption); home is
/// down that gradient.
pub fn did(snapshot: &[f32], current: &[f32]) -> Result<f64, ViewError> {
    let (shift, c) = compass(snapshot, current)?;
    let n = snapshot.len();
    let (mut gx, mut gy) = (0.0, 0.0);
    for j in 0..n {
        let theta = TAU * j as f64 / n as f64;
        // Central difference of the aligned view, per radian.
        let d =
            (f64::from(c[(j + 1) % n]) - f64::from(c[(j + n - 1) % n])) * n as f64 / (2.0 * TAU);
        let diff = f64::from(c[j]) - f64::from(snapshot[j]);
        // ∂C/∂x = −C'·sin θ / R, ∂C/∂y = C'·cos θ / R; ∇E = 2 Σ diff · ∂C.
        gx += diff * -d * theta.sin();
        gy += diff * d * theta.cos();
    }
    Ok(to_robot_frame((-gy).atan2(-gx), shift, n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use vg_sim::{Pose, SimConfig, Simulation, World};

    /// Three dark posts on bright plain walls: the world the ALV was made for.
    fn posts() -> Simulation {
        let text = "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.9\n\
            wall_texture = \"plain\"\nfloor_grey = 0.9\nsky_grey = 0.9\n\
            [[obstacle]]\nvertices = [[0.2,0.2],[0.23,0.2],[0.23,0.23],[0.2,0.23]]\nheight = 0.3\ngrey = 0.0\n\
            [[obstacle]]\nvertices = [[0.8,0.25],[0.83,0.25],[0.83,0.28],[0.8,0.28]]\nheight = 0.3\ngrey = 0.0\n\
            [[obstacle]]\nvertices = [[0.5,0.85],[0.53,0.85],[0.53,0.88],[0.5,0.88]]\nheight = 0.3\ngrey = 0.0\n";
        let w = World::parse(text, Path::new("posts.toml")).expect("world");
        Simulation::new(w, SimConfig::default(), 1).expect("sim")
    }

    fn view(sim: &mut Simulation, p: &Pose) -> Vec<f32> {
        let mut r = sim.ideal_ring_at(p);
        crate::view::contrast_stretch(&mut r);
        r
    }

    #[test]
    fn both_baselines_point_home_from_nearby() {
        let mut sim = posts();
        let home = Pose::new(0.5, 0.5, 0.3);
        let s = view(&mut sim, &home);
        for method in [alv as fn(&[f32], &[f32]) -> Result<f64, ViewError>, did] {
            let mut homeward = 0.0;
            let mut n = 0;
            for k in 0..16 {
                let a = TAU * k as f64 / 16.0;
                let at = Pose::new(
                    0.5 + 0.04 * a.cos(),
                    0.5 + 0.04 * a.sin(),
                    1.0 + 0.4 * k as f64,
                );
                let c = view(&mut sim, &at);
                let truth = (a + std::f64::consts::PI) - at.heading_rad;
                homeward += (method(&s, &c).expect("home vector") - truth).cos();
                n += 1;
            }
            let mean = homeward / n as f64;
            assert!(mean > 0.5, "mean homeward {mean}");
        }
    }
}
