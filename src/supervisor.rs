//! The supervisor: wires the actors from config, watches them, and shuts them down with the
//! motors stopped first.

use crate::backends::{Devices, start_pose};
use crate::settings::BedsideConfig;
use bedside_mission::{MissionHandle, MissionStore, QueueConfig, spawn_mission_queue};
use bedside_runtime::actors::control_thread::{
    ControlThread, RealtimeOptions, spawn_control_thread,
};
use bedside_runtime::actors::motion::{MotionHandle, spawn_motion};
use bedside_runtime::actors::odometer::{OdometerHandle, spawn_odometer};
use bedside_runtime::actors::sampler::{
    SamplerConfig, SamplerHandle, sample_channel, spawn_sampler,
};
use bedside_runtime::actors::watchdog::{WatchdogConfig, WatchdogHandle, spawn_watchdog};
use bedside_runtime::controller::ControllerParams;
use bedside_runtime::timing::{LoopKind, TimingSnapshot};
use std::time::Duration;
use tokio::task::JoinSet;

/// How long shutdown waits for the motion actor to confirm the motors are stopped.
const STOP_CONFIRM_TIMEOUT: Duration = Duration::from_secs(1);

/// A running robot: the handles of its actors.
///
/// Home re-localisation and the joystick fallback are wired here too when they exist (they are
/// later work): re-localisation sends fixes through [`OdometerHandle::fix`], the joystick drives
/// through the motion actor so the watchdog still applies.
pub struct Robot {
    pub sampler: SamplerHandle,
    pub odometer: OdometerHandle,
    pub watchdog: WatchdogHandle,
    pub motion: MotionHandle,
    pub missions: MissionHandle,
    tasks: JoinSet<&'static str>,
    /// The dedicated control thread, when `[sampler] loop = "dedicated-thread"`.
    control_thread: Option<ControlThread>,
    period: Duration,
}

/// Why the robot did not start.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StartError {
    #[error("no counter sample within {waited_ms} ms{}", .fault.as_ref().map(|f| format!(" ({f})")).unwrap_or_default())]
    NoSamples {
        waited_ms: u64,
        fault: Option<String>,
    },
    #[error("the mission queue did not start: {0}")]
    Missions(String),
    #[error("{0}")]
    ControlThread(String),
}

/// How the robot stopped.
#[derive(Debug, Clone, PartialEq)]
pub struct ShutdownReport {
    /// Whether the motion actor confirmed the stop command was written.
    pub motors_stopped: bool,
    /// The control loop's timing over the whole run.
    pub timing: TimingSnapshot,
}

impl Robot {
    /// Starts every actor and waits until the odometer has integrated a first counter sample,
    /// so that the first mission never races the first sample. Counters that deliver nothing
    /// within the watchdog's stale bound fail the start (with the motors stopped).
    pub async fn start(config: &BedsideConfig, devices: Devices) -> Result<Robot, StartError> {
        // The store is opened first: a database that cannot be read stops the start before any
        // device is driven.
        let store = match &config.missions.database {
            Some(path) => MissionStore::open(path),
            None => {
                tracing::info!("no missions.database: missions are kept in memory only");
                MissionStore::in_memory()
            }
        }
        .map_err(|e| StartError::Missions(e.to_string()))?;
        let robot = Self::spawn(config, devices, store).await?;
        let bound = config.sampler.period() * config.watchdog.stale_after_periods;
        let mut estimate = robot.odometer.subscribe();
        let first = tokio::time::timeout(bound, estimate.wait_for(|e| e.sample_seq > 0)).await;
        match first {
            Ok(Ok(_)) => Ok(robot),
            _ => {
                let safety = robot.watchdog.safety();
                robot.shutdown().await;
                Err(StartError::NoSamples {
                    waited_ms: bound.as_millis() as u64,
                    fault: safety.fault().map(ToString::to_string),
                })
            }
        }
    }

