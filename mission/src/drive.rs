//! What the queue needs of the robot's motion, as a narrow trait: drive to goals, stop now, and
//! the segment events to forward. The runtime's [`Navigator`] is the one real implementation;
//! the queue's unit tests drive a small fake instead of the whole control loop.

use bedside_runtime::actors::motion::{MotionError, MotionEvent};
use bedside_runtime::actors::navigator::{DriveOutcome, Navigator};
use bedside_runtime::arrival::OffTarget;
use bedside_runtime::planner::Goal;
use tokio::sync::broadcast;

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
        self.motion.halt().await
    }

    fn segment_events(&self) -> broadcast::Receiver<MotionEvent> {
        self.motion.subscribe_events()
    }

    fn off_target(&self) -> OffTarget {
        self.tolerance.off_target
    }
}
