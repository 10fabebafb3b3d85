//! The Khepera body: differential drive, collisions, bumpers, IR proximity, odometry.

use nalgebra::Point2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use vg_interfaces::messages::{IR_BEARINGS_DEG, IR_MAX, IR_SENSORS, WHEEL_BASE_M};

use crate::geometry::{Pose, Segment, wrap_pi};
use crate::raycast::Caster;
use crate::world::World;

/// How the body is built.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyConfig {
    /// Radius of the round body, m (Khepera: 55 mm diameter).
    pub radius_m: f64,
    /// Distance between the wheels' contact points, m.
    pub wheel_base_m: f64,
    /// Wheel speed limit, m/s; commands are clamped to it.
    pub max_wheel_speed_mps: f64,
    /// Distance over which the IR reading falls by 1/e, m.
    pub ir_decay_m: f64,
    /// Standard deviation of IR noise, Khepera units.
    pub ir_noise: f64,
    /// Relative standard deviation of odometry slip per step.
    pub odometry_noise: f64,
    /// A bumper sector reports contact within this gap, m.
    pub bumper_margin_m: f64,
}

impl Default for BodyConfig {
    fn default() -> Self {
        BodyConfig {
            radius_m: 0.0275,
            wheel_base_m: WHEEL_BASE_M,
            max_wheel_speed_mps: 0.2,
            ir_decay_m: 0.01,
            ir_noise: 3.0,
            odometry_noise: 0.01,
            bumper_margin_m: 0.001,
        }
    }
}

/// What the body's sensors read.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorState {
    /// Bit i: bumper sector i (of 8, counter-clockwise from the front) in contact.
    pub bumpers: u8,
    /// IR proximity, Khepera units (0…1023).
    pub ir: [u16; IR_SENSORS],
    /// Left wheel travel since start or reset, m (with slip noise).
    pub left_odometry_m: f64,
    /// Right wheel travel, m.
    pub right_odometry_m: f64,
    /// Left wheel speed over the last step, m/s.
    pub left_speed_mps: f64,
    /// Right wheel speed over the last step, m/s.
    pub right_speed_mps: f64,
}

/// What of a [`Body`] changes as it moves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BodyState {
    /// x (m), y (m), heading (rad).
    pub pose: [f64; 3],
    /// Left and right wheel odometry, m.
    pub odometry_m: [f64; 2],
    /// Left and right wheel speeds, m/s.
    pub speed_mps: [f64; 2],
    /// Whether the last step collided.
    pub collided: bool,
}

/// The body's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    config: BodyConfig,
    pose: Pose,
    left_odometry_m: f64,
    right_odometry_m: f64,
    left_speed_mps: f64,
    right_speed_mps: f64,
    collided: bool,
}

