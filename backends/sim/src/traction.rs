//! `[sim.traction]`: wheel slip that grows with the tangential force a wheel transmits.
//!
//! A rubber tyre transmits a tangential force only by deforming, and the deformation makes its
//! contact point travel a little less than the rim rolls while it drives, a little more while it
//! brakes (the "brush" tyre model: the slip ratio is the tangential force over the normal force
//! divided by the longitudinal slip stiffness, `s = (F_t / N) / C_s`, with `C_s` ≈ 5–15 for a
//! small hard-rubber wheel on a hard floor). A drive wheel's tangential force is the share of the
//! platform it accelerates plus the rolling resistance it pushes against, so
//!
//! ```text
//! s = m · (slip_per_m_s2 · a + rolling_slip),      ground travel = rolled · (1 − s)
//! ```
//!
//! with `a` the wheel's rim acceleration along its motion (negative while braking). The factor
//! `m = max(0, 1 + spread · z)` is the random part: the floor's grip and the tyre's temperature
//! vary, so `m` is redrawn for every `patch_mm` of each wheel's travel, independently per wheel.
//! Unlike the older `sim.slip` (white noise in every sub-step, which averages away), this slip is
//! correlated with what the wheel does: it is largest on the acceleration and deceleration ramps
//! and it differs between the wheels for a whole patch, so it turns the platform.
//!
//! The friction inside the drive (bearings, gears: `sim.friction`, `sim.loads`) is not part of
//! `F_t`: it acts between the motor and the wheel, not at the contact patch.
//!
//! Realistic profile: `slip_per_m_s2 = 0.015` (drive wheels carrying ~70 % of the weight and
//! pushing all of it, `C_s` ≈ 10: `s = a / (0.7 g C_s)`, 0.44 % on the 0.3 m/s² ramps),
//! `rolling_slip = 0.001` (rolling resistance ~1 % of the normal force), `spread = 0.3`,
//! `patch_mm = 500`.

use crate::streams::{Source, bounded_normal, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The largest slip ratio the model gives, either way: beyond it a tyre no longer grips and the
/// linear brush model does not hold.
const MAX_SLIP: f64 = 0.2;

/// `[sim.traction]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TractionSettings {
    /// Slip ratio per m/s² of rim acceleration, [0, 0.1].
    pub slip_per_m_s2: f64,
    /// Slip ratio of a wheel rolling at constant speed, [0, 0.05].
    pub rolling_slip: f64,
    /// Relative standard deviation of each wheel's slip per floor patch, [0, 1].
    pub spread: f64,
    /// Length of wheel travel over which the random factor holds, (0, 100 000] mm.
    pub patch_mm: f64,
}

impl TractionSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.traction";
        c.within(
            &format!("{k}.slip_per_m_s2"),
            self.slip_per_m_s2,
            0.0,
            0.1,
            "per m/s²",
        );
        c.within(
            &format!("{k}.rolling_slip"),
            self.rolling_slip,
            0.0,
            0.05,
            "(a ratio)",
        );
        c.within(&format!("{k}.spread"), self.spread, 0.0, 1.0, "(a ratio)");
        c.positive(&format!("{k}.patch_mm"), self.patch_mm, "millimetres");
        if self.patch_mm > 100_000.0 {
            c.invalid(format!("{k}.patch_mm"), self.patch_mm, "at most 100 000 mm");
        }
    }
}

/// One wheel's patch of floor: its slip factor, and where (in that wheel's rolled path) it ends.
#[derive(Debug, Clone)]
struct Patch {
    factor: f64,
    ends_at_mm: f64,
    rng: ChaCha8Rng,
}

impl Patch {
    fn new(mut rng: ChaCha8Rng, settings: &TractionSettings) -> Self {
        let factor = draw_factor(&mut rng, settings.spread);
        Patch {
            factor,
            ends_at_mm: settings.patch_mm,
            rng,
        }
    }
}

fn draw_factor(rng: &mut ChaCha8Rng, spread: f64) -> f64 {
    (1.0 + spread * bounded_normal(rng)).max(0.0)
}

/// The traction slip of both wheels.
#[derive(Debug, Clone)]
pub(crate) struct Traction {
    settings: TractionSettings,
    patches: WheelPair<Patch>,
}

