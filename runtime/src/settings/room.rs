//! `[room]`: the rectangle the robot lives in, the furniture in it that the runtime knows about,
//! points in its coordinates, and the checks that keep every pose and target on its floor.

use super::Checker;
use crate::pose::Pose;
use serde::{Deserialize, Serialize};

/// The longest side a room may have. Every pose and target is checked against the room, so
/// this also bounds every leg the planner is given (its diagonal, about 141 m); a larger number
/// is a typo (metres written as millimetres twice over), not a ward.
pub const MAX_ROOM_SIDE_MM: f64 = 100_000.0;

/// A point in room coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSettings {
    pub x_mm: f64,
    pub y_mm: f64,
}

/// An axis-aligned rectangular obstacle (a bed, a cabinet) in room coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSettings {
    pub name: String,
    pub x_min_mm: f64,
    pub y_min_mm: f64,
    pub x_max_mm: f64,
    pub y_max_mm: f64,
}

impl ObstacleSettings {
    /// Records corners outside the room and an empty rectangle, under `key`
    /// (`room.obstacles[0]`, `sim.boxes[1]`).
    pub fn check(&self, key: &str, room: &RoomSettings, c: &mut Checker) {
        let corners = [
            ("x_min_mm", self.x_min_mm, room.width_mm),
            ("y_min_mm", self.y_min_mm, room.depth_mm),
            ("x_max_mm", self.x_max_mm, room.width_mm),
            ("y_max_mm", self.y_max_mm, room.depth_mm),
        ];
        for (field, value, hi) in corners {
            c.within(&format!("{key}.{field}"), value, 0.0, hi, "millimetres");
        }
        for (axis, min, max) in [
            ("x", self.x_min_mm, self.x_max_mm),
            ("y", self.y_min_mm, self.y_max_mm),
        ] {
            if min >= max {
                c.invalid(
                    format!("{key}.{axis}_max_mm"),
                    max,
                    format!("more than {axis}_min_mm ({min})"),
                );
            }
        }
    }

    /// Whether a round body of `radius_mm` centred at (x, y) overlaps the rectangle (touching
    /// its edge is not overlapping: a place may be set right against the bed).
    pub fn overlaps(&self, x_mm: f64, y_mm: f64, radius_mm: f64) -> bool {
        let dx = (self.x_min_mm - x_mm).max(x_mm - self.x_max_mm).max(0.0);
        let dy = (self.y_min_mm - y_mm).max(y_mm - self.y_max_mm).max(0.0);
        dx.hypot(dy) < radius_mm || self.contains(x_mm, y_mm)
    }

    /// Whether (x, y) lies inside the rectangle (not on its edge).
    pub fn contains(&self, x_mm: f64, y_mm: f64) -> bool {
        self.x_min_mm < x_mm && x_mm < self.x_max_mm && self.y_min_mm < y_mm && y_mm < self.y_max_mm
    }
}

/// `[room]`: the rectangle the robot lives in, walls at x = 0, y = 0, x = width, y = depth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomSettings {
    pub width_mm: f64,
    pub depth_mm: f64,
    /// The furniture the runtime knows: no place, go-to target or pose confirmation may put the
    /// robot inside it. The simulator's world has these and `[[sim.boxes]]` on top (obstacles
    /// the runtime does not know about, for the bumpers to find).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<ObstacleSettings>,
}

/// Why a pose is not one the robot can be in or be sent to. The text says what was wrong;
/// [`OutOfRoom::field`] says which field of the pose, for a message naming it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OutOfRoom {
    #[error("{value} is not a finite number")]
    NotFinite { field: &'static str, value: f64 },
    #[error(
        "({x_mm} mm, {y_mm} mm) is not at least {margin_mm} mm inside the {width_mm} × \
         {depth_mm} mm room"
    )]
    OutsideWalls {
        x_mm: f64,
        y_mm: f64,
        margin_mm: f64,
        width_mm: f64,
        depth_mm: f64,
    },
    #[error("({x_mm} mm, {y_mm} mm) puts the robot inside the `{obstacle}` ([[room.obstacles]])")]
    InObstacle {
        x_mm: f64,
        y_mm: f64,
        obstacle: String,
    },
}

impl OutOfRoom {
    /// The field of the pose that is wrong (`x_mm`, …), or `None` when it is the point as a
    /// whole.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            OutOfRoom::NotFinite { field, .. } => Some(field),
            _ => None,
        }
    }
}

