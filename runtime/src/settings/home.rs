//! `[home]`: the cleared corner where the robot renews its absolute position, and the check
//! that the range finders can actually fix the pose from the home place.

use super::{Checker, PointSettings, RangingSettings, RoomSettings};
use crate::pose::Pose;
use serde::{Deserialize, Serialize};

/// `[home]`: the cleared corner where the robot renews its absolute position (the paper's
/// section V), and when a fix is believed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomeSettings {
    /// Where the two walls meet.
    pub corner: PointSettings,
    /// Direction of each wall from the corner (degrees from the X axis).
    pub wall_directions_deg: [f64; 2],
    /// Rotations (degrees, from the home heading) at which every sensor is read; one view is
    /// enough with sensors that see both walls at once, a single sensor needs several.
    pub views_deg: Vec<f64>,
    /// Readings per sensor and view; outliers are rejected and a majority must agree.
    pub readings: u32,
    /// Readings farther than this from their median are outliers.
    pub outlier_mm: f64,
    /// A range disagreeing with the walls by more than this rejects the fix.
    pub max_residual_mm: f64,
    /// A fix moving the pose farther than this from odometry is rejected (something stands in
    /// front of a wall, or the robot is not where it thinks).
    pub max_correction_mm: f64,
    pub max_correction_deg: f64,
    /// The wheels must have been still for this long before ranges are taken.
    pub settle_ms: u64,
}

impl HomeSettings {
    pub fn walls(&self) -> [crate::range_fix::Wall; 2] {
        self.wall_directions_deg.map(|d| crate::range_fix::Wall {
            from_x_mm: self.corner.x_mm,
            from_y_mm: self.corner.y_mm,
            direction_rad: d.to_radians(),
        })
    }

    pub fn bounds(&self) -> crate::range_fix::FixBounds {
        crate::range_fix::FixBounds {
            max_residual_mm: self.max_residual_mm,
            max_correction_mm: self.max_correction_mm,
            max_correction_rad: self.max_correction_deg.to_radians(),
        }
    }

    pub fn check(&self, room: &RoomSettings, c: &mut Checker) {
        let (x, y) = (self.corner.x_mm, self.corner.y_mm);
        if !(x.is_finite()
            && y.is_finite()
            && (0.0..=room.width_mm).contains(&x)
            && (0.0..=room.depth_mm).contains(&y))
        {
            c.invalid(
                "home.corner",
                format!("({x} mm, {y} mm)"),
                "a point inside the room",
            );
        }
        let [a, b] = self.wall_directions_deg;
        let between = crate::pose::wrap_angle((a - b).to_radians())
            .abs()
            .to_degrees();
        if !(a.is_finite() && b.is_finite() && (30.0..=150.0).contains(&between)) {
            c.invalid(
                "home.wall_directions_deg",
                format!("[{a}, {b}]"),
                "two wall directions 30° to 150° apart (a corner)",
            );
        }
        if self.views_deg.is_empty()
            || self
                .views_deg
                .iter()
                .any(|v| !(v.is_finite() && v.abs() <= 180.0))
        {
            c.invalid(
                "home.views_deg",
                format!("{:?}", self.views_deg),
                "one or more rotations from -180 to 180 degrees",
            );
        }
        if !(1..=50).contains(&self.readings) {
            c.invalid(
                "home.readings",
                self.readings,
                "1 to 50 readings per sensor and view",
            );
        }
        c.positive("home.outlier_mm", self.outlier_mm, "millimetres");
        c.positive("home.max_residual_mm", self.max_residual_mm, "millimetres");
        c.positive(
            "home.max_correction_mm",
            self.max_correction_mm,
            "millimetres",
        );
        c.within(
            "home.max_correction_deg",
            self.max_correction_deg,
            0.0,
            90.0,
            "degrees",
        );
        if self.settle_ms > 10_000 {
            c.invalid("home.settle_ms", self.settle_ms, "0 to 10000 milliseconds");
        }
    }
}

