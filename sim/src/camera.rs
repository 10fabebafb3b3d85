//! The conical-mirror camera and the ideal ring view.
//!
//! The camera image is rendered as the paper's robot saw it: a grey image with the
//! panorama as an annulus about the mirror centre ([`MirrorCalibration`]), elevations
//! −30°…+10° by default. The ideal ring is what a perfect unwarping of that image would
//! give: N samples, each a Gaussian receptive field in azimuth over the horizon band of
//! [`RING_CIRCLE_ELEVATIONS_DEG`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};

use nalgebra::{Rotation3, Unit, Vector3};
use vg_interfaces::camera::{MirrorCalibration, RING_CIRCLE_ELEVATIONS_DEG};

use crate::geometry::Pose;
use crate::raycast::{Caster, Column};
use vg_helper::Helper;

/// The environment variable that sets how many threads render an image: `1`, or `2`
/// (the default where the machine has two or more CPUs).
pub const RENDER_THREADS_ENV: &str = "VG_RENDER_THREADS";

/// Columns a render thread takes at a time.
const COLUMN_CHUNK: usize = 16;

/// Grey value of image pixels that see no panorama (outside the mirror, or the camera's
/// own reflection at the centre).
pub const BACKGROUND_GREY: u8 = 0;

/// How the camera is built and mounted.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Where the panorama lies in the image.
    pub mirror: MirrorCalibration,
    /// Height of the mirror's viewpoint above the floor, m.
    pub height_m: f64,
    /// Tilt of the sensor axis from vertical, degrees.
    pub tilt_deg: f64,
    /// Bearing (counter-clockwise from the heading) towards which the sensor leans,
    /// degrees.
    pub tilt_bearing_deg: f64,
    /// Standard deviation of Gaussian pixel noise, grey levels (0…255).
    pub noise_sigma: f64,
    /// Azimuth columns cast per image (angular resolution of the renderer).
    pub columns: usize,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width_px: 256,
            height_px: 256,
            mirror: MirrorCalibration::for_square_image(256),
            height_m: 0.07,
            tilt_deg: 0.0,
            tilt_bearing_deg: 0.0,
            noise_sigma: 0.0,
            columns: 1024,
        }
    }
}

/// What is wrong with a camera or ring configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The image size is zero or too large.
    #[error("image size {0}x{1} is not usable")]
    Size(u32, u32),
    /// The mirror calibration does not fit the image.
    #[error("{0}")]
    Mirror(String),
    /// Another parameter is out of range.
    #[error("{0}")]
    Parameter(String),
    /// The output buffer has the wrong length.
    #[error("image buffer holds {got} bytes, the camera makes {want}")]
    Buffer {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        want: usize,
    },
}

/// A camera ready to render: the pixel-to-ray table is computed once, grouped by
/// azimuth column and sorted by elevation within each column.
///
/// Columns are independent, so an image is rendered by up to two threads (the caller
/// and one kept by the camera, see [`Camera::set_render_threads`]); the image is the same
/// byte for byte however its columns were shared out.
#[derive(Debug, Clone)]
pub struct Camera {
    config: CameraConfig,
    /// Pixels of column j are `column_start[j]..column_start[j + 1]`.
    column_start: Vec<u32>,
    /// Image index of each ray.
    pixel: Vec<u32>,
    /// Tangent of each ray's world elevation, ascending within a column.
    tan_el: Vec<f64>,
    workers: Workers,
}

/// The render's threads: the helper, started on the first render that asks for it, and
/// one column scratch per thread. A clone starts its own helper.
#[derive(Debug)]
struct Workers {
    threads: usize,
    helper: Option<Helper>,
    /// [`Camera::helper_cpu_ns`].
    helper_cpu_ns: u64,
    scratch: [Padded<Mutex<Column>>; 2],
}

/// A value alone on its cache lines (two of 64 bytes: adjacent-line prefetch), so that
/// two threads writing two of them do not share a line.
#[derive(Debug, Default)]
#[repr(align(128))]
struct Padded<T>(T);

