//! `bedside-runtime`: the control core of the bedside mobile base.
//!
//! The crate has two layers, on purpose:
//!
//! * a **pure core** — [`geometry`], [`pose`], [`planner`], [`controller`], [`odometry`] — plain
//!   functions and state machines with no async and no I/O, unit-tested next to the code. This is
//!   where the paper (Borenstein & Koren, "A Mobile Platform for Nursing Robots", IEEE Trans.
//!   Industrial Electronics 32(2), 1985) lives;
//! * a **thin async shell** — [`hal`] (one async trait per device role) and [`actors`] (tokio tasks
//!   that only move messages and call the core).
//!
//! Configuration sections that belong to the core are in [`settings`].

pub mod actors;
pub mod arrival;
pub mod authority;
pub mod controller;
pub mod geometry;
pub mod hal;
pub mod joystick;
pub mod manual;
pub mod mode;
pub mod odometry;
pub mod planner;
pub mod plausibility;
pub mod pm_qos;
pub mod pose;
pub mod range_fix;
pub mod record_tap;
pub mod settings;
pub mod text;
pub mod timing;
pub mod umbmark;
pub mod wheels;

pub use geometry::Geometry;
pub use pose::Pose;
pub use wheels::WheelPair;
