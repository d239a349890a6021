//! The encoder sampler: reads both counters every period, hands the sample to the motion stage
//! and publishes it.
//!
//! The counts are cumulative, so a consumer that skips a sample loses nothing but time
//! resolution; that is why the latest value is enough and samples go through `watch`.
//!
//! One `SamplerCycle` — wake, read, check, step the controller and write the command
//! (`Motion::on_sample`, a direct call: no hand-over to another task between a sample and its
//! command), publish, record the timing — serves both loop implementations: [`spawn_sampler`]
//! runs it as a tokio task sleeping on the runtime's timer, [`super::control_thread`] on a thread
//! of its own sleeping to absolute deadlines. Between cycles the loop serves the motion stage's
//! inbox (requests, manual setpoints, the safety state). Only the sleeping differs.

use super::motion::Motion;
use super::{Condition, Fault, FaultReporter, Sample};
use crate::hal::{CounterReading, WheelCounters};
use crate::plausibility::JumpLimit;
use crate::record_tap::{LoopRecord, RecordTap};
use crate::timing::{
    Cadence, CycleRecord, LoopKind, LoopMetrics, MetricsWriter, OverrunGuard, OverrunVerdict,
    Phase, is_overrun, loop_metrics,
};
use std::ops::ControlFlow;
use std::pin::Pin;
use std::time::Duration;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, Sleep};

/// Subscribes to the sampler's output and its timing.
#[derive(Debug, Clone)]
pub struct SamplerHandle {
    samples: watch::Receiver<Option<Sample>>,
    metrics: LoopMetrics,
}

impl SamplerHandle {
    pub(crate) fn new(samples: watch::Receiver<Option<Sample>>, metrics: LoopMetrics) -> Self {
        Self { samples, metrics }
    }

    pub fn subscribe(&self) -> watch::Receiver<Option<Sample>> {
        self.samples.clone()
    }

    pub fn latest(&self) -> Option<Sample> {
        *self.samples.borrow()
    }

    /// The loop's lateness, latency and overrun statistics.
    pub fn metrics(&self) -> &LoopMetrics {
        &self.metrics
    }
}

/// The channel samples are published on. Made apart from the sampler so that the watchdog can
/// subscribe before the sampler (which needs the watchdog's reporter) starts.
pub fn sample_channel() -> (
    watch::Sender<Option<Sample>>,
    watch::Receiver<Option<Sample>>,
) {
    watch::channel(None)
}

/// How the sampler runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerConfig {
    pub period: Duration,
    /// Consecutive overruns that are a [`Fault::Overrun`] (0: never a fault, still counted).
    pub overrun_limit: u32,
}

/// What the sampler checks each reading against, and where it says whether the counters are
/// healthy right now.
#[derive(Debug)]
pub struct SamplerChecks {
    pub jump: JumpLimit,
    /// `Some` while reads fail or the counters read implausibly (the watchdog refuses a reset
    /// until it is `None` again).
    pub condition: watch::Sender<Condition>,
}

/// What a control loop is made of, whichever implementation runs it.
pub struct LoopParts {
    pub counters: Box<dyn WheelCounters>,
    pub checks: SamplerChecks,
    pub config: SamplerConfig,
    pub faults: FaultReporter,
    /// Where the samples are published (after their command is written).
    pub samples: watch::Sender<Option<Sample>>,
    /// The stage each sample is handed to: the controller and the motors.
    pub motion: Motion,
    /// The flight recorder's tap (`--record`): each cycle's record, pushed without waiting.
    pub record: Option<RecordTap>,
}

/// The sampler's state between cycles, whichever loop drives it.
pub(crate) struct SamplerCycle {
    counters: Box<dyn WheelCounters>,
    checks: SamplerChecks,
    /// The last reading published: what the next one must be physically reachable from.
    accepted: Option<CounterReading>,
    faults: FaultReporter,
    tx: watch::Sender<Option<Sample>>,
    /// The stage each sample is handed to: the controller and the motors.
    motion: Motion,
    cadence: Cadence,
    overruns: OverrunGuard,
    metrics: MetricsWriter,
    seq: u64,
    missed: u64,
    /// When the last sample was published, and the time from then to the loop's next sleep
    /// (the [`Phase::Tail`] of the last cycle, recorded with the next one).
    published_at: Option<Instant>,
    tail: Option<Duration>,
    record: Option<RecordTap>,
}

