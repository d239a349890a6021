//! `[backend]`: which backend serves each device role, and the checks that the chosen
//! backends' own sections are there and consistent. Configuration only: opening the devices is
//! `crate::backends`.

use bedside_linux::LinuxSettings;
use bedside_runtime::settings::Checker;
use bedside_socketcan::OdriveSettings;
use serde::{Deserialize, Serialize};

/// A backend that can serve a device role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BackendName {
    /// The physical simulator (`backends/sim`).
    #[default]
    Sim,
    /// ODrive drives over SocketCAN (`backends/socketcan`): wheel counters and motors.
    OdriveCan,
    /// Parts on an embedded Linux board (`backends/linux`): LS7366R or counter-subsystem
    /// counters, PWM or MCP4802 motor outputs, GPIO bumpers; configured in `[linux]`.
    Linux,
}

impl std::fmt::Display for BackendName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BackendName::Sim => "sim",
            BackendName::OdriveCan => "odrive-can",
            BackendName::Linux => "linux",
        })
    }
}

/// `[backend]`: which backend serves each device role.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackendSettings {
    #[serde(default)]
    pub counters: BackendName,
    #[serde(default)]
    pub motors: BackendName,
    #[serde(default)]
    pub bumpers: BackendName,
    /// The ultrasonic range finders used for home re-localisation.
    #[serde(default)]
    pub range_finders: BackendName,
    /// Manual steering; without it there is no joystick (the API still says "at home").
    #[serde(default)]
    pub joystick: Option<JoystickBackend>,
}

/// Where joystick events come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum JoystickBackend {
    /// A Linux input device through evdev (`[joystick] device`, or found by capability).
    Evdev,
    /// A recording replayed from the start (JSON lines, see `bedside joystick record`).
    Script { path: String },
}

impl BackendSettings {
    pub fn uses_sim(&self) -> bool {
        [self.counters, self.motors, self.bumpers, self.range_finders].contains(&BackendName::Sim)
    }

    /// Whether a role runs on real time and a real bus (no paused clock, no `--fast`).
    pub fn uses_odrive(&self) -> bool {
        [self.counters, self.motors, self.bumpers].contains(&BackendName::OdriveCan)
    }

    /// Whether a role uses the embedded Linux backend.
    pub fn uses_linux(&self) -> bool {
        [self.counters, self.motors, self.bumpers, self.range_finders].contains(&BackendName::Linux)
    }

    /// Range finders on the Linux backend need `[linux.range_finders]`, one IIO device per sensor
    /// mount of `[ranging]` (the mounts say where each sits; the IIO list says which device it is).
    pub fn check_linux_range_finders(
        &self,
        linux: Option<&LinuxSettings>,
        mounts: usize,
        c: &mut Checker,
    ) {
        if self.range_finders != BackendName::Linux {
            return;
        }
        match linux.and_then(|l| l.range_finders.as_ref()) {
            None => c.invalid(
                "linux.range_finders",
                "(missing)",
                "a [linux.range_finders] section: backend.range_finders is \"linux\"",
            ),
            Some(r) if r.sensors.len() != mounts => c.invalid(
                "linux.range_finders.sensors",
                format!("{} device(s)", r.sensors.len()),
                format!("one IIO device per mount in ranging.sensors ({mounts})"),
            ),
            Some(_) => {}
        }
    }

    /// Whether a role runs on real hardware, which needs real time (no `--fast`).
    pub fn uses_hardware(&self) -> bool {
        self.uses_odrive() || self.uses_linux()
    }

    /// The Linux backend needs its `[linux]` section, with a subsection for each role it serves.
    pub fn check_linux(&self, linux: Option<&LinuxSettings>, c: &mut Checker) {
        let roles = bedside_linux::settings::Roles {
            counters: self.counters == BackendName::Linux,
            motors: self.motors == BackendName::Linux,
            bumpers: self.bumpers == BackendName::Linux,
        };
        match linux {
            Some(settings) => settings.check(roles, c),
            None if self.uses_linux() => c.invalid(
                "linux",
                "(missing)",
                "a [linux] section: a device role uses the Linux backend",
            ),
            None => {}
        }
    }

    /// The ODrive backend serves counters and motors together (one bus task owns both axes),
    /// and needs its `[odrive]` section.
    pub fn check_odrive(&self, odrive: Option<&OdriveSettings>, c: &mut Checker) {
        if !self.uses_odrive() {
            return;
        }
        if self.range_finders == BackendName::OdriveCan {
            c.invalid(
                "backend.range_finders",
                "\"odrive-can\"",
                "a range finder backend (\"sim\"): ODrive drives have no range finders",
            );
        }
        if self.bumpers == BackendName::OdriveCan {
            c.invalid(
                "backend.bumpers",
                "\"odrive-can\"",
                "a bumper backend (\"sim\"): ODrive drives have no bumper inputs",
            );
        }
        if self.counters != self.motors {
            c.invalid(
                "backend.counters",
                format!("\"{}\"", self.counters),
                "the same backend as backend.motors when either is \"odrive-can\"",
            );
        }
        match odrive {
            Some(settings) => settings.check(c),
            None => c.invalid(
                "odrive",
                "(missing)",
                "an [odrive] section: a device role uses the ODrive CAN backend",
            ),
        }
    }
}
