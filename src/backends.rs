//! The backends, and opening the device of every role from `[backend]`.
//!
//! Each role is chosen on its own so a robot can mix backends (CAN motor drives with GPIO bumpers,
//! say). A backend is described once, by an implementation of [`Backend`]: its name in
//! `[backend]`, the roles it can serve, how it checks its own configuration section and how it
//! opens the devices of the roles it was given (together, so that devices sharing a bus or a
//! world can share it). [`Backends::builtin`] lists the built-in ones; that list is the one
//! place a new backend is added (the book's "Adding a backend" page has the steps, and
//! `tests/adding_a_backend.rs` adds one from outside the crate with [`Backends::with`]).
//! The simulator is the default for every role.

mod joystick;
mod linux;
mod odrive;
mod sim;

use bedside_runtime::hal::{Bumpers, HalError, Joystick, RangeFinders, WheelCounters, WheelMotors};
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::Checker;
use bedside_sim::SimHandle;
use std::future::Future;
use std::path::Path;
use std::pin::Pin;

use crate::settings::{BedsideSettings, Role};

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
    /// Every CAN frame of the ODrive backend's bus task, when it is in use (the recorder's
    /// `/can`).
    pub can_frames: Option<bedside_socketcan::tap::FrameTap>,
    /// What must finish after the devices are dropped and before the process exits.
    pub closing: Closing,
}

/// The tasks of backends that still talk to their hardware once their devices are gone (the
/// ODrive bus task sets both axes idle), so that the process does not exit — and the runtime
/// cancel them — before those last words are out.
#[derive(Default)]
pub struct Closing {
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Closing {
    /// How long a backend may take to close once its devices are dropped.
    const TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

    pub fn push(&mut self, task: tokio::task::JoinHandle<()>) {
        self.tasks.push(task);
    }

    /// Waits for every backend to finish closing (each within a second); call after the
    /// devices were dropped (after `Robot::shutdown`). Returns whether all finished in time.
    pub async fn finish(self) -> bool {
        let mut all = true;
        for task in self.tasks {
            match tokio::time::timeout(Self::TIMEOUT, task).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    tracing::error!(error = %e, "a backend's closing task failed");
                    all = false;
                }
                Err(_) => {
                    tracing::error!("a backend did not finish closing within a second");
                    all = false;
                }
            }
        }
        all
    }
}

