//! Choosing a backend for each device role, from `[backend]`.
//!
//! Each role is chosen on its own so a robot can mix backends (CAN motor drives with GPIO bumpers,
//! say). Adding a backend: write a crate under `backends/` that implements the traits of
//! `bedside_runtime::hal` for the roles it serves, add a variant to
//! [`BackendName`](crate::settings::BackendName), and open it in [`open`]. The simulator is the default for every role.

use bedside_runtime::hal::{Bumpers, Joystick, RangeFinders, WheelCounters, WheelMotors};
use bedside_runtime::pose::Pose;
use bedside_sim::{SimExtras, SimHandle, SimWorld, Simulator};
use bedside_socketcan::{OdriveDevices, candump::CanLog};
use std::path::Path;
use std::sync::Arc;

use crate::settings::{BackendName, BedsideConfig, JoystickBackend};

/// The devices the actors run on.
pub struct Devices {
    pub counters: Box<dyn WheelCounters>,
    pub motors: Box<dyn WheelMotors>,
    pub bumpers: Box<dyn Bumpers>,
    pub range_finders: Box<dyn RangeFinders>,
    pub joystick: Option<Box<dyn Joystick>>,
}

/// Opened backends: the devices, and the simulator's ground truth when it is in use.
pub struct Opened {
    pub devices: Devices,
    pub sim: Option<SimHandle>,
}

