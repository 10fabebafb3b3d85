//! The calibration phase: the robot drives the paper's classifier protocol itself,
//! before exploring, in the same deployment, and learns its "close" classifier from
//! what its own camera saw.
//!
//! The protocol (the paper's Fig. 2, "Learning the classifier"): straight segments in
//! random directions, each of a length drawn uniformly from [0, 2 t_d], a snapshot after
//! each. Two snapshots are "close" when they were taken less than t_d apart. The
//! distance between two snapshots is what the robot's odometry says — the segment's
//! length at cruise speed for consecutive snapshots, the dead-reckoned displacement for
//! snapshots further apart — never the true pose: the drive's input has none.
//!
//! Pairs: each segment's two ends (the paper's pair) and its start with the snapshot
//! 2…[`SPAN`] segments on. The paper's pairs are never more than 2 t_d apart, but during
//! exploration the classifier judges nodes anywhere, and views repeat far apart (the
//! paper's Fig. 1); the longer pairs teach it that. A segment that meets an obstacle
//! ends there (its snapshot is taken where it stopped), and the robot backs off and
//! turns away before the next one.
//!
//! ```
//! use vg_graph::drive::{Drive, DriveStep};
//! use vg_graph::{Input, LearnerConfig, Strategy};
//!
//! let learner = LearnerConfig::new(0.1, 0.07, Strategy::parse("default")?, 1);
//! let mut drive = Drive::new(&learner, 5, false);
//! let ring = [0.5f32; 8];
//! let (mut odometry_m, mut heading) = (0.0, 0.0);
//! for k in 0..10_000 {
//!     let input = Input {
//!         t_s: k as f64 * 0.1,
//!         ring: &ring,
//!         vector: None,
//!         bumpers: 0,
//!         ir: [0; 8],
//!         odometry_m,
//!         odometry_heading_rad: heading,
//!     };
//!     let DriveStep { left_mps, right_mps, done } = drive.step(&input);
//!     if done {
//!         break;
//!     }
//!     // An ideal body: the wheels move as commanded for 0.1 s.
//!     odometry_m += 0.05 * (left_mps + right_mps);
//!     heading += 0.1 * (right_mps - left_mps) / learner.wheel_base_m;
//! }
//! assert!(drive.is_done());
//! assert_eq!(drive.snapshots(), 5 + vg_graph::drive::SPAN + 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vg_vision::classifier::features;
use vg_vision::homing::HomingGrid;
use vg_vision::view::aligned_distance;

use crate::calibration::{Calibration, CalibrationError};
use crate::learner::{Input, LearnerConfig, blocked_ahead};

/// Longest span, in segments, of the multi-segment pairs.
pub const SPAN: usize = 20;

/// Segments the loop drives by default: two pairs each, 2000 pairs (about 3000
/// simulated seconds in the default arena). With 500 the learned classifier (190
/// weights) saw too few pairs, and graphs in the hall split into components.
pub const DEFAULT_SEGMENTS: usize = 1000;

/// One frame's wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveStep {
    /// Left wheel, m/s.
    pub left_mps: f64,
    /// Right wheel, m/s.
    pub right_mps: f64,
    /// Every snapshot is taken: the calibration can be trained.
    pub done: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Leg {
    /// Take the first snapshot where the robot stands.
    Start,
    /// Turning on the spot to an odometric heading, then a straight segment.
    Turn { heading_rad: f64, length_m: f64 },
    /// A straight segment: `length_m` from odometry `from_m`, given up at `until_s`.
    Straight {
        length_m: f64,
        from_m: f64,
        until_s: f64,
    },
    /// Backing off an obstacle until `until_s`, then a turn away from it.
    Backup { until_s: f64 },
    /// All snapshots taken.
    Done,
}

/// The calibration drive as a step function: one call per frame, the wheels out; the
/// snapshots and their odometric positions kept for [`Drive::calibration`].
#[derive(Debug, Clone)]
pub struct Drive {
    t_d_m: f64,
    cruise_mps: f64,
    turn_rad_s: f64,
    wheel_base_m: f64,
    ir_escape: u16,
    backup_s: f64,
    segments: usize,
    learned: bool,
    seed: u64,
    rng: ChaCha8Rng,
    leg: Leg,
    views: Vec<Vec<f32>>,
    positions: Vec<[f64; 2]>,
    /// Dead reckoning: position from odometry, and the last odometry read.
    at: [f64; 2],
    last: Option<(f64, f64)>,
    prev_t: Option<f64>,
}

impl Drive {
    /// A drive of `segments` segments (and [`SPAN`] more, so that every segment has its
    /// long pair) with the robot's settings in `learner` (t_d, speeds, obstacle
    /// thresholds, seed); `learned` trains the learned classifier beside the threshold.
    pub fn new(learner: &LearnerConfig, segments: usize, learned: bool) -> Drive {
        Drive {
            t_d_m: learner.t_d_m,
            cruise_mps: learner.cruise_mps,
            turn_rad_s: learner.turn_rad_s,
            wheel_base_m: learner.wheel_base_m,
            ir_escape: learner.ir_escape,
            backup_s: learner.backup_s,
            segments,
            learned,
            seed: learner.seed,
            rng: ChaCha8Rng::seed_from_u64(learner.seed ^ 0xca11_b7a7_e000_0001),
            leg: Leg::Start,
            views: Vec::new(),
            positions: Vec::new(),
            at: [0.0, 0.0],
            last: None,
            prev_t: None,
        }
    }

