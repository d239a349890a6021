//! The turn–drive–turn planner of the paper's section III-A.
//!
//! From (x0, y0, θ0) to (xf, yf, θf): φ = atan2(yf − y0, xf − x0), d = |(xf, yf) − (x0, y0)|,
//! turn θ1 = φ − θ0 on the spot, drive d, turn θ2 = θf − φ. Each step becomes a *terminal pulse
//! count* (TPC), equal for both wheels (opposite signs when rotating).
//!
//! **Cumulative targets.** A TPC must be a whole number of pulses. Rounding each step on its own
//! lets the rounding errors add up: on the paper's platform a 90° turn is 235.6 pulses per wheel,
//! and rounding every turn of a 4 × 4 m square by itself leaves ≈ 29 mm of return error. So the
//! planner keeps the per-wheel targets as whole pulses counted from the start of the plan, and
//! computes every step from the pose those *whole* pulses put the robot in (the quantised pose),
//! not from the nominal one: each step's rounding is then absorbed by the next step instead of
//! carried along. What remains is one heading quantum (one pulse on each wheel in opposite
//! directions, 6.7 mrad) carried along a leg.

use crate::geometry::Geometry;
use crate::odometry::integrate_arc;
use crate::pose::{Pose, wrap_angle};
use crate::settings::MAX_ROOM_SIDE_MM;
use crate::wheels::WheelPair;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Where a plan should end a leg. Without a heading, the robot arrives facing along the leg
/// (no final turn), which is what intermediate waypoints of a route want.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_rad: Option<f64>,
}

impl From<Pose> for Goal {
    fn from(p: Pose) -> Self {
        Goal {
            x_mm: p.x_mm,
            y_mm: p.y_mm,
            heading_rad: Some(p.heading_rad),
        }
    }
}

/// One of the only two motions the platform makes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SegmentKind {
    /// Rotation on the spot about the centre point (positive: counter-clockwise), as quantised.
    Rotate { angle_rad: f64 },
    /// Straight line, as quantised: forward, or backward when negative (correction moves back
    /// up rather than turn round for a miss behind the robot).
    Straight { distance_mm: f64 },
}

impl std::fmt::Display for SegmentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SegmentKind::Rotate { angle_rad } => write!(f, "turn {:+.2}°", angle_rad.to_degrees()),
            SegmentKind::Straight { distance_mm } if *distance_mm < 0.0 => {
                write!(f, "reverse {:.0} mm", -distance_mm)
            }
            SegmentKind::Straight { distance_mm } => write!(f, "drive {distance_mm:.0} mm"),
        }
    }
}

/// A step of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub kind: SegmentKind,
    /// Signed pulses per wheel in this step: equal for a straight line on nominal wheels,
    /// opposite for a rotation (where the two may differ by one pulse, see [`plan`]).
    pub delta: WheelPair<i64>,
    /// Cumulative per-wheel target in pulses since the start of the plan, after this step.
    pub target: WheelPair<i64>,
    /// The pose the robot is in when both wheels are exactly on `target`.
    pub end_pose: Pose,
}

impl Segment {
    /// Terminal pulse count of each wheel for this step.
    pub fn tpc(&self) -> WheelPair<u64> {
        self.delta.map(i64::unsigned_abs)
    }
}

/// A sequence of rotations and straight lines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub start: Pose,
    pub segments: Vec<Segment>,
}

impl Plan {
    /// The pose the plan ends in, exactly on its pulse targets.
    pub fn end_pose(&self) -> Pose {
        self.segments.last().map_or(self.start, |s| s.end_pose)
    }
}

/// The longest leg the planner makes: the diagonal of the largest room the configuration
/// accepts ([`MAX_ROOM_SIDE_MM`] square). Every target and confirmed pose is checked against the
/// room itself before it gets here (`RoomSettings::check_target`), so this is the last line of
/// defence: a pose that got past them (a bug, odometry gone wild) is refused with an error
/// instead of becoming a pulse count that saturates an `i64` and is driven at full command.
pub const MAX_LEG_MM: f64 = MAX_ROOM_SIDE_MM * std::f64::consts::SQRT_2;

