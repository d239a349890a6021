//! The mission queue actor: runs missions one at a time, keeps every change on disk.
//!
//! The actor owns the [`MissionBook`] (what is queued and in which order) and the
//! [`MissionStore`]; every change goes to the store first and then to the book, and a submit is
//! answered only once its mission is written. A failed step — a bumper, a fault — fails the
//! mission and *pauses* the queue: the remaining missions stay queued until someone resumes it,
//! since a robot that just hit something should not carry on by itself.
//!
//! **After a restart.** On a database on which a mission has ever started, the robot may be
//! anywhere (the odometer starts at `home` in a new process). A mission that was active is marked
//! interrupted, the queued ones keep their order, and the queue stays paused — motion is refused —
//! until the pose is confirmed ([`MissionHandle::confirm_pose`]) or re-localised.
//!
//! **Lost, or in manual control.** The queue watches the runtime's [`Mode`]: while the robot is
//! lost or the joystick has control it holds its missions — an active one goes back to the head
//! of the queue, none starts — and it resumes by itself when the mode is autonomous again (a
//! re-localisation succeeded, or the joystick gave control back). A home mission whose
//! re-localisation fails fails, and the robot is lost.

use crate::book::{MissionBook, MissionRecord};
use crate::events::{MissionEvent, QueueState};
use crate::handle::{MissionHandle, Request};
use crate::mission::{Confirmation, Mission, MissionError, MissionId, MissionState, Priority};
use crate::policy::{HomePolicy, SinceHome};
use crate::routes::{RouteMap, RouteSettings};
use crate::runner::{RunFailure, RunOutcome, StepRunner};
use crate::settings::ConfirmBy;
use crate::store::{AsyncStore, MissionStore};
use bedside_runtime::actors::motion::MotionHandle;
use bedside_runtime::actors::navigator::Navigator;
use bedside_runtime::actors::odometer::{OdometerHandle, PoseEstimate};
use bedside_runtime::actors::relocaliser::RelocaliserHandle;
use bedside_runtime::arrival::Tolerance;
use bedside_runtime::geometry::Geometry;
use bedside_runtime::mode::Mode;
use bedside_runtime::pose::{Pose, wrap_angle};
use bedside_runtime::settings::{Places, RoomBounds};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;

/// The pause reason after a restart, as the API and the README give it.
pub const POSITION_UNKNOWN: &str =
    "position unknown after restart: confirm the pose (POST /pose/confirm) or re-localise";

/// What the queue needs to turn missions into motion.
#[derive(Debug, Clone)]
pub struct QueueConfig {
    pub geometry: Geometry,
    /// When a drive counts as arrived (else a correction move follows).
    pub tolerance: Tolerance,
    pub places: Places,
    /// What every go-to target and pose confirmation is checked against.
    pub bounds: RoomBounds,
    pub routes: RouteSettings,
    pub confirm_by: ConfirmBy,
    pub load_dwell: Duration,
    pub home_policy: HomePolicy,
}

/// What the queue found in its store at start.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Restored {
    /// Missions read back (all states).
    pub missions: usize,
    /// Missions that were active and are now marked interrupted.
    pub interrupted: Vec<MissionId>,
    /// The queue is paused until the pose is confirmed.
    pub position_unknown: bool,
}

impl Restored {
    /// A fresh database: nothing was stored and the robot never moved on it.
    pub fn is_fresh(&self) -> bool {
        self.missions == 0 && !self.position_unknown
    }
}

type RunFuture = Pin<Box<dyn Future<Output = Result<RunOutcome, RunFailure>> + Send>>;

/// The mission being run: its future, the step it has reached, what it waits for.
struct Active {
    id: MissionId,
    run: RunFuture,
    progress: watch::Receiver<MissionState>,
    waiting: watch::Receiver<Option<Confirmation>>,
    confirmations: mpsc::Sender<Confirmation>,
}

/// What woke the actor about its active mission.
enum Wake {
    Finished(Result<RunOutcome, RunFailure>),
    /// The mission reached another step (written to the store, so an interrupted one says where).
    Stepped,
}

/// Why the queue is paused; only a restart's pause needs the pose confirmed to lift.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PauseCause {
    Requested,
    Failure,
    PositionUnknown,
    /// The robot is lost or in manual control: lifted when the mode is autonomous again.
    Mode,
}

