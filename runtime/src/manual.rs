//! Manual driving with a joystick: the stick mapped to wheel speeds (dead zone, a low speed limit
//! for driving near a bed), and the per-wheel speed loop that turns those speeds into drive
//! commands sample by sample — through the same motion actor as the missions, so the watchdog
//! applies to manual driving too.

use crate::controller::{ControllerConfig, samples_covering};
use crate::hal::DriveCommand;
use crate::wheels::{Wheel, WheelPair};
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

/// How long a wheel's reference must have stood at its setpoint before the integral takes the
/// speed error in: about three time constants of the simulator's motors (80 ms), by when a
/// wheel that the ramp left behind has caught up by itself.
///
/// The integral is the wheel's position lag, and a lag it has taken in is made up by running
/// faster than the reference. A wheel lags a ramp by its time constant times the acceleration
/// (24 mm/s here) while it ramps and for a few time constants after: integrating that made the
/// wheels overshoot the 200 mm/s limit by 11 % (issue 25, item 14). What is left once the wheel
/// has settled is friction and load, which is what the integral is for.
const SETTLE_S: f64 = 0.25;

/// The share below each wheel's setpoint the loop aims at: a setpoint is a ceiling (the stick's
/// speed limit), and a regulator holding a speed exactly there goes over it by what a sudden
/// drop in load (a castor swinging round, a bump passed) makes the wheel gain before the loop
/// takes it back. On the realistic simulator (`config/sim-realistic.toml`, seeds 1–4) that was up
/// to 8 % over 0.1 s with the setpoint as the aim (`tests/speed_limits.rs`); 10 % keeps those
/// peaks under the limit with a little to spare, on every platform measured there.
pub const SPEED_HEADROOM: f64 = 0.1;

/// One wheel's loop.
#[derive(Debug, Clone, Copy, Default)]
struct WheelLoop {
    /// Ramps toward the setpoint (less the headroom) at the controller's acceleration.
    reference_mm_s: f64,
    /// The reference's own travel (mm): where the wheel would be had it followed it exactly.
    reference_travel_mm: f64,
    /// Samples the reference has stood at its setpoint.
    settled_samples: u32,
    /// Integral of the speed error once settled: how far (mm) the wheel lags its reference.
    lag_mm: f64,
}

/// The counts and the references' travel at one sample.
#[derive(Debug, Clone, Copy)]
struct Mark {
    counts: WheelPair<i64>,
    reference_travel_mm: WheelPair<f64>,
}

/// The per-wheel speed loop for manual driving: each wheel's reference ramps toward its setpoint
/// (less [`SPEED_HEADROOM`]) at the controller's acceleration, and a PI loop on the measured
/// speed adds to the feed-forward command. The speed error compares like with like: the wheel's
/// travel over the speed window with the reference's over the same window, so the window's own
/// delay (half of it) is not taken for a lag the loop must push against — at a 100 ms period
/// that push alone overshot the limit by 9 %. The integral takes the error in only once the
/// reference has settled ([`SETTLE_S`]), and starts again from zero when a wheel's reference
/// changes direction (friction changes side with it). Created afresh each time manual driving
/// starts, so its integrators start from zero (after a fault reset, too).
#[derive(Debug, Clone)]
pub struct ManualController {
    params: ControllerConfig,
    wheels: WheelPair<WheelLoop>,
    /// The last samples, oldest first: the speed window, up to `window` long.
    recent: VecDeque<Mark>,
    /// Samples in [`SPEED_WINDOW_S`].
    window: usize,
    /// Samples in [`SETTLE_S`].
    settle_samples: u32,
}

impl ManualController {
    pub fn new(params: ControllerConfig) -> Self {
        Self {
            params,
            wheels: WheelPair::splat(WheelLoop::default()),
            recent: VecDeque::new(),
            window: samples_covering(SPEED_WINDOW_S, params.period_s) as usize,
            settle_samples: samples_covering(SETTLE_S, params.period_s),
        }
    }

    /// One sample: `counts` are the cumulative counters, `setpoint` the wheel speeds asked for.
    pub fn step(
        &mut self,
        counts: WheelPair<i64>,
        setpoint_mm_s: WheelPair<f64>,
    ) -> WheelPair<DriveCommand> {
        let p = self.params;
        let now = Mark {
            counts,
            reference_travel_mm: self.wheels.map(|w| w.reference_travel_mm),
        };
        // The first sample has no speed measurement yet: feed-forward only. Until the window is
        // full the speed is measured over the samples there are.
        let error = match self.recent.front() {
            Some(then) => {
                let span_s = self.recent.len() as f64 * p.period_s;
                let wanted = now
                    .reference_travel_mm
                    .zip_with(then.reference_travel_mm, |a, b| (a - b) / span_s);
                let measured = counts
                    .since(then.counts)
                    .map(|n| n as f64 * p.mm_per_pulse / span_s);
                wanted.zip_with(measured, |r, v| r - v)
            }
            None => WheelPair::splat(0.0),
        };
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(now);
        let mut command = WheelPair::splat(DriveCommand::STOP);
        for wheel in Wheel::BOTH {
            let setpoint = *setpoint_mm_s.get(wheel);
            let aim = if setpoint.is_finite() {
                setpoint * (1.0 - SPEED_HEADROOM)
            } else {
                0.0
            };
            *command.get_mut(wheel) =
                self.wheels
                    .get_mut(wheel)
                    .step(&p, self.settle_samples, aim, *error.get(wheel));
        }
        command
    }
}

