//! `[places]`: the named poses, `home` among them.

use super::{Checker, RoomSettings};
use crate::pose::Pose;
use crate::text::{Escaped, MAX_NAME_CHARS, check_text};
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

/// Checks that every place has a printable name and is a finite pose whose body fits in the
/// room clear of its known obstacles, and that `home` exists.
pub fn check_places(places: &Places, room: &RoomSettings, body_radius_mm: f64, c: &mut Checker) {
    if !places.contains_key("home") {
        c.invalid(
            "places.home",
            "(missing)",
            "a `home` place: the robot starts there and re-localises there",
        );
    }
    for (name, place) in places {
        let key = format!("places.{}", Escaped(name));
        if let Err(e) = check_text(name, MAX_NAME_CHARS) {
            c.invalid(
                &key,
                "(its name)",
                format!("a printable name, but the name {e}"),
            );
            continue;
        }
        if let Err(e) = room.check_target(place.x_mm, place.y_mm, place.heading_deg, body_radius_mm)
        {
            let key = match e.field() {
                Some(field) => format!("{key}.{field}"),
                None => key,
            };
            c.invalid(
                key,
                format!("({} mm, {} mm)", place.x_mm, place.y_mm),
                format!("a place the robot's {body_radius_mm} mm footprint fits at, but {e}"),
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
            ["places.corner", "places.nowhere.x_mm"]
        );
    }

    #[test]
    fn a_place_in_a_known_obstacle_or_with_an_unprintable_name_is_refused() {
        let places = Places::from([
            ("home".to_string(), at(700.0, 700.0)),
            ("in-bed".to_string(), at(4300.0, 1000.0)),
            ("bad\nname".to_string(), at(1000.0, 1000.0)),
        ]);
        assert_eq!(
            refused(|c| check_places(&places, &room(), 380.0, c)),
            ["places.bad\\nname", "places.in-bed"]
        );
    }
}
