//! `bedside-sim`: a physical simulator backend for the bedside mobile base.
//!
//! It stands in for the paper's hardware (Borenstein & Koren 1985, Fig. 2): two first-order
//! wheel motors with Coulomb friction behind an 8-bit command, optical encoders counting wheel
//! angle, and microswitch bumpers on a round shell, in a rectangular room with box obstacles.
//! Mechanical errors the paper discusses (unequal wheel diameters, a wrong wheel base, an
//! asymmetric load) can be injected from config so that the controller and odometry are tested
//! against the disturbances they were designed for.
//!
//! * [`settings`]: the `[sim]` config section and its validation;
//! * the non-systematic error sources, off unless configured, each seeded from `sim.seed`:
//!   [`traction`] slip, [`floor`] bumps, [`tyre`] contact-patch wander, gear [`backlash`], motor
//!   [`spread`], [`encoder`] edge jitter, [`stribeck`] friction and the [`castor`]s' swivel;
//! * [`SimWorld`]: the pure physics, stepped explicitly;
//! * [`Simulator`]: the world as [`bedside_runtime::hal`] devices on tokio time.

pub mod backlash;
pub mod castor;
mod contact;
mod devices;
pub mod encoder;
pub mod faults;
pub mod floor;
mod motor;
mod ranging;
pub mod settings;
pub mod spread;
mod streams;
pub mod stribeck;
#[cfg(test)]
mod testing;
pub mod traction;
pub mod tyre;
mod world;

pub use contact::SECTORS as BUMPER_SECTORS;
pub use devices::{
    SimBumpers, SimCounters, SimExtras, SimHandle, SimMotors, SimRangeFinders, Simulator, WorldLog,
};
pub use faults::{ScheduledFault, SimFault};
pub use settings::{
    BoxSettings, LoadKind, LoadSettings, SimRangingSettings, SimSettings, SlipSettings,
};
pub use world::SimWorld;
