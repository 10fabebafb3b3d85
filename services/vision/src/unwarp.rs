//! From the conical-mirror image to a ring view, as the paper's robot did it: four
//! circles about the mirror centre at 2.5° resolution, averaged radially, low-passed in
//! space and in time, contrast maximised.
//!
//! Every pixel tap is computed once, in [`Unwarper::new`]: a frame costs one pass of
//! multiply-adds over a fixed table. Each 2.5° sample averages a few points across its
//! own arc (an anti-aliasing box filter), so thin wall stripes are integrated rather than
//! hit or missed.

use std::f64::consts::TAU;

use vg_interfaces::camera::{MirrorCalibration, RING_CIRCLE_ELEVATIONS_DEG};
use vg_interfaces::messages::MAX_RING;

use crate::view::contrast_stretch;

/// Reads a mirror calibration file (TOML with `centre_x_px`, `centre_y_px`,
/// `inner_radius_px`, `outer_radius_px`, `inner_elevation_deg`, `outer_elevation_deg`;
/// `launch/mirror-640x480.toml` is one). The error is one line naming the file.
pub fn load_mirror(path: &std::path::Path) -> Result<MirrorCalibration, String> {
    let text =
        vg_interfaces::bundled::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse_mirror(&text, &path.display().to_string())
}

/// Parses a mirror calibration's TOML (from `name`, named in the error) and checks that
/// its figures can describe a mirror (finite, radii 0 < inner < outer).
pub fn parse_mirror(text: &str, name: &str) -> Result<MirrorCalibration, String> {
    let m: MirrorCalibration = toml::from_str(text).map_err(|e| {
        let at = vg_interfaces::codec::position_suffix(text, e.span());
        format!("{name}{at}: {}", e.message().trim().replace('\n', " "))
    })?;
    let finite = [
        m.centre_x_px,
        m.centre_y_px,
        m.inner_radius_px,
        m.outer_radius_px,
        m.inner_elevation_deg,
        m.outer_elevation_deg,
    ]
    .iter()
    .all(|x| x.is_finite());
    if !(finite && m.inner_radius_px > 0.0 && m.inner_radius_px < m.outer_radius_px) {
        return Err(format!(
            "{name}: a mirror needs finite figures and radii 0 < inner_radius_px < outer_radius_px"
        ));
    }
    Ok(m)
}

/// How to unwarp.
#[derive(Debug, Clone, PartialEq)]
pub struct UnwarpConfig {
    /// Ring samples N.
    pub samples: usize,
    /// Angular resolution of the four circles, degrees.
    pub circle_step_deg: f64,
    /// Points averaged across each circle sample's arc.
    pub subsamples: usize,
    /// σ of the spatial low-pass, degrees; `None`: half the output spacing (the ideal
    /// ring's receptive field).
    pub sigma_deg: Option<f64>,
    /// Weight of the new frame in the temporal low-pass (1: no temporal filtering).
    pub temporal_weight: f32,
    /// RMS change of the raw ring (grey units, 0…1) above which the temporal filter
    /// restarts instead of blending: a teleport or a camera glitch is not motion.
    pub scene_cut: f32,
}

impl Default for UnwarpConfig {
    fn default() -> Self {
        UnwarpConfig {
            samples: 72,
            circle_step_deg: 2.5,
            subsamples: 4,
            sigma_deg: None,
            temporal_weight: 0.5,
            scene_cut: 0.04,
        }
    }
}

/// Why an unwarper cannot be built or a frame not be unwarped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UnwarpError {
    /// The mirror calibration does not fit the image.
    #[error("mirror calibration: {0}")]
    Calibration(String),
    /// A configuration value is out of range.
    #[error("{0}")]
    Config(String),
    /// The frame is not of the size the unwarper was built for.
    #[error("frame is {got_w}x{got_h}, the unwarper was built for {want_w}x{want_h}")]
    FrameSize {
        /// Frame width.
        got_w: u32,
        /// Frame height.
        got_h: u32,
        /// Expected width.
        want_w: u32,
        /// Expected height.
        want_h: u32,
    },
}

/// A ring unwarper for one camera geometry, with its temporal filter state.
#[derive(Debug, Clone)]
pub struct Unwarper {
    config: UnwarpConfig,
    width: u32,
    height: u32,
    /// Fine sample i is Σ weight · pixel over `taps[tap_start[i]..tap_start[i + 1]]`.
    tap_start: Vec<u32>,
    taps: Vec<(u32, f32)>,
    /// Output sample k is Σ weight · fine over `kernel[k]`.
    kernel: Vec<Vec<(u32, f32)>>,
    fine: Vec<f32>,
    state: Option<Vec<f32>>,
}