/// What one backend opened: a device for each role it was asked for.
#[derive(Default)]
pub struct Parts {
    pub counters: Option<Box<dyn WheelCounters>>,
    pub motors: Option<Box<dyn WheelMotors>>,
    pub bumpers: Option<Box<dyn Bumpers>>,
    pub range_finders: Option<Box<dyn RangeFinders>>,
    /// The simulator's ground truth; only the simulator sets it, and only when its motors move
    /// its world (otherwise its truth would say nothing about the robot).
    pub sim: Option<SimHandle>,
    /// A task that must finish after the devices are dropped (see [`Closing`]).
    pub closing: Option<tokio::task::JoinHandle<()>>,
    /// The frames of a backend on a CAN bus, for the flight recorder (`/can`).
    pub can_frames: Option<bedside_socketcan::tap::FrameTap>,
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
    #[error(transparent)]
    Odrive(#[from] bedside_socketcan::OpenError),
    #[error("joystick: {0}")]
    Joystick(String),
    #[error("joystick script: {0}")]
    JoystickScript(String),
    #[error("the Linux backend is selected but the configuration has no [linux] section")]
    NoLinuxSection,
    #[error(transparent)]
    Linux(#[from] bedside_linux::OpenError),
    #[error("unknown backend \"{name}\" for the {role}: the known backends are {known}")]
    Unknown {
        name: String,
        role: Role,
        known: String,
    },
    // Validation refuses this too; a robot without a role's device must not pass silently.
    #[error("the {backend} backend has no {role}: choose another backend for them")]
    NotServed { backend: String, role: Role },
    #[error("the {backend} backend opened no {role} although it was asked for them")]
    NotOpened { backend: String, role: Role },
    /// A backend's own failure, for backends that need no variant here.
    #[error("{backend}: {source}")]
    Other {
        backend: &'static str,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// What kind of failure a [`BackendError`] is, for the exit code: a configuration that cannot
/// work, hardware that is not there (yet), or neither.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailureKind {
    /// The configuration names something that cannot be opened as written; retrying cannot help.
    Configuration,
    /// The configuration is fine but its device is missing or does not answer (a CAN interface
    /// that is down, a drive that does not reach closed loop, a device node that cannot be
    /// opened): it may be there on a later try.
    HardwareUnavailable,
    /// Anything else (a log file that cannot be created, a backend that broke its contract).
    Other,
}

impl BackendError {
    /// Which kind of failure this is.
    pub fn kind(&self) -> FailureKind {
        match self {
            BackendError::NoSimSection
            | BackendError::NoOdriveSection
            | BackendError::NeedsConnect
            | BackendError::NoLinuxSection
            | BackendError::Unknown { .. }
            | BackendError::NotServed { .. }
            | BackendError::JoystickScript(_)
            | BackendError::Linux(bedside_linux::OpenError::Missing(_)) => {
                FailureKind::Configuration
            }
            BackendError::Odrive(_)
            | BackendError::Joystick(_)
            | BackendError::Linux(bedside_linux::OpenError::Device(_))
            | BackendError::Other { .. } => FailureKind::HardwareUnavailable,
            BackendError::CanLog { .. } | BackendError::NotOpened { .. } => FailureKind::Other,
        }
    }
}

/// The future of [`Backend::connect`].
pub type Connecting<'a> = Pin<Box<dyn Future<Output = Result<Parts, BackendError>> + Send + 'a>>;

/// One backend, described once: everything the runtime needs to know about it.
///
/// `roles` is always the roles `[backend]` gives this backend, in [`Role::ALL`]'s order; the
/// registry checks that they are among [`Backend::serves`] before opening, and opens each
/// backend once with all its roles.
pub trait Backend: Send + Sync {
    /// Its name in `[backend]`, e.g. `"odrive-can"`.
    fn name(&self) -> &'static str;

    /// The roles it can serve; `config check` refuses it for any other.
    fn serves(&self) -> &'static [Role];

    /// Checks its own configuration section. Called for every registered backend, even one no
    /// role uses (`roles` empty), so that a section present but unused is still checked, and a
    /// missing section can be reported when `roles` is not empty.
    fn check(&self, config: &BedsideSettings, roles: &[Role], c: &mut Checker);

    /// Opens the devices of `roles` without waiting (inside a tokio runtime, whose clock a
    /// simulated backend may start on). A backend that starts up over a bus returns
    /// [`BackendError::NeedsConnect`] and implements [`Backend::connect`].
    fn open(&self, config: &BedsideSettings, roles: &[Role]) -> Result<Parts, BackendError>;

    /// Opens the devices of `roles`, waiting for them to start if need be; `bus_log` is where
    /// to record the bus traffic, for a backend on a bus. By default, [`Backend::open`].
    fn connect<'a>(
        &'a self,
        config: &'a BedsideSettings,
        roles: &'a [Role],
        bus_log: Option<&'a Path>,
    ) -> Connecting<'a> {
        let _ = bus_log;
        Box::pin(std::future::ready(self.open(config, roles)))
    }

    /// Zeroes and disables motor outputs that would stay driving after the process died;
    /// called on the motors' backend by `bedside outputs-off`. Returns the failures.
    fn outputs_off(&self, config: &BedsideSettings) -> Vec<HalError> {
        let _ = config;
        Vec::new()
    }
}

/// A backend some roles use, and those roles.
type Selected<'a> = (&'a dyn Backend, Vec<Role>);

/// The registry of backends `[backend]` can name.
pub struct Backends {
    list: Vec<Box<dyn Backend>>,
}

