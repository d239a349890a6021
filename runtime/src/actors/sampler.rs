//! The encoder sampler: reads both counters every period and publishes the latest sample.
//!
//! The counts are cumulative, so a consumer that skips a sample loses nothing but time
//! resolution; that is why the latest value is enough and samples go through `watch`.

use super::{Condition, Fault, FaultReporter, Sample};
use crate::hal::{CounterReading, WheelCounters};
use crate::plausibility::JumpLimit;
use std::time::Duration;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, MissedTickBehavior};

/// Subscribes to the sampler's output.
#[derive(Debug, Clone)]
pub struct SamplerHandle {
    samples: watch::Receiver<Option<Sample>>,
}

impl SamplerHandle {
    pub fn subscribe(&self) -> watch::Receiver<Option<Sample>> {
        self.samples.clone()
    }

    pub fn latest(&self) -> Option<Sample> {
        *self.samples.borrow()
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

/// What the sampler checks each reading against, and where it says whether the counters are
/// healthy right now.
#[derive(Debug)]
pub struct SamplerChecks {
    pub jump: JumpLimit,
    /// `Some` while reads fail or the counters read implausibly (the watchdog refuses a reset
    /// until it is `None` again).
    pub condition: watch::Sender<Condition>,
}

/// Starts the sampler task, publishing on `tx`.
pub fn spawn_sampler(
    mut counters: Box<dyn WheelCounters>,
    period: Duration,
    faults: FaultReporter,
    checks: SamplerChecks,
    tx: watch::Sender<Option<Sample>>,
) -> (SamplerHandle, JoinHandle<()>) {
    let rx = tx.subscribe();
    let task = tokio::spawn(async move {
        let mut ticks = tokio::time::interval(period);
        // A late tick is taken late and the missed ones are counted, never bunched up.
        ticks.set_missed_tick_behavior(MissedTickBehavior::Skip);
        let mut seq = 0_u64;
        let mut missed = 0_u64;
        let mut expected: Option<Instant> = None;
        let mut accepted: Option<CounterReading> = None;
        loop {
            let tick = ticks.tick().await;
            if let Some(expected) = expected {
                let late_periods =
                    tick.saturating_duration_since(expected).as_nanos() / period.as_nanos().max(1);
                missed += late_periods as u64;
            }
            expected = Some(tick + period);
            let reading = counters
                .read()
                .await
                .map_err(Fault::Backend)
                .and_then(|reading| {
                    plausible(&checks.jump, accepted.as_ref(), &reading, period).map(|()| reading)
                });
            match reading {
                Ok(reading) => {
                    checks.condition.send_if_modified(|c| c.take().is_some());
                    accepted = Some(reading);
                    seq += 1;
                    let sample = Sample {
                        seq,
                        counts: reading.counts,
                        taken_at: reading.taken_at,
                        missed_ticks: missed,
                    };
                    if tx.send(Some(sample)).is_err() {
                        break; // nobody listens any more
                    }
                }
                Err(fault) => {
                    // Report the first fault of a run (the watchdog has latched it); a bad
                    // reading is never published, so odometry and control never see it.
                    let first = checks.condition.borrow().is_none();
                    checks.condition.send_replace(Some(fault.clone()));
                    if first {
                        faults.report(fault);
                    }
                }
            }
        }
    });
    (SamplerHandle { samples: rx }, task)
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
