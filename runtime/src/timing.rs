//! Timing of the control loop, as plain data: when the next sample is due, how late a wake-up
//! was, which cycles overran, and the latency statistics the runtime reports.
//!
//! Nothing here sleeps or reads a clock: the loop (either implementation, see
//! [`crate::actors::sampler`]) passes the instants in, so every rule is unit-tested on made-up
//! times.
//!
//! Definitions used throughout (README, status API and `bedside bench timing` use the same words):
//!
//! * **deadline**: the instant sample *k* is due, `start + k × period`;
//! * **lateness**: how long after its deadline a cycle woke up;
//! * **missed tick**: a deadline that passed entirely while the loop was still busy or asleep — it
//!   is skipped and counted, never made up by a burst of catch-up samples;
//! * **sample → command latency**: from the counters being latched to the motion stage having
//!   stepped the controller on that sample and written the command (the call returning);
//! * **overrun**: a cycle that did not finish — woke, read, and had its command written — before
//!   the next deadline (lateness + work > one period).
//!   Every overrun is counted; a run of consecutive overruns past
//!   `watchdog.overrun_limit_periods` is a [`crate::actors::Fault::Overrun`] and stops the robot.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError, TryLockError};
use std::time::Duration;
use tokio::time::Instant;

/// The deadlines of a periodic loop that skips, and counts, the ticks it could not keep.
#[derive(Debug, Clone)]
pub struct Cadence {
    period: Duration,
    next: Instant,
}

/// What one wake-up was, relative to its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// The deadline this wake-up serves.
    pub deadline: Instant,
    /// How long after `deadline` the loop woke (zero if on time or early).
    pub lateness: Duration,
    /// Deadlines after `deadline` that had already passed too: skipped, not served.
    pub missed: u64,
    /// The deadline of the next cycle, the first one after the wake-up.
    pub next_deadline: Instant,
}

impl Cadence {
    /// A cadence whose first deadline is `start`. A zero period is taken as one nanosecond so
    /// that the arithmetic never divides by zero (configuration forbids it anyway).
    pub fn new(start: Instant, period: Duration) -> Self {
        Self {
            period: period.max(Duration::from_nanos(1)),
            next: start,
        }
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    /// When the loop should wake next.
    pub fn deadline(&self) -> Instant {
        self.next
    }

    /// Records a wake-up at `now` for the current deadline and moves on to the next deadline
    /// that is still ahead of `now`, counting the ones skipped on the way (the behaviour of
    /// tokio's `MissedTickBehavior::Skip`).
    pub fn wake(&mut self, now: Instant) -> Wake {
        let deadline = self.next;
        let lateness = now.saturating_duration_since(deadline);
        // Nearly every wake is less than a period late: no 128-bit division for those.
        let missed = if lateness < self.period {
            0
        } else {
            (lateness.as_nanos() / self.period.as_nanos()) as u64
        };
        self.next = match u32::try_from(missed + 1) {
            Ok(periods) => deadline + self.period * periods,
            // Billions of periods asleep (a suspended machine): start a fresh grid.
            Err(_) => now + self.period,
        };
        Wake {
            deadline,
            lateness,
            missed,
            next_deadline: self.next,
        }
    }
}

/// Whether a cycle overran: its work did not end before the next deadline.
pub fn is_overrun(wake: &Wake, finished: Instant) -> bool {
    // With no tick missed, the deadline a period after this one is the next one.
    let due = if wake.missed == 0 {
        wake.next_deadline
    } else {
        wake.deadline + period_of(wake)
    };
    finished >= due
}

/// The period implied by a wake (its next deadline less the skipped ones).
fn period_of(wake: &Wake) -> Duration {
    let span = wake.next_deadline.saturating_duration_since(wake.deadline);
    span / u32::try_from(wake.missed + 1).unwrap_or(u32::MAX)
}

/// Counts overruns and decides when a run of them is a fault.
#[derive(Debug, Clone)]
pub struct OverrunGuard {
    limit: u32,
    consecutive: u32,
    total: u64,
}

/// The guard's verdict on one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverrunVerdict {
    /// The cycle kept its period.
    OnTime,
    /// The cycle overran; `consecutive` overruns in a row so far, still within the limit.
    Overran { consecutive: u32 },
    /// This overrun is the one that reached the limit: report the fault (once per run).
    LimitReached { consecutive: u32 },
}

