//! `[platform]`: the vehicle's dimensions and its drive's speed at full command.

use super::Checker;
use crate::geometry::Geometry;
use serde::{Deserialize, Serialize};

/// `[platform]`: the vehicle's dimensions and its drive's speed at full command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatformSettings {
    pub wheel_base_mm: f64,
    pub wheel_diameter_mm: f64,
    pub mm_per_pulse: f64,
    /// Wheel rim speed at full drive command with no load: converts a speed reference into a
    /// drive command (the paper's reference velocity R is a voltage).
    pub full_command_speed_mm_s: f64,
    /// Radius of the body's round footprint, bumper shell included.
    pub body_radius_mm: f64,
    /// Odometry calibration of unequal wheel diameters (UMBmark's c_L and c_R, written by
    /// `bedside calibrate umbmark`): each wheel's travel per pulse is `mm_per_pulse × scale`.
    #[serde(default = "one")]
    pub left_wheel_scale: f64,
    #[serde(default = "one")]
    pub right_wheel_scale: f64,
}

fn one() -> f64 {
    1.0
}

impl PlatformSettings {
    pub fn geometry(&self) -> Geometry {
        Geometry {
            wheel_base_mm: self.wheel_base_mm,
            wheel_diameter_mm: self.wheel_diameter_mm,
            mm_per_pulse: self.mm_per_pulse,
            wheel_scale: crate::wheels::WheelPair::new(
                self.left_wheel_scale,
                self.right_wheel_scale,
            ),
        }
    }

    /// Each dimension within what a wheeled base can be: far wider than any real robot, narrow
    /// enough that a typo (metres as millimetres, a pulse of 1e-300 mm) is refused here instead
    /// of turning into pulse counts no counter holds.
    pub fn check(&self, c: &mut Checker) {
        let mm = "millimetres";
        c.within(
            "platform.wheel_base_mm",
            self.wheel_base_mm,
            10.0,
            10_000.0,
            mm,
        );
        c.within(
            "platform.wheel_diameter_mm",
            self.wheel_diameter_mm,
            1.0,
            5_000.0,
            mm,
        );
        c.within(
            "platform.mm_per_pulse",
            self.mm_per_pulse,
            0.0001,
            1_000.0,
            mm,
        );
        c.within(
            "platform.full_command_speed_mm_s",
            self.full_command_speed_mm_s,
            1.0,
            20_000.0,
            "millimetres per second",
        );
        c.within(
            "platform.body_radius_mm",
            self.body_radius_mm,
            10.0,
            10_000.0,
            mm,
        );
        if self.body_radius_mm.is_finite()
            && self.wheel_base_mm.is_finite()
            && self.body_radius_mm * 2.0 < self.wheel_base_mm
        {
            c.invalid(
                "platform.body_radius_mm",
                self.body_radius_mm,
                format!(
                    "at least half the wheel base ({} mm): the wheels are inside the body",
                    self.wheel_base_mm / 2.0
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::settings::tests::{paper_platform, refused};

    #[test]
    fn the_papers_platform_passes() {
        assert!(refused(|c| paper_platform().check(c)).is_empty());
    }

    #[test]
    fn dimensions_beyond_any_wheeled_base_are_refused() {
        let p = super::PlatformSettings {
            mm_per_pulse: 1e-300,
            wheel_diameter_mm: 114e6,
            ..paper_platform()
        };
        assert_eq!(
            refused(|c| p.check(c)),
            ["platform.wheel_diameter_mm", "platform.mm_per_pulse"]
        );
    }

    #[test]
    fn a_body_narrower_than_the_wheel_base_and_a_zero_pulse_are_refused() {
        let p = super::PlatformSettings {
            body_radius_mm: 250.0,
            mm_per_pulse: 0.0,
            ..paper_platform()
        };
        assert_eq!(
            refused(|c| p.check(c)),
            ["platform.mm_per_pulse", "platform.body_radius_mm"]
        );
    }
}
