//! Loading and validating the whole configuration.
//!
//! Layers, each overriding the one before (the `config` crate does the layering):
//! 1. `config/default.toml`, compiled into the binary so that a deployed binary always has a
//!    complete, known-good base;
//! 2. the file given with `--config` (a profile: usually only what differs);
//! 3. environment variables `BEDSIDE__SECTION__KEY` (e.g. `BEDSIDE__CONTROLLER__MODE=independent`).
//!
//! A profile for real hardware can say `inherit_defaults = false` at its top: then it must be
//! complete, and a missing section is an error instead of the paper's dimensions sneaking in
//! from the defaults — a robot with another wheel base must say so.
//!
//! Validation collects every invalid value (key, value, what is allowed); the CLI prints them all
//! and exits with code 2 before anything is started.
//!
//! # Strict reading
//!
//! The `config` crate layers the sources, but its own deserializer is lenient: it ignores extra
//! elements of a fixed-length array (`home.wall_directions_deg = [0, 90, 45]` read as
//! `[0, 90]`), rounds a fractional whole number (`sampler.period_ms = 50.5` ran at 51 ms), and
//! prints key paths as `missions.startup[0]kind`. So the layered result is taken out of it as a
//! plain JSON value and deserialised from that with `serde_json`'s strict deserializer, through
//! `serde_path_to_error`, which names the key of any refusal exactly (`missions.startup[0].to`).
//! Each file is also parsed with the `toml` crate first, whose errors carry the line; a number
//! too large for TOML is reported with the key it was written under.

use crate::api::ApiSettings;
use crate::backends::Backends;
mod backend;
mod record;
mod voice;
mod web;

pub(crate) use backend::SIM;
pub use backend::{BackendName, BackendSettings, JoystickBackend, Role};
use bedside_linux::LinuxSettings;
use bedside_mission::{MissionSettings, RouteSettings};
use bedside_runtime::settings::{
    Checker, ControllerSettings, HomeSettings, Invalid, JoystickSettings, NavigationSettings,
    Places, PlatformSettings, RangingSettings, RoomBounds, RoomSettings, SamplerSettings,
    WatchdogSettings, check_places, check_relocalisation,
};
use bedside_sim::SimSettings;
use bedside_socketcan::OdriveSettings;
use bedside_vda5050::Vda5050Settings;
use config::{Config, Environment, File, FileFormat};
pub use record::RecordSettings;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
pub use voice::{ListenSource, VoiceSettings};
pub use web::{DEFAULT_TEXT, ItemSettings, WebSettings};

/// The compiled-in defaults: the paper's platform in a 5 × 4 m room.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");

/// A configuration profile compiled into the binary.
#[derive(Debug, Clone, Copy)]
pub struct Profile {
    /// Where it comes from in the repository, for reports.
    pub name: &'static str,
    pub toml: &'static str,
}

/// Prefix of environment overrides; sections and keys are separated by `__`.
pub const ENV_PREFIX: &str = "BEDSIDE";

/// Every section of a bedside configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BedsideSettings {
    /// Only meaningful in a `--config` file; see the module docs.
    #[serde(default = "yes", skip_serializing)]
    pub inherit_defaults: bool,
    pub platform: PlatformSettings,
    pub sampler: SamplerSettings,
    pub controller: ControllerSettings,
    pub navigation: NavigationSettings,
    pub watchdog: WatchdogSettings,
    pub ranging: RangingSettings,
    pub home: HomeSettings,
    pub joystick: JoystickSettings,
    pub room: RoomSettings,
    pub places: Places,
    /// Optional: without legs every straight line between places is taken as clear.
    #[serde(default)]
    pub routes: RouteSettings,
    pub missions: MissionSettings,
    /// Optional: the API's defaults are loopback only, no token.
    #[serde(default)]
    pub api: ApiSettings,
    pub backend: BackendSettings,
    /// Required when any device role uses the simulator.
    pub sim: Option<SimSettings>,
    /// Required when a device role uses the ODrive CAN backend.
    #[serde(default)]
    pub odrive: Option<OdriveSettings>,
    /// Required when a device role uses the embedded Linux backend.
    #[serde(default)]
    pub linux: Option<LinuxSettings>,
    /// Optional: what the web app's patient view offers to bring (`[[items]]`).
    #[serde(default)]
    pub items: Vec<ItemSettings>,
    /// Optional: the web app's patient place and words.
    #[serde(default)]
    pub web: WebSettings,
    /// Optional: the flight recorder (off unless `enabled` or `bedside run --record`).
    #[serde(default)]
    pub record: RecordSettings,
    /// Optional: the VDA 5050 fleet client, off unless `enabled = true`.
    #[serde(default)]
    pub vda5050: Vda5050Settings,
    /// Optional: how `bedside listen` hears spoken requests (`[voice]`).
    #[serde(default)]
    pub voice: VoiceSettings,
}

