//! `[backend]`: which backend serves each device role. Configuration only: which backends
//! exist, what each of them checks in its own section and how it opens its devices is
//! `crate::backends` (its registry also checks that every name here is a backend it knows, for
//! a role that backend serves).

use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// The simulator's name, the default of every role.
pub(crate) const SIM: &str = "sim";

/// The name of a backend in `[backend]`, e.g. `"odrive-can"`.
///
/// A name rather than an enum so that adding a backend is one entry in
/// `crate::backends::Backends` and nothing here: whether the name is known is checked against
/// that registry (which lists the known names when it is not), not by the parser.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct BackendName(Cow<'static, str>);

impl BackendName {
    /// The physical simulator, the default for every role (a configuration without `[backend]`
    /// must run somewhere harmless).
    pub const SIM: BackendName = BackendName::new(SIM);

    pub const fn new(name: &'static str) -> Self {
        Self(Cow::Borrowed(name))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for BackendName {
    fn default() -> Self {
        Self::SIM
    }
}

impl From<&'static str> for BackendName {
    fn from(name: &'static str) -> Self {
        Self::new(name)
    }
}

impl PartialEq<str> for BackendName {
    fn eq(&self, other: &str) -> bool {
        self.as_str() == other
    }
}

impl std::fmt::Display for BackendName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A device role that `[backend]` assigns a backend to (the joystick is chosen apart, by
/// [`JoystickBackend`], because its sources take parameters of their own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Counters,
    Motors,
    Bumpers,
    RangeFinders,
}

impl Role {
    pub const ALL: [Role; 4] = [
        Role::Counters,
        Role::Motors,
        Role::Bumpers,
        Role::RangeFinders,
    ];

    /// Its key in `[backend]`.
    pub fn key(self) -> &'static str {
        match self {
            Role::Counters => "counters",
            Role::Motors => "motors",
            Role::Bumpers => "bumpers",
            Role::RangeFinders => "range_finders",
        }
    }

    /// Its name in messages.
    pub fn describe(self) -> &'static str {
        match self {
            Role::Counters => "wheel counters",
            Role::Motors => "wheel motors",
            Role::Bumpers => "bumpers",
            Role::RangeFinders => "range finders",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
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
    /// The backend chosen for `role`.
    pub fn backend(&self, role: Role) -> &BackendName {
        match role {
            Role::Counters => &self.counters,
            Role::Motors => &self.motors,
            Role::Bumpers => &self.bumpers,
            Role::RangeFinders => &self.range_finders,
        }
    }

    /// The roles `[backend]` gives to the backend called `name`, in [`Role::ALL`]'s order.
    pub fn roles_of(&self, name: &str) -> Vec<Role> {
        Role::ALL
            .into_iter()
            .filter(|&role| self.backend(role) == name)
            .collect()
    }

    pub fn uses_sim(&self) -> bool {
        !self.roles_of(SIM).is_empty()
    }

    /// Whether a role runs on real hardware, which needs real time (no `--fast`): every
    /// backend but the simulator drives something outside the process.
    pub fn uses_hardware(&self) -> bool {
        Role::ALL
            .into_iter()
            .any(|role| *self.backend(role) != BackendName::SIM)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_name_parses_and_the_simulator_is_the_default() {
        let s: BackendSettings =
            toml::from_str("motors = \"odrive-can\"\nbumpers = \"toy\"").unwrap();
        assert_eq!(s.counters, BackendName::SIM);
        assert_eq!(s.roles_of("odrive-can"), [Role::Motors]);
        assert_eq!(s.roles_of("toy"), [Role::Bumpers]);
        assert_eq!(s.roles_of("sim"), [Role::Counters, Role::RangeFinders]);
        assert!(s.uses_sim() && s.uses_hardware());
        assert!(!BackendSettings::default().uses_hardware());
    }
}
