//! `bedside-mission`: what the robot is asked to do, and the queue that does it.
//!
//! * [`mission`]: fetch, go-to and home missions, their states and the steps they expand into;
//! * [`routes`]: places, waypoints and the clear legs between them, and the shortest route;
//! * [`policy`]: when the queue sends the robot home by itself;
//! * [`book`]: the missions known and which runs next (urgent first);
//! * [`store`]: SQLite storage, so the queue and the safety state survive a crash or a power cut;
//! * [`safety`]: the latched fault as the store keeps it;
//! * [`drive`]: the narrow trait the queue drives through;
//! * [`queue`]: the actor that runs missions one at a time through the planner and the motion
//!   actor, and [`MissionHandle`], the one way in (the HTTP API and the CLI use it).

pub mod book;
pub mod drive;
pub mod events;
pub mod handle;
pub mod mission;
pub mod policy;
pub mod queue;
pub mod routes;
mod runner;
pub mod safety;
pub mod settings;
pub mod store;
#[cfg(test)]
mod testing;

pub use book::{MissionRecord, OffTargetDrive};
pub use drive::Drive;
pub use events::{MissionEvent, Pause, PauseCause, Position, PositionState, QueueState};
pub use handle::MissionHandle;
pub use handle::Submitted;
pub use mission::{
    Confirmation, ItemName, Mission, MissionError, MissionId, MissionState, Priority, Target,
};
pub use queue::{POSITION_UNKNOWN, QueueConfig, QueueParts, Restored, spawn_mission_queue};
pub use routes::{RouteMap, RouteSettings, WaypointSettings};
pub use settings::{ConfirmBy, MissionSettings};
pub use store::{Held, Hold, MissionStore, StoreError, Stored};