/// Why a backend could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("the simulator is selected but the configuration has no [sim] section")]
    NoSimSection,
    #[error("the ODrive CAN backend is selected but the configuration has no [odrive] section")]
    NoOdriveSection,
    #[error("the ODrive CAN backend starts asynchronously: open it with `backends::connect`")]
    NeedsConnect,
    #[error("cannot create the CAN log {path}: {source}")]
    CanLog {
        path: String,
        source: std::io::Error,
    },
    #[error("the ODrive CAN backend has no bumper inputs: choose another bumper backend")]
    OdriveBumpers,
    #[error(transparent)]
    Odrive(#[from] bedside_socketcan::OpenError),
    #[error("the ODrive CAN backend has no range finders: choose another range finder backend")]
    OdriveRangeFinders,
    #[error("joystick: {0}")]
    Joystick(String),
    #[error("the Linux backend is selected but the configuration has no [linux] section")]
    NoLinuxSection,
    #[error(transparent)]
    Linux(#[from] bedside_linux::OpenError),
}

/// Zeroes and disables the motor outputs of a backend that would leave them driving after the
/// process died (the Linux backend's PWM channels or DAC keep their last value); the simulator
/// dies with the process and the ODrives stop on their own watchdog. Returns the failures.
pub fn outputs_off(config: &BedsideConfig) -> Vec<bedside_runtime::hal::HalError> {
    match (config.backend.motors, &config.linux) {
        (BackendName::Linux, Some(linux)) => bedside_linux::outputs_off(linux),
        _ => Vec::new(),
    }
}

/// The pose the robot starts in: the `home` place (validation guarantees it exists).
pub fn start_pose(config: &BedsideConfig) -> Pose {
    config
        .places
        .get("home")
        .map(|p| p.pose())
        .unwrap_or_default()
}

/// Opens the backend of every device role that opens at once (the simulator). Must be called
/// inside a tokio runtime (the simulator starts its clock on tokio time).
pub fn open(config: &BedsideConfig) -> Result<Opened, BackendError> {
    if config.backend.uses_odrive() {
        return Err(BackendError::NeedsConnect);
    }
    assemble(config, None)
}

/// Opens every device role, including those that start up over a bus (the ODrive axes are
/// brought into closed-loop control first). `can_log` records every CAN frame, candump-style.
pub async fn connect(
    config: &BedsideConfig,
    can_log: Option<&Path>,
) -> Result<Opened, BackendError> {
    let odrive = if config.backend.uses_odrive() {
        let settings = config
            .odrive
            .as_ref()
            .ok_or(BackendError::NoOdriveSection)?;
        let log = match can_log {
            Some(path) => Some(Arc::new(
                CanLog::create(path, &settings.interface).map_err(|source| {
                    BackendError::CanLog {
                        path: path.display().to_string(),
                        source,
                    }
                })?,
            )),
            None => None,
        };
        Some(bedside_socketcan::open(settings, &config.platform, log).await?)
    } else {
        None
    };
    assemble(config, odrive)
}

fn assemble(config: &BedsideConfig, odrive: Option<OdriveDevices>) -> Result<Opened, BackendError> {
    let sim = if config.backend.uses_sim() {
        let settings = config.sim.as_ref().ok_or(BackendError::NoSimSection)?;
        let start = settings
            .start
            .map_or_else(|| start_pose(config), |p| p.pose());
        let world = SimWorld::new(settings, &config.platform, &config.room, start);
        let extras = SimExtras {
            ranging: Some(config.ranging.clone()),
            ranging_noise: settings.ranging,
            faults: settings.faults.clone(),
        };
        Some(Simulator::with_extras(world, extras))
    } else {
        None
    };
    let sim_device = || sim.as_ref().ok_or(BackendError::NoSimSection);
    let linux = || config.linux.as_ref().ok_or(BackendError::NoLinuxSection);
    let (mut odrive_counters, mut odrive_motors) = match odrive {
        Some(d) => (Some(d.counters), Some(d.motors)),
        None => (None, None),
    };
    let counters: Box<dyn WheelCounters> = match config.backend.counters {
        BackendName::Sim => Box::new(sim_device()?.counters()),
        BackendName::OdriveCan => {
            Box::new(odrive_counters.take().ok_or(BackendError::NeedsConnect)?)
        }
        BackendName::Linux => bedside_linux::open_counters(linux()?)?,
    };
    let motors: Box<dyn WheelMotors> = match config.backend.motors {
        BackendName::Sim => Box::new(sim_device()?.motors()),
        BackendName::OdriveCan => Box::new(odrive_motors.take().ok_or(BackendError::NeedsConnect)?),
        BackendName::Linux => bedside_linux::open_motors(linux()?)?,
    };
    let bumpers: Box<dyn Bumpers> = match config.backend.bumpers {
        BackendName::Sim => Box::new(sim_device()?.bumpers()),
        // Validation refuses this too; a bumper-less robot must not pass silently.
        BackendName::OdriveCan => return Err(BackendError::OdriveBumpers),
        BackendName::Linux => bedside_linux::open_bumpers(linux()?)?,
    };
    let range_finders: Box<dyn RangeFinders> = match config.backend.range_finders {
        BackendName::Sim => Box::new(sim_device()?.range_finders(Some(&config.ranging))),
        BackendName::OdriveCan => return Err(BackendError::OdriveRangeFinders),
        BackendName::Linux => Box::new(bedside_linux::open_range_finders(linux()?)?),
    };
    let joystick = match &config.backend.joystick {
        None => None,
        Some(JoystickBackend::Script { path }) => Some(script_joystick(path)?),
        Some(JoystickBackend::Evdev) => {
            Some(crate::joystick::open_evdev(&config.joystick).map_err(BackendError::Joystick)?)
        }
    };
    // The simulator's ground truth means something only when its motors move its world.
    let truth = (config.backend.motors == BackendName::Sim)
        .then(|| sim.as_ref().map(Simulator::handle))
        .flatten();
    Ok(Opened {
        devices: Devices {
            counters,
            motors,
            bumpers,
            range_finders,
            joystick,
        },
        sim: truth,
    })
}

fn script_joystick(path: &str) -> Result<Box<dyn Joystick>, BackendError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| BackendError::Joystick(format!("cannot read {path}: {e}")))?;
    let events = bedside_runtime::joystick::parse_script(&text)
        .map_err(|e| BackendError::Joystick(format!("{path}: {e}")))?;
    Ok(Box::new(bedside_runtime::joystick::ScriptedJoystick::new(
        events,
    )))
}
