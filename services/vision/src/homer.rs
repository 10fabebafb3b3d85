//! The homing step function: a goal snapshot, then one current view per frame in and one
//! home vector out. This is what the `vg-homing` process runs and what the in-process
//! harness calls.

use std::collections::VecDeque;

use crate::homing::{
    Estimate, HomingError, HomingGrid, PreparedSnapshot, SearchScratch, WarpModel, WarpTables,
};

/// How arrival is judged.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrivalConfig {
    /// Frames the judgement looks back over.
    pub window: usize,
    /// Arrived when at least this many of the window's estimates have ρ at the grid's
    /// low end (the first `low_rho` grid values) …
    pub low_rho: usize,
    /// … and this many of them agree (quorum of the window).
    pub quorum: usize,
    /// Or when the window's home directions are inconsistent: the mean resultant length
    /// of their unit vectors below this, with ρ in the lower half of the grid.
    pub inconsistency: f64,
}

impl Default for ArrivalConfig {
    fn default() -> Self {
        ArrivalConfig {
            window: 5,
            low_rho: 2,
            quorum: 4,
            inconsistency: 0.3,
        }
    }
}

/// One frame's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomeVector {
    /// The goal homed to; `None` when there is none (the vector is inactive).
    pub goal_id: Option<u64>,
    /// The best grid cell.
    pub estimate: Option<Estimate>,
    /// Home direction in the robot's frame, rad.
    pub direction_rad: f64,
    /// Whether the goal is judged reached.
    pub arrived: bool,
}

/// Warping homing with a goal and an arrival judgement.
#[derive(Debug, Clone)]
pub struct Homer {
    grid: HomingGrid,
    model: WarpModel,
    arrival: ArrivalConfig,
    goal: Option<(u64, PreparedSnapshot)>,
    recent: VecDeque<Estimate>,
    /// The grid's warp geometry, computed with the first goal and shared by the next.
    tables: Option<std::sync::Arc<WarpTables>>,
    /// The last goal's prepared buffers once it is cancelled, reused by the next goal.
    spare: Option<PreparedSnapshot>,
    /// The search's buffers and helper thread, kept from frame to frame.
    scratch: SearchScratch,
    /// [`Homer::helper_cpu_ns`].
    helper_cpu_ns: u64,
}

impl Homer {
    /// A homer searching `grid` with `model`, its searches shared with a helper thread
    /// where `VG_SEARCH_THREADS` and the machine allow ([`SearchScratch::shared`]).
    pub fn new(grid: HomingGrid, model: WarpModel, arrival: ArrivalConfig) -> Homer {
        Homer {
            grid,
            model,
            arrival,
            goal: None,
            recent: VecDeque::new(),
            tables: None,
            spare: None,
            scratch: SearchScratch::shared().unwrap_or_default(),
            helper_cpu_ns: 0,
        }
    }

    /// CPU time the search's helper thread spent on the last step, ns: the step's cost
    /// beyond the calling thread's (0 when it did not join in, or nothing was searched).
    pub fn helper_cpu_ns(&self) -> u64 {
        self.helper_cpu_ns
    }

    /// Homes to `snapshot` from now on (replacing any goal).
    pub fn set_goal(&mut self, goal_id: u64, snapshot: &[f32]) -> Result<(), HomingError> {
        let tables = match &self.tables {
            Some(t) if t.ring_len() == snapshot.len() => std::sync::Arc::clone(t),
            _ => {
                let t =
                    std::sync::Arc::new(WarpTables::new(&self.grid, self.model, snapshot.len())?);
                self.tables = Some(std::sync::Arc::clone(&t));
                t
            }
        };
        // A snapshot that cannot be prepared leaves the goal held as it was.
        crate::view::check(snapshot)?;
        // The buffers of the goal held (or of the last one) are refilled in place: a
        // goal change allocates nothing once the first goal has.
        let reuse = self
            .goal
            .take()
            .map(|g| g.1)
            .or_else(|| self.spare.take())
            .filter(|p| std::sync::Arc::ptr_eq(p.tables(), &tables));
        let prepared = match reuse {
            Some(mut p) => match p.prepare(snapshot) {
                Ok(()) => p,
                Err(e) => {
                    self.spare = Some(p);
                    return Err(e);
                }
            },
            None => PreparedSnapshot::with_tables(snapshot, &tables)?,
        };
        self.goal = Some((goal_id, prepared));
        self.recent.clear();
        Ok(())
    }

