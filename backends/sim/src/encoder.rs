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
use std::cell::RefCell;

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

/// Stream numbers read at once: one ChaCha buffer of four blocks (64 words), the numbers of 16
/// neighbouring edges of either sign.
const WINDOW: usize = 32;

/// The edges of both encoders.
#[derive(Debug, Clone)]
pub(crate) struct Edges {
    jitter: f64,
    streams: WheelPair<ChaCha8Rng>,
    /// Each wheel's last window of its stream. An edge's number is the same wherever it is read
    /// from; seeking the stream for every edge (a ChaCha buffer each time) was most of the
    /// simulator's time in a counter read, and a wheel's next edges lie in the window it read.
    windows: WheelPair<RefCell<Window>>,
}

/// The stream's numbers `first .. first + WINDOW`.
#[derive(Debug, Clone)]
struct Window {
    first: u64,
    numbers: [u64; WINDOW],
}

impl Window {
    /// None read yet: no index is at `u64::MAX`, the last of a window that would start there.
    const EMPTY: Window = Window {
        first: u64::MAX,
        numbers: [0; WINDOW],
    };
}

impl Edges {
    pub fn new(settings: &EncoderSettings, seed: u64) -> Self {
        Edges {
            jitter: settings.edge_jitter,
            streams: wheel_streams(seed, Source::Encoder),
            windows: WheelPair::new(RefCell::new(Window::EMPTY), RefCell::new(Window::EMPTY)),
        }
    }

    /// Edge `k`'s offset from its nominal place, in pulses.
    fn offset(&self, wheel: Wheel, k: i64) -> f64 {
        // Zig-zag: edges 0, −1, 1, −2, … take the stream's 64-bit numbers 0, 1, 2, 3, …
        let index = ((k << 1) ^ (k >> 63)) as u64;
        let first = index - index % WINDOW as u64;
        let mut window = self.windows.get(wheel).borrow_mut();
        if window.first != first {
            let mut rng = self.streams.get(wheel).clone();
            rng.set_word_pos(u128::from(first) * 2);
            window.first = first;
            window.numbers = std::array::from_fn(|_| rng.next_u64());
        }
        self.jitter * unit_interval(window.numbers[(index - first) as usize])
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

/// A 64-bit random number as a uniform value in [−1, 1).
fn unit_interval(number: u64) -> f64 {
    let u = (number >> 11) as f64 / (1u64 << 53) as f64;
    2.0 * u - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_edge_is_where_seeking_its_own_number_puts_it_in_any_order_of_reads() {
        let e = edges(0.15, 9);
        let seeking = |wheel: Wheel, k: i64| {
            let mut rng = e.streams.get(wheel).clone();
            let index = ((k << 1) ^ (k >> 63)) as u64;
            rng.set_word_pos(u128::from(index) * 2);
            e.jitter * unit_interval(rng.next_u64())
        };
        let forward = -300..300_i64;
        let jumps = [
            5_000_000,
            -17,
            3,
            4_000_000_000,
            -4_000_000_000,
            16,
            15,
            0,
            -1,
        ];
        for k in forward.chain(jumps).chain((-300..300).rev()) {
            for wheel in Wheel::BOTH {
                assert_eq!(
                    e.offset(wheel, k).to_bits(),
                    seeking(wheel, k).to_bits(),
                    "{k}"
                );
            }
        }
    }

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