impl Traction {
    pub fn new(settings: &TractionSettings, seed: u64) -> Self {
        let rngs = wheel_streams(seed, Source::Traction);
        Traction {
            settings: *settings,
            patches: rngs.map(|rng| Patch::new(rng, settings)),
        }
    }

    /// The share of the rolled distance `wheel`'s contact point travels in a sub-step whose rim
    /// acceleration is `accel_mm_s2` while the rim moves `rolled_mm` (signs: forward positive).
    pub fn factor(&self, wheel: Wheel, accel_mm_s2: f64, rolled_mm: f64) -> f64 {
        if rolled_mm == 0.0 {
            return 1.0;
        }
        let along = accel_mm_s2 * rolled_mm.signum() / 1000.0;
        let s = self.patches.get(wheel).factor
            * (self.settings.slip_per_m_s2 * along + self.settings.rolling_slip);
        1.0 - s.clamp(-MAX_SLIP, MAX_SLIP)
    }

    /// The largest factor [`Traction::factor`] can give (a bound on the ground speed).
    pub fn max_factor() -> f64 {
        1.0 + MAX_SLIP
    }

    /// Moves on to a new patch where `wheel`'s rolled path, now `path_mm`, has left the old one.
    pub fn commit(&mut self, wheel: Wheel, path_mm: f64) {
        let spread = self.settings.spread;
        let patch = self.patches.get_mut(wheel);
        while path_mm >= patch.ends_at_mm {
            patch.factor = draw_factor(&mut patch.rng, spread);
            patch.ends_at_mm += self.settings.patch_mm;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(spread: f64) -> TractionSettings {
        TractionSettings {
            slip_per_m_s2: 0.015,
            rolling_slip: 0.001,
            spread,
            patch_mm: 500.0,
        }
    }

    #[test]
    fn driving_loses_travel_braking_gains_it_and_cruising_loses_the_rolling_slip() {
        let t = Traction::new(&settings(0.0), 1);
        // 0.3 m/s² forward: 0.015 · 0.3 + 0.001 = 0.55 % less travel.
        assert!((t.factor(Wheel::Left, 300.0, 1.0) - (1.0 - 0.0055)).abs() < 1e-12);
        // The same deceleration gains 0.45 − 0.1 = 0.35 %; reversing flips what "along" means.
        assert!((t.factor(Wheel::Left, -300.0, 1.0) - (1.0 + 0.0035)).abs() < 1e-12);
        assert!((t.factor(Wheel::Left, -300.0, -1.0) - (1.0 - 0.0055)).abs() < 1e-12);
        assert_eq!(t.factor(Wheel::Right, 0.0, 1.0), 1.0 - 0.001);
        assert_eq!(t.factor(Wheel::Right, 300.0, 0.0), 1.0);
    }

    #[test]
    fn the_random_factor_holds_for_a_patch_differs_per_wheel_and_repeats_with_the_seed() {
        let mut t = Traction::new(&settings(0.3), 5);
        let slip = |t: &Traction, w| 1.0 - t.factor(w, 0.0, 1.0);
        let first = slip(&t, Wheel::Left);
        assert_ne!(first, slip(&t, Wheel::Right));
        t.commit(Wheel::Left, 499.0);
        assert_eq!(slip(&t, Wheel::Left), first);
        t.commit(Wheel::Left, 500.0);
        assert_ne!(slip(&t, Wheel::Left), first);
        assert_eq!(slip(&Traction::new(&settings(0.3), 5), Wheel::Left), first);
        assert_ne!(slip(&Traction::new(&settings(0.3), 6), Wheel::Left), first);
    }

    #[test]
    fn the_factors_spread_as_configured() {
        let mut t = Traction::new(&settings(0.3), 9);
        let slips: Vec<f64> = (1..=4000)
            .map(|i| {
                t.commit(Wheel::Left, f64::from(i) * 500.0);
                (1.0 - t.factor(Wheel::Left, 0.0, 1.0)) / 0.001
            })
            .collect();
        let mean = slips.iter().sum::<f64>() / slips.len() as f64;
        let sd =
            (slips.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / slips.len() as f64).sqrt();
        assert!(
            (mean - 1.0).abs() < 0.03 && (sd - 0.3).abs() < 0.03,
            "{mean} {sd}"
        );
    }
}
