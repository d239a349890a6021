//! The simulated world as hardware: counters, motors and bumpers on tokio time.
//!
//! The world is advanced lazily, to `Instant::now() − epoch`, whenever a device is used. Nothing
//! ticks in the background, so on a paused tokio clock the simulation costs only what the
//! controller asks for, and the bumper watcher sleeps for as long as contact is provably
//! impossible instead of polling every physics step.

use crate::faults::{Faults, ScheduledFault, SimFault};
use crate::ranging::{Echo, Rangers};
use crate::settings::SimRangingSettings;
use crate::world::SimWorld;
use async_trait::async_trait;
use bedside_runtime::hal::{
    BumperState, Bumpers, CounterReading, DeviceRole, DriveCommand, ErrorKind, HalError, HalFuture,
    HalResult, Range, RangeFinders, WheelCounters, WheelMotors,
};
use bedside_runtime::pose::Pose;
use bedside_runtime::range_fix::SensorMount;
use bedside_runtime::settings::RangingSettings;
use bedside_runtime::wheels::WheelPair;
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
    faults: Faults,
    rangers: Rangers,
    /// What the devices do to the world, while someone records it ([`SimHandle::start_log`]).
    log: Option<WorldLog>,
}

impl Shared {
    /// Advances the world to the tokio instant `now`.
    fn advance_to(&mut self, now: Instant) {
        let elapsed = now.saturating_duration_since(self.epoch);
        if let Some(log) = &mut self.log {
            log.calls.push(WorldCall::AdvanceTo(elapsed));
        }
        self.world.advance_to(elapsed);
    }

    fn set_command(&mut self, command: WheelPair<DriveCommand>) {
        if let Some(log) = &mut self.log {
            log.calls.push(WorldCall::Command(command));
        }
        self.world.set_command(command);
    }

    /// The bumpers as the runtime sees them: the world's switches and any injected press.
    fn bumpers(&self) -> BumperState {
        BumperState {
            closed_mask: self.world.bumpers().closed_mask
                | self.faults.pressed_bumpers(self.world.time()),
        }
    }
}

/// What the devices did to the world, in order, from a copy of the world as it was when the log
/// started: enough to do exactly the same physics again without the runtime around it. The
/// sim-speed bench times the simulator's own share of a run this way (`bedside bench
/// sim-speed`), and checks that the replay ends where the run did, bit for bit.
#[derive(Debug, Clone)]
pub struct WorldLog {
    start: SimWorld,
    calls: Vec<WorldCall>,
    /// False once something changed the world that the log cannot repeat
    /// ([`SimHandle::with_world`]'s closures).
    replayable: bool,
}

/// One thing a device did to the world.
#[derive(Debug, Clone, Copy, PartialEq)]
enum WorldCall {
    AdvanceTo(Duration),
    Command(WheelPair<DriveCommand>),
}

impl WorldLog {
    /// The world the log started from.
    pub fn start(&self) -> &SimWorld {
        &self.start
    }

    /// How many advances and commands the log holds.
    pub fn len(&self) -> usize {
        self.calls.len()
    }

    pub fn is_empty(&self) -> bool {
        self.calls.is_empty()
    }

    /// Whether [`WorldLog::replay`] repeats the run (nothing the log cannot repeat happened).
    pub fn is_replayable(&self) -> bool {
        self.replayable
    }

    /// Does the logged advances and commands again on `world` (the start world, or a variant of
    /// it such as [`SimWorld::without_error_sources`]) and returns where it ends.
    pub fn replay_on(&self, mut world: SimWorld) -> SimWorld {
        for call in &self.calls {
            match *call {
                WorldCall::AdvanceTo(t) => world.advance_to(t),
                WorldCall::Command(command) => world.set_command(command),
            }
        }
        world
    }

    /// The run's physics again, from the start world.
    pub fn replay(&self) -> SimWorld {
        self.replay_on(self.start.clone())
    }
}

/// The hardware beyond the world's physics: range finders and scheduled faults.
#[derive(Debug, Clone, Default)]
pub struct SimExtras {
    /// Range finder mounts and limits (`[ranging]`); `None`: no range finders.
    pub ranging: Option<RangingSettings>,
    pub ranging_noise: SimRangingSettings,
    pub faults: Vec<ScheduledFault>,
}

/// What every device holds: the world, and the signal that its command or obstacles changed
/// (which invalidates the bumper watcher's bound).
#[derive(Debug, Clone)]
struct Link {
    shared: Arc<Mutex<Shared>>,
    changed: Arc<Notify>,
}

impl Link {
    /// Runs `f` on the world advanced to `now`. A poisoned lock is taken over: the world is
    /// plain data, valid after any panic in a caller's closure.
    fn at<R>(&self, now: Instant, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        self.shared_at(now, |shared| f(&mut shared.world))
    }

