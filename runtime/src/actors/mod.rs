//! The async shell: tokio tasks that move messages between the devices and the pure core.
//!
//! Each actor is a task that owns its state and its devices; the world talks to it through a
//! cloneable handle that owns the senders ("actors with tokio"). Channels are bounded, and no two
//! actors send to each other over bounded channels (so no cycle can deadlock): data that only
//! matters as its latest value — samples, the pose, the safety state, motion status — goes through
//! `watch`, requests go through `mpsc` with a `oneshot` reply.
//!
//! The data-flow diagram is in the book (`docs/book/src/architecture.md`), the one place it is
//! kept so it cannot drift from a copy.
//!
//! The sampler and the motion stage are one control loop: the sampler calls the motion stage
//! with each sample before publishing it (sample → step → command is one call chain, with no
//! hand-over between tasks), and serves the motion stage's inbox between samples. The loop runs
//! as a task on the main runtime or, with `[sampler] loop = "dedicated-thread"`, on a thread of
//! its own ([`control_thread`]); the channels are the same either way. The watchdog does not
//! wake for each sample: it checks the latest one when it would be stale.

pub mod authority;
pub mod control_thread;
pub mod floor;
pub mod motion;
pub mod navigator;
pub mod odometer;
pub mod relocaliser;
pub mod sampler;
pub mod watchdog;

use crate::hal::{BumperState, HalError};
use crate::wheels::{Wheel, WheelPair};
use serde::Serialize;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;

/// Both counters, sampled together, as published by the sampler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Increments by one per published sample; a gap tells a consumer it skipped samples.
    pub seq: u64,
    pub counts: WheelPair<i64>,
    pub taken_at: Instant,
    /// Time since the sample before this one was taken (zero for the first): the watchdog's
    /// measure of a sampler that delivers, but late every time.
    pub since_previous: Duration,
    /// Sampler ticks missed so far (the loop could not keep its period).
    pub missed_ticks: u64,
    /// The fastest either wheel may be moving after this sample (mm/s): the larger of the speed
    /// it measured and the speed the command now in force drives towards. How far the robot can
    /// go before the next sample, which the watchdog bounds ([`watchdog::StaleBounds`]).
    pub speed_bound_mm_s: f64,
}

/// Why the watchdog stopped the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[serde(tag = "fault", rename_all = "kebab-case")]
pub enum Fault {
    #[error("bumper closed (switches {:?})", .switches.closed().collect::<Vec<_>>())]
    Bumper { switches: BumperState },
    #[error("backend error: {0}")]
    Backend(HalError),
    /// Nothing came from the counters while the robot could have moved past its blind bound:
    /// they are silent (the loop itself was on time).
    #[error(
        "no counter sample for {age_ms} ms: the robot may have moved {blind_mm:.0} mm without one (bound {bound_mm:.0} mm); the counters are silent"
    )]
    StaleSamples {
        age_ms: u64,
        blind_mm: f64,
        bound_mm: f64,
    },
    /// A sample came, but after a gap in which the robot moved further than its blind bound (the
    /// control loop could not run: the machine is overloaded).
    #[error(
        "the control loop went {gap_ms} ms without a counter sample while the robot moved up to {travelled_mm:.0} mm (bound {bound_mm:.0} mm): the machine is overloaded"
    )]
    BlindTravel {
        gap_ms: u64,
        travelled_mm: f64,
        bound_mm: f64,
    },
    #[error(
        "the {wheel} wheel is driven but its counter has not changed for {stalled_ms} ms (stall or dead encoder)"
    )]
    EncoderStall { wheel: Wheel, stalled_ms: u64 },
    #[error(
        "the {wheel} counter jumped by {pulses} pulses in one sample (at most {limit} possible): garbage"
    )]
    CounterJump {
        wheel: Wheel,
        pulses: i64,
        limit: i64,
    },
    /// The control loop did not get a command written within the period this many cycles in a
    /// row (a slow backend, a starved thread): its timing can no longer be trusted.
    #[error("the control loop overran {consecutive} periods in a row (limit {limit})")]
    Overrun { consecutive: u32, limit: u32 },
}

/// A fault's cause as it stands now, published by the actor that can observe it, so that the
/// watchdog refuses a reset while the cause persists (`None`: nothing wrong now).
pub type Condition = Option<Fault>;

/// The channel an actor publishes its [`Condition`] on.
pub fn condition_channel() -> (watch::Sender<Condition>, watch::Receiver<Condition>) {
    watch::channel(None)
}

/// The latched safety state. Motion only runs while it is `Clear`.
#[derive(Debug, Clone, PartialEq)]
pub enum Safety {
    Clear,
    Faulted { fault: Fault, since: Instant },
}

impl Safety {
    pub fn fault(&self) -> Option<&Fault> {
        match self {
            Safety::Clear => None,
            Safety::Faulted { fault, .. } => Some(fault),
        }
    }
}

/// Lets any actor hand a fault to the watchdog without ever blocking.
#[derive(Debug, Clone)]
pub struct FaultReporter {
    tx: tokio::sync::mpsc::Sender<Fault>,
}

impl FaultReporter {
    pub(crate) fn new(tx: tokio::sync::mpsc::Sender<Fault>) -> Self {
        Self { tx }
    }

    /// Reports a fault. Never waits: if the watchdog's inbox is full, faults are already
    /// pending there and the robot is stopping; this one is logged.
    pub fn report(&self, fault: Fault) {
        // To the watchdog first (it stops the motors), the log line after: writing a line can
        // block on a slow terminal or journal, and the stop must not wait for it.
        let text = fault.to_string();
        match self.tx.try_send(fault) {
            Ok(()) => tracing::error!(fault = %text, "fault reported"),
            Err(e) => {
                tracing::error!(fault = %text, error = %e, "watchdog inbox unavailable; fault only logged")
            }
        }
    }
}