impl Backends {
    /// The built-in backends. The simulator comes last because backends open in this order and
    /// its time zero is when it opens: its scheduled faults count from when the robot is about
    /// to start, not from before an ODrive startup of up to seconds.
    pub fn builtin() -> Self {
        Self {
            list: vec![
                Box::new(odrive::OdriveCan),
                Box::new(linux::Linux),
                Box::new(sim::Sim),
            ],
        }
    }

    /// These backends and `backend`, which replaces a registered one of the same name.
    pub fn with(mut self, backend: impl Backend + 'static) -> Self {
        self.list.retain(|b| b.name() != backend.name());
        self.list.push(Box::new(backend));
        self
    }

    fn find(&self, name: &str) -> Option<&dyn Backend> {
        self.list
            .iter()
            .find(|b| b.name() == name)
            .map(|b| b.as_ref())
    }

    /// The names of the backends that serve `role` (any role: `None`), quoted, for messages.
    fn names(&self, role: Option<Role>) -> String {
        self.list
            .iter()
            .filter(|b| role.is_none_or(|r| b.serves().contains(&r)))
            .map(|b| format!("\"{}\"", b.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Checks that every role names a registered backend that serves it, then lets every
    /// backend check its own section.
    pub fn check(&self, config: &BedsideSettings, c: &mut Checker) {
        for role in Role::ALL {
            let name = config.backend.backend(role);
            let key = format!("backend.{}", role.key());
            match self.find(name.as_str()) {
                None => c.invalid(
                    key,
                    format!("\"{name}\""),
                    format!("a known backend: {}", self.names(None)),
                ),
                Some(b) if !b.serves().contains(&role) => c.invalid(
                    key,
                    format!("\"{name}\""),
                    format!(
                        "a backend that serves {role} ({}): \"{name}\" serves {}",
                        self.names(Some(role)),
                        describe(b.serves()),
                    ),
                ),
                Some(_) => {}
            }
        }
        for b in &self.list {
            b.check(config, &config.backend.roles_of(b.name()), c);
        }
    }

    /// Every backend a role uses, with its roles, in registration order; an unknown name or a
    /// role its backend does not serve is an error.
    fn selected(&self, config: &BedsideSettings) -> Result<Vec<Selected<'_>>, BackendError> {
        for role in Role::ALL {
            let name = config.backend.backend(role);
            match self.find(name.as_str()) {
                None => {
                    return Err(BackendError::Unknown {
                        name: name.to_string(),
                        role,
                        known: self.names(None),
                    });
                }
                Some(b) if !b.serves().contains(&role) => {
                    return Err(BackendError::NotServed {
                        backend: name.to_string(),
                        role,
                    });
                }
                Some(_) => {}
            }
        }
        Ok(self
            .list
            .iter()
            .map(|b| (b.as_ref(), config.backend.roles_of(b.name())))
            .filter(|(_, roles)| !roles.is_empty())
            .collect())
    }

    /// Opens every role's backend that opens at once (all but those starting up over a bus,
    /// which are [`BackendError::NeedsConnect`]). Must be called inside a tokio runtime.
    pub fn open(&self, config: &BedsideSettings) -> Result<Opened, BackendError> {
        let mut opened = Vec::new();
        for (backend, roles) in self.selected(config)? {
            opened.push((backend.name(), backend.open(config, &roles)?));
        }
        assemble(config, &mut opened)
    }

    /// Opens every role's backend, waiting for those that start up over a bus; `bus_log`
    /// records their traffic.
    pub async fn connect(
        &self,
        config: &BedsideSettings,
        bus_log: Option<&Path>,
    ) -> Result<Opened, BackendError> {
        let mut opened = Vec::new();
        let mut failed = None;
        for (backend, roles) in self.selected(config)? {
            match backend.connect(config, &roles, bus_log).await {
                Ok(parts) => opened.push((backend.name(), parts)),
                Err(e) => {
                    failed = Some(e);
                    break;
                }
            }
        }
        let failed = match failed {
            Some(e) => e,
            None => match assemble(config, &mut opened) {
                Ok(assembled) => return Ok(assembled),
                Err(e) => e,
            },
        };
        // A backend that started before the failure stops what it started once its devices are
        // dropped (the ODrive bus task sets both axes idle, which may be in closed-loop control):
        // that must be out before the error is returned, for the process exits on it.
        let closing = Closing {
            tasks: opened
                .iter_mut()
                .filter_map(|(_, parts)| parts.closing.take())
                .collect(),
        };
        drop(opened);
        closing.finish().await;
        Err(failed)
    }

    /// [`Backend::outputs_off`] of the motors' backend.
    pub fn outputs_off(&self, config: &BedsideSettings) -> Vec<HalError> {
        self.find(config.backend.motors.as_str())
            .map(|b| b.outputs_off(config))
            .unwrap_or_default()
    }
}

/// "wheel counters and wheel motors".
fn describe(roles: &[Role]) -> String {
    let names: Vec<&str> = roles.iter().map(|r| r.describe()).collect();
    match names.split_last() {
        Some((last, [])) => last.to_string(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => "nothing".into(),
    }
}

/// Hands each role the device its backend opened for it, and opens the joystick. On a failure
/// the devices handed out so far are dropped, and what is left in `opened` (the closing tasks
/// among it) is the caller's.
fn assemble(
    config: &BedsideSettings,
    opened: &mut [(&str, Parts)],
) -> Result<Opened, BackendError> {
    Ok(Opened {
        devices: Devices {
            counters: take(config, opened, Role::Counters, |p| &mut p.counters)?,
            motors: take(config, opened, Role::Motors, |p| &mut p.motors)?,
            bumpers: take(config, opened, Role::Bumpers, |p| &mut p.bumpers)?,
            range_finders: take(config, opened, Role::RangeFinders, |p| &mut p.range_finders)?,
            joystick: joystick::open(config)?,
        },
        sim: opened.iter_mut().find_map(|(_, p)| p.sim.take()),
        can_frames: opened.iter_mut().find_map(|(_, p)| p.can_frames.take()),
        closing: Closing {
            tasks: opened
                .iter_mut()
                .filter_map(|(_, p)| p.closing.take())
                .collect(),
        },
    })
}

/// The device `role`'s backend opened for it.
fn take<T>(
    config: &BedsideSettings,
    opened: &mut [(&str, Parts)],
    role: Role,
    device: impl Fn(&mut Parts) -> &mut Option<T>,
) -> Result<T, BackendError> {
    let name = config.backend.backend(role);
    opened
        .iter_mut()
        .find(|(backend, _)| name == *backend)
        .and_then(|(_, parts)| device(parts).take())
        .ok_or_else(|| BackendError::NotOpened {
            backend: name.to_string(),
            role,
        })
}

/// Zeroes and disables the motor outputs of a backend that would leave them driving after the
/// process died (the Linux backend's PWM channels or DAC keep their last value); the simulator
/// dies with the process and the ODrives stop on their own watchdog. Returns the failures.
pub fn outputs_off(config: &BedsideSettings) -> Vec<HalError> {
    Backends::builtin().outputs_off(config)
}

/// Why the home fix cannot be trusted on this configuration, or `None` when it can: no range
/// finders in `[ranging]`, or range finders on the simulator while the motors are not — the
/// simulator's world moves only with its own motors, so its ranges would always "fix" the pose
/// to the simulated home, wherever the real robot is (the ODrive profile, whose range finders
/// stand in from the simulator). A home mission then only drives home, "at home" is refused
/// with this reason, and `bedside run` and `config check` say so.
pub fn home_fix_unavailable(config: &BedsideSettings) -> Option<String> {
    let backend = &config.backend;
    if config.ranging.sensors.is_empty() {
        Some("no range finders in [ranging]".into())
    } else if backend.range_finders.as_str() == crate::settings::SIM
        && backend.motors.as_str() != crate::settings::SIM
    {
        Some(format!(
            "the range finders are the simulator's (backend.range_finders = \"sim\") but the motors \
             are \"{}\": the simulated world does not move with the robot, so its ranges cannot \
             fix the robot's pose",
            backend.motors
        ))
    } else {
        None
    }
}

/// The pose the robot starts in: the `home` place (validation guarantees it exists).
pub fn start_pose(config: &BedsideSettings) -> Pose {
    config
        .places
        .get("home")
        .map(|p| p.pose())
        .unwrap_or_default()
}

/// Opens the built-in backend of every device role that opens at once (see [`Backends::open`]).
pub fn open(config: &BedsideSettings) -> Result<Opened, BackendError> {
    Backends::builtin().open(config)
}

/// Opens every device role on the built-in backends, including those that start up over a bus
/// (the ODrive axes are brought into closed-loop control first). `can_log` records every CAN
/// frame, candump-style.
pub async fn connect(
    config: &BedsideSettings,
    can_log: Option<&Path>,
) -> Result<Opened, BackendError> {
    Backends::builtin().connect(config, can_log).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::hal::{CounterReading, DriveCommand, HalFuture};
    use bedside_runtime::wheels::WheelPair;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::Duration;

    /// A backend on a bus, as the ODrive's: its closing task sets the drives idle once its
    /// devices are gone, which takes a moment (`idled` says when it has).
    struct OnABus {
        idled: Arc<AtomicBool>,
    }

    struct Counters;
    /// Holds the sender the closing task waits on: dropped with the motors.
    struct Motors {
        _held: tokio::sync::oneshot::Sender<()>,
    }

    impl WheelCounters for Counters {
        fn read(&mut self) -> HalFuture<'_, CounterReading> {
            HalFuture::from(std::future::ready(Ok(CounterReading {
                counts: WheelPair::splat(0),
                taken_at: tokio::time::Instant::now(),
            })))
        }
    }

    impl WheelMotors for Motors {
        fn command(&mut self, _: WheelPair<DriveCommand>) -> HalFuture<'_, ()> {
            HalFuture::from(std::future::ready(Ok(())))
        }
    }

    impl Backend for OnABus {
        fn name(&self) -> &'static str {
            "on-a-bus"
        }

        fn serves(&self) -> &'static [Role] {
            &[Role::Counters, Role::Motors]
        }

