//! Going round an obstacle on the way home.
//!
//! Homing drives straight at its goal, and a link learnt while the robot went round an
//! obstacle (an escape between two snapshots, or a wall that kept the robot from taking
//! one) has an obstacle across it. Backing off and turning towards free space, then
//! homing on, sends the robot straight back at the obstacle until the homing budget is
//! spent. So after a contact the robot turns to put the obstacle abeam, on the side that
//! sends it round towards the goal, and follows the obstacle's edge by its IR sensors
//! until the way to the goal is open (as in the "bug" algorithms of motion planning):
//! no sensor within 50° of the home direction sees anything near, and the home direction
//! is in the front half. Only the robot's own senses and the homing vector go into it.
//!
//! Measured on triangles seeds 2 and 4 before this was written (README): every failed
//! try of the link test had run out of budget, 41–47 % of the tries that met an
//! obstacle failed and 0.2–0.5 % of the others.

use std::f64::consts::FRAC_PI_2;

use vg_interfaces::messages::IR_BEARINGS_DEG;

use crate::learner::{Input, LearnerConfig, obstacle_bearing};

/// Seconds of following before the way to the goal is looked at: the robot first moves
/// off the point of contact (≈ 1 cm at the following speed).
const MIN_S: f64 = 0.3;
/// Following speed as a share of the cruising speed: slower, as the robot turns more.
const SPEED: f64 = 0.7;
/// Turn rate while keeping to the edge, as a share of the turn rate on the spot.
const EDGE_TURN: f64 = 0.6;
/// Sensors within this of the home direction must see nothing near for the way to be
/// open, rad (the IR sensors are 35°–55° apart: at least one always looks that way).
const OPEN_CONE_RAD: f64 = 50.0 * std::f64::consts::PI / 180.0;
/// A side reading above this is too close to the edge (≈ 1.7 cm): steer away. Below
/// `ir_near` (≈ 2.8 cm) the edge is lost: steer back towards it (round a corner).
const EDGE_HIGH: u16 = 180;

/// Following an obstacle's edge (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Follow {
    /// +1: the obstacle on the left; −1: on the right.
    side: f64,
    /// When following began (its first step), s.
    since_s: Option<f64>,
}

impl Follow {
    /// At a contact: the turn on the spot (rad, counter-clockwise) that puts the
    /// obstacle abeam, and the following that goes on from there. The obstacle is kept
    /// on the side away from the goal (`goal_rad`, the home direction in the robot
    /// frame, where homing gave one), so that the robot goes round on the goal's side;
    /// without one, on the side that needs the smaller turn.
    pub fn at_contact(input: &Input<'_>, goal_rad: Option<f64>) -> (f64, Follow) {
        let obstacle = obstacle_bearing(input);
        let goal_left = match goal_rad {
            Some(goal) => vg_vision::wrap_pi(goal - obstacle) > 0.0,
            None => obstacle < 0.0,
        };
        let side = if goal_left { -1.0 } else { 1.0 };
        let turn = vg_vision::wrap_pi(obstacle - side * FRAC_PI_2);
        (
            turn,
            Follow {
                side,
                since_s: None,
            },
        )
    }

    /// One frame: the wheel speeds (left, right) that keep to the obstacle's edge, or
    /// `None` once the way to the goal is open or following has lasted the time to
    /// drive 2 t_d at the following speed (round an obstacle up to t_d across).
    pub fn step(
        &mut self,
        input: &Input<'_>,
        goal_rad: Option<f64>,
        config: &LearnerConfig,
    ) -> Option<(f64, f64)> {
        let since = *self.since_s.get_or_insert(input.t_s);
        let speed = SPEED * config.cruise_mps;
        let max_s = 2.0 * config.t_d_m / speed;
        let open = goal_rad.is_some_and(|goal| {
            goal.abs() < FRAC_PI_2
                && input.ir.iter().zip(IR_BEARINGS_DEG).all(|(&r, deg)| {
                    crate::angle_between(deg.to_radians(), goal) > OPEN_CONE_RAD
                        || r < config.ir_near
                })
        });
        let elapsed = input.t_s - since;
        if elapsed > MIN_S && open || elapsed > max_s {
            return None;
        }
        let ir = &input.ir;
        let (v, w) = if crate::learner::blocked_ahead(input, config.ir_escape)
            || ir[2].max(ir[3]) >= 2 * config.ir_near
        {
            // Something ahead: turn away from the edge on the spot.
            (0.0, -self.side * config.turn_rad_s)
        } else {
            let edge = if self.side < 0.0 {
                ir[5].max(ir[4])
            } else {
                ir[0].max(ir[1])
            };
            let w = if edge > EDGE_HIGH {
                -self.side * EDGE_TURN * config.turn_rad_s
            } else if edge < config.ir_near {
                self.side * EDGE_TURN * config.turn_rad_s
            } else {
                0.0
            };
            (speed, w)
        };
        let half = 0.5 * config.wheel_base_m * w;
        Some((v - half, v + half))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::strategy::Strategy;
    use std::f64::consts::PI;
    use vg_interfaces::messages::IR_SENSORS;

    const RING: [f32; 4] = [0.0; 4];

    fn config() -> LearnerConfig {
        LearnerConfig::new(1.0, 0.07, Strategy::parse("brownian").expect("strategy"), 1)
    }

    fn input(t_s: f64, ir: [u16; IR_SENSORS]) -> Input<'static> {
        Input {
            t_s,
            ring: &RING,
            vector: None,
            bumpers: 0,
            ir,
            odometry_m: 0.0,
            odometry_heading_rad: 0.0,
        }
    }

