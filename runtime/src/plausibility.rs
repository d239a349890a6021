//! Is the encoder data physically possible? Two checks the watchdog's faults come from, pure:
//!
//! * a **counter jump**: between two samples a wheel cannot travel more than its top speed allows
//!   (garbage on the bus, a counter chip reset, a bit flip);
//! * a **stall**: a wheel commanded to move whose counter has not changed for a configured time
//!   (a blocked wheel, a dead encoder, a broken wire).

use crate::hal::DriveCommand;
use crate::wheels::{Wheel, WheelPair};
use std::time::Duration;
use tokio::time::Instant;

/// The largest change of a counter between two samples that is physically possible.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpLimit {
    pub max_pulses: i64,
}

impl JumpLimit {
    /// Full drive speed over one period, times `margin` (loaded-free wheels, a late sample), plus
    /// two pulses of quantisation.
    pub fn new(
        full_command_speed_mm_s: f64,
        period: Duration,
        mm_per_pulse: f64,
        margin: f64,
    ) -> Self {
        let pulses = full_command_speed_mm_s * period.as_secs_f64() / mm_per_pulse * margin;
        Self {
            max_pulses: pulses.ceil() as i64 + 2,
        }
    }

    /// The first wheel whose counter moved further than possible in `periods` sample periods
    /// (more than one when samples were missed), with the change.
    pub fn check(
        &self,
        before: WheelPair<i64>,
        now: WheelPair<i64>,
        periods: u64,
    ) -> Option<(Wheel, i64)> {
        let limit = self.max_pulses.saturating_mul(periods.max(1) as i64);
        let change = now.zip_with(before, |n, b| n.saturating_sub(b));
        Wheel::BOTH
            .into_iter()
            .find(|w| change.get(*w).saturating_abs() > limit)
            .map(|w| (w, *change.get(w)))
    }
}

/// Watches for a wheel that is driven but does not turn.
#[derive(Debug, Clone)]
pub struct StallMonitor {
    after: Duration,
    /// Commands at or below this (of full drive) may legitimately not move a wheel (friction).
    min_command: f64,
    /// Per wheel: the counts and time since which it has been driven without moving.
    since: WheelPair<Option<(i64, Instant)>>,
}

impl StallMonitor {
    pub fn new(after: Duration, min_command: f64) -> Self {
        Self {
            after,
            min_command,
            since: WheelPair::splat(None),
        }
    }

    /// One sample with the command in force over it. Returns the stalled wheel and for how long
    /// it has been stalled, once that reaches the bound.
    pub fn observe(
        &mut self,
        command: WheelPair<DriveCommand>,
        counts: WheelPair<i64>,
        at: Instant,
    ) -> Option<(Wheel, Duration)> {
        let mut stalled = None;
        for wheel in Wheel::BOTH {
            let drive = command.get(wheel).fraction().abs();
            let count = *counts.get(wheel);
            let since = self.since.get_mut(wheel);
            // The clock starts under a real command and keeps running while the wheel is still
            // driven at all: the controller weakening its command on a wheel that does not
            // turn (the coupling holding the other wheel back) must not hide the stall.
            *since = match *since {
                Some((c, t)) if drive > 0.0 && c == count => Some((c, t)),
                _ if drive > self.min_command => Some((count, at)),
                _ => None,
            };
            if let Some((_, t)) = *since {
                let stalled_for = at.saturating_duration_since(t);
                if stalled_for >= self.after && stalled.is_none() {
                    stalled = Some((wheel, stalled_for));
                }
            }
        }
        stalled
    }

    /// Forget any history (the motors were stopped).
    pub fn reset(&mut self) {
        self.since = WheelPair::splat(None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_jump_limit_follows_speed_period_and_missed_samples() {
        let limit = JumpLimit::new(500.0, Duration::from_millis(50), 2.0, 2.0);
        assert_eq!(limit.max_pulses, 27); // 12.5 pulses × 2, rounded up, + 2
        let zero = WheelPair::splat(0);
        assert_eq!(limit.check(zero, WheelPair::new(27, -27), 1), None);
        assert_eq!(
            limit.check(zero, WheelPair::new(3, -28), 1),
            Some((Wheel::Right, -28))
        );
        // Two periods since the last sample: twice as far is possible.
        assert_eq!(limit.check(zero, WheelPair::new(50, 0), 2), None);
        assert_eq!(
            limit.check(zero, WheelPair::new(i64::MAX, 0), 1),
            Some((Wheel::Left, i64::MAX))
        );
    }

    #[test]
    fn a_driven_wheel_that_does_not_turn_is_a_stall_after_the_bound() {
        let t0 = Instant::now();
        let ms = |n| t0 + Duration::from_millis(n);
        let mut m = StallMonitor::new(Duration::from_millis(500), 0.05);
        let drive = WheelPair::splat(DriveCommand::new(0.3));
        // The right wheel turns, the left does not.
        for (i, t) in (0..=450).step_by(50).enumerate() {
            assert_eq!(
                m.observe(drive, WheelPair::new(10, i as i64 * 5), ms(t)),
                None,
                "at {t} ms"
            );
        }
        assert_eq!(
            m.observe(drive, WheelPair::new(10, 100), ms(500)),
            Some((Wheel::Left, Duration::from_millis(500)))
        );
    }

    #[test]
    fn a_wheel_at_rest_or_under_a_weak_command_is_not_stalled() {
        let t0 = Instant::now();
        let mut m = StallMonitor::new(Duration::from_millis(100), 0.05);
        let weak = WheelPair::splat(DriveCommand::new(0.04));
        for t in (0..1000).step_by(50) {
            assert_eq!(
                m.observe(weak, WheelPair::splat(0), t0 + Duration::from_millis(t)),
                None
            );
            assert_eq!(
                m.observe(
                    WheelPair::splat(DriveCommand::STOP),
                    WheelPair::splat(0),
                    t0 + Duration::from_millis(t)
                ),
                None
            );
        }
        // Moving resets the clock.
        let drive = WheelPair::splat(DriveCommand::new(0.5));
        assert_eq!(m.observe(drive, WheelPair::splat(0), t0), None);
        assert_eq!(
            m.observe(drive, WheelPair::splat(1), t0 + Duration::from_millis(90)),
            None
        );
        assert_eq!(
            m.observe(drive, WheelPair::splat(1), t0 + Duration::from_millis(150)),
            None
        );
        assert!(
            m.observe(drive, WheelPair::splat(1), t0 + Duration::from_millis(190))
                .is_some()
        );
    }
}
