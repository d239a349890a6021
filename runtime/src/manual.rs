//! Manual driving with a joystick: the stick mapped to wheel speeds (dead zone, a low speed limit
//! for driving near a bed), and the per-wheel speed loop that turns those speeds into drive
//! commands sample by sample — through the same motion actor as the missions, so the watchdog
//! applies to manual driving too.

use crate::controller::{ControllerConfig, samples_covering};
use crate::hal::DriveCommand;
use crate::wheels::WheelPair;
use std::collections::VecDeque;

/// How stick deflection becomes motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StickMapping {
    /// Deflections below this (of full, per axis) count as zero; above it the range is rescaled
    /// so that speed still starts from zero.
    pub dead_zone: f64,
    /// Speed of the centre point at full forward deflection (mm/s).
    pub max_speed_mm_s: f64,
    /// Turn rate at full sideways deflection (rad/s).
    pub max_turn_rad_s: f64,
    pub wheel_base_mm: f64,
}

impl StickMapping {
    fn shaped(&self, value: f64) -> f64 {
        let v = if value.is_finite() {
            value.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        if v.abs() <= self.dead_zone {
            0.0
        } else {
            v.signum() * (v.abs() - self.dead_zone) / (1.0 - self.dead_zone)
        }
    }

    /// Wheel speeds (mm/s) for `forward` and `turn` (positive: to the left, counter-clockwise),
    /// each in [−1, 1]. Neither wheel exceeds the speed limit: a turn while driving slows the
    /// outer wheel rather than speeding it up.
    pub fn wheel_speeds(&self, forward: f64, turn: f64) -> WheelPair<f64> {
        let v = self.shaped(forward) * self.max_speed_mm_s;
        let w = self.shaped(turn) * self.max_turn_rad_s;
        let half = w * self.wheel_base_mm / 2.0;
        let speeds = WheelPair::new(v - half, v + half);
        let fastest = speeds.left.abs().max(speeds.right.abs());
        if fastest > self.max_speed_mm_s {
            speeds.map(|s| s * self.max_speed_mm_s / fastest)
        } else {
            speeds
        }
    }
}

/// Proportional gain of the manual speed loop: drive fraction per mm/s of speed error.
const SPEED_KP: f64 = 0.0005;
/// Integral gain: drive fraction per mm of accumulated lag (the integral of the speed error).
/// Both chosen for the simulator's motors (80 ms time constant) at 50 ms sampling, where they
/// hold a wheel under a 40 % load within the pulse quantisation of its setpoint; expressed per
/// mm/s and per mm so they keep their meaning at another sample period.
const SPEED_KI: f64 = 0.01;

/// The measured speed is the travel over the last 50 ms (one sample at the paper's period): at
/// 1 ms one 2 mm pulse in a sample would read as 2000 mm/s and the next empty sample as 0, and
/// the proportional term would chatter between full brake and push every millisecond.
const SPEED_WINDOW_S: f64 = 0.05;

/// The per-wheel speed loop for manual driving: each wheel's reference ramps toward its setpoint
/// at the controller's acceleration, and a PI loop on the measured speed adds to the feed-forward
/// command. Created afresh each time manual driving starts, so its integrators start from zero
/// (after a fault reset, too).
#[derive(Debug, Clone)]
pub struct ManualController {
    params: ControllerConfig,
    reference_mm_s: WheelPair<f64>,
    /// Integral of the speed error: how far (mm) each wheel lags its reference.
    lag_mm: WheelPair<f64>,
    /// The counts of the last samples, oldest first: the speed window, up to `window + 1` long.
    recent_counts: VecDeque<WheelPair<i64>>,
    /// Samples in [`SPEED_WINDOW_S`].
    window: usize,
}

impl ManualController {
    pub fn new(params: ControllerConfig) -> Self {
        Self {
            params,
            reference_mm_s: WheelPair::splat(0.0),
            lag_mm: WheelPair::splat(0.0),
            recent_counts: VecDeque::new(),
            window: samples_covering(SPEED_WINDOW_S, params.period_s) as usize,
        }
    }