fn yes() -> bool {
    true
}

/// Why a configuration was not accepted.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The layers could not be read or did not deserialise (a missing file, bad TOML, a value
    /// of the wrong type).
    #[error("cannot read the configuration: {0}")]
    Read(#[from] config::ConfigError),
    /// A profile's own `inherit_defaults` is there but not a boolean.
    #[error("cannot read the configuration: inherit_defaults: {0}")]
    InheritDefaults(#[source] config::ConfigError),
    /// A load failure already in words. Kept as text because `src/bench/profiles.rs` (owned by
    /// the bench work) builds it from a `toml` error; move that to a typed variant with it.
    #[error("cannot read the configuration: {0}")]
    Load(String),
    /// A file is not TOML (or a number in it is too large for TOML's 64 bits).
    #[error("cannot read {}: {message}", .path.display())]
    Syntax { path: PathBuf, message: String },
    /// The layers are TOML but a value does not fit its key (a wrong type, an unknown key, an
    /// array of the wrong length).
    #[error("cannot read the configuration: `{key}`: {message}")]
    Value { key: String, message: String },
    #[error(
        "missing section(s) {}: the file says inherit_defaults = false, so it must be complete",
        .0.iter().map(|s| format!("[{s}]")).collect::<Vec<_>>().join(", ")
    )]
    MissingSections(Vec<String>),
    #[error("invalid configuration:\n{}", list(.0))]
    Invalid(Vec<Invalid>),
}

