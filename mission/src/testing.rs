//! Fixtures for the unit tests: the default configuration's room (its walls and the bed) and the
//! paper's body radius, read from `config/default.toml` itself so that the tests cannot drift
//! from the file a new user runs.

use bedside_runtime::settings::{PlatformSettings, RoomBounds, RoomSettings};

#[derive(serde::Deserialize)]
struct Defaults {
    room: RoomSettings,
    platform: PlatformSettings,
}

fn defaults() -> Defaults {
    toml::from_str(include_str!("../../config/default.toml")).expect("config/default.toml reads")
}

/// `config/default.toml`'s `[room]`: 5 × 4 m with the bed in a corner.
pub(crate) fn default_room() -> RoomSettings {
    defaults().room
}

/// The default room and the default body radius.
pub(crate) fn default_bounds() -> RoomBounds {
    let d = defaults();
    RoomBounds {
        room: d.room,
        body_radius_mm: d.platform.body_radius_mm,
    }
}