    /// Stops homing (the goal's buffers are kept for the next).
    pub fn cancel(&mut self) {
        if let Some((_, p)) = self.goal.take() {
            self.spare = Some(p);
        }
        self.recent.clear();
    }

    /// The current goal's id.
    pub fn goal_id(&self) -> Option<u64> {
        self.goal.as_ref().map(|g| g.0)
    }

    /// The step function: the current view in, the home vector out (inactive without a
    /// goal).
    pub fn step(&mut self, current: &[f32]) -> Result<HomeVector, HomingError> {
        self.helper_cpu_ns = 0;
        let Some((id, prepared)) = &self.goal else {
            return Ok(HomeVector {
                goal_id: None,
                estimate: None,
                direction_rad: 0.0,
                arrived: false,
            });
        };
        let est = prepared.search_with(current, &mut self.scratch)?;
        self.helper_cpu_ns = self.scratch.helper_cpu_ns();
        self.recent.push_back(est);
        while self.recent.len() > self.arrival.window.max(1) {
            self.recent.pop_front();
        }
        Ok(HomeVector {
            goal_id: Some(*id),
            estimate: Some(est),
            direction_rad: est.home_direction_rad(),
            arrived: self.arrived(),
        })
    }

    fn arrived(&self) -> bool {
        let a = &self.arrival;
        if self.recent.len() < a.window.max(1) {
            return false;
        }
        let low = self
            .recent
            .iter()
            .filter(|e| e.rho_index < a.low_rho)
            .count();
        if low >= a.quorum {
            return true;
        }
        let (sx, sy) = self.recent.iter().fold((0.0, 0.0), |(x, y), e| {
            let d = e.home_direction_rad();
            (x + d.cos(), y + d.sin())
        });
        let resultant = sx.hypot(sy) / self.recent.len() as f64;
        let lower_half = self
            .recent
            .iter()
            .all(|e| e.rho_index < self.grid.rho.len() / 2);
        resultant < a.inconsistency && lower_half
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn view(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// A homer that reuses its buffers across goals and cancels answers as a fresh
    /// homer given only the current goal.
    #[test]
    fn reused_buffers_answer_as_a_fresh_homer() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 72;
        let grid = HomingGrid::for_ring(n);
        let mut kept = Homer::new(grid.clone(), WarpModel::Exact, ArrivalConfig::default());
        for goal in 0..4u64 {
            let snapshot = view(&mut rng, n);
            kept.set_goal(goal, &snapshot).expect("goal");
            let mut fresh = Homer::new(grid.clone(), WarpModel::Exact, ArrivalConfig::default());
            fresh.set_goal(goal, &snapshot).expect("goal");
            for _ in 0..3 {
                let current = view(&mut rng, n);
                let (a, b) = (
                    kept.step(&current).expect("step"),
                    fresh.step(&current).expect("step"),
                );
                assert_eq!(a.estimate, b.estimate);
                assert_eq!(a.goal_id, Some(goal));
            }
            if goal % 2 == 1 {
                kept.cancel();
                assert_eq!(kept.step(&view(&mut rng, n)).expect("step").goal_id, None);
            }
        }
        // A snapshot that cannot be a view leaves the goal held.
        kept.set_goal(7, &view(&mut rng, n)).expect("goal");
        assert!(kept.set_goal(99, &vec![f32::NAN; n]).is_err());
        assert_eq!(kept.goal_id(), Some(7));
    }
}
