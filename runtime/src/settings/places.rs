//! `[places]`: the named poses, `home` among them.

use super::{Checker, RoomSettings};
use crate::pose::Pose;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A named pose, as written in config (degrees for people).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceSettings {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

impl PlaceSettings {
    pub fn pose(&self) -> Pose {
        Pose::from_degrees(self.x_mm, self.y_mm, self.heading_deg)
    }
}

/// `[places]`: named poses; `home` is required (the robot starts there and returns there to
/// renew its absolute position).
pub type Places = BTreeMap<String, PlaceSettings>;

/// Checks that every place is a finite pose whose body fits in the room, and that `home` exists.
pub fn check_places(places: &Places, room: &RoomSettings, body_radius_mm: f64, c: &mut Checker) {
    if !places.contains_key("home") {
        c.invalid(
            "places.home",
            "(missing)",
            "a `home` place: the robot starts there and re-localises there",
        );
    }
    for (name, place) in places {
        let key = format!("places.{name}");
        if !(place.x_mm.is_finite() && place.y_mm.is_finite() && place.heading_deg.is_finite()) {
            c.invalid(
                &key,
                format!("{place:?}"),
                "finite x_mm, y_mm and heading_deg",
            );
        } else if !room.fits(place.x_mm, place.y_mm, body_radius_mm) {
            c.invalid(
                &key,
                format!("({} mm, {} mm)", place.x_mm, place.y_mm),
                format!(
                    "a point at least the body radius ({body_radius_mm} mm) inside the {} × {} mm room",
                    room.width_mm, room.depth_mm
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::room::tests::defaults as room;
    use crate::settings::tests::refused;

    fn at(x_mm: f64, y_mm: f64) -> PlaceSettings {
        PlaceSettings {
            x_mm,
            y_mm,
            heading_deg: 0.0,
        }
    }

    #[test]
    fn a_missing_home_is_refused() {
        let places = Places::from([("shelf".to_string(), at(2400.0, 3000.0))]);
        assert_eq!(
            refused(|c| check_places(&places, &room(), 380.0, c)),
            ["places.home"]
        );
    }

    #[test]
    fn a_place_the_body_does_not_fit_at_or_not_finite_is_refused_by_name() {
        let places = Places::from([
            ("home".to_string(), at(700.0, 700.0)),
            ("corner".to_string(), at(100.0, 100.0)),
            ("nowhere".to_string(), at(f64::NAN, 100.0)),
        ]);
        assert_eq!(
            refused(|c| check_places(&places, &room(), 380.0, c)),
            ["places.corner", "places.nowhere"]
        );
    }
}
