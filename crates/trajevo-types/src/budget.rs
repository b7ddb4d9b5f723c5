//! A candidate's time budget: so many milliseconds of CPU time per scene it runs on, between a floor
//! and a cap.
//!
//! A fixed limit per candidate judges a heuristic by the size of the set it runs on: the same code
//! passes on 140 scenes and times out on 2322. A per-scene budget gives it the same verdict on any
//! set: its limit is `clamp(per_scene × scenes, floor, cap)`. The floor covers the fixed start-up
//! (the sandbox's set-up, compiling the source) and tiny sets; the cap bounds what a candidate that
//! loops forever costs on a large one. [`TimeBudget::limit`] is the one place the limit is computed.
//!
//! The limit is CPU time, the candidate's own: every thread of its process, its import included (the
//! worker reads the process's CPU clock). So the verdict does not depend on what else the machine
//! runs; a wall-clock cap of `defaults::WALL_FACTOR` times the limit stops what does not compute.

use std::time::Duration;

use crate::defaults;

/// The CPU-time budget of one candidate (`evaluator.time_ms_per_scene`, `time_floor_s`, `time_cap_s`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct TimeBudget {
    pub per_scene: Duration,
    pub floor: Duration,
    pub cap: Duration,
}

/// A limit and what it was computed from, for the messages that quote it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limit {
    pub limit: Duration,
    pub scenes: usize,
    pub budget: TimeBudget,
}

/// The final test of a candidate that passed its fitness evaluation gets this many times its
/// measured fitness time per scene (see [`TimeBudget::proven`]).
pub const PROVEN_HEADROOM: f64 = 5.0;

impl Default for TimeBudget {
    fn default() -> TimeBudget {
        TimeBudget::from_secs(defaults::TIME_MS_PER_SCENE / 1000.0, defaults::TIME_FLOOR_S, defaults::TIME_CAP_S)
    }
}

impl TimeBudget {
    /// From seconds per scene, floor and cap seconds (positive and finite: the config checks them).
    pub fn from_secs(per_scene_s: f64, floor_s: f64, cap_s: f64) -> TimeBudget {
        TimeBudget {
            per_scene: Duration::from_secs_f64(per_scene_s),
            floor: Duration::from_secs_f64(floor_s),
            cap: Duration::from_secs_f64(cap_s.max(floor_s)),
        }
    }

    /// The CPU-time limit of a candidate on `scenes` scenes: `clamp(per_scene × scenes, floor, cap)`.
    pub fn limit(&self, scenes: usize) -> Limit {
        let raw = self.per_scene.saturating_mul(scenes.min(u32::MAX as usize) as u32);
        Limit { limit: raw.clamp(self.floor, self.cap.max(self.floor)), scenes, budget: *self }
    }

    /// The budget of the final test of a candidate that passed its fitness evaluation at
    /// `fitness_ms_per_scene` (its measured CPU time per scene): at least this budget, and at least
    /// [`PROVEN_HEADROOM`] × that speed per scene, with the cap raised as far as that needs. Its limit on
    /// any set is then at least the normal limit and at least 5 × what its fitness speed needs there
    /// (the start-up is in the floor), so a load spike or slower scenes do not fail it for time, while
    /// code that loops forever on a test scene is still stopped (the limit stays finite).
    pub fn proven(&self, fitness_ms_per_scene: Option<f64>, scenes: usize) -> TimeBudget {
        let Some(ms) = fitness_ms_per_scene.filter(|ms| ms.is_finite() && *ms > 0.0) else { return *self };
        let per_scene = self.per_scene.max(Duration::from_secs_f64(PROVEN_HEADROOM * ms / 1000.0));
        let needed = self.floor + per_scene.saturating_mul(scenes.min(u32::MAX as usize) as u32);
        TimeBudget { per_scene, floor: self.floor, cap: self.cap.max(needed) }
    }
}

impl Limit {
    /// How the limit came about, e.g. `25 ms/scene × 2322 scenes` or `... , floor 10 s`.
    pub fn explain(&self) -> String {
        let b = &self.budget;
        let ms = b.per_scene.as_secs_f64() * 1000.0;
        let base = format!("{} ms/scene × {} scenes", trim(ms), self.scenes);
        if self.limit == b.floor && b.per_scene.saturating_mul(self.scenes as u32) < b.floor {
            format!("{base}, floor {} s", trim(b.floor.as_secs_f64()))
        } else if self.limit == b.cap && b.per_scene.saturating_mul(self.scenes as u32) > b.cap {
            format!("{base}, cap {} s", trim(b.cap.as_secs_f64()))
        } else {
            base
        }
    }
}

/// A number without trailing zeros (`25`, `2.5`, `0.125`).
fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn budget() -> TimeBudget {
        TimeBudget::from_secs(0.025, 10.0, 600.0)
    }

    #[test]
    fn the_limit_is_the_clamp_of_per_scene_times_scenes() {
        let b = budget();
        // Below the floor, between, above the cap.
        assert_eq!(b.limit(100).limit, Duration::from_secs(10));
        assert_eq!(b.limit(2322).limit, Duration::from_millis(58_050));
        assert_eq!(b.limit(1_000_000).limit, Duration::from_secs(600));
        assert_eq!(b.limit(0).limit, Duration::from_secs(10));
        assert_eq!(b.limit(400).limit, Duration::from_secs(10), "exactly at the floor");
    }

    #[test]
    fn the_explanation_names_what_bound_the_limit() {
        let b = budget();
        assert_eq!(b.limit(2322).explain(), "25 ms/scene × 2322 scenes");
        assert_eq!(b.limit(100).explain(), "25 ms/scene × 100 scenes, floor 10 s");
        assert_eq!(b.limit(1_000_000).explain(), "25 ms/scene × 1000000 scenes, cap 600 s");
    }

    #[test]
    fn a_cap_below_the_floor_is_the_floor() {
        let b = TimeBudget::from_secs(0.001, 10.0, 5.0);
        assert_eq!(b.limit(1_000_000).limit, Duration::from_secs(10));
    }

    #[test]
    fn a_proven_budget_is_never_below_the_normal_one() {
        let b = budget();
        for ms in [None, Some(0.0), Some(f64::NAN), Some(0.1), Some(4.0), Some(80.0)] {
            for scenes in [10, 947, 2322, 100_000] {
                let proven = b.proven(ms, scenes);
                assert!(proven.limit(scenes).limit >= b.limit(scenes).limit, "{ms:?} {scenes}");
            }
        }
    }

    #[test]
    fn a_proven_budget_covers_five_times_the_measured_speed_beyond_the_cap() {
        // Passed fitness on a tiny set under the floor at 70 ms/scene; tested on 20000 scenes.
        let b = budget();
        let proven = b.proven(Some(70.0), 20_000);
        let limit = proven.limit(20_000).limit.as_secs_f64();
        assert!((limit - 0.35 * 20_000.0).abs() < 1e-6, "{limit}");
        assert!(limit > b.cap.as_secs_f64());
        // Fast code keeps the normal budget.
        assert_eq!(b.proven(Some(1.0), 2322), b);
    }
}
