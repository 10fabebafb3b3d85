//! The simulation driver's behaviour, without the bus: one simulated robot stepped frame
//! by frame. The `vg-driver-sim` process moves samples between iceoryx2 and a
//! [`SimDriver`]; the in-process harness calls the same functions directly, so both run
//! the robot identically.
//!
//! ```
//! use std::path::Path;
//! use vg_driver_sim::SimDriver;
//! use vg_sim::{SimConfig, Simulation, World};
//!
//! let world = World::parse(
//!     "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
//!      wall_texture = \"plain\"\nfloor_grey = 0.25\nsky_grey = 0.9\n",
//!     Path::new("example.toml"),
//! )?;
//! let mut driver = SimDriver::new(Simulation::new(world, SimConfig::default(), 1)?, 1.0 / 30.0);
//! let mut image = vec![0u8; driver.image_len()];
//! driver.render_frame(&mut image)?;
//! assert_eq!(driver.seq(), 0);
//! driver.advance(0.05, 0.05);
//! assert_eq!(driver.seq(), 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod bus;

use vg_interfaces::codec::{CodecError, FileKind, StateFile, read_state};
use vg_interfaces::messages::{SimCommand, SimControlRequest, SimControlResponse, SimPose};
use vg_interfaces::{Header, messages::SensorReading};
use vg_sim::{Pose, SensorState, SimError, SimState, Simulation};

/// The driver's state file: what a restarted driver needs to go on where it was.
pub const STATE_FILE: FileKind = FileKind {
    magic: *b"VGSIMST\0",
    version: 1,
    what: "simulator state",
};

/// What [`STATE_FILE`] holds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriverState {
    /// The current frame's sequence number.
    pub seq: u64,
    /// Whether simulated time is paused.
    pub paused: bool,
    /// The simulation.
    pub sim: SimState,
    /// The sensors as last read (reading them again would draw noise anew).
    pub sensors: SensorState,
}

/// Wheels stop when no motion command has arrived for this long (realtime clock).
pub const DEADMAN_MS: u64 = 250;

/// The wheel commands of one realtime frame period, turned into timed segments: each
/// command drives the wheels from its arrival until the next command or until
/// [`DEADMAN_MS`] after it arrived, whichever is first; after that the wheels stand.
#[derive(Debug, Clone, Default)]
pub struct WheelTimeline {
    current: (f64, f64),
    /// Seconds (on the caller's clock) until which `current` may drive the wheels.
    valid_until_s: f64,
    segments: Vec<(f64, f64, f64)>,
    at_s: f64,
}

impl WheelTimeline {
    /// A timeline at time `now_s` with the wheels standing.
    pub fn new(now_s: f64) -> WheelTimeline {
        WheelTimeline {
            at_s: now_s,
            valid_until_s: f64::NEG_INFINITY,
            ..WheelTimeline::default()
        }
    }

    fn run_until(&mut self, t_s: f64) {
        if t_s <= self.at_s {
            return;
        }
        let moving_end = self.valid_until_s.clamp(self.at_s, t_s);
        let (l, r) = self.current;
        if moving_end > self.at_s {
            self.segments.push((l, r, moving_end - self.at_s));
        }
        if t_s > moving_end {
            self.segments.push((0.0, 0.0, t_s - moving_end));
        }
        self.at_s = t_s;
    }

    /// A command (left, right m/s) arrived at `t_s`.
    pub fn command(&mut self, t_s: f64, left_mps: f64, right_mps: f64) {
        self.run_until(t_s);
        self.current = (left_mps, right_mps);
        self.valid_until_s = t_s + DEADMAN_MS as f64 / 1000.0;
    }

    /// The segments from the last frame up to `now_s`; the next period starts there.
    pub fn frame(&mut self, now_s: f64) -> Vec<(f64, f64, f64)> {
        self.run_until(now_s);
        std::mem::take(&mut self.segments)
    }
}

/// One simulated robot advanced one camera frame at a time.
#[derive(Debug, Clone)]
pub struct SimDriver {
    sim: Simulation,
    seq: u64,
    dt_s: f64,
    paused: bool,
    sensors: SensorState,
}

impl SimDriver {
    /// A driver stepping `sim` by `dt_s` simulated seconds per frame.
    pub fn new(mut sim: Simulation, dt_s: f64) -> SimDriver {
        let sensors = sim.sense();
        SimDriver {
            sim,
            seq: 0,
            dt_s,
            paused: false,
            sensors,
        }
    }

