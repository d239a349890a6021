//! `[joystick]`: manual steering when the robot is lost, or on demand.

use super::Checker;
use serde::{Deserialize, Serialize};

/// `[joystick]`: manual steering when the robot is lost, or on demand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JoystickSettings {
    /// Linux input device (`/dev/input/eventN`); without it the first device with two absolute
    /// axes and the dead-man button is taken.
    pub device: Option<String>,
    /// Absolute axis codes (Linux `ABS_*`): 1 = ABS_Y (forward, pushed up is negative on most
    /// gamepads: see `invert_forward`), 0 = ABS_X (turn).
    pub forward_axis: u16,
    pub turn_axis: u16,
    pub invert_forward: bool,
    /// Pushing the stick right turns clockwise unless inverted.
    pub invert_turn: bool,
    /// Key codes (Linux `BTN_*`): hold to drive (dead-man; pressing it takes control), at home
    /// now, reset a fault, give control back to the missions.
    pub deadman_button: u16,
    pub at_home_button: u16,
    pub reset_button: u16,
    pub release_button: u16,
    /// Deflection (of full) ignored around the centre.
    pub dead_zone: f64,
    /// Speed limit for manual driving near a bed.
    pub max_speed_mm_s: f64,
    pub max_turn_deg_s: f64,
}

impl JoystickSettings {
    pub fn mapping(&self, wheel_base_mm: f64) -> crate::manual::StickMapping {
        crate::manual::StickMapping {
            dead_zone: self.dead_zone,
            max_speed_mm_s: self.max_speed_mm_s,
            max_turn_rad_s: self.max_turn_deg_s.to_radians(),
            wheel_base_mm,
        }
    }

    pub fn check(&self, c: &mut Checker) {
        c.within(
            "joystick.dead_zone",
            self.dead_zone,
            0.0,
            0.9,
            "of full deflection",
        );
        c.within(
            "joystick.max_speed_mm_s",
            self.max_speed_mm_s,
            1.0,
            500.0,
            "mm/s",
        );
        c.within(
            "joystick.max_turn_deg_s",
            self.max_turn_deg_s,
            1.0,
            90.0,
            "degrees per second",
        );
        let buttons = [
            ("joystick.deadman_button", self.deadman_button),
            ("joystick.at_home_button", self.at_home_button),
            ("joystick.reset_button", self.reset_button),
            ("joystick.release_button", self.release_button),
        ];
        for (i, (key, code)) in buttons.iter().enumerate() {
            if buttons[..i].iter().any(|(_, other)| other == code) {
                c.invalid(*key, code, "a button no other joystick action uses");
            }
        }
        if self.forward_axis == self.turn_axis {
            c.invalid(
                "joystick.turn_axis",
                self.turn_axis,
                "an axis other than joystick.forward_axis",
            );
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::settings::tests::refused;

    /// `config/default.toml`'s `[joystick]`.
    pub(crate) fn defaults() -> JoystickSettings {
        JoystickSettings {
            device: None,
            forward_axis: 1,
            turn_axis: 0,
            invert_forward: true,
            invert_turn: true,
            deadman_button: 311,
            at_home_button: 304,
            reset_button: 307,
            release_button: 305,
            dead_zone: 0.1,
            max_speed_mm_s: 200.0,
            max_turn_deg_s: 30.0,
        }
    }

    #[test]
    fn a_button_used_twice_is_refused_at_its_second_use_and_one_axis_for_both_too() {
        assert!(refused(|c| defaults().check(c)).is_empty());
        let j = JoystickSettings {
            release_button: 311,
            turn_axis: 1,
            ..defaults()
        };
        assert_eq!(
            refused(|c| j.check(c)),
            ["joystick.release_button", "joystick.turn_axis"]
        );
    }

    #[test]
    fn limits_beyond_driving_near_a_bed_are_refused() {
        let j = JoystickSettings {
            dead_zone: 1.0,
            max_speed_mm_s: 1000.0,
            max_turn_deg_s: 0.0,
            ..defaults()
        };
        assert_eq!(
            refused(|c| j.check(c)),
            [
                "joystick.dead_zone",
                "joystick.max_speed_mm_s",
                "joystick.max_turn_deg_s"
            ]
        );
    }
}
