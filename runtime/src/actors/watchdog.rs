//! The collision watchdog: latches a fault — and so stops the motors through the motion actor,
//! and makes a protective stop of the motion authority — when a bumper closes, when any actor
//! reports a backend error, or when samples stop arriving for longer than the robot may travel
//! blind.
//!
//! Other actors detect the faults they are placed to see — the sampler a failing or implausible
//! counter read, the motion actor a stalled wheel or a silent drive — and report them here.
//!
//! A latched fault is cleared only by an explicit [`WatchdogHandle::reset`], and not while its
//! cause is still present (a bumper still closed, samples still missing, a condition another
//! actor still observes).

use super::{Condition, Fault, FaultReporter, Safety, Sample};
use crate::hal::{BumperState, Bumpers};
use futures_util::StreamExt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// Why a reset was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResetRefused {
    #[error("the cause is still present: {0}")]
    CauseStillPresent(Fault),
    #[error("the watchdog is not running")]
    Stopped,
}

enum Request {
    Reset(oneshot::Sender<Result<(), ResetRefused>>),
}

#[derive(Debug, Clone)]
pub struct WatchdogHandle {
    safety: watch::Receiver<Safety>,
    reporter: FaultReporter,
    requests: mpsc::Sender<Request>,
    bumpers: BumperWatch,
}

/// A change of the bumpers as the watchdog read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BumperChange {
    pub state: BumperState,
    pub at: Instant,
}

/// How many bumper changes a slow subscriber may fall behind by before it misses some.
const BUMPER_CHANGES: usize = 64;

/// The bumpers' state as last read, and every change, for whoever watches them (the flight
/// recorder): sent before the fault a press latches, never waiting.
#[derive(Debug, Clone)]
struct BumperWatch {
    closed_mask: Arc<AtomicU32>,
    changes: broadcast::Sender<BumperChange>,
}

impl BumperWatch {
    fn new() -> Self {
        BumperWatch {
            closed_mask: Arc::new(AtomicU32::new(0)),
            changes: broadcast::channel(BUMPER_CHANGES).0,
        }
    }

    fn read(&self, state: BumperState) {
        self.closed_mask.store(state.closed_mask, Ordering::Release);
        // No subscriber (no recording): nobody to tell.
        let _ = self.changes.send(BumperChange {
            state,
            at: Instant::now(),
        });
    }
}

impl std::fmt::Debug for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Reset")
    }
}

impl WatchdogHandle {
    pub fn safety(&self) -> Safety {
        self.safety.borrow().clone()
    }

    pub fn subscribe(&self) -> watch::Receiver<Safety> {
        self.safety.clone()
    }

    /// The bumpers as last read, and every change from now on. (Subscribed before the state is
    /// read: a change in between is in both, never in neither.)
    pub fn subscribe_bumpers(&self) -> (BumperState, broadcast::Receiver<BumperChange>) {
        let changes = self.bumpers.changes.subscribe();
        let closed_mask = self.bumpers.closed_mask.load(Ordering::Acquire);
        (BumperState { closed_mask }, changes)
    }

    /// For actors and backends that detect a fault themselves.
    pub fn reporter(&self) -> FaultReporter {
        self.reporter.clone()
    }

    /// Clears a latched fault if its cause has gone.
    pub async fn reset(&self) -> Result<(), ResetRefused> {
        let (tx, rx) = oneshot::channel();
        self.requests
            .send(Request::Reset(tx))
            .await
            .map_err(|_| ResetRefused::Stopped)?;
        rx.await.map_err(|_| ResetRefused::Stopped)?
    }
}