impl SamplerCycle {
    /// A cycle whose first deadline is now.
    pub(crate) fn new(parts: LoopParts, loop_kind: LoopKind) -> (Self, LoopMetrics) {
        let LoopParts {
            counters,
            checks,
            config,
            faults,
            samples: tx,
            motion,
            record,
        } = parts;
        let (metrics, reader) = loop_metrics(loop_kind, config.period);
        let start = Instant::now();
        let cycle = Self {
            counters,
            checks,
            accepted: None,
            faults,
            tx,
            motion,
            cadence: Cadence::new(start, config.period),
            overruns: OverrunGuard::new(config.overrun_limit),
            metrics,
            seq: 0,
            missed: 0,
            published_at: None,
            tail: None,
            record,
        };
        (cycle, reader)
    }

    /// When the next cycle is due.
    pub(crate) fn deadline(&self) -> Instant {
        self.cadence.deadline()
    }

    /// Serves the motion stage's inbox until the next cycle is due on `timer` (the tokio loop's
    /// one timer, moved to each deadline: one registration per cycle). Breaks when the motion
    /// stage has ended.
    async fn serve_until_due(&mut self, mut timer: Pin<&mut Sleep>) -> ControlFlow<()> {
        let deadline = self.cadence.deadline();
        if timer.deadline() != deadline {
            timer.as_mut().reset(deadline);
        }
        self.motion.serve_until(timer).await
    }

    /// Serves whatever the motion stage has been sent, without waiting (the dedicated thread,
    /// between its sleeps). Breaks when the motion stage has ended.
    pub(crate) async fn serve_pending(&mut self) -> ControlFlow<()> {
        self.motion.serve_until(std::future::ready(())).await
    }

    pub(crate) fn metrics(&self) -> &MetricsWriter {
        &self.metrics
    }

    /// The loop is about to sleep: ends the last cycle's [`Phase::Tail`].
    pub(crate) fn going_to_sleep(&mut self, now: Instant) {
        if let Some(published) = self.published_at.take() {
            self.tail = Some(now.saturating_duration_since(published));
        }
    }