    /// Like [`Link::at`], with the faults and range finders too.
    fn shared_at<R>(&self, now: Instant, f: impl FnOnce(&mut Shared) -> R) -> R {
        let mut shared = self.shared.lock().unwrap_or_else(PoisonError::into_inner);
        shared.advance_to(now);
        f(&mut shared)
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
        Self::with_extras(world, SimExtras::default())
    }

    /// Starts the world's clock now, with range finders and scheduled faults.
    pub fn with_extras(world: SimWorld, extras: SimExtras) -> Self {
        let sensors: Vec<SensorMount> = extras
            .ranging
            .as_ref()
            .map(|r| r.sensors.iter().map(|s| s.mount()).collect())
            .unwrap_or_default();
        let shared = Shared {
            faults: Faults::new(extras.faults, world.counts()),
            rangers: Rangers::new(sensors, &extras.ranging_noise),
            world,
            epoch: Instant::now(),
            log: None,
        };
        Self {
            link: Link {
                shared: Arc::new(Mutex::new(shared)),
                changed: Arc::new(Notify::new()),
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

    /// The ultrasonic range finders of `[ranging]` (none without it).
    pub fn range_finders(&self, settings: Option<&RangingSettings>) -> SimRangeFinders {
        SimRangeFinders {
            link: self.link.clone(),
            limits: settings.map(|r| (r.min_range_mm, r.max_range_mm)),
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

impl WheelCounters for SimCounters {
    /// The counts at the latch instant `taken_at`. Catching the world up to the present — the
    /// physics of the whole period, the simulator's own work, which real counters do not have —
    /// happens before the latch, so that it is not counted as read latency (sample → command):
    /// only the few microseconds between the two instants are simulated after it.
    fn read(&mut self) -> HalFuture<'_, CounterReading> {
        HalFuture::from(self.read_counters())
    }
}

impl SimCounters {
    async fn read_counters(&mut self) -> HalResult<CounterReading> {
        let latch = |s: &mut Shared| {
            let taken_at = Instant::now();
            s.advance_to(taken_at);
            let (truth, t) = (s.world.counts(), s.world.time());
            (s.faults.read_counters(truth, t), taken_at)
        };
        // One lock per read, unless a delay is injected.
        let (delay, latched) = self.link.shared_at(Instant::now(), |s| {
            match s.faults.counter_delay(s.world.time()) {
                delay if delay.is_zero() => (delay, Some(latch(s))),
                delay => (delay, None),
            }
        });
        let (counts, taken_at) = match latched {
            Some(latched) => latched,
            None => {
                tokio::time::sleep(delay).await;
                self.link.shared_at(Instant::now(), latch)
            }
        };
        Ok(CounterReading {
            counts: counts?,
            taken_at,
        })
    }
}

/// The wheel motors.
#[derive(Debug)]
pub struct SimMotors {
    link: Link,
}

impl WheelMotors for SimMotors {
    /// Advances under the old command up to now, then switches: a command acts from the instant
    /// it is given. Synchronous: the simulated drive answers at once.
    fn command(&mut self, command: WheelPair<DriveCommand>) -> HalFuture<'_, ()> {
        HalFuture::from(std::future::ready(self.set_command(command)))
    }
}

impl SimMotors {
    fn set_command(&mut self, command: WheelPair<DriveCommand>) -> HalResult<()> {
        let (silent, was_at_rest) = self.link.shared_at(Instant::now(), |s| {
            let silent = s.faults.drive_silent(s.world.time());
            let was_at_rest = s.world.is_at_rest();
            // A silent drive's own command watchdog brings it to zero drive.
            s.set_command(if silent {
                WheelPair::splat(DriveCommand::STOP)
            } else {
                command
            });
            (silent, was_at_rest)
        });
        // The contact bound holds whatever the command (see
        // `SimWorld::time_until_possible_contact_change`): only a world at rest, whose watcher
        // waits on no bound at all, needs to be woken.
        if was_at_rest {
            self.link.changed.notify_waiters();
        }
        if silent {
            return Err(Faults::silent_drive_error());
        }
        tracing::trace!(
            left = command.left.fraction(),
            right = command.right.fraction(),
            "sim command"
        );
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
        self.last = self.link.shared_at(Instant::now(), |s| s.bumpers());
        Ok(self.last)
    }

    /// Sleeps on the world's contact bound (at least one physics step, at most a second), waking
    /// early when a world at rest is given a command or obstacles change. Cancel-safe: `last`
    /// only changes when a state is returned, so a dropped call loses nothing and the next call
    /// picks the change up.
    async fn next_change(&mut self) -> HalResult<BumperState> {
        let changed = Arc::clone(&self.link.changed);
        loop {
            // Registered before the world is read, so a command given in between still wakes us.
            let mut notified = std::pin::pin!(changed.notified());
            notified.as_mut().enable();
            let (state, bound, step) = self.link.shared_at(Instant::now(), |s| {
                (
                    s.bumpers(),
                    s.world.time_until_possible_contact_change(),
                    s.world.step(),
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

/// The ultrasonic range finders, read against the world's true pose.
#[derive(Debug)]
pub struct SimRangeFinders {
    link: Link,
    /// Valid readings lie in [min, max] (mm); `None`: no `[ranging]`, no sensors.
    limits: Option<(f64, f64)>,
}

/// How long one simulated ping takes: sound's round trip over the longest range, roughly.
const PING: Duration = Duration::from_millis(25);

#[async_trait]
impl RangeFinders for SimRangeFinders {
    fn sensor_count(&self) -> usize {
        match self.limits {
            Some(_) => self.link.shared_at(Instant::now(), |s| s.rangers.count()),
            None => 0,
        }
    }

    async fn read(&mut self, sensor: usize) -> HalResult<Range> {
        let error =
            |kind, message: String| HalError::new(DeviceRole::RangeFinders, "sim", kind, message);
        let count = self.sensor_count();
        if sensor >= count {
            return Err(error(
                ErrorKind::NotConnected,
                format!("no range finder {sensor} (there are {count})"),
            ));
        }
        tokio::time::sleep(PING).await;
        let taken_at = Instant::now();
        let echo = self.link.shared_at(taken_at, |s| {
            let pose = s.world.true_pose();
            let Shared { world, rangers, .. } = s;
            rangers.read(world.obstacles(), &pose, sensor)
        });
        let (min, max) = self.limits.unwrap_or((0.0, f64::INFINITY));
        match echo {
            Echo::Range(d) if (min..=max).contains(&d) => Ok(Range {
                sensor,
                distance_mm: d,
                taken_at,
            }),
            Echo::Range(d) => Err(error(
                ErrorKind::InvalidData,
                format!("range finder {sensor}: {d:.0} mm is outside {min}..{max} mm"),
            )),
            Echo::Silent => Err(error(
                ErrorKind::Timeout,
                format!("range finder {sensor}: no echo"),
            )),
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

    /// The bumpers as the runtime reads them (contacts and injected presses).
    pub fn bumpers(&self) -> BumperState {
        self.link.shared_at(Instant::now(), |s| s.bumpers())
    }

    /// Injects a fault now; it replaces any fault of the same kind on the same part.
    pub fn inject(&self, fault: SimFault) {
        tracing::info!(?fault, "sim fault injected");
        self.link
            .shared_at(Instant::now(), |s| s.faults.inject(fault));
        self.link.changed.notify_waiters();
    }

    /// Clears the injected fault on the part `fault` names (scheduled faults run their course).
    pub fn clear(&self, fault: SimFault) {
        tracing::info!(?fault, "sim fault cleared");
        self.link
            .shared_at(Instant::now(), |s| s.faults.clear(&fault));
        self.link.changed.notify_waiters();
    }

    pub fn clear_faults(&self) {
        self.link
            .shared_at(Instant::now(), |s| s.faults.clear_all());
        self.link.changed.notify_waiters();
    }

    /// Makes every counter read take `delay` (zero: none), as a slow bus or a busy drive would:
    /// how tests provoke control-loop overruns.
    /// (The `delayed-counters` fault, in whole milliseconds.)
    pub fn set_counter_read_delay(&self, delay: Duration) {
        let delay_ms = u64::try_from(delay.as_millis()).unwrap_or(u64::MAX);
        let fault = SimFault::DelayedCounters { delay_ms };
        if delay_ms == 0 {
            self.clear(fault);
        } else {
            self.inject(fault);
        }
    }

    /// Runs `f` on the world at the current time, then wakes the bumper watcher, since `f` may
    /// have moved obstacles or changed the command. `f` must not call back into the simulator
    /// (the world is locked while it runs).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut SimWorld) -> R) -> R {
        let result = self.link.shared_at(Instant::now(), |s| {
            if let Some(log) = &mut s.log {
                log.replayable = false;
            }
            f(&mut s.world)
        });
        self.link.changed.notify_waiters();
        result
    }

    /// Starts recording what the devices do to the world (advances and commands), from a copy of
    /// the world as it is now; a log already running is replaced.
    pub fn start_log(&self) {
        self.link.shared_at(Instant::now(), |s| {
            s.log = Some(WorldLog {
                start: s.world.clone(),
                calls: Vec::new(),
                replayable: true,
            });
        });
    }

    /// Stops recording and returns the log (`None` if none was started).
    pub fn take_log(&self) -> Option<WorldLog> {
        self.link.shared_at(Instant::now(), |s| s.log.take())
    }

    /// The world as it is now (advanced to the present).
    pub fn world(&self) -> SimWorld {
        self.link.with(|w| w.clone())
    }
}

#[cfg(test)]
mod tests;