/// When missing samples stop the robot. The bound is a *distance*: how far the robot can have
/// moved since the last sample it knows of, not how long it has been — a robot at walking speed
/// may miss a few samples to a scheduling hiccup without having moved far, a robot at rest may
/// miss many, and a fast one few.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaleBounds {
    /// The farthest the robot may travel without a fresh counter sample (mm).
    pub blind_travel_mm: f64,
    /// Never stale sooner than this after the last sample (a late sample is not yet a fault).
    pub floor: Duration,
    /// Stale this long after the last sample however slowly the robot moves (a robot at rest
    /// whose counters fell silent is still a broken robot).
    pub silent_after: Duration,
    /// The loop's period: a watchdog that itself woke more than half of one late was starved
    /// with the rest of the process.
    pub period: Duration,
}

impl StaleBounds {
    /// How long after `sample` it goes stale: the blind travel at the sample's speed bound,
    /// within the floor and the silence bound.
    pub fn allowance(&self, sample: &Sample) -> Duration {
        let speed = sample.speed_bound_mm_s;
        let blind = if speed > 0.0 && speed.is_finite() {
            Duration::try_from_secs_f64(self.blind_travel_mm / speed).unwrap_or(self.silent_after)
        } else {
            self.silent_after
        };
        blind.clamp(self.floor, self.silent_after.max(self.floor))
    }

    /// The distance `sample`'s speed bound covers in `age`.
    fn blind_mm(sample: &Sample, age: Duration) -> f64 {
        sample.speed_bound_mm_s.max(0.0) * age.as_secs_f64()
    }
}

/// When samples count as stale.
#[derive(Debug, Clone)]
pub struct WatchdogConfig {
    pub stale: StaleBounds,
}

/// When the latest sample goes stale (before any, `silent_after` past the start).
fn stale_at(latest: Option<Sample>, since: Instant, bounds: &StaleBounds) -> Instant {
    match latest {
        Some(s) => s.taken_at.max(since) + bounds.allowance(&s),
        None => since + bounds.silent_after,
    }
}

/// What the samples say at `now`, woken `lateness` after the check was due.
#[derive(Debug, Clone, PartialEq)]
enum Staleness {
    Fresh,
    /// The check itself woke late: the whole process was starved, and the sampler's own tick is
    /// as late. Looked at again a period later, when it has had its turn.
    LateWake,
    Stale(Fault),
}

fn judge(
    latest: Option<Sample>,
    since: Instant,
    now: Instant,
    lateness: Duration,
    bounds: &StaleBounds,
) -> Staleness {
    let Some(sample) = latest else {
        let age = now.saturating_duration_since(since);
        return if age >= bounds.silent_after {
            Staleness::Stale(Fault::StaleSamples {
                age_ms: age.as_millis() as u64,
                blind_mm: 0.0,
                bound_mm: bounds.blind_travel_mm,
            })
        } else {
            Staleness::Fresh
        };
    };
    // A sample that came after a gap tells how far the robot went blind in it: past the bound
    // is a stop, however the gap came about.
    let gap_mm = StaleBounds::blind_mm(&sample, sample.since_previous);
    if sample.since_previous > bounds.floor && gap_mm > bounds.blind_travel_mm {
        return Staleness::Stale(Fault::BlindTravel {
            gap_ms: sample.since_previous.as_millis() as u64,
            travelled_mm: gap_mm,
            bound_mm: bounds.blind_travel_mm,
        });
    }
    let age = now.saturating_duration_since(sample.taken_at.max(since));
    let allowance = bounds.allowance(&sample);
    if age < allowance {
        return Staleness::Fresh;
    }
    // Woken late, and not yet twice past the bound: give the sampler its turn first.
    if lateness > bounds.period / 2 && age < allowance * 2 {
        return Staleness::LateWake;
    }
    Staleness::Stale(Fault::StaleSamples {
        age_ms: age.as_millis() as u64,
        blind_mm: StaleBounds::blind_mm(&sample, age),
        bound_mm: bounds.blind_travel_mm,
    })
}

