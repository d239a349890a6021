//! The simulated world as hardware: counters, motors and bumpers on tokio time.
//!
//! The world is advanced lazily, to `Instant::now() − epoch`, whenever a device is used. Nothing
//! ticks in the background, so on a paused tokio clock the simulation costs only what the
//! controller asks for, and the bumper watcher sleeps for as long as contact is provably
//! impossible instead of polling every physics step.

use crate::world::SimWorld;
use async_trait::async_trait;
use bedside_runtime::hal::{
    BumperState, Bumpers, CounterReading, DriveCommand, HalResult, WheelCounters, WheelMotors,
};
use bedside_runtime::pose::Pose;
use bedside_runtime::wheels::WheelPair;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use tokio::sync::Notify;
use tokio::time::Instant;

/// Longest the bumper watcher sleeps on one bound: defence in depth, so that a change reaching the
/// world without a notification (there is none today) is still seen within a second.
const MAX_WATCH_SLEEP: Duration = Duration::from_secs(1);

#[derive(Debug)]
struct Shared {
    world: SimWorld,
    /// Tokio time at which the world's sim time was zero.
    epoch: Instant,
}

/// What every device holds: the world, and the signal that its command or obstacles changed
/// (which invalidates the bumper watcher's bound).
#[derive(Debug, Clone)]
struct Link {
    shared: Arc<Mutex<Shared>>,
    changed: Arc<Notify>,
    /// Injected latency of every counter read, in nanoseconds (0: none).
    counter_read_delay_ns: Arc<AtomicU64>,
}

impl Link {
    /// Runs `f` on the world advanced to `now`. A poisoned lock is taken over: the world is
    /// plain data, valid after any panic in a caller's closure.
    fn at<R>(&self, now: Instant, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        let mut shared = self.shared.lock().unwrap_or_else(PoisonError::into_inner);
        let elapsed = now.saturating_duration_since(shared.epoch);
        shared.world.advance_to(elapsed);
        f(&mut shared.world)
    }

    fn with<R>(&self, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        self.at(Instant::now(), f)
    }
}

/// Owns a simulated world and hands out its devices.
#[derive(Debug)]
pub struct Simulator {
    link: Link,
}

impl Simulator {
    /// Starts the world's clock now: its sim time zero is the current tokio instant.
    pub fn new(world: SimWorld) -> Self {
        let shared = Shared {
            world,
            epoch: Instant::now(),
        };
        Self {
            link: Link {
                shared: Arc::new(Mutex::new(shared)),
                changed: Arc::new(Notify::new()),
                counter_read_delay_ns: Arc::new(AtomicU64::new(0)),
            },
        }
    }

    pub fn counters(&self) -> SimCounters {
        SimCounters {
            link: self.link.clone(),
        }
    }

    pub fn motors(&self) -> SimMotors {
        SimMotors {
            link: self.link.clone(),
        }
    }

    /// A bumper device whose first [`Bumpers::next_change`] reports any switch already closed.
    pub fn bumpers(&self) -> SimBumpers {
        SimBumpers {
            link: self.link.clone(),
            last: BumperState::default(),
        }
    }

    pub fn handle(&self) -> SimHandle {
        SimHandle {
            link: self.link.clone(),
        }
    }
}

/// The wheel encoders.
#[derive(Debug)]
pub struct SimCounters {
    link: Link,
}

#[async_trait]
impl WheelCounters for SimCounters {
    async fn read(&mut self) -> HalResult<CounterReading> {
        let delay = self.link.counter_read_delay_ns.load(Ordering::Relaxed);
        if delay > 0 {
            // A slow bus: the counters are latched only once the transfer completes.
            tokio::time::sleep(Duration::from_nanos(delay)).await;
        }
        let taken_at = Instant::now();
        let counts = self.link.at(taken_at, |w| w.counts());
        Ok(CounterReading { counts, taken_at })
    }
}

/// The wheel motors.
#[derive(Debug)]
pub struct SimMotors {
    link: Link,
}

#[async_trait]
impl WheelMotors for SimMotors {
    /// Advances under the old command up to now, then switches: a command acts from the instant
    /// it is given.
    async fn command(&mut self, command: WheelPair<DriveCommand>) -> HalResult<()> {
        self.link.with(|w| w.set_command(command));
        tracing::trace!(
            left = command.left.fraction(),
            right = command.right.fraction(),
            "sim command"
        );
        self.link.changed.notify_waiters();
        Ok(())
    }
}

/// The bumper switches.
#[derive(Debug)]
pub struct SimBumpers {
    link: Link,
    /// The state last returned by either method: what `next_change` compares against.
    last: BumperState,
}

#[async_trait]
impl Bumpers for SimBumpers {
    async fn state(&mut self) -> HalResult<BumperState> {
        self.last = self.link.with(|w| w.bumpers());
        Ok(self.last)
    }

    /// Sleeps on the world's contact bound (at least one physics step, at most a second), waking
    /// early when the command changes. Cancel-safe: `last` only changes when a state is returned,
    /// so a dropped call loses nothing and the next call picks the change up.
    async fn next_change(&mut self) -> HalResult<BumperState> {
        let changed = Arc::clone(&self.link.changed);
        loop {
            // Registered before the world is read, so a command given in between still wakes us.
            let mut notified = std::pin::pin!(changed.notified());
            notified.as_mut().enable();
            let (state, bound, step) = self.link.with(|w| {
                (
                    w.bumpers(),
                    w.time_until_possible_contact_change(),
                    w.step(),
                )
            });
            if state != self.last {
                tracing::debug!(closed_mask = state.closed_mask, "sim bumpers changed");
                self.last = state;
                return Ok(state);
            }
            match bound {
                None => notified.await,
                Some(bound) => tokio::select! {
                    () = tokio::time::sleep(bound.clamp(step, MAX_WATCH_SLEEP)) => {}
                    () = &mut notified => {}
                },
            }
        }
    }
}

/// Ground truth and fault injection for tests and the supervisor's reports. Every call first
/// advances the world to now.
#[derive(Debug, Clone)]
pub struct SimHandle {
    link: Link,
}

impl SimHandle {
    pub fn true_pose(&self) -> Pose {
        self.link.with(|w| w.true_pose())
    }

    pub fn counts(&self) -> WheelPair<i64> {
        self.link.with(|w| w.counts())
    }

    pub fn command(&self) -> WheelPair<DriveCommand> {
        self.link.with(|w| w.command())
    }

    pub fn wheel_speeds_mm_s(&self) -> WheelPair<f64> {
        self.link.with(|w| w.wheel_speeds_mm_s())
    }

    pub fn path_length_mm(&self) -> f64 {
        self.link.with(|w| w.path_length_mm())
    }

    pub fn bumpers(&self) -> BumperState {
        self.link.with(|w| w.bumpers())
    }

    /// Makes every counter read take `delay` (zero: none), as a slow bus or a busy drive would:
    /// how tests provoke control-loop overruns.
    pub fn set_counter_read_delay(&self, delay: Duration) {
        let ns = u64::try_from(delay.as_nanos()).unwrap_or(u64::MAX);
        self.link.counter_read_delay_ns.store(ns, Ordering::Relaxed);
    }

    /// Runs `f` on the world at the current time, then wakes the bumper watcher, since `f` may
    /// have moved obstacles or changed the command. `f` must not call back into the simulator
    /// (the world is locked while it runs).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        let result = self.link.with(f);
        self.link.changed.notify_waiters();
        result
    }
}

#[cfg(test)]
mod tests;
