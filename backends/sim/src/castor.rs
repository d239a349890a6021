//! `[sim.castor]`: the two free-wheeling castors at the rear and the load they put on the drives.
//!
//! The paper's platform stands on its two drive wheels and two rear castors (section II), and its
//! appendix analyses the castor's forces (eqs. 8–17, Fig. 9): rolling friction `F_r` along the
//! castor wheel, and a lateral force `F_s = T/d` at its contact while it swivels, `T` the friction
//! moment of the swivel (bearing and the tyre's scrub), `d` the castor's trail. Both reach the
//! platform at the swivel axis, `h` behind the drive axle and `±spacing/2` to the side, and the
//! drive wheels must balance them: the castors' pull along the platform is shared by both wheels,
//! their moment about the axle centre `M` loads one wheel by `M/b` more and the other by as much
//! less (the paper's eq. 15 is this balance for a castor at 90°, its worst case).
//!
//! The moment is largest just after a change of motion: after an in-place turn both castors point
//! sideways, and the next straight leg has to swivel them round — for a few trails of travel they
//! push sideways on the platform `h` behind the axle, one wheel carries more and the heading
//! swings until the PI controller has corrected it (the paper's "temporary deviation" leaving a
//! parallel distortion, Fig. 6b, 7); at the start of a turn the castors, trailing straight, resist
//! being swung across. Direction-dependent and decaying, exactly because the castor aligns itself.
//!
//! Kinematics: a castor's wheel does not slip sideways, so its heading `φ` (platform frame, the
//! direction from its contact to its swivel) turns at `φ' = (v_m · n)/d − ψ'`, `v_m` the swivel
//! axis's velocity, `n ⟂ φ`, `ψ'` the platform's yaw rate: straight ahead, the misalignment `β`
//! decays as `tan(β/2) ∝ e^{−s/d}` over the travel `s`. The lateral force is Coulomb friction
//! against the swivel, `−(T/d)·sign(φ')`, regularised below the swivel rate of a 2° misalignment
//! (the castor tyre's slip angle under that force: a castor never quite aligns, nor chatters); the
//! platform also takes the reaction moment `T·sign(φ')` of the swivel bearing (eq. 13's `−2T`).
//! The rolling friction is `F_r` along the castor wheel, scaled by the share of the axis's
//! motion that is rolling (`cos β`: a wheel dragged sideways does not roll).
//!
//! The forces are fractions of one drive's full force (like `sim.friction` and the loads), and
//! act on a drive only while it turns: a castor is friction, it holds but never pushes a platform
//! at rest. Each castor's `T` is `swivel_load·d·(1 + spread·z)`; the castors start pointing
//! anywhere (uniform), as a robot put down for an experiment leaves them. Both draws come from the
//! castor's stream of `sim.seed`.
//!
//! Realistic profile (docs/simulator-errors.md): `h = 350 mm`, `spacing = 400 mm`, trail
//! `d = 30 mm`; `T ≈ 0.15 N·m` (scrub of a 75 mm rubber castor wheel under ~60 N turning while it
//! rolls, plus its swivel race) so `T/d ≈ 5 N` per castor, 5 % of a drive's ~100 N full force;
//! `F_r ≈ 1 N` (1.5 % of the castor's load), 1 %.

use crate::streams::{BOUND_SIGMAS, Source, bounded_normal, stream};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::WheelPair;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Misalignment below which a castor's swivel friction is regularised (module docs).
const STICK_RAD: f64 = 2.0 * PI / 180.0;

/// Swivel-axis speed below which a castor exerts nothing (the platform is at rest).
const STILL_MM_S: f64 = 1e-6;

/// `[sim.castor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CastorSettings {
    /// Distance of the castors' swivel axes behind the drive axle, (0, 2000] mm.
    pub offset_mm: f64,
    /// Distance between the two castors' swivel axes, [0, 2000] mm.
    pub spacing_mm: f64,
    /// Trail `d`: from a swivel axis to its wheel's contact, (0, 200] mm.
    pub trail_mm: f64,
    /// Lateral force `T/d` of a swivelling castor, a fraction of one drive's full force, [0, 0.3].
    pub swivel_load: f64,
    /// Rolling friction of a castor, a fraction of one drive's full force, [0, 0.1].
    pub rolling_load: f64,
    /// Relative standard deviation of the swivel friction between the castors, [0, 1].
    pub spread: f64,
}