/// Checks that the range finders can fix the pose from the home place: enough of their rays,
/// at the configured views, reach the corner's walls within range, and together they determine
/// x, y and θ. A home that faces away from its corner is refused here rather than found lost on
/// the first home mission. Without sensors there is nothing to check (no re-localisation).
///
/// # Why validation runs the solver
///
/// Whether a fix is possible depends on everything at once: the sensor mounts, the views, the
/// home pose, the corner's walls and the usable range. No rule on single keys captures that
/// (a sensor that sees one wall is fine if another sees the other and a third gives θ), so a
/// simpler check would either refuse layouts that work or accept ones that never fix. The one
/// faithful test is the one the home mission will run: predict the ranges from home and hand
/// them to the same [`solve`](crate::range_fix::solve), from a guess a little off home. It is
/// pure (no device, no clock) and a few iterations of a 3 × 3 least-squares, so it costs
/// nothing at start-up, and a failure names the solver's reason.
pub fn check_relocalisation(
    home: &Pose,
    settings: &HomeSettings,
    ranging: &RangingSettings,
    c: &mut Checker,
) {
    use crate::range_fix::{Observation, predicted_range, solve};
    if ranging.sensors.is_empty() {
        return;
    }
    let walls = settings.walls();
    let observations: Vec<Observation> = settings
        .views_deg
        .iter()
        .flat_map(|v| {
            ranging
                .sensors
                .iter()
                .map(move |s| (v.to_radians(), s.mount()))
        })
        .filter_map(|(view_rad, sensor)| {
            predicted_range(&walls, home, &sensor, view_rad)
                .filter(|d| (ranging.min_range_mm..=ranging.max_range_mm).contains(d))
                .map(|range_mm| Observation {
                    sensor,
                    view_rad,
                    range_mm,
                })
        })
        .collect();
    let guess = Pose::new(home.x_mm + 20.0, home.y_mm - 20.0, home.heading_rad + 0.02);
    if let Err(e) = solve(&walls, &observations, guess) {
        c.invalid(
            "home",
            format!("the home place {home} with {} range finder(s)", ranging.sensors.len()),
            format!("sensors and views that fix the pose from home ({e}); face the corner, add views_deg, or set ranging.sensors = [] to go without re-localisation"),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::ranging::tests::defaults as ranging;
    use crate::settings::room::tests::defaults as room;
    use crate::settings::tests::refused;

    /// `config/default.toml`'s `[home]`.
    fn defaults() -> HomeSettings {
        HomeSettings {
            corner: PointSettings {
                x_mm: 0.0,
                y_mm: 0.0,
            },
            wall_directions_deg: [0.0, 90.0],
            views_deg: vec![0.0],
            readings: 5,
            outlier_mm: 20.0,
            max_residual_mm: 15.0,
            max_correction_mm: 150.0,
            max_correction_deg: 5.0,
            settle_ms: 200,
        }
    }

    #[test]
    fn a_corner_outside_the_room_and_parallel_walls_are_refused() {
        assert!(refused(|c| defaults().check(&room(), c)).is_empty());
        let h = HomeSettings {
            corner: PointSettings {
                x_mm: -10.0,
                y_mm: 0.0,
            },
            wall_directions_deg: [0.0, 180.0],
            views_deg: vec![],
            readings: 0,
            ..defaults()
        };
        assert_eq!(
            refused(|c| h.check(&room(), c)),
            [
                "home.corner",
                "home.wall_directions_deg",
                "home.views_deg",
                "home.readings"
            ]
        );
    }

    /// The default home (700, 700) faces the corner at 180°: the front pair sees x = 0, the
    /// left pair y = 0. Turned to face the room, no sensor reaches a wall of the corner.
    #[test]
    fn a_home_facing_away_from_its_corner_is_refused_and_no_sensors_need_no_fix() {
        let check = |heading_deg, ranging: &RangingSettings| {
            let home = Pose::from_degrees(700.0, 700.0, heading_deg);
            refused(|c| check_relocalisation(&home, &defaults(), ranging, c))
        };
        assert!(check(180.0, &ranging()).is_empty());
        assert_eq!(check(0.0, &ranging()), ["home"]);
        let none = RangingSettings {
            sensors: vec![],
            ..ranging()
        };
        assert!(check(0.0, &none).is_empty());
    }
}
