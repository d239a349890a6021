//! `[missions]`: what the robot does at start, how a fetch learns that its load is on or off,
//! when it goes home by itself, and where the queue is kept.

use crate::mission::Mission;
use crate::mission::MissionError;
use crate::policy::HomePolicy;
use crate::routes::{RouteMap, RouteSettings};
use bedside_runtime::settings::{Checker, Places, RoomBounds};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

/// How a fetch's load and unload are confirmed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConfirmBy {
    /// After `load_dwell_ms` (the simulator's stand-in for a person), or earlier by a call.
    #[default]
    Dwell,
    /// Only by a call: `POST /missions/{id}/confirm` or, in process, `MissionHandle::confirm`
    /// (the hook for an arm controller).
    Call,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionSettings {
    /// Missions queued when the runtime starts with a fresh (or in-memory) database. A restart on
    /// a database that holds missions resumes those instead.
    #[serde(default)]
    pub startup: Vec<Mission>,
    #[serde(default)]
    pub confirm: ConfirmBy,
    /// How long a fetch waits at each end with `confirm = "dwell"`.
    pub load_dwell_ms: u64,
    /// Insert a `Home` after this many missions since the last one (0: never).
    #[serde(default)]
    pub home_every_missions: u32,
    /// Insert a `Home` after this distance on odometry alone since home or a fix (0: never).
    #[serde(default)]
    pub home_after_odometry_mm: f64,
    /// The SQLite file the queue is kept in; without it missions live in memory only and do not
    /// survive a restart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub database: Option<PathBuf>,
    /// Take a 0-byte file at `database` as a new, empty database. Off by default: an empty file
    /// is what a crashed copy or `touch` leaves, and taking it as fresh would queue the startup
    /// missions and move the robot. `bedside run --init-database` sets it for one run.
    #[serde(default)]
    pub init_database: bool,
}

/// The key of startup mission `i`, down to the field the error is about where it names one
/// (`missions.startup[0].item`), so that the message points at what to fix.
fn startup_key(i: usize, e: &MissionError) -> String {
    let mission = format!("missions.startup[{i}]");
    match e {
        MissionError::BadPose { field, .. } => format!("{mission}.{field}"),
        MissionError::BadItem(_) => format!("{mission}.item"),
        MissionError::FetchToItsSource(_) => format!("{mission}.to"),
        _ => mission,
    }
}

impl MissionSettings {
    pub fn load_dwell(&self) -> Duration {
        Duration::from_millis(self.load_dwell_ms)
    }

    pub fn home_policy(&self) -> HomePolicy {
        HomePolicy {
            every_missions: self.home_every_missions,
            after_odometry_mm: self.home_after_odometry_mm,
        }
    }

    pub fn check(
        &self,
        places: &Places,
        routes: &RouteSettings,
        bounds: &RoomBounds,
        c: &mut Checker,
    ) {
        let map = RouteMap::new(places, routes);
        for (i, mission) in self.startup.iter().enumerate() {
            if let Err(e) = mission
                .check(places, bounds)
                .and_then(|_| map.check(mission, places))
            {
                c.invalid(
                    startup_key(i, &e),
                    mission,
                    format!("a mission the robot can do, but {e}"),
                );
            }
        }
        if self.load_dwell_ms > 3_600_000 {
            c.invalid(
                "missions.load_dwell_ms",
                self.load_dwell_ms,
                "at most 3600000 ms (an hour)",
            );
        }
        c.non_negative(
            "missions.home_after_odometry_mm",
            self.home_after_odometry_mm,
            "millimetres (0: never)",
        );
        if let Some(path) = &self.database
            && path.as_os_str().is_empty()
        {
            c.invalid(
                "missions.database",
                "\"\"",
                "a file path, or no key at all to keep missions in memory",
            );
        }
    }
}
