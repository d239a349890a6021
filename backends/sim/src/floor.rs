//! `[sim.floor]`: bumps and cracks at random places on the floor.
//!
//! A wheel crossing a tile joint, a threshold strip or a cable loses horizontal travel: it pivots
//! over the edge instead of rolling on the flat, so for a rigid wheel of radius `r` over a step of
//! height `h` the rim rolls `r·φ` while the axle advances `r·sin φ` (`cos φ = 1 − h/r`): 0.18 mm
//! up and as much down for a 2 mm step on the paper's 57 mm wheel. Climbing it also takes torque,
//! so the motor slows for the length of the bump: the encoder sees that and the controller reacts
//! (the temporary deviations of the paper's Fig. 7), while the travel loss is unseen by both.
//!
//! Bumps are a Poisson process in each wheel's own rolled path (`bumps_per_m`), independent per
//! wheel, each with a severity `z = |N(0, 1)|` (cut at 3) that scales both effects: the wheel's
//! contact point travels `z · loss_mm` less (taken out of its next sub-steps' travel, never more
//! than it rolls), and its drive carries `z · load` extra friction (a fraction of full drive) for
//! `length_mm` of its travel while it turns (a wheel that stops on a bump is not held by it).
//!
//! Realistic profile: 2 bumps per metre per wheel (tile joints every 0.5 m, the odd cable and
//! threshold), `loss_mm = 0.3` (a 2–3 mm step each way, less the tyre's give), `load = 0.03` for
//! `length_mm = 10` (the torque to lift the wheel's share of ~40 kg over a 2 mm edge, a few per
//! cent of a small drive's stall torque, over a wheel-contact length; kept low enough that a bump
//! and the drive friction together stay below the watchdog's 0.15 stall command — 0.1 stalled a
//! creeping wheel on one seed in twenty).

use crate::streams::{BOUND_SIGMAS, Source, bounded_normal, wheel_streams};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// `[sim.floor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorSettings {
    /// Mean bumps per metre of each wheel's travel, (0, 100].
    pub bumps_per_m: f64,
    /// Travel lost at a bump of severity 1, [0, 10] mm.
    pub loss_mm: f64,
    /// Extra drive friction at a bump of severity 1, as a fraction of full drive, [0, 0.3].
    pub load: f64,
    /// Wheel travel over which a bump loads the drive, [0, 200] mm.
    pub length_mm: f64,
}

impl FloorSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.floor";
        c.positive(&format!("{k}.bumps_per_m"), self.bumps_per_m, "per metre");
        if self.bumps_per_m > 100.0 {
            c.invalid(
                format!("{k}.bumps_per_m"),
                self.bumps_per_m,
                "at most 100 per metre",
            );
        }
        c.within(
            &format!("{k}.loss_mm"),
            self.loss_mm,
            0.0,
            10.0,
            "millimetres",
        );
        c.within(
            &format!("{k}.load"),
            self.load,
            0.0,
            0.3,
            "(a fraction of full drive)",
        );
        c.within(
            &format!("{k}.length_mm"),
            self.length_mm,
            0.0,
            200.0,
            "millimetres",
        );
    }

    /// The largest extra friction a bump can add.
    pub fn max_load(&self) -> f64 {
        BOUND_SIGMAS * self.load
    }
}

/// One wheel's floor: the next bump ahead and what the last one still does.
#[derive(Debug, Clone)]
struct Track {
    rng: ChaCha8Rng,
    /// Where in the wheel's rolled path the next bump is, and its severity.
    next_at_mm: f64,
    next_severity: f64,
    /// Travel still to be lost to bumps crossed.
    pending_loss_mm: f64,
    load: f64,
    load_until_mm: f64,
}

impl Track {
    fn new(mut rng: ChaCha8Rng, per_mm: f64) -> Self {
        let next_at_mm = gap_mm(&mut rng, per_mm);
        let next_severity = bounded_normal(&mut rng).abs();
        Track {
            rng,
            next_at_mm,
            next_severity,
            pending_loss_mm: 0.0,
            load: 0.0,
            load_until_mm: 0.0,
        }
    }
}

