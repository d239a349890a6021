//! `[sim.stribeck]`: drive friction that grows as a wheel slows.
//!
//! The paper (section IV): "Lowering the input voltage to the motors gradually emphasizes the
//! influence of friction in the bearings, which affects the control loop as a ramp disturbance."
//! Constant Coulomb friction (`sim.friction`) does not do that: it costs each wheel the same speed
//! at any command. Lubricated bearings and gears do: their film thins at low speed and friction
//! rises towards its static value (the Stribeck curve),
//!
//! ```text
//! f(v) = friction + extra_w · exp(−(v / speed_mm_s)²)
//! ```
//!
//! with `v` the wheel's rim speed, and `extra_w = extra · (1 + spread · z)` drawn once per wheel
//! (two gearheads never have the same lubricant film): the difference between the wheels grows
//! as the platform decelerates — the ramp disturbance the PI controller lags behind. The extra
//! is evaluated at the start of each physics sub-step (2 ms) and held over it.
//!
//! Realistic profile: `extra = 0.02` (static friction twice the 2 % Coulomb friction, typical of
//! a small greased spur gearhead), `speed_mm_s = 100` (the film builds up over the lowest third of
//! the cruise speed, so the whole deceleration ramp from 300 to 30 mm/s sees it rise),
//! `spread = 0.3` (friction of nominally equal gearheads differs by tens of per cent).

use crate::streams::{BOUND_SIGMAS, Source, bounded_normal, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::{Wheel, WheelPair};
use serde::{Deserialize, Serialize};

/// `[sim.stribeck]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StribeckSettings {
    /// Extra friction at standstill, as a fraction of full drive, [0, 0.5).
    pub extra: f64,
    /// Rim speed over which the extra fades (to 1/e), (0, 10 000] mm/s.
    pub speed_mm_s: f64,
    /// Relative standard deviation of the extra between the wheels, [0, 1].
    pub spread: f64,
}

impl StribeckSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.stribeck";
        c.within(
            &format!("{k}.extra"),
            self.extra,
            0.0,
            0.49,
            "(a fraction of full drive)",
        );
        c.positive(&format!("{k}.speed_mm_s"), self.speed_mm_s, "mm/s");
        if self.speed_mm_s > 10_000.0 {
            c.invalid(
                format!("{k}.speed_mm_s"),
                self.speed_mm_s,
                "at most 10 000 mm/s",
            );
        }
        c.within(&format!("{k}.spread"), self.spread, 0.0, 1.0, "(a ratio)");
    }

    /// The largest extra friction a wheel can have.
    pub fn max_extra(&self) -> f64 {
        self.extra * (1.0 + BOUND_SIGMAS * self.spread)
    }
}

/// Both wheels' speed-dependent friction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stribeck {
    extra: WheelPair<f64>,
    speed_mm_s: f64,
}

impl Stribeck {
    pub fn new(settings: &StribeckSettings, seed: u64) -> Self {
        let extra = wheel_streams(seed, Source::Stribeck).map(|mut rng| {
            (settings.extra * (1.0 + settings.spread * bounded_normal(&mut rng))).max(0.0)
        });
        Stribeck {
            extra,
            speed_mm_s: settings.speed_mm_s,
        }
    }

    /// The extra friction of `wheel` turning at rim speed `speed_mm_s`.
    pub fn extra(&self, wheel: Wheel, speed_mm_s: f64) -> f64 {
        let x = speed_mm_s / self.speed_mm_s;
        self.extra.get(wheel) * (-x * x).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_rises_as_the_wheel_slows_and_differs_between_wheels() {
        let settings = StribeckSettings {
            extra: 0.02,
            speed_mm_s: 100.0,
            spread: 0.5,
        };
        let s = Stribeck::new(&settings, 1);
        let at = |v| s.extra(Wheel::Left, v);
        assert!(at(0.0) > at(30.0) && at(30.0) > at(100.0) && at(100.0) > at(300.0));
        assert!((at(100.0) / at(0.0) - (-1.0_f64).exp()).abs() < 1e-12);
        assert!(at(300.0) < 2e-3 * at(0.0));
        assert_eq!(at(-30.0), at(30.0));
        assert_ne!(s.extra(Wheel::Right, 0.0), at(0.0));
        assert!(at(0.0) <= settings.max_extra());
        assert_eq!(Stribeck::new(&settings, 1), s);
        assert_ne!(Stribeck::new(&settings, 2), s);
    }
}