/// The largest pulse count a step may have: every whole number up to it is exact in an `f64`,
/// so the `as i64` casts below never saturate or round to a neighbour.
const MAX_PULSES: f64 = (1u64 << 53) as f64;

/// Why a plan could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("the {what} is not a finite number: {value}")]
    NotFinite { what: &'static str, value: f64 },
    #[error(
        "a leg of {distance_mm:.0} mm is longer than the room's diagonal ({max_mm:.0} mm): the \
         pose or the target is not in the room"
    )]
    TooLong { distance_mm: f64, max_mm: f64 },
    #[error("a step of {pulses:.0} pulses is more than the counters can count ({MAX_PULSES})")]
    TooManyPulses { pulses: f64 },
}

fn finite(what: &'static str, value: f64) -> Result<f64, PlanError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PlanError::NotFinite { what, value })
    }
}

/// Refuses a leg from `start` to `goal` longer than `max_mm` (the room's diagonal: no two points
/// in the room are farther apart) or not finite. [`plan_with`] applies it with [`MAX_LEG_MM`];
/// the navigator, which knows the room, with the room's own diagonal.
pub fn check_leg(start: &Pose, goal: &Goal, max_mm: f64) -> Result<f64, PlanError> {
    let x = finite("goal x", goal.x_mm)?;
    let y = finite("goal y", goal.y_mm)?;
    let distance_mm = finite("leg length", (x - start.x_mm).hypot(y - start.y_mm))?;
    if distance_mm > max_mm {
        return Err(PlanError::TooLong {
            distance_mm,
            max_mm,
        });
    }
    Ok(distance_mm)
}

/// Builds a plan through `goals` in order, starting from `start`.
///
/// **Rotation pulse split.** A rotation with equal and opposite counts can only reach headings
/// in steps of one opposite pulse pair (6.7 mrad on the paper's platform); letting the two wheels
/// differ by one pulse halves that step at the cost of moving the centre point by half a pulse.
/// Each rotation takes the split (of the whole-pulse neighbours of the ideal counts) that
/// minimises what it is for: before a straight leg, the miss at the end of that leg; as a final
/// turn, the heading error. Ties go to equal counts, the paper's scheme.
pub fn plan(geometry: &Geometry, start: Pose, goals: &[Goal]) -> Result<Plan, PlanError> {
    plan_with(geometry, PlanOptions::default(), start, goals)
}

/// Choices of the planner, for comparing them (the accuracy benchmark does).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanOptions {
    /// Let a rotation's wheels differ by a pulse (see [`plan`]); false rounds each wheel's
    /// count on its own, the paper's equal-TPC scheme.
    pub split_rotations: bool,
    /// Drive a leg backwards when that turns less in all (θ1 and θ2 together): a goal a few
    /// millimetres behind is a short reverse instead of a half turn, a drive and a half turn
    /// back. Off for route legs, which the robot drives facing along (its bumpers and range
    /// finders look ahead), and for the paper's scheme.
    pub reverse_where_shorter: bool,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            split_rotations: true,
            reverse_where_shorter: false,
        }
    }
}