/// What the queue hears from the rest of the runtime besides motion and odometry.
#[derive(Debug, Clone)]
pub struct QueueParts {
    /// The runtime's mode: missions are held while it is lost or manual.
    pub mode: watch::Receiver<Mode>,
    /// Re-localises at the end of a home mission; `None`: a home mission only goes home.
    pub relocaliser: Option<RelocaliserHandle>,
}

struct QueueActor {
    config: QueueConfig,
    links: QueueParts,
    routes: Arc<RouteMap>,
    motion: MotionHandle,
    odometer: OdometerHandle,
    events: broadcast::Sender<MissionEvent>,
    state: watch::Sender<QueueState>,
    pause_cause: Option<PauseCause>,
    idle: watch::Sender<bool>,
    book: MissionBook,
    store: AsyncStore,
    next_id: u64,
    since_home: SinceHome,
}

/// Loads the store and starts the queue actor.
pub fn spawn_mission_queue(
    config: QueueConfig,
    store: MissionStore,
    motion: MotionHandle,
    odometer: OdometerHandle,
    links: QueueParts,
) -> Result<(MissionHandle, JoinHandle<()>), MissionError> {
    let mut store = store;
    let stored = store.load()?;
    let (book, interrupted) = MissionBook::restore(stored.records);
    for record in &interrupted {
        store.update(record)?;
    }
    let restored = Restored {
        missions: book.records().len(),
        interrupted: interrupted.iter().map(|r| r.id).collect(),
        position_unknown: stored.has_moved,
    };
    let (request_tx, mut requests) = mpsc::channel(16);
    let (events, _) = broadcast::channel(256);
    let initial = if restored.position_unknown {
        tracing::warn!("{POSITION_UNKNOWN}");
        QueueState::Paused {
            reason: POSITION_UNKNOWN.into(),
        }
    } else {
        QueueState::Running
    };
    let (state_tx, state_rx) = watch::channel(initial);
    let (idle_tx, idle_rx) = watch::channel(true);
    let routes = Arc::new(RouteMap::new(&config.places, &config.routes));
    let since_home = SinceHome {
        missions: 0,
        odometry_at_home_mm: odometer.estimate().distance_since_fix_mm,
    };
    let mut mode = links.mode.clone();
    let mut actor = QueueActor {
        config,
        links,
        routes,
        motion,
        odometer,
        events: events.clone(),
        state: state_tx,
        pause_cause: restored
            .position_unknown
            .then_some(PauseCause::PositionUnknown),
        idle: idle_tx,
        book,
        store: AsyncStore::new(store),
        next_id: stored.next_id,
        since_home,
    };
    let task = tokio::spawn(async move {
        let mut active: Option<Active> = None;
        loop {
            if active.is_none() {
                active = actor.start_next().await;
            }
            actor.idle.send_if_modified(|idle| {
                let now = active.is_none();
                std::mem::replace(idle, now) != now
            });
            let wake = async {
                match active.as_mut() {
                    Some(a) => tokio::select! {
                        biased;
                        result = a.run.as_mut() => Wake::Finished(result),
                        Ok(()) = a.progress.changed() => Wake::Stepped,
                    },
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                wake = wake => match wake {
                    Wake::Finished(result) => {
                        if let Some(a) = active.take() {
                            actor.finish(a.id, result).await;
                        }
                    }
                    Wake::Stepped => {
                        if let Some(a) = &active {
                            let (id, progress) = (a.id, a.progress.borrow().clone());
                            actor.commit(id, |r| r.set_state(progress)).await;
                        }
                    }
                },
                request = requests.recv() => match request {
                    Some(request) => actor.on_request(request, &mut active).await,
                    None => break,
                },
                changed = mode.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = mode.borrow_and_update().clone();
                    actor.on_mode(now, &mut active).await;
                }
            }
        }
        if active.is_some() {
            let _ = actor.motion.halt().await;
        }
    });
    Ok((
        MissionHandle {
            requests: request_tx,
            events,
            state: state_rx,
            idle: idle_rx,
            restored: Arc::new(restored),
        },
        task,
    ))
}