    /// Runs the cycle due at the current deadline, having woken at `woke`. Breaks when nobody
    /// listens to the samples any more.
    pub(crate) async fn run(&mut self, woke: Instant) -> ControlFlow<()> {
        let wake = self.cadence.wake(woke);
        self.missed += wake.missed;
        let mut record = CycleRecord {
            lateness: wake.lateness,
            missed: wake.missed,
            ..CycleRecord::default()
        };
        let mut phase = |p: Phase, took: Duration| record.phases[p as usize] = Some(took);
        if let Some(tail) = self.tail.take() {
            phase(Phase::Tail, tail);
        }
        let period = self.cadence.period();
        let read_started = Instant::now();
        phase(Phase::Inbox, read_started.saturating_duration_since(woke));
        // The motion stage goes on serving its inbox while the read is outstanding: a read that
        // hangs (a stuck bus) must not delay a stop.
        let read = self.counters.read();
        let ControlFlow::Continue(reading) = self.motion.serve_until(read).await else {
            return ControlFlow::Break(());
        };
        let read_done = Instant::now();
        phase(Phase::Read, read_done - read_started);
        let reading = reading.map_err(Fault::Backend).and_then(|reading| {
            plausible(&self.checks.jump, self.accepted.as_ref(), &reading, period).map(|()| reading)
        });
        match reading {
            Ok(reading) => {
                self.checks
                    .condition
                    .send_if_modified(|c| c.take().is_some());
                self.seq += 1;
                let mut sample = Sample {
                    seq: self.seq,
                    counts: reading.counts,
                    taken_at: reading.taken_at,
                    since_previous: self.accepted.map_or(Duration::ZERO, |last| {
                        reading.taken_at.saturating_duration_since(last.taken_at)
                    }),
                    missed_ticks: self.missed,
                    speed_bound_mm_s: 0.0,
                };
                self.accepted = Some(reading);
                // Stepped before it is published: the command goes out first, odometry and the
                // watchdog see the sample after.
                self.motion.on_sample(sample).await;
                sample.speed_bound_mm_s = self.motion.speed_bound_mm_s();
                let done = Instant::now();
                let write_started = self.motion.take_write_started().unwrap_or(done);
                phase(
                    Phase::Step,
                    write_started.saturating_duration_since(read_done),
                );
                phase(
                    Phase::Command,
                    done.saturating_duration_since(write_started),
                );
                record.latency = Some(done.saturating_duration_since(sample.taken_at));
                record.queued = self.motion.queued_requests() as u64;
                record.overran = is_overrun(&wake, done);
                self.judge(record.overran);
                if let Some(tap) = &mut self.record {
                    tap.push(LoopRecord {
                        seq: sample.seq,
                        taken_at: tap.since_epoch(sample.taken_at),
                        counts: sample.counts,
                        lateness: wake.lateness,
                        since_previous: sample.since_previous,
                        missed_ticks: sample.missed_ticks,
                        step: self.motion.trace(),
                    });
                }
                if self.tx.send(Some(sample)).is_err() {
                    self.motion.stop("nobody reads the samples").await;
                    return ControlFlow::Break(());
                }
                let published = Instant::now();
                phase(Phase::Publish, published - done);
                self.published_at = Some(published);
            }
            Err(fault) => {
                // Report the first fault of a run (the watchdog has latched it); a bad reading is
                // never published, so odometry and control never see it. A cycle without a
                // sample is the backend's fault, not a timing one: not judged as an overrun.
                let first = self.checks.condition.borrow().is_none();
                self.checks.condition.send_replace(Some(fault.clone()));
                if first {
                    self.faults.report(fault);
                }
            }
        }
        self.metrics.record(&record);
        ControlFlow::Continue(())
    }

    fn judge(&mut self, overran: bool) {
        if let OverrunVerdict::LimitReached { consecutive } = self.overruns.record(overran) {
            self.faults.report(Fault::Overrun {
                consecutive,
                limit: self.overruns.limit(),
            });
        }
    }
}

/// Starts the control loop as a tokio task (`[sampler] loop = "tokio"`): samples handed to
/// `motion`, then published on `tx`.
///
/// A late tick is taken late and the missed ones are counted, never bunched up (the task
/// sleeps to the cadence's next deadline, which always lies ahead).
pub fn spawn_sampler(parts: LoopParts) -> (SamplerHandle, JoinHandle<()>) {
    let rx = parts.samples.subscribe();
    let (mut cycle, metrics) = SamplerCycle::new(parts, LoopKind::Tokio);
    let task = tokio::spawn(async move {
        let mut timer = std::pin::pin!(tokio::time::sleep_until(cycle.deadline()));
        while cycle.serve_until_due(timer.as_mut()).await.is_continue()
            && cycle.run(Instant::now()).await.is_continue()
        {
            cycle.going_to_sleep(Instant::now());
        }
    });
    (SamplerHandle::new(rx, metrics), task)
}

/// Whether `reading` could follow the last accepted one: no counter moved further than the
/// wheels can in the time between them.
fn plausible(
    limit: &JumpLimit,
    accepted: Option<&CounterReading>,
    reading: &CounterReading,
    period: Duration,
) -> Result<(), Fault> {
    let Some(last) = accepted else {
        return Ok(());
    };
    let elapsed = reading.taken_at.saturating_duration_since(last.taken_at);
    let periods = (elapsed.as_secs_f64() / period.as_secs_f64())
        .ceil()
        .max(1.0) as u64;
    match limit.check(last.counts, reading.counts, periods) {
        None => Ok(()),
        Some((wheel, pulses)) => Err(Fault::CounterJump {
            wheel,
            pulses,
            limit: limit.max_pulses.saturating_mul(periods as i64),
        }),
    }
}
