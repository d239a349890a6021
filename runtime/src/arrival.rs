//! When a drive has arrived, and how far off it ended: pure judgements the navigator, the mission
//! runner and the status share, so that "done" means the same everywhere — done within
//! tolerance.

use crate::planner::Goal;
use crate::pose::{Pose, wrap_angle};
use serde::{Deserialize, Serialize};

/// When a goal counts as reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Largest position miss (odometry) that is left alone.
    pub position_mm: f64,
    /// Largest heading miss left alone.
    pub heading_rad: f64,
    /// Correction moves tried at the end at most.
    pub max_corrections: u32,
    /// What a drive that still misses after them means for its mission.
    pub off_target: OffTarget,
}

/// What a drive that ended off target does to its mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OffTarget {
    /// The mission fails with the miss as its reason: nobody is told "here is your water" by a
    /// robot that stopped 5 cm short of the bed.
    #[default]
    Fail,
    /// The mission goes on; the miss is recorded on it and shown in the status (for a builder
    /// bringing up a robot whose tolerance is not tuned yet).
    Warn,
}

/// How a drive ended against its goal (odometry pose, the only one the robot knows).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Arrival {
    /// Distance from the goal's point.
    pub miss_mm: f64,
    /// Heading miss, signed (pose − goal), radians; zero for a goal without a heading.
    pub heading_miss_rad: f64,
    /// Segments whose overshoot correction timed out before both wheels were on their targets.
    pub unsettled_segments: u32,
    /// Within the position and heading tolerance, and every segment settled.
    pub within_tolerance: bool,
}

impl Arrival {
    /// Judges `pose` against `goal`.
    pub fn judge(pose: &Pose, goal: &Goal, unsettled_segments: u32, tolerance: &Tolerance) -> Self {
        let miss_mm = (pose.x_mm - goal.x_mm).hypot(pose.y_mm - goal.y_mm);
        let heading_miss_rad = goal
            .heading_rad
            .map_or(0.0, |h| wrap_angle(pose.heading_rad - h));
        Self {
            miss_mm,
            heading_miss_rad,
            unsettled_segments,
            within_tolerance: unsettled_segments == 0 && !misses(pose, goal, tolerance),
        }
    }
}

/// Whether `pose` is outside `tolerance` of `goal` (a correction move is due).
pub fn misses(pose: &Pose, goal: &Goal, tolerance: &Tolerance) -> bool {
    let miss = (pose.x_mm - goal.x_mm).hypot(pose.y_mm - goal.y_mm);
    let heading_miss = goal
        .heading_rad
        .map_or(0.0, |h| wrap_angle(pose.heading_rad - h).abs());
    // NaN compares false both ways: a pose that is not a number is a miss.
    !(miss <= tolerance.position_mm && heading_miss <= tolerance.heading_rad)
}

impl std::fmt::Display for Arrival {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.1} mm and {:+.2}° from the goal",
            self.miss_mm,
            self.heading_miss_rad.to_degrees()
        )?;
        if self.unsettled_segments > 0 {
            write!(
                f,
                ", {} segment(s) whose overshoot correction timed out",
                self.unsettled_segments
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOLERANCE: Tolerance = Tolerance {
        position_mm: 1.5,
        heading_rad: 0.0035,
        max_corrections: 2,
        off_target: OffTarget::Fail,
    };

    fn goal() -> Goal {
        Pose::new(1000.0, 500.0, 0.5).into()
    }

    #[test]
    fn a_pose_within_both_tolerances_has_arrived() {
        let a = Arrival::judge(&Pose::new(1001.0, 500.5, 0.502), &goal(), 0, &TOLERANCE);
        assert!(a.within_tolerance, "{a:?}");
        assert!((a.miss_mm - 1.25_f64.sqrt()).abs() < 1e-9);
        assert!((a.heading_miss_rad - 0.002).abs() < 1e-9);
    }

    #[test]
    fn a_miss_in_position_heading_or_settling_is_off_target() {
        let far = Arrival::judge(&Pose::new(1002.0, 500.0, 0.5), &goal(), 0, &TOLERANCE);
        let turned = Arrival::judge(&Pose::new(1000.0, 500.0, 0.51), &goal(), 0, &TOLERANCE);
        let unsettled = Arrival::judge(&Pose::new(1000.0, 500.0, 0.5), &goal(), 1, &TOLERANCE);
        assert!(!far.within_tolerance && !turned.within_tolerance && !unsettled.within_tolerance);
        assert!(
            unsettled.to_string().contains("1 segment(s)"),
            "{unsettled}"
        );
        let nan = Arrival::judge(&Pose::new(f64::NAN, 500.0, 0.5), &goal(), 0, &TOLERANCE);
        assert!(!nan.within_tolerance);
    }

    #[test]
    fn a_goal_without_heading_judges_position_only() {
        let g = Goal {
            heading_rad: None,
            ..goal()
        };
        let a = Arrival::judge(&Pose::new(1000.0, 500.0, 3.0), &g, 0, &TOLERANCE);
        assert!(a.within_tolerance);
        assert_eq!(a.heading_miss_rad, 0.0);
    }
}