impl QueueActor {
    async fn on_request(&mut self, request: Request, active: &mut Option<Active>) {
        match request {
            Request::Submit(mission, priority, reply) => {
                let _ = reply.send(self.submit(mission, priority, None).await);
            }
            Request::List(reply) => {
                let _ = reply.send(self.book.records().to_vec());
            }
            Request::Get(id, reply) => {
                let _ = reply.send(self.book.get(id).cloned().ok_or(MissionError::NotFound(id)));
            }
            Request::Cancel(id, reply) if active.as_ref().is_some_and(|a| a.id == id) => {
                // Dropping the running future abandons the plan; halt stops the motors now
                // rather than at the next sample.
                *active = None;
                let _ = self.motion.halt().await;
                self.record_end(id, None);
                self.commit(id, |r| r.set_state(MissionState::Cancelled))
                    .await;
                let _ = reply.send(self.book.get(id).cloned().ok_or(MissionError::NotFound(id)));
            }
            Request::Cancel(id, reply) => {
                let answer = match self.book.get(id).map(|r| r.state.clone()) {
                    None => Err(MissionError::NotFound(id)),
                    Some(state) if state.is_finished() => Err(MissionError::AlreadyFinished(id)),
                    Some(_) => {
                        self.commit(id, |r| r.set_state(MissionState::Cancelled))
                            .await;
                        self.book.get(id).cloned().ok_or(MissionError::NotFound(id))
                    }
                };
                let _ = reply.send(answer);
            }
            Request::Confirm(id, what, reply) => {
                let target = active
                    .as_ref()
                    .filter(|a| a.id == id)
                    .map(|a| (*a.waiting.borrow(), a.confirmations.clone()));
                let _ = reply.send(self.confirm(target, id, what).await);
            }
            Request::Pause(reason, reply) => {
                self.pause(PauseCause::Requested, reason);
                let _ = reply.send(Ok(()));
            }
            Request::Resume(reply) => {
                let mode = self.links.mode.borrow().clone();
                let answer = if self.pause_cause == Some(PauseCause::PositionUnknown) {
                    Err(MissionError::PositionUnknown(POSITION_UNKNOWN.into()))
                } else if mode.holds_missions() {
                    Err(MissionError::PositionUnknown(held_by(&mode)))
                } else {
                    self.resume();
                    Ok(())
                };
                let _ = reply.send(answer);
            }
            Request::ConfirmPose(pose, reply) => {
                let busy = active.as_ref().map(|a| a.id);
                let answer = if let Some(busy) = busy {
                    Err(MissionError::PositionUnknown(format!(
                        "mission {busy} is active: the pose can be confirmed only at rest"
                    )))
                } else {
                    self.confirm_pose(pose).await
                };
                let _ = reply.send(answer);
            }
            Request::ClearFinished(reply) => {
                let mut cleared = self.book.clone();
                let ids = cleared.clear_finished();
                let doomed = ids.clone();
                let answer = match self.store.run(move |s| s.delete(&doomed)).await {
                    Ok(()) => {
                        self.book = cleared;
                        Ok(ids)
                    }
                    Err(e) => Err(MissionError::Storage(e)),
                };
                let _ = reply.send(answer);
            }
        }
    }

    /// Checks, numbers and stores a mission, then queues it.
    async fn submit(
        &mut self,
        mission: Mission,
        priority: Priority,
        inserted_by_policy: Option<String>,
    ) -> Result<MissionRecord, MissionError> {
        mission.check(&self.config.places, &self.config.bounds)?;
        self.routes.check(&mission, &self.config.places)?;
        let mut record = MissionRecord::new(MissionId(self.next_id), mission, priority);
        record.inserted_by_policy = inserted_by_policy;
        let stored = record.clone();
        self.store.run(move |s| s.insert(&stored)).await?;
        self.next_id += 1;
        self.book.push(record.clone());
        let _ = self.events.send(MissionEvent::Queued {
            id: record.id,
            mission: record.mission.clone(),
        });
        Ok(record)
    }

    /// `target`: what the active mission waits for and where to send the confirmation, when the
    /// active mission is `id`.
    async fn confirm(
        &mut self,
        target: Option<(Option<Confirmation>, mpsc::Sender<Confirmation>)>,
        id: MissionId,
        what: Option<Confirmation>,
    ) -> Result<Confirmation, MissionError> {
        let Some(record) = self.book.get(id) else {
            return Err(MissionError::NotFound(id));
        };
        let not_waiting = |what| MissionError::NotWaiting { id, what };
        let asked = what.unwrap_or(Confirmation::Load);
        if record.state.is_finished() {
            return Err(MissionError::AlreadyFinished(id));
        }
        let Some((waiting, confirmations)) = target else {
            return Err(not_waiting(asked));
        };
        match waiting {
            Some(w) if what.is_none_or(|asked| asked == w) => {
                let _ = confirmations.send(w).await;
                Ok(w)
            }
            _ => Err(not_waiting(asked)),
        }
    }