impl Workers {
    fn new(threads: usize) -> Workers {
        Workers {
            threads,
            helper: None,
            helper_cpu_ns: 0,
            scratch: Default::default(),
        }
    }

    /// A column scratch no other render thread holds, and which end of the image the
    /// thread that holds it works from: 0 the first columns, 1 the last.
    fn scratch(&self) -> (MutexGuard<'_, Column>, usize) {
        // Two scratches and at most two threads: one of them is free.
        for (end, s) in self.scratch.iter().enumerate() {
            if let Ok(guard) = s.0.try_lock() {
                return (guard, end);
            }
        }
        // Unreachable with two threads; waiting is still correct.
        let guard = self.scratch[0]
            .0
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        (guard, 0)
    }
}

/// The columns not yet taken, `front..back`, shared by the render threads: one takes
/// chunks from the front, the other from the back, so that they meet once and write
/// neighbouring pixels (the same cache lines) only there.
struct Columns(AtomicU64);

impl Columns {
    fn new(columns: usize) -> Columns {
        Columns(AtomicU64::new(columns as u64))
    }

    /// The next chunk of at most [`COLUMN_CHUNK`] columns from `end` (0 the front, 1 the
    /// back), or `None` when every column is taken.
    fn take(&self, end: usize) -> Option<std::ops::Range<usize>> {
        let chunk = COLUMN_CHUNK as u64;
        let mut taken = None;
        self.0
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |packed| {
                let (front, back) = (packed >> 32, packed & 0xffff_ffff);
                if front >= back {
                    return None;
                }
                let (range, packed) = if end == 0 {
                    let to = (front + chunk).min(back);
                    (front..to, (to << 32) | back)
                } else {
                    let from = back.saturating_sub(chunk).max(front);
                    (from..back, (front << 32) | from)
                };
                taken = Some(range.start as usize..range.end as usize);
                Some(packed)
            })
            .ok()
            .and(taken)
    }
}

impl Clone for Workers {
    fn clone(&self) -> Workers {
        Workers::new(self.threads)
    }
}

/// The render threads `VG_RENDER_THREADS` asks for (`None`: it is not set), the one
/// reading of the variable: a camera renders on that many, and a driver that would
/// choose otherwise where the user has not asked (realtime `vg-sim`) asks here first.
pub fn render_threads_asked() -> Result<Option<usize>, CameraError> {
    vg_helper::threads_asked(RENDER_THREADS_ENV).map_err(|e| CameraError::Parameter(e.to_string()))
}

/// The render threads `VG_RENDER_THREADS` asks for, else 2 where the machine has two CPUs
/// or more.
fn render_threads_from_env() -> Result<usize, CameraError> {
    vg_helper::threads_from_env(RENDER_THREADS_ENV)
        .map_err(|e| CameraError::Parameter(e.to_string()))
}

/// The image being rendered, written by every render thread at the pixels of the columns
/// it took.
struct SharedImage(*mut u8);

// SAFETY: the render threads write disjoint pixels (see `Camera::render_column`), and
// the image outlives them (`Helper::run` returns only when no thread runs the job).
unsafe impl Sync for SharedImage {}