        fn check(&self, _: &BedsideSettings, _: &[Role], _: &mut Checker) {}

        fn open(&self, _: &BedsideSettings, _: &[Role]) -> Result<Parts, BackendError> {
            let (motors_held, motors_gone) = tokio::sync::oneshot::channel::<()>();
            let idled = self.idled.clone();
            let closing = tokio::spawn(async move {
                let _ = motors_gone.await;
                tokio::time::sleep(Duration::from_millis(10)).await;
                idled.store(true, Ordering::SeqCst);
            });
            Ok(Parts {
                counters: Some(Box::new(Counters)),
                motors: Some(Box::new(Motors { _held: motors_held })),
                closing: Some(closing),
                ..Parts::default()
            })
        }
    }

    /// Issue 25, item 13: a backend that came up (the ODrive axes in closed loop) and a later
    /// failure to open (here the joystick's recording) returned at once, and the process exited
    /// before the bus task had set the axes idle. The closing tasks finish before the error.
    #[tokio::test(start_paused = true)]
    async fn a_failure_after_a_backend_started_waits_for_it_to_stop_what_it_started() {
        let idled = Arc::new(AtomicBool::new(false));
        let backends = Backends::builtin().with(OnABus {
            idled: idled.clone(),
        });
        let mut config = crate::bench::hermetic_defaults().expect("the defaults");
        config.backend = toml::from_str(
            "counters = \"on-a-bus\"\nmotors = \"on-a-bus\"\n\
             joystick = { kind = \"script\", path = \"/nonexistent/drive.jsonl\" }\n",
        )
        .expect("[backend] parses");
        let Err(error) = backends.connect(&config, None).await else {
            panic!("the missing recording must fail the open")
        };
        assert!(matches!(error, BackendError::JoystickScript(_)), "{error}");
        assert!(
            idled.load(Ordering::SeqCst),
            "returned before the started backend had stopped what it started"
        );
    }
}
