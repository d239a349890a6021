//! Independent random streams for the non-systematic error sources, all derived from the one
//! master seed `sim.seed`.
//!
//! Each source (and each wheel of it) draws from its own ChaCha8 stream: the master seed is the
//! key and the source's number is ChaCha's 64-bit stream id. Streams of one key never overlap, so
//! switching one source on or off, or changing how many numbers it draws, leaves every other
//! source's draws exactly as they were.

use bedside_runtime::wheels::{Wheel, WheelPair};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The error sources that draw random numbers. The discriminants are stream ids: never reorder
/// or reuse one, or an existing seed would give different runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Source {
    Traction = 1,
    Floor = 2,
    Tyre = 3,
    Backlash = 4,
    MotorSpread = 5,
    Encoder = 6,
    Stribeck = 7,
    Castor = 8,
}

/// The stream of `source` for `part` (a wheel, or another numbered part of the source, < 16).
pub(crate) fn stream(master: u64, source: Source, part: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(master);
    rng.set_stream((source as u64) << 4 | part);
    rng
}

/// One stream per wheel of `source`.
pub(crate) fn wheel_streams(master: u64, source: Source) -> WheelPair<ChaCha8Rng> {
    WheelPair::new(
        stream(master, source, wheel_part(Wheel::Left)),
        stream(master, source, wheel_part(Wheel::Right)),
    )
}

fn wheel_part(wheel: Wheel) -> u64 {
    match wheel {
        Wheel::Left => 0,
        Wheel::Right => 1,
    }
}

/// A standard normal draw cut at ±3: every source's magnitude then has a hard bound, which the
/// world's contact-time bound relies on, at the cost of 0.3 % of the tails.
pub(crate) fn bounded_normal(rng: &mut ChaCha8Rng) -> f64 {
    let z: f64 = StandardNormal.sample(rng);
    z.clamp(-BOUND_SIGMAS, BOUND_SIGMAS)
}

/// Where [`bounded_normal`] is cut, in standard deviations.
pub(crate) const BOUND_SIGMAS: f64 = 3.0;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn sources_and_wheels_draw_different_numbers_and_repeat_with_the_seed() {
        let first = |source, part| stream(1, source, part).next_u64();
        assert_ne!(first(Source::Floor, 0), first(Source::Floor, 1));
        assert_ne!(first(Source::Floor, 0), first(Source::Tyre, 0));
        assert_eq!(first(Source::Floor, 0), first(Source::Floor, 0));
        assert_ne!(
            first(Source::Floor, 0),
            stream(2, Source::Floor, 0).next_u64()
        );
    }

    #[test]
    fn bounded_normal_stays_within_three_sigma() {
        let mut rng = stream(1, Source::Tyre, 0);
        assert!((0..10_000).all(|_| bounded_normal(&mut rng).abs() <= 3.0));
    }
}
