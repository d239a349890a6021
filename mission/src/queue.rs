//! The mission queue actor: runs missions one at a time, keeps every change on disk.
//!
//! The actor owns the [`MissionBook`] (what is queued and in which order) and the
//! [`MissionStore`]; every change goes to the store first and then to the book, and a submit is
//! answered only once its mission is written.
//!
//! **Who may move is the motion authority's** ([`bedside_runtime::authority`]). The queue starts
//! a mission only while the authority lets the missions move, and drives through its permit: a
//! stop — a pause, an e-stop, a protective stop, a take-over — revokes the plan under way, and the
//! mission is *held*: queued again at the head of the queue, to go on from the step it was at,
//! re-planned from where the robot stands, once a person lets the missions move again. A failed
//! step (no route, off target) fails the mission and pauses the missions through the authority,
//! so a robot that just failed does not carry on by itself. A store that cannot write is a
//! protective stop.
//!
//! **After a restart.** On a database on which a mission has ever started, the robot may be
//! anywhere (the odometer starts at `home` in a new process): the authority starts with the pose
//! unknown and the missions waiting for a person. A mission that was active is marked
//! interrupted (finished when the runtime was last known alive: see [`HEARTBEAT`]); the queued
//! ones keep their order.

use crate::book::{HeldAt, MissionBook, MissionRecord};
use crate::drive::{Authority, Drive};
use crate::events::{MissionEvent, QueueState};
use crate::handle::{MissionHandle, NewMission, Request, Submitted};
use crate::mission::{Confirmation, Mission, MissionError, MissionId, MissionState, Priority};
use crate::policy::{HomePolicy, SinceHome};
use crate::routes::{RouteMap, RouteSettings};
use crate::runner::{RunFailure, RunOutcome, StepRunner};
use crate::settings::ConfirmBy;
use crate::store::{AsyncStore, MissionStore, Stored};
use bedside_runtime::actors::authority::AuthorityView;
use bedside_runtime::actors::odometer::{OdometerHandle, PoseEstimate};
use bedside_runtime::actors::relocaliser::{FixEvent, RelocaliserHandle};
use bedside_runtime::pose::{Pose, wrap_angle};
use bedside_runtime::settings::{Places, RoomBounds};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;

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
    /// A mission has started on this database before: the robot may not be where it starts.
    pub moved: bool,
}

