//! The VDA 5050 fleet client wired to a running robot: what `bedside run` and `bedside
//! fleet-sim` start when `[vda5050] enabled = true` (the client itself is `bedside-vda5050`).

use crate::{BedsideSettings, Robot};
use bedside_vda5050::state::FactsheetInput;
use bedside_vda5050::{FleetClient, FleetParts, start_client};

/// The robot's parts and configuration the client reads.
pub fn parts(config: &BedsideSettings, robot: &Robot) -> FleetParts {
    let vda = &config.vda5050;
    FleetParts {
        missions: robot.missions.clone(),
        odometer: robot.odometer.clone(),
        motion: robot.motion.clone(),
        authority: robot.authority.clone(),
        watchdog: robot.watchdog.clone(),
        places: config.places.clone(),
        routes: config.routes.clone(),
        wheel_base_mm: config.platform.wheel_base_mm,
        full_command_speed_mm_s: config.platform.full_command_speed_mm_s,
        factsheet: FactsheetInput {
            series_name: format!("bedside {}", config.controller.mode),
            wheel_base_mm: config.platform.wheel_base_mm,
            wheel_diameter_mm: config.platform.wheel_diameter_mm,
            body_radius_mm: config.platform.body_radius_mm,
            max_speed_mm_s: config.controller.max_speed_mm_s,
            accel_mm_s2: config.controller.accel_mm_s2,
            state_interval_s: vda.state_interval().as_secs_f64(),
            visualization_interval_s: vda.visualization_period().map(|p| p.as_secs_f64()),
        },
        database: config.missions.database.clone(),
    }
}

/// Starts the client if `[vda5050]` enables it (`Ok(None)` if not); it connects in the
/// background, so a broker that is down does not stop the robot from starting.
pub async fn start(config: &BedsideSettings, robot: &Robot) -> Result<Option<FleetClient>, String> {
    if !config.vda5050.enabled {
        return Ok(None);
    }
    start_client(&config.vda5050, parts(config, robot))
        .await
        .map(Some)
}
