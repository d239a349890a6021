//! The supervisor: wires the actors from config, watches them, and shuts them down with the
//! motors stopped first.
//!
//! # Shutdown order
//!
//! 1. the motors: the motion actor writes the stop command and confirms it (bounded wait; the
//!    drives also stop when their device is dropped);
//! 2. the actors, in the reverse order of the data flow, each ended (aborted at its next await)
//!    and *joined*: the mission queue (no new plan can start), the motion authority, the relocaliser, the
//!    odometer, the control loop (which owns the motion stage and the motors), the watchdog;
//! 3. the dedicated control thread, if any, at its next wake-up.
//!
//! Every actor task is owned here: the supervisor keeps the [`AbortHandle`] of each, and the
//! task that watches it (for [`Robot::actor_exited`]) holds its `JoinHandle`, so joining the
//! watchers is joining the actors — a dropped `JoinHandle` alone would leave its task running.

use crate::backends::{Devices, start_pose};
use crate::settings::BedsideSettings;
use bedside_mission::safety::legacy_stops;
use bedside_mission::stop_file::{self, StopFile};
use bedside_mission::store::Hold;
use bedside_mission::{
    MissionError, MissionHandle, MissionStore, QueueConfig, QueueParts, StoreError, Stored,
    spawn_mission_queue,
};
use bedside_runtime::actors::authority::{
    AuthorityHandle, AuthorityParts, AuthoritySeed, PlanGate, StopStore, spawn_authority,
};
use bedside_runtime::actors::condition_channel;
use bedside_runtime::actors::control_thread::{
    ControlThread, RealtimeConfig, SpawnError, spawn_control_thread,
};
use bedside_runtime::actors::motion::{self, MotionChecks, MotionHandle, MotionRule};
use bedside_runtime::actors::navigator::Navigator;
use bedside_runtime::actors::odometer::{OdometerHandle, spawn_odometer};
use bedside_runtime::actors::relocaliser::{
    RelocaliserConfig, RelocaliserHandle, spawn_relocaliser,
};
use bedside_runtime::actors::sampler::{
    LoopParts, SamplerChecks, SamplerConfig, SamplerHandle, sample_channel, spawn_sampler,
};
use bedside_runtime::actors::watchdog::{WatchdogConfig, WatchdogHandle, spawn_watchdog};
use bedside_runtime::authority::{Claim, DurableStops, MotionAuthority, Restart};
use bedside_runtime::joystick::JoystickMapper;
use bedside_runtime::plausibility::{JumpLimit, StallMonitor};
use bedside_runtime::record_tap::RecordTap;
use bedside_runtime::timing::{LoopKind, TimingSnapshot};
use std::time::Duration;
use tokio::task::{AbortHandle, JoinSet};

/// How long shutdown waits for the motion actor to confirm the motors are stopped.
const STOP_CONFIRM_TIMEOUT: Duration = Duration::from_secs(1);

/// How long shutdown waits for the ended actors to be joined (an aborted task ends at its next
/// await; only an actor stuck in blocking code could take longer, and is then reported).
const JOIN_TIMEOUT: Duration = Duration::from_secs(2);