impl OverrunGuard {
    /// `limit` consecutive overruns are a fault; 0 disables the fault (overruns are still counted).
    pub fn new(limit: u32) -> Self {
        Self {
            limit,
            consecutive: 0,
            total: 0,
        }
    }

    pub fn record(&mut self, overran: bool) -> OverrunVerdict {
        if !overran {
            self.consecutive = 0;
            return OverrunVerdict::OnTime;
        }
        self.total += 1;
        self.consecutive = self.consecutive.saturating_add(1);
        if self.limit != 0 && self.consecutive == self.limit {
            OverrunVerdict::LimitReached {
                consecutive: self.consecutive,
            }
        } else {
            OverrunVerdict::Overran {
                consecutive: self.consecutive,
            }
        }
    }

    pub fn total(&self) -> u64 {
        self.total
    }

    pub fn limit(&self) -> u32 {
        self.limit
    }
}

/// Percentiles of one duration statistic, in microseconds (what a person reads for these loops).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// A fixed-size histogram of durations (1 ns to 60 s, three significant digits). Recording never
/// allocates, so the loop owns one and records into it every cycle.
///
/// A value equal to the one before is only counted, and the run of them goes into the histogram
/// in one step when another value comes or the histogram is read: on a paused clock (`run
/// --fast`, the simulator's benches) every duration the loop measures is zero, and recording
/// each of them was a tenth of the runtime's own work per simulated sample. On a running clock
/// two equal nanosecond durations are rare and the check costs a comparison.
#[derive(Debug, Clone)]
pub struct DurationHistogram {
    inner: Histogram<u64>,
    /// The last value recorded (clamped, in ns) and how many times in a row, not yet in `inner`.
    run: (u64, u64),
}

const HISTOGRAM_MAX_NS: u64 = 60_000_000_000;

impl Default for DurationHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl DurationHistogram {
    pub fn new() -> Self {
        // The bounds are constants that hdrhistogram accepts; the fallback is never taken.
        let inner = Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3)
            .unwrap_or_else(|_| Histogram::new(3).expect("3 significant figures are valid"));
        Self { inner, run: (0, 0) }
    }

    /// Records `d`, clamped into the histogram's range.
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX).max(1);
        if self.run.0 == ns {
            self.run.1 += 1;
        } else {
            self.settle();
            self.run = (ns, 1);
        }
    }

    /// Puts the pending run of equal values into the histogram (reads see it either way; a
    /// reader holding the histogram mutably settles it first and saves a copy).
    pub fn settle(&mut self) {
        let (ns, count) = std::mem::take(&mut self.run);
        if count > 0 {
            // Saturating, as recording them one by one did.
            self.inner.saturating_record_n(ns, count);
        }
    }

    /// The histogram with any pending run in it.
    fn settled(&self) -> std::borrow::Cow<'_, Histogram<u64>> {
        if self.run.1 == 0 {
            std::borrow::Cow::Borrowed(&self.inner)
        } else {
            let mut inner = self.inner.clone();
            inner.saturating_record_n(self.run.0, self.run.1);
            std::borrow::Cow::Owned(inner)
        }
    }

    /// Adds every value of `other` (for medians and totals over runs).
    pub fn add(&mut self, other: &DurationHistogram) {
        self.settle();
        // Same bounds on both sides, so adding cannot fail.
        let _ = self.inner.add(&other.inner);
        if other.run.1 > 0 {
            self.inner.saturating_record_n(other.run.0, other.run.1);
        }
    }

    pub fn len(&self) -> u64 {
        self.inner.len() + self.run.1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn reset(&mut self) {
        self.inner.reset();
        self.run = (0, 0);
    }

    pub fn percentiles(&self) -> Percentiles {
        if self.is_empty() {
            return Percentiles::default();
        }
        let inner = self.settled();
        let us = |ns: u64| ns as f64 / 1000.0;
        Percentiles {
            count: inner.len(),
            p50_us: us(inner.value_at_quantile(0.5)),
            p99_us: us(inner.value_at_quantile(0.99)),
            p999_us: us(inner.value_at_quantile(0.999)),
            max_us: us(inner.max()),
        }
    }
}

