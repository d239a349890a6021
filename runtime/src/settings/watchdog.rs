//! `[watchdog]`: when the collision watchdog stops the robot.

use super::Checker;
use serde::{Deserialize, Serialize};

/// `[watchdog]`: when the collision watchdog stops the robot, and how a contact is backed off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSettings {
    /// Samples may always be missing for this many sample periods (a late sample is not yet a
    /// fault); past it, the blind-travel bound decides.
    pub stale_after_periods: u32,
    /// The farthest the robot may move without a fresh counter sample before it is stopped
    /// (mm). Unset: the robot's fastest configured speed for max(0.25 s, 5 periods) — 50 mm at
    /// 200 mm/s and 50 ms — so a scheduling hiccup at walking speed is not a fault, while a
    /// silent counter still stops it within this distance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blind_travel_mm: Option<f64>,
    /// Samples missing this long stop the robot however slowly it moves (ms). Unset:
    /// max(1000 ms, 10 periods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silent_after_ms: Option<u64>,
    /// Each bumper switch's bearing from the heading, counter-clockwise (degrees; switch i is
    /// entry i): which way the robot may back off a contact. The default is eight switches 45°
    /// apart from the front, as the simulator's shell has them.
    #[serde(default = "default_bearings")]
    pub bumper_bearings_deg: Vec<f64>,
    /// Backing off a contact under a protective stop: the centre's speed (at most 50 mm/s) and
    /// how far per protective stop.
    #[serde(default = "default_recovery_speed")]
    pub recovery_speed_mm_s: f64,
    #[serde(default = "default_recovery_travel")]
    pub recovery_travel_mm: f64,
    /// A wheel commanded to move whose counter has not changed for this long is stalled (a
    /// blocked wheel, a dead encoder).
    pub stall_after_ms: u64,
    /// Commands at or below this fraction of full drive may not move a wheel (friction), so they
    /// never count towards a stall.
    pub stall_min_command: f64,
    /// A counter changing by more than full-drive speed × period × this factor between two
    /// samples is garbage.
    pub jump_margin: f64,
    /// This many overruns in a row (cycles that did not get their command written within the
    /// period) stop the robot. The default leaves room for a loaded machine's hiccups: ten in a
    /// row is half a second of a 50 ms loop not keeping its period.
    #[serde(default = "default_overrun_limit")]
    pub overrun_limit_periods: u32,
}

fn default_overrun_limit() -> u32 {
    10
}

fn default_bearings() -> Vec<f64> {
    (0..8).map(|i| f64::from(i) * 45.0).collect()
}

fn default_recovery_speed() -> f64 {
    50.0
}

fn default_recovery_travel() -> f64 {
    200.0
}

/// The fastest creep a contact is backed off at (the bound: a person beside the robot
/// can stop a shell pushing at walking pace with a hand).
pub const MAX_RECOVERY_SPEED_MM_S: f64 = 50.0;

impl WatchdogSettings {
    /// When missing samples stop the robot, for a loop of `period` whose fastest configured
    /// speed is `fastest_mm_s`.
    pub fn stale_bounds(
        &self,
        period: std::time::Duration,
        fastest_mm_s: f64,
    ) -> crate::actors::watchdog::StaleBounds {
        use std::time::Duration;
        let blind_s = (5.0 * period.as_secs_f64()).max(0.25);
        crate::actors::watchdog::StaleBounds {
            blind_travel_mm: self.blind_travel_mm.unwrap_or(fastest_mm_s * blind_s),
            floor: period * self.stale_after_periods,
            silent_after: self.silent_after_ms.map_or(
                (period * 10).max(Duration::from_secs(1)),
                Duration::from_millis,
            ),
            period,
        }
    }

    /// How a contact is backed off.
    pub fn recovery(&self) -> crate::actors::motion::RecoveryLimits {
        crate::actors::motion::RecoveryLimits {
            speed_mm_s: self.recovery_speed_mm_s,
            travel_mm: self.recovery_travel_mm,
        }
    }

    /// The switches' bearings in radians.
    pub fn bumper_bearings_rad(&self) -> Vec<f64> {
        self.bumper_bearings_deg
            .iter()
            .map(|d| d.to_radians())
            .collect()
    }