impl Camera {
    /// Precomputes the pixel table of `config`.
    pub fn new(config: CameraConfig) -> Result<Camera, CameraError> {
        let (w, h) = (config.width_px, config.height_px);
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > 4096 * 4096 {
            return Err(CameraError::Size(w, h));
        }
        config.mirror.validate(w, h).map_err(CameraError::Mirror)?;
        if !(config.height_m.is_finite() && config.height_m > 0.0) {
            return Err(CameraError::Parameter(format!(
                "camera height {} m must be positive",
                config.height_m
            )));
        }
        if !(config.tilt_deg.is_finite() && config.tilt_deg.abs() < 45.0) {
            return Err(CameraError::Parameter(format!(
                "tilt {}° must be within ±45°",
                config.tilt_deg
            )));
        }
        if !(config.noise_sigma.is_finite() && config.noise_sigma >= 0.0) {
            return Err(CameraError::Parameter("pixel noise must be >= 0".into()));
        }
        if !(16..=1 << 16).contains(&config.columns) {
            return Err(CameraError::Parameter(format!(
                "{} render columns: use 16…65536",
                config.columns
            )));
        }
        let axis = Unit::new_normalize(Vector3::new(
            -config.tilt_bearing_deg.to_radians().sin(),
            config.tilt_bearing_deg.to_radians().cos(),
            0.0,
        ));
        let tilt = Rotation3::from_axis_angle(&axis, config.tilt_deg.to_radians());
        let m = &config.mirror;
        let c = config.columns as f64;
        let mut rays: Vec<(u32, f64, u32)> = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (bearing, elev_deg) = m.direction_of(f64::from(x), f64::from(y));
                let r = (f64::from(x) - m.centre_x_px).hypot(f64::from(y) - m.centre_y_px);
                if r < m.inner_radius_px || r > m.outer_radius_px {
                    continue;
                }
                let el = elev_deg.to_radians();
                let d = tilt
                    * Vector3::new(el.cos() * bearing.cos(), el.cos() * bearing.sin(), el.sin());
                let world_bearing = d.y.atan2(d.x).rem_euclid(std::f64::consts::TAU);
                let world_el = d.z.clamp(-1.0, 1.0).asin();
                let column =
                    ((world_bearing / std::f64::consts::TAU * c).round() as usize) % config.columns;
                rays.push((column as u32, world_el.tan(), y * w + x));
            }
        }
        rays.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let mut column_start = vec![0u32; config.columns + 1];
        for &(col, _, _) in &rays {
            column_start[col as usize + 1] += 1;
        }
        for j in 0..config.columns {
            column_start[j + 1] += column_start[j];
        }
        Ok(Camera {
            column_start,
            pixel: rays.iter().map(|r| r.2).collect(),
            tan_el: rays.iter().map(|r| r.1).collect(),
            workers: Workers::new(render_threads_from_env()?),
            config,
        })
    }

    /// Renders on `threads` threads (1 or 2, clamped) from now on: the image is the same.
    pub fn set_render_threads(&mut self, threads: usize) {
        self.workers.threads = threads.clamp(1, 2);
        if self.workers.threads == 1 {
            self.workers.helper = None;
        }
    }

    /// CPU time the camera's own render thread spent on the last image, ns: the image's
    /// cost beyond the calling thread's (0 when it did not join in).
    pub fn helper_cpu_ns(&self) -> u64 {
        self.workers.helper_cpu_ns
    }

    /// The configuration.
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// Bytes of one image.
    pub fn image_len(&self) -> usize {
        self.config.width_px as usize * self.config.height_px as usize
    }

    /// Renders the image seen at `pose` into `out` (row-major, `width * height` bytes).
    /// Pixel noise, when configured, is a function of `noise_seed` alone, so the same
    /// seed renders the same image.
    pub fn render_into(
        &mut self,
        caster: &Caster,
        pose: &Pose,
        noise_seed: u64,
        out: &mut [u8],
    ) -> Result<(), CameraError> {
        self.workers.helper_cpu_ns = 0;
        if out.len() != self.image_len() {
            return Err(CameraError::Buffer {
                got: out.len(),
                want: self.image_len(),
            });
        }
        out.fill(BACKGROUND_GREY);
        if self.workers.threads > 1 && self.workers.helper.is_none() {
            self.workers.helper = Helper::spawn("render-helper");
            // A system that will not start the thread renders on one, without asking
            // again for every frame.
            if self.workers.helper.is_none() {
                self.workers.threads = 1;
            }
        }
        let columns = Columns::new(self.config.columns);
        let image = SharedImage(out.as_mut_ptr());
        let this = &*self;
        let job = || {
            let (mut column, end) = this.workers.scratch();
            while let Some(chunk) = columns.take(end) {
                for j in chunk {
                    this.render_column(caster, pose, noise_seed, j, &mut column, &image);
                }
            }
        };
        let helper_cpu_ns = match &self.workers.helper {
            Some(helper) => helper.run(&job),
            None => {
                job();
                0
            }
        };
        self.workers.helper_cpu_ns = helper_cpu_ns;
        Ok(())
    }

    /// Renders column `j` into `image`, which holds [`Camera::image_len`] bytes. Its
    /// pixel noise is the draws of one stream of `noise_seed` that come to its pixels
    /// when every pixel takes one, column by column in the order the rays are sorted.
    fn render_column(
        &self,
        caster: &Caster,
        pose: &Pose,
        noise_seed: u64,
        j: usize,
        column: &mut Column,
        image: &SharedImage,
    ) {
        let origin = pose.position();
        let az = pose.heading_rad + std::f64::consts::TAU * j as f64 / self.config.columns as f64;
        caster.column_into(origin, az, self.config.height_m, column);
        let (a, b) = (
            self.column_start[j] as usize,
            self.column_start[j + 1] as usize,
        );
        let pixels = &self.pixel[a..b];
        let sigma = self.config.noise_sigma;
        let mut noise = NoiseStream::at(noise_seed, a as u64);
        let put = |p: u32, byte: u8| {
            // SAFETY: `p` is below the image's length (every pixel index is `y * w + x`
            // of a pixel of the image, and `render_into` checked the buffer's length), and
            // no other thread writes it: each pixel belongs to one column, and each column
            // is taken by one thread (`Columns::take`).
            unsafe { image.0.add(p as usize).write(byte) }
        };
        // By runs of one surface (the render's hot path: a pixel costs its store).
        column.shade_runs(&self.tan_el[a..b], |run, grey| {
            let g = grey * 255.0;
            if sigma > 0.0 {
                for &p in &pixels[run] {
                    put(p, grey_byte(g + sigma * noise.gaussian()));
                }
            } else {
                let byte = grey_byte(g);
                for &p in &pixels[run] {
                    put(p, byte);
                }
            }
        });
    }
}