/// An exponential gap of a Poisson process with `per_mm` events per millimetre.
fn gap_mm(rng: &mut ChaCha8Rng, per_mm: f64) -> f64 {
    // A uniform in (0, 1]: 53 random bits, never zero, so the logarithm is finite.
    let u = ((rng.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64;
    -u.ln() / per_mm
}

/// The floor under both wheels.
#[derive(Debug, Clone)]
pub(crate) struct Floor {
    settings: FloorSettings,
    tracks: WheelPair<Track>,
}

impl Floor {
    pub fn new(settings: &FloorSettings, seed: u64) -> Self {
        let per_mm = settings.bumps_per_m / 1000.0;
        Floor {
            settings: *settings,
            tracks: wheel_streams(seed, Source::Floor).map(|rng| Track::new(rng, per_mm)),
        }
    }

    /// Extra friction on `wheel`'s drive with its rolled path at `path_mm`.
    pub fn load(&self, wheel: Wheel, path_mm: f64) -> f64 {
        let t = self.tracks.get(wheel);
        if path_mm < t.load_until_mm {
            t.load
        } else {
            0.0
        }
    }

    /// Ground travel of `wheel` in a sub-step whose rim rolls `rolled_mm`: the pending loss
    /// taken out of it, never reversing it.
    pub fn travel(&self, wheel: Wheel, rolled_mm: f64) -> f64 {
        let lost = self.tracks.get(wheel).pending_loss_mm.min(rolled_mm.abs());
        rolled_mm - lost * rolled_mm.signum()
    }

    /// Books a sub-step of `wheel` accepted: its rolled path is now `path_mm` after `rolled_mm`.
    /// A bump crossed starts its loss and load; bumps closer than one sub-step's travel are
    /// taken one per sub-step (a fraction of a millimetre apart, indistinguishable).
    pub fn commit(&mut self, wheel: Wheel, rolled_mm: f64, path_mm: f64) {
        let per_mm = self.settings.bumps_per_m / 1000.0;
        let (loss_mm, load, length_mm) = (
            self.settings.loss_mm,
            self.settings.load,
            self.settings.length_mm,
        );
        let t = self.tracks.get_mut(wheel);
        t.pending_loss_mm -= t.pending_loss_mm.min(rolled_mm.abs());
        if path_mm >= t.next_at_mm {
            let z = t.next_severity;
            t.pending_loss_mm += z * loss_mm;
            t.load = z * load;
            t.load_until_mm = t.next_at_mm + length_mm;
            t.next_at_mm += gap_mm(&mut t.rng, per_mm);
            t.next_severity = bounded_normal(&mut t.rng).abs();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SETTINGS: FloorSettings = FloorSettings {
        bumps_per_m: 2.0,
        loss_mm: 0.3,
        load: 0.1,
        length_mm: 10.0,
    };

    /// Rolls `wheel` forward `metres` in 1 mm steps; the travel lost and the path length loaded.
    fn roll(floor: &mut Floor, wheel: Wheel, metres: u32) -> (f64, f64, u32) {
        let (mut lost, mut loaded, mut bumps) = (0.0, 0.0, 0);
        let mut last_load = 0.0;
        for i in 1..=metres * 1000 {
            let path = f64::from(i);
            lost += 1.0 - floor.travel(wheel, 1.0);
            floor.commit(wheel, 1.0, path);
            let load = floor.load(wheel, path);
            if load > 0.0 {
                loaded += 1.0;
                if load != last_load {
                    bumps += 1;
                }
            }
            last_load = load;
        }
        (lost, loaded, bumps)
    }

    #[test]
    fn bumps_come_at_the_configured_rate_and_cost_the_configured_travel() {
        let mut floor = Floor::new(&SETTINGS, 3);
        let (lost, loaded, bumps) = roll(&mut floor, Wheel::Left, 1000);
        // 2000 bumps expected (Poisson: sd 45); E|z| = √(2/π) = 0.80, so 0.24 mm each.
        assert!((1850..2150).contains(&bumps), "{bumps}");
        let per_bump = lost / f64::from(bumps);
        assert!((per_bump - 0.3 * 0.798).abs() < 0.02, "{per_bump}");
        // Each bump loads the drive for its 10 mm (less where two overlap).
        assert!(loaded > 0.8 * 10.0 * f64::from(bumps) && loaded <= 10.0 * f64::from(bumps));
    }

    #[test]
    fn a_loss_never_reverses_travel_and_wheels_and_seeds_differ() {
        let mut floor = Floor::new(&SETTINGS, 3);
        floor.commit(Wheel::Right, 1.0, 1e9);
        assert!(floor.travel(Wheel::Right, 0.01) >= 0.0);
        assert!(floor.travel(Wheel::Right, -0.01) <= 0.0);
        let first_bump = |seed, wheel| Floor::new(&SETTINGS, seed).tracks.get(wheel).next_at_mm;
        assert_ne!(first_bump(3, Wheel::Left), first_bump(3, Wheel::Right));
        assert_ne!(first_bump(3, Wheel::Left), first_bump(4, Wheel::Left));
        assert_eq!(first_bump(3, Wheel::Left), first_bump(3, Wheel::Left));
    }
}