    async fn spawn(
        config: &BedsideConfig,
        devices: Devices,
        store: MissionStore,
    ) -> Result<Robot, StartError> {
        let period = config.sampler.period();
        let mut tasks = JoinSet::new();
        fn track(
            tasks: &mut JoinSet<&'static str>,
            name: &'static str,
            handle: tokio::task::JoinHandle<()>,
        ) {
            tasks.spawn(async move {
                if let Err(e) = handle.await {
                    tracing::error!(actor = name, error = %e, "actor panicked");
                }
                name
            });
        }
        // The watchdog needs the samples and the sampler needs the watchdog's reporter: the
        // sample channel is made first and handed to both.
        let (sample_tx, sample_rx) = sample_channel();
        let watchdog_config = WatchdogConfig {
            stale_after: period * config.watchdog.stale_after_periods,
        };
        let (watchdog, task) = spawn_watchdog(watchdog_config, devices.bumpers, sample_rx.clone());
        track(&mut tasks, "watchdog", task);
        let sampler_config = SamplerConfig {
            period,
            overrun_limit: config.watchdog.overrun_limit_periods,
        };
        let params = ControllerParams::new(&config.controller, &config.platform, period);
        let start_motion = {
            let (samples, safety, faults) =
                (sample_rx.clone(), watchdog.subscribe(), watchdog.reporter());
            move || spawn_motion(params, devices.motors, samples, safety, faults)
        };
        // The motion actor runs where the sampler cycle runs, so that sample → step → command
        // stays on one thread in the dedicated-thread loop.
        let (sampler, motion, control_thread) = match config.sampler.loop_kind {
            LoopKind::Tokio => {
                let (motion, task) = start_motion();
                track(&mut tasks, "motion", task);
                let (sampler, task) = spawn_sampler(
                    devices.counters,
                    sampler_config,
                    watchdog.reporter(),
                    sample_tx,
                    Some(motion.subscribe_status()),
                );
                track(&mut tasks, "sampler", task);
                (sampler, motion, None)
            }
            LoopKind::DedicatedThread => {
                let options = RealtimeOptions {
                    priority: config.sampler.priority,
                    lock_memory: config.sampler.lock_memory,
                    cpu: config.sampler.cpu,
                };
                let spawned = spawn_control_thread(
                    devices.counters,
                    sampler_config,
                    options,
                    watchdog.reporter(),
                    sample_tx,
                    start_motion,
                )
                .await
                .map_err(|e| StartError::ControlThread(e.to_string()))?;
                track(&mut tasks, "motion", spawned.motion_task);
                track(&mut tasks, "sampler", spawned.thread_task);
                (spawned.sampler, spawned.motion, Some(spawned.thread))
            }
        };
        let (odometer, task) = spawn_odometer(
            config.platform.geometry(),
            start_pose(config),
            sampler.subscribe(),
        );
        track(&mut tasks, "odometer", task);
        let queue = QueueConfig {
            geometry: config.platform.geometry(),
            tolerance: config.navigation.tolerance(),
            places: config.places.clone(),
            routes: config.routes.clone(),
            confirm_by: config.missions.confirm,
            load_dwell: config.missions.load_dwell(),
            home_policy: config.missions.home_policy(),
        };
        let (missions, task) =
            match spawn_mission_queue(queue, store, motion.clone(), odometer.clone()) {
                Ok(spawned) => spawned,
                Err(e) => {
                    // Nothing has moved yet; stop what was started, motors first.
                    let _ = tokio::time::timeout(stop_confirm_timeout(period), motion.halt()).await;
                    tasks.shutdown().await;
                    if let Some(thread) = control_thread {
                        join_control_thread(thread).await;
                    }
                    return Err(StartError::Missions(e.to_string()));
                }
            };
        track(&mut tasks, "missions", task);
        Ok(Robot {
            sampler,
            odometer,
            watchdog,
            motion,
            missions,
            tasks,
            control_thread,
            period,
        })
    }

    /// Resolves when an actor ends on its own (a panic or a lost peer): the robot is then not
    /// whole and must be shut down. Returns the actor's name.
    pub async fn actor_exited(&mut self) -> &'static str {
        match self.tasks.join_next().await {
            Some(Ok(name)) => name,
            Some(Err(_)) => "supervisor task",
            None => std::future::pending().await,
        }
    }

    /// Stops the motors first, then every actor.
    pub async fn shutdown(mut self) -> ShutdownReport {
        let motors_stopped = matches!(
            tokio::time::timeout(stop_confirm_timeout(self.period), self.motion.halt()).await,
            Ok(Ok(()))
        );
        if motors_stopped {
            tracing::info!("motors stopped");
        } else {
            tracing::error!("the motion actor did not confirm the stop; its devices stop on drop");
        }
        self.tasks.shutdown().await;
        if let Some(thread) = self.control_thread.take() {
            join_control_thread(thread).await;
        }
        ShutdownReport {
            motors_stopped,
            timing: self.sampler.metrics().snapshot(),
        }
    }
}

/// How long shutdown waits for the motion actor to confirm the stop: on the dedicated thread it
/// handles the halt at its next cycle, up to a period away.
fn stop_confirm_timeout(period: Duration) -> Duration {
    STOP_CONFIRM_TIMEOUT.max(period * 2)
}

/// Stops the control thread and waits for it off the async workers (it ends at its next
/// wake-up, within a period).
async fn join_control_thread(thread: ControlThread) {
    if tokio::task::spawn_blocking(move || thread.stop_and_join())
        .await
        .is_err()
    {
        tracing::error!("could not wait for the control thread to end");
    }
}