    /// The driver's state, to be saved and restored across a restart.
    pub fn state(&self) -> DriverState {
        DriverState {
            seq: self.seq,
            paused: self.paused,
            sim: self.sim.state(),
            sensors: self.sensors,
        }
    }

    /// Goes on from a saved state (of a driver of the same world and seed).
    pub fn restore(&mut self, state: &DriverState) -> Result<(), SimError> {
        self.sim.restore(&state.sim)?;
        self.seq = state.seq;
        self.paused = state.paused;
        self.sensors = state.sensors;
        Ok(())
    }

    /// Saves the state in `file` (whole or not at all; survives this process dying).
    pub fn save_state(&self, file: &mut StateFile) -> Result<(), CodecError> {
        file.save(&self.state())
    }

    /// Reads the last state [`SimDriver::save_state`] saved at `path`, if any.
    pub fn load_state(path: &std::path::Path) -> Result<Option<DriverState>, CodecError> {
        read_state(&STATE_FILE, path)
    }

    /// Sequence number of the current frame.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Simulated seconds per frame.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Whether the driver is paused (it then publishes no new frames).
    pub fn paused(&self) -> bool {
        self.paused
    }

    /// The simulation.
    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    /// The simulation, mutably (evaluation: ideal views, teleports).
    pub fn sim_mut(&mut self) -> &mut Simulation {
        &mut self.sim
    }

    /// The current frame's sensor state.
    pub fn sensors(&self) -> &SensorState {
        &self.sensors
    }

    /// Bytes of one camera image.
    pub fn image_len(&self) -> usize {
        self.sim.camera().image_len()
    }

    /// Camera image size (width, height), pixels.
    pub fn image_size(&self) -> (u32, u32) {
        let c = self.sim.camera().config();
        (c.width_px, c.height_px)
    }

    /// Renders the current frame's camera image into `image`. Rendering the same frame
    /// twice gives the same image.
    pub fn render_frame(&mut self, image: &mut [u8]) -> Result<(), SimError> {
        self.sim.render_frame(self.seq, image)
    }

    /// The current frame's sensor reading as a message.
    pub fn sensor_reading(&self, header: Header) -> SensorReading {
        let s = &self.sensors;
        SensorReading {
            header,
            bumpers: s.bumpers,
            reserved: [0; 7],
            ir_proximity: s.ir,
            left_odometry_m: s.left_odometry_m,
            right_odometry_m: s.right_odometry_m,
            left_speed_mps: s.left_speed_mps as f32,
            right_speed_mps: s.right_speed_mps as f32,
        }
    }

    /// The current frame's ground-truth pose as a message.
    pub fn pose_message(&self, header: Header) -> SimPose {
        let p = self.sim.pose();
        SimPose {
            header,
            x_m: p.x_m,
            y_m: p.y_m,
            heading_rad: p.heading_rad,
            sim_time_s: self.sim.time_s(),
            collided: u8::from(self.sim.collided()),
            reserved: [0; 7],
        }
    }

    /// Applies the motion command answering the current frame for one frame period and
    /// moves on to the next frame.
    pub fn advance(&mut self, left_mps: f64, right_mps: f64) {
        self.advance_by(left_mps, right_mps, self.dt_s);
    }

    /// As [`SimDriver::advance`], for `dt_s` simulated seconds (realtime clock: the wall
    /// time since the last frame).
    pub fn advance_by(&mut self, left_mps: f64, right_mps: f64, dt_s: f64) {
        self.advance_piecewise(&[(left_mps, right_mps, dt_s)]);
    }

    /// Advances through `segments` of (left m/s, right m/s, seconds) in order, then
    /// moves on to the next frame: a realtime frame period in which commands arrived or
    /// the deadman stopped the wheels part way.
    pub fn advance_piecewise(&mut self, segments: &[(f64, f64, f64)]) {
        for &(l, r, dt) in segments {
            if dt > 0.0 {
                self.sim.step(l, r, dt);
            }
        }
        self.seq += 1;
        self.sensors = self.sim.sense();
    }

