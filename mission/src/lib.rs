//! `bedside-mission`: what the robot is asked to do, and the queue that does it.
//!
//! * [`mission`]: fetch, go-to and home missions, their states and the steps they expand into;
//! * [`routes`]: places, waypoints and the clear legs between them, and the shortest route;
//! * [`policy`]: when the queue sends the robot home by itself;
//! * [`book`]: the missions known and which runs next (urgent first);
//! * [`store`]: SQLite storage, so the queue and the safety state survive a crash or a power cut;
//! * [`stop_file`]: the stops that survive a restart, in a file that can be written on a full
//!   disk; [`safety`]: the stops an older store kept in its `safety` table;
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
pub mod stop_file;
pub mod store;
#[cfg(test)]
mod testing;

pub use book::{HeldAt, MissionRecord, OffTargetDrive};
pub use drive::{Authority, Drive};
pub use events::{MissionEvent, QueueState};
pub use handle::MissionHandle;
pub use handle::Submitted;
pub use mission::{
    Confirmation, ItemName, Mission, MissionError, MissionId, MissionState, Priority, Target,
};
pub use queue::{QueueConfig, QueueParts, Restored, spawn_mission_queue};
pub use routes::{RouteMap, RouteSettings, WaypointSettings};
pub use settings::{ConfirmBy, MissionSettings};
pub use store::{Held, Hold, MissionStore, StoreError, Stored};
