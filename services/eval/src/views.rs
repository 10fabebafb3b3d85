//! Ring views for evaluation: ideal from the world, or rendered through the camera and
//! unwarped, as the robot sees them.

use anyhow::Result;
use vg_interfaces::camera::MirrorCalibration;
use vg_sim::{CameraConfig, Pose, RingConfig, SimConfig, Simulation, World};
use vg_vision::unwarp::{UnwarpConfig, Unwarper};
use vg_vision::view::contrast_stretch;

use vg_node::process::input;

/// How views are made.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewSource {
    /// Ring samples N.
    pub samples: usize,
    /// Render the camera image and unwarp it (otherwise: the ideal ring).
    pub through_camera: bool,
    /// Gaussian pixel noise, grey levels (camera only).
    pub noise: f64,
    /// Sensor tilt, degrees (camera only).
    pub tilt_deg: f64,
    /// σ of each ideal ring sample's Gaussian receptive field in azimuth, degrees
    /// (`None`: half the sample spacing; ideal rings only).
    pub sigma_deg: Option<f64>,
}

impl Default for ViewSource {
    fn default() -> Self {
        ViewSource {
            samples: 72,
            through_camera: false,
            noise: 0.0,
            tilt_deg: 0.0,
            sigma_deg: None,
        }
    }
}

/// Makes views of one world.
#[derive(Debug)]
pub struct ViewMaker {
    sim: Simulation,
    unwarp: Option<Unwarper>,
    image: Vec<u8>,
}

impl ViewMaker {
    /// A view maker for `world`; `seed` drives the pixel noise.
    pub fn new(world: World, source: &ViewSource, seed: u64) -> Result<ViewMaker> {
        let camera = CameraConfig {
            noise_sigma: source.noise,
            tilt_deg: source.tilt_deg,
            mirror: MirrorCalibration::for_square_image(256),
            ..CameraConfig::default()
        };
        let config = SimConfig {
            camera: camera.clone(),
            ring: RingConfig {
                samples: source.samples,
                sigma_deg: source.sigma_deg,
            },
            ..SimConfig::default()
        };
        let sim = Simulation::new(world, config, seed).map_err(|e| input(e.to_string()))?;
        let unwarp = if source.through_camera || source.noise > 0.0 || source.tilt_deg != 0.0 {
            let cfg = UnwarpConfig {
                samples: source.samples,
                ..UnwarpConfig::default()
            };
            Some(
                Unwarper::new(&camera.mirror, camera.width_px, camera.height_px, cfg)
                    .map_err(|e| input(e.to_string()))?,
            )
        } else {
            None
        };
        let image = vec![0u8; sim.camera().image_len()];
        Ok(ViewMaker { sim, unwarp, image })
    }

    /// The world.
    pub fn world(&self) -> &World {
        self.sim.world()
    }

    /// Distance from `pose` to the first wall or obstacle at world azimuth `azimuth_rad`,
    /// m (ground truth, for evaluation).
    pub fn range_m(&self, pose: &Pose, azimuth_rad: f64) -> f64 {
        self.sim.caster().range_m(pose.position(), azimuth_rad)
    }

    /// Whether views go through the camera.
    pub fn through_camera(&self) -> bool {
        self.unwarp.is_some()
    }

    /// The view at `pose`, contrast-stretched to [−1, 1] as the pipeline delivers it.
    pub fn view(&mut self, pose: &Pose) -> Result<Vec<f32>> {
        match &mut self.unwarp {
            Some(u) => {
                self.sim
                    .render_camera_at(pose, &mut self.image)
                    .map_err(|e| input(e.to_string()))?;
                let c = self.sim.camera().config();
                Ok(u.unwarp(&self.image, c.width_px, c.height_px)?)
            }
            None => {
                let mut r = self.sim.ideal_ring_at(pose);
                contrast_stretch(&mut r);
                Ok(r)
            }
        }
    }
}
