//! What the mission queue tells the rest of the runtime: its events (for logs, displays and the
//! status stream) and whether it takes the next mission. The queue actor and the step runner
//! both send these; neither depends on the other for them.

use crate::book::{MissionRecord, OffTargetDrive};
use crate::mission::{Confirmation, Mission, MissionId};
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::pose::Pose;
use serde::Serialize;

/// What happens in the queue, for logs, displays and the status stream.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum MissionEvent {
    Queued {
        id: MissionId,
        mission: Mission,
    },
    StepStarted {
        id: MissionId,
        step: usize,
        description: String,
    },
    /// A drive of the active mission follows these graph nodes.
    Route {
        id: MissionId,
        via: Vec<String>,
    },
    /// The active mission waits for a load or unload to be confirmed.
    Waiting {
        id: MissionId,
        what: Confirmation,
    },
    /// A segment of the active mission's drive started or finished, forwarded from the motion
    /// actor in order, so one stream tells the whole story.
    Motion {
        id: MissionId,
        event: MotionEvent,
    },
    /// A drive of the active mission ended off target (`navigation.off_target` decides whether
    /// the mission fails with it).
    OffTarget {
        id: MissionId,
        drive: OffTargetDrive,
    },
    Finished(MissionRecord),
    /// A stop took the active mission off the robot: it is queued again at the head of the
    /// queue (`held` says at which step and why) and goes on once the missions may move.
    Held(MissionRecord),
    Paused {
        reason: String,
    },
    Resumed,
    PoseConfirmed {
        pose: Pose,
    },
}

/// Whether the queue takes the next mission.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "queue", rename_all = "kebab-case")]
pub enum QueueState {
    Running,
    Paused { reason: String },
}