/// A grey level (0…255, fractional) as a pixel: rounded half up without `f64::round`
/// (a libm call on baseline x86-64), clamped.
#[inline]
fn grey_byte(g: f64) -> u8 {
    (g + 0.5).clamp(0.0, 255.0) as u8
}

/// SplitMix64's increment, 2^64 / φ.
const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// SplitMix64: a tiny, well-mixed generator for per-pixel noise.
pub(crate) struct NoiseStream(u64);

impl NoiseStream {
    pub(crate) fn new(seed: u64) -> NoiseStream {
        NoiseStream(seed)
    }

    /// The stream of `seed` after `draws` draws.
    fn at(seed: u64, draws: u64) -> NoiseStream {
        NoiseStream(seed.wrapping_add(draws.wrapping_mul(GOLDEN_GAMMA)))
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A standard normal variate from one draw: the sum of four 16-bit uniforms
    /// (Irwin–Hall), rescaled; tails end at ±3.5σ.
    fn gaussian(&mut self) -> f64 {
        let bits = self.next_u64();
        let sum: f64 = (0..4)
            .map(|k| ((bits >> (16 * k)) & 0xffff) as f64 / 65535.0)
            .sum();
        (sum - 2.0) * 3f64.sqrt()
    }
}

/// How the ideal ring samples the panorama.
#[derive(Debug, Clone, PartialEq)]
pub struct RingConfig {
    /// Number of samples N.
    pub samples: usize,
    /// Standard deviation of each sample's Gaussian receptive field in azimuth, degrees.
    /// `None`: half the sample spacing.
    pub sigma_deg: Option<f64>,
}

impl Default for RingConfig {
    fn default() -> Self {
        RingConfig {
            samples: 72,
            sigma_deg: None,
        }
    }
}

impl RingConfig {
    /// The receptive field's σ in degrees.
    pub fn sigma(&self) -> f64 {
        self.sigma_deg
            .unwrap_or(0.5 * 360.0 / self.samples.max(1) as f64)
    }