/// Which implementation runs the sampler cycle (`[sampler] loop`). Read from a string so that an
/// unknown name is answered with the known ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", try_from = "String")]
pub enum LoopKind {
    /// A tokio task on the runtime's timer (millisecond granularity); the only one that runs on a
    /// paused clock.
    #[default]
    Tokio,
    /// A dedicated thread sleeping to absolute deadlines with `clock_nanosleep`.
    DedicatedThread,
}

impl LoopKind {
    pub const ALL: [LoopKind; 2] = [LoopKind::Tokio, LoopKind::DedicatedThread];
}

impl TryFrom<String> for LoopKind {
    type Error = String;

    fn try_from(name: String) -> Result<Self, Self::Error> {
        Self::ALL
            .into_iter()
            .find(|k| k.to_string() == name)
            .ok_or_else(|| {
                format!("unknown sampler loop `{name}`: expected \"tokio\" or \"dedicated-thread\"")
            })
    }
}

impl std::fmt::Display for LoopKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LoopKind::Tokio => "tokio",
            LoopKind::DedicatedThread => "dedicated-thread",
        })
    }
}

/// The loop's metrics as published (status API, shutdown summary, benchmark).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TimingSnapshot {
    #[serde(rename = "loop")]
    pub loop_kind: LoopKind,
    pub period_us: u64,
    /// Cycles run (one per sample attempted).
    pub cycles: u64,
    /// Deadlines skipped because the loop was still busy or woke too late.
    pub missed_ticks: u64,
    /// Cycles that did not finish before the next deadline (see the module docs).
    pub overruns: u64,
    /// Most requests (plans, halts) waiting for the motion stage at the end of a cycle: the depth
    /// of the only queue on the control path (samples go through a `watch`, never queued).
    pub max_request_queue: u64,
    pub lateness: Percentiles,
    pub sample_to_command: Percentiles,
    /// CPU time of the loop thread so far, where the loop has a thread of its own.
    pub loop_thread_cpu_s: Option<f64>,
}

impl TimingSnapshot {
    /// One line for logs and the shutdown summary.
    pub fn summary(&self) -> String {
        format!(
            "{} loop, period {} µs: {} cycles, {} missed ticks, {} overruns, max request queue {}; \
             lateness p50 {:.1} / p99 {:.1} / p99.9 {:.1} / max {:.1} µs; \
             sample → command p50 {:.1} / p99 {:.1} / p99.9 {:.1} / max {:.1} µs",
            self.loop_kind,
            self.period_us,
            self.cycles,
            self.missed_ticks,
            self.overruns,
            self.max_request_queue,
            self.lateness.p50_us,
            self.lateness.p99_us,
            self.lateness.p999_us,
            self.lateness.max_us,
            self.sample_to_command.p50_us,
            self.sample_to_command.p99_us,
            self.sample_to_command.p999_us,
            self.sample_to_command.max_us,
        )
    }
}

/// What one cycle contributes to the statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleRecord {
    pub lateness: Duration,
    pub missed: u64,
    /// Sample → command latency (none for a cycle without a sample).
    pub latency: Option<Duration>,
    pub overran: bool,
    /// Requests waiting for the motion stage as the cycle ended.
    pub queued: u64,
    /// How long each phase took, where the cycle got that far (indexed by [`Phase`]).
    pub phases: [Option<Duration>; PHASES],
}

/// The phases of one cycle, in the order the loop runs them. Timestamped on the control path
/// (one clock read each, recorded into fixed histograms) so that `bench timing` can say where a
/// cycle's time goes, not just how long it took.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Woke → read started: entering the cycle, serving the motion stage's inbox (safety state,
    /// requests, manual setpoints), the cadence.
    Inbox,
    /// The counter read, latch included.
    Read,
    /// Read done → command write started: plausibility checks, the controller step.
    Step,
    /// Writing the command to the motors (until the backend's call returns).
    Command,
    /// Command written → sample published (odometer, watchdog).
    Publish,
    /// Published → asleep again: recording the cycle, the thread's CPU clock, leaving the cycle.
    /// Measured up to the next sleep, so it is recorded with the next cycle.
    Tail,
}

