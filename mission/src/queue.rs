//! The mission queue actor: runs missions one at a time, keeps every change on disk.
//!
//! The actor owns the [`MissionBook`] (what is queued and in which order) and the
//! [`MissionStore`]; every change goes to the store first and then to the book, and a submit is
//! answered only once its mission is written. A failed step — a bumper, a fault — fails the
//! mission and *pauses* the queue: the remaining missions stay queued until someone resumes it,
//! since a robot that just hit something should not carry on by itself.
//!
//! **Several pauses at once.** The queue runs only while no [`PauseCause`] holds: a failure's
//! and an operator's pause (lifted by a resume), the restart's "position unknown" (lifted by a
//! pose confirmation or a successful home fix), and the mode's (the robot lost or in manual
//! control). Each is lifted only its own way, and the status lists all that hold.
//!
//! **Durable safety state.** The failure's and the operator's pause are written to the store
//! before they are answered, and so is the watchdog's latch as it changes (an emergency stop with
//! its reason, any other fault with its text). After a restart the queue starts paused with the
//! stored reasons, and the supervisor latches the stored fault in the watchdog before anything
//! can move ([`crate::safety::restored_fault`]): the README's "paused until resumed" holds across
//! a crash.
//!
//! **After a restart.** On a database on which a mission has ever started, the robot may be
//! anywhere (the odometer starts at `home` in a new process). A mission that was active is marked
//! interrupted (finished when the runtime was last known alive: see [`HEARTBEAT`]), the queued
//! ones keep their order, and the queue stays paused — motion is refused — until the pose is
//! confirmed ([`MissionHandle::confirm_pose`]) or re-localised at home.
//!
//! **Lost, or in manual control.** The queue watches the runtime's [`Mode`]: while the robot is
//! lost or the joystick has control it holds its missions — an active one goes back to the head
//! of the queue, none starts — and it resumes by itself when the mode is autonomous again (a
//! re-localisation succeeded, or the joystick gave control back). A home mission whose
//! re-localisation fails fails, and the robot is lost.

use crate::book::{MissionBook, MissionRecord, now_ms};
use crate::drive::Drive;
use crate::events::{MissionEvent, Pause, PauseCause, Position, PositionState, QueueState};
use crate::handle::{MissionHandle, NewMission, Request, Submitted};
use crate::mission::{Confirmation, Mission, MissionError, MissionId, MissionState, Priority};
use crate::policy::{HomePolicy, SinceHome};
use crate::routes::{RouteMap, RouteSettings};
use crate::runner::{RunFailure, RunOutcome, StepRunner};
use crate::safety::stored_latch;
use crate::settings::ConfirmBy;
use crate::store::{AsyncStore, Held, Hold, MissionStore, Stored};
use bedside_runtime::actors::Safety;
use bedside_runtime::actors::odometer::{OdometerHandle, PoseEstimate};
use bedside_runtime::actors::relocaliser::{FixEvent, RelocaliserHandle};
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
pub const POSITION_UNKNOWN: &str = "position unknown after restart: confirm the pose (POST /pose/confirm) or re-localise at home (POST /home/arrived)";

/// How often the store hears that the runtime is alive while a mission runs. A crash
/// interrupts the active mission at most this long after the time its record gives; an fsync
/// every few seconds costs nothing next to a mission's own writes.
pub const HEARTBEAT: Duration = Duration::from_secs(5);

/// What the queue needs to turn missions into motion.
#[derive(Debug, Clone)]
pub struct QueueConfig {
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
    /// The safety state kept from before the restart: a latched fault, pauses.
    pub held: Vec<Held>,
}