    async fn confirm_pose(&mut self, pose: Option<Pose>) -> Result<Pose, MissionError> {
        if let Some(pose) = &pose {
            self.config
                .bounds
                .check_position(pose)
                .map_err(|reason| MissionError::bad_pose("", reason))?;
        }
        let pose = pose.unwrap_or_else(|| self.odometer.pose());
        let mut estimate = self.odometer.subscribe();
        estimate.borrow_and_update();
        self.odometer
            .fix(pose)
            .await
            .map_err(|_| MissionError::Stopped)?;
        // The next plan must start from the fix: wait until the odometer publishes it (at rest,
        // the samples after it add nothing).
        let fixed = |e: &PoseEstimate| {
            e.distance_since_fix_mm == 0.0
                && (e.pose.x_mm - pose.x_mm).abs() < 1e-6
                && (e.pose.y_mm - pose.y_mm).abs() < 1e-6
                && wrap_angle(e.pose.heading_rad - pose.heading_rad).abs() < 1e-9
        };
        let applied =
            tokio::time::timeout(Duration::from_secs(1), estimate.wait_for(|e| fixed(e))).await;
        if !matches!(applied, Ok(Ok(_))) {
            return Err(MissionError::Stopped);
        }
        self.since_home.odometry_at_home_mm = 0.0;
        tracing::info!(%pose, "pose confirmed");
        let _ = self.events.send(MissionEvent::PoseConfirmed { pose });
        if self.pause_cause == Some(PauseCause::PositionUnknown) {
            self.resume();
        }
        Ok(pose)
    }

    fn pause(&mut self, cause: PauseCause, reason: String) {
        let shown = bedside_runtime::text::Escaped(&reason);
        tracing::warn!(reason = %shown, "mission queue paused");
        // A restart's pause is only lifted by a pose confirmation, whatever else happens.
        if self.pause_cause != Some(PauseCause::PositionUnknown) {
            self.pause_cause = Some(cause);
        }
        self.state.send_replace(QueueState::Paused {
            reason: reason.clone(),
        });
        let _ = self.events.send(MissionEvent::Paused { reason });
    }

    fn resume(&mut self) {
        self.pause_cause = None;
        if self.state.send_replace(QueueState::Running) != QueueState::Running {
            let _ = self.events.send(MissionEvent::Resumed);
        }
    }

    /// Holds the missions while the mode does, and lets them go when it no longer does.
    async fn on_mode(&mut self, mode: Mode, active: &mut Option<Active>) {
        if mode.holds_missions() {
            if let Some(a) = active.take() {
                // Dropping the run abandons its plan; the mission goes back to the head of the
                // queue, to run again from its first step.
                let id = a.id;
                drop(a);
                let _ = self.motion.halt().await;
                tracing::info!(%id, "active mission held: queued again");
                self.commit(id, |r| r.set_state(MissionState::Queued)).await;
            }
            if self.pause_cause != Some(PauseCause::Mode) {
                self.pause(PauseCause::Mode, held_by(&mode));
            }
        } else if mode == Mode::Autonomous && self.pause_cause == Some(PauseCause::Mode) {
            self.resume();
        }
    }