impl RoomSettings {
    pub fn check(&self, c: &mut Checker) {
        for (key, value) in [
            ("room.width_mm", self.width_mm),
            ("room.depth_mm", self.depth_mm),
        ] {
            if !(value.is_finite() && value > 0.0 && value <= MAX_ROOM_SIDE_MM) {
                c.invalid(
                    key,
                    value,
                    format!("a positive number of millimetres, at most {MAX_ROOM_SIDE_MM}"),
                );
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            o.check(&format!("room.obstacles[{i}]"), self, c);
            if self.obstacles[..i].iter().any(|other| other.name == o.name) {
                c.invalid(
                    format!("room.obstacles[{i}].name"),
                    &o.name,
                    "a name no other obstacle has",
                );
            }
        }
    }

    /// Whether a body of `radius_mm` centred at (x, y) fits inside the walls.
    pub fn fits(&self, x_mm: f64, y_mm: f64, radius_mm: f64) -> bool {
        x_mm - radius_mm >= 0.0
            && y_mm - radius_mm >= 0.0
            && x_mm + radius_mm <= self.width_mm
            && y_mm + radius_mm <= self.depth_mm
    }

    /// The longest straight line in the room: no leg between two points in it is longer.
    pub fn diagonal_mm(&self) -> f64 {
        self.width_mm.hypot(self.depth_mm)
    }

    /// A place to send the robot to: finite, its whole footprint (`body_radius_mm`) inside the
    /// walls and clear of every known obstacle.
    pub fn check_target(
        &self,
        x_mm: f64,
        y_mm: f64,
        heading_deg: f64,
        body_radius_mm: f64,
    ) -> Result<(), OutOfRoom> {
        finite(x_mm, y_mm, heading_deg)?;
        if !self.fits(x_mm, y_mm, body_radius_mm) {
            return Err(self.outside(x_mm, y_mm, body_radius_mm));
        }
        match self
            .obstacles
            .iter()
            .find(|o| o.overlaps(x_mm, y_mm, body_radius_mm))
        {
            Some(o) => Err(OutOfRoom::InObstacle {
                x_mm,
                y_mm,
                obstacle: o.name.clone(),
            }),
            None => Ok(()),
        }
    }

    /// A pose the robot is said to be in (a confirmation): finite, its centre inside the walls
    /// and not inside a known obstacle. Laxer than [`RoomSettings::check_target`] on purpose: a
    /// robot pushed against the bed, its bumper shell compressed, is closer to it than its
    /// radius, and the operator who says so is right.
    pub fn check_position(&self, pose: &Pose) -> Result<(), OutOfRoom> {
        let (x_mm, y_mm) = (pose.x_mm, pose.y_mm);
        finite(x_mm, y_mm, pose.heading_rad)?;
        if !self.fits(x_mm, y_mm, 0.0) {
            return Err(self.outside(x_mm, y_mm, 0.0));
        }
        match self.obstacles.iter().find(|o| o.contains(x_mm, y_mm)) {
            Some(o) => Err(OutOfRoom::InObstacle {
                x_mm,
                y_mm,
                obstacle: o.name.clone(),
            }),
            None => Ok(()),
        }
    }

    fn outside(&self, x_mm: f64, y_mm: f64, margin_mm: f64) -> OutOfRoom {
        OutOfRoom::OutsideWalls {
            x_mm,
            y_mm,
            margin_mm,
            width_mm: self.width_mm,
            depth_mm: self.depth_mm,
        }
    }
}

fn finite(x_mm: f64, y_mm: f64, heading: f64) -> Result<(), OutOfRoom> {
    for (field, value) in [("x_mm", x_mm), ("y_mm", y_mm), ("heading_deg", heading)] {
        if !value.is_finite() {
            return Err(OutOfRoom::NotFinite { field, value });
        }
    }
    Ok(())
}

/// The room and the robot's footprint: what the mission queue checks every target and every
/// pose confirmation against (one value, so that the queue cannot check one without the other).
#[derive(Debug, Clone, PartialEq)]
pub struct RoomBounds {
    pub room: RoomSettings,
    pub body_radius_mm: f64,
}

impl RoomBounds {
    /// See [`RoomSettings::check_target`].
    pub fn check_target(&self, x_mm: f64, y_mm: f64, heading_deg: f64) -> Result<(), OutOfRoom> {
        self.room
            .check_target(x_mm, y_mm, heading_deg, self.body_radius_mm)
    }

