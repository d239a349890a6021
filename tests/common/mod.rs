//! Shared setup for the whole-system tests: the default configuration (hermetic: the process
//! environment is not read), the simulator, and a started robot.
#![allow(dead_code)] // each test binary uses a different part

pub mod cli;
pub mod logged;

pub mod raw_http;
pub mod runtime;

use bedside::{BedsideSettings, Robot};
use bedside_mission::{Mission, MissionEvent, MissionRecord, Target};
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::settings::PlaceSettings;
use bedside_sim::SimHandle;
use tokio::sync::broadcast;

/// Loads `toml` as a profile over the built-in defaults, as `--config FILE` does, with no
/// environment overrides (a prefix no variable has).
pub fn load_profile(toml: &str) -> Result<BedsideSettings, bedside::ConfigError> {
    use std::io::Write as _;
    let mut file = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("temp file");
    file.write_all(toml.as_bytes()).expect("write profile");
    BedsideSettings::load_with_env(
        &[file.path().to_path_buf()],
        config::Environment::with_prefix("BEDSIDE_HERMETIC_TEST_NONE"),
    )
}

/// The built-in defaults with no environment overrides and no startup missions.
pub fn config() -> BedsideSettings {
    let mut config = bedside::bench::hermetic_defaults().expect("the defaults are valid");
    config.missions.startup.clear();
    config
}

/// An empty room of `width` × `depth` with the robot at `home`.
pub fn empty_room(width: f64, depth: f64, home: PlaceSettings) -> BedsideSettings {
    let mut c = config();
    c.make_empty_room(width, depth);
    c.places.insert("home".into(), home);
    // A home anywhere in an empty room need not face a corner: no range finders, so a home
    // mission only drives home (re-localisation has its own tests, in the default room).
    c.ranging.sensors.clear();
    c.validate().expect("test configuration must be valid");
    c
}

pub fn place(x_mm: f64, y_mm: f64, heading_deg: f64) -> PlaceSettings {
    PlaceSettings {
        x_mm,
        y_mm,
        heading_deg,
    }
}

pub fn go_to(p: PlaceSettings) -> Mission {
    Mission::GoTo {
        target: Target::Pose(p),
    }
}

/// Opens the simulator and starts the robot on it (inside the current, usually paused, runtime).
pub async fn start(config: &BedsideSettings) -> (Robot, SimHandle) {
    let opened = bedside::open(config).expect("sim backend opens");
    let sim = opened.sim.expect("the default backend is the simulator");
    let robot = Robot::start(config, opened.devices)
        .await
        .expect("robot starts");
    (robot, sim)
}

/// Submits `mission` and waits until it finishes: its record and the motion events it caused.
pub async fn run_mission(robot: &Robot, mission: Mission) -> (MissionRecord, Vec<MotionEvent>) {
    let mut events = robot.missions.subscribe();
    let id = robot
        .missions
        .submit(mission)
        .await
        .expect("mission accepted");
    run_to_end(&mut events, id).await
}

/// Collects events until mission `id` finishes; returns its record and the motion events seen.
pub async fn run_to_end(
    events: &mut broadcast::Receiver<MissionEvent>,
    id: bedside_mission::MissionId,
) -> (MissionRecord, Vec<MotionEvent>) {
    let mut motion = Vec::new();
    loop {
        match events.recv().await.expect("mission events keep flowing") {
            MissionEvent::Motion { event, .. } => motion.push(event),
            MissionEvent::Finished(record) if record.id == id => return (record, motion),
            _ => {}
        }
    }
}

/// Waits (polling the queue on the paused clock) until mission `id` is held by a stop: queued
/// again, to go on from the step it was at. Returns its record.
pub async fn wait_held(robot: &Robot, id: bedside_mission::MissionId) -> MissionRecord {
    for _ in 0..10_000 {
        let record = robot.missions.get(id).await.expect("the mission exists");
        if record.held.is_some() {
            return record;
        }
        assert!(
            !record.state.is_finished(),
            "mission {id} finished instead of being held: {:?}",
            record.state
        );
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    panic!("mission {id} was never held");
}

/// Collects events until mission `id` is held by a stop or finishes; returns its record then.
pub async fn run_until_held(
    events: &mut broadcast::Receiver<MissionEvent>,
    id: bedside_mission::MissionId,
) -> MissionRecord {
    loop {
        match events.recv().await.expect("mission events keep flowing") {
            MissionEvent::Held(record) | MissionEvent::Finished(record) if record.id == id => {
                return record;
            }
            _ => {}
        }
    }
}

/// Why a stop held `record` (panics, naming its state, if it was not held).
pub fn held_reason(record: &MissionRecord) -> &str {
    match &record.held {
        Some(held) => &held.reason,
        None => panic!("mission {} was not held: {:?}", record.id, record.state),
    }
}
