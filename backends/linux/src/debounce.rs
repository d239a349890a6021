//! Debouncing microswitch bumpers: a press counts at its first edge, a release only once the
//! switch has stayed open for the debounce time.
//!
//! Why asymmetric: a bumper press must stop the robot at once (waiting out the bounce would add
//! the debounce time to the stopping distance), while a bouncing contact must not look like a
//! release and let the robot drive on. A noise spike therefore reads as a short press — the safe
//! error. Pure state machine: edges in, stable state out, the caller owns the clock.

use bedside_runtime::hal::BumperState;
use tokio::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Line {
    /// The level last reported by the hardware.
    raw_closed: bool,
    /// The debounced state.
    stable_closed: bool,
    last_edge: Instant,
}

/// The debounced state of up to 32 switches.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Debouncer {
    release_after: Duration,
    lines: Vec<Line>,
}

impl Debouncer {
    /// `initial[i]` is switch `i`'s level when the lines were opened (taken as stable).
    pub fn new(initial: &[bool], release_after: Duration, now: Instant) -> Self {
        Self {
            release_after,
            lines: initial
                .iter()
                .take(32)
                .map(|&closed| Line {
                    raw_closed: closed,
                    stable_closed: closed,
                    last_edge: now,
                })
                .collect(),
        }
    }

    /// A level change of switch `line` seen at `at`. Returns whether the debounced state changed.
    pub fn edge(&mut self, line: usize, closed: bool, at: Instant) -> bool {
        let Some(l) = self.lines.get_mut(line) else {
            return false;
        };
        l.raw_closed = closed;
        l.last_edge = at;
        if closed && !l.stable_closed {
            l.stable_closed = true;
            return true;
        }
        false
    }

    /// Releases the switches that have stayed open long enough by `now`. Returns whether the
    /// debounced state changed.
    pub fn settle(&mut self, now: Instant) -> bool {
        let mut changed = false;
        for l in &mut self.lines {
            if l.stable_closed && !l.raw_closed && now >= l.last_edge + self.release_after {
                l.stable_closed = false;
                changed = true;
            }
        }
        changed
    }

    /// When the next pending release falls due, if any.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.lines
            .iter()
            .filter(|l| l.stable_closed && !l.raw_closed)
            .map(|l| l.last_edge + self.release_after)
            .min()
    }

    pub fn state(&self) -> BumperState {
        BumperState {
            closed_mask: self
                .lines
                .iter()
                .enumerate()
                .filter(|(_, l)| l.stable_closed)
                .fold(0, |mask, (i, _)| mask | 1 << i),
        }
    }
}

/// Whether a switch is closed at a physical line level: with `active_low` (a switch to ground
/// with a pull-up, the usual wiring) a low line is a closed switch.
pub fn closed_at(level_high: bool, active_low: bool) -> bool {
    level_high != active_low
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_press_counts_at_once_a_release_after_the_quiet_time() {
        let t0 = Instant::now();
        let mut d = Debouncer::new(&[false, false], 20 * MS, t0);
        assert!(d.edge(1, true, t0 + MS));
        assert_eq!(d.state().closed_mask, 0b10);
        // Bounce: open, closed, open within a few ms: still closed, no new change reported.
        assert!(!d.edge(1, false, t0 + 2 * MS));
        assert!(!d.edge(1, true, t0 + 3 * MS));
        assert!(!d.edge(1, false, t0 + 4 * MS));
        assert_eq!(d.next_deadline(), Some(t0 + 24 * MS));
        assert!(!d.settle(t0 + 23 * MS));
        assert_eq!(d.state().closed_mask, 0b10);
        assert!(d.settle(t0 + 24 * MS));
        assert_eq!(d.state().closed_mask, 0);
        assert_eq!(d.next_deadline(), None);
    }

    #[test]
    fn a_contact_that_closes_again_before_the_quiet_time_never_releases() {
        let t0 = Instant::now();
        let mut d = Debouncer::new(&[true], 20 * MS, t0);
        assert_eq!(d.state().closed_mask, 1);
        d.edge(0, false, t0 + 5 * MS);
        d.edge(0, true, t0 + 15 * MS);
        assert!(!d.settle(t0 + 100 * MS));
        assert_eq!(d.state().closed_mask, 1);
    }

    #[test]
    fn zero_debounce_releases_at_the_next_settle_and_unknown_lines_are_ignored() {
        let t0 = Instant::now();
        let mut d = Debouncer::new(&[false], Duration::ZERO, t0);
        assert!(!d.edge(7, true, t0));
        d.edge(0, true, t0);
        d.edge(0, false, t0 + MS);
        assert!(d.settle(t0 + MS));
        assert!(!d.state().any_closed());
    }

    #[test]
    fn active_level_maps_line_levels_to_switch_states() {
        assert!(closed_at(false, true));
        assert!(!closed_at(true, true));
        assert!(closed_at(true, false));
        assert!(!closed_at(false, false));
    }
}
