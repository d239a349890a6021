//! The event loop of a run: what happens is printed as it happens, until the run should end.

use super::start::Started;
use bedside::report::MissionReport;
use bedside_mission::{MissionEvent, MissionId, MissionState};
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::actors::relocaliser::FixEvent;
use bedside_runtime::mode::Mode;
use bedside_runtime::text::Escaped;
use std::collections::BTreeSet;
use tokio::sync::broadcast::error::RecvError;

/// How the event loop ended, and what it saw of the missions.
pub struct Outcome {
    /// One per mission that finished during the run, in the order they finished.
    pub reports: Vec<MissionReport>,
    /// The signal that stopped the run.
    pub stopped_by: Option<&'static str>,
    /// The actor whose exit broke the run.
    pub broken: Option<&'static str>,
}

/// Waits on the signals, the actors, the relocaliser's fixes, the mode and the missions' events,
/// printing each. Without `serve` it returns once every startup mission has finished or the queue
/// pauses; with it, only on a signal, an actor's exit or a closed channel.
pub async fn event_loop(started: &mut Started, serve: bool) -> Outcome {
    let Started {
        signals,
        robot,
        sim,
        mission_events,
        expected,
        ..
    } = started;
    let mut reports: Vec<MissionReport> = Vec::new();
    let mut finished: BTreeSet<MissionId> = BTreeSet::new();
    let mut stopped_by = None;
    let mut broken = None;
    let mut fixes = robot.relocaliser.subscribe();
    // The odometry pose the last fix started from, until the mission that made it finishes.
    let mut fix_before = None;
    let mut modes = robot.modes.subscribe();
    while serve || !expected.is_subset(&finished) {
        tokio::select! {
            name = signals.recv() => {
                say!("{name}: stopping the motors");
                stopped_by = Some(name);
                break;
            }
            actor = robot.actor_exited() => {
                eprintln!("the {actor} actor stopped unexpectedly: shutting down");
                broken = Some(actor);
                break;
            }
            fix = fixes.recv() => match fix {
                Ok(fix) => fix_before = print_fix(&fix).or(fix_before),
                Err(RecvError::Lagged(_)) => {}
                Err(RecvError::Closed) => break,
            },
            changed = modes.changed() => {
                if changed.is_err() {
                    break;
                }
                let mode = modes.borrow_and_update().clone();
                if !matches!(mode, Mode::Autonomous | Mode::Relocalising) {
                    say!("mode: {mode:?}");
                }
            }
            event = mission_events.recv() => match event {
                Ok(MissionEvent::Queued { id, mission }) => {
                    if serve {
                        say!("mission {id} queued: {mission}");
                    }
                }
                Ok(MissionEvent::Waiting { .. }) => {}
                Ok(MissionEvent::Resumed) => say!("queue resumed"),
                Ok(MissionEvent::PoseConfirmed { pose }) => say!("pose confirmed: {pose}"),
                Ok(MissionEvent::Route { via, .. }) => say!("    route: {}", via.join(" → ")),
                Ok(MissionEvent::Motion { event, .. }) => print_motion(&event),
                Ok(MissionEvent::StepStarted { id, step, description }) => {
                    say!("mission {id} step {}: {description}", step + 1);
                }
                Ok(MissionEvent::OffTarget { drive, .. }) => say!("    {drive}"),
                Ok(MissionEvent::Finished(record)) => {
                    // The relocaliser sends its event before it answers the mission, so a fix
                    // of this mission is already in its channel: print it first.
                    while let Ok(fix) = fixes.try_recv() {
                        fix_before = print_fix(&fix).or(fix_before);
                    }
                    let odometry_before_fix = fix_before.take();
                    let true_pose = sim.as_ref().map(|s| s.true_pose());
                    say!("mission {} {}: {}", record.id, record.mission, state_word(&record.state));
                    finished.insert(record.id);
                    reports.push(MissionReport { record, true_pose, odometry_before_fix });
                }
                Ok(MissionEvent::Paused { reason }) => {
                    say!("queue paused: {}", Escaped(&reason));
                    if !serve {
                        break;
                    }
                }
                Err(RecvError::Lagged(n)) => tracing::warn!(missed = n, "mission events lagged"),
                Err(RecvError::Closed) => break,
            },
        }
    }
    Outcome {
        reports,
        stopped_by,
        broken,
    }
}

/// Prints a re-localisation event; returns the odometry pose a successful fix started from.
fn print_fix(fix: &FixEvent) -> Option<bedside_runtime::pose::Pose> {
    match fix {
        FixEvent::Succeeded(r) => {
            say!(
                "    re-localised from {} range(s): odometry {} → {} (largest residual {:.1} mm)",
                r.observations,
                r.before,
                r.after,
                r.max_residual_mm
            );
            Some(r.before)
        }
        FixEvent::Failed { reason } => {
            say!("    re-localisation failed: {reason}");
            None
        }
        FixEvent::Started => None,
    }
}

/// Prints a segment's start and end, or why the motion stopped, indented under its mission step.
fn print_motion(event: &MotionEvent) {
    match event {
        MotionEvent::SegmentStarted { index, of, segment } => {
            let tpc = segment.tpc();
            say!(
                "    segment {}/{of}: {} (TPC L {} R {})",
                index + 1,
                segment.kind,
                tpc.left,
                tpc.right
            );
        }
        MotionEvent::SegmentFinished { outcome, .. } => {
            let r = outcome.residual();
            say!(
                "      done in {} samples, residual L {:+} R {:+} pulses{}",
                outcome.samples,
                r.left,
                r.right,
                if outcome.settled {
                    ""
                } else {
                    " (correction timed out: off target)"
                }
            );
        }
        MotionEvent::Stopped { reason } => say!("      stopped: {reason}"),
    }
}

/// How a finished mission ended, as its line says it.
fn state_word(state: &MissionState) -> String {
    match state {
        MissionState::Done => "done".into(),
        MissionState::Failed { reason } => format!("failed: {}", Escaped(reason)),
        MissionState::Cancelled => "cancelled".into(),
        MissionState::Interrupted { during } => {
            format!("interrupted during {}", Escaped(during))
        }
        MissionState::Queued | MissionState::Active { .. } => "unfinished".into(),
    }
}
