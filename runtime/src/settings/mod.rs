//! Configuration sections owned by the core, and the validation vocabulary every section uses.
//!
//! Each crate owns the sections it reads (the simulator its `[sim]`, the mission queue its
//! `[missions]`); the `bedside` binary layers the files and environment with the `config` crate
//! and composes the sections. Validation never stops at the first problem: it collects every
//! [`Invalid`] so that a user fixes a file in one go.

mod checker;
mod controller;
mod home;
pub(crate) mod joystick;
mod navigation;
mod places;
mod platform;
mod ranging;
mod room;
mod sampler;
mod watchdog;

pub use checker::{Checker, Invalid};
pub use controller::ControllerSettings;
pub use home::{HomeSettings, check_relocalisation};
pub use joystick::JoystickSettings;
pub use navigation::{NavigationSettings, OffTarget};
pub use places::{PlaceSettings, Places, check_places};
pub use platform::PlatformSettings;
pub use ranging::{RangingSettings, SensorSettings};
pub use room::{
    MAX_ROOM_SIDE_MM, ObstacleSettings, OutOfRoom, PointSettings, RoomBounds, RoomSettings,
};
pub use sampler::{MAX_CPUS, MAX_FIFO_PRIORITY, SamplerSettings};
pub use watchdog::WatchdogSettings;

#[cfg(test)]
pub(crate) mod tests {
    use super::{Checker, ControllerSettings, PlatformSettings};

    /// The keys `check` refuses, in order: what the section tests assert on.
    pub(crate) fn refused(check: impl FnOnce(&mut Checker)) -> Vec<String> {
        let mut c = Checker::new();
        check(&mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    /// The sections of `config/default.toml` the core's tests use, read from the file itself so
    /// that a test of "the defaults" cannot drift from them.
    #[derive(serde::Deserialize)]
    struct Defaults {
        platform: PlatformSettings,
        controller: ControllerSettings,
    }

    fn defaults() -> Defaults {
        toml::from_str(include_str!("../../../config/default.toml"))
            .expect("config/default.toml reads")
    }

    /// `config/default.toml`'s `[platform]`: the paper's.
    pub(crate) fn paper_platform() -> PlatformSettings {
        defaults().platform
    }

    /// `config/default.toml`'s `[controller]`.
    pub(crate) fn default_controller() -> ControllerSettings {
        defaults().controller
    }
}
