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

/// Why the queue is paused. Several can hold at once; each is lifted its own way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PauseCause {
    /// A mission failed: lifted by a resume (kept across a restart).
    Failure,
    /// Someone asked for the pause: lifted by a resume (kept across a restart).
    Operator,
    /// The runtime restarted on a database on which the robot had moved: lifted by a pose
    /// confirmation or a successful home fix, and by nothing else.
    PositionUnknown,
    /// The robot is lost or the joystick has control: lifted when the mode is autonomous again.
    Mode,
}

/// One reason the queue is paused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Pause {
    pub cause: PauseCause,
    pub reason: String,
}

/// Whether the robot's pose is known.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PositionState {
    /// Not trusted: after a restart on which the robot had moved, or when it is lost.
    Unknown,
    /// Taken as given: someone confirmed it, or a fresh database starts at the home pose.
    Confirmed,
    /// Measured: a home re-localisation fixed it.
    Fixed,
}

/// Whether the pose is known, since when and by what.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Position {
    pub state: PositionState,
    /// Wall-clock milliseconds since the Unix epoch.
    pub since_ms: u64,
    pub by: String,
}
