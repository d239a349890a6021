//! The `[odrive]` configuration section: which CAN interface, which node drives which wheel and in
//! which direction, the gearing, and the timing of the safety checks.

use crate::protocol::MAX_NODE_ID;
use crate::units::WheelScale;
use bedside_runtime::settings::{Checker, PlatformSettings};
use bedside_runtime::wheels::WheelPair;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// `[odrive]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdriveSettings {
    /// SocketCAN interface, e.g. `can0` (bring it up at the drives' bit rate first).
    pub interface: String,
    /// Motor turns per wheel turn (1 for a direct drive or hub motor).
    pub gear_ratio: f64,
    /// The drives' heartbeat period (`axis.config.can.heartbeat_rate_ms`, 100 by default).
    pub heartbeat_period_ms: u64,
    /// Heartbeats missed in a row before the host stops both motors.
    pub heartbeat_misses: u32,
    /// The host sends every axis a setpoint at least this often, even when unchanged, so the
    /// drives' own watchdog can be enabled; at most 100 ms. A target, not a hard bound: the bus
    /// task keeps it on a host that runs it on time, and a host that stalls (a loaded or
    /// emulated CPU) stretches a gap by the stall.
    pub keepalive_ms: u64,
    /// The drives' own watchdog timeout (`axis.config.watchdog_timeout`, in ms), when
    /// `enable_watchdog` is set on them: the stop that still works when the host is dead. Stated
    /// here so that it is checked against the keepalive: at least
    /// [`WATCHDOG_KEEPALIVES`] keepalive periods (a host stall of a few periods must not disarm
    /// the axes mid-mission), at most 1000 ms (a dead host must not leave them driving longer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive_watchdog_timeout_ms: Option<u64>,
    /// Longest start-up may take for both axes to report closed-loop control.
    pub startup_timeout_ms: u64,
    /// Whether the drives send `Get_Encoder_Estimates` by themselves or are asked by RTR.
    pub encoder_estimates: EstimateSource,
    /// How long a counter read waits for the answers to its RTR requests.
    pub request_timeout_ms: u64,
    pub left: AxisSettings,
    pub right: AxisSettings,
}

/// The least drive watchdog timeout, in keepalive periods: twice the widest gap seen on an
/// emulated guest (92 ms at a 50 ms keepalive), so only a host stalled for about three periods
/// lets the drives disarm themselves.
pub const WATCHDOG_KEEPALIVES: u64 = 4;

/// The longest drive watchdog timeout accepted: how long drives may go on after the host died.
const WATCHDOG_MAX_MS: u64 = 1000;

/// Where encoder estimates come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateSource {
    /// The drive sends them every `axis.config.can.encoder_rate_ms` (10 ms by default).
    Cyclic,
    /// The drive sends none: each counter read asks both axes with an RTR frame.
    Request,
}

/// One wheel's axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSettings {
    /// The axis' CAN node id (`axis.config.can.node_id`), 0 to 63.
    pub node_id: u8,
    /// `1` when the motor's positive direction drives the wheel forward, `-1` when it is mounted
    /// mirrored (usually the right wheel).
    pub direction: i8,
}

impl Default for OdriveSettings {
    /// What `config/odrive-can.toml` says: two axes on `can0`, node 0 left, node 1 right and
    /// mirrored, the drives' default timing.
    fn default() -> Self {
        Self {
            interface: "can0".into(),
            gear_ratio: 1.0,
            heartbeat_period_ms: 100,
            heartbeat_misses: 3,
            keepalive_ms: 50,
            drive_watchdog_timeout_ms: None,
            startup_timeout_ms: 3000,
            encoder_estimates: EstimateSource::Cyclic,
            request_timeout_ms: 20,
            left: AxisSettings {
                node_id: 0,
                direction: 1,
            },
            right: AxisSettings {
                node_id: 1,
                direction: -1,
            },
        }
    }
}

impl OdriveSettings {
    pub fn node_ids(&self) -> WheelPair<u8> {
        WheelPair::new(self.left.node_id, self.right.node_id)
    }

