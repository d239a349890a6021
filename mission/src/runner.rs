//! Runs one mission's steps: each drive planned along the route graph from the odometry pose
//! reached, each load and unload waited for.
//!
//! The runner owns clones of the handles it needs, so the queue can drop it at any await point
//! (a cancel): dropping abandons the motion actor's plan, which stops the robot.

use crate::book::OffTargetDrive;
use crate::drive::Drive;
use crate::events::MissionEvent;
use crate::mission::{Confirmation, MissionId, MissionState, MissionStep};
use crate::routes::RouteMap;
use crate::settings::ConfirmBy;
use bedside_runtime::actors::motion::{MotionError, MotionEvent};
use bedside_runtime::actors::navigator::DriveOutcome;
use bedside_runtime::actors::odometer::OdometerHandle;
use bedside_runtime::actors::relocaliser::{FixError, Prior, RelocaliserHandle};
use bedside_runtime::arrival::OffTarget;
use bedside_runtime::planner::Goal;
use bedside_runtime::pose::Pose;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};

/// Why a run ended early.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum RunFailure {
    /// A step failed (a bumper, a fault, no route): the mission failed. Text, not the step's
    /// error: it is the mission record's failure reason as stored and served, put in words
    /// where the step's context (which drive, which place) is known, and the failures it covers
    /// (a motion error, a route refusal, an off-target miss) share no type.
    Failed(String),
    /// The motors were halted under it — the runtime is shutting down — during this step: the
    /// mission did not fail, it was interrupted.
    Halted { during: String },
    /// A stop took the motion from it at step `step` (a pause, an e-stop, a protective stop, a
    /// take-over): the mission did not fail; it goes back to the head of the queue and on from
    /// that step once the missions may move again.
    Held { step: usize, reason: String },
    /// Re-localisation failed: the robot is lost.
    Lost(FixError),
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunOutcome {
    /// The pose of the last drive step.
    pub commanded: Option<Pose>,
    /// Drives that ended off target, let pass by `navigation.off_target = "warn"`.
    pub off_target: Vec<OffTargetDrive>,
}

pub(crate) struct StepRunner {
    pub id: MissionId,
    /// Drives each goal from the odometry pose reached, with correction moves at the end.
    pub drive: Arc<dyn Drive>,
    /// Where each drive starts from.
    pub odometer: OdometerHandle,
    pub routes: Arc<RouteMap>,
    pub confirm_by: ConfirmBy,
    pub load_dwell: Duration,
    /// Fixes the pose at home; `None`: a home mission only drives home.
    pub relocaliser: Option<RelocaliserHandle>,
    pub events: broadcast::Sender<MissionEvent>,
    pub progress: watch::Sender<MissionState>,
    /// What the mission waits to have confirmed right now, for the queue to check a confirm
    /// request against.
    pub waiting: watch::Sender<Option<Confirmation>>,
    pub confirmations: mpsc::Receiver<Confirmation>,
}

/// Whether a motion error is a stop (the mission is held, not failed), and why.
fn stopped_by(error: &MotionError) -> Option<String> {
    match error {
        MotionError::Revoked(why) | MotionError::NotPermitted(why) => Some(why.clone()),
        MotionError::Fault(fault) | MotionError::Faulted(fault) => {
            Some(format!("protective stop: {fault}"))
        }
        _ => None,
    }
}

impl StepRunner {
    /// Runs `steps` from step `from` on (a held mission goes on where the stop took it).
    pub async fn run(
        mut self,
        steps: Vec<MissionStep>,
        from: usize,
    ) -> Result<RunOutcome, RunFailure> {
        let mut commanded = None;
        let mut off_target = Vec::new();
        for (index, step) in steps.into_iter().enumerate().skip(from) {
            let description = step.describe();
            self.progress.send_replace(MissionState::Active {
                step: index,
                description: description.clone(),
            });
            let _ = self.events.send(MissionEvent::StepStarted {
                id: self.id,
                step: index,
                description,
            });
            match step {
                MissionStep::Drive { to, label } => {
                    let start = self.odometer.pose();
                    let route = self
                        .routes
                        .route(start, to, &label)
                        .map_err(|e| RunFailure::Failed(e.to_string()))?;
                    if !route.via.is_empty() {
                        let _ = self.events.send(MissionEvent::Route {
                            id: self.id,
                            via: route.via.clone(),
                        });
                    }
                    let outcome = self.drive(&route.goals).await.map_err(|e| match e {
                        MotionError::Halted => RunFailure::Halted {
                            during: format!("drive to {label}"),
                        },
                        e => match stopped_by(&e) {
                            Some(reason) => RunFailure::Held {
                                step: index,
                                reason,
                            },
                            None => RunFailure::Failed(format!("drive to {label}: {e}")),
                        },
                    })?;
                    commanded = Some(to);
                    if let Some(arrival) = outcome.arrival
                        && !arrival.within_tolerance
                    {
                        let miss = OffTargetDrive {
                            place: label,
                            arrival,
                        };
                        let _ = self.events.send(MissionEvent::OffTarget {
                            id: self.id,
                            drive: miss.clone(),
                        });
                        match self.drive.off_target() {
                            OffTarget::Fail => return Err(RunFailure::Failed(miss.to_string())),
                            OffTarget::Warn => off_target.push(miss),
                        }
                    }
                }
                MissionStep::Confirm { what, .. } => self.confirmed(what).await,
                MissionStep::Relocalise => {
                    if let Some(relocaliser) = &self.relocaliser {
                        relocaliser
                            .relocalise(Prior::Odometry)
                            .await
                            .map_err(|e| match e {
                                FixError::Interrupted(reason) => RunFailure::Held {
                                    step: index,
                                    reason,
                                },
                                e => RunFailure::Lost(e),
                            })?;
                    }
                }
            }
        }
        Ok(RunOutcome {
            commanded,
            off_target,
        })
    }

    /// Waits until `what` is confirmed by a call, or the dwell has passed in dwell mode.
    async fn confirmed(&mut self, what: Confirmation) {
        self.waiting.send_replace(Some(what));
        let _ = self
            .events
            .send(MissionEvent::Waiting { id: self.id, what });
        let dwell = async {
            match self.confirm_by {
                ConfirmBy::Dwell => tokio::time::sleep(self.load_dwell).await,
                ConfirmBy::Call => std::future::pending().await,
            }
        };
        let call = async {
            loop {
                match self.confirmations.recv().await {
                    Some(c) if c == what => break,
                    Some(_) => {}
                    None => std::future::pending().await,
                }
            }
        };
        tokio::select! {
            () = dwell => {}
            () = call => {}
        }
        self.waiting.send_replace(None);
    }

    /// Drives to the goals, forwarding the segment events. The motion actor sends a plan's last
    /// event before its reply, so draining after the reply misses none.
    async fn drive(&self, goals: &[Goal]) -> Result<DriveOutcome, MotionError> {
        let mut segments = self.drive.segment_events();
        let execute = self.drive.drive(goals);
        tokio::pin!(execute);
        let result = loop {
            tokio::select! {
                result = &mut execute => break result,
                event = segments.recv() => match event {
                    Ok(event) => self.forward(event),
                    Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!(missed = n, "segment events lagged"),
                    Err(broadcast::error::RecvError::Closed) => {}
                },
            }
        };
        while let Ok(event) = segments.try_recv() {
            self.forward(event);
        }
        result
    }

    fn forward(&self, event: MotionEvent) {
        if !matches!(event, MotionEvent::Stopped { .. }) {
            let _ = self
                .events
                .send(MissionEvent::Motion { id: self.id, event });
        }
    }
}
