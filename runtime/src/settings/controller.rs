//! `[controller]`: the motion controller in physical units, and what those mean on a given
//! platform at a given sample period.
//!
//! Every key means the same physical behaviour on any wheel base, encoder and period: the
//! cross-coupling as the time constant with which a difference in wheel travel is removed, the
//! integral as an integral time, the independent baseline's speed loop as a dimensionless gain
//! on speed (normalised by the drive's full-command speed) and an integral time. The per-pulse
//! and per-sample gains the controller computes with ([`ControllerConfig`]) are derived here
//! from `[platform]` and the period, so a finer encoder or a faster loop does not silently turn
//! a tuned gain into a bang-bang one.
//!
//! # What the loop can hold
//!
//! [`ControllerSettings::check`] refuses what the sampled loop cannot do on the platform:
//!
//! * **Coupling loop gain** `T / τc` at most [`MAX_COUPLING_LOOP_GAIN`]. Per sample the
//!   proportional term removes the share `T / τc` of the wheel difference E. At 1 that is
//!   deadbeat (all of E in one sample, assuming an instant drive); beyond it E overshoots every
//!   sample. The drive's own lag and the one-sample delay of a sampled loop halve the usable
//!   range, so 0.5 is the limit (the paper's platform at 50 ms sits on it with τc = 100 ms).
//! * **One pulse of E** may ask at most [`MAX_PULSE_SHARE_OF_CRUISE`] of the cruise command.
//!   E is a count and flickers by a pulse as edges pass; a gain at which one pulse is a large
//!   share of the cruise command switches the wheels on and off in turn (the failure of the
//!   per-pulse gains on a 0.1 mm encoder: 93 % of a 10 m cruise saturated).
//! * **Integral time** at least [`MIN_INTEGRAL_TIMES_TAU`] × τc: the PI zero an octave below the
//!   loop's crossover, so the integral removes a standing error without eating the phase margin.
//! * **Speed loop quantum**: one pulse over the speed-measuring window may move the independent
//!   loop's command by at most [`MAX_PULSE_SHARE_OF_CRUISE`] of cruise, for the same reason. The
//!   window is derived to hold this (at least [`SPEED_WINDOW_S`]); refused only when it would
//!   need more than [`MAX_SPEED_WINDOW_SAMPLES`] samples.
//! * **Creep**: the correction speed must cover the correction window and a pulse within half
//!   the correction timeout, or a segment can only end by timing out.

use super::{Checker, PlatformSettings};
use crate::controller::{ControllerConfig, ControllerMode, samples_covering};
use crate::wheels::WheelPair;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Largest allowed `T / τc` (see the module doc).
pub const MAX_COUPLING_LOOP_GAIN: f64 = 0.5;
/// Largest share of the cruise command one pulse of error may ask for.
pub const MAX_PULSE_SHARE_OF_CRUISE: f64 = 0.25;
/// Smallest integral time, in coupling time constants.
pub const MIN_INTEGRAL_TIMES_TAU: f64 = 2.0;
/// The independent loop measures each wheel's speed over at least this long (at least one
/// sample): over one 1 ms sample a 2 mm pulse is 2000 mm/s of quantisation, over 50 ms it is 40
/// (the paper's sample; the manual speed loop uses the same window). A coarse encoder gets a
/// longer window (see [`speed_window_s`]).
pub const SPEED_WINDOW_S: f64 = 0.05;
/// Most samples the speed window holds (the controller keeps that many counts per wheel).
pub const MAX_SPEED_WINDOW_SAMPLES: usize = 128;