/// [`plan`] with explicit options.
pub fn plan_with(
    geometry: &Geometry,
    options: PlanOptions,
    start: Pose,
    goals: &[Goal],
) -> Result<Plan, PlanError> {
    finite("start x", start.x_mm)?;
    finite("start y", start.y_mm)?;
    finite("start heading", start.heading_rad)?;
    let mut builder = Builder {
        geometry,
        options,
        pose: start,
        target: WheelPair::splat(0),
        segments: Vec::new(),
        backwards: false,
    };
    for goal in goals {
        let x = finite("goal x", goal.x_mm)?;
        let y = finite("goal y", goal.y_mm)?;
        let heading = goal
            .heading_rad
            .map(|h| finite("goal heading", h))
            .transpose()?;
        let point = Point2::new(x, y);

        let offset = point - builder.pose.position();
        let distance_mm = check_leg(&builder.pose, goal, MAX_LEG_MM)?;
        if whole_pulses(geometry.pulses_for_mm(distance_mm))? > 0 {
            let forward = offset.y.atan2(offset.x);
            builder.backwards = options.reverse_where_shorter
                && turning(&builder.pose, forward + PI, heading)
                    < turning(&builder.pose, forward, heading);
            let phi = if builder.backwards {
                wrap_angle(forward + PI)
            } else {
                forward
            };
            builder.rotate(
                wrap_angle(phi - builder.pose.heading_rad),
                Aim::Toward(point),
            )?;
            builder.straight_to(point)?;
        }
        if let Some(h) = heading {
            builder.rotate(wrap_angle(h - builder.pose.heading_rad), Aim::Heading(h))?;
        }
    }
    Ok(Plan {
        start,
        segments: builder.segments,
    })
}

/// A pulse count rounded to whole pulses, refused where the cast to `i64` would not be exact
/// (a geometry with a vanishing `mm_per_pulse`; `[platform]`'s check refuses one first).
fn whole_pulses(pulses: f64) -> Result<i64, PlanError> {
    let rounded = pulses.round();
    if rounded.is_finite() && rounded.abs() <= MAX_PULSES {
        Ok(rounded as i64)
    } else {
        Err(PlanError::TooManyPulses { pulses })
    }
}

/// How much a leg driven facing `phi` turns in all: to face it, and from it to `heading`.
fn turning(from: &Pose, phi: f64, heading: Option<f64>) -> f64 {
    wrap_angle(phi - from.heading_rad).abs() + heading.map_or(0.0, |h| wrap_angle(h - phi).abs())
}

/// What a rotation is for, to choose its pulse split.
#[derive(Clone, Copy)]
enum Aim {
    /// Face a point the next straight leg drives to.
    Toward(Point2<f64>),
    /// End on a heading.
    Heading(f64),
}

struct Builder<'g> {
    geometry: &'g Geometry,
    options: PlanOptions,
    /// Quantised pose: where whole-pulse targets put the robot.
    pose: Pose,
    target: WheelPair<i64>,
    segments: Vec<Segment>,
    /// The current leg is driven backwards.
    backwards: bool,
}