    /// The turn rate of wheel speeds (left, right), rad/s.
    fn rate(c: &LearnerConfig, (l, r): (f64, f64)) -> f64 {
        (r - l) / c.wheel_base_m
    }

    #[test]
    fn the_obstacle_is_put_abeam_on_the_side_away_from_the_goal() {
        // Straight ahead (the two front sensors alike).
        let ahead = input(0.0, [0, 0, 500, 500, 0, 0, 0, 0]);
        // Goal a little to the left: go round by the left, the obstacle on the right.
        let (turn, f) = Follow::at_contact(&ahead, Some(0.2));
        assert!((turn - FRAC_PI_2).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, -1.0);
        // A little to the right: round by the right.
        let (turn, f) = Follow::at_contact(&ahead, Some(-0.2));
        assert!((turn + FRAC_PI_2).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, 1.0);
        // No home vector: the smaller turn. An obstacle 45° to the left is put on the
        // left by turning 45° right.
        let left = input(0.0, [0, 500, 0, 0, 0, 0, 0, 0]);
        let (turn, f) = Follow::at_contact(&left, None);
        assert!((turn + PI / 4.0).abs() < 1e-9, "{turn}");
        assert_eq!(f.side, 1.0);
    }

    #[test]
    fn the_edge_is_kept_between_near_and_too_close() {
        let c = config();
        // Obstacle on the right (side −1), home direction off to the right behind it.
        let mut f = Follow {
            side: -1.0,
            since_s: None,
        };
        let goal = Some(-1.2);
        let at = |t, edge| input(t, [0, 0, 0, 0, 0, edge, 0, 0]);
        // In the band: straight on at the following speed.
        let w = f.step(&at(0.0, 100), goal, &c).unwrap_or_default();
        assert!(rate(&c, w).abs() < 1e-12 && (w.0 - SPEED * c.cruise_mps).abs() < 1e-12);
        // Too close: away from it (left, counter-clockwise).
        assert!(rate(&c, f.step(&at(0.1, 400), goal, &c).unwrap_or_default()) > 0.0);
        // Lost: back towards it (right), round its corner.
        assert!(rate(&c, f.step(&at(0.2, 10), goal, &c).unwrap_or_default()) < 0.0);
        // Something ahead: on the spot, away from the edge.
        let w = f
            .step(&input(0.3, [0, 0, 300, 300, 0, 100, 0, 0]), goal, &c)
            .unwrap_or_default();
        assert!(w.0 + w.1 == 0.0 && rate(&c, w) > 0.0, "{w:?}");
    }

    #[test]
    fn following_ends_when_the_way_home_is_open_and_not_before() {
        let c = config();
        let mut f = Follow {
            side: -1.0,
            since_s: None,
        };
        let edge = [0, 0, 0, 0, 0, 100, 0, 0];
        // The goal ahead and nothing near that way, but just after the contact: on.
        assert!(f.step(&input(1.0, edge), Some(0.1), &c).is_some());
        assert!(
            f.step(&input(1.0 + MIN_S / 2.0, edge), Some(0.1), &c)
                .is_some()
        );
        // The goal's way seen blocked (the right-front sensor, 45° off, within the
        // cone of a goal 20° right): on.
        let blocked = [0, 0, 0, 0, 200, 100, 0, 0];
        assert!(f.step(&input(1.5, blocked), Some(-0.35), &c).is_some());
        // The goal behind: on.
        assert!(f.step(&input(1.6, edge), Some(2.5), &c).is_some());
        // No home vector: on.
        assert!(f.step(&input(1.7, edge), None, &c).is_some());
        // The goal ahead, its way clear (the edge at −90° is outside the cone): done.
        assert!(f.step(&input(1.8, edge), Some(0.1), &c).is_none());
    }

    #[test]
    fn following_ends_after_the_time_to_drive_two_t_d() {
        let c = config();
        let mut f = Follow {
            side: 1.0,
            since_s: None,
        };
        let max_s = 2.0 * c.t_d_m / (SPEED * c.cruise_mps);
        let edge = [100, 0, 0, 0, 0, 0, 0, 0];
        assert!(f.step(&input(10.0, edge), None, &c).is_some());
        assert!(
            f.step(&input(10.0 + 0.99 * max_s, edge), None, &c)
                .is_some()
        );
        assert!(
            f.step(&input(10.0 + 1.01 * max_s, edge), None, &c)
                .is_none()
        );
    }
}