impl CastorSettings {
    pub fn check(&self, c: &mut Checker) {
        let k = "sim.castor";
        let mm = |c: &mut Checker, key: &str, value: f64, lo: f64, hi: f64| {
            c.within(&format!("{k}.{key}"), value, lo, hi, "millimetres");
        };
        c.positive(&format!("{k}.offset_mm"), self.offset_mm, "mm");
        mm(c, "offset_mm", self.offset_mm, 0.0, 2000.0);
        mm(c, "spacing_mm", self.spacing_mm, 0.0, 2000.0);
        c.positive(&format!("{k}.trail_mm"), self.trail_mm, "mm");
        mm(c, "trail_mm", self.trail_mm, 0.0, 200.0);
        let fraction = "(a fraction of full drive)";
        c.within(
            &format!("{k}.swivel_load"),
            self.swivel_load,
            0.0,
            0.3,
            fraction,
        );
        c.within(
            &format!("{k}.rolling_load"),
            self.rolling_load,
            0.0,
            0.1,
            fraction,
        );
        c.within(&format!("{k}.spread"), self.spread, 0.0, 1.0, "(a ratio)");
    }

    /// The largest load the castors can put on one drive, either way: every castor force at its
    /// largest, along the platform and as a moment over the wheel base `base_mm`.
    pub fn max_load(&self, base_mm: f64) -> f64 {
        let swivel = self.swivel_load * (1.0 + BOUND_SIGMAS * self.spread);
        let force = swivel + self.rolling_load;
        let arm = self.offset_mm.hypot(self.spacing_mm / 2.0) + self.trail_mm;
        2.0 * force * (0.5 + arm / base_mm.max(1.0))
    }
}

/// One castor: where its swivel axis sits, where it points, how hard it swivels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Castor {
    /// Swivel axis in the platform frame (x forward, y left), mm.
    x_mm: f64,
    y_mm: f64,
    /// Heading `φ` in the platform frame, (−π, π].
    heading_rad: f64,
    /// `heading_rad.sin_cos()`, kept with it: every sub-step reads it twice (the loads before
    /// the step, the swivel after it) and changes it once.
    trig: (f64, f64),
    /// `T/d`, a fraction of full drive.
    swivel: f64,
}

impl Castor {
    fn set_heading(&mut self, heading_rad: f64) {
        self.heading_rad = heading_rad;
        self.trig = heading_rad.sin_cos();
    }

    /// The swivel axis's velocity (platform frame) for the platform's speed and yaw rate.
    fn velocity(&self, speed_mm_s: f64, yaw_rad_s: f64) -> (f64, f64) {
        (speed_mm_s - yaw_rad_s * self.y_mm, yaw_rad_s * self.x_mm)
    }
}

/// The two castors and their state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Castors {
    castors: [Castor; 2],
    trail_mm: f64,
    rolling: f64,
    base_mm: f64,
}

impl Castors {
    /// The castors of a platform whose drive wheels are `base_mm` apart.
    pub fn new(settings: &CastorSettings, base_mm: f64, seed: u64) -> Self {
        let castor = |part: u64, y_mm: f64| {
            let mut rng = stream(seed, Source::Castor, part);
            let swivel = (settings.swivel_load
                * (1.0 + settings.spread * bounded_normal(&mut rng)))
            .max(0.0);
            let mut castor = Castor {
                x_mm: -settings.offset_mm,
                y_mm,
                heading_rad: 0.0,
                trig: (0.0, 1.0),
                swivel,
            };
            castor.set_heading(wrap(rng.random_range(-PI..PI)));
            castor
        };
        let half = settings.spacing_mm / 2.0;
        Castors {
            castors: [castor(0, half), castor(1, -half)],
            trail_mm: settings.trail_mm,
            rolling: settings.rolling_load,
            base_mm: base_mm.max(1.0),
        }
    }