impl Body {
    /// A body at `pose`.
    pub fn new(config: BodyConfig, pose: Pose) -> Body {
        Body {
            config,
            pose,
            left_odometry_m: 0.0,
            right_odometry_m: 0.0,
            left_speed_mps: 0.0,
            right_speed_mps: 0.0,
            collided: false,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &BodyConfig {
        &self.config
    }

    /// The true pose.
    pub fn pose(&self) -> Pose {
        self.pose
    }

    /// Whether the last step was stopped by a collision.
    pub fn collided(&self) -> bool {
        self.collided
    }

    /// Puts the body at `pose` with its wheels stopped; odometry is kept.
    pub fn place(&mut self, pose: Pose) {
        self.pose = pose;
        self.left_speed_mps = 0.0;
        self.right_speed_mps = 0.0;
        self.collided = false;
    }

    /// Everything that changes as the body moves, to carry it across a restart.
    pub fn state(&self) -> BodyState {
        BodyState {
            pose: [self.pose.x_m, self.pose.y_m, self.pose.heading_rad],
            odometry_m: [self.left_odometry_m, self.right_odometry_m],
            speed_mps: [self.left_speed_mps, self.right_speed_mps],
            collided: self.collided,
        }
    }

    /// Back to a state taken with [`Body::state`].
    pub fn restore(&mut self, state: &BodyState) {
        self.pose = Pose::new(state.pose[0], state.pose[1], state.pose[2]);
        [self.left_odometry_m, self.right_odometry_m] = state.odometry_m;
        [self.left_speed_mps, self.right_speed_mps] = state.speed_mps;
        self.collided = state.collided;
    }

    /// Zeroes the odometry.
    pub fn reset_odometry(&mut self) {
        self.left_odometry_m = 0.0;
        self.right_odometry_m = 0.0;
    }

    /// Drives the wheels at (`left`, `right`) m/s for `dt` s. The body stops where it
    /// would first touch a wall or an obstacle; it never passes through one.
    pub fn step(&mut self, world: &World, left: f64, right: f64, dt: f64, rng: &mut ChaCha8Rng) {
        let vmax = self.config.max_wheel_speed_mps;
        let clamp = |v: f64| {
            if v.is_finite() {
                v.clamp(-vmax, vmax)
            } else {
                0.0
            }
        };
        let (l, r) = (clamp(left), clamp(right));
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let v = 0.5 * (l + r);
        let w = (r - l) / self.config.wheel_base_m;
        let radius = self.config.radius_m;
        // Sub-steps short enough that no obstacle can be jumped over.
        let travel = v.abs() * dt;
        let n = ((travel / (0.25 * radius)).ceil() as usize).clamp(1, 10_000);
        let h = dt / n as f64;
        let mut done = 0.0;
        self.collided = false;
        for _ in 0..n {
            let next = integrate(self.pose, v, w, h);
            if world.is_free(next.position(), radius) {
                self.pose = next;
                done += h;
                continue;
            }
            // Bisect for the last free fraction of this sub-step.
            let (mut lo, mut hi) = (0.0, h);
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                if world.is_free(integrate(self.pose, v, w, mid).position(), radius) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            self.pose = integrate(self.pose, v, w, lo);
            done += lo;
            // Turning on the spot is always possible for a round body.
            self.pose.heading_rad = wrap_pi(self.pose.heading_rad + w * (h - lo));
            self.collided = true;
            break;
        }
        let slip = |rng: &mut ChaCha8Rng| {
            1.0 + self.config.odometry_noise * (rng.random::<f64>() * 2.0 - 1.0) * 3f64.sqrt()
        };
        let (sl, sr) = (slip(rng), slip(rng));
        let (dl, dr) = if self.collided {
            // Wheels stall against the obstacle; they only turned while moving freely,
            // plus the in-place turn after contact.
            let turn = 0.5 * self.config.wheel_base_m * w * (dt - done);
            (l * done - turn, r * done + turn)
        } else {
            (l * dt, r * dt)
        };
        self.left_odometry_m += dl * sl;
        self.right_odometry_m += dr * sr;
        self.left_speed_mps = dl / dt;
        self.right_speed_mps = dr / dt;
    }

    /// Reads bumpers, IR and odometry; IR noise is drawn from `rng`.
    pub fn sense(&self, caster: &Caster, rng: &mut ChaCha8Rng) -> SensorState {
        let world = caster.world();
        let p = self.pose.position();
        let radius = self.config.radius_m;
        let mut bumpers = 0u8;
        for c in contacts(world, p, radius + self.config.bumper_margin_m) {
            let bearing = wrap_pi((c - p).y.atan2((c - p).x) - self.pose.heading_rad);
            let sector = ((bearing.rem_euclid(std::f64::consts::TAU) + std::f64::consts::PI / 8.0)
                / (std::f64::consts::PI / 4.0)) as usize
                % 8;
            bumpers |= 1 << sector;
        }
        let mut ir = [0u16; IR_SENSORS];
        for (k, deg) in IR_BEARINGS_DEG.iter().enumerate() {
            // Three rays across the sensor's cone; the strongest return counts.
            let mut best: f64 = 0.0;
            for spread in [-12.0f64, 0.0, 12.0] {
                let b = self.pose.heading_rad + (deg + spread).to_radians();
                let d = caster.range_m(p, b) - radius;
                let weight = if spread == 0.0 { 1.0 } else { 0.7 };
                best = best
                    .max(weight * f64::from(IR_MAX) * (-d.max(0.0) / self.config.ir_decay_m).exp());
            }
            let noisy =
                best + self.config.ir_noise * (rng.random::<f64>() * 2.0 - 1.0) * 3f64.sqrt();
            ir[k] = noisy.round().clamp(0.0, f64::from(IR_MAX)) as u16;
        }
        SensorState {
            bumpers,
            ir,
            left_odometry_m: self.left_odometry_m,
            right_odometry_m: self.right_odometry_m,
            left_speed_mps: self.left_speed_mps,
            right_speed_mps: self.right_speed_mps,
        }
    }
}

/// Exact differential-drive motion for `t` s at forward speed `v` and turn rate `w`.
fn integrate(p: Pose, v: f64, w: f64, t: f64) -> Pose {
    let th = p.heading_rad;
    if w.abs() < 1e-9 {
        Pose::new(p.x_m + v * t * th.cos(), p.y_m + v * t * th.sin(), th)
    } else {
        let th2 = th + w * t;
        let rr = v / w;
        Pose::new(
            p.x_m + rr * (th2.sin() - th.sin()),
            p.y_m - rr * (th2.cos() - th.cos()),
            wrap_pi(th2),
        )
    }
}

/// Points of walls and obstacles within `reach` of `p`.
fn contacts(world: &World, p: Point2<f64>, reach: f64) -> Vec<Point2<f64>> {
    let mut out = Vec::new();
    let walls = [
        Point2::new(p.x, 0.0),
        Point2::new(world.width_m, p.y),
        Point2::new(p.x, world.depth_m),
        Point2::new(0.0, p.y),
    ];
    out.extend(walls.into_iter().filter(|w| (w - p).norm() <= reach));
    for o in &world.obstacles {
        for e in o.edges() {
            let c = Segment::closest_point(&e, p);
            if (c - p).norm() <= reach {
                out.push(c);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use std::path::Path;

    fn world() -> World {
        World::parse(
            r#"
[arena]
width = 1.0
depth = 1.0
wall_height = 0.3
wall_grey = 0.5
wall_texture = "plain"
floor_grey = 0.25
sky_grey = 0.9
[[obstacle]]
vertices = [[0.6,0.4],[0.62,0.4],[0.62,0.6],[0.6,0.6]]
height = 0.1
grey = 0.5
"#,
            Path::new("t.toml"),
        )
        .expect("world")
    }

    #[test]
    fn straight_and_turning_motion() {
        let w = world();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut b = Body::new(BodyConfig::default(), Pose::new(0.2, 0.2, 0.0));
        b.step(&w, 0.05, 0.05, 2.0, &mut rng);
        assert!((b.pose().x_m - 0.3).abs() < 1e-9);
        assert!(!b.collided());
        // Opposite wheels turn on the spot: ω = 2v / base.
        let mut b = Body::new(BodyConfig::default(), Pose::new(0.2, 0.2, 0.0));
        b.step(&w, -0.01, 0.01, 1.0, &mut rng);
        assert!((b.pose().heading_rad - 0.02 / 0.053).abs() < 1e-9);
        assert!((b.pose().x_m - 0.2).abs() < 1e-12);
    }

    #[test]
    fn a_thin_obstacle_stops_the_body_and_presses_the_front_bumper() {
        let w = world();
        let c = Caster::new(w.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut b = Body::new(BodyConfig::default(), Pose::new(0.3, 0.5, 0.0));
        // One long step at full speed: 0.2 m/s for 3 s would cross the 2 cm obstacle.
        b.step(&w, 0.2, 0.2, 3.0, &mut rng);
        assert!(b.collided());
        let x = b.pose().x_m;
        assert!(
            x < 0.6 - 0.0275 + 1e-6 && x > 0.6 - 0.0275 - 1e-4,
            "x = {x}"
        );
        let s = b.sense(&c, &mut rng);
        assert_eq!(s.bumpers & 1, 1, "front sector");
        assert_eq!(
            s.bumpers & !0b1000_0011,
            0,
            "only front sectors: {:08b}",
            s.bumpers
        );
        // The front IR sensors see the obstacle at contact, the back ones nothing.
        assert!(s.ir[2] > 900 && s.ir[3] > 900, "{:?}", s.ir);
        assert!(s.ir[6] < 30 && s.ir[7] < 30, "{:?}", s.ir);
    }

    #[test]
    fn never_through_a_wall() {
        let w = world();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut b = Body::new(BodyConfig::default(), Pose::new(0.5, 0.1, -1.5));
        for _ in 0..200 {
            b.step(&w, 0.2, 0.17, 0.1, &mut rng);
            assert!(
                w.is_free(b.pose().position(), 0.0275 - 1e-9),
                "{:?}",
                b.pose()
            );
        }
    }

    #[test]
    fn ir_range_is_a_few_centimetres() {
        let w = world();
        let c = Caster::new(w.clone());
        let rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = BodyConfig {
            ir_noise: 0.0,
            ..BodyConfig::default()
        };
        let reading = |gap: f64| {
            let b = Body::new(cfg.clone(), Pose::new(0.6 - 0.0275 - gap, 0.5, 0.0));
            b.sense(&c, &mut rng.clone()).ir[2]
        };
        assert!(reading(0.005) > reading(0.02));
        assert!(reading(0.02) > reading(0.04));
        assert!(reading(0.08) < 5, "{}", reading(0.08));
    }
}
