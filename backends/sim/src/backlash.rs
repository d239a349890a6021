//! `[sim.backlash]`: the play in each wheel's reduction gear.
//!
//! The paper's motors have "built-in reduction gears and optical encoders": the encoders sit on
//! the motor shafts, ahead of the gear. So on a reversal the motor — and the encoder's count —
//! turns through the gear's play before the wheel moves: the controller and the odometry see
//! motion the floor never gets. (A wheel-side encoder would see only the wheel; this one does not.)
//!
//! Model: the wheel angle follows the motor angle (both in wheel-angle units) through a dead band
//! of `wheel_deg`: the wheel moves only while the motor pushes on one flank of the gap. The motor's
//! dynamics are not changed while it crosses the gap: uncoupling the platform's inertia for a
//! fraction of a degree is a few milliseconds' effect on the speed. Where in the gap each gear
//! starts is a seeded uniform draw, as a robot put down by hand stands anywhere in its play.
//!
//! Realistic profile: `wheel_deg = 0.5`, the output play of an inexpensive spur gearhead (0.3–1°
//! is typical; on the 57 mm wheel 0.5 mm of travel, on the 600 mm base 0.05° per reversal).

use crate::streams::{Source, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::WheelPair;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// `[sim.backlash]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BacklashSettings {
    /// The gear's play at the wheel, [0, 10] degrees.
    pub wheel_deg: f64,
}

impl BacklashSettings {
    pub fn check(&self, c: &mut Checker) {
        c.within(
            "sim.backlash.wheel_deg",
            self.wheel_deg,
            0.0,
            10.0,
            "degrees",
        );
    }
}

/// Where each motor stands in its gear's play: motor angle minus wheel angle, within ±half.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Backlash {
    half_rad: f64,
    lag_rad: WheelPair<f64>,
}

impl Backlash {
    pub fn new(settings: &BacklashSettings, seed: u64) -> Self {
        let half_rad = settings.wheel_deg.to_radians() / 2.0;
        let lag_rad = wheel_streams(seed, Source::Backlash).map(|mut rng| {
            let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            half_rad * (2.0 * u - 1.0)
        });
        Backlash { half_rad, lag_rad }
    }

    /// The wheel's turn when its motor turns `motor_rad` from lag `lag`, and the lag after it.
    pub fn follow(&self, lag: f64, motor_rad: f64) -> (f64, f64) {
        let pushed = lag + motor_rad;
        let new_lag = pushed.clamp(-self.half_rad, self.half_rad);
        (pushed - new_lag, new_lag)
    }

    pub fn lag(&self) -> WheelPair<f64> {
        self.lag_rad
    }

    pub fn set_lag(&mut self, lag: WheelPair<f64>) {
        self.lag_rad = lag;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reversal_crosses_the_play_before_the_wheel_moves() {
        let b = Backlash::new(&BacklashSettings { wheel_deg: 1.0 }, 1);
        let half = 0.5_f64.to_radians();
        // Pressed on the forward flank: forward motion goes straight through.
        let (wheel, lag) = b.follow(half, 0.01);
        assert!((wheel - 0.01).abs() < 1e-15 && lag == half);
        // Reversing: the first degree of motor turn moves the wheel not at all...
        let (wheel, lag) = b.follow(lag, -2.0 * half);
        assert_eq!((wheel, lag), (0.0, -half));
        // ...and everything beyond it moves the wheel backwards.
        let (wheel, _) = b.follow(lag, -0.01);
        assert!((wheel + 0.01).abs() < 1e-15);
    }

    #[test]
    fn the_start_lies_in_the_play_and_follows_the_seed() {
        let s = BacklashSettings { wheel_deg: 1.0 };
        let lag = Backlash::new(&s, 4).lag();
        assert!(lag.left.abs() <= 0.5_f64.to_radians() && lag.left != lag.right);
        assert_eq!(Backlash::new(&s, 4).lag(), lag);
        assert_ne!(Backlash::new(&s, 5).lag(), lag);
    }
}
