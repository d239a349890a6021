//! `[watchdog]`: when the collision watchdog stops the robot.

use super::Checker;
use serde::{Deserialize, Serialize};

/// `[watchdog]`: when the collision watchdog stops the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSettings {
    /// Samples may be missing for this many sample periods before the robot is stopped.
    pub stale_after_periods: u32,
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

impl WatchdogSettings {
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
        };
        assert_eq!(
            refused(|c| w.check(c)),
            [
                "watchdog.stale_after_periods",
                "watchdog.overrun_limit_periods",
                "watchdog.stall_after_ms",
                "watchdog.stall_min_command",
                "watchdog.jump_margin"
            ]
        );
    }
}