/// `conditions`: the causes other actors observe (the sampler's counters, the motion actor's
/// drives), consulted before a reset.
///
/// Staleness is checked on a timer, not on every sample: the timer is set to when the latest
/// sample known would be stale ([`StaleBounds::allowance`]); when it fires, a newer sample moves
/// it on, and none means the samples are stale — unless the timer itself woke late, which means
/// the process (not the counters) was held up: then the sampler gets a period to deliver, and
/// the distance the robot went blind in the gap decides.
pub fn spawn_watchdog(
    config: WatchdogConfig,
    mut bumpers: Box<dyn Bumpers>,
    samples: watch::Receiver<Option<Sample>>,
    conditions: Vec<watch::Receiver<Condition>>,
) -> (WatchdogHandle, JoinHandle<()>) {
    let (safety_tx, safety_rx) = watch::channel(Safety::Clear);
    let (fault_tx, mut fault_rx) = mpsc::channel::<Fault>(16);
    let (request_tx, mut request_rx) = mpsc::channel::<Request>(4);
    let bumper_watch = BumperWatch::new();
    let watched = bumper_watch.clone();
    let bounds = config.stale;
    let task = tokio::spawn(async move {
        // The stop goes out first (the motion stage and the authority watch this); its log line
        // is written once they have had their turn (`log_after_the_stop`): writing a line can
        // block on a slow terminal or journal, and the stop must not wait for it.
        let latch = |fault: Fault| {
            let latched = safety_tx.send_if_modified(|safety| {
                if matches!(safety, Safety::Clear) {
                    *safety = Safety::Faulted {
                        fault: fault.clone(),
                        since: Instant::now(),
                    };
                    true
                } else {
                    false
                }
            });
            (latched, fault)
        };
        let log_after_the_stop = |(latched, fault): (bool, Fault)| async move {
            tokio::task::yield_now().await;
            if latched {
                tracing::error!(%fault, "fault latched: stopping");
            } else {
                tracing::warn!(%fault, "further fault while already stopped");
            }
        };
        let mut bumper_state = match bumpers.state().await {
            Ok(state) => state,
            Err(error) => {
                log_after_the_stop(latch(Fault::Backend(error))).await;
                BumperState::default()
            }
        };
        watched.read(bumper_state);
        if bumper_state.any_closed() {
            log_after_the_stop(latch(Fault::Bumper {
                switches: bumper_state,
            }))
            .await;
        }
        let started = Instant::now();
        let latest = || *samples.borrow();
        let stale_check = tokio::time::sleep_until(stale_at(latest(), started, &bounds));
        tokio::pin!(stale_check);
        // The bumpers' change future lives across loop turns (a fault or a request must not
        // restart the device's wait, which for the simulator recomputes its contact bound).
        let mut changes = std::pin::pin!(futures_util::stream::unfold(bumpers, |mut b| async {
            let change = b.next_change().await;
            Some((change, b))
        }));
        let mut bumpers_failed = false;
        loop {
            tokio::select! {
                biased;
                Some(change) = changes.next(), if !bumpers_failed => match change {
                    Ok(state) => {
                        bumper_state = state;
                        // Told before the fault it latches (the recorder's order); no I/O.
                        watched.read(state);
                        if state.any_closed() {
                            log_after_the_stop(latch(Fault::Bumper { switches: state })).await;
                        }
                    }
                    Err(error) => {
                        // A broken bumper backend is a fault; stop polling it so a dead device
                        // cannot spin this loop.
                        bumpers_failed = true;
                        log_after_the_stop(latch(Fault::Backend(error))).await;
                    }
                },
                fault = fault_rx.recv() => match fault {
                    Some(fault) => log_after_the_stop(latch(fault)).await,
                    None => break,
                },
                () = &mut stale_check => {
                    if samples.has_changed().is_err() {
                        break; // the control loop has ended, and with it the motion stage
                    }
                    let now = Instant::now();
                    let lateness = now.saturating_duration_since(stale_check.deadline());
                    match judge(latest(), started, now, lateness, &bounds) {
                        Staleness::Fresh => {
                            stale_check.as_mut().reset(stale_at(latest(), started, &bounds));
                        }
                        Staleness::LateWake => {
                            tracing::debug!(?lateness, "the watchdog woke late: the sampler gets a period");
                            stale_check.as_mut().reset(now + bounds.period);
                        }
                        Staleness::Stale(fault) => {
                            log_after_the_stop(latch(fault)).await;
                            // Re-armed a bound later, so a dead sampler does not spin this loop.
                            stale_check.as_mut().reset(now + bounds.silent_after);
                        }
                    }
                }
                request = request_rx.recv() => match request {
                    Some(Request::Reset(reply)) => {
                        let now = Instant::now();
                        let cause = if bumper_state.any_closed() {
                            Some(Fault::Bumper { switches: bumper_state })
                        } else if bumpers_failed {
                            Some(Fault::Backend(crate::hal::HalError::new(
                                crate::hal::DeviceRole::Bumpers,
                                "watchdog",
                                crate::hal::ErrorKind::NotConnected,
                                "the bumper backend failed and is no longer read",
                            )))
                        } else if let Staleness::Stale(fault) =
                            judge(latest(), started, now, Duration::ZERO, &bounds)
                        {
                            Some(fault)
                        } else {
                            conditions.iter().find_map(|c| c.borrow().clone())
                        };
                        let answer = match cause {
                            Some(fault) => Err(ResetRefused::CauseStillPresent(fault)),
                            None => {
                                safety_tx.send_replace(Safety::Clear);
                                tracing::info!("fault reset");
                                Ok(())
                            }
                        };
                        let _ = reply.send(answer);
                    }
                    None => break,
                },
            }
        }
    });
    (
        WatchdogHandle {
            safety: safety_rx,
            reporter: FaultReporter::new(fault_tx),
            requests: request_tx,
            bumpers: bumper_watch,
        },
        task,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::HalResult;
    use crate::wheels::WheelPair;

    /// Bumpers that never close.
    struct Quiet;

    #[async_trait::async_trait]
    impl Bumpers for Quiet {
        async fn state(&mut self) -> HalResult<BumperState> {
            Ok(BumperState::default())
        }
        async fn next_change(&mut self) -> HalResult<BumperState> {
            std::future::pending().await
        }
    }

    const PERIOD: Duration = Duration::from_millis(50);
    /// The robot drives at this in the tests: the 50 mm blind bound is 250 ms of it.
    const SPEED: f64 = 200.0;

    fn bounds() -> StaleBounds {
        StaleBounds {
            blind_travel_mm: 50.0,
            floor: PERIOD * 2,
            silent_after: Duration::from_secs(1),
            period: PERIOD,
        }
    }

    fn start() -> (
        WatchdogHandle,
        watch::Sender<Option<Sample>>,
        JoinHandle<()>,
    ) {
        let (tx, rx) = watch::channel(None);
        let config = WatchdogConfig { stale: bounds() };
        let (handle, task) = spawn_watchdog(config, Box::new(Quiet), rx, Vec::new());
        (handle, tx, task)
    }

    fn sample(seq: u64, taken_at: Instant, since_previous: Duration, speed: f64) -> Sample {
        Sample {
            seq,
            counts: WheelPair::splat(0),
            taken_at,
            since_previous,
            missed_ticks: 0,
            speed_bound_mm_s: speed,
        }
    }

    /// Publishes sample `seq`, taken now, with the robot at `SPEED`.
    fn publish(tx: &watch::Sender<Option<Sample>>, seq: u64, since_previous: Duration) {
        tx.send_replace(Some(sample(seq, Instant::now(), since_previous, SPEED)));
    }

    /// Publishes samples `1..=count`, one every period.
    async fn publish_every_period(tx: &watch::Sender<Option<Sample>>, count: u64) {
        for seq in 1..=count {
            publish(tx, seq, PERIOD);
            tokio::time::sleep(PERIOD).await;
        }
    }

    /// Bumpers whose changes come from a channel.
    struct Scripted(mpsc::UnboundedReceiver<BumperState>);

    #[async_trait::async_trait]
    impl Bumpers for Scripted {
        async fn state(&mut self) -> HalResult<BumperState> {
            Ok(BumperState::default())
        }
        async fn next_change(&mut self) -> HalResult<BumperState> {
            match self.0.recv().await {
                Some(state) => Ok(state),
                None => std::future::pending().await,
            }
        }
    }

    #[tokio::test(start_paused = true)]
    async fn each_bumper_change_is_told_with_its_switches_and_the_press_latches_a_fault() {
        let (press, presses) = mpsc::unbounded_channel();
        let (_samples, rx) = watch::channel(None);
        let config = WatchdogConfig { stale: bounds() };
        let (watchdog, _task) = spawn_watchdog(config, Box::new(Scripted(presses)), rx, Vec::new());
        let (now, mut changes) = watchdog.subscribe_bumpers();
        assert!(!now.any_closed());
        // The initial read, then the press of switches 0 and 2, then the release.
        let initial = changes.recv().await.expect("the initial state");
        assert_eq!(initial.state, BumperState::default());
        press
            .send(BumperState { closed_mask: 0b101 })
            .expect("send");
        let pressed = changes.recv().await.expect("the press");
        assert_eq!(pressed.state.closed().collect::<Vec<_>>(), vec![0, 2]);
        assert_eq!(watchdog.subscribe_bumpers().0, pressed.state);
        assert!(matches!(
            watchdog.safety().fault(),
            Some(Fault::Bumper { switches }) if switches.closed_mask == 0b101
        ));
        press.send(BumperState::default()).expect("send");
        let released = changes.recv().await.expect("the release");
        assert!(!released.state.any_closed());
        assert!(!watchdog.subscribe_bumpers().0.any_closed());
    }

    #[tokio::test(start_paused = true)]
    async fn samples_every_period_never_go_stale() {
        let (watchdog, tx, _task) = start();
        publish_every_period(&tx, 100).await;
        assert_eq!(watchdog.safety(), Safety::Clear);
    }

    /// Issue 25 item 11: a 150 ms hiccup at 200 mm/s moves the robot 30 mm blind, under the
    /// 50 mm bound: not a fault, where the old 100 ms bound latched one.
    #[tokio::test(start_paused = true)]
    async fn a_hiccup_within_the_blind_bound_is_no_fault() {
        let (watchdog, tx, _task) = start();
        publish_every_period(&tx, 5).await;
        tokio::time::sleep(Duration::from_millis(150) - PERIOD).await;
        publish(&tx, 6, Duration::from_millis(150));
        publish_every_period(&tx, 5).await;
        assert_eq!(watchdog.safety(), Safety::Clear);
    }

    #[tokio::test(start_paused = true)]
    async fn silence_is_latched_when_the_robot_could_have_gone_its_blind_bound() {
        let (watchdog, tx, _task) = start();
        publish_every_period(&tx, 5).await;
        // The last sample was taken one period ago; nothing more comes.
        let last = Instant::now() - PERIOD;
        let mut safety = watchdog.subscribe();
        safety
            .wait_for(|s| s.fault().is_some())
            .await
            .expect("watchdog running");
        let Safety::Faulted { fault, since } = watchdog.safety() else {
            unreachable!()
        };
        let Fault::StaleSamples { blind_mm, .. } = fault else {
            panic!("{fault:?}");
        };
        // 50 mm at 200 mm/s: 250 ms after the last sample, and not before.
        assert_eq!(since, last + Duration::from_millis(250));
        assert!((blind_mm - 50.0).abs() < 1e-6, "{blind_mm}");
        // Refused while no sample comes; accepted once they do again.
        assert!(matches!(
            watchdog.reset().await,
            Err(ResetRefused::CauseStillPresent(Fault::StaleSamples { .. }))
        ));
        publish(&tx, 6, PERIOD);
        assert_eq!(watchdog.reset().await, Ok(()));
    }

    #[tokio::test(start_paused = true)]
    async fn a_robot_at_rest_may_miss_samples_until_the_silence_bound() {
        let (watchdog, tx, _task) = start();
        let at_rest = |seq| sample(seq, Instant::now(), PERIOD, 0.0);
        tx.send_replace(Some(at_rest(1)));
        let mut safety = watchdog.subscribe();
        let early = tokio::time::timeout(Duration::from_millis(900), async {
            safety.wait_for(|s| s.fault().is_some()).await.is_ok()
        })
        .await;
        assert!(early.is_err(), "not stale before a second at rest");
        safety
            .wait_for(|s| s.fault().is_some())
            .await
            .expect("watchdog running");
        assert!(matches!(
            watchdog.safety().fault(),
            Some(Fault::StaleSamples { .. })
        ));
    }

    /// A sample after a gap in which the robot went past its blind bound (the loop could not
    /// run) is a stop, named as the overload it was.
    #[tokio::test(start_paused = true)]
    async fn a_gap_past_the_blind_bound_is_a_stop_even_when_a_sample_comes() {
        let b = bounds();
        let t0 = Instant::now();
        let late = sample(2, t0, Duration::from_millis(400), SPEED);
        let verdict = judge(Some(late), t0, t0, Duration::ZERO, &b);
        assert!(
            matches!(
                verdict,
                Staleness::Stale(Fault::BlindTravel { gap_ms: 400, .. })
            ),
            "{verdict:?}"
        );
        let fine = sample(2, t0, Duration::from_millis(200), SPEED);
        assert_eq!(
            judge(Some(fine), t0, t0, Duration::ZERO, &b),
            Staleness::Fresh
        );
    }

    /// Issue 25 item 11: the watchdog tells its own late wake (the process was held up) from
    /// silent counters: woken late, it gives the sampler a period before it judges.
    #[test]
    fn a_late_wake_gives_the_sampler_a_period_before_it_judges() {
        let b = bounds();
        let t0 = Instant::now();
        let s = sample(1, t0, PERIOD, SPEED);
        let at = t0 + Duration::from_millis(300);
        assert_eq!(
            judge(Some(s), t0, at, Duration::from_millis(50), &b),
            Staleness::LateWake
        );
        assert!(matches!(
            judge(Some(s), t0, at, Duration::ZERO, &b),
            Staleness::Stale(Fault::StaleSamples { .. })
        ));
        // Twice past the bound, a late wake is judged as it stands.
        let much_later = t0 + Duration::from_millis(600);
        assert!(matches!(
            judge(Some(s), t0, much_later, Duration::from_millis(50), &b),
            Staleness::Stale(Fault::StaleSamples { .. })
        ));
    }

    #[tokio::test(start_paused = true)]
    async fn no_sample_at_all_is_stale_from_the_silence_bound() {
        let (watchdog, _tx, _task) = start();
        let started = Instant::now();
        let mut safety = watchdog.subscribe();
        safety
            .wait_for(|s| s.fault().is_some())
            .await
            .expect("watchdog running");
        let Safety::Faulted { since, .. } = watchdog.safety() else {
            unreachable!()
        };
        assert_eq!(since, started + Duration::from_secs(1));
    }

    #[test]
    fn the_allowance_is_the_blind_bound_at_the_speed_within_floor_and_silence() {
        let b = bounds();
        let t0 = Instant::now();
        let at = |speed| b.allowance(&sample(1, t0, PERIOD, speed));
        assert_eq!(at(200.0), Duration::from_millis(250));
        assert_eq!(
            at(10_000.0),
            Duration::from_millis(100),
            "never below the floor"
        );
        assert_eq!(at(0.0), Duration::from_secs(1));
        assert_eq!(at(f64::NAN), Duration::from_secs(1));
        assert_eq!(stale_at(None, t0, &b), t0 + Duration::from_secs(1));
    }
}