impl Unwarper {
    /// An unwarper for `width`×`height` images with mirror calibration `mirror`.
    pub fn new(
        mirror: &MirrorCalibration,
        width: u32,
        height: u32,
        config: UnwarpConfig,
    ) -> Result<Unwarper, UnwarpError> {
        mirror
            .validate(width, height)
            .map_err(UnwarpError::Calibration)?;
        let n = config.samples;
        if !(4..=MAX_RING).contains(&n) {
            return Err(UnwarpError::Config(format!(
                "a ring of {n} samples: use 4…{MAX_RING}"
            )));
        }
        if !(config.circle_step_deg > 0.0 && 360.0 / config.circle_step_deg <= 4096.0) {
            return Err(UnwarpError::Config(format!(
                "circle resolution {}° is not usable",
                config.circle_step_deg
            )));
        }
        if !(1..=64).contains(&config.subsamples) {
            return Err(UnwarpError::Config("subsamples: use 1…64".into()));
        }
        if !(config.temporal_weight > 0.0 && config.temporal_weight <= 1.0) {
            return Err(UnwarpError::Config(
                "temporal weight must be in (0, 1]".into(),
            ));
        }
        let fine = (360.0 / config.circle_step_deg).round() as usize;
        let step = TAU / fine as f64;
        let mut tap_start = vec![0u32];
        let mut taps = Vec::new();
        let points = (RING_CIRCLE_ELEVATIONS_DEG.len() * config.subsamples) as f32;
        for i in 0..fine {
            for &el in &RING_CIRCLE_ELEVATIONS_DEG {
                for s in 0..config.subsamples {
                    let off = (s as f64 + 0.5) / config.subsamples as f64 - 0.5;
                    let (x, y) = mirror.pixel_of((i as f64 + off) * step, el);
                    bilinear_taps(x, y, width, height, 1.0 / points, &mut taps);
                }
            }
            tap_start.push(taps.len() as u32);
        }
        let sigma = config
            .sigma_deg
            .unwrap_or(0.5 * 360.0 / n as f64)
            .to_radians();
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(UnwarpError::Config("spatial sigma must be positive".into()));
        }
        let kernel = (0..n)
            .map(|k| {
                let centre = TAU * k as f64 / n as f64;
                let mut w: Vec<(u32, f32)> = (0..fine)
                    .filter_map(|i| {
                        let d = crate::wrap_pi(i as f64 * step - centre);
                        (d.abs() <= 3.0 * sigma + step)
                            .then(|| (i as u32, (-0.5 * (d / sigma).powi(2)).exp() as f32))
                    })
                    .collect();
                let sum: f32 = w.iter().map(|t| t.1).sum();
                w.iter_mut().for_each(|t| t.1 /= sum);
                w
            })
            .collect();
        Ok(Unwarper {
            config,
            width,
            height,
            tap_start,
            taps,
            kernel,
            fine: vec![0.0; fine],
            state: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &UnwarpConfig {
        &self.config
    }

    /// Forgets the temporal filter's state (the next frame stands alone).
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// The temporal filter's state: the last filtered ring before contrast stretching
    /// (`None` before the first frame).
    pub fn filter_state(&self) -> Option<&[f32]> {
        self.state.as_deref()
    }

    /// Goes on from a saved [`Unwarper::filter_state`] (of an unwarper of the same
    /// configuration); one of another length is refused.
    pub fn restore_filter_state(&mut self, state: Option<Vec<f32>>) -> Result<(), UnwarpError> {
        if let Some(s) = &state
            && s.len() != self.config.samples
        {
            return Err(UnwarpError::Config(format!(
                "a filter state of {} samples for rings of {}",
                s.len(),
                self.config.samples
            )));
        }
        self.state = state;
        Ok(())
    }

    /// The step function: one camera frame in, one ring out (N samples in [−1, 1],
    /// counter-clockwise from the heading). Consecutive frames are blended by the
    /// temporal low-pass unless the view changed abruptly.
    pub fn step(&mut self, image: &[u8], width: u32, height: u32) -> Result<Vec<f32>, UnwarpError> {
        let raw = self.raw(image, width, height)?;
        let filtered = match self.state.take() {
            Some(prev) if rms(&prev, &raw) <= self.config.scene_cut => {
                let a = self.config.temporal_weight;
                prev.iter()
                    .zip(&raw)
                    .map(|(p, r)| a * r + (1.0 - a) * p)
                    .collect()
            }
            _ => raw,
        };
        self.state = Some(filtered.clone());
        let mut ring = filtered;
        contrast_stretch(&mut ring);
        Ok(ring)
    }

    /// One frame unwarped on its own, without temporal filtering (for evaluation).
    pub fn unwarp(
        &mut self,
        image: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Vec<f32>, UnwarpError> {
        let mut ring = self.raw(image, width, height)?;
        contrast_stretch(&mut ring);
        Ok(ring)
    }

    /// The spatially low-passed ring before the temporal filter and the contrast stretch,
    /// grey in [0, 1].
    pub fn raw(&mut self, image: &[u8], width: u32, height: u32) -> Result<Vec<f32>, UnwarpError> {
        if (width, height) != (self.width, self.height)
            || image.len() != width as usize * height as usize
        {
            return Err(UnwarpError::FrameSize {
                got_w: width,
                got_h: height,
                want_w: self.width,
                want_h: self.height,
            });
        }
        for (i, f) in self.fine.iter_mut().enumerate() {
            let (a, b) = (self.tap_start[i] as usize, self.tap_start[i + 1] as usize);
            *f = self.taps[a..b]
                .iter()
                .map(|&(p, w)| w * f32::from(image[p as usize]))
                .sum::<f32>()
                / 255.0;
        }
        Ok(self
            .kernel
            .iter()
            .map(|k| k.iter().map(|&(i, w)| w * self.fine[i as usize]).sum())
            .collect())
    }
}

fn rms(a: &[f32], b: &[f32]) -> f32 {
    (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a.len().max(1) as f32).sqrt()
}

/// Appends the bilinear taps of point (x, y), scaled by `scale`; points are clamped to
/// the image.
fn bilinear_taps(x: f64, y: f64, w: u32, h: u32, scale: f32, out: &mut Vec<(u32, f32)>) {
    let x = x.clamp(0.0, f64::from(w - 1));
    let y = y.clamp(0.0, f64::from(h - 1));
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - f64::from(x0)) as f32, (y - f64::from(y0)) as f32);
    for (px, py, wt) in [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x1, y0, fx * (1.0 - fy)),
        (x0, y1, (1.0 - fx) * fy),
        (x1, y1, fx * fy),
    ] {
        if wt > 0.0 {
            out.push((py * w + px, wt * scale));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::correlation;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use vg_sim::{CameraConfig, Pose, SimConfig, Simulation, World};

    fn sim() -> Simulation {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../worlds/triangles.toml");
        let world = World::load(&path).expect("default world");
        Simulation::new(world, SimConfig::default(), 1).expect("sim")
    }

    #[test]
    fn unwarped_rings_match_the_ideal_ring_at_100_random_poses() {
        let mut sim = sim();
        let cam = CameraConfig::default();
        let mut unwarp = Unwarper::new(
            &cam.mirror,
            cam.width_px,
            cam.height_px,
            UnwarpConfig::default(),
        )
        .expect("unwarper");
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut image = vec![0u8; sim.camera().image_len()];
        let mut worst = f64::INFINITY;
        let mut sum = 0.0;
        let mut poses = 0;
        while poses < 100 {
            let p = Pose::new(
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..TAU),
            );
            if !sim.world().is_free(p.position(), 0.03) {
                continue;
            }
            sim.render_camera_at(&p, &mut image).expect("render");
            let got = unwarp
                .unwarp(&image, cam.width_px, cam.height_px)
                .expect("unwarp");
            let ideal = sim.ideal_ring_at(&p);
            let c = correlation(&got, &ideal).expect("same size");
            worst = worst.min(c);
            sum += c;
            poses += 1;
        }
        eprintln!(
            "unwarped vs ideal ring: mean correlation {:.4}, worst {worst:.4}",
            sum / 100.0
        );
        assert!(worst >= 0.95, "worst correlation {worst}");
    }

    #[test]
    fn the_temporal_filter_blends_motion_and_restarts_on_a_scene_cut() {
        let mut sim = sim();
        let cam = CameraConfig::default();
        let mut u =
            Unwarper::new(&cam.mirror, 256, 256, UnwarpConfig::default()).expect("unwarper");
        let mut image = vec![0u8; sim.camera().image_len()];
        let a = Pose::new(0.5, 0.5, 0.0);
        let b = Pose::new(0.5, 0.502, 0.0);
        sim.render_camera_at(&a, &mut image).expect("render");
        let ra = u.raw(&image, 256, 256).expect("raw");
        u.step(&image, 256, 256).expect("step");
        sim.render_camera_at(&b, &mut image).expect("render");
        let rb = u.raw(&image, 256, 256).expect("raw");
        let blended = u.step(&image, 256, 256).expect("step");
        let mut want: Vec<f32> = ra.iter().zip(&rb).map(|(x, y)| 0.5 * (x + y)).collect();
        contrast_stretch(&mut want);
        assert!(blended.iter().zip(&want).all(|(x, y)| (x - y).abs() < 1e-5));
        // Far away: the filter starts again rather than mixing two places.
        let c = Pose::new(0.15, 0.85, 2.0);
        sim.render_camera_at(&c, &mut image).expect("render");
        let alone = u.unwarp(&image, 256, 256).expect("unwarp");
        let stepped = u.step(&image, 256, 256).expect("step");
        assert_eq!(alone, stepped);
    }

    #[test]
    fn wrong_frames_and_configs_are_errors() {
        let cam = CameraConfig::default();
        let mut u =
            Unwarper::new(&cam.mirror, 256, 256, UnwarpConfig::default()).expect("unwarper");
        assert!(matches!(
            u.step(&[0; 100], 10, 10),
            Err(UnwarpError::FrameSize { .. })
        ));
        assert!(Unwarper::new(&cam.mirror, 64, 64, UnwarpConfig::default()).is_err());
        let bad = UnwarpConfig {
            samples: 1000,
            ..UnwarpConfig::default()
        };
        assert!(Unwarper::new(&cam.mirror, 256, 256, bad).is_err());
    }
}
