//! `[sim.tyre]`: the tyres' contact patches wander, so the effective rolling radius of each
//! wheel and the effective wheel base change slowly along the path.
//!
//! The paper (section IV, item 3): "there is a contact area, rather than a contact point, between
//! the wheel and the floor. This causes an uncertainty about the effective distance between the
//! drive wheels". Where in its patch a tyre carries its load moves with the floor's slope and
//! texture and with load shifts; the rubber's compression under it, and so the rolling radius,
//! moves with it (item 2: a squeezed wheel has a smaller diameter).
//!
//! Each of the three offsets (left radius, right radius, base) is an Ornstein–Uhlenbeck process in
//! the centre's path length: mean zero, stationary standard deviation `*_sd_mm`, correlation
//! length `correlation_mm`, cut at three deviations; it starts from a draw of its stationary
//! distribution, so a run begins with the tyres somewhere in their range, as a real one does.
//! Over one correlation length a radius offset acts like the systematic diameter error of the
//! paper's eq. (7); beyond it, the errors of successive stretches partly cancel.
//!
//! Realistic profile: `radius_sd_mm = 0.02` (a rubber tyre of the paper's 114 mm compresses by
//! ~0.5 mm under its load; load shifts and floor slope change that by a few per cent),
//! `base_sd_mm = 4` (where across its 25–30 mm wide contact patch each tyre carries its load
//! depends on camber, toe and where the load sits), `correlation_mm = 20000` (that changes with
//! load shifts and the floor over a room's length, so within one run the base error is mostly a
//! random, slowly drifting constant). The base's magnitude was calibrated: it is what brings the
//! simulated figure-eight's true return error to the paper's 5–8 cm (docs/simulator-errors.md).

use crate::streams::{BOUND_SIGMAS, Source, bounded_normal, stream};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// `[sim.tyre]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TyreSettings {
    /// Stationary standard deviation of each wheel's effective radius, [0, 2] mm.
    pub radius_sd_mm: f64,
    /// Stationary standard deviation of the effective wheel base, [0, 50] mm.
    pub base_sd_mm: f64,
    /// Path length over which an offset decorrelates to 1/e, (0, 10⁶] mm.
    pub correlation_mm: f64,
}

impl TyreSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.tyre";
        c.within(
            &format!("{k}.radius_sd_mm"),
            self.radius_sd_mm,
            0.0,
            2.0,
            "millimetres",
        );
        c.within(
            &format!("{k}.base_sd_mm"),
            self.base_sd_mm,
            0.0,
            50.0,
            "millimetres",
        );
        c.positive(
            &format!("{k}.correlation_mm"),
            self.correlation_mm,
            "millimetres",
        );
        if self.correlation_mm > 1e6 {
            c.invalid(
                format!("{k}.correlation_mm"),
                self.correlation_mm,
                "at most 10⁶ mm",
            );
        }
    }

    /// The largest radius offset the process reaches.
    pub fn max_radius_offset_mm(&self) -> f64 {
        BOUND_SIGMAS * self.radius_sd_mm
    }
}

/// One offset: an Ornstein–Uhlenbeck process in path length.
#[derive(Debug, Clone)]
struct Wander {
    value_mm: f64,
    sd_mm: f64,
    rng: ChaCha8Rng,
}

impl Wander {
    fn new(mut rng: ChaCha8Rng, sd_mm: f64) -> Self {
        let value_mm = sd_mm * bounded_normal(&mut rng);
        Wander {
            value_mm,
            sd_mm,
            rng,
        }
    }

    /// The exact OU transition over a step whose decay is `keep = e^{−d/ℓ}`.
    fn step(&mut self, keep: f64) {
        let fresh = self.sd_mm * (1.0 - keep * keep).sqrt() * bounded_normal(&mut self.rng);
        let bound = BOUND_SIGMAS * self.sd_mm;
        self.value_mm = (keep * self.value_mm + fresh).clamp(-bound, bound);
    }
}

/// The tyres' effective geometry.
#[derive(Debug, Clone)]
pub(crate) struct Tyre {
    correlation_mm: f64,
    radius: WheelPair<Wander>,
    base: Wander,
}

impl Tyre {
    pub fn new(settings: &TyreSettings, seed: u64) -> Self {
        let wander = |part, sd| Wander::new(stream(seed, Source::Tyre, part), sd);
        Tyre {
            correlation_mm: settings.correlation_mm,
            radius: WheelPair::new(
                wander(0, settings.radius_sd_mm),
                wander(1, settings.radius_sd_mm),
            ),
            base: wander(2, settings.base_sd_mm),
        }
    }

    pub fn radius_offset_mm(&self, wheel: Wheel) -> f64 {
        self.radius.get(wheel).value_mm
    }

    pub fn base_offset_mm(&self) -> f64 {
        self.base.value_mm
    }

    /// Moves the offsets on after the centre travelled `path_mm` (either direction).
    pub fn commit(&mut self, path_mm: f64) {
        if path_mm == 0.0 {
            return;
        }
        let keep = (-path_mm.abs() / self.correlation_mm).exp();
        self.radius.left.step(keep);
        self.radius.right.step(keep);
        self.base.step(keep);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETTINGS: TyreSettings = TyreSettings {
        radius_sd_mm: 0.02,
        base_sd_mm: 2.0,
        correlation_mm: 3000.0,
    };

    #[test]
    fn offsets_wander_with_the_configured_spread_and_correlation() {
        let mut tyre = Tyre::new(&SETTINGS, 11);
        // Sampled every correlation length over 4000 of them: nearly independent draws, whose
        // correlation one length apart is e^{−1}.
        let mut base = Vec::new();
        for _ in 0..4000 {
            for _ in 0..30 {
                tyre.commit(100.0);
            }
            base.push(tyre.base_offset_mm());
        }
        let n = base.len() as f64;
        let sd = (base.iter().map(|b| b * b).sum::<f64>() / n).sqrt();
        assert!((sd - 2.0).abs() < 0.1, "sd {sd}");
        let lag1 = base.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (n - 1.0) / (sd * sd);
        assert!(
            (lag1 - (-1.0_f64).exp()).abs() < 0.05,
            "lag-1 correlation {lag1}"
        );
        assert!(tyre.radius_offset_mm(Wheel::Left).abs() <= 0.06);
    }

    #[test]
    fn standing_still_changes_nothing_and_seeds_differ() {
        let mut tyre = Tyre::new(&SETTINGS, 11);
        let before = tyre.radius_offset_mm(Wheel::Right);
        tyre.commit(0.0);
        assert_eq!(tyre.radius_offset_mm(Wheel::Right), before);
        let left = |seed| Tyre::new(&SETTINGS, seed).radius_offset_mm(Wheel::Left);
        assert_eq!(left(11), left(11));
        assert_ne!(left(11), left(12));
        assert_ne!(left(11), before);
    }
}
