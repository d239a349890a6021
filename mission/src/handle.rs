//! The mission queue's handle: the requests other actors and the API send to the queue actor,
//! each answered on its own oneshot, and the queue's state and events to watch.

use crate::book::MissionRecord;
use crate::events::{MissionEvent, QueueState};
use crate::mission::{Confirmation, Mission, MissionError, MissionId, Priority};
use crate::queue::Restored;
use bedside_runtime::pose::Pose;
use std::sync::Arc;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

pub(crate) type Reply<T> = oneshot::Sender<Result<T, MissionError>>;

/// A mission to queue, with the key that makes a retried submission idempotent.
pub(crate) struct NewMission {
    pub mission: Mission,
    pub priority: Priority,
    pub idempotency_key: Option<String>,
}

/// What became of a submission.
#[derive(Debug, Clone, PartialEq)]
pub enum Submitted {
    /// Queued now.
    New(MissionRecord),
    /// The key was seen with this same mission before: the first submission's record, and no
    /// second mission.
    Replayed(MissionRecord),
    /// The key was used for a different mission (this record): nothing was queued.
    KeyReused(MissionRecord),
}

pub(crate) enum Request {
    Submit(NewMission, Reply<Submitted>),
    List(oneshot::Sender<Vec<MissionRecord>>),
    Get(MissionId, Reply<MissionRecord>),
    Cancel(MissionId, Reply<MissionRecord>),
    Confirm(MissionId, Option<Confirmation>, Reply<Confirmation>),
    ConfirmPose(Option<Pose>, String, Reply<Pose>),
    ClearFinished(Reply<Vec<MissionId>>),
}

#[derive(Debug, Clone)]
pub struct MissionHandle {
    pub(crate) requests: mpsc::Sender<Request>,
    pub(crate) events: broadcast::Sender<MissionEvent>,
    pub(crate) state: watch::Receiver<QueueState>,
    pub(crate) idle: watch::Receiver<bool>,
    pub(crate) restored: Arc<Restored>,
}

impl MissionHandle {
    /// Queues a mission (normal priority); refused at once if a place is unknown or cannot be
    /// reached. The mission is on disk when this returns.
    pub async fn submit(&self, mission: Mission) -> Result<MissionId, MissionError> {
        self.submit_with(mission, Priority::Normal)
            .await
            .map(|r| r.id)
    }

    /// As [`MissionHandle::submit`], with a priority; returns the stored record.
    pub async fn submit_with(
        &self,
        mission: Mission,
        priority: Priority,
    ) -> Result<MissionRecord, MissionError> {
        // Without a key every submission is new; the other arms cannot happen.
        match self.submit_idempotent(mission, priority, None).await? {
            Submitted::New(record) | Submitted::Replayed(record) | Submitted::KeyReused(record) => {
                Ok(record)
            }
        }
    }

    /// As [`MissionHandle::submit_with`], with an idempotency key: a submission with a key
    /// already stored returns that mission instead of queuing a second one (or, if the key came
    /// with a different mission, says so). Keys live with their missions' records, so they
    /// survive a restart and are forgotten with the cleared history.
    pub async fn submit_idempotent(
        &self,
        mission: Mission,
        priority: Priority,
        idempotency_key: Option<String>,
    ) -> Result<Submitted, MissionError> {
        let new = NewMission {
            mission,
            priority,
            idempotency_key,
        };
        self.ask(|tx| Request::Submit(new, tx)).await
    }

    /// All missions, queued, active and finished, in submission order.
    pub async fn list(&self) -> Result<Vec<MissionRecord>, MissionError> {
        let (tx, rx) = oneshot::channel();
        self.send(Request::List(tx)).await?;
        rx.await.map_err(|_| MissionError::Stopped)
    }

    pub async fn get(&self, id: MissionId) -> Result<MissionRecord, MissionError> {
        self.ask(|tx| Request::Get(id, tx)).await
    }

    /// Cancels a queued mission, or the active one (the robot stops).
    pub async fn cancel(&self, id: MissionId) -> Result<MissionRecord, MissionError> {
        self.ask(|tx| Request::Cancel(id, tx)).await
    }

    /// Confirms the load or unload the active mission `id` waits for (`None`: whichever it is).
    /// This is also the hook an arm controller calls in process.
    pub async fn confirm(
        &self,
        id: MissionId,
        what: Option<Confirmation>,
    ) -> Result<Confirmation, MissionError> {
        self.ask(|tx| Request::Confirm(id, what, tx)).await
    }

    /// Confirms where the robot is (`None`: where odometry says) as an absolute fix; `by` says
    /// who. The pose is trusted from then on, and nothing moves until a person resumes. Refused
    /// while a mission is active.
    pub async fn confirm_pose(
        &self,
        pose: Option<Pose>,
        by: impl Into<String>,
    ) -> Result<Pose, MissionError> {
        let by = by.into();
        self.ask(|tx| Request::ConfirmPose(pose, by, tx)).await
    }

    /// Forgets finished missions (done, failed, cancelled, interrupted); returns their ids.
    pub async fn clear_finished(&self) -> Result<Vec<MissionId>, MissionError> {
        self.ask(Request::ClearFinished).await
    }

    pub fn state(&self) -> QueueState {
        self.state.borrow().clone()
    }

    pub fn subscribe_state(&self) -> watch::Receiver<QueueState> {
        self.state.clone()
    }

    /// What the store held at start.
    pub fn restored(&self) -> &Restored {
        &self.restored
    }

    pub fn subscribe(&self) -> broadcast::Receiver<MissionEvent> {
        self.events.subscribe()
    }

    /// Waits until no mission is active and none can start: the queue is empty or paused.
    pub async fn wait_idle(&self) -> Result<QueueState, MissionError> {
        let mut idle = self.idle.clone();
        idle.wait_for(|idle| *idle)
            .await
            .map_err(|_| MissionError::Stopped)?;
        Ok(self.state())
    }

    async fn ask<T>(&self, request: impl FnOnce(Reply<T>) -> Request) -> Result<T, MissionError> {
        let (tx, rx) = oneshot::channel();
        self.send(request(tx)).await?;
        rx.await.map_err(|_| MissionError::Stopped)?
    }

    async fn send(&self, request: Request) -> Result<(), MissionError> {
        self.requests
            .send(request)
            .await
            .map_err(|_| MissionError::Stopped)
    }
}