    pub fn directions(&self) -> WheelPair<i8> {
        WheelPair::new(self.left.direction, self.right.direction)
    }

    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_millis(self.heartbeat_period_ms * u64::from(self.heartbeat_misses))
    }

    /// How long each axis may be silent before both are stopped, naming it. `estimates_due`:
    /// how long cyclic estimates may be overdue — the caller passes the time one counter read
    /// before the samples would go stale (`watchdog` bound − one sample period), so a silent
    /// drive is named by this backend before the watchdog could only say "no counter sample".
    /// Requested estimates have no such deadline: each read waits `request_timeout_ms`.
    pub fn silence_limits(&self, estimates_due: Duration) -> crate::node::SilenceLimits {
        crate::node::SilenceLimits {
            heartbeat: self.heartbeat_timeout(),
            heartbeat_period: Duration::from_millis(self.heartbeat_period_ms),
            estimates: (self.encoder_estimates == EstimateSource::Cyclic).then_some(estimates_due),
        }
    }

    pub fn keepalive(&self) -> Duration {
        Duration::from_millis(self.keepalive_ms)
    }

    pub fn scale(&self, platform: &PlatformSettings) -> WheelScale {
        WheelScale::new(
            self.gear_ratio,
            platform.wheel_diameter_mm,
            platform.full_command_speed_mm_s,
            platform.mm_per_pulse,
            self.directions(),
        )
    }

    pub fn check(&self, c: &mut Checker) {
        let name_ok = !self.interface.is_empty()
            && self.interface.len() < 16
            && self
                .interface
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || "-_.".contains(ch));
        if !name_ok {
            c.invalid(
                "odrive.interface",
                format!("{:?}", self.interface),
                "a network interface name of 1 to 15 letters, digits, `-`, `_` or `.` (e.g. can0)",
            );
        }
        c.within("odrive.gear_ratio", self.gear_ratio, 0.01, 1000.0, "");
        if !(10..=1000).contains(&self.heartbeat_period_ms) {
            c.invalid(
                "odrive.heartbeat_period_ms",
                self.heartbeat_period_ms,
                "10 to 1000 milliseconds",
            );
        }
        if !(1..=10).contains(&self.heartbeat_misses) {
            c.invalid("odrive.heartbeat_misses", self.heartbeat_misses, "1 to 10");
        }
        if !(5..=100).contains(&self.keepalive_ms) {
            c.invalid(
                "odrive.keepalive_ms",
                self.keepalive_ms,
                "5 to 100 milliseconds (the drives' watchdog needs a message at least every 100 ms)",
            );
        }
        if let Some(timeout) = self.drive_watchdog_timeout_ms {
            let least = WATCHDOG_KEEPALIVES * self.keepalive_ms;
            if !(least..=WATCHDOG_MAX_MS).contains(&timeout) {
                c.invalid(
                    "odrive.drive_watchdog_timeout_ms",
                    timeout,
                    format!(
                        "{least} to {WATCHDOG_MAX_MS} milliseconds: at least {WATCHDOG_KEEPALIVES} keepalive periods \
                         (odrive.keepalive_ms = {}), so a short host stall does not disarm the drives",
                        self.keepalive_ms
                    ),
                );
            }
        }
        if !(100..=60_000).contains(&self.startup_timeout_ms) {
            c.invalid(
                "odrive.startup_timeout_ms",
                self.startup_timeout_ms,
                "100 to 60000 milliseconds",
            );
        }
        if !(1..=1000).contains(&self.request_timeout_ms) {
            c.invalid(
                "odrive.request_timeout_ms",
                self.request_timeout_ms,
                "1 to 1000 milliseconds",
            );
        }
        for (key, axis) in [("left", &self.left), ("right", &self.right)] {
            if axis.node_id > MAX_NODE_ID {
                c.invalid(
                    format!("odrive.{key}.node_id"),
                    axis.node_id,
                    "a CAN node id from 0 to 63",
                );
            }
            if axis.direction != 1 && axis.direction != -1 {
                c.invalid(
                    format!("odrive.{key}.direction"),
                    axis.direction,
                    "1 (motor forward drives the wheel forward) or -1 (mirrored)",
                );
            }
        }
        if self.left.node_id == self.right.node_id {
            c.invalid(
                "odrive.right.node_id",
                self.right.node_id,
                "a node id different from odrive.left.node_id",
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_are_named() {
        let mut c = Checker::new();
        OdriveSettings::default().check(&mut c);
        assert!(c.issues().is_empty(), "{:?}", c.issues());

        let mut bad = OdriveSettings {
            interface: "can0; reboot".into(),
            keepalive_ms: 250,
            ..OdriveSettings::default()
        };
        bad.right.node_id = 0;
        bad.left.direction = 0;
        let mut c = Checker::new();
        bad.check(&mut c);
        let keys: Vec<_> = c.issues().iter().map(|i| i.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "odrive.interface",
                "odrive.keepalive_ms",
                "odrive.left.direction",
                "odrive.right.node_id"
            ]
        );
    }

    /// Issue 14 (18): the drives' own watchdog must be a safe multiple of the keepalive — not
    /// so short that a host stall of a period or two disarms them, not so long that a dead host
    /// leaves them driving.
    #[test]
    fn the_drive_watchdog_is_checked_against_the_keepalive() {
        let check = |timeout| {
            let settings = OdriveSettings {
                drive_watchdog_timeout_ms: Some(timeout),
                ..OdriveSettings::default()
            };
            let mut c = Checker::new();
            settings.check(&mut c);
            c.issues()
                .iter()
                .map(|i| format!("{} {}", i.key, i.allowed))
                .collect::<Vec<_>>()
        };
        assert!(check(200).is_empty(), "{:?}", check(200));
        assert!(check(1000).is_empty());
        let short = check(100);
        assert_eq!(short.len(), 1, "{short:?}");
        assert!(
            short[0].starts_with("odrive.drive_watchdog_timeout_ms 200 to 1000 milliseconds"),
            "{short:?}"
        );
        assert!(short[0].contains("odrive.keepalive_ms = 50"), "{short:?}");
        assert_eq!(check(1500).len(), 1);
    }
}