    async fn start_next(&mut self) -> Option<Active> {
        if *self.state.borrow() != QueueState::Running
            || !self.links.mode.borrow().allows_missions()
        {
            return None;
        }
        let mut id = self.book.next_queued()?;
        let next_is_home = self
            .book
            .get(id)
            .is_some_and(|r| r.mission == Mission::Home);
        let driven = self.odometer.estimate().distance_since_fix_mm;
        if !next_is_home && let Some(reason) = self.config.home_policy.due(&self.since_home, driven)
        {
            tracing::info!(%reason, "inserting a home mission");
            match self
                .submit(Mission::Home, Priority::Urgent, Some(reason))
                .await
            {
                Ok(record) => id = record.id,
                Err(e) => tracing::error!(error = %e, "cannot insert a home mission"),
            }
        }
        let record = self.book.get(id)?.clone();
        let steps = match record.mission.steps(&self.config.places) {
            Ok(steps) => steps,
            Err(e) => {
                self.finish(id, Err(RunFailure::Failed(e.to_string())))
                    .await;
                return None;
            }
        };
        tracing::info!(%id, mission = %record.mission, "mission start");
        let first = MissionState::Active {
            step: 0,
            description: steps
                .first()
                .map(crate::mission::MissionStep::describe)
                .unwrap_or_default(),
        };
        // On disk as active before anything moves: a crash from here on leaves it interrupted.
        self.commit(id, |r| r.set_state(first.clone())).await;
        let (progress_tx, progress) = watch::channel(first);
        let (waiting_tx, waiting) = watch::channel(None);
        let (confirm_tx, confirmations) = mpsc::channel(1);
        let runner = StepRunner {
            id,
            navigator: Navigator {
                geometry: self.config.geometry,
                motion: self.motion.clone(),
                odometer: self.odometer.clone(),
                tolerance: self.config.tolerance,
            },
            routes: self.routes.clone(),
            confirm_by: self.config.confirm_by,
            load_dwell: self.config.load_dwell,
            relocaliser: self.links.relocaliser.clone(),
            events: self.events.clone(),
            progress: progress_tx,
            waiting: waiting_tx,
            confirmations,
        };
        Some(Active {
            id,
            run: Box::pin(runner.run(steps)),
            progress,
            waiting,
            confirmations: confirm_tx,
        })
    }

    async fn finish(&mut self, id: MissionId, result: Result<RunOutcome, RunFailure>) {
        let is_home = self
            .book
            .get(id)
            .is_some_and(|r| r.mission == Mission::Home);
        let state = match result {
            Ok(outcome) => {
                self.record_end(id, outcome.commanded);
                if let Some(record) = self.book.get_mut(id) {
                    record.off_target = outcome.off_target;
                }
                if is_home {
                    self.since_home = SinceHome {
                        missions: 0,
                        odometry_at_home_mm: self.odometer.estimate().distance_since_fix_mm,
                    };
                } else {
                    self.since_home.missions += 1;
                }
                MissionState::Done
            }
            Err(RunFailure::Lost(reason)) => {
                self.record_end(id, None);
                self.since_home.missions += 1;
                self.pause(
                    PauseCause::Mode,
                    format!(
                        "mission {id}: lost ({reason}): steer the robot home and say it is at home"
                    ),
                );
                MissionState::Failed {
                    reason: format!("lost: {reason}"),
                }
            }
            Err(RunFailure::Halted { during }) => {
                self.record_end(id, None);
                MissionState::Interrupted { during }
            }
            Err(RunFailure::Failed(reason)) => {
                self.record_end(id, None);
                self.since_home.missions += 1;
                self.pause(
                    PauseCause::Failure,
                    format!("mission {id} failed: {reason}"),
                );
                MissionState::Failed { reason }
            }
        };
        self.commit(id, |r| r.set_state(state)).await;
    }

    /// Notes the commanded and odometry poses at a mission's end (written with its state).
    fn record_end(&mut self, id: MissionId, commanded: Option<Pose>) {
        let odometry = self.odometer.pose();
        if let Some(record) = self.book.get_mut(id) {
            record.commanded = commanded.or(record.commanded);
            record.odometry = Some(odometry);
        }
    }

    /// Applies a change to a mission: to the store first, then the book. A store that fails
    /// here cannot refuse what already happened (the robot did stop, the mission did finish), so
    /// the change is kept in memory and the queue is paused with the error.
    async fn commit(&mut self, id: MissionId, change: impl FnOnce(&mut MissionRecord)) {
        let Some(record) = self.book.get_mut(id) else {
            return;
        };
        change(record);
        let record = record.clone();
        let stored = record.clone();
        if let Err(e) = self.store.run(move |s| s.update(&stored)).await {
            tracing::error!(error = %e, "mission store write failed");
            self.pause(
                PauseCause::Failure,
                format!("the mission store failed: {e}"),
            );
        }
        if record.state.is_finished() {
            tracing::info!(%id, state = ?record.state, "mission finished");
            let _ = self.events.send(MissionEvent::Finished(record));
        }
    }
}

/// Why the mode holds the missions, as the pause reason.
fn held_by(mode: &Mode) -> String {
    match mode {
        Mode::Lost { reason } => format!(
            "the robot is lost ({reason}): steer it home with the joystick and say it is at home"
        ),
        Mode::Manual { .. } => "the joystick has control".to_string(),
        other => format!("mode {other:?}"),
    }
}
