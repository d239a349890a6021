//! Where the obstacles are relative to the round body: the clearance that blocks the rigid body and
//! the bumper switches that close on the shell.

use crate::settings::BoxSettings;
use bedside_runtime::hal::BumperState;
use bedside_runtime::pose::{Pose, wrap_angle};
use bedside_runtime::settings::RoomSettings;
use nalgebra::{Point2, Vector2};
use std::f64::consts::TAU;

/// Number of bumper switches around the body. They split the shell into equal sectors counted
/// counter-clockwise from the heading: bit 0 is centred on the front, bit 2 on the left, bit 4
/// on the rear and bit 6 on the right, each 45° wide. A contact sets the bit of the sector facing
/// the nearest point of the obstacle.
pub const SECTORS: u32 = 8;

/// The walls of the room and the boxes in it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Obstacles {
    pub room: RoomSettings,
    pub boxes: Vec<BoxSettings>,
}

impl Obstacles {
    /// For every wall and box: the distance from `centre` to its nearest point and the direction
    /// towards that point (zero when the centre is inside a box: no direction is defined).
    fn nearest_points(
        &self,
        centre: Point2<f64>,
    ) -> impl Iterator<Item = (f64, Vector2<f64>)> + '_ {
        let walls = [
            (centre.x, Vector2::new(-1.0, 0.0)),
            (centre.y, Vector2::new(0.0, -1.0)),
            (self.room.width_mm - centre.x, Vector2::new(1.0, 0.0)),
            (self.room.depth_mm - centre.y, Vector2::new(0.0, 1.0)),
        ];
        let boxes = self.boxes.iter().map(move |b| {
            // max/min rather than clamp: clamp panics on reversed or NaN bounds from a bad config.
            let nearest = Point2::new(
                centre.x.max(b.x_min_mm).min(b.x_max_mm),
                centre.y.max(b.y_min_mm).min(b.y_max_mm),
            );
            let offset = nearest - centre;
            (offset.norm(), offset)
        });
        walls.into_iter().chain(boxes)
    }

    /// Distance from `centre` to the nearest obstacle (negative outside a wall).
    pub fn clearance(&self, centre: Point2<f64>) -> f64 {
        self.nearest_points(centre)
            .map(|(d, _)| d)
            .fold(f64::INFINITY, f64::min)
    }

    /// The switches closed for a body of `radius_mm` at `pose`.
    pub fn bumpers(&self, pose: &Pose, radius_mm: f64) -> BumperState {
        let centre = pose.position();
        let closed_mask = self
            .nearest_points(centre)
            .filter(|(d, _)| *d <= radius_mm)
            .fold(0, |mask, (_, towards)| {
                mask | sector_bit(towards, pose.heading_rad)
            });
        BumperState { closed_mask }
    }
}

/// The bit of the sector facing `towards`; every bit when there is no direction (the centre is
/// inside an obstacle, only possible when a box is dropped onto the robot at run time).
fn sector_bit(towards: Vector2<f64>, heading_rad: f64) -> u32 {
    if towards == Vector2::zeros() {
        return (1 << SECTORS) - 1;
    }
    let relative = wrap_angle(towards.y.atan2(towards.x) - heading_rad);
    let sector = (relative / (TAU / f64::from(SECTORS)))
        .round()
        .rem_euclid(f64::from(SECTORS));
    // `sector` is a whole number in [0, SECTORS), so the cast is exact.
    1 << (sector as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obstacles() -> Obstacles {
        Obstacles {
            room: RoomSettings {
                width_mm: 6000.0,
                depth_mm: 4000.0,
                obstacles: Vec::new(),
            },
            boxes: vec![BoxSettings {
                name: "bed".into(),
                x_min_mm: 3000.0,
                y_min_mm: 1000.0,
                x_max_mm: 4000.0,
                y_max_mm: 2000.0,
            }],
        }
    }

    #[test]
    fn clearance_is_distance_to_nearest_wall_or_box() {
        let o = obstacles();
        assert_eq!(o.clearance(Point2::new(1000.0, 2000.0)), 1000.0);
        assert_eq!(o.clearance(Point2::new(2700.0, 1500.0)), 300.0);
        // Past the corner (4000, 2000): the diagonal of a 300-400-500 triangle.
        assert_eq!(o.clearance(Point2::new(4300.0, 2400.0)), 500.0);
        assert_eq!(o.clearance(Point2::new(-5.0, 2000.0)), -5.0);
    }

    #[test]
    fn bumper_bit_faces_the_contact() {
        let o = obstacles();
        let facing_box = Pose::from_degrees(2650.0, 1500.0, 0.0);
        assert_eq!(o.bumpers(&facing_box, 400.0).closed_mask, 1 << 0);
        let box_on_right = Pose::from_degrees(2650.0, 1500.0, 90.0);
        assert_eq!(o.bumpers(&box_on_right, 400.0).closed_mask, 1 << 6);
        let backing_into_box = Pose::from_degrees(2650.0, 1500.0, 180.0);
        assert_eq!(o.bumpers(&backing_into_box, 400.0).closed_mask, 1 << 4);
        // In the corner at the origin heading +x: the left wall (x = 0) is behind, y = 0 on the right.
        let corner = Pose::from_degrees(350.0, 350.0, 0.0);
        assert_eq!(o.bumpers(&corner, 400.0).closed_mask, (1 << 4) | (1 << 6));
        assert!(!o.bumpers(&facing_box, 340.0).any_closed());
    }
}