    /// One sample: `counts` are the cumulative counters, `setpoint` the wheel speeds asked for.
    pub fn step(
        &mut self,
        counts: WheelPair<i64>,
        setpoint_mm_s: WheelPair<f64>,
    ) -> WheelPair<DriveCommand> {
        let p = self.params;
        let max_change = p.accel_mm_s2 * p.period_s;
        self.reference_mm_s = self.reference_mm_s.zip_with(setpoint_mm_s, |r, s| {
            let s = if s.is_finite() { s } else { 0.0 };
            r + (s - r).clamp(-max_change, max_change)
        });
        // The first sample has no speed measurement yet: feed-forward only. Until the window is
        // full the speed is measured over the samples there are.
        let error = match self.recent_counts.front() {
            Some(&oldest) => {
                let span_s = self.recent_counts.len() as f64 * p.period_s;
                self.reference_mm_s.zip_with(counts.since(oldest), |r, n| {
                    r - n as f64 * p.mm_per_pulse / span_s
                })
            }
            None => WheelPair::splat(0.0),
        };
        if self.recent_counts.len() == self.window {
            self.recent_counts.pop_front();
        }
        self.recent_counts.push_back(counts);
        // Anti-windup: the integral alone never asks for more than full drive.
        let limit = 1.0 / SPEED_KI;
        self.lag_mm = self
            .lag_mm
            .zip_with(error, |s, e| (s + e * p.period_s).clamp(-limit, limit));
        let (reference, lag) = (self.reference_mm_s, self.lag_mm);
        WheelPair::new(
            self.command(reference.left, error.left, lag.left),
            self.command(reference.right, error.right, lag.right),
        )
    }

    fn command(&self, reference_mm_s: f64, error_mm_s: f64, lag_mm: f64) -> DriveCommand {
        if reference_mm_s == 0.0 {
            // Asked to stand still: no integral push against a wheel at rest.
            return DriveCommand::STOP;
        }
        let feed_forward = reference_mm_s / self.params.full_command_speed_mm_s;
        let fraction = feed_forward + SPEED_KP * error_mm_s + SPEED_KI * lag_mm;
        // Never drive a wheel against its reference direction.
        let fraction = if reference_mm_s > 0.0 {
            fraction.max(0.0)
        } else {
            fraction.min(0.0)
        };
        DriveCommand::new(fraction)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerMode;

    fn mapping() -> StickMapping {
        StickMapping {
            dead_zone: 0.1,
            max_speed_mm_s: 250.0,
            max_turn_rad_s: 0.5,
            wheel_base_mm: 600.0,
        }
    }

    #[test]
    fn the_dead_zone_gives_zero_and_speed_starts_from_zero_after_it() {
        let m = mapping();
        assert_eq!(m.wheel_speeds(0.09, -0.05), WheelPair::splat(0.0));
        let just_over = m.wheel_speeds(0.11, 0.0);
        assert!(
            just_over.left > 0.0 && just_over.left < 5.0,
            "{just_over:?}"
        );
        assert_eq!(m.wheel_speeds(1.0, 0.0), WheelPair::splat(250.0));
        assert_eq!(m.wheel_speeds(f64::NAN, 0.0), WheelPair::splat(0.0));
    }

    #[test]
    fn no_wheel_exceeds_the_limit_when_turning_at_full_speed() {
        let s = mapping().wheel_speeds(1.0, 1.0);
        assert!((s.right - 250.0).abs() < 1e-9, "{s:?}");
        assert!(s.left < s.right && s.left > 0.0, "{s:?}");
        // Turning on the spot: opposite speeds.
        let spin = mapping().wheel_speeds(0.0, -1.0);
        assert!((spin.left - 150.0).abs() < 1e-9 && (spin.right + 150.0).abs() < 1e-9);
    }

    fn params() -> ControllerConfig {
        crate::controller::tests::params(ControllerMode::Independent)
    }

    #[test]
    fn the_reference_ramps_and_a_slow_wheel_is_pushed_harder() {
        let mut c = ManualController::new(params());
        let target = WheelPair::splat(200.0);
        // First sample: the reference moved by one acceleration step (15 mm/s), no more.
        let first = c.step(WheelPair::splat(0), target);
        assert!(
            (first.left.fraction() - 15.0 / 500.0).abs() < 0.01,
            "{first:?}"
        );
        let (speed, command, _) = run_loaded_plant(params(), 10.0);
        assert!(
            command.right.fraction() > command.left.fraction() * 1.4,
            "{command:?}"
        );
        assert!(
            (speed.left - 200.0).abs() < 25.0 && (speed.right - 200.0).abs() < 25.0,
            "{speed:?}"
        );
    }

    /// The same loaded plant at faster loops: both wheels still reach the setpoint, and the
    /// loaded wheel's command over the last second stays within 0.1 of drive instead of
    /// chattering between brake and push with each pulse.
    #[test]
    fn the_speed_loop_holds_its_setpoint_at_faster_periods() {
        for period_s in [0.02, 0.01, 0.001] {
            let mut p = params();
            p.period_s = period_s;
            let (speed, _, commands) = run_loaded_plant(p, 10.0);
            assert!(
                (speed.left - 200.0).abs() < 25.0 && (speed.right - 200.0).abs() < 25.0,
                "{period_s} s: {speed:?}"
            );
            let last_second = &commands[commands.len() - (1.0 / period_s) as usize..];
            let (lo, hi) = last_second
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), &u| (lo.min(u), hi.max(u)));
            assert!(hi - lo < 0.1, "{period_s} s: command between {lo} and {hi}");
        }
    }

