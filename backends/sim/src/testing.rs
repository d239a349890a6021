//! Fixtures shared by the tests: the paper's platform in a 6 × 4 m room.

use crate::settings::{BoxSettings, SimSettings};
use crate::world::SimWorld;
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::{PlatformSettings, RoomSettings};

pub fn platform() -> PlatformSettings {
    PlatformSettings {
        wheel_base_mm: 600.0,
        wheel_diameter_mm: 114.0,
        mm_per_pulse: 2.0,
        full_command_speed_mm_s: 500.0,
        body_radius_mm: 400.0,
        left_wheel_scale: 1.0,
        right_wheel_scale: 1.0,
    }
}

pub fn room() -> RoomSettings {
    RoomSettings {
        width_mm: 6000.0,
        depth_mm: 4000.0,
        obstacles: Vec::new(),
    }
}

/// A world at (1000, 2000) heading +x.
pub fn world(settings: &SimSettings) -> SimWorld {
    SimWorld::new(
        settings,
        &platform(),
        &room(),
        Pose::new(1000.0, 2000.0, 0.0),
    )
}

/// A box across the path of [`world`]'s robot, its near face at `x_min_mm`.
pub fn wall_ahead(x_min_mm: f64) -> BoxSettings {
    BoxSettings {
        name: "cabinet".into(),
        x_min_mm,
        y_min_mm: 1000.0,
        x_max_mm: x_min_mm + 500.0,
        y_max_mm: 3000.0,
    }
}
