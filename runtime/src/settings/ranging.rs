//! `[ranging]`: the ultrasonic range finders on the body.

use super::Checker;
use serde::{Deserialize, Serialize};

/// One ultrasonic sensor: where it sits on the body (robot frame: x forward, y to the left of
/// the centre point) and which way it points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSettings {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

impl SensorSettings {
    pub fn mount(&self) -> crate::range_fix::SensorMount {
        crate::range_fix::SensorMount {
            x_mm: self.x_mm,
            y_mm: self.y_mm,
            heading_rad: self.heading_deg.to_radians(),
        }
    }
}

/// `[ranging]`: the ultrasonic range finders on the body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangingSettings {
    pub sensors: Vec<SensorSettings>,
    /// Readings outside [min, max] are errors (too close to echo, or no echo at all).
    pub min_range_mm: f64,
    pub max_range_mm: f64,
    /// A reading that takes longer is abandoned as a timeout (it never holds up anything else:
    /// ranging runs off the control path).
    pub read_timeout_ms: u64,
}

impl RangingSettings {
    pub fn read_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.read_timeout_ms)
    }

    pub fn check(&self, body_radius_mm: f64, c: &mut Checker) {
        for (i, s) in self.sensors.iter().enumerate() {
            let key = format!("ranging.sensors[{i}]");
            if !(s.x_mm.is_finite() && s.y_mm.is_finite()) || s.x_mm.hypot(s.y_mm) > body_radius_mm
            {
                c.invalid(
                    &key,
                    format!("({} mm, {} mm)", s.x_mm, s.y_mm),
                    format!("a mount on the body, within platform.body_radius_mm ({body_radius_mm} mm) of the centre"),
                );
            }
            if !s.heading_deg.is_finite() {
                c.invalid(
                    format!("{key}.heading_deg"),
                    s.heading_deg,
                    "a finite angle",
                );
            }
        }
        c.positive("ranging.min_range_mm", self.min_range_mm, "millimetres");
        if !(self.max_range_mm.is_finite() && self.max_range_mm > self.min_range_mm) {
            c.invalid(
                "ranging.max_range_mm",
                self.max_range_mm,
                "a range above ranging.min_range_mm",
            );
        }
        if !(1..=5000).contains(&self.read_timeout_ms) {
            c.invalid(
                "ranging.read_timeout_ms",
                self.read_timeout_ms,
                "1 to 5000 milliseconds",
            );
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::settings::tests::{paper_platform, refused};

    /// `config/default.toml`'s `[ranging]`.
    pub(crate) fn defaults() -> RangingSettings {
        let at = |x_mm, y_mm, heading_deg| SensorSettings {
            x_mm,
            y_mm,
            heading_deg,
        };
        RangingSettings {
            sensors: vec![
                at(280.0, 230.0, 0.0),
                at(280.0, -230.0, 0.0),
                at(230.0, 280.0, 90.0),
                at(-230.0, 280.0, 90.0),
            ],
            min_range_mm: 30.0,
            max_range_mm: 4000.0,
            read_timeout_ms: 100,
        }
    }

    #[test]
    fn a_sensor_off_the_body_and_an_empty_range_are_refused() {
        let radius = paper_platform().body_radius_mm;
        assert!(refused(|c| defaults().check(radius, c)).is_empty());
        let mut r = RangingSettings {
            max_range_mm: 30.0,
            read_timeout_ms: 0,
            ..defaults()
        };
        r.sensors[1].x_mm = 400.0;
        r.sensors[2].heading_deg = f64::NAN;
        assert_eq!(
            refused(|c| r.check(radius, c)),
            [
                "ranging.sensors[1]",
                "ranging.sensors[2].heading_deg",
                "ranging.max_range_mm",
                "ranging.read_timeout_ms"
            ]
        );
    }
}
