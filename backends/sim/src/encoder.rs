//! `[sim.encoder]`: each pulse edge of the encoders sits a little off its nominal angle.
//!
//! An optical encoder's edges are where the disc's slots cross the detector's threshold. The
//! slots are not evenly spaced (the disc's pattern error and its eccentricity on the shaft) and
//! the threshold is crossed early or late depending on the slot's edge quality, so edge `k` of a
//! wheel lies at `(k + j_k) · rad_per_pulse` rather than at `k · rad_per_pulse`.
//!
//! The jitter `j_k` belongs to the *edge*, not to the reading: it is a fixed function of the seed,
//! the wheel and `k` (the `k`-th number of the wheel's encoder stream, reached by seeking, so no
//! table is kept). Redrawn on every read, a count near an edge would flicker between two values
//! with the wheel at rest, and the controller would chase noise no real encoder gives; as a
//! function of the angle alone, the count stays a monotonic staircase whose steps are just
//! unevenly spaced, and crossing an edge backwards undoes exactly what crossing it forwards did.
//! `j_k` is uniform in ±`edge_jitter` pulses, below half a pulse so that edges keep their order.
//!
//! Realistic profile: `edge_jitter = 0.15` pulse: the paper's encoders count at the motor shaft,
//! so one 2 mm pulse of wheel travel is a fraction of a motor turn and a slot's width of pattern
//! and threshold error is a sizeable part of it; 0.15 pulse is 0.3 mm at the wheel.

use crate::streams::{Source, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// `[sim.encoder]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSettings {
    /// Largest offset of an edge from its nominal place, [0, 0.45] pulses.
    pub edge_jitter: f64,
}

impl EncoderSettings {
    pub fn check(&self, c: &mut Checker) {
        c.within(
            "sim.encoder.edge_jitter",
            self.edge_jitter,
            0.0,
            0.45,
            "pulses",
        );
    }
}

/// The edges of both encoders.
#[derive(Debug, Clone)]
pub(crate) struct Edges {
    jitter: f64,
    streams: WheelPair<ChaCha8Rng>,
}

impl Edges {
    pub fn new(settings: &EncoderSettings, seed: u64) -> Self {
        Edges {
            jitter: settings.edge_jitter,
            streams: wheel_streams(seed, Source::Encoder),
        }
    }

    /// Edge `k`'s offset from its nominal place, in pulses.
    fn offset(&self, wheel: Wheel, k: i64) -> f64 {
        let mut rng = self.streams.get(wheel).clone();
        // Zig-zag: edges 0, −1, 1, −2, … take words 0, 2, 4, 6, … of the stream.
        let index = ((k << 1) ^ (k >> 63)) as u64;
        rng.set_word_pos(u128::from(index) * 2);
        let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        self.jitter * (2.0 * u - 1.0)
    }

    /// The count at `pulses` nominal pulses of wheel angle: the number of edges passed.
    pub fn count(&self, wheel: Wheel, pulses: f64) -> i64 {
        // `as` saturates; the angle of a real run is far inside i64.
        let n = pulses.floor() as i64;
        if pulses < n as f64 + self.offset(wheel, n) {
            n - 1
        } else if pulses >= (n + 1) as f64 + self.offset(wheel, n + 1) {
            n + 1
        } else {
            n
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edges(jitter: f64, seed: u64) -> Edges {
        Edges::new(
            &EncoderSettings {
                edge_jitter: jitter,
            },
            seed,
        )
    }

    #[test]
    fn counts_are_a_monotonic_staircase_with_edges_within_the_jitter() {
        let e = edges(0.15, 2);
        let mut last = e.count(Wheel::Left, -50.0);
        let mut early_or_late = 0;
        for i in -50_000..50_000 {
            let pulses = f64::from(i) / 1000.0;
            let count = e.count(Wheel::Left, pulses);
            assert!(
                count == last || count == last + 1,
                "{pulses}: {last} → {count}"
            );
            let nominal = pulses.floor() as i64;
            assert!((count - nominal).abs() <= 1);
            if count != nominal {
                early_or_late += 1;
                // Off only within 0.15 pulse of a nominal edge.
                let from_edge = (pulses - pulses.round()).abs();
                assert!(from_edge <= 0.15 + 1e-9, "{pulses}");
            }
            last = count;
        }
        // Uniform in ±0.15: on average 0.075 pulse of each pulse reads off.
        let share = f64::from(early_or_late) / 100_000.0;
        assert!((share - 0.075).abs() < 0.01, "{share}");
    }

    #[test]
    fn an_edge_is_the_same_on_every_read_and_the_seed_moves_it() {
        let e = edges(0.3, 2);
        assert_eq!(e.offset(Wheel::Right, 17), e.offset(Wheel::Right, 17));
        assert_ne!(e.offset(Wheel::Right, 17), e.offset(Wheel::Left, 17));
        assert_ne!(
            e.offset(Wheel::Right, 17),
            edges(0.3, 3).offset(Wheel::Right, 17)
        );
        assert_ne!(e.offset(Wheel::Right, -17), e.offset(Wheel::Right, 17));
        // No jitter: the plain floor.
        let exact = edges(0.0, 2);
        assert_eq!(exact.count(Wheel::Left, 3.999), 3);
        assert_eq!(exact.count(Wheel::Left, -0.001), -1);
    }
}
