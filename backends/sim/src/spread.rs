//! `[sim.motor_spread]`: the two drives are not identical.
//!
//! Two motors of one type differ in their winding resistance, magnets and rotor inertia, so each
//! wheel's full-command speed (the gain) and its time constant differ by a few per cent — data
//! sheets allow ±10 % on no-load speed. The gain difference is a constant disturbance the PI
//! controller integrates away; the time-constant difference makes the wheels part on every
//! acceleration and deceleration ramp, where the controller sees it only after it happened.
//!
//! Each wheel's gain and time constant are the nominal ones times `1 + spread · z`, `z` a standard
//! normal (cut at 3) drawn once per wheel and parameter.
//!
//! Realistic profile: `gain = 0.02`, `time_constant = 0.05`: matched motors from one batch.

use crate::motor::Motor;
use crate::streams::{BOUND_SIGMAS, Source, bounded_normal, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::WheelPair;
use serde::{Deserialize, Serialize};

/// `[sim.motor_spread]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorSpreadSettings {
    /// Relative standard deviation of each wheel's full-command speed, [0, 0.2].
    pub gain: f64,
    /// Relative standard deviation of each wheel's time constant, [0, 0.2].
    pub time_constant: f64,
}

impl MotorSpreadSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.motor_spread";
        c.within(&format!("{k}.gain"), self.gain, 0.0, 0.2, "(a ratio)");
        c.within(
            &format!("{k}.time_constant"),
            self.time_constant,
            0.0,
            0.2,
            "(a ratio)",
        );
    }

    /// The largest factor on the nominal full-command speed.
    pub fn max_gain(&self) -> f64 {
        1.0 + BOUND_SIGMAS * self.gain
    }

    /// Each wheel's drive: `nominal` with its own gain and time constant.
    pub(crate) fn motors(&self, nominal: Motor, seed: u64) -> WheelPair<Motor> {
        wheel_streams(seed, Source::MotorSpread).map(|mut rng| {
            let gain = 1.0 + self.gain * bounded_normal(&mut rng);
            let tau = 1.0 + self.time_constant * bounded_normal(&mut rng);
            Motor {
                full_speed_rad_s: nominal.full_speed_rad_s * gain,
                time_constant_s: nominal.time_constant_s * tau,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOMINAL: Motor = Motor {
        full_speed_rad_s: 10.0,
        time_constant_s: 0.08,
    };

    #[test]
    fn wheels_differ_within_the_spread_and_follow_the_seed() {
        let s = MotorSpreadSettings {
            gain: 0.02,
            time_constant: 0.05,
        };
        let m = s.motors(NOMINAL, 1);
        assert_ne!(m.left, m.right);
        for motor in [m.left, m.right] {
            assert!((motor.full_speed_rad_s / 10.0 - 1.0).abs() <= 0.06);
            assert!((motor.time_constant_s / 0.08 - 1.0).abs() <= 0.15);
        }
        assert_eq!(s.motors(NOMINAL, 1), m);
        assert_ne!(s.motors(NOMINAL, 2), m);
        let none = MotorSpreadSettings {
            gain: 0.0,
            time_constant: 0.0,
        };
        assert_eq!(none.motors(NOMINAL, 1), WheelPair::splat(NOMINAL));
    }

    #[test]
    fn the_gains_spread_as_configured() {
        let s = MotorSpreadSettings {
            gain: 0.02,
            time_constant: 0.0,
        };
        let gains: Vec<f64> = (0..2000)
            .map(|seed| s.motors(NOMINAL, seed).left.full_speed_rad_s / 10.0 - 1.0)
            .collect();
        let sd = (gains.iter().map(|g| g * g).sum::<f64>() / gains.len() as f64).sqrt();
        assert!((sd - 0.02).abs() < 0.002, "{sd}");
    }
}