/// How many [`Phase`]s a cycle has.
pub const PHASES: usize = 6;

impl Phase {
    pub const ALL: [Phase; PHASES] = [
        Phase::Inbox,
        Phase::Read,
        Phase::Step,
        Phase::Command,
        Phase::Publish,
        Phase::Tail,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Phase::Inbox => "wake → read started (inbox)",
            Phase::Read => "read",
            Phase::Step => "read done → write started (step)",
            Phase::Command => "command write",
            Phase::Publish => "publish",
            Phase::Tail => "published → next sleep",
        }
    }
}

/// Counters and histograms of a loop.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    cycles: u64,
    missed_ticks: u64,
    overruns: u64,
    max_queued: u64,
    lateness: DurationHistogram,
    latency: DurationHistogram,
    phases: [DurationHistogram; PHASES],
}

impl LoopStats {
    pub fn record(&mut self, c: &CycleRecord) {
        self.cycles += 1;
        self.missed_ticks += c.missed;
        self.overruns += u64::from(c.overran);
        self.max_queued = self.max_queued.max(c.queued);
        self.lateness.record(c.lateness);
        if let Some(latency) = c.latency {
            self.latency.record(latency);
        }
        for (histogram, took) in self.phases.iter_mut().zip(c.phases) {
            if let Some(took) = took {
                histogram.record(took);
            }
        }
    }

    pub fn merge(&mut self, other: &LoopStats) {
        self.cycles += other.cycles;
        self.missed_ticks += other.missed_ticks;
        self.overruns += other.overruns;
        self.max_queued = self.max_queued.max(other.max_queued);
        self.lateness.add(&other.lateness);
        self.latency.add(&other.latency);
        for (mine, theirs) in self.phases.iter_mut().zip(&other.phases) {
            mine.add(theirs);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.cycles == 0
    }

    /// Settles every histogram's pending run ([`DurationHistogram::settle`]).
    pub fn settle(&mut self) {
        self.lateness.settle();
        self.latency.settle();
        self.phases.iter_mut().for_each(DurationHistogram::settle);
    }

    /// Empties the statistics in place, keeping the histograms' memory (no allocation).
    pub fn clear(&mut self) {
        self.lateness.reset();
        self.latency.reset();
        self.phases.iter_mut().for_each(DurationHistogram::reset);
        self.cycles = 0;
        self.missed_ticks = 0;
        self.overruns = 0;
        self.max_queued = 0;
    }

    pub fn lateness(&self) -> &DurationHistogram {
        &self.lateness
    }

    pub fn latency(&self) -> &DurationHistogram {
        &self.latency
    }

    /// How long `phase` took, over the cycles that got that far.
    pub fn phase(&self, phase: Phase) -> &DurationHistogram {
        &self.phases[phase as usize]
    }

    pub fn snapshot(&self, loop_kind: LoopKind, period: Duration) -> TimingSnapshot {
        TimingSnapshot {
            loop_kind,
            period_us: period.as_micros() as u64,
            cycles: self.cycles,
            missed_ticks: self.missed_ticks,
            overruns: self.overruns,
            max_request_queue: self.max_queued,
            lateness: self.lateness.percentiles(),
            sample_to_command: self.latency.percentiles(),
            loop_thread_cpu_s: None,
        }
    }
}

/// CPU time not yet measured (a tokio loop has no thread of its own).
const NO_CPU: u64 = u64::MAX;

#[derive(Debug)]
struct SharedStats {
    stats: Mutex<LoopStats>,
    /// The loop thread's CPU time in nanoseconds, or [`NO_CPU`].
    thread_cpu_ns: AtomicU64,
    loop_kind: LoopKind,
    period: Duration,
}

/// The readers' side of a loop's statistics (status API, shutdown summary, benchmark).
#[derive(Debug, Clone)]
pub struct LoopMetrics {
    shared: Arc<SharedStats>,
}

/// The loop's side: records every cycle without ever waiting for a reader.
///
/// It only ever *tries* the lock: when a reader holds it (computing percentiles for a status
/// request), the cycle goes into a private spill that is merged at the next cycle that gets
/// the lock. So the control path is wait-free, and no cycle is lost. The spill is allocated with
/// the writer, not at the first cycle that finds the lock held: that cycle comes whenever a
/// reader first overlaps the loop, and the loop allocates nothing once running
/// (`tests/no_alloc.rs` caught a lazily allocated spill under CI's timing).
#[derive(Debug)]
pub struct MetricsWriter {
    shared: Arc<SharedStats>,
    spill: Box<LoopStats>,
}

/// A loop's metrics: the writer for the loop, the cloneable reader for everyone else.
pub fn loop_metrics(loop_kind: LoopKind, period: Duration) -> (MetricsWriter, LoopMetrics) {
    let shared = Arc::new(SharedStats {
        stats: Mutex::new(LoopStats::default()),
        thread_cpu_ns: AtomicU64::new(NO_CPU),
        loop_kind,
        period,
    });
    (
        MetricsWriter {
            shared: Arc::clone(&shared),
            spill: Box::default(),
        },
        LoopMetrics { shared },
    )
}

impl MetricsWriter {
    pub fn record(&mut self, cycle: &CycleRecord) {
        match self.shared.stats.try_lock() {
            Ok(mut stats) => {
                if !self.spill.is_empty() {
                    stats.merge(&self.spill);
                    self.spill.clear();
                }
                stats.record(cycle);
            }
            Err(TryLockError::Poisoned(poisoned)) => poisoned.into_inner().record(cycle),
            Err(TryLockError::WouldBlock) => self.spill.record(cycle),
        }
    }

