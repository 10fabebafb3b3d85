//! The simulated world of viewgraph: a library, no bus.
//!
//! [`World`] reads world files (docs/formats.md); [`Caster`] is the 2.5-D ray caster;
//! [`Camera`] renders the conical-mirror camera image and [`RingRenderer`] the ideal ring
//! view; [`Body`] is the Khepera (differential drive, collisions, bumpers, IR,
//! odometry). [`Simulation`] puts them together with one seeded random stream, so a
//! seed always gives the same run.
//!
//! ```
//! use std::path::Path;
//! use vg_sim::{Simulation, SimConfig, World};
//!
//! let world = World::parse(
//!     "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
//!      wall_texture = \"stripes\"\nfloor_grey = 0.25\nsky_grey = 0.9\n",
//!     Path::new("example.toml"),
//! )?;
//! let mut sim = Simulation::new(world, SimConfig::default(), 7)?;
//! sim.step(0.05, 0.05, 1.0);
//! assert!((sim.pose().x_m - 0.55).abs() < 1e-9);
//! let ring = sim.ideal_ring();
//! assert_eq!(ring.len(), 72);
//! let mut image = vec![0u8; sim.camera().image_len()];
//! sim.render_camera(&mut image)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod body;
pub mod camera;
pub mod geometry;
pub mod raycast;
pub mod world;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use body::{Body, BodyConfig, SensorState};
pub use camera::{Camera, CameraConfig, CameraError, RingConfig, RingRenderer};
pub use geometry::Pose;
pub use raycast::{Caster, Hit, Surface};
pub use world::{World, WorldError};

/// Everything about the simulated robot that is not the world.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimConfig {
    /// The camera.
    pub camera: CameraConfig,
    /// The ideal ring.
    pub ring: RingConfig,
    /// The body.
    pub body: BodyConfig,
}

/// Why a simulation could not be set up or a request not be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The camera or ring configuration is unusable.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A pose given is not free space for the robot.
    #[error("pose ({x:.3}, {y:.3}) is not free space for the robot")]
    NotFree {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
    },
    /// A saved state belongs to a simulation of another seed.
    #[error("the saved state is of seed {found}, this simulation's is {expected}")]
    StateSeed {
        /// This simulation's seed.
        expected: u64,
        /// The state's.
        found: u64,
    },
}

/// The changing part of a [`Simulation`] (see [`Simulation::state`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SimState {
    /// Simulated time, s.
    pub time_s: f64,
    /// The robot's body.
    pub body: body::BodyState,
    /// The seed of the random stream.
    pub seed: u64,
    /// The position in the random stream.
    pub rng_word_pos: u128,
}

/// A world, a robot in it, and one seeded random stream for every noise source.
#[derive(Debug, Clone)]
pub struct Simulation {
    caster: Caster,
    camera: Camera,
    ring: RingRenderer,
    body: Body,
    rng: ChaCha8Rng,
    seed: u64,
    time_s: f64,
}

impl Simulation {
    /// A simulation of `world` with the robot at the world's start pose.
    pub fn new(world: World, config: SimConfig, seed: u64) -> Result<Simulation, SimError> {
        let camera = Camera::new(config.camera)?;
        let ring = RingRenderer::new(config.ring)?;
        let body = Body::new(config.body, world.start);
        Ok(Simulation {
            caster: Caster::new(world),
            camera,
            ring,
            body,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seed,
            time_s: 0.0,
        })
    }

    /// The world.
    pub fn world(&self) -> &World {
        self.caster.world()
    }