/// The independent loop's speed-measuring window: [`SPEED_WINDOW_S`], or longer where one pulse
/// over it would move the command by more than [`MAX_PULSE_SHARE_OF_CRUISE`] of cruise.
pub fn speed_window_s(settings: &ControllerSettings, platform: &PlatformSettings) -> f64 {
    let quantum_limited = settings.speed_loop_gain * platform.mm_per_pulse
        / (MAX_PULSE_SHARE_OF_CRUISE * settings.max_speed_mm_s);
    SPEED_WINDOW_S.max(quantum_limited)
}
/// A segment's terminal band (± pulses around its TPC that count as on target) is at most this
/// share of the goal position tolerance: a plan's two or three segments each leave their band's
/// error, and a quarter each still lands the plan within the tolerance. On an encoder coarser
/// than a quarter of the tolerance the band is zero: exactly on the TPC, the paper's rule.
pub const TERMINAL_BAND_SHARE_OF_TOLERANCE: f64 = 0.25;

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSettings {
    pub mode: ControllerMode,
    /// Maximum allowed wheel speed (the paper runs both motors at it except while ramping).
    pub max_speed_mm_s: f64,
    /// Acceleration and deceleration of the trapezoidal ramp.
    pub accel_mm_s2: f64,
    /// Lowest speed of the deceleration ramp, and the most the overshoot correction moves a
    /// wheel at. The correction moves a wheel at most ¾ of its remaining travel per sample, so
    /// near the target and on a fine encoder it goes slower by itself.
    pub creep_speed_mm_s: f64,
    /// Remaining travel (mean of both wheels) at which the overshoot-correction phase takes over
    /// (at least one pulse).
    pub correction_window_mm: f64,
    /// Cross-coupling, proportional part: a difference in the wheels' travel is removed with
    /// this time constant (Kp per pulse = mm_per_pulse / (τc × full_command_speed)).
    pub coupling_time_constant_ms: f64,
    /// Cross-coupled PI: the integral time Ti (the paper's Kc = Kp × T / Ti per sample).
    pub coupling_integral_time_ms: f64,
    /// Independent mode: each wheel's speed loop gain, drive command per speed error, both as
    /// shares of the full-command speed (1: a speed error of the full-command speed asks for
    /// full command).
    pub speed_loop_gain: f64,
    /// Independent mode: the speed loop's integral time.
    pub speed_loop_integral_time_ms: f64,
    /// How long both wheels must sit still on their TPC for a segment to end (rounded up to
    /// whole samples). A time, not a sample count, so that "still" means the same at a 1 ms
    /// period as at the paper's 50 ms.
    pub settle_ms: u64,
    /// Longest the overshoot-correction phase may take before the segment ends with a residual
    /// (reported as off target).
    pub correction_timeout_ms: u64,
}

impl ControllerSettings {
    /// The per-pulse, per-sample parameters on `platform` at `period`. `position_tolerance_mm`
    /// is the navigation tolerance in force (it sizes the segments' terminal band).
    pub fn params(
        &self,
        platform: &PlatformSettings,
        position_tolerance_mm: f64,
        period: Duration,
    ) -> ControllerConfig {
        let period_s = period.as_secs_f64();
        let mpp = platform.mm_per_pulse;
        let full = platform.full_command_speed_mm_s;
        let tau_c = self.coupling_time_constant_ms / 1000.0;
        let ti_c = self.coupling_integral_time_ms / 1000.0;
        let ti_v = self.speed_loop_integral_time_ms / 1000.0;
        let kp = mpp / (tau_c * full);
        let speed_window_samples = (samples_covering(speed_window_s(self, platform), period_s)
            as usize)
            .min(MAX_SPEED_WINDOW_SAMPLES);
        ControllerConfig {
            mode: self.mode,
            period_s,
            mm_per_pulse: mpp,
            wheel_scale: WheelPair::new(platform.left_wheel_scale, platform.right_wheel_scale),
            full_command_speed_mm_s: full,
            max_speed_mm_s: self.max_speed_mm_s,
            accel_mm_s2: self.accel_mm_s2,
            creep_speed_mm_s: self.creep_speed_mm_s,
            correction_window_pulses: ((self.correction_window_mm / mpp).round() as u32).max(1),
            terminal_band_pulses: (TERMINAL_BAND_SHARE_OF_TOLERANCE * position_tolerance_mm / mpp)
                .floor() as u32,
            kp,
            kc: kp * period_s / ti_c,
            // A speed error of v mm/s asks for gain × v / full; v is measured in pulses per
            // window (window × T seconds).
            velocity_kp: self.speed_loop_gain * mpp
                / (speed_window_samples as f64 * period_s * full),
            // The integral of the speed error is the position lag; per pulse of lag.
            velocity_ki: self.speed_loop_gain * mpp / (full * ti_v),
            speed_window_samples: speed_window_samples as u32,
            settle_samples: samples_covering(self.settle_ms as f64 / 1000.0, period_s),
            correction_timeout_samples: samples_covering(
                self.correction_timeout_ms as f64 / 1000.0,
                period_s,
            ),
        }
    }