impl WheelLoop {
    /// One sample toward `aim_mm_s`, with the speed error over the window.
    fn step(
        &mut self,
        p: &ControllerConfig,
        settle_samples: u32,
        aim_mm_s: f64,
        error_mm_s: f64,
    ) -> DriveCommand {
        let max_change = p.accel_mm_s2 * p.period_s;
        let before = self.reference_mm_s;
        self.reference_mm_s += (aim_mm_s - before).clamp(-max_change, max_change);
        if before * self.reference_mm_s <= 0.0 {
            self.lag_mm = 0.0;
        }
        self.settled_samples = if self.reference_mm_s == aim_mm_s {
            self.settled_samples.saturating_add(1)
        } else {
            0
        };
        if self.settled_samples >= settle_samples {
            // Anti-windup: the integral alone never asks for more than full drive.
            let limit = 1.0 / SPEED_KI;
            self.lag_mm = (self.lag_mm + error_mm_s * p.period_s).clamp(-limit, limit);
        }
        self.reference_travel_mm += self.reference_mm_s * p.period_s;
        command(p, self.reference_mm_s, error_mm_s, self.lag_mm)
    }
}

/// The drive command: feed-forward plus the PI terms, never against the reference's direction.
fn command(
    p: &ControllerConfig,
    reference_mm_s: f64,
    error_mm_s: f64,
    lag_mm: f64,
) -> DriveCommand {
    if reference_mm_s == 0.0 {
        // Asked to stand still: no integral push against a wheel at rest.
        return DriveCommand::STOP;
    }
    let feed_forward = reference_mm_s / p.full_command_speed_mm_s;
    let fraction = feed_forward + SPEED_KP * error_mm_s + SPEED_KI * lag_mm;
    // Never drive a wheel against its reference direction.
    let fraction = if reference_mm_s > 0.0 {
        fraction.max(0.0)
    } else {
        fraction.min(0.0)
    };
    DriveCommand::new(fraction)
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
        let aim = 200.0 * (1.0 - SPEED_HEADROOM);
        assert!(
            (speed.left - aim).abs() < 10.0 && (speed.right - aim).abs() < 10.0,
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
            let aim = 200.0 * (1.0 - SPEED_HEADROOM);
            assert!(
                (speed.left - aim).abs() < 10.0 && (speed.right - aim).abs() < 10.0,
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
    /// speed the loop aims at. Returns the speeds, the last command and the right wheel's command at every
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

    /// Issue 25, item 14: the integral took in the lag a wheel has behind a ramp and made it up
    /// by running faster than the limit (11 % over 0.1 s on the simulator). On a plant with the
    /// simulator's motors — 80 ms time constant, 2 % friction, one wheel under a 40 % load — a
    /// run to full speed, down to half, up again and into full reverse never goes past the full
    /// speed over any 0.1 s, at 1, 50 and 100 ms periods.
    #[test]
    fn no_wheel_ever_runs_faster_than_the_fastest_setpoint() {
        let phases = [(200.0, 3.0), (100.0, 2.0), (200.0, 2.0), (-200.0, 4.0)];
        for period_s in [0.001, 0.05, 0.1] {
            let mut p = params();
            p.period_s = period_s;
            let mut c = ManualController::new(p);
            // 1 ms physics; the loop samples every `period_s`.
            let dt = 0.001;
            let per_sample = (period_s / dt).round() as usize;
            let gain = WheelPair::new(1.0, 0.6);
            let (tau_s, friction) = (0.08, 0.02);
            let mut speed = WheelPair::splat(0.0_f64);
            let mut travel = WheelPair::splat(0.0_f64);
            let mut command = WheelPair::splat(DriveCommand::STOP);
            // Each wheel's travel every millisecond.
            let mut track: Vec<WheelPair<f64>> = Vec::new();
            let mut step = 0;
            for (setpoint, seconds) in phases {
                for _ in 0..(seconds / dt).round() as usize {
                    if step % per_sample == 0 {
                        let counts = travel.map(|t| (t / 2.0).floor() as i64);
                        command = c.step(counts, WheelPair::splat(setpoint));
                    }
                    step += 1;
                    let target = command.zip_with(gain, |u, g| {
                        let u = u.fraction();
                        500.0 * g * u.signum() * (u.abs() - friction).max(0.0)
                    });
                    speed =
                        speed.zip_with(target, |v, t| v + (t - v) * (1.0 - (-dt / tau_s).exp()));
                    travel = travel.zip_with(speed, |x, v| x + v * dt);
                    track.push(travel);
                }
            }
            // The limit is the fastest setpoint (the stick's): no 0.1 s goes faster.
            let (window, limit) = (100, 200.0);
            for end in window..track.len() {
                let (now, then) = (track[end], track[end - window]);
                for (a, b) in [(then.left, now.left), (then.right, now.right)] {
                    let over_window = (b - a).abs() / (window as f64 * dt);
                    assert!(
                        over_window <= limit,
                        "{period_s} s, at {end} ms: {over_window:.1} mm/s over 0.1 s (limit {limit})"
                    );
                }
            }
        }
    }
}