    /// Publishes the loop thread's CPU time so far.
    pub fn set_thread_cpu(&self, cpu: Duration) {
        let ns = u64::try_from(cpu.as_nanos()).unwrap_or(NO_CPU - 1);
        self.shared.thread_cpu_ns.store(ns, Ordering::Relaxed);
    }
}

impl LoopMetrics {
    pub fn loop_kind(&self) -> LoopKind {
        self.shared.loop_kind
    }

    /// The statistics so far (cycles still in the writer's spill appear at its next cycle).
    pub fn stats(&self) -> LoopStats {
        let mut stats = self
            .shared
            .stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        stats.settle();
        stats.clone()
    }

    pub fn snapshot(&self) -> TimingSnapshot {
        let mut stats = self
            .shared
            .stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        stats.settle();
        let mut snapshot = stats.snapshot(self.shared.loop_kind, self.shared.period);
        drop(stats);
        snapshot.loop_thread_cpu_s = self.thread_cpu();
        snapshot
    }

    /// The loop thread's CPU time, where the loop has a thread of its own.
    pub fn thread_cpu(&self) -> Option<f64> {
        match self.shared.thread_cpu_ns.load(Ordering::Relaxed) {
            NO_CPU => None,
            ns => Some(ns as f64 / 1e9),
        }
    }