    /// The force each drive must add along the platform's forward direction (a fraction of full
    /// drive; negative where the castors' moment helps it) to balance the castors while the
    /// platform moves at `speed_mm_s` and turns at `yaw_rad_s`.
    pub fn loads(&self, speed_mm_s: f64, yaw_rad_s: f64) -> WheelPair<f64> {
        let (mut fx, mut moment) = (0.0, 0.0);
        for c in &self.castors {
            let (vx, vy) = c.velocity(speed_mm_s, yaw_rad_s);
            let v = vx.hypot(vy);
            if v < STILL_MM_S {
                continue;
            }
            let (sin, cos) = c.trig;
            let rolling = vx * cos + vy * sin;
            let swivel_rate = (vy * cos - vx * sin) / self.trail_mm - yaw_rad_s;
            let stick_rate = v * STICK_RAD.sin() / self.trail_mm;
            let sense = (swivel_rate / stick_rate).clamp(-1.0, 1.0);
            let along = -self.rolling * rolling / v;
            let across = -c.swivel * sense;
            let (f_x, f_y) = (along * cos - across * sin, along * sin + across * cos);
            fx += f_x;
            moment += c.x_mm * f_y - c.y_mm * f_x + c.swivel * self.trail_mm * sense;
        }
        let turn = 2.0 * moment / self.base_mm;
        WheelPair::new((-fx + turn) / 2.0, (-fx - turn) / 2.0)
    }

    /// [`Castors::loads`] for the drive wheels' rim speeds (forward positive).
    pub fn loads_at(&self, rim_mm_s: WheelPair<f64>) -> WheelPair<f64> {
        self.loads(
            (rim_mm_s.left + rim_mm_s.right) / 2.0,
            (rim_mm_s.right - rim_mm_s.left) / self.base_mm,
        )
    }

    /// Swivels the castors after the platform's centre moved `forward_mm` along its heading and
    /// turned by `yaw_rad` (one physics sub-step: a small fraction of the trail).
    pub fn commit(&mut self, forward_mm: f64, yaw_rad: f64) {
        for c in &mut self.castors {
            let (dx, dy) = c.velocity(forward_mm, yaw_rad);
            let (sin, cos) = c.trig;
            c.set_heading(wrap(
                c.heading_rad + (dy * cos - dx * sin) / self.trail_mm - yaw_rad,
            ));
        }
    }

    /// Each castor's heading in the platform frame, radians (left castor first).
    #[cfg(test)]
    pub fn headings(&self) -> [f64; 2] {
        self.castors.map(|c| c.heading_rad)
    }

    #[cfg(test)]
    pub fn set_headings(&mut self, headings: [f64; 2]) {
        for (c, h) in self.castors.iter_mut().zip(headings) {
            c.set_heading(wrap(h));
        }
    }
}

/// `angle` in (−π, π]: `angle.rem_euclid(2π)`, less 2π above π. The remainder's division is
/// skipped where it is `angle` itself (|angle| < 2π: every sub-step's heading), so the result is
/// the same bit for bit (`wrapping_is_rem_euclid_bit_for_bit`).
fn wrap(angle: f64) -> f64 {
    if angle.abs() < TAU {
        let a = if angle < 0.0 { angle + TAU } else { angle };
        if a > PI { a - TAU } else { a }
    } else {
        wrap_far(angle)
    }
}