    /// Carries out a `sim/control` request.
    pub fn control(&mut self, req: &SimControlRequest) -> SimControlResponse {
        let ok = match SimCommand::from_u32(req.command) {
            Some(SimCommand::Query) => true,
            Some(SimCommand::Teleport) => {
                let done = self
                    .sim
                    .teleport(Pose::new(req.x_m, req.y_m, req.heading_rad))
                    .is_ok();
                if done {
                    self.sensors = self.sim.sense();
                }
                done
            }
            Some(SimCommand::Reset) => {
                self.sim.reset();
                self.sensors = self.sim.sense();
                true
            }
            Some(SimCommand::Pause) => {
                self.paused = true;
                true
            }
            Some(SimCommand::Resume) => {
                self.paused = false;
                true
            }
            None => false,
        };
        let p = self.sim.pose();
        SimControlResponse {
            ok: u8::from(ok),
            paused: u8::from(self.paused),
            reserved: [0; 6],
            next_seq: self.seq,
            x_m: p.x_m,
            y_m: p.y_m,
            heading_rad: p.heading_rad,
            sim_time_s: self.sim.time_s(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use vg_sim::{SimConfig, World};

    fn driver() -> SimDriver {
        let w = World::parse(
            "[arena]\nwidth = 1.0\ndepth = 1.0\nwall_height = 0.3\nwall_grey = 0.5\n\
             wall_texture = \"stripes\"\nfloor_grey = 0.25\nsky_grey = 0.9\n",
            Path::new("t.toml"),
        )
        .expect("world");
        SimDriver::new(
            Simulation::new(w, SimConfig::default(), 3).expect("sim"),
            0.1,
        )
    }

    #[test]
    fn control_requests() {
        let mut d = driver();
        let r = d.control(&SimControlRequest::teleport(0.2, 0.3, 1.0));
        assert_eq!(r.ok, 1);
        assert_eq!((r.x_m, r.y_m, r.heading_rad), (0.2, 0.3, 1.0));
        let r = d.control(&SimControlRequest::teleport(0.0, 0.3, 1.0));
        assert_eq!(r.ok, 0, "inside the wall");
        assert_eq!(
            d.control(&SimControlRequest::simple(SimCommand::Pause))
                .paused,
            1
        );
        assert!(d.paused());
        assert_eq!(
            d.control(&SimControlRequest::simple(SimCommand::Resume))
                .paused,
            0
        );
        d.advance(0.05, 0.05);
        let r = d.control(&SimControlRequest::simple(SimCommand::Reset));
        assert_eq!((r.x_m, r.y_m, r.sim_time_s), (0.5, 0.5, 0.0));
        assert_eq!(r.next_seq, 1, "a reset does not rewind sequence numbers");
        let bad = SimControlRequest {
            command: 99,
            ..SimControlRequest::simple(SimCommand::Query)
        };
        assert_eq!(d.control(&bad).ok, 0);
    }

    #[test]
    fn the_deadman_cuts_a_command_off_250_ms_after_it_arrived() {
        let mut t = WheelTimeline::new(0.0);
        assert_eq!(t.frame(0.1), vec![(0.0, 0.0, 0.1)]);
        t.command(0.15, 0.1, 0.1);
        let seg = t.frame(0.2);
        assert_eq!(seg.len(), 2);
        assert!((seg[0].2 - 0.05).abs() < 1e-12 && seg[0].0 == 0.0);
        assert!((seg[1].2 - 0.05).abs() < 1e-12 && seg[1].0 == 0.1);
        // Runs until 0.15 + 0.25 = 0.4, then stands.
        let seg = t.frame(0.5);
        let moving: f64 = seg.iter().filter(|s| s.0 != 0.0).map(|s| s.2).sum();
        assert!((moving - 0.2).abs() < 1e-12, "{seg:?}");
        // A fresh command each period keeps the wheels turning all the time.
        let mut t = WheelTimeline::new(0.0);
        for k in 0..10 {
            t.command(k as f64 * 0.1 + 0.01, 0.05, 0.05);
        }
        let seg = t.frame(1.0);
        let moving: f64 = seg.iter().filter(|s| s.0 != 0.0).map(|s| s.2).sum();
        assert!((moving - 0.99).abs() < 1e-12);
    }

    #[test]
    fn frames_advance_time_and_sequence() {
        let mut d = driver();
        for _ in 0..10 {
            d.advance(0.05, 0.05);
        }
        assert_eq!(d.seq(), 10);
        let p = d.pose_message(Header::new(10, 0));
        assert!((p.sim_time_s - 1.0).abs() < 1e-9);
        assert!((p.x_m - 0.55).abs() < 1e-9);
        let s = d.sensor_reading(Header::new(10, 0));
        assert!(s.left_odometry_m > 0.04 && s.left_odometry_m < 0.06);
    }
}
