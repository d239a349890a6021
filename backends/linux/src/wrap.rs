//! Wrap-around arithmetic: a hardware counter of limited width becomes a cumulative signed count.
//!
//! The runtime wants pulses since start as an `i64` (`CounterReading`); the LS7366R holds 32 bits
//! and a counter-subsystem count runs from 0 to its `ceiling` and wraps. Between two samples
//! (50 ms) a wheel moves far less than half the counter's range, so the shortest signed distance
//! from the previous raw value to the new one *is* the motion, whichever way the counter wrapped.

/// Turns successive raw readings of a wrapping counter into a cumulative count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unwrapper {
    /// The number of distinct raw values (2³² for a 4-byte LS7366R, `ceiling + 1` for sysfs).
    modulus: u128,
    last_raw: Option<u64>,
    total: i64,
}

impl Unwrapper {
    /// A counter whose raw values run from 0 to `max_raw` inclusive, then wrap to 0.
    pub fn new(max_raw: u64) -> Self {
        Self {
            modulus: u128::from(max_raw) + 1,
            last_raw: None,
            total: 0,
        }
    }

    /// The largest raw value this counter can show.
    pub fn max_raw(&self) -> u64 {
        (self.modulus - 1) as u64
    }

    /// Feeds one raw reading; returns the cumulative count. The first reading is the zero point.
    /// `None` when `raw` is beyond the counter's range (a garbled read: the caller reports it).
    pub fn update(&mut self, raw: u64) -> Option<i64> {
        if u128::from(raw) >= self.modulus {
            return None;
        }
        if let Some(last) = self.last_raw {
            self.total = self
                .total
                .wrapping_add(signed_delta(last, raw, self.modulus));
        }
        self.last_raw = Some(raw);
        Some(self.total)
    }

    pub fn total(&self) -> i64 {
        self.total
    }
}

/// The shortest signed step from `from` to `to` on a ring of `modulus` values: in
/// `(-modulus/2, modulus/2]`.
pub fn signed_delta(from: u64, to: u64, modulus: u128) -> i64 {
    let forward = (u128::from(to) + modulus - u128::from(from)) % modulus;
    if forward > modulus / 2 {
        -((modulus - forward) as i128) as i64
    } else {
        forward as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const U32_RING: u128 = 1 << 32;

    #[test]
    fn deltas_take_the_short_way_round() {
        assert_eq!(signed_delta(10, 15, U32_RING), 5);
        assert_eq!(signed_delta(15, 10, U32_RING), -5);
        // Forward through the wrap: 0xFFFF_FFFE → 0x0000_0003 is +5.
        assert_eq!(signed_delta(0xFFFF_FFFE, 3, U32_RING), 5);
        // Backward through the wrap: 2 → 0xFFFF_FFFD is −5.
        assert_eq!(signed_delta(2, 0xFFFF_FFFD, U32_RING), -5);
        // Exactly half way is read as forward (the ring cannot tell; it never happens in 50 ms).
        assert_eq!(signed_delta(0, 1 << 31, U32_RING), 1 << 31);
        // A small ring (an eQEP with ceiling 999).
        assert_eq!(signed_delta(998, 2, 1000), 4);
        assert_eq!(signed_delta(2, 998, 1000), -4);
    }

    #[test]
    fn a_full_u64_ring_works_too() {
        let ring = u128::from(u64::MAX) + 1;
        assert_eq!(signed_delta(u64::MAX, 1, ring), 2);
        assert_eq!(signed_delta(1, u64::MAX, ring), -2);
    }

    #[test]
    fn cumulative_count_survives_wraps_both_ways() {
        let mut u = Unwrapper::new(u32::MAX as u64);
        assert_eq!(u.update(0xFFFF_FFF0), Some(0));
        assert_eq!(u.update(0x0000_0010), Some(0x20)); // +32 through the wrap
        assert_eq!(u.update(0xFFFF_FFF0), Some(0)); // −32 back through it
        assert_eq!(u.update(0xFFFF_FF00), Some(-0xF0));
        assert_eq!(u.total(), -0xF0);
    }

    #[test]
    fn out_of_range_raw_values_are_refused_and_do_not_move_the_count() {
        let mut u = Unwrapper::new(999);
        assert_eq!(u.update(500), Some(0));
        assert_eq!(u.update(1000), None);
        assert_eq!(u.update(510), Some(10));
        assert_eq!(u.max_raw(), 999);
    }
}
