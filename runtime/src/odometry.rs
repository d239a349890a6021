//! Odometry: the centre point's pose from each pair of wheel pulse increments.
//!
//! Each increment is integrated as an exact circular arc (the wheels' speeds are taken as constant
//! between two samples), which is exact for the two motions the platform makes — a straight line
//! and a rotation on the spot — and for any constant-curvature arc in between.

use crate::geometry::Geometry;
use crate::pose::Pose;
use crate::wheels::WheelPair;
use nalgebra::{Rotation2, Vector2};

/// Moves `pose` along the arc that the wheels' contact points trace when they travel `left_mm` and
/// `right_mm` on a platform of wheel base `wheel_base_mm`.
pub fn integrate_arc(pose: &Pose, left_mm: f64, right_mm: f64, wheel_base_mm: f64) -> Pose {
    let ds = (left_mm + right_mm) / 2.0;
    let dtheta = (right_mm - left_mm) / wheel_base_mm;
    // Chord of the arc: length ds·sinc(dθ/2), direction θ + dθ/2.
    let half = dtheta / 2.0;
    let chord = if half.abs() < 1e-9 {
        ds * (1.0 - half * half / 6.0)
    } else {
        ds * half.sin() / half
    };
    let step = Rotation2::new(pose.heading_rad + half) * Vector2::new(chord, 0.0);
    Pose::new(
        pose.x_mm + step.x,
        pose.y_mm + step.y,
        pose.heading_rad + dtheta,
    )
}

/// Dead reckoning from cumulative wheel counts.
#[derive(Debug, Clone)]
pub struct Odometry {
    geometry: Geometry,
    pose: Pose,
    last_counts: Option<WheelPair<i64>>,
    /// Path length of the centre point since the last absolute fix.
    distance_since_fix_mm: f64,
}

impl Odometry {
    pub fn new(geometry: Geometry, initial: Pose) -> Self {
        Self {
            geometry,
            pose: initial,
            last_counts: None,
            distance_since_fix_mm: 0.0,
        }
    }

    /// Integrates the increment from the previous counts to `counts` and returns the new pose.
    /// The first call only records the counts: a backend's counters start anywhere.
    pub fn update(&mut self, counts: WheelPair<i64>) -> Pose {
        if let Some(last) = self.last_counts {
            let mm = self.geometry.wheel_travel_mm(counts.since(last));
            self.pose = integrate_arc(&self.pose, mm.left, mm.right, self.geometry.wheel_base_mm);
            self.distance_since_fix_mm += ((mm.left + mm.right) / 2.0).abs();
        }
        self.last_counts = Some(counts);
        self.pose
    }

    /// Replaces the pose with an absolute fix (e.g. from home re-localisation).
    pub fn fix(&mut self, pose: Pose) {
        self.pose = pose;
        self.distance_since_fix_mm = 0.0;
    }

    pub fn pose(&self) -> Pose {
        self.pose
    }

    pub fn distance_since_fix_mm(&self) -> f64 {
        self.distance_since_fix_mm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn straight_line_moves_along_heading() {
        let start = Pose::from_degrees(100.0, 200.0, 90.0);
        let end = integrate_arc(&start, 50.0, 50.0, 600.0);
        assert!((end.x_mm - 100.0).abs() < 1e-9);
        assert!((end.y_mm - 250.0).abs() < 1e-9);
        assert!((end.heading_deg() - 90.0).abs() < 1e-9);
    }

    #[test]
    fn rotation_on_the_spot_keeps_the_centre_point() {
        let start = Pose::new(0.0, 0.0, 0.0);
        let quarter = PI / 2.0 * 300.0;
        let end = integrate_arc(&start, -quarter, quarter, 600.0);
        assert!(end.x_mm.abs() < 1e-9 && end.y_mm.abs() < 1e-9);
        assert!((end.heading_rad - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_full_circle_returns_to_the_start() {
        // Drive a circle of radius 1 m (centre path) in 1000 samples of an arc each: left wheel on
        // the 700 mm circle, right on the 1300 mm one; counts are whole pulses, so the increments
        // are spread with an exact cumulative rounding.
        let g = Geometry::PAPER;
        let start = Pose::from_degrees(500.0, -200.0, 30.0);
        let mut odo = Odometry::new(g, start);
        let (left_total, right_total) = (2.0 * PI * 700.0 / 2.0, 2.0 * PI * 1300.0 / 2.0);
        // Choose pulse totals so the arc closes exactly: right - left = 2π·b / mm_per_pulse.
        let diff = (2.0 * PI * g.wheel_base_mm / g.mm_per_pulse).round() as i64;
        let left_p = left_total.round() as i64;
        let right_p = left_p + diff;
        assert!((right_p as f64 - right_total).abs() < 2.0);
        let steps = 1000;
        odo.update(WheelPair::new(0, 0));
        for i in 1..=steps {
            let l = left_p * i / steps;
            let r = right_p * i / steps;
            odo.update(WheelPair::new(l, r));
        }
        let end = odo.pose();
        let e = start.error_of(&end);
        // The only residual is the heading quantisation of the pulse totals (< 1 pulse).
        assert!(e.distance_mm < 3.0, "returned {e:?}");
        assert!(
            e.heading_rad.abs() < g.heading_per_opposite_pulse_pair(),
            "{e:?}"
        );
        assert!((odo.distance_since_fix_mm() - 2.0 * PI * 1000.0).abs() < 5.0);
    }

    #[test]
    fn arc_integration_is_exact_for_a_circle_in_any_number_of_steps() {
        // Same arc in 1 step or in 100 must land on the same pose.
        let start = Pose::new(0.0, 0.0, 0.3);
        let one = integrate_arc(&start, 400.0, 900.0, 600.0);
        let mut many = start;
        for _ in 0..100 {
            many = integrate_arc(&many, 4.0, 9.0, 600.0);
        }
        assert!(one.error_of(&many).distance_mm < 1e-9);
        assert!(one.error_of(&many).heading_rad.abs() < 1e-12);
    }

    #[test]
    fn first_update_only_records_counts_and_fix_resets_distance() {
        let mut odo = Odometry::new(Geometry::PAPER, Pose::default());
        assert_eq!(odo.update(WheelPair::new(1000, -77)), Pose::default());
        let p = odo.update(WheelPair::new(1010, -67));
        assert!((p.x_mm - 20.0).abs() < 1e-9);
        odo.fix(Pose::from_degrees(1.0, 2.0, 3.0));
        assert_eq!(odo.distance_since_fix_mm(), 0.0);
        assert_eq!(odo.pose(), Pose::from_degrees(1.0, 2.0, 3.0));
    }
}