impl Builder<'_> {
    /// Where `delta` pulses take the robot from `from`.
    fn moved(&self, from: &Pose, delta: WheelPair<i64>) -> Pose {
        let travel = self.geometry.wheel_travel_mm(delta);
        integrate_arc(from, travel.left, travel.right, self.geometry.wheel_base_mm)
    }

    /// Whole pulses per wheel of a straight leg from `from` that gets closest to `point`:
    /// the projection of the offset on the heading (never against the leg's direction).
    fn straight_pulses(
        &self,
        from: &Pose,
        point: Point2<f64>,
    ) -> Result<WheelPair<i64>, PlanError> {
        let offset = point - from.position();
        let along = offset.x * from.heading_rad.cos() + offset.y * from.heading_rad.sin();
        let along = if self.backwards {
            along.min(0.0)
        } else {
            along.max(0.0)
        };
        let pulses = self
            .geometry
            .wheel_pulses_for_travel(WheelPair::splat(along));
        Ok(WheelPair::new(
            whole_pulses(pulses.left)?,
            whole_pulses(pulses.right)?,
        ))
    }

    fn rotate(&mut self, angle_rad: f64, aim: Aim) -> Result<(), PlanError> {
        let travel = self.geometry.wheel_travel_for_rotation_mm(angle_rad);
        let ideal = self
            .geometry
            .wheel_pulses_for_travel(WheelPair::new(-travel, travel));
        let split = self.options.split_rotations;
        let neighbours = |p: f64| -> Result<Vec<i64>, PlanError> {
            if split {
                Ok(vec![whole_pulses(p.floor())?, whole_pulses(p.ceil())?])
            } else {
                Ok(vec![whole_pulses(p)?])
            }
        };
        let mut best: Option<(f64, WheelPair<i64>)> = None;
        let (lefts, rights) = (neighbours(ideal.left)?, neighbours(ideal.right)?);
        for &left in &lefts {
            for &right in &rights {
                let delta = WheelPair::new(left, right);
                let after = self.moved(&self.pose, delta);
                let miss = match aim {
                    Aim::Toward(point) => {
                        let end = self.moved(&after, self.straight_pulses(&after, point)?);
                        (end.position() - point).norm()
                    }
                    Aim::Heading(h) => {
                        // Heading error carried over a metre, plus the centre point's shift.
                        wrap_angle(after.heading_rad - h).abs() * 1000.0
                            + (after.position() - self.pose.position()).norm()
                    }
                };
                // Prefer equal counts on a tie (within a micrometre).
                let cost = miss + if left.abs() == right.abs() { 0.0 } else { 1e-3 };
                if best.is_none_or(|(c, _)| cost < c) {
                    best = Some((cost, delta));
                }
            }
        }
        if let Some((_, delta)) = best
            && delta != WheelPair::splat(0)
        {
            let travel = self.geometry.wheel_travel_mm(delta);
            let angle_rad = self
                .geometry
                .rotation_for_travel_difference(travel.right - travel.left);
            self.push(delta, SegmentKind::Rotate { angle_rad });
        }
        Ok(())
    }

    fn straight_to(&mut self, point: Point2<f64>) -> Result<(), PlanError> {
        let delta = self.straight_pulses(&self.pose, point)?;
        if delta != WheelPair::splat(0) {
            let travel = self.geometry.wheel_travel_mm(delta);
            let distance_mm = (travel.left + travel.right) / 2.0;
            self.push(delta, SegmentKind::Straight { distance_mm });
        }
        Ok(())
    }

    fn push(&mut self, delta: WheelPair<i64>, kind: SegmentKind) {
        self.target = self.target.zip_with(delta, |t, d| t + d);
        self.pose = self.moved(&self.pose, delta);
        self.segments.push(Segment {
            kind,
            delta,
            target: self.target,
            end_pose: self.pose,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    const G: Geometry = Geometry::PAPER;

    fn kinds(plan: &Plan) -> Vec<SegmentKind> {
        plan.segments.iter().map(|s| s.kind).collect()
    }

    #[test]
    fn turn_drive_turn_in_all_four_quadrants() {
        // (goal offset, expected φ)
        let cases = [
            ((1000.0, 1000.0), PI / 4.0),
            ((-1000.0, 1000.0), 3.0 * PI / 4.0),
            ((-1000.0, -1000.0), -3.0 * PI / 4.0),
            ((1000.0, -1000.0), -PI / 4.0),
        ];
        for ((dx, dy), phi) in cases {
            let start = Pose::new(100.0, 100.0, 0.0);
            let goal = Pose::new(100.0 + dx, 100.0 + dy, 0.0);
            let p = plan(&G, start, &[goal.into()]).unwrap();
            assert_eq!(p.segments.len(), 3, "{dx},{dy}");
            let SegmentKind::Rotate { angle_rad: t1 } = p.segments[0].kind else {
                panic!("first step must turn")
            };
            assert!(
                (t1 - phi).abs() < G.heading_per_opposite_pulse_pair(),
                "θ1 {t1} vs φ {phi}"
            );
            let SegmentKind::Straight { distance_mm } = p.segments[1].kind else {
                panic!("second step must drive")
            };
            assert!((distance_mm - 2000.0_f64.sqrt() * 1000.0_f64.sqrt()).abs() <= 1.0);
            let SegmentKind::Rotate { angle_rad: t2 } = p.segments[2].kind else {
                panic!("third step must turn")
            };
            assert!((t1 + t2).abs() < G.heading_per_opposite_pulse_pair());
            // Rotation wheels are opposite (within the one-pulse split), straight-line wheels equal.
            let turn = p.segments[0].delta;
            assert!(
                turn.left.signum() == -turn.right.signum() && (turn.left + turn.right).abs() <= 1
            );
            assert_eq!(p.segments[1].delta.left, p.segments[1].delta.right);
            // The plan's own end pose misses by at most half a heading quantum carried along d,
            // plus half a pulse of distance.
            let e = goal.error_of(&p.end_pose());
            let d = dx.hypot(dy);
            let bound = d * G.heading_per_opposite_pulse_pair() / 2.0 + G.mm_per_pulse / 2.0;
            assert!(e.distance_mm <= bound, "{e:?} > {bound}");
        }
    }

    #[test]
    fn turns_take_the_short_way_across_the_angle_wrap() {
        // Facing 170°, the goal lies at −170°: the turn is +20°, not −340°.
        let start = Pose::from_degrees(0.0, 0.0, 170.0);
        let goal = Goal {
            x_mm: 1000.0 * (-170f64).to_radians().cos(),
            y_mm: 1000.0 * (-170f64).to_radians().sin(),
            heading_rad: None,
        };
        let p = plan(&G, start, &[goal]).unwrap();
        let SegmentKind::Rotate { angle_rad } = p.segments[0].kind else {
            panic!("must turn first")
        };
        assert!((angle_rad.to_degrees() - 20.0).abs() < 0.5, "{angle_rad}");
        // θ2 = θf − φ also wraps: from φ = −170° to θf = 175° is −15°.
        let p = plan(
            &G,
            start,
            &[Pose::from_degrees(goal.x_mm, goal.y_mm, 175.0).into()],
        )
        .unwrap();
        let SegmentKind::Rotate { angle_rad } = p.segments[2].kind else {
            panic!("must turn last")
        };
        assert!((angle_rad.to_degrees() + 15.0).abs() < 0.5, "{angle_rad}");
    }

    #[test]
    fn zero_length_steps_are_skipped() {
        let start = Pose::from_degrees(500.0, 500.0, 0.0);
        // Pure rotation: no θ1, no straight.
        let p = plan(&G, start, &[Pose::from_degrees(500.0, 500.0, 90.0).into()]).unwrap();
        assert_eq!(p.segments.len(), 1);
        assert!(matches!(p.segments[0].kind, SegmentKind::Rotate { .. }));
        // Pure translation along the heading: only the straight.
        let p = plan(&G, start, &[Pose::from_degrees(1500.0, 500.0, 0.0).into()]).unwrap();
        assert_eq!(
            kinds(&p),
            vec![SegmentKind::Straight {
                distance_mm: 1000.0
            }]
        );
        // Already there (below half a pulse): nothing at all.
        let p = plan(&G, start, &[Pose::from_degrees(500.4, 500.0, 0.1).into()]).unwrap();
        assert!(p.segments.is_empty());
        assert_eq!(p.end_pose(), start);
    }

    #[test]
    fn targets_are_cumulative_per_wheel() {
        let start = Pose::default();
        let goals = [
            Pose::from_degrees(1000.0, 0.0, 90.0).into(),
            Pose::from_degrees(1000.0, 1000.0, 180.0).into(),
        ];
        let p = plan(&G, start, &goals).unwrap();
        let mut sum = WheelPair::splat(0_i64);
        for s in &p.segments {
            sum = sum.zip_with(s.delta, |a, b| a + b);
            assert_eq!(s.target, sum);
            assert_eq!(s.tpc(), s.delta.map(i64::unsigned_abs));
        }
    }

    #[test]
    fn rejects_non_finite_input() {
        let err = plan(
            &G,
            Pose::default(),
            &[Goal {
                x_mm: f64::NAN,
                y_mm: 0.0,
                heading_rad: None,
            }],
        );
        assert!(matches!(
            err,
            Err(PlanError::NotFinite { what: "goal x", .. })
        ));
    }

    /// The drive of 18446744073709551616 mm: a goal a million kilometres away (or a
    /// start there) is refused, not cast to a saturated pulse count.
    #[test]
    fn a_leg_longer_than_any_room_is_refused_not_saturated() {
        let far = Goal {
            x_mm: 1e12,
            y_mm: -5.0,
            heading_rad: None,
        };
        let err = plan(&G, Pose::new(700.0, 700.0, 0.0), &[far]).unwrap_err();
        assert!(matches!(err, PlanError::TooLong { .. }), "{err}");
        let err = plan(
            &G,
            Pose::new(1e308, 0.0, 0.0),
            &[Pose::new(-1e308, 0.0, 0.0).into()],
        );
        assert!(
            matches!(
                err,
                Err(PlanError::NotFinite {
                    what: "leg length",
                    ..
                })
            ),
            "{err:?}"
        );
        let diagonal = Goal {
            x_mm: MAX_ROOM_SIDE_MM,
            y_mm: MAX_ROOM_SIDE_MM,
            heading_rad: None,
        };
        assert!(plan(&G, Pose::default(), &[diagonal]).is_ok());
    }

    #[test]
    fn a_leg_longer_than_the_rooms_diagonal_is_refused() {
        let start = Pose::new(700.0, 700.0, 0.0);
        let across = Goal {
            x_mm: 3700.0,
            y_mm: 4700.0,
            heading_rad: None,
        };
        assert_eq!(check_leg(&start, &across, 5000.0), Ok(5000.0));
        assert!(matches!(
            check_leg(&start, &across, 4999.0),
            Err(PlanError::TooLong { max_mm, .. }) if max_mm == 4999.0
        ));
    }

    /// A geometry whose pulse is vanishingly small turns an ordinary leg into more pulses than an
    /// `f64` counts exactly: refused, not rounded into a wrong count.
    #[test]
    fn a_step_of_more_pulses_than_are_exact_is_refused() {
        let fine = Geometry {
            mm_per_pulse: 1e-15,
            ..G
        };
        let err = plan(
            &fine,
            Pose::default(),
            &[Pose::new(1000.0, 0.0, 0.0).into()],
        );
        assert!(
            matches!(err, Err(PlanError::TooManyPulses { .. })),
            "{err:?}"
        );
    }

    /// The 4 × 4 m square driven from the whole-pulse targets returns close to the start;
    /// rounding each 90° turn on its own (the naive way) does not.
    #[test]
    fn splitting_rotations_lands_closer_than_equal_counts() {
        // Over many random legs, the split never does worse at the end of the next leg, and
        // does better on average.
        let (mut split_total, mut equal_total) = (0.0, 0.0);
        for i in 0..200 {
            let angle = -3.0 + 6.0 * (i as f64 * 0.618_034).fract();
            let goal = Goal {
                x_mm: 3000.0 * angle.cos(),
                y_mm: 3000.0 * angle.sin(),
                heading_rad: None,
            };
            let miss = |split_rotations| {
                let p = plan_with(
                    &G,
                    PlanOptions {
                        split_rotations,
                        ..PlanOptions::default()
                    },
                    Pose::default(),
                    &[goal],
                )
                .unwrap();
                (p.end_pose().position() - Point2::new(goal.x_mm, goal.y_mm)).norm()
            };
            let (split, equal) = (miss(true), miss(false));
            assert!(
                split <= equal + 1e-9,
                "leg {i}: split {split} > equal {equal}"
            );
            split_total += split;
            equal_total += equal;
        }
        assert!(
            split_total < 0.8 * equal_total,
            "split {split_total} vs equal {equal_total}"
        );
    }

    #[test]
    fn cumulative_rounding_keeps_the_square_closed() {
        let start = Pose::from_degrees(0.0, 0.0, 0.0);
        let corners = [(4000.0, 0.0), (4000.0, 4000.0), (0.0, 4000.0), (0.0, 0.0)];
        let goals: Vec<Goal> = corners
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Pose::new(x, y, (i as f64 + 1.0) * FRAC_PI_2).into())
            .collect();
        let p = plan(&G, start, &goals).unwrap();
        let cumulative = replay(start, p.segments.iter().map(|s| s.delta));
        let e_cum = start.error_of(&cumulative);

        // Naive: each step rounded from the nominal (unquantised) geometry.
        let turn = G.pulses_for_rotation(FRAC_PI_2).round() as i64;
        let leg = G.pulses_for_mm(4000.0).round() as i64;
        let naive_steps = (0..4).flat_map(|_| [WheelPair::splat(leg), WheelPair::new(-turn, turn)]);
        let naive = replay(start, naive_steps);
        let e_naive = start.error_of(&naive);

        assert!(e_cum.distance_mm < 15.0, "cumulative: {e_cum:?}");
        assert!(e_cum.heading_rad.abs() <= G.heading_per_opposite_pulse_pair() / 2.0 + 1e-12);
        assert!(e_naive.distance_mm > 20.0, "naive: {e_naive:?}");
        assert!(e_cum.distance_mm < e_naive.distance_mm / 2.0);
    }

    /// A correction 2 mm behind the robot, keeping its heading: a 2 mm reverse, no turn at all
    /// (forwards it would be a half turn, 2 mm and a half turn back).
    #[test]
    fn a_small_miss_behind_is_a_short_reverse() {
        let start = Pose::from_degrees(1000.0, 1000.0, 30.0);
        let behind = Pose::from_degrees(
            1000.0 - 2.0 * 30f64.to_radians().cos(),
            1000.0 - 2.0 * 30f64.to_radians().sin(),
            30.0,
        );
        let reversing = PlanOptions {
            reverse_where_shorter: true,
            ..PlanOptions::default()
        };
        let p = plan_with(&G, reversing, start, &[behind.into()]).unwrap();
        assert_eq!(
            kinds(&p),
            vec![SegmentKind::Straight { distance_mm: -2.0 }],
            "{p:?}"
        );
        assert_eq!(p.segments[0].delta, WheelPair::splat(-1));
        assert_eq!(p.segments[0].kind.to_string(), "reverse 2 mm");
        assert!(behind.error_of(&p.end_pose()).distance_mm < 1e-9);
        // The forward-only planner turns round for it.
        let forward = plan(&G, start, &[behind.into()]).unwrap();
        assert_eq!(forward.segments.len(), 3);
        let turned: f64 = forward
            .segments
            .iter()
            .filter_map(|s| match s.kind {
                SegmentKind::Rotate { angle_rad } => Some(angle_rad.abs()),
                SegmentKind::Straight { .. } => None,
            })
            .sum();
        assert!(turned > 6.0, "{turned}");
    }

    /// Reversing is taken only where it turns less: a goal ahead, or behind but needing to face
    /// away from the robot, is still driven forwards.
    #[test]
    fn reverse_only_where_it_turns_less() {
        let reversing = PlanOptions {
            reverse_where_shorter: true,
            ..PlanOptions::default()
        };
        let start = Pose::from_degrees(0.0, 0.0, 0.0);
        for goal in [
            Pose::from_degrees(1000.0, 100.0, 0.0),
            Pose::from_degrees(-1000.0, 0.0, 180.0),
        ] {
            let p = plan_with(&G, reversing, start, &[goal.into()]).unwrap();
            assert_eq!(p, plan(&G, start, &[goal.into()]).unwrap(), "{goal}");
        }
        // Behind and keeping the heading: backwards, and on target.
        let goal = Pose::from_degrees(-1000.0, -50.0, 0.0);
        let p = plan_with(&G, reversing, start, &[goal.into()]).unwrap();
        let straight = p
            .segments
            .iter()
            .find_map(|s| match s.kind {
                SegmentKind::Straight { distance_mm } => Some(distance_mm),
                SegmentKind::Rotate { .. } => None,
            })
            .unwrap();
        assert!(straight < -990.0, "{p:?}");
        let e = goal.error_of(&p.end_pose());
        assert!(e.distance_mm < 2.0 && e.heading_rad.abs() < 0.004, "{e:?}");
    }

    fn replay(start: Pose, deltas: impl Iterator<Item = WheelPair<i64>>) -> Pose {
        deltas.fold(start, |pose, d| {
            integrate_arc(
                &pose,
                2.0 * d.left as f64,
                2.0 * d.right as f64,
                G.wheel_base_mm,
            )
        })
    }
}