    /// Records every value that is invalid on its own, and every combination the sampled loop
    /// cannot hold on `platform` at `period` (module doc), with the derived figure.
    pub fn check(&self, platform: &PlatformSettings, period: Duration, c: &mut Checker) {
        c.positive(
            "controller.max_speed_mm_s",
            self.max_speed_mm_s,
            "millimetres per second",
        );
        c.positive(
            "controller.accel_mm_s2",
            self.accel_mm_s2,
            "millimetres per second squared",
        );
        c.positive(
            "controller.creep_speed_mm_s",
            self.creep_speed_mm_s,
            "millimetres per second",
        );
        if self.creep_speed_mm_s > self.max_speed_mm_s {
            c.invalid(
                "controller.creep_speed_mm_s",
                self.creep_speed_mm_s,
                format!(
                    "at most controller.max_speed_mm_s ({})",
                    self.max_speed_mm_s
                ),
            );
        }
        c.positive(
            "controller.correction_window_mm",
            self.correction_window_mm,
            "millimetres",
        );
        c.positive(
            "controller.coupling_time_constant_ms",
            self.coupling_time_constant_ms,
            "milliseconds",
        );
        c.positive(
            "controller.coupling_integral_time_ms",
            self.coupling_integral_time_ms,
            "milliseconds",
        );
        c.positive(
            "controller.speed_loop_gain",
            self.speed_loop_gain,
            "(drive command per speed error, both as shares of full-command speed)",
        );
        c.positive(
            "controller.speed_loop_integral_time_ms",
            self.speed_loop_integral_time_ms,
            "milliseconds",
        );
        if self.settle_ms == 0 {
            c.invalid("controller.settle_ms", 0, "at least 1 millisecond");
        }
        if self.correction_timeout_ms == 0 {
            c.invalid(
                "controller.correction_timeout_ms",
                0,
                "at least 1 millisecond",
            );
        }
        // The combinations need every value above to be a usable number.
        if c.issues().iter().any(|i| i.key.starts_with("controller."))
            || !usable(platform.mm_per_pulse)
            || !usable(platform.full_command_speed_mm_s)
            || period.is_zero()
        {
            return;
        }
        self.check_loop(platform, period, c);
    }

