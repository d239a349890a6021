//! The machine's floor: a bare absolute-sleep loop that does nothing but record how late it woke
//! (the method of `cyclictest`, rt-tests), under the same realtime options as the dedicated
//! control thread.
//!
//! Run beside the control loop in the same benchmark, it separates what the host costs (the
//! floor: the same sleeps with no work) from what the loop adds; a ratio to it means something on
//! any machine, an absolute microsecond figure only on the one it was taken on.

use super::control_thread::{MonotonicClock, RealtimeConfig, RealtimeReport, apply_realtime};
use crate::timing::{DurationHistogram, Percentiles};
use std::time::Duration;
use tokio::time::Instant;

/// What one floor run measured.
#[derive(Debug, Clone)]
pub struct FloorRun {
    pub lateness: Percentiles,
    /// Deadlines that passed entirely while the loop was asleep or preempted (skipped, as the
    /// control loop skips them).
    pub missed: u64,
    pub realtime: RealtimeReport,
}

/// Sleeps to `duration / period` absolute deadlines on a thread of its own with `options`
/// applied, and returns its wake-up lateness. Blocking for `duration`.
pub fn measure_floor(
    period: Duration,
    options: RealtimeConfig,
    duration: Duration,
) -> Result<FloorRun, std::io::Error> {
    if period.is_zero() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the floor loop needs a period above zero",
        ));
    }
    let thread = std::thread::Builder::new()
        .name("bedside-floor".into())
        .spawn(move || {
            let realtime = apply_realtime(options);
            // Made before the loop: recording into it never allocates.
            let mut lateness = DurationHistogram::new();
            let clock = MonotonicClock::now();
            let start = Instant::now();
            let end = start + duration;
            let mut deadline = start + period;
            let mut missed = 0;
            while deadline <= end {
                if !options.wake_ahead.is_zero() {
                    clock.sleep_until(deadline.checked_sub(options.wake_ahead).unwrap_or(deadline));
                }
                clock.sleep_until(deadline);
                let woke = Instant::now();
                lateness.record(woke.saturating_duration_since(deadline));
                deadline += period;
                // A wake-up more than a period late skips the deadlines already past — only
                // those within the run: the last wake-up may come after its end.
                while deadline <= woke.min(end) {
                    deadline += period;
                    missed += 1;
                }
            }
            FloorRun {
                lateness: lateness.percentiles(),
                missed,
                realtime,
            }
        })?;
    thread
        .join()
        .map_err(|_| std::io::Error::other("the floor loop's thread panicked"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floor_records_one_lateness_per_deadline() {
        let run = measure_floor(
            Duration::from_millis(2),
            RealtimeConfig::default(),
            Duration::from_millis(40),
        )
        .expect("the floor loop runs");
        // 20 deadlines in 40 ms; each either recorded or counted as missed (a loaded host).
        assert_eq!(run.lateness.count + run.missed, 20, "{run:?}");
        assert!(run.lateness.count > 0);
        assert!(run.lateness.max_us >= run.lateness.p50_us);
    }

    #[test]
    fn a_zero_period_is_refused() {
        let err = measure_floor(Duration::ZERO, RealtimeConfig::default(), Duration::ZERO)
            .expect_err("refused");
        assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
    }
}