    pub fn stall_after(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.stall_after_ms)
    }

    pub fn check(&self, c: &mut Checker) {
        if self.stale_after_periods < 2 {
            c.invalid(
                "watchdog.stale_after_periods",
                self.stale_after_periods,
                "2 or more periods (one late sample is not yet a fault)",
            );
        }
        if self.overrun_limit_periods < 2 {
            c.invalid(
                "watchdog.overrun_limit_periods",
                self.overrun_limit_periods,
                "2 or more periods (one overrun is not yet a fault)",
            );
        }
        if !(50..=10_000).contains(&self.stall_after_ms) {
            c.invalid(
                "watchdog.stall_after_ms",
                self.stall_after_ms,
                "50 to 10000 milliseconds",
            );
        }
        c.within(
            "watchdog.stall_min_command",
            self.stall_min_command,
            0.0,
            0.5,
            "of full drive",
        );
        c.within(
            "watchdog.jump_margin",
            self.jump_margin,
            1.0,
            100.0,
            "times",
        );
        if let Some(mm) = self.blind_travel_mm {
            c.within("watchdog.blind_travel_mm", mm, 1.0, 5_000.0, "millimetres");
        }
        if let Some(ms) = self.silent_after_ms
            && !(50..=60_000).contains(&ms)
        {
            c.invalid("watchdog.silent_after_ms", ms, "50 to 60000 milliseconds");
        }
        c.within(
            "watchdog.recovery_speed_mm_s",
            self.recovery_speed_mm_s,
            1.0,
            MAX_RECOVERY_SPEED_MM_S,
            "millimetres per second (a creep a hand can stop)",
        );
        c.within(
            "watchdog.recovery_travel_mm",
            self.recovery_travel_mm,
            0.0,
            1_000.0,
            "millimetres",
        );
        if self.bumper_bearings_deg.len() > 32 {
            c.invalid(
                "watchdog.bumper_bearings_deg",
                self.bumper_bearings_deg.len(),
                "at most 32 switches (the bumper state's bits)",
            );
        }
        for (i, b) in self.bumper_bearings_deg.iter().enumerate() {
            c.within(
                &format!("watchdog.bumper_bearings_deg[{i}]"),
                *b,
                -360.0,
                360.0,
                "degrees",
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::tests::refused;

    /// `config/default.toml`'s `[watchdog]`.
    fn defaults() -> WatchdogSettings {
        WatchdogSettings {
            stale_after_periods: 2,
            blind_travel_mm: None,
            silent_after_ms: None,
            bumper_bearings_deg: default_bearings(),
            recovery_speed_mm_s: 50.0,
            recovery_travel_mm: 200.0,
            stall_after_ms: 1000,
            stall_min_command: 0.15,
            jump_margin: 2.0,
            overrun_limit_periods: 10,
        }
    }

    #[test]
    fn one_period_limits_a_short_stall_time_and_a_margin_below_one_are_refused() {
        assert!(refused(|c| defaults().check(c)).is_empty());
        let w = WatchdogSettings {
            stale_after_periods: 1,
            overrun_limit_periods: 1,
            stall_after_ms: 10,
            stall_min_command: 0.6,
            jump_margin: 0.5,
            recovery_speed_mm_s: 80.0,
            ..defaults()
        };
        assert_eq!(
            refused(|c| w.check(c)),
            [
                "watchdog.stale_after_periods",
                "watchdog.overrun_limit_periods",
                "watchdog.stall_after_ms",
                "watchdog.stall_min_command",
                "watchdog.jump_margin",
                "watchdog.recovery_speed_mm_s"
            ]
        );
    }

    #[test]
    fn the_blind_bound_is_derived_from_the_speed_and_the_period() {
        use std::time::Duration;
        let b = defaults().stale_bounds(Duration::from_millis(50), 200.0);
        assert_eq!(b.blind_travel_mm, 50.0);
        assert_eq!(b.floor, Duration::from_millis(100));
        assert_eq!(b.silent_after, Duration::from_secs(1));
        let slow_loop = defaults().stale_bounds(Duration::from_millis(100), 200.0);
        assert_eq!(slow_loop.blind_travel_mm, 100.0);
        let set = WatchdogSettings {
            blind_travel_mm: Some(30.0),
            silent_after_ms: Some(400),
            ..defaults()
        }
        .stale_bounds(Duration::from_millis(50), 200.0);
        assert_eq!(
            (set.blind_travel_mm, set.silent_after),
            (30.0, Duration::from_millis(400))
        );
    }
}
