//! What the simulated robot publishes, shared by `vg-driver-sim` and the Khepera
//! emulator (which plays the camera and the robot, but leaves `robot/sensors` to the
//! Khepera driver).

use std::path::PathBuf;

use vg_interfaces::camera::MirrorCalibration;
use vg_interfaces::messages::{CameraFrame, SensorReading, SimPose};
use vg_interfaces::{Header, StageId, monotonic_ns, topics};
use vg_node::bus::{Bus, BusError, Publisher};
use vg_sim::{CameraConfig, SimConfig, Simulation, World};

use crate::SimDriver;

/// The simulated world and camera, as both simulator processes take them on the
/// command line.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct SimOptions {
    /// World file.
    #[arg(long, default_value = "worlds/triangles.toml")]
    pub world: PathBuf,
    /// Seed of every noise source.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera rate, Hz; in lockstep, simulated time advances 1/rate per frame.
    #[arg(long, default_value_t = 30.0)]
    pub rate_hz: f64,
    /// Camera image size (square), pixels.
    #[arg(long, default_value_t = 256)]
    pub image_size: u32,
    /// Gaussian pixel noise, grey levels.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Sensor tilt from vertical, degrees.
    #[arg(long, default_value_t = 0.0)]
    pub tilt: f64,
    /// Bearing the sensor leans towards, degrees counter-clockwise from the heading.
    #[arg(long, default_value_t = 0.0)]
    pub tilt_bearing: f64,
}

impl SimOptions {
    /// The driver these options describe; a message naming what is wrong otherwise.
    pub fn driver(&self) -> Result<SimDriver, String> {
        let world = World::load(&self.world).map_err(|e| e.to_string())?;
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0) {
            return Err(format!("--rate-hz {} must be in (0, 10000]", self.rate_hz));
        }
        let config = SimConfig {
            camera: CameraConfig {
                width_px: self.image_size,
                height_px: self.image_size,
                mirror: MirrorCalibration::for_square_image(self.image_size),
                noise_sigma: self.noise,
                tilt_deg: self.tilt,
                tilt_bearing_deg: self.tilt_bearing,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        };
        let sim = Simulation::new(world, config, self.seed).map_err(|e| e.to_string())?;
        Ok(SimDriver::new(sim, 1.0 / self.rate_hz))
    }
}

/// The simulator's publishers.
pub struct SimPorts {
    /// camera/frame.
    pub frames: Publisher<CameraFrame>,
    /// sim/pose.
    pub poses: Publisher<SimPose>,
    /// robot/sensors, unless another process (the Khepera driver) publishes them.
    pub sensors: Option<Publisher<SensorReading>>,
    /// The stage named in the frames' first hop.
    pub stage: StageId,
}

impl SimPorts {
    /// Opens the publishers on `bus`.
    pub fn open(bus: &Bus, with_sensors: bool, stage: StageId) -> Result<SimPorts, BusError> {
        Ok(SimPorts {
            frames: bus.publisher(&topics::CAMERA_FRAME)?,
            poses: bus.publisher(&topics::SIM_POSE)?,
            sensors: if with_sensors {
                Some(bus.publisher(&topics::ROBOT_SENSORS)?)
            } else {
                None
            },
            stage,
        })
    }

    /// Publishes the driver's current frame: the image rendered in place, then the
    /// sensors (if this process publishes them) and the pose, all with its sequence
    /// number. `received_ns` is when the input that led to this frame arrived.
    pub fn publish(&self, driver: &mut SimDriver, received_ns: u64) -> anyhow::Result<()> {
        // The source's CPU time is its rendering's: from the capture to the send, on
        // this thread and on the camera's render thread.
        let capture = vg_interfaces::Receipt::now();
        let capture_ns = capture.wall_ns;
        let (w, h) = driver.image_size();
        let seq = driver.seq();
        let mut render = Ok(());
        let mut header = Header::new(seq, capture_ns);
        self.frames.send_frame(w, h, |pixels| {
            render = driver.render_frame(pixels);
            header.push_hop_cpu(
                self.stage,
                received_ns.min(capture_ns),
                monotonic_ns(),
                capture.cpu_us_helped(driver.sim().camera().helper_cpu_ns()),
            );
            header
        })?;
        render.map_err(|e| anyhow::anyhow!("rendering the camera image: {e}"))?;
        if let Some(s) = &self.sensors {
            s.send(driver.sensor_reading(header))?;
        }
        self.poses.send(driver.pose_message(header))?;
        Ok(())
    }
}