impl Restored {
    /// A fresh database: nothing was stored and the robot never moved on it.
    pub fn is_fresh(&self) -> bool {
        self.missions == 0 && !self.moved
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

/// What the queue hears from the rest of the runtime besides motion and odometry.
pub struct QueueParts {
    /// When the missions may move, and where to report what stops them.
    pub authority: Arc<dyn Authority>,
    /// Re-localises at the end of a home mission; `None`: a home mission only goes home.
    pub relocaliser: Option<RelocaliserHandle>,
    /// Every re-localisation's outcome (a home mission's, or one asked for with "at home"): a
    /// success restarts the home policy's count.
    pub fixes: broadcast::Receiver<FixEvent>,
}

/// The queue's watched state, as the handle reads it.
struct Published {
    state: watch::Sender<QueueState>,
    idle: watch::Sender<bool>,
}

struct QueueActor {
    config: QueueConfig,
    authority: Arc<dyn Authority>,
    view: watch::Receiver<AuthorityView>,
    relocaliser: Option<RelocaliserHandle>,
    routes: Arc<RouteMap>,
    drive: Arc<dyn Drive>,
    odometer: OdometerHandle,
    events: broadcast::Sender<MissionEvent>,
    published: Published,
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
        moved: stored.has_moved,
    };
    let QueueParts {
        authority,
        relocaliser,
        fixes,
    } = parts;
    let view = authority.subscribe();
    let state = queue_state(&view.borrow());
    if let QueueState::Paused { reason } = &state {
        tracing::warn!(reason = %bedside_runtime::text::Escaped(reason), "mission queue held at start");
    }
    let (request_tx, requests) = mpsc::channel(16);
    let (events, _) = broadcast::channel(256);
    let (state_tx, state_rx) = watch::channel(state);
    let (idle_tx, idle_rx) = watch::channel(true);
    let routes = Arc::new(RouteMap::new(&config.places, &config.routes));
    let since_home = SinceHome {
        missions: 0,
        odometry_at_home_mm: odometer.estimate().distance_since_fix_mm,
    };
    let actor = QueueActor {
        config,
        authority,
        view,
        relocaliser,
        routes,
        drive,
        odometer,
        events: events.clone(),
        published: Published {
            state: state_tx,
            idle: idle_tx,
        },
        book,
        store: AsyncStore::new(store),
        next_id: stored.next_id,
        since_home,
    };
    let task = tokio::spawn(actor.run(requests, fixes));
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

/// The queue's state from the authority's: running while the missions may move.
fn queue_state(view: &AuthorityView) -> QueueState {
    match &view.missions_held_by {
        None => QueueState::Running,
        Some(reason) => QueueState::Paused {
            reason: reason.clone(),
        },
    }
}

impl QueueActor {
    /// The actor's loop: starts the next mission whenever it may, and serves whatever wakes it
    /// — the active mission, a request, the authority, a fix, the heartbeat.
    async fn run(
        mut self,
        mut requests: mpsc::Receiver<Request>,
        mut fixes: broadcast::Receiver<FixEvent>,
    ) {
        let mut view = self.view.clone();
        let mut active: Option<Active> = None;
        let mut heartbeat = tokio::time::interval(HEARTBEAT);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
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
                changed = view.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = view.borrow_and_update().clone();
                    self.on_authority(&now);
                }
                fix = fixes.recv(), if fixes_open => match fix {
                    Ok(fix) => self.on_fix(fix),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(missed = n, "fix events lagged");
                    }
                    Err(broadcast::error::RecvError::Closed) => fixes_open = false,
                },
                _ = heartbeat.tick(), if running => {
                    // A store that cannot take the heartbeat cannot take the mission's next
                    // step either: stop now, not at the step (a full disk, say).
                    if let Err(e) = self.store.run(MissionStore::heartbeat).await {
                        self.store_failed(&e).await;
                    }
                }
            }
        }
        if active.is_some() {
            let _ = self.drive.halt().await;
        }
    }

    /// The authority changed: the queue's state follows it (a mission under way ends by itself
    /// when its plan is revoked, and is held then).
    fn on_authority(&mut self, view: &AuthorityView) {
        let now = queue_state(view);
        let was = self.published.state.borrow().clone();
        if now == was {
            return;
        }
        self.published.state.send_replace(now.clone());
        let _ = self.events.send(match now {
            QueueState::Running => MissionEvent::Resumed,
            QueueState::Paused { reason } => MissionEvent::Paused { reason },
        });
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
            Request::ConfirmPose(pose, by, reply) => {
                let busy = active.as_ref().map(|a| a.id);
                let answer = if let Some(busy) = busy {
                    Err(MissionError::PositionUnknown(format!(
                        "mission {busy} is active: the pose can be confirmed only at rest"
                    )))
                } else {
                    self.confirm_pose(pose, by).await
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

    async fn confirm_pose(&mut self, pose: Option<Pose>, by: String) -> Result<Pose, MissionError> {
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
        let applied = tokio::time::timeout(Duration::from_secs(1), estimate.wait_for(|e| fixed(e)))
            .await
            .is_ok_and(|r| r.is_ok());
        if !applied {
            return Err(MissionError::Stopped);
        }
        self.since_home.odometry_at_home_mm = 0.0;
        tracing::info!(%pose, "pose confirmed");
        // The pose is trusted from now on; nothing moves until a person resumes.
        self.authority
            .pose_confirmed(by)
            .await
            .map_err(|e| MissionError::PositionUnknown(e.to_string()))?;
        let _ = self.events.send(MissionEvent::PoseConfirmed { pose });
        Ok(pose)
    }

    /// A re-localisation's outcome: a fix restarts the home policy's count.
    fn on_fix(&mut self, fix: FixEvent) {
        if let FixEvent::Succeeded(_) = fix {
            self.since_home.odometry_at_home_mm = 0.0;
        }
    }

    /// The store could not write: the robot stops (a protective stop), and the change is kept in
    /// memory (what happened did happen).
    async fn store_failed(&mut self, e: &crate::store::StoreError) {
        tracing::error!(error = %e, "mission store write failed");
        if let Err(stop) = self.authority.store_failed(e.to_string()).await {
            tracing::error!(error = %stop, "the store's protective stop was not carried out");
        }
    }

    async fn start_next(&mut self) -> Option<Active> {
        if !self.view.borrow().missions_may_move() {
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
        let from = record.held.as_ref().map_or(0, |h| h.step);
        let steps = match record.mission.steps(&self.config.places) {
            Ok(steps) => steps,
            Err(e) => {
                self.finish(id, Err(RunFailure::Failed(e.to_string())))
                    .await;
                return None;
            }
        };
        tracing::info!(%id, mission = %record.mission, from, "mission start");
        let first = MissionState::Active {
            step: from,
            description: steps
                .get(from)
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
            run: Box::pin(runner.run(steps, from)),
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
            Err(RunFailure::Held { step, reason }) => {
                // Back to the head of the queue, to go on from this step.
                tracing::info!(%id, step, %reason, "mission held");
                self.commit(id, |r| {
                    r.set_state(MissionState::Queued);
                    r.held = Some(HeldAt { step, reason });
                })
                .await;
                if let Some(record) = self.book.get(id) {
                    let _ = self.events.send(MissionEvent::Held(record.clone()));
                }
                return;
            }
            Err(RunFailure::Lost(reason)) => {
                // The authority has heard the fix fail: the robot is lost, the missions wait.
                self.record_end(id, None);
                self.since_home.missions += 1;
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
                let pause = format!("mission {id} failed: {reason}");
                if let Err(e) = self.authority.mission_failed(pause).await {
                    tracing::error!(error = %e, "the failure's pause was not carried out");
                }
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
            self.store_failed(&e).await;
        }
        if record.state.is_finished() {
            tracing::info!(%id, state = ?record.state, "mission finished");
            let _ = self.events.send(MissionEvent::Finished(record));
        }
    }
}