    /// The ray caster.
    pub fn caster(&self) -> &Caster {
        &self.caster
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the camera image on `threads` threads (1 or 2) from now on
    /// ([`Camera::set_render_threads`]): the same images.
    pub fn set_render_threads(&mut self, threads: usize) {
        self.camera.set_render_threads(threads);
    }

    /// The robot's true pose.
    pub fn pose(&self) -> Pose {
        self.body.pose()
    }

    /// Simulated time since start or reset, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Whether the last step ended in a collision.
    pub fn collided(&self) -> bool {
        self.body.collided()
    }

    /// Drives the wheels at (`left_mps`, `right_mps`) for `dt_s` simulated seconds.
    pub fn step(&mut self, left_mps: f64, right_mps: f64, dt_s: f64) {
        self.body.step(
            self.caster.world(),
            left_mps,
            right_mps,
            dt_s,
            &mut self.rng,
        );
        if dt_s.is_finite() && dt_s > 0.0 {
            self.time_s += dt_s;
        }
    }

    /// Moves the robot to `pose`, wheels stopped; refused where the robot does not fit.
    pub fn teleport(&mut self, pose: Pose) -> Result<(), SimError> {
        let fits = pose.x_m.is_finite()
            && pose.y_m.is_finite()
            && pose.heading_rad.is_finite()
            && self
                .caster
                .world()
                .is_free(pose.position(), self.body.config().radius_m);
        if !fits {
            return Err(SimError::NotFree {
                x: pose.x_m,
                y: pose.y_m,
            });
        }
        self.body.place(pose);
        Ok(())
    }

    /// Everything that changes as the simulation runs: time, the body, the position in
    /// the random stream. A driver restarted from it goes on exactly where it was.
    pub fn state(&self) -> SimState {
        SimState {
            time_s: self.time_s,
            body: self.body.state(),
            seed: self.seed,
            rng_word_pos: self.rng.get_word_pos(),
        }
    }

    /// Back to a state taken with [`Simulation::state`] of a simulation of the same world
    /// and seed; refused for another seed.
    pub fn restore(&mut self, state: &SimState) -> Result<(), SimError> {
        if state.seed != self.seed {
            return Err(SimError::StateSeed {
                expected: self.seed,
                found: state.seed,
            });
        }
        self.time_s = state.time_s;
        self.body.restore(&state.body);
        self.rng.set_word_pos(state.rng_word_pos);
        Ok(())
    }

    /// Back to the start pose at time zero with the odometry zeroed. The random stream
    /// goes on (a reset is not a new seed).
    pub fn reset(&mut self) {
        let start = self.caster.world().start;
        self.body.place(start);
        self.body.reset_odometry();
        self.time_s = 0.0;
    }

    /// Renders the camera image at the current pose into `image`; pixel noise is drawn
    /// from the simulation's random stream.
    pub fn render_camera(&mut self, image: &mut [u8]) -> Result<(), SimError> {
        let pose = self.body.pose();
        self.render_camera_at(&pose, image)
    }

    /// Renders the camera image at any `pose` into `image`; pixel noise is drawn from the
    /// simulation's random stream.
    pub fn render_camera_at(&mut self, pose: &Pose, image: &mut [u8]) -> Result<(), SimError> {
        let noise_seed = self.rng.random();
        self.camera
            .render_into(&self.caster, pose, noise_seed, image)?;
        Ok(())
    }

    /// Renders camera frame number `frame` at the current pose into `image`. Its pixel
    /// noise depends only on the simulation's seed and `frame`, so rendering a frame
    /// again (a re-send) gives the same image and leaves the random stream untouched.
    pub fn render_frame(&mut self, frame: u64, image: &mut [u8]) -> Result<(), SimError> {
        let pose = self.body.pose();
        let mut mix =
            camera::NoiseStream::new(self.seed ^ frame.wrapping_mul(0xd6e8_feb8_6659_fd93));
        let noise_seed = mix.next_u64();
        self.camera
            .render_into(&self.caster, &pose, noise_seed, image)?;
        Ok(())
    }

    /// The ideal ring view at the current pose.
    pub fn ideal_ring(&mut self) -> Vec<f32> {
        let pose = self.body.pose();
        self.ideal_ring_at(&pose)
    }

    /// The ideal ring view at any `pose`, seen from the camera's height.
    pub fn ideal_ring_at(&mut self, pose: &Pose) -> Vec<f32> {
        let h = self.camera.config().height_m;
        self.ring.render(&self.caster, pose, h)
    }

    /// Reads bumpers, IR and odometry.
    pub fn sense(&mut self) -> SensorState {
        self.body.sense(&self.caster, &mut self.rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn sim(seed: u64) -> Simulation {
        let w = World::parse(
            "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"stripes\"\nfloor_grey = 0.25\nsky_grey = 0.9\n\
             [random_triangles]\ncount = 8\nseed = 4\nsize = [0.05, 0.1]\nheight = [0.05, 0.2]\n\
             grey = [0.1, 0.9]\nclearance = 0.08\n",
            Path::new("t.toml"),
        )
        .expect("world");
        let config = SimConfig {
            camera: CameraConfig {
                noise_sigma: 4.0,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        };
        Simulation::new(w, config, seed).expect("sim")
    }

    fn run(s: &mut Simulation) -> (Vec<u8>, Vec<SensorState>, Pose) {
        let mut img = vec![0u8; s.camera().image_len()];
        let mut sensed = Vec::new();
        for k in 0..200 {
            let turn = if (k / 20) % 2 == 0 { 0.01 } else { -0.02 };
            s.step(0.05 - turn, 0.05 + turn, 0.1);
            sensed.push(s.sense());
        }
        s.render_camera(&mut img).expect("render");
        let mut again = vec![0u8; img.len()];
        s.render_frame(3, &mut again).expect("render");
        let mut third = vec![0u8; img.len()];
        s.render_frame(3, &mut third).expect("render");
        assert_eq!(again, third, "a frame renders the same every time");
        (img, sensed, s.pose())
    }

    #[test]
    fn same_seed_same_run() {
        assert_eq!(run(&mut sim(9)), run(&mut sim(9)));
        assert_ne!(run(&mut sim(9)).0, run(&mut sim(10)).0);
    }

    #[test]
    fn teleport_refuses_occupied_places_and_reset_returns_to_start() {
        let mut s = sim(1);
        assert!(s.teleport(Pose::new(0.01, 0.5, 0.0)).is_err());
        assert!(s.teleport(Pose::new(f64::NAN, 0.5, 0.0)).is_err());
        let start = s.pose();
        s.step(0.05, 0.05, 1.0);
        assert_ne!(s.pose(), start);
        s.reset();
        assert_eq!(s.pose(), start);
        assert_eq!(s.time_s(), 0.0);
        assert_eq!(s.sense().left_odometry_m, 0.0);
    }
}