    /// See [`RoomSettings::check_position`].
    pub fn check_position(&self, pose: &Pose) -> Result<(), OutOfRoom> {
        self.room.check_position(pose)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::settings::tests::refused;

    /// `config/default.toml`'s `[room]`, read from the file.
    pub(crate) fn defaults() -> RoomSettings {
        #[derive(Deserialize)]
        struct Defaults {
            room: RoomSettings,
        }
        let d: Defaults = toml::from_str(include_str!("../../../config/default.toml"))
            .expect("config/default.toml reads");
        d.room
    }

    #[test]
    fn a_room_without_width_or_depth_or_larger_than_the_maximum_is_refused() {
        assert!(refused(|c| defaults().check(c)).is_empty());
        let flat = RoomSettings {
            width_mm: 0.0,
            depth_mm: f64::NAN,
            obstacles: Vec::new(),
        };
        assert_eq!(
            refused(|c| flat.check(c)),
            ["room.width_mm", "room.depth_mm"]
        );
        let huge = RoomSettings {
            width_mm: 1e9,
            ..defaults()
        };
        assert_eq!(refused(|c| huge.check(c)), ["room.width_mm"]);
    }

    #[test]
    fn obstacles_outside_the_room_empty_or_named_twice_are_refused_by_index() {
        let bed = defaults().obstacles[0].clone();
        let room = RoomSettings {
            obstacles: vec![
                bed.clone(),
                ObstacleSettings {
                    x_max_mm: 6000.0,
                    ..bed.clone()
                },
                ObstacleSettings {
                    name: "flat".into(),
                    y_max_mm: bed.y_min_mm,
                    ..bed
                },
            ],
            ..defaults()
        };
        assert_eq!(
            refused(|c| room.check(c)),
            [
                "room.obstacles[1].x_max_mm",
                "room.obstacles[1].name",
                "room.obstacles[2].y_max_mm"
            ]
        );
    }

    #[test]
    fn a_body_fits_only_with_its_whole_radius_inside_the_walls() {
        let room = defaults();
        assert!(room.fits(380.0, 380.0, 380.0));
        assert!(!room.fits(379.0, 2000.0, 380.0));
        assert!(!room.fits(2500.0, 3700.0, 380.0));
    }

    /// The go-to to (1e9, −5) and into the bed; the default places are fine.
    #[test]
    fn a_target_far_away_in_the_bed_or_not_finite_is_refused_and_says_why() {
        let room = defaults();
        assert_eq!(room.check_target(3100.0, 1000.0, 0.0, 380.0), Ok(()));
        let far = room.check_target(1e9, -5.0, 0.0, 380.0).unwrap_err();
        assert!(matches!(far, OutOfRoom::OutsideWalls { .. }), "{far}");
        assert_eq!(far.field(), None);
        let bed = room.check_target(4300.0, 1000.0, 0.0, 380.0).unwrap_err();
        assert_eq!(
            bed.to_string(),
            "(4300 mm, 1000 mm) puts the robot inside the `bed` ([[room.obstacles]])"
        );
        // Beside the bed but with the footprint over its edge.
        assert!(room.check_target(3300.0, 1000.0, 0.0, 380.0).is_err());
        let nan = room
            .check_target(1000.0, 1000.0, f64::NAN, 380.0)
            .unwrap_err();
        assert_eq!(nan.field(), Some("heading_deg"));
    }

    #[test]
    fn a_confirmed_position_needs_only_its_centre_on_the_floor() {
        let room = defaults();
        let at = |x, y| room.check_position(&Pose::new(x, y, 0.0));
        assert_eq!(at(100.0, 100.0), Ok(()));
        assert_eq!(at(3500.0, 1000.0), Ok(()), "against the bed");
        assert!(matches!(
            at(1e308, 0.0),
            Err(OutOfRoom::OutsideWalls { .. })
        ));
        assert!(matches!(
            at(4300.0, 1000.0),
            Err(OutOfRoom::InObstacle { .. })
        ));
        assert_eq!(at(f64::INFINITY, 0.0).unwrap_err().field(), Some("x_mm"));
    }
}