    /// Snapshots taken so far.
    pub fn snapshots(&self) -> usize {
        self.views.len()
    }

    /// Snapshots the drive takes in all.
    pub fn snapshots_needed(&self) -> usize {
        self.segments + SPAN + 1
    }

    /// Whether every snapshot is taken.
    pub fn is_done(&self) -> bool {
        self.leg == Leg::Done
    }

    /// Steps one frame.
    pub fn step(&mut self, input: &Input<'_>) -> DriveStep {
        self.reckon(input);
        let dt = self.prev_t.map_or(0.0, |p| (input.t_s - p).max(0.0));
        self.prev_t = Some(input.t_s);
        let (mut left, mut right) = (0.0, 0.0);
        self.leg = match self.leg {
            Leg::Start => self.snapshot(input),
            Leg::Done => Leg::Done,
            Leg::Turn {
                heading_rad,
                length_m,
            } => {
                let remaining = vg_vision::wrap_pi(heading_rad - input.odometry_heading_rad);
                if remaining.abs() <= 0.5 * self.turn_rad_s * dt.max(1e-3) {
                    // Facing the new direction: the segment starts here, this frame.
                    left = self.cruise_mps;
                    right = self.cruise_mps;
                    Leg::Straight {
                        length_m,
                        from_m: input.odometry_m,
                        until_s: input.t_s + 3.0 * length_m / self.cruise_mps + 5.0,
                    }
                } else {
                    let half = 0.5 * self.wheel_base_m * self.turn_rad_s * remaining.signum();
                    left = -half;
                    right = half;
                    self.leg
                }
            }
            Leg::Straight {
                length_m,
                from_m,
                until_s,
            } => {
                let blocked = blocked_ahead(input, self.ir_escape);
                if input.odometry_m - from_m >= length_m || blocked || input.t_s >= until_s {
                    let next = self.snapshot(input);
                    if blocked && next != Leg::Done {
                        Leg::Backup {
                            until_s: input.t_s + self.backup_s,
                        }
                    } else {
                        next
                    }
                } else {
                    left = self.cruise_mps;
                    right = self.cruise_mps;
                    self.leg
                }
            }
            Leg::Backup { until_s } => {
                if input.t_s >= until_s {
                    // Away from the obstacle: a direction in the back half.
                    let turn = self.rng.random_range(0.5 * PI..1.5 * PI);
                    self.turn(input, turn)
                } else {
                    left = -self.cruise_mps;
                    right = -self.cruise_mps;
                    self.leg
                }
            }
        };
        DriveStep {
            left_mps: left,
            right_mps: right,
            done: self.leg == Leg::Done,
        }
    }

    /// Dead reckoning from the wheels' odometry (the mean heading over the step).
    fn reckon(&mut self, input: &Input<'_>) {
        if let Some((m, h)) = self.last {
            let d = input.odometry_m - m;
            let mid = 0.5 * (h + input.odometry_heading_rad);
            self.at[0] += d * mid.cos();
            self.at[1] += d * mid.sin();
        }
        self.last = Some((input.odometry_m, input.odometry_heading_rad));
    }

    /// Takes a snapshot here; the next leg is a turn to a random direction, or the end.
    fn snapshot(&mut self, input: &Input<'_>) -> Leg {
        self.views.push(input.ring.to_vec());
        self.positions.push(self.at);
        if self.views.len() >= self.snapshots_needed() {
            return Leg::Done;
        }
        let turn = self.rng.random_range(-PI..PI);
        self.turn(input, turn)
    }

    fn turn(&mut self, input: &Input<'_>, by: f64) -> Leg {
        let length_m = self.rng.random_range(0.0..=2.0 * self.t_d_m);
        Leg::Turn {
            heading_rad: vg_vision::wrap_pi(input.odometry_heading_rad + by),
            length_m,
        }
    }

