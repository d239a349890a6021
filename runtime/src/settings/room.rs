//! `[room]`: the rectangle the robot lives in, and points in its coordinates.

use super::Checker;
use serde::{Deserialize, Serialize};

/// A point in room coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSettings {
    pub x_mm: f64,
    pub y_mm: f64,
}

/// `[room]`: the rectangle the robot lives in, walls at x = 0, y = 0, x = width, y = depth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomSettings {
    pub width_mm: f64,
    pub depth_mm: f64,
}

impl RoomSettings {
    pub fn check(&self, c: &mut Checker) {
        c.positive("room.width_mm", self.width_mm, "millimetres");
        c.positive("room.depth_mm", self.depth_mm, "millimetres");
    }

    /// Whether a body of `radius_mm` centred at (x, y) fits inside the walls.
    pub fn fits(&self, x_mm: f64, y_mm: f64, radius_mm: f64) -> bool {
        x_mm - radius_mm >= 0.0
            && y_mm - radius_mm >= 0.0
            && x_mm + radius_mm <= self.width_mm
            && y_mm + radius_mm <= self.depth_mm
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::settings::tests::refused;

    /// `config/default.toml`'s `[room]`.
    pub(crate) fn defaults() -> RoomSettings {
        RoomSettings {
            width_mm: 5000.0,
            depth_mm: 4000.0,
        }
    }

    #[test]
    fn a_room_without_width_or_depth_is_refused() {
        assert!(refused(|c| defaults().check(c)).is_empty());
        let flat = RoomSettings {
            width_mm: 0.0,
            depth_mm: f64::NAN,
        };
        assert_eq!(
            refused(|c| flat.check(c)),
            ["room.width_mm", "room.depth_mm"]
        );
    }

    #[test]
    fn a_body_fits_only_with_its_whole_radius_inside_the_walls() {
        let room = defaults();
        assert!(room.fits(380.0, 380.0, 380.0));
        assert!(!room.fits(379.0, 2000.0, 380.0));
        assert!(!room.fits(2500.0, 3700.0, 380.0));
    }
}