    fn check_loop(&self, platform: &PlatformSettings, period: Duration, c: &mut Checker) {
        let period_s = period.as_secs_f64();
        let period_ms = period_s * 1000.0;
        let mpp = platform.mm_per_pulse;
        let tau_ms = self.coupling_time_constant_ms;
        let cruise = self.max_speed_mm_s;

        let loop_gain = period_ms / tau_ms;
        if loop_gain > MAX_COUPLING_LOOP_GAIN {
            c.invalid(
                "controller.coupling_time_constant_ms",
                tau_ms,
                format!(
                    "at least {:.0} ms at sampler.period_ms = {period_ms}: the loop gain T/τc would be \
                     {loop_gain:.2}, above {MAX_COUPLING_LOOP_GAIN} (the sampled loop would ring)",
                    period_ms / MAX_COUPLING_LOOP_GAIN
                ),
            );
        }
        // One pulse of E asks for Kp = mpp / (τc · full) of full command; cruise is cruise/full.
        let pulse_share = mpp / (tau_ms / 1000.0 * cruise);
        if pulse_share > MAX_PULSE_SHARE_OF_CRUISE {
            c.invalid(
                "controller.coupling_time_constant_ms",
                tau_ms,
                format!(
                    "at least {:.0} ms with platform.mm_per_pulse = {mpp} and controller.max_speed_mm_s = \
                     {cruise}: one pulse of wheel difference would ask for {:.0} % of the cruise command \
                     (at most {:.0} %)",
                    1000.0 * mpp / (MAX_PULSE_SHARE_OF_CRUISE * cruise),
                    100.0 * pulse_share,
                    100.0 * MAX_PULSE_SHARE_OF_CRUISE
                ),
            );
        }
        let min_ti = MIN_INTEGRAL_TIMES_TAU * tau_ms;
        if self.coupling_integral_time_ms < min_ti {
            c.invalid(
                "controller.coupling_integral_time_ms",
                self.coupling_integral_time_ms,
                format!(
                    "at least {MIN_INTEGRAL_TIMES_TAU} × controller.coupling_time_constant_ms ({min_ti} ms): \
                     a shorter integral time eats the coupling loop's phase margin"
                ),
            );
        }
        let window_s = speed_window_s(self, platform);
        let window_samples = samples_covering(window_s, period_s) as usize;
        if window_samples > MAX_SPEED_WINDOW_SAMPLES {
            c.invalid(
                "controller.speed_loop_gain",
                self.speed_loop_gain,
                format!(
                    "at most {:.3} with platform.mm_per_pulse = {mpp} at sampler.period_ms = {period_ms}: \
                     the independent loop would need a {:.0} ms speed window ({window_samples} samples, \
                     at most {MAX_SPEED_WINDOW_SAMPLES}) for one pulse to move its command by at most \
                     {:.0} % of cruise",
                    self.speed_loop_gain * (MAX_SPEED_WINDOW_SAMPLES as f64 * period_s) / window_s,
                    window_s * 1000.0,
                    100.0 * MAX_PULSE_SHARE_OF_CRUISE
                ),
            );
        }
        let window_mm = self.correction_window_mm.max(mpp);
        let half_timeout_s = self.correction_timeout_ms as f64 / 2000.0;
        if self.creep_speed_mm_s * half_timeout_s < window_mm + mpp {
            c.invalid(
                "controller.creep_speed_mm_s",
                self.creep_speed_mm_s,
                format!(
                    "at least {:.1} mm/s: the overshoot correction must cover controller.correction_window_mm \
                     and a pulse ({:.1} mm) within half of controller.correction_timeout_ms ({} ms)",
                    (window_mm + mpp) / half_timeout_s,
                    window_mm + mpp,
                    self.correction_timeout_ms
                ),
            );
        }
    }
}