/// A running robot: the handles of its actors. Re-localisation sends its fixes through
/// [`OdometerHandle::fix`]; every source of motion asks the motion authority
/// ([`Robot::authority`]), and drives through the motion actor, so the watchdog applies to it.
pub struct Robot {
    pub sampler: SamplerHandle,
    pub odometer: OdometerHandle,
    pub watchdog: WatchdogHandle,
    pub motion: MotionHandle,
    pub relocaliser: RelocaliserHandle,
    /// Who may move the robot: every stop, pause, resume, reset and manual lease goes here.
    pub authority: AuthorityHandle,
    /// Plans as the missions drive them, under the authority's permit (benches and calibration
    /// drive through this too).
    pub plans: PlanGate,
    pub missions: MissionHandle,
    /// The counters' own report of what is wrong with them (the sampler's condition).
    counters: tokio::sync::watch::Receiver<bedside_runtime::actors::Condition>,
    /// One watcher per actor, holding the actor's `JoinHandle`: ends when the actor ends.
    tasks: JoinSet<&'static str>,
    /// Every actor, in the order they were started (shutdown ends them in reverse).
    actors: Vec<(&'static str, AbortHandle)>,
    /// The dedicated control thread, when `[sampler] loop = "dedicated-thread"`.
    control_thread: Option<ControlThread>,
    period: Duration,
}

/// Why the robot did not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("no counter sample within {waited_ms} ms{}", .fault.as_ref().map(|f| format!(" ({f})")).unwrap_or_default())]
    NoSamples {
        waited_ms: u64,
        fault: Option<String>,
    },
    /// The mission database could not be opened.
    #[error("the mission queue did not start: {0}")]
    MissionStore(#[source] StoreError),
    /// The stops file beside the database could not be opened or made.
    #[error("the stops file could not be opened: {0}")]
    StopFile(#[source] std::io::Error),
    /// The queue refused to start on what the database held.
    #[error("the mission queue did not start: {0}")]
    Missions(#[source] MissionError),
    #[error(transparent)]
    ControlThread(#[from] SpawnError),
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
    pub async fn start(config: &BedsideSettings, devices: Devices) -> Result<Robot, StartError> {
        Self::start_recorded(config, devices, None).await
    }

    /// [`Robot::start`] with the flight recorder's tap in the control loop (`--record`).
    pub async fn start_recorded(
        config: &BedsideSettings,
        devices: Devices,
        record: Option<RecordTap>,
    ) -> Result<Robot, StartError> {
        // The store is opened first: a database that cannot be read stops the start before any
        // device is driven.
        let mut store = match &config.missions.database {
            Some(path) => MissionStore::open(path, config.missions.init_database),
            None => {
                tracing::info!("no missions.database: missions are kept in memory only");
                MissionStore::in_memory()
            }
        }
        .map_err(StartError::MissionStore)?;
        // Read before any actor starts: a stop held before the restart holds from the motion
        // authority's first moment.
        let stored = store.load().map_err(StartError::MissionStore)?;
        let (stops, stop_store) = open_stops(config, &mut store, &stored)?;
        let robot = Self::spawn(config, devices, store, stored, stops, stop_store, record).await?;
        let bound = stale_bounds(config).silent_after;
        let mut estimate = robot.odometer.subscribe();
        let first = tokio::time::timeout(bound, estimate.wait_for(|e| e.sample_seq > 0)).await;
        match first {
            Ok(Ok(_)) => Ok(robot),
            _ => {
                // The root cause: what the watchdog latched, or — when its latch has not come in
                // yet — what the counters reported themselves (a CAN node's lost estimates, say).
                let cause = robot
                    .watchdog
                    .safety()
                    .fault()
                    .map(ToString::to_string)
                    .or_else(|| robot.counters.borrow().as_ref().map(ToString::to_string));
                robot.shutdown().await;
                Err(StartError::NoSamples {
                    waited_ms: bound.as_millis() as u64,
                    fault: cause,
                })
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    async fn spawn(
        config: &BedsideSettings,
        devices: Devices,
        store: MissionStore,
        stored: Stored,
        stops: DurableStops,
        stop_store: Option<Box<dyn StopStore>>,
        record: Option<RecordTap>,
    ) -> Result<Robot, StartError> {
        let period = config.sampler.period();
        // When a drive has arrived: sizes the controller's terminal band, and the navigator's and
        // the queue's judgement of every drive.
        let tolerance = config.navigation.tolerance(&config.platform);
        let mut actors = Actors::default();
        let track = |actors: &mut Actors, name, handle| actors.track(name, handle);
        // The watchdog needs the samples and the sampler needs the watchdog's reporter: the
        // sample channel is made first and handed to both.
        let (sample_tx, sample_rx) = sample_channel();
        let watchdog_config = WatchdogConfig {
            stale: stale_bounds(config),
        };
        // The authority's machine first: the motion stage watches its permit from the first
        // sample. A restart (the store held this robot's history) waits for a person.
        let restart = Restart {
            history: !stored.records.is_empty() || stored.has_moved || !stops.is_empty(),
            moved: stored.has_moved,
        };
        let machine = MotionAuthority::restored(stops, &restart)
            .started_at(bedside_runtime::actors::authority::now_ms());
        let (seed, permit) = AuthoritySeed::new(machine);
        // The conditions the sampler and the motion actor observe, which the watchdog consults
        // before a reset: made first, like the samples, so the watchdog can hold them.
        let (counters_condition, counters_seen) = condition_channel();
        let counters = counters_seen.clone();
        let (drives_condition, drives_seen) = condition_channel();
        let (watchdog, task) = spawn_watchdog(
            watchdog_config,
            devices.bumpers,
            sample_rx.clone(),
            vec![counters_seen, drives_seen],
        );
        track(&mut actors, "watchdog", task);
        let platform = &config.platform;
        let sampler_checks = SamplerChecks {
            jump: JumpLimit::new(
                platform.full_command_speed_mm_s,
                period,
                platform.mm_per_pulse,
                config.watchdog.jump_margin,
            ),
            condition: counters_condition,
        };
        let motion_checks = MotionChecks {
            stall: StallMonitor::new(
                config.watchdog.stall_after(),
                config.watchdog.stall_min_command,
            ),
            condition: drives_condition,
        };
        let sampler_config = SamplerConfig {
            period,
            overrun_limit: config.watchdog.overrun_limit_periods,
        };
        let params = config
            .controller
            .params(&config.platform, tolerance.position_mm, period);
        // The motion stage is owned by the control loop, which calls it with each sample: sample
        // → step → command is one call chain, on one thread in the dedicated-thread loop.
        let rule = MotionRule {
            safety: watchdog.subscribe(),
            permit: permit.clone(),
            recovery: config.watchdog.recovery(),
        };
        let (motion, motion_stage) = motion::motion(
            params,
            devices.motors,
            rule,
            watchdog.reporter(),
            motion_checks,
        );
        let parts = LoopParts {
            counters: devices.counters,
            checks: sampler_checks,
            config: sampler_config,
            faults: watchdog.reporter(),
            samples: sample_tx,
            motion: motion_stage,
            record,
        };
        let (sampler, control_thread) = match config.sampler.loop_kind {
            LoopKind::Tokio => {
                let (sampler, task) = spawn_sampler(parts);
                track(&mut actors, "control loop", task);
                (sampler, None)
            }
            LoopKind::DedicatedThread => {
                let options = RealtimeConfig {
                    priority: config.sampler.priority,
                    lock_memory: config.sampler.lock_memory,
                    cpu: config.sampler.cpu,
                    wake_ahead: Duration::from_micros(config.sampler.wake_ahead_us),
                    cpu_dma_latency_zero: config.sampler.cpu_dma_latency_zero,
                };
                let spawned = spawn_control_thread(parts, options).await?;
                track(&mut actors, "control thread", spawned.thread_task);
                (spawned.sampler, Some(spawned.thread))
            }
        };
        let (odometer, task) = spawn_odometer(
            config.platform.geometry(),
            start_pose(config),
            sampler.subscribe(),
        );
        track(&mut actors, "odometer", task);
        let plans = PlanGate::new(motion.clone(), permit, Claim::MissionPlan);
        let navigator = Navigator {
            geometry: config.platform.geometry(),
            plans: plans.clone(),
            odometer: odometer.clone(),
            tolerance,
            longest_leg_mm: config.room.diagonal_mm(),
        };
        let (relocaliser, task) = spawn_relocaliser(
            relocaliser_config(config),
            devices.range_finders,
            navigator.clone(),
        );
        track(&mut actors, "relocaliser", task);
        let joystick = devices.joystick.map(|device| {
            let mapper =
                JoystickMapper::new(config.joystick.clone(), config.platform.wheel_base_mm);
            (device, mapper)
        });
        let (authority, task) = spawn_authority(
            seed,
            AuthorityParts {
                motion: motion.clone(),
                watchdog: watchdog.clone(),
                relocaliser: relocaliser.clone(),
                joystick,
                store: stop_store,
                bumper_bearings_rad: config.watchdog.bumper_bearings_rad(),
            },
        );
        track(&mut actors, "motion authority", task);
        let links = QueueParts {
            authority: std::sync::Arc::new(authority.clone()),
            // Without range finders that can fix the pose a home mission only drives home.
            relocaliser: relocaliser
                .unavailable()
                .is_none()
                .then(|| relocaliser.clone()),
            fixes: relocaliser.subscribe(),
        };
        let queue = QueueConfig {
            places: config.places.clone(),
            bounds: config.room_bounds(),
            routes: config.routes.clone(),
            confirm_by: config.missions.confirm,
            load_dwell: config.missions.load_dwell(),
            home_policy: config.missions.home_policy(),
        };
        let (missions, task) = match spawn_mission_queue(
            queue,
            store,
            stored,
            std::sync::Arc::new(navigator),
            odometer.clone(),
            links,
        ) {
            Ok(spawned) => spawned,
            Err(e) => {
                // Nothing has moved yet; stop what was started, motors first.
                let _ = tokio::time::timeout(stop_confirm_timeout(period), motion.halt()).await;
                actors.end_all().await;
                if let Some(thread) = control_thread {
                    join_control_thread(thread).await;
                }
                return Err(StartError::Missions(e));
            }
        };
        track(&mut actors, "missions", task);
        Ok(Robot {
            sampler,
            odometer,
            watchdog,
            motion,
            relocaliser,
            authority,
            plans,
            missions,
            counters,
            tasks: actors.watchers,
            actors: actors.started,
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
        end_and_join(&self.actors, &mut self.tasks).await;
        if let Some(thread) = self.control_thread.take() {
            join_control_thread(thread).await;
        }
        ShutdownReport {
            motors_stopped,
            timing: self.sampler.metrics().snapshot(),
        }
    }
}

/// The actors started so far, and a watcher of each.
#[derive(Default)]
struct Actors {
    watchers: JoinSet<&'static str>,
    started: Vec<(&'static str, AbortHandle)>,
}

impl Actors {
    fn track(&mut self, name: &'static str, handle: tokio::task::JoinHandle<()>) {
        self.started.push((name, handle.abort_handle()));
        self.watchers.spawn(async move {
            match handle.await {
                Err(e) if e.is_panic() => {
                    tracing::error!(actor = name, error = %e, "actor panicked");
                }
                _ => {}
            }
            name
        });
    }

    async fn end_all(mut self) {
        end_and_join(&self.started, &mut self.watchers).await;
    }
}

/// Ends the actors in the reverse of their start order and waits (bounded) until every one has
/// finished: each watcher returns only once its actor's task is gone.
async fn end_and_join(
    actors: &[(&'static str, AbortHandle)],
    watchers: &mut JoinSet<&'static str>,
) {
    for (name, actor) in actors.iter().rev() {
        tracing::debug!(actor = name, "ending");
        actor.abort();
    }
    let joined = tokio::time::timeout(JOIN_TIMEOUT, async {
        while watchers.join_next().await.is_some() {}
    })
    .await;
    if joined.is_err() {
        let alive: Vec<&str> = actors
            .iter()
            .filter(|(_, a)| !a.is_finished())
            .map(|(name, _)| *name)
            .collect();
        tracing::error!(?alive, "actors did not end within {JOIN_TIMEOUT:?}");
        watchers.abort_all();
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

/// When missing samples stop the robot: the blind-travel bound at the robot's fastest
/// configured speed (the missions' or the joystick's).
pub fn stale_bounds(config: &BedsideSettings) -> bedside_runtime::actors::watchdog::StaleBounds {
    let fastest = config
        .controller
        .max_speed_mm_s
        .max(config.joystick.max_speed_mm_s);
    config
        .watchdog
        .stale_bounds(config.sampler.period(), fastest)
}

/// The stops held before this start, and where to keep them: the stops file beside the
/// database (made at its full size now, so that it can be written on a full disk), or nowhere
/// for a queue kept in memory. A database from before the stops file kept them in its `safety`
/// table: they move to the file, and the rows are cleared.
fn open_stops(
    config: &BedsideSettings,
    store: &mut MissionStore,
    stored: &Stored,
) -> Result<(DurableStops, Option<Box<dyn StopStore>>), StartError> {
    let legacy = legacy_stops(&stored.held);
    let Some(database) = &config.missions.database else {
        return Ok((legacy, None));
    };
    let path = stop_file::beside(database);
    let (mut file, held) = StopFile::open(&path).map_err(StartError::StopFile)?;
    let stops = match held {
        Some(held) if stored.held.is_empty() => held,
        _ => {
            // First meeting: what the database's rows held is what holds.
            file.save(&legacy).map_err(StartError::StopFile)?;
            legacy
        }
    };
    if !stored.held.is_empty()
        && let Err(e) = clear_legacy(store)
    {
        tracing::warn!(error = %e, "the database's old safety rows could not be cleared");
    }
    Ok((stops, Some(Box::new(file))))
}

/// Clears the `safety` rows an older database kept (now in the stops file).
fn clear_legacy(store: &mut MissionStore) -> Result<(), StoreError> {
    store.release(&[
        Hold::EmergencyStop,
        Hold::Fault,
        Hold::OperatorPause,
        Hold::FailurePause,
    ])
}

/// How home re-localisation is done, from `[home]` and `[ranging]`.
fn relocaliser_config(config: &BedsideSettings) -> RelocaliserConfig {
    let home = &config.home;
    RelocaliserConfig {
        home: start_pose(config),
        walls: home.walls(),
        sensors: config.ranging.sensors.iter().map(|s| s.mount()).collect(),
        views_rad: home.views_deg.iter().map(|d| d.to_radians()).collect(),
        readings: home.readings,
        outlier_mm: home.outlier_mm,
        bounds: home.bounds(),
        read_timeout: config.ranging.read_timeout(),
        settle: Duration::from_millis(home.settle_ms),
        max_range_mm: config.ranging.max_range_mm,
        unavailable: crate::backends::home_fix_unavailable(config),
    }
}
