//! `[navigation]`: when a drive counts as arrived, and what a drive that did not arrive means for
//! its mission.

use super::{Checker, PlatformSettings};
use crate::arrival::Tolerance;
use serde::{Deserialize, Serialize};

pub use crate::arrival::OffTarget;

/// Position tolerance when none is configured, on an encoder fine enough for it (the paper's
/// platform: 1.5 mm is ¾ of its 2 mm pulse).
pub const DEFAULT_POSITION_TOLERANCE_MM: f64 = 1.5;
/// Heading tolerance when none is configured, on an encoder fine enough for it.
pub const DEFAULT_HEADING_TOLERANCE_DEG: f64 = 0.2;
/// With no tolerance configured, the position tolerance is at least this many pulses of wheel
/// travel: the planner rounds every target to whole pulses and the correction moves are made of
/// whole pulses too, so a tolerance must leave room for the rounding (½ pulse) and one pulse of
/// controller residual shared between the wheels.
const DEFAULT_POSITION_TOLERANCE_PULSES: f64 = 0.75;
/// ... and the heading tolerance at least one heading quantum (one pulse on one wheel over the
/// wheel base, the finest turn a split rotation makes).
const DEFAULT_HEADING_TOLERANCE_QUANTA: f64 = 1.0;
/// An explicit tolerance finer than this share of a pulse (of a heading quantum) is refused: the
/// planner's whole-pulse targets are half a pulse from the goal at worst, so a finer tolerance is
/// met by luck, and every drive would spend all its correction moves trying.
const FINEST_TOLERANCE_SHARE: f64 = 0.5;

/// `[navigation]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigationSettings {
    /// A final position miss (odometry) beyond this gets a correction move. Unset: the larger
    /// of 1.5 mm and ¾ of a pulse of wheel travel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_tolerance_mm: Option<f64>,
    /// A final heading miss beyond this gets a correction move. Unset: the larger of 0.2° and
    /// one heading quantum (`platform.mm_per_pulse` / `platform.wheel_base_mm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_tolerance_deg: Option<f64>,
    /// Correction moves at most per drive (0: none).
    pub max_corrections: u32,
    /// What a drive that ends off target does to its mission (a segment whose overshoot
    /// correction timed out, or a final miss beyond the tolerance after every correction move).
    #[serde(default)]
    pub off_target: OffTarget,
}

/// One pulse on one wheel turns the platform by this much (radians).
pub fn heading_quantum_rad(platform: &PlatformSettings) -> f64 {
    platform.mm_per_pulse / platform.wheel_base_mm
}

impl NavigationSettings {
    /// The tolerance in force on `platform`: the configured one, or the one derived from the
    /// encoder's resolution.
    pub fn tolerance(&self, platform: &PlatformSettings) -> Tolerance {
        let position_mm = self.goal_tolerance_mm.unwrap_or_else(|| {
            DEFAULT_POSITION_TOLERANCE_MM
                .max(DEFAULT_POSITION_TOLERANCE_PULSES * platform.mm_per_pulse)
        });
        let heading_rad = self.goal_tolerance_deg.map_or_else(
            || {
                DEFAULT_HEADING_TOLERANCE_DEG
                    .to_radians()
                    .max(DEFAULT_HEADING_TOLERANCE_QUANTA * heading_quantum_rad(platform))
            },
            f64::to_radians,
        );
        Tolerance {
            position_mm,
            heading_rad,
            max_corrections: self.max_corrections,
            off_target: self.off_target,
        }
    }

    pub fn check(&self, platform: &PlatformSettings, c: &mut Checker) {
        if let Some(mm) = self.goal_tolerance_mm {
            c.positive("navigation.goal_tolerance_mm", mm, "millimetres");
            let finest = FINEST_TOLERANCE_SHARE * platform.mm_per_pulse;
            if mm.is_finite() && mm > 0.0 && mm < finest {
                c.invalid(
                    "navigation.goal_tolerance_mm",
                    mm,
                    format!(
                        "at least half a pulse of wheel travel ({finest} mm at platform.mm_per_pulse = {}): \
                         the encoder cannot place the robot finer; leave it unset to derive it",
                        platform.mm_per_pulse
                    ),
                );
            }
        }
        if let Some(deg) = self.goal_tolerance_deg {
            c.positive("navigation.goal_tolerance_deg", deg, "degrees");
            let finest = (FINEST_TOLERANCE_SHARE * heading_quantum_rad(platform)).to_degrees();
            if deg.is_finite() && deg > 0.0 && deg < finest {
                c.invalid(
                    "navigation.goal_tolerance_deg",
                    deg,
                    format!(
                        "at least half a heading quantum ({finest:.3}°: one pulse of \
                         platform.mm_per_pulse = {} mm over platform.wheel_base_mm = {} mm): \
                         the encoder cannot turn the robot finer; leave it unset to derive it",
                        platform.mm_per_pulse, platform.wheel_base_mm
                    ),
                );
            }
        }
        if self.max_corrections > 5 {
            c.invalid("navigation.max_corrections", self.max_corrections, "0 to 5");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::tests::paper_platform;

    fn unset() -> NavigationSettings {
        NavigationSettings {
            goal_tolerance_mm: None,
            goal_tolerance_deg: None,
            max_corrections: 2,
            off_target: OffTarget::Fail,
        }
    }

    #[test]
    fn the_derived_tolerance_is_the_papers_on_its_platform_and_follows_a_coarse_encoder() {
        let paper = unset().tolerance(&paper_platform());
        assert_eq!(paper.position_mm, 1.5);
        assert!((paper.heading_rad - 0.2_f64.to_radians()).abs() < 1e-12);
        let coarse = PlatformSettings {
            mm_per_pulse: 5.0,
            ..paper_platform()
        };
        let t = unset().tolerance(&coarse);
        assert_eq!(t.position_mm, 3.75);
        assert!((t.heading_rad - 5.0 / 600.0).abs() < 1e-12);
    }

    #[test]
    fn a_tolerance_finer_than_the_encoder_is_refused_naming_the_key() {
        let coarse = PlatformSettings {
            mm_per_pulse: 5.0,
            ..paper_platform()
        };
        let nav = NavigationSettings {
            goal_tolerance_mm: Some(1.5),
            goal_tolerance_deg: Some(0.2),
            ..unset()
        };
        let mut c = Checker::new();
        nav.check(&coarse, &mut c);
        let keys: Vec<&str> = c.issues().iter().map(|i| i.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "navigation.goal_tolerance_mm",
                "navigation.goal_tolerance_deg"
            ]
        );
        assert!(c.issues()[0].allowed.contains("2.5 mm"), "{:?}", c.issues());
        // The same values are fine on the paper's 2 mm pulses.
        let mut c = Checker::new();
        nav.check(&paper_platform(), &mut c);
        assert!(c.issues().is_empty(), "{:?}", c.issues());
    }
}