fn usable(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::tests::paper_platform;

    use crate::settings::tests::default_controller as defaults;

    fn keys(
        settings: &ControllerSettings,
        platform: &PlatformSettings,
        period_ms: u64,
    ) -> Vec<String> {
        let mut c = Checker::new();
        settings.check(platform, Duration::from_millis(period_ms), &mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    /// The physical defaults give, on the paper's platform at 50 ms, exactly the per-pulse,
    /// per-sample gains the paper's platform was tuned with before they were physical (Kp 0.04
    /// per pulse, Kc 0.005 per sample, speed loop 0.08 per pulse/sample and 0.2 per pulse).
    #[test]
    fn the_papers_platform_at_50_ms_keeps_its_per_pulse_gains() {
        let p = defaults().params(&paper_platform(), 1.5, Duration::from_millis(50));
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(p.kp, 0.04), "{}", p.kp);
        assert!(close(p.kc, 0.005), "{}", p.kc);
        assert!(close(p.velocity_kp, 0.08), "{}", p.velocity_kp);
        assert!(close(p.velocity_ki, 0.2), "{}", p.velocity_ki);
        assert_eq!(p.correction_window_pulses, 2);
        assert_eq!(p.terminal_band_pulses, 0);
        assert_eq!(p.speed_window_samples, 1);
    }

    /// The same settings on a 0.1 mm encoder: the gain per pulse falls with the pulse, so the
    /// loop gain per sample (what decides stability) stays the paper's.
    #[test]
    fn a_finer_encoder_gets_a_proportionally_smaller_gain_per_pulse() {
        let fine = PlatformSettings {
            mm_per_pulse: 0.1,
            ..paper_platform()
        };
        let p = defaults().params(&fine, 1.5, Duration::from_millis(50));
        assert!((p.kp - 0.002).abs() < 1e-12);
        let loop_gain =
            |p: &ControllerConfig| p.kp * p.full_command_speed_mm_s * p.period_s / p.mm_per_pulse;
        assert!((loop_gain(&p) - 0.5).abs() < 1e-9);
        assert_eq!(p.correction_window_pulses, 40);
        assert_eq!(p.terminal_band_pulses, 3);
        assert!(keys(&defaults(), &fine, 50).is_empty());
    }

    /// A 5 mm pulse over 50 ms is 100 mm/s of speed quantum: the window grows to two samples.
    #[test]
    fn a_coarse_encoder_gets_a_longer_speed_window() {
        let coarse = PlatformSettings {
            mm_per_pulse: 5.0,
            ..paper_platform()
        };
        let p = defaults().params(&coarse, 3.75, Duration::from_millis(50));
        assert_eq!(p.speed_window_samples, 2);
    }

    #[test]
    fn a_faster_loop_measures_speed_over_the_same_time() {
        let p = defaults().params(&paper_platform(), 1.5, Duration::from_millis(1));
        assert_eq!(p.speed_window_samples, 50);
        // The same gain per mm/s of speed error as at 50 ms: 0.002.
        let per_mm_s = p.velocity_kp * (p.speed_window_samples as f64 * p.period_s) / 2.0;
        assert!((per_mm_s - 0.002).abs() < 1e-12, "{per_mm_s}");
        assert!((p.velocity_ki - 0.2).abs() < 1e-12);
    }

    #[test]
    fn the_defaults_hold_on_every_platform_of_the_brief() {
        for mpp in [0.02, 0.044, 0.1, 2.0, 5.0] {
            for period in [1, 10, 20, 50] {
                let platform = PlatformSettings {
                    mm_per_pulse: mpp,
                    ..paper_platform()
                };
                assert!(
                    keys(&defaults(), &platform, period).is_empty(),
                    "{mpp} mm/pulse at {period} ms: {:?}",
                    keys(&defaults(), &platform, period)
                );
            }
        }
    }

    #[test]
    fn unstable_or_saturating_combinations_are_refused_with_the_derived_figure() {
        // 100 ms sampling with the default τc: loop gain 1.
        let mut c = Checker::new();
        defaults().check(&paper_platform(), Duration::from_millis(100), &mut c);
        assert_eq!(c.issues().len(), 1, "{:?}", c.issues());
        assert_eq!(c.issues()[0].key, "controller.coupling_time_constant_ms");
        assert!(
            c.issues()[0].allowed.contains("at least 200 ms"),
            "{}",
            c.issues()[0]
        );
        assert!(c.issues()[0].allowed.contains("1.00"), "{}", c.issues()[0]);

        // A 5 mm encoder with a stiff coupling: one pulse is most of the cruise command.
        let coarse = PlatformSettings {
            mm_per_pulse: 5.0,
            ..paper_platform()
        };
        let stiff = ControllerSettings {
            coupling_time_constant_ms: 40.0,
            coupling_integral_time_ms: 200.0,
            ..defaults()
        };
        assert_eq!(
            keys(&stiff, &coarse, 10),
            ["controller.coupling_time_constant_ms"]
        );

        let eager = ControllerSettings {
            coupling_integral_time_ms: 150.0,
            speed_loop_gain: 3.0,
            creep_speed_mm_s: 2.0,
            ..defaults()
        };
        assert_eq!(
            keys(&eager, &coarse, 1),
            [
                "controller.coupling_integral_time_ms",
                "controller.speed_loop_gain",
                "controller.creep_speed_mm_s"
            ]
        );
    }

    #[test]
    fn bad_values_are_named_and_stop_the_combination_checks() {
        let bad = ControllerSettings {
            coupling_time_constant_ms: 0.0,
            speed_loop_gain: f64::NAN,
            settle_ms: 0,
            ..defaults()
        };
        assert_eq!(
            keys(&bad, &paper_platform(), 50),
            [
                "controller.coupling_time_constant_ms",
                "controller.speed_loop_gain",
                "controller.settle_ms"
            ]
        );
    }
}