    /// A plant whose right wheel gives only 60 % of the speed its command asks for (a load), driven
    /// at 200 mm/s for `seconds`: the integral makes up for the load, so both wheels reach the
    /// setpoint. Returns the speeds, the last command and the right wheel's command at every
    /// sample.
    fn run_loaded_plant(
        p: ControllerConfig,
        seconds: f64,
    ) -> (WheelPair<f64>, WheelPair<DriveCommand>, Vec<f64>) {
        let mut c = ManualController::new(p);
        let period_s = p.period_s;
        let target = WheelPair::splat(200.0);
        let gain = WheelPair::new(1.0, 0.6);
        // First-order motors, 80 ms time constant, exact over each sample.
        let decay = 1.0 - (-period_s / 0.08_f64).exp();
        let mut travel = WheelPair::splat(0.0_f64);
        let mut speed = WheelPair::splat(0.0);
        let mut command = c.step(WheelPair::splat(0), target);
        let mut right = Vec::new();
        for _ in 0..(seconds / period_s).round() as usize {
            let steady = command.zip_with(gain, |c, g| c.fraction() * 500.0 * g);
            speed = speed.zip_with(steady, |v, s| v + (s - v) * decay);
            travel = travel.zip_with(speed, |t, v| t + v * period_s);
            command = c.step(travel.map(|t| (t / 2.0).round() as i64), target);
            right.push(command.right.fraction());
        }
        (speed, command, right)
    }

    #[test]
    fn a_zero_setpoint_ramps_down_to_a_stop_command() {
        let mut c = ManualController::new(params());
        let mut counts = WheelPair::splat(0);
        for _ in 0..20 {
            counts = counts.zip_with(WheelPair::splat(4), |c, d| c + d);
            c.step(counts, WheelPair::splat(200.0));
        }
        let mut last = WheelPair::splat(DriveCommand::new(1.0));
        for _ in 0..20 {
            last = c.step(counts, WheelPair::splat(0.0));
        }
        assert!(last.left.is_stop() && last.right.is_stop(), "{last:?}");
    }
}