    /// The classifiers trained on the snapshots' pairs (the threshold, and the learned
    /// one if asked for), labelled by odometry.
    pub fn calibration(&self) -> Result<Calibration, CalibrationError> {
        let n = self.views.len();
        if n < 3 {
            return Err(CalibrationError::View(format!(
                "{n} snapshots are too few to calibrate"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x5eed_ca11);
        let samples = self.views[0].len();
        let grid = HomingGrid::for_ring(samples);
        let (mut d, mut rows, mut close) = (Vec::new(), Vec::new(), Vec::new());
        let view_error = |e: &dyn std::fmt::Display| CalibrationError::View(e.to_string());
        for i in 0..self.segments.min(n - 2) {
            let far = (i + rng.random_range(2..=SPAN)).min(n - 1);
            for j in [i + 1, far] {
                let (a, b) = (&self.views[i], &self.views[j]);
                d.push(f64::from(
                    aligned_distance(a, b).map_err(|e| view_error(&e))?.0,
                ));
                if self.learned {
                    rows.push(features(a, b, &grid).map_err(|e| view_error(&e))?);
                }
                let (p, q) = (self.positions[i], self.positions[j]);
                close.push((p[0] - q[0]).hypot(p[1] - q[1]) < self.t_d_m);
            }
        }
        let protocol = format!(
            "{} segments U[0, 2 t_d] driven by the robot, t_d = {:.4} m; pairs: each \
             segment's ends and its start with the snapshot 2..{SPAN} segments on, \
             distances by odometry; {samples}-sample rings of the running camera",
            self.segments, self.t_d_m
        );
        if self.learned {
            Calibration::train(&d, &rows, &close, self.t_d_m, &protocol)
        } else {
            Calibration::from_distances(&d, &close, self.t_d_m, &protocol)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Strategy;

    fn config() -> LearnerConfig {
        LearnerConfig::new(0.1, 0.07, Strategy::parse("default").expect("strategy"), 3)
    }

    /// Drives `drive` on an ideal body whose ring is a function of its true position;
    /// `wall_x` (if any) blocks the robot there. Returns the frames taken and the true
    /// positions at each snapshot.
    fn drive_ideal(drive: &mut Drive, wall_x: Option<f64>) -> (usize, Vec<[f64; 2]>) {
        let (mut x, mut y, mut h, mut odo) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut truth = Vec::new();
        for k in 0..200_000 {
            let ring: Vec<f32> = (0..16)
                .map(|i| (0.3 * (i as f64 + 10.0 * x).sin() + 5.0 * y) as f32)
                .collect();
            let blocked = wall_x.is_some_and(|w| x >= w && h.cos() > 0.0);
            let input = Input {
                t_s: k as f64 * 0.1,
                ring: &ring,
                vector: None,
                bumpers: u8::from(blocked),
                ir: [0; 8],
                odometry_m: odo,
                odometry_heading_rad: h,
            };
            let before = drive.snapshots();
            let s = drive.step(&input);
            if drive.snapshots() > before {
                truth.push([x, y]);
            }
            if s.done {
                return (k, truth);
            }
            let d = 0.05 * (s.left_mps + s.right_mps);
            let dh = 0.1 * (s.right_mps - s.left_mps) / 0.053;
            if !(blocked && d > 0.0) {
                x += d * (h + 0.5 * dh).cos();
                y += d * (h + 0.5 * dh).sin();
                odo += d;
            }
            h += dh;
        }
        panic!("the drive never ended");
    }

    #[test]
    fn segments_are_drawn_from_zero_to_twice_t_d_and_measured_by_odometry() {
        let c = config();
        let mut drive = Drive::new(&c, 200, false);
        let (_, truth) = drive_ideal(&mut drive, None);
        assert_eq!(truth.len(), drive.snapshots_needed());
        let lengths: Vec<f64> = truth
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .collect();
        // U[0, 2 t_d]: nothing beyond 2 t_d (plus one frame's travel), mean t_d.
        let step = 0.1 * c.cruise_mps;
        assert!(lengths.iter().all(|&l| l <= 2.0 * c.t_d_m + step + 1e-9));
        let mean = lengths.iter().sum::<f64>() / lengths.len() as f64;
        // The mean of 220 uniform draws on [0, 0.14] has a standard error of 0.0027.
        assert!((mean - c.t_d_m).abs() < 0.01, "mean segment {mean}");
        // Dead reckoning on an ideal body is the truth.
        for (p, q) in drive.positions.iter().zip(&truth) {
            assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 1e-6);
        }
    }

    #[test]
    fn a_blocked_segment_ends_where_it_stopped_and_the_robot_backs_off() {
        let c = config();
        let mut drive = Drive::new(&c, 60, false);
        let (_, truth) = drive_ideal(&mut drive, Some(0.05));
        assert_eq!(truth.len(), drive.snapshots_needed());
        // Never past the wall by more than a frame's travel.
        assert!(
            truth
                .iter()
                .all(|p| p[0] <= 0.05 + 0.1 * c.cruise_mps + 1e-9)
        );
    }

    #[test]
    fn pairs_are_labelled_close_by_odometric_distance_below_t_d() {
        let c = config();
        let mut drive = Drive::new(&c, 200, false);
        drive_ideal(&mut drive, None);
        let cal = drive.calibration().expect("calibration");
        assert_eq!(cal.pairs, 400);
        assert!(cal.protocol.contains("driven by the robot"));
        assert!((cal.t_d_m - c.t_d_m).abs() < 1e-12);
        // A view that is a smooth function of position: the threshold separates most.
        assert!(cal.threshold_train_error.is_some_and(|e| e < 0.3));
    }

    #[test]
    fn too_few_snapshots_cannot_calibrate() {
        let drive = Drive::new(&config(), 10, false);
        assert!(drive.calibration().is_err());
    }
}