impl Restored {
    /// A fresh database: nothing was stored and the robot never moved on it.
    pub fn is_fresh(&self) -> bool {
        self.missions == 0 && !self.position_unknown && self.held.is_empty()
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

/// Every reason the queue is paused; it runs only when none holds.
#[derive(Debug, Clone, Default, PartialEq)]
struct Pauses {
    failure: Option<String>,
    operator: Option<String>,
    position_unknown: bool,
    mode: Option<String>,
}

impl Pauses {
    /// The pauses that hold, most pressing first (the order of [`PauseCause`]).
    fn list(&self) -> Vec<Pause> {
        let pause =
            |cause, reason: &Option<String>| reason.clone().map(|reason| Pause { cause, reason });
        [
            pause(PauseCause::Failure, &self.failure),
            pause(PauseCause::Operator, &self.operator),
            pause(
                PauseCause::PositionUnknown,
                &self.position_unknown.then(|| POSITION_UNKNOWN.to_string()),
            ),
            pause(PauseCause::Mode, &self.mode),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// The queue's state: running, or paused with every reason, most pressing first.
    fn state(&self) -> QueueState {
        let list = self.list();
        if list.is_empty() {
            QueueState::Running
        } else {
            QueueState::Paused {
                reason: list
                    .iter()
                    .map(|p| p.reason.as_str())
                    .collect::<Vec<_>>()
                    .join("; "),
            }
        }
    }
}

/// What the queue hears from the rest of the runtime besides motion and odometry.
pub struct QueueParts {
    /// The runtime's mode: missions are held while it is lost or manual.
    pub mode: watch::Receiver<Mode>,
    /// Re-localises at the end of a home mission; `None`: a home mission only goes home.
    pub relocaliser: Option<RelocaliserHandle>,
    /// Every re-localisation's outcome (a home mission's, or one asked for with "at home"): a
    /// success lifts the restart's pause and fixes the position.
    pub fixes: broadcast::Receiver<FixEvent>,
    /// The watchdog's latched state, kept in the store as it changes.
    pub safety: watch::Receiver<Safety>,
}

/// The queue's watched state, as the handle reads it.
struct Published {
    state: watch::Sender<QueueState>,
    pauses: watch::Sender<Vec<Pause>>,
    position: watch::Sender<Position>,
    stored_fault: watch::Sender<Option<String>>,
    idle: watch::Sender<bool>,
}

struct QueueActor {
    config: QueueConfig,
    mode: watch::Receiver<Mode>,
    relocaliser: Option<RelocaliserHandle>,
    routes: Arc<RouteMap>,
    drive: Arc<dyn Drive>,
    odometer: OdometerHandle,
    events: broadcast::Sender<MissionEvent>,
    published: Published,
    pauses: Pauses,
    /// The latch as the store holds it.
    stored_latch: Option<(Hold, String)>,
    book: MissionBook,
    store: AsyncStore,
    next_id: u64,
    since_home: SinceHome,
}

/// Starts the queue actor on `store`, which held `stored` when it was loaded.
pub fn spawn_mission_queue(
    config: QueueConfig,
    store: MissionStore,
    stored: Stored,
    drive: Arc<dyn Drive>,
    odometer: OdometerHandle,
    parts: QueueParts,
) -> Result<(MissionHandle, JoinHandle<()>), MissionError> {
    let mut store = store;
    let (book, interrupted) = MissionBook::restore(stored.records, stored.last_alive_ms);
    for record in &interrupted {
        store.update(record)?;
    }
    let restored = Restored {
        missions: book.records().len(),
        interrupted: interrupted.iter().map(|r| r.id).collect(),
        position_unknown: stored.has_moved,
        held: stored.held.clone(),
    };
    let reason_of = |hold| {
        stored
            .held
            .iter()
            .find(|h| h.hold == hold)
            .map(|h| h.reason.clone())
    };
    let pauses = Pauses {
        failure: reason_of(Hold::FailurePause),
        operator: reason_of(Hold::OperatorPause),
        position_unknown: restored.position_unknown,
        mode: None,
    };
    let stored_latch = stored
        .held
        .iter()
        .find(|h| h.hold.is_latch())
        .map(|h| (h.hold, h.reason.clone()));
    if let QueueState::Paused { reason } = pauses.state() {
        tracing::warn!(reason = %bedside_runtime::text::Escaped(&reason), "mission queue paused at start");
    }
    let position = if restored.position_unknown {
        Position {
            state: PositionState::Unknown,
            since_ms: now_ms(),
            by: "restart: the robot had moved on this database".into(),
        }
    } else {
        Position {
            state: PositionState::Confirmed,
            since_ms: now_ms(),
            by: "start: a fresh database starts at the start pose".into(),
        }
    };
    let (request_tx, requests) = mpsc::channel(16);
    let (events, _) = broadcast::channel(256);
    let (state_tx, state_rx) = watch::channel(pauses.state());
    let (pauses_tx, pauses_rx) = watch::channel(pauses.list());
    let (position_tx, position_rx) = watch::channel(position);
    let (stored_fault_tx, stored_fault_rx) =
        watch::channel(stored_latch.as_ref().map(|(_, text)| text.clone()));
    let (idle_tx, idle_rx) = watch::channel(true);
    let routes = Arc::new(RouteMap::new(&config.places, &config.routes));
    let since_home = SinceHome {
        missions: 0,
        odometry_at_home_mm: odometer.estimate().distance_since_fix_mm,
    };
    let QueueParts {
        mode,
        relocaliser,
        fixes,
        safety,
    } = parts;
    let actor = QueueActor {
        config,
        mode,
        relocaliser,
        routes,
        drive,
        odometer,
        events: events.clone(),
        published: Published {
            state: state_tx,
            pauses: pauses_tx,
            position: position_tx,
            stored_fault: stored_fault_tx,
            idle: idle_tx,
        },
        pauses,
        stored_latch,
        book,
        store: AsyncStore::new(store),
        next_id: stored.next_id,
        since_home,
    };
    let task = tokio::spawn(actor.run(requests, fixes, safety));
    Ok((
        MissionHandle {
            requests: request_tx,
            events,
            state: state_rx,
            idle: idle_rx,
            pauses: pauses_rx,
            position: position_rx,
            stored_fault: stored_fault_rx,
            restored: Arc::new(restored),
        },
        task,
    ))
}

impl QueueActor {
    /// The actor's loop: starts the next mission whenever it may, and serves whatever wakes it
    /// — the active mission, a request, the mode, the watchdog's latch, a fix, the heartbeat.
    async fn run(
        mut self,
        mut requests: mpsc::Receiver<Request>,
        mut fixes: broadcast::Receiver<FixEvent>,
        mut safety: watch::Receiver<Safety>,
    ) {
        let mut mode = self.mode.clone();
        let mut active: Option<Active> = None;
        let mut heartbeat = tokio::time::interval(HEARTBEAT);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // A fault latched between the watchdog's start and this one's is stored now.
        let latched = safety.borrow_and_update().clone();
        self.on_safety(&latched).await;
        let mut fixes_open = true;
        loop {
            if active.is_none() {
                active = self.start_next().await;
            }
            self.published.idle.send_if_modified(|idle| {
                let now = active.is_none();
                std::mem::replace(idle, now) != now
            });
            let running = active.is_some();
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
                            self.finish(a.id, result).await;
                        }
                    }
                    Wake::Stepped => {
                        if let Some(a) = &active {
                            let (id, progress) = (a.id, a.progress.borrow().clone());
                            self.commit(id, |r| r.set_state(progress)).await;
                        }
                    }
                },
                request = requests.recv() => match request {
                    Some(request) => self.on_request(request, &mut active).await,
                    None => break,
                },
                changed = mode.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = mode.borrow_and_update().clone();
                    self.on_mode(now, &mut active).await;
                }
                changed = safety.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = safety.borrow_and_update().clone();
                    self.on_safety(&now).await;
                }
                fix = fixes.recv(), if fixes_open => match fix {
                    Ok(fix) => self.on_fix(fix),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(missed = n, "fix events lagged");
                    }
                    Err(broadcast::error::RecvError::Closed) => fixes_open = false,
                },
                _ = heartbeat.tick(), if running => {
                    if let Err(e) = self.store.run(MissionStore::heartbeat).await {
                        tracing::warn!(error = %e, "heartbeat not stored");
                    }
                }
            }
        }
        if active.is_some() {
            let _ = self.drive.halt().await;
        }
    }

    async fn on_request(&mut self, request: Request, active: &mut Option<Active>) {
        match request {
            Request::Submit(new, reply) => {
                let _ = reply.send(self.submit_new(new).await);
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
                let _ = self.drive.halt().await;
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
                let _ = reply.send(self.hold(Hold::OperatorPause, reason).await);
            }
            Request::Resume(reply) => {
                let _ = reply.send(self.resume().await);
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

    /// A submission: the stored mission if its key was seen before, else a new one.
    async fn submit_new(&mut self, new: NewMission) -> Result<Submitted, MissionError> {
        let NewMission {
            mission,
            priority,
            idempotency_key,
        } = new;
        if let Some(key) = &idempotency_key
            && let Some(first) = self
                .book
                .records()
                .iter()
                .find(|r| r.idempotency_key.as_ref() == Some(key))
        {
            let same = first.mission == mission && first.priority == priority;
            return Ok(if same {
                Submitted::Replayed(first.clone())
            } else {
                Submitted::KeyReused(first.clone())
            });
        }
        self.submit(mission, priority, None, idempotency_key)
            .await
            .map(Submitted::New)
    }

    /// Checks, numbers and stores a mission, then queues it.
    async fn submit(
        &mut self,
        mission: Mission,
        priority: Priority,
        inserted_by_policy: Option<String>,
        idempotency_key: Option<String>,
    ) -> Result<MissionRecord, MissionError> {
        mission.check(&self.config.places, &self.config.bounds)?;
        self.routes.check(&mission, &self.config.places)?;
        let mut record = MissionRecord::new(MissionId(self.next_id), mission, priority);
        record.inserted_by_policy = inserted_by_policy;
        record.idempotency_key = idempotency_key;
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
        self.set_position(PositionState::Confirmed, format!("confirmed as {pose}"));
        self.lift(|p| p.position_unknown = false);
        Ok(pose)
    }

    /// A re-localisation's outcome: a fix lifts the restart's pause (and only that one).
    fn on_fix(&mut self, fix: FixEvent) {
        match fix {
            FixEvent::Started => {}
            FixEvent::Succeeded(report) => {
                self.since_home.odometry_at_home_mm = 0.0;
                self.set_position(
                    PositionState::Fixed,
                    format!("home re-localisation: {}", report.after),
                );
                self.lift(|p| p.position_unknown = false);
            }
            FixEvent::Failed { reason } => {
                self.set_position(
                    PositionState::Unknown,
                    format!("home re-localisation failed: {reason}"),
                );
            }
        }
    }

    fn set_position(&mut self, state: PositionState, by: String) {
        self.published.position.send_replace(Position {
            state,
            since_ms: now_ms(),
            by,
        });
    }

    /// Stores the latch as the watchdog now has it, if it differs from what the store holds.
    async fn on_safety(&mut self, safety: &Safety) {
        let wanted = safety.fault().map(stored_latch);
        if wanted == self.stored_latch {
            return;
        }
        let write = wanted.clone();
        let written = self
            .store
            .run(move |s| match write {
                Some((hold, reason)) => s.hold(&Held {
                    hold,
                    reason,
                    since_ms: now_ms(),
                }),
                None => s.release(&[Hold::EmergencyStop, Hold::Fault]),
            })
            .await;
        match written {
            Ok(()) => {
                self.published
                    .stored_fault
                    .send_replace(wanted.as_ref().map(|(_, text)| text.clone()));
                self.stored_latch = wanted;
            }
            Err(e) => {
                tracing::error!(error = %e, "the latched fault could not be stored");
                self.pause_for_failure(format!("the mission store failed: {e}"))
                    .await;
            }
        }
    }

    /// Pauses for `hold` (an operator's or a failure's pause): on disk first, so the pause
    /// holds across a restart. A store that fails still pauses (the safe side) and says so.
    async fn hold(&mut self, hold: Hold, reason: String) -> Result<(), MissionError> {
        let held = Held {
            hold,
            reason: reason.clone(),
            since_ms: now_ms(),
        };
        let written = self.store.run(move |s| s.hold(&held)).await;
        let cause = if hold == Hold::FailurePause {
            PauseCause::Failure
        } else {
            PauseCause::Operator
        };
        self.add_pause(cause, reason);
        written.map_err(MissionError::Storage)
    }

    async fn pause_for_failure(&mut self, reason: String) {
        if let Err(e) = self.hold(Hold::FailurePause, reason).await {
            tracing::error!(error = %e, "the failure's pause could not be stored");
        }
    }

    fn add_pause(&mut self, cause: PauseCause, reason: String) {
        tracing::warn!(reason = %bedside_runtime::text::Escaped(&reason), ?cause, "mission queue paused");
        let mut pauses = self.pauses.clone();
        match cause {
            PauseCause::Failure => pauses.failure = Some(reason.clone()),
            PauseCause::Operator => pauses.operator = Some(reason.clone()),
            PauseCause::PositionUnknown => pauses.position_unknown = true,
            PauseCause::Mode => pauses.mode = Some(reason.clone()),
        }
        self.pauses = pauses;
        self.publish();
        let _ = self.events.send(MissionEvent::Paused { reason });
    }

    /// Lifts a pause; the queue runs again if none is left.
    fn lift(&mut self, change: impl FnOnce(&mut Pauses)) {
        let was_running = self.published.state.borrow().clone() == QueueState::Running;
        change(&mut self.pauses);
        self.publish();
        let running = *self.published.state.borrow() == QueueState::Running;
        if running && !was_running {
            let _ = self.events.send(MissionEvent::Resumed);
        }
    }

    fn publish(&mut self) {
        self.published.state.send_if_modified(|state| {
            let now = self.pauses.state();
            std::mem::replace(state, now.clone()) != now
        });
        self.published.pauses.send_if_modified(|pauses| {
            let now = self.pauses.list();
            std::mem::replace(pauses, now.clone()) != now
        });
    }

    /// A resume: lifts the operator's and the failure's pause, here and in the store; refused
    /// while the position is unknown or the mode holds the missions (each has its own way out).
    async fn resume(&mut self) -> Result<(), MissionError> {
        if self.pauses.position_unknown {
            return Err(MissionError::PositionUnknown(POSITION_UNKNOWN.into()));
        }
        let mode = self.mode.borrow().clone();
        if mode.holds_missions() {
            return Err(MissionError::PositionUnknown(held_by(&mode)));
        }
        self.store
            .run(|s| s.release(&[Hold::OperatorPause, Hold::FailurePause]))
            .await?;
        self.lift(|p| {
            p.operator = None;
            p.failure = None;
        });
        Ok(())
    }

    /// Holds the missions while the mode does, and lets them go when it no longer does.
    async fn on_mode(&mut self, mode: Mode, active: &mut Option<Active>) {
        if let Some(reason) = lost_reason(&mode) {
            self.set_position(PositionState::Unknown, format!("lost: {reason}"));
        }
        if mode.holds_missions() {
            if let Some(a) = active.take() {
                // Dropping the run abandons its plan; the mission goes back to the head of the
                // queue, to run again from its first step.
                let id = a.id;
                drop(a);
                let _ = self.drive.halt().await;
                tracing::info!(%id, "active mission held: queued again");
                self.commit(id, |r| r.set_state(MissionState::Queued)).await;
            }
            if self.pauses.mode.is_none() {
                self.add_pause(PauseCause::Mode, held_by(&mode));
            }
        } else if mode == Mode::Autonomous && self.pauses.mode.is_some() {
            self.lift(|p| p.mode = None);
        }
    }

    async fn start_next(&mut self) -> Option<Active> {
        if *self.published.state.borrow() != QueueState::Running
            || !self.mode.borrow().allows_missions()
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
                .submit(Mission::Home, Priority::Urgent, Some(reason), None)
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
            drive: self.drive.clone(),
            odometer: self.odometer.clone(),
            routes: self.routes.clone(),
            confirm_by: self.config.confirm_by,
            load_dwell: self.config.load_dwell,
            relocaliser: self.relocaliser.clone(),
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
                self.add_pause(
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
                self.pause_for_failure(format!("mission {id} failed: {reason}"))
                    .await;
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
            self.pause_for_failure(format!("the mission store failed: {e}"))
                .await;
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
        Mode::Autonomous => "the missions have control".to_string(),
        Mode::Relocalising => "re-localising at home".to_string(),
        Mode::StoppedOnFault { fault, .. } => format!("stopped on a fault: {fault}"),
    }
}

/// Why the pose is not trusted in this mode, if it is not.
fn lost_reason(mode: &Mode) -> Option<String> {
    match mode {
        Mode::Lost { reason } => Some(reason.clone()),
        Mode::Manual { lost: true } => Some("taken over by the joystick while lost".into()),
        Mode::StoppedOnFault { lost, .. } => lost.clone(),
        _ => None,
    }
}
