//! What the queue needs of the robot's motion, as narrow traits: drive to goals, stop now, and
//! the segment events to forward ([`Drive`]); when the missions may move and where to report
//! what stops them ([`Authority`]). The runtime's [`Navigator`] and [`AuthorityHandle`] are the
//! real implementations; the queue's tests drive small fakes instead of the whole control loop.

use bedside_runtime::actors::authority::{AuthorityError, AuthorityHandle, AuthorityView};
use bedside_runtime::actors::motion::{MotionError, MotionEvent};
use bedside_runtime::actors::navigator::{DriveOutcome, Navigator};
use bedside_runtime::arrival::OffTarget;
use bedside_runtime::planner::Goal;
use tokio::sync::{broadcast, watch};

#[async_trait::async_trait]
pub trait Drive: Send + Sync + 'static {
    /// Drives to each goal in turn from the pose reached. Dropping the future abandons the plan
    /// (the robot stops).
    async fn drive(&self, goals: &[Goal]) -> Result<DriveOutcome, MotionError>;
    /// Stops the motors now and aborts any plan; returns once the stop is written.
    async fn halt(&self) -> Result<(), MotionError>;
    /// The segment events of the drives, in order.
    fn segment_events(&self) -> broadcast::Receiver<MotionEvent>;
    /// What a drive that ends off target does to its mission.
    fn off_target(&self) -> OffTarget;
}

#[async_trait::async_trait]
impl Drive for Navigator {
    async fn drive(&self, goals: &[Goal]) -> Result<DriveOutcome, MotionError> {
        Navigator::drive(self, goals).await
    }

    async fn halt(&self) -> Result<(), MotionError> {
        self.plans.motion().halt().await
    }

    fn segment_events(&self) -> broadcast::Receiver<MotionEvent> {
        self.plans.motion().subscribe_events()
    }

    fn off_target(&self) -> OffTarget {
        self.tolerance.off_target
    }
}

/// What the queue needs of the motion authority.
#[async_trait::async_trait]
pub trait Authority: Send + Sync + 'static {
    /// The authority's state: the missions start and continue only while it lets them move.
    fn subscribe(&self) -> watch::Receiver<AuthorityView>;
    /// A mission failed: the missions pause until a person resumes.
    async fn mission_failed(&self, reason: String) -> Result<(), AuthorityError>;
    /// The mission store cannot write: a protective stop.
    async fn store_failed(&self, error: String) -> Result<(), AuthorityError>;
    /// The pose was confirmed (the odometer has taken it).
    async fn pose_confirmed(&self, by: String) -> Result<(), AuthorityError>;
}

#[async_trait::async_trait]
impl Authority for AuthorityHandle {
    fn subscribe(&self) -> watch::Receiver<AuthorityView> {
        AuthorityHandle::subscribe(self)
    }

    async fn mission_failed(&self, reason: String) -> Result<(), AuthorityError> {
        AuthorityHandle::mission_failed(self, reason).await
    }

    async fn store_failed(&self, error: String) -> Result<(), AuthorityError> {
        self.protective_stop(
            format!("the mission store cannot write: {error}"),
            "the mission queue",
        )
        .await
    }

    async fn pose_confirmed(&self, by: String) -> Result<(), AuthorityError> {
        AuthorityHandle::pose_confirmed(self, by).await
    }
}
