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

use crate::api::ApiSettings;
use crate::backends::Backends;
mod backend;

pub(crate) use backend::SIM;
pub use backend::{BackendName, BackendSettings, JoystickBackend, Role};
use bedside_linux::LinuxSettings;
use bedside_mission::{MissionSettings, RouteSettings};
use bedside_runtime::settings::{
    Checker, ControllerSettings, HomeSettings, Invalid, JoystickSettings, NavigationSettings,
    Places, PlatformSettings, RangingSettings, RoomSettings, SamplerSettings, WatchdogSettings,
    check_places, check_relocalisation,
};
use bedside_sim::SimSettings;
use bedside_socketcan::OdriveSettings;
use config::{Config, Environment, File, FileFormat};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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
    #[error(
        "missing section [{0}]: the file says inherit_defaults = false, so it must be complete"
    )]
    MissingSection(String),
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

    fn layered(
        profiles: &[Profile],
        files: &[PathBuf],
        env: Environment,
    ) -> Result<Self, ConfigError> {
        let env = env.prefix_separator("__").separator("__").try_parsing(true);
        let mut builder = Config::builder();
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
        let config: BedsideSettings =
            layered
                .try_deserialize()
                .map_err(|e| match missing_field(&e.to_string()) {
                    Some(section) if !inherit => ConfigError::MissingSection(section),
                    _ => ConfigError::Read(e),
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
        self.missions.check(&self.places, &self.routes, &mut c);
        self.api.check(&mut c);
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

/// Extracts `name` from the `config` crate's `missing configuration field "name"` (or serde's
/// own "missing field `name`").
fn missing_field(message: &str) -> Option<String> {
    for (open, close) in [
        ("missing configuration field \"", '"'),
        ("missing field `", '`'),
    ] {
        if let Some(rest) = message.split(open).nth(1) {
            return rest.split(close).next().map(str::to_string);
        }
    }
    None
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