    /// Whether the configuration can render: a ring of 4…`MAX_RING` samples and a
    /// receptive field of 0 < σ ≤ 90°.
    pub fn validate(&self) -> Result<(), CameraError> {
        if !(4..=vg_interfaces::messages::MAX_RING).contains(&self.samples) {
            return Err(CameraError::Parameter(format!(
                "a ring of {} samples: use 4…{}",
                self.samples,
                vg_interfaces::messages::MAX_RING
            )));
        }
        let s = self.sigma();
        if !(s.is_finite() && s > 0.0 && s <= 90.0) {
            return Err(CameraError::Parameter(format!(
                "ring sigma {s}° is not usable"
            )));
        }
        Ok(())
    }
}

/// Renders ideal ring views directly from the world.
#[derive(Debug, Clone)]
pub struct RingRenderer {
    config: RingConfig,
    /// Fine columns per ring sample.
    oversample: usize,
    weights: Vec<f64>,
    tan_els: Vec<f64>,
    column: Column,
    fine: Vec<f64>,
}

impl RingRenderer {
    /// A renderer for `config`.
    pub fn new(config: RingConfig) -> Result<RingRenderer, CameraError> {
        config.validate()?;
        let oversample = 8;
        let step_deg = 360.0 / (config.samples * oversample) as f64;
        let sigma = config.sigma();
        let half = ((3.0 * sigma / step_deg).ceil() as isize).max(1);
        let mut weights: Vec<f64> = (-half..=half)
            .map(|k| {
                let d = k as f64 * step_deg / sigma;
                (-0.5 * d * d).exp()
            })
            .collect();
        let sum: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= sum);
        Ok(RingRenderer {
            oversample,
            weights,
            tan_els: RING_CIRCLE_ELEVATIONS_DEG
                .iter()
                .map(|e| e.to_radians().tan())
                .collect(),
            fine: vec![0.0; config.samples * oversample],
            column: Column::default(),
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RingConfig {
        &self.config
    }

    /// The ideal ring at `pose`, seen from `camera_height_m`: N samples in [0, 1],
    /// counter-clockwise from the heading.
    pub fn render(&mut self, caster: &Caster, pose: &Pose, camera_height_m: f64) -> Vec<f32> {
        let m = self.fine.len();
        let origin = pose.position();
        for j in 0..m {
            let az = pose.heading_rad + std::f64::consts::TAU * j as f64 / m as f64;
            caster.column_into(origin, az, camera_height_m, &mut self.column);
            let g: f64 = self.tan_els.iter().map(|&t| self.column.shade(t)).sum();
            self.fine[j] = g / self.tan_els.len() as f64;
        }
        let half = (self.weights.len() / 2) as isize;
        (0..self.config.samples)
            .map(|k| {
                let centre = (k * self.oversample) as isize;
                self.weights
                    .iter()
                    .enumerate()
                    .map(|(i, w)| {
                        let j = (centre + i as isize - half).rem_euclid(m as isize) as usize;
                        w * self.fine[j]
                    })
                    .sum::<f64>() as f32
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;
    use std::path::Path;

    fn caster() -> Caster {
        let w = World::parse(
            r#"
[arena]
width = 1.0
depth = 1.0
wall_height = 0.3
wall_grey = 0.5
wall_texture = "stripes"
texture_seed = 3
floor_grey = 0.25
sky_grey = 0.9
[[obstacle]]
vertices = [[0.7,0.45],[0.8,0.45],[0.8,0.55],[0.7,0.55]]
height = 0.2
grey = 1.0
"#,
            Path::new("t.toml"),
        )
        .expect("world");
        Caster::new(w)
    }

    #[test]
    fn the_image_shows_the_obstacle_ahead_at_image_up() {
        let c = caster();
        let mut cam = Camera::new(CameraConfig::default()).expect("camera");
        let mut img = vec![0u8; cam.image_len()];
        cam.render_into(&c, &Pose::new(0.5, 0.5, 0.0), 1, &mut img)
            .expect("render");
        let m = CameraConfig::default().mirror;
        let at = |bearing: f64, el: f64| {
            let (x, y) = m.pixel_of(bearing, el);
            img[y.round() as usize * 256 + x.round() as usize]
        };
        // The white obstacle is straight ahead; behind, the wall (its top edge at
        // atan(0.23 / 0.5) = 24.7°, above the mirror's +10°) fills the upper band.
        assert_eq!(at(0.0, 0.0), 255);
        let wall = c.cast(
            Pose::new(0.5, 0.5, 0.0).position(),
            0.07,
            std::f64::consts::PI,
            0.0,
        );
        assert!(matches!(wall.surface, crate::raycast::Surface::Wall(_)));
        let behind = c.cast(
            Pose::new(0.5, 0.5, 0.0).position(),
            0.07,
            std::f64::consts::PI,
            9.5f64.to_radians(),
        );
        assert!(matches!(behind.surface, crate::raycast::Surface::Wall(_)));
        // The floor is seen steeply downward all round.
        assert_eq!(at(2.0, -29.0), (0.25f64 * 255.0).round() as u8);
        assert_eq!(img[0], BACKGROUND_GREY);
        assert_eq!(img[128 * 256 + 128], BACKGROUND_GREY);
    }

    /// The render as it was before runs: each ray's grey from the walk of
    /// [`Column::shade_ascending`].
    fn render_ray_by_ray(cam: &mut Camera, c: &Caster, pose: &Pose, seed: u64) -> Vec<u8> {
        let mut out = vec![BACKGROUND_GREY; cam.image_len()];
        let n = cam.config.columns as f64;
        let sigma = cam.config.noise_sigma;
        let mut noise = NoiseStream::new(seed);
        let mut column = Column::default();
        for j in 0..cam.config.columns {
            let az = pose.heading_rad + std::f64::consts::TAU * j as f64 / n;
            c.column_into(pose.position(), az, cam.config.height_m, &mut column);
            let (a, b) = (
                cam.column_start[j] as usize,
                cam.column_start[j + 1] as usize,
            );
            let pixels = &cam.pixel[a..b];
            column.shade_ascending(&cam.tan_el[a..b], |k, grey| {
                let mut g = grey * 255.0;
                if sigma > 0.0 {
                    g += sigma * noise.gaussian();
                }
                out[pixels[k] as usize] = grey_byte(g);
            });
        }
        out
    }

    /// The columns rendered one by one, last first, by [`Camera::render_column`].
    fn render_columns_backwards(cam: &Camera, c: &Caster, pose: &Pose, seed: u64) -> Vec<u8> {
        let mut out = vec![BACKGROUND_GREY; cam.image_len()];
        let image = SharedImage(out.as_mut_ptr());
        let mut column = Column::default();
        for j in (0..cam.config.columns).rev() {
            cam.render_column(c, pose, seed, j, &mut column, &image);
        }
        out
    }

    /// Taken from both ends in any order, every column is taken once, the front's in
    /// ascending runs from 0 and the back's in descending runs from the last.
    #[test]
    fn columns_are_taken_once_from_either_end() {
        for (n, pattern) in [(1024, 0b1011_0010u32), (16, 0b1), (100, 0b0110), (33, 0)] {
            let columns = Columns::new(n);
            let mut seen = vec![0u32; n];
            let (mut front, mut back) = (0, n);
            let mut k = 0;
            loop {
                let end = ((pattern >> (k % 8)) & 1) as usize;
                k += 1;
                let Some(chunk) = columns.take(end) else {
                    break;
                };
                assert!(chunk.len() <= COLUMN_CHUNK && !chunk.is_empty());
                if end == 0 {
                    assert_eq!(chunk.start, front);
                    front = chunk.end;
                } else {
                    assert_eq!(chunk.end, back);
                    back = chunk.start;
                }
                for j in chunk {
                    seen[j] += 1;
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "{n} columns");
            assert_eq!(columns.take(0), None);
            assert_eq!(columns.take(1), None);
        }
    }

    /// On one thread, on two, and column by column in reverse order (the order in which
    /// threads take columns changes nothing, pixel noise included), the image is the one
    /// the ray-by-ray walk gives.
    #[test]
    fn rendering_by_runs_gives_every_pixel_the_ray_by_ray_walk_gives() {
        let w = World::parse(
            "[arena]\nwidth = 1.0\ndepth = 0.8\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"stripes\"\ntexture_seed = 2\nfloor_grey = 0.25\nsky_grey = 0.9\n\
             [random_triangles]\ncount = 12\nseed = 5\nsize = [0.05, 0.12]\n\
             height = [0.03, 0.25]\ngrey = [0.1, 0.9]\nclearance = 0.05\n",
            Path::new("t.toml"),
        )
        .expect("world");
        let c = Caster::new(w);
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for config in [
            CameraConfig::default(),
            CameraConfig {
                noise_sigma: 6.0,
                ..CameraConfig::default()
            },
            CameraConfig {
                tilt_deg: 7.0,
                tilt_bearing_deg: 40.0,
                ..CameraConfig::default()
            },
        ] {
            let mut cam = Camera::new(config).expect("camera");
            for seed in 0..40u64 {
                // Free or not: inside an obstacle and at the walls are renders too.
                let pose = Pose::new(uniform(), 0.8 * uniform(), 7.0 * uniform());
                let want = render_ray_by_ray(&mut cam, &c, &pose, seed);
                for threads in [1, 2] {
                    cam.set_render_threads(threads);
                    let mut img = vec![0u8; cam.image_len()];
                    cam.render_into(&c, &pose, seed, &mut img).expect("render");
                    assert!(img == want, "{threads} threads, {pose:?}, {:?}", cam.config);
                }
                assert!(
                    render_columns_backwards(&cam, &c, &pose, seed) == want,
                    "backwards, {pose:?}, {:?}",
                    cam.config
                );
            }
        }
    }

    #[test]
    fn noise_is_deterministic_for_a_seed() {
        let c = caster();
        let cfg = CameraConfig {
            noise_sigma: 8.0,
            ..CameraConfig::default()
        };
        let mut cam = Camera::new(cfg).expect("camera");
        let render = |cam: &mut Camera, seed| {
            let mut img = vec![0u8; cam.image_len()];
            cam.render_into(&c, &Pose::new(0.3, 0.4, 1.0), seed, &mut img)
                .expect("render");
            img
        };
        assert_eq!(render(&mut cam, 5), render(&mut cam, 5));
        assert_ne!(render(&mut cam, 5), render(&mut cam, 6));
    }

    #[test]
    fn tilt_moves_the_horizon() {
        let c = caster();
        let pose = Pose::new(0.5, 0.5, 0.0);
        let mut flat = Camera::new(CameraConfig::default()).expect("camera");
        let mut tilted = Camera::new(CameraConfig {
            tilt_deg: 8.0,
            ..CameraConfig::default()
        })
        .expect("camera");
        let mut a = vec![0u8; flat.image_len()];
        let mut b = vec![0u8; flat.image_len()];
        flat.render_into(&c, &pose, 1, &mut a).expect("render");
        tilted.render_into(&c, &pose, 1, &mut b).expect("render");
        assert_ne!(a, b);
        assert!(
            Camera::new(CameraConfig {
                tilt_deg: 60.0,
                ..CameraConfig::default()
            })
            .is_err()
        );
    }

    #[test]
    fn ideal_ring_rotates_with_the_heading() {
        let c = caster();
        let mut r = RingRenderer::new(RingConfig::default()).expect("ring");
        let a = r.render(&c, &Pose::new(0.4, 0.5, 0.0), 0.07);
        // Turning the robot by one sample spacing shifts the ring by one sample.
        let step = std::f64::consts::TAU / 72.0;
        let b = r.render(&c, &Pose::new(0.4, 0.5, step), 0.07);
        assert_eq!(a.len(), 72);
        for k in 0..72 {
            assert!((a[(k + 1) % 72] - b[k]).abs() < 1e-4, "sample {k}");
        }
        // The obstacle is ahead: the front sample is brighter than the mean.
        let mean = a.iter().sum::<f32>() / 72.0;
        assert!(a[0] > mean);
    }
}