/// [`wrap`] with the remainder taken. Kept out of line: inlined, the compiler computes the
/// remainder on every call and selects (a `fmod` call each sub-step for each castor).
#[inline(never)]
fn wrap_far(angle: f64) -> f64 {
    let a = angle.rem_euclid(TAU);
    if a > PI { a - TAU } else { a }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> CastorSettings {
        CastorSettings {
            offset_mm: 350.0,
            spacing_mm: 400.0,
            trail_mm: 30.0,
            swivel_load: 0.05,
            rolling_load: 0.01,
            spread: 0.0,
        }
    }

    fn castors(headings: [f64; 2]) -> Castors {
        let mut c = Castors::new(&settings(), 600.0, 1);
        c.set_headings(headings);
        c
    }

    #[test]
    fn wrapping_is_rem_euclid_bit_for_bit() {
        let reference = |angle: f64| {
            let a = angle.rem_euclid(2.0 * PI);
            if a > PI { a - 2.0 * PI } else { a }
        };
        let specials = [
            0.0,
            -0.0,
            PI,
            -PI,
            TAU,
            -TAU,
            1e-300,
            -1e-300,
            7.0 * PI,
            f64::NAN,
        ];
        let spread = (-40_000..40_000).map(|i| f64::from(i) * 4.1e-4);
        for angle in specials.into_iter().chain(spread) {
            assert_eq!(wrap(angle).to_bits(), reference(angle).to_bits(), "{angle}");
        }
    }

    /// Drives straight ahead `mm` in 0.5 mm steps.
    fn roll(c: &mut Castors, mm: f64) {
        for _ in 0..(mm / 0.5).round() as usize {
            c.commit(0.5, 0.0);
        }
    }

    #[test]
    fn aligned_castors_only_roll_and_load_both_wheels_alike() {
        let c = castors([0.0, 0.0]);
        let loads = c.loads(300.0, 0.0);
        assert!((loads.left - 0.01).abs() < 1e-12 && (loads.right - 0.01).abs() < 1e-12);
        let mut moved = c;
        roll(&mut moved, 500.0);
        assert_eq!(moved.headings(), [0.0, 0.0]);
        assert_eq!(c.loads(0.0, 0.0), WheelPair::splat(0.0));
    }

    #[test]
    fn a_sideways_castor_swivels_round_within_a_few_trails() {
        let mut c = castors([PI / 2.0, PI / 2.0]);
        // tan(β/2) = e^{−s/d}: from 90°, 40.4° after one trail and 5.7° after three.
        roll(&mut c, 30.0);
        let one = c.headings()[0].to_degrees();
        assert!((one - 40.4).abs() < 0.5, "{one}");
        roll(&mut c, 60.0);
        let three = c.headings()[0].to_degrees();
        assert!((three - 5.7).abs() < 0.2, "{three}");
        assert_eq!(c.headings()[0], c.headings()[1]);
    }

    #[test]
    fn castors_swung_by_a_turn_load_one_wheel_until_they_have_swivelled() {
        // After a counter-clockwise turn in place the rear castors point to the right (the rear
        // swings right), the outer (left) one further round than the inner one.
        let mut c = castors([0.0, 0.0]);
        for _ in 0..2000 {
            c.commit(0.0, 0.001);
        }
        let [left, right] = c.headings();
        assert!(left < right && right < -1.0, "{left} {right}");
        // Starting straight, both swivel back; their pushes nearly balance while both swivel,
        // but the inner one aligns first and the outer one's push, 200 mm left of the centre,
        // then turns the platform left: the left wheel carries more, for the first ~100 mm.
        let (mut peak, mut area, mut s) = (0.0_f64, 0.0, 0.0);
        while s < 300.0 {
            let l = c.loads(300.0, 0.0);
            let diff = l.left - l.right;
            peak = peak.max(diff);
            area += diff * 0.5;
            c.commit(0.5, 0.0);
            s += 0.5;
        }
        assert!(peak > 0.03, "{peak}");
        assert!(area > 1.0, "{area}");
        let later = c.loads(300.0, 0.0);
        assert!((later.left - later.right).abs() < 1e-3, "{later:?}");
        // A clockwise turn mirrors it.
        let mut mirrored = castors([0.0, 0.0]);
        for _ in 0..2000 {
            mirrored.commit(0.0, -0.001);
        }
        let [l, r] = mirrored.headings();
        assert!((l + right).abs() < 1e-9 && (r + left).abs() < 1e-9);
    }

    #[test]
    fn starting_a_turn_the_trailing_castors_resist_being_swung() {
        let c = castors([0.0, 0.0]);
        // Counter-clockwise in place: the left wheel runs backward, the right forward. Both have
        // to work against the castors: the right pushes forward more, the left backward more.
        let loads = c.loads(0.0, 0.5);
        assert!(loads.right > 0.05 && loads.left < -0.05, "{loads:?}");
    }

    #[test]
    fn loads_stay_within_their_bound_and_repeat_with_the_seed() {
        let s = CastorSettings {
            spread: 0.5,
            ..settings()
        };
        let bound = s.max_load(600.0);
        for seed in 0..50 {
            let c = Castors::new(&s, 600.0, seed);
            for (v, w) in [(300.0, 0.0), (0.0, 1.0), (-300.0, 0.3), (30.0, -2.0)] {
                let l = c.loads(v, w);
                assert!(
                    l.left.abs() <= bound && l.right.abs() <= bound,
                    "{l:?} {bound}"
                );
            }
        }
        assert_eq!(Castors::new(&s, 600.0, 3), Castors::new(&s, 600.0, 3));
        assert_ne!(Castors::new(&s, 600.0, 3), Castors::new(&s, 600.0, 4));
    }

    #[test]
    fn wrap_keeps_angles_in_the_half_open_circle() {
        assert_eq!(wrap(PI), PI);
        assert!((wrap(-PI) - PI).abs() < 1e-12);
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
    }
}