fn list(issues: &[Invalid]) -> String {
    issues
        .iter()
        .map(|i| format!("  - {i}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl BedsideSettings {
    /// Makes the room an empty `width_mm` × `depth_mm` box with only the `home` place: the
    /// rooms of the benches, the calibration runs and the tests, where every straight line is
    /// clear. What named the other places (routes, the patient view's items) goes with them,
    /// so the result still validates.
    pub fn make_empty_room(&mut self, width_mm: f64, depth_mm: f64) {
        self.room.width_mm = width_mm;
        self.room.depth_mm = depth_mm;
        self.places.retain(|name, _| name == "home");
        self.room.obstacles.clear();
        self.routes = Default::default();
        self.items.clear();
        if let Some(sim) = self.sim.as_mut() {
            sim.boxes.clear();
        }
    }

    /// Loads the layers (defaults, each of `files` in order, environment) and validates the
    /// result. Several files let a calibration profile go over a robot's profile.
    pub fn load(files: &[PathBuf]) -> Result<Self, ConfigError> {
        Self::load_with_env(files, Environment::with_prefix(ENV_PREFIX))
    }

    /// As [`BedsideSettings::load`] with compiled-in profiles layered over the defaults before
    /// the files (a benchmark's default robot, which must not depend on the working directory).
    pub fn load_with_profiles(
        profiles: &[Profile],
        files: &[PathBuf],
    ) -> Result<Self, ConfigError> {
        Self::layered(profiles, files, Environment::with_prefix(ENV_PREFIX))
    }

    /// As [`BedsideSettings::load`], with the environment source given (tests pass their own map
    /// rather than mutating the process environment).
    pub fn load_with_env(files: &[PathBuf], env: Environment) -> Result<Self, ConfigError> {
        Self::layered(&[], files, env)
    }

    /// As [`BedsideSettings::load_with_profiles`], with the environment source given (a
    /// benchmark's built-in robot is hermetic: an empty environment).
    pub fn load_with_profiles_and_env(
        profiles: &[Profile],
        files: &[PathBuf],
        env: Environment,
    ) -> Result<Self, ConfigError> {
        Self::layered(profiles, files, env)
    }

    fn layered(
        profiles: &[Profile],
        files: &[PathBuf],
        env: Environment,
    ) -> Result<Self, ConfigError> {
        let env = env.prefix_separator("__").separator("__").try_parsing(true);
        let mut builder = Config::builder();
        for path in files {
            check_syntax(path)?;
        }
        // The first file decides whether the defaults are the base.
        let inherit = match files.first() {
            Some(path) => inherits_defaults(path)?,
            None => true,
        };
        if inherit {
            builder = builder.add_source(File::from_str(DEFAULT_TOML, FileFormat::Toml));
        }
        for profile in profiles {
            builder = builder.add_source(File::from_str(profile.toml, FileFormat::Toml));
        }
        for path in files {
            builder = builder.add_source(
                File::from(path.as_path())
                    .format(FileFormat::Toml)
                    .required(true),
            );
        }
        let layered = builder.add_source(env).build()?;
        if !inherit {
            let missing: Vec<String> = required_sections()
                .into_iter()
                .filter(|section| layered.get::<config::Value>(section).is_err())
                .collect();
            if !missing.is_empty() {
                return Err(ConfigError::MissingSections(missing));
            }
        }
        let value: serde_json::Value = layered.try_deserialize()?;
        let config: BedsideSettings =
            serde_path_to_error::deserialize(value).map_err(|e| ConfigError::Value {
                key: e.path().to_string(),
                message: e.into_inner().to_string(),
            })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every section and their agreement with each other, with the built-in backends.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_with(&Backends::builtin())
    }

    /// As [`BedsideSettings::validate`], with `backends` checking `[backend]` and the backends'
    /// own sections (a registry with a backend added, as `tests/adding_a_backend.rs` does).
    pub fn validate_with(&self, backends: &Backends) -> Result<(), ConfigError> {
        let mut c = Checker::new();
        self.platform.check(&mut c);
        self.sampler.check(&mut c);
        self.controller
            .check(&self.platform, self.sampler.period(), &mut c);
        self.navigation.check(&self.platform, &mut c);
        self.watchdog.check(&mut c);
        self.room.check(&mut c);
        self.ranging.check(self.platform.body_radius_mm, &mut c);
        self.home.check(&self.room, &mut c);
        if let Some(home) = self.places.get("home") {
            check_relocalisation(&home.pose(), &self.home, &self.ranging, &mut c);
        }
        self.joystick.check(&mut c);
        check_places(
            &self.places,
            &self.room,
            self.platform.body_radius_mm,
            &mut c,
        );
        self.routes.check(
            &self.places,
            &self.room,
            self.platform.body_radius_mm,
            &mut c,
        );
        self.missions
            .check(&self.places, &self.routes, &self.room_bounds(), &mut c);
        self.api.check(&mut c);
        self.web.check(&self.items, &self.places, &mut c);
        self.record.check(&mut c);
        self.vda5050.check(&mut c);
        self.voice.check(&mut c);
        if self.controller.max_speed_mm_s > self.platform.full_command_speed_mm_s {
            c.invalid(
                "controller.max_speed_mm_s",
                self.controller.max_speed_mm_s,
                format!(
                    "at most platform.full_command_speed_mm_s ({} mm/s): the drive cannot go faster",
                    self.platform.full_command_speed_mm_s
                ),
            );
        }
        backends.check(self, &mut c);
        c.into_result().map_err(ConfigError::Invalid)
    }

    /// The room and the robot's footprint, which every target and confirmed pose must fit.
    pub fn room_bounds(&self) -> RoomBounds {
        RoomBounds {
            room: self.room.clone(),
            body_radius_mm: self.platform.body_radius_mm,
        }
    }

    /// The whole configuration as TOML, e.g. to show what the layers resolved to.
    pub fn to_toml(&self) -> String {
        // Serialising plain data structs cannot fail; a failure would be a bug worth seeing.
        toml::to_string_pretty(self)
            .unwrap_or_else(|e| format!("# cannot show the configuration: {e}"))
    }
}

/// Reads a profile's own `inherit_defaults` flag (default true).
fn inherits_defaults(path: &Path) -> Result<bool, ConfigError> {
    let own = Config::builder()
        .add_source(File::from(path).format(FileFormat::Toml).required(true))
        .build()?;
    match own.get_bool("inherit_defaults") {
        Ok(flag) => Ok(flag),
        Err(config::ConfigError::NotFound(_)) => Ok(true),
        Err(e) => Err(ConfigError::InheritDefaults(e)),
    }
}

/// The sections a complete file must have, found from [`BedsideSettings`] itself rather than
/// kept as a list beside it: a top-level table of the defaults is required when the defaults
/// without it no longer deserialise for want of it.
fn required_sections() -> Vec<String> {
    let Ok(defaults) = toml::from_str::<toml::Table>(DEFAULT_TOML) else {
        return Vec::new();
    };
    defaults
        .keys()
        .filter(|section| {
            let mut without = defaults.clone();
            without.remove(section.as_str());
            toml::Value::Table(without)
                .try_into::<BedsideSettings>()
                .is_err_and(|e| e.message().contains(&format!("missing field `{section}`")))
        })
        .cloned()
        .collect()
}

/// Parses `path` as TOML on its own, for an error that says where: the `config` crate keeps
/// only the parser's message (`number too large to fit in target type in f.toml`). A file
/// that cannot be read is left to the `config` crate, which names it.
fn check_syntax(path: &Path) -> Result<(), ConfigError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let Err(e) = toml::from_str::<toml::Table>(&text) else {
        return Ok(());
    };
    let key = e
        .span()
        .and_then(|span| key_at(&text, span.start))
        .map(|key| format!("`{key}`: "))
        .unwrap_or_default();
    let message = format!("{key}{}", e.to_string().trim_end());
    Err(ConfigError::Syntax {
        path: path.to_path_buf(),
        message,
    })
}

/// The dotted key whose value starts at byte `at` of a TOML document, when the line reads
/// `key = value` under a `[table]` header (or at the top): how an error at a value is named.
fn key_at(text: &str, at: usize) -> Option<String> {
    let before = text.get(..at)?;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text.get(line_start..)?.lines().next()?;
    let (name, _) = line.split_once('=')?;
    let name = name.trim();
    if name.is_empty() || name.starts_with('[') || name.contains(['{', '"', '\'']) {
        return None;
    }
    let table = before[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|header| {
            header
                .trim_matches(|c| c == '[' || c == ']')
                .trim()
                .to_string()
        });
    Some(match table {
        Some(table) => format!("{table}.{name}"),
        None => name.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;
    use std::io::Write as _;

    fn load(files: &[PathBuf]) -> Result<BedsideSettings, ConfigError> {
        BedsideSettings::load_with_env(files, Environment::with_prefix("BEDSIDE_TEST_NONE"))
    }

    /// The `config` crate's error is kept, not flattened: a caller can match it and walk the
    /// chain, and the message still reads as before.
    #[test]
    fn a_file_that_cannot_be_read_keeps_the_config_crates_error_as_its_source() {
        let missing = PathBuf::from("/nonexistent/bedside.toml");
        let err = load(&[missing]).unwrap_err();
        assert!(matches!(err, ConfigError::Read(_)), "{err:?}");
        assert!(
            err.to_string()
                .starts_with("cannot read the configuration: "),
            "{err}"
        );
        let source = err.source().expect("a source");
        assert!(source.downcast_ref::<config::ConfigError>().is_some());
    }

    #[test]
    fn an_inherit_defaults_that_is_not_a_boolean_is_refused_with_its_cause() {
        let mut file = tempfile::NamedTempFile::new().unwrap();
        writeln!(file, "inherit_defaults = [1, 2]").unwrap();
        let err = load(&[file.path().to_path_buf()]).unwrap_err();
        assert!(matches!(err, ConfigError::InheritDefaults(_)), "{err:?}");
        assert!(
            err.to_string()
                .starts_with("cannot read the configuration: inherit_defaults: "),
            "{err}"
        );
        assert!(err.source().is_some());
    }
}