    /// Starts the statistics afresh (a benchmark discards its warm-up).
    pub fn reset(&self) {
        *self
            .shared
            .stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = LoopStats::default();
    }
}

/// The median of `values` (the mean of the middle two for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| !v.is_nan()).collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    Some(if sorted.len().is_multiple_of(2) {
        (sorted[mid - 1] + sorted[mid]) / 2.0
    } else {
        sorted[mid]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(50);

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn an_on_time_wake_serves_its_deadline_and_schedules_the_next_period() {
        let t0 = Instant::now();
        let mut c = Cadence::new(t0, P);
        let w = c.wake(t0);
        assert_eq!(w.lateness, Duration::ZERO);
        assert_eq!(w.missed, 0);
        assert_eq!(w.next_deadline, t0 + P);
        assert_eq!(c.deadline(), t0 + P);
        let w = c.wake(t0 + P + Duration::from_micros(30));
        assert_eq!(w.lateness, Duration::from_micros(30));
        assert_eq!(w.next_deadline, t0 + 2 * P);
    }

    #[test]
    fn a_wake_later_than_whole_periods_skips_and_counts_them_without_bunching() {
        let t0 = Instant::now();
        let mut c = Cadence::new(t0, P);
        c.wake(t0);
        // Due at 50 ms, woke at 175 ms: the 100 and 150 ms deadlines are gone.
        let w = c.wake(t0 + ms(175));
        assert_eq!(w.deadline, t0 + ms(50));
        assert_eq!(w.lateness, ms(125));
        assert_eq!(w.missed, 2);
        // The next deadline keeps the original grid and is in the future: no catch-up burst.
        assert_eq!(w.next_deadline, t0 + ms(200));
        assert!(w.next_deadline > t0 + ms(175));
    }

    #[test]
    fn an_early_wake_is_not_late() {
        let t0 = Instant::now() + ms(10);
        let mut c = Cadence::new(t0, P);
        let w = c.wake(t0 - Duration::from_micros(5));
        assert_eq!(w.lateness, Duration::ZERO);
        assert_eq!(w.missed, 0);
    }

    #[test]
    fn a_cycle_overruns_when_it_ends_at_or_after_the_next_deadline() {
        let t0 = Instant::now();
        let mut c = Cadence::new(t0, P);
        let w = c.wake(t0 + ms(10));
        assert!(!is_overrun(&w, t0 + ms(49)));
        assert!(is_overrun(&w, t0 + ms(50)));
        // Late by less than a period, and done in time: no overrun.
        let w = c.wake(t0 + ms(80));
        assert!(!is_overrun(&w, t0 + ms(99)));
        assert!(is_overrun(&w, t0 + ms(100)));
        // A wake later than a whole period has overrun before it starts work.
        let w = c.wake(t0 + ms(170));
        assert_eq!(w.missed, 1);
        assert!(is_overrun(&w, t0 + ms(170)));
    }

    #[test]
    fn the_guard_counts_every_overrun_and_reports_the_limit_once_per_run() {
        let mut g = OverrunGuard::new(3);
        assert_eq!(g.record(true), OverrunVerdict::Overran { consecutive: 1 });
        assert_eq!(g.record(false), OverrunVerdict::OnTime);
        assert_eq!(g.record(true), OverrunVerdict::Overran { consecutive: 1 });
        assert_eq!(g.record(true), OverrunVerdict::Overran { consecutive: 2 });
        assert_eq!(
            g.record(true),
            OverrunVerdict::LimitReached { consecutive: 3 }
        );
        assert_eq!(g.record(true), OverrunVerdict::Overran { consecutive: 4 });
        assert_eq!(g.total(), 5);
        let mut off = OverrunGuard::new(0);
        for _ in 0..10 {
            assert!(!matches!(
                off.record(true),
                OverrunVerdict::LimitReached { .. }
            ));
        }
        assert_eq!(off.total(), 10);
    }

    #[test]
    fn percentiles_come_from_the_recorded_durations() {
        let mut h = DurationHistogram::new();
        assert_eq!(h.percentiles(), Percentiles::default());
        for us in 1..=1000 {
            h.record(Duration::from_micros(us));
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        // Three significant digits: within 0.1 % of the exact rank.
        assert!((p.p50_us - 500.0).abs() <= 0.5, "{p:?}");
        assert!((p.p99_us - 990.0).abs() <= 1.0, "{p:?}");
        assert!((p.p999_us - 999.0).abs() <= 1.0, "{p:?}");
        assert!((p.max_us - 1000.0).abs() <= 1.0, "{p:?}");
        let mut sum = DurationHistogram::new();
        sum.add(&h);
        sum.add(&h);
        assert_eq!(sum.len(), 2000);
        // Out of range is clamped, not lost.
        h.record(Duration::from_secs(3600));
        assert_eq!(h.len(), 1001);
    }

    #[test]
    fn a_run_of_equal_durations_counts_as_recorded_one_by_one_wherever_it_is_read() {
        let values = [0, 0, 0, 5000, 5000, 0, 7, 7, 7, 7, 0, 0];
        let mut runs = DurationHistogram::new();
        let mut one_by_one = Histogram::<u64>::new_with_bounds(1, HISTOGRAM_MAX_NS, 3).unwrap();
        for (i, ns) in values.into_iter().cycle().take(1200).enumerate() {
            runs.record(Duration::from_nanos(ns));
            one_by_one.record(ns.max(1)).unwrap();
            if i % 97 == 0 {
                assert_eq!(runs.len(), one_by_one.len());
            }
        }
        let expected = |h: &Histogram<u64>| {
            [0.5, 0.99, 0.999, 1.0].map(|q| h.value_at_quantile(q) as f64 / 1000.0)
        };
        let read = |p: Percentiles| [p.p50_us, p.p99_us, p.p999_us, p.max_us];
        // Read unsettled (the pending run counted in a copy), then settled, then merged.
        assert_eq!(read(runs.percentiles()), expected(&one_by_one));
        assert_eq!(runs.percentiles().count, 1200);
        runs.settle();
        assert_eq!(read(runs.percentiles()), expected(&one_by_one));
        let mut sum = DurationHistogram::new();
        sum.record(Duration::from_nanos(3));
        sum.add(&runs);
        assert_eq!(sum.len(), 1201);
        runs.reset();
        assert!(runs.is_empty());
        assert_eq!(runs.percentiles(), Percentiles::default());
    }

    #[test]
    fn a_cycle_recorded_while_a_reader_holds_the_lock_is_spilled_not_lost() {
        let (mut writer, metrics) = loop_metrics(LoopKind::DedicatedThread, P);
        let cycle = CycleRecord {
            lateness: Duration::from_micros(20),
            latency: Some(Duration::from_micros(8)),
            overran: true,
            queued: 1,
            ..CycleRecord::default()
        };
        {
            let _reader = metrics.shared.stats.lock().unwrap();
            writer.record(&cycle);
        }
        assert_eq!(metrics.snapshot().cycles, 0, "still in the spill");
        writer.record(&CycleRecord::default());
        let s = metrics.snapshot();
        assert_eq!(s.cycles, 2);
        assert_eq!(s.overruns, 1);
        assert_eq!(s.max_request_queue, 1);
        assert_eq!(s.sample_to_command.count, 1);
        assert_eq!(s.loop_thread_cpu_s, None);
        // A second spill reuses the first one's memory and is merged the same way.
        {
            let _reader = metrics.shared.stats.lock().unwrap();
            writer.record(&cycle);
        }
        writer.record(&CycleRecord::default());
        assert_eq!(metrics.snapshot().cycles, 4);
        assert_eq!(metrics.snapshot().overruns, 2);
        writer.set_thread_cpu(Duration::from_millis(1500));
        assert_eq!(metrics.thread_cpu(), Some(1.5));
        metrics.reset();
        assert_eq!(metrics.snapshot().cycles, 0);
    }

    #[test]
    fn each_phase_is_recorded_apart_and_only_where_the_cycle_got_that_far() {
        let mut stats = LoopStats::default();
        let mut phases = [None; PHASES];
        phases[Phase::Read as usize] = Some(Duration::from_micros(3));
        phases[Phase::Publish as usize] = Some(Duration::from_micros(7));
        stats.record(&CycleRecord {
            phases,
            ..CycleRecord::default()
        });
        // A cycle whose read failed: no phase after the read.
        stats.record(&CycleRecord::default());
        assert_eq!(stats.phase(Phase::Read).len(), 1);
        assert!((stats.phase(Phase::Publish).percentiles().p50_us - 7.0).abs() < 0.01);
        assert!(stats.phase(Phase::Step).is_empty());
        let mut sum = stats.clone();
        sum.merge(&stats);
        assert_eq!(sum.phase(Phase::Read).len(), 2);
        sum.clear();
        assert!(Phase::ALL.iter().all(|&p| sum.phase(p).is_empty()));
    }

    #[test]
    fn loop_kinds_read_by_name_and_an_unknown_one_lists_the_known() {
        assert_eq!(
            LoopKind::try_from("dedicated-thread".to_string()),
            Ok(LoopKind::DedicatedThread)
        );
        assert_eq!(LoopKind::try_from("tokio".to_string()), Ok(LoopKind::Tokio));
        let e = LoopKind::try_from("threads".to_string()).unwrap_err();
        assert!(
            e.contains("threads") && e.contains("dedicated-thread"),
            "{e}"
        );
    }

    #[test]
    fn the_median_of_runs_ignores_order_and_nan() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[f64::NAN, 5.0]), Some(5.0));
    }
}
