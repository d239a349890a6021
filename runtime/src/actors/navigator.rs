//! Driving to goals, the async shell around the pure planner and arrival judgement: plans each
//! goal from the odometry pose actually reached, and finishes with a short correction move when
//! the final pose misses by more than a tolerance.
//!
//! A plan made at once for several goals carries each leg's residual (a heading quantum, a
//! controller transient) into the next; planning goal by goal from odometry lets every leg start
//! from where the robot is. The correction move is an ordinary turn–drive–turn, so the platform
//! still only makes the paper's two motions.

use crate::actors::authority::PlanGate;
use crate::actors::motion::{MotionError, PlanOutcome};
use crate::actors::odometer::OdometerHandle;
use crate::arrival::Tolerance;
use crate::arrival::{Arrival, misses};
use crate::authority::Claim;
use crate::geometry::Geometry;
use crate::planner::{self, Goal, PlanOptions};

/// What a drive did.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveOutcome {
    /// Every plan executed, goal legs first, then correction moves.
    pub plans: Vec<PlanOutcome>,
    pub corrections: u32,
    /// How the drive ended against its last goal, after the correction moves: whether it is
    /// done *within tolerance* (the caller applies [`Tolerance::off_target`]).
    pub arrival: Option<Arrival>,
}

/// Drives through goals with the motion actor (through the authority's gate for its kind of
/// source), reading the pose from the odometer.
#[derive(Debug, Clone)]
pub struct Navigator {
    pub geometry: Geometry,
    pub plans: PlanGate,
    pub odometer: OdometerHandle,
    pub tolerance: Tolerance,
    /// The room's diagonal: a leg longer than this starts or ends outside the room (odometry gone
    /// wild, a target that slipped past the checks) and is refused rather than driven.
    pub longest_leg_mm: f64,
}

impl Navigator {
    /// The same navigator driving as another kind of source (a home fix someone asked for).
    pub fn as_claim(&self, claim: Claim) -> Navigator {
        Navigator {
            plans: self.plans.as_claim(claim),
            ..self.clone()
        }
    }

    /// Drives to each goal in turn. Fails with the first motion error (a fault, a halt).
    ///
    /// Route legs are driven forwards (the robot arrives at each waypoint facing along its leg);
    /// correction moves may back up, so a small miss behind the robot is a short reverse, not a
    /// half turn there and back. The last correction move's segments decide whether the drive
    /// settled: one that timed out earlier was made good by the moves after it.
    pub async fn drive(&self, goals: &[Goal]) -> Result<DriveOutcome, MotionError> {
        let mut outcome = DriveOutcome {
            plans: Vec::new(),
            corrections: 0,
            arrival: None,
        };
        for goal in goals {
            outcome
                .plans
                .push(self.leg(goal, PlanOptions::default()).await?);
        }
        let Some(last) = goals.last() else {
            return Ok(outcome);
        };
        let correction = PlanOptions {
            reverse_where_shorter: true,
            ..PlanOptions::default()
        };
        while outcome.corrections < self.tolerance.max_corrections
            && misses(&self.odometer.pose(), last, &self.tolerance)
        {
            outcome.corrections += 1;
            tracing::debug!(pose = %self.odometer.pose(), "correction move");
            outcome.plans.push(self.leg(last, correction).await?);
        }
        let unsettled = outcome.plans.last().map_or(0, |plan| {
            plan.segments.iter().filter(|s| !s.settled).count() as u32
        });
        outcome.arrival = Some(Arrival::judge(
            &self.odometer.pose(),
            last,
            unsettled,
            &self.tolerance,
        ));
        Ok(outcome)
    }

    async fn leg(&self, goal: &Goal, options: PlanOptions) -> Result<PlanOutcome, MotionError> {
        planner::check_leg(&self.odometer.pose(), goal, self.longest_leg_mm)
            .map_err(|e| MotionError::Plan(e.to_string()))?;
        let plan = planner::plan_with(
            &self.geometry,
            options,
            self.odometer.pose(),
            std::slice::from_ref(goal),
        )
        // Text for now: `src/bench/mod.rs` (owned by the bench work) builds `Plan` from a
        // string too; make the variant `Plan(#[source] PlanError)` together with it.
        .map_err(|e| MotionError::Plan(e.to_string()))?;
        self.plans.execute(plan).await
    }
}
