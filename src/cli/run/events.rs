//! The event loop of a run: what happens is printed as it happens, until the run should end.

use super::ledger::Ledger;
use super::signals::Stopping;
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
    /// Every mission the run knew of, finished or not, in id order.
    pub missions: Vec<MissionReport>,
    /// The signal that stopped the run.
    pub stopped_by: Option<Stopping>,
    /// The actor whose exit broke the run.
    pub broken: Option<&'static str>,
}

/// Waits on the signals, the actors, the relocaliser's fixes, the motion authority and the
/// missions' events, printing each. Without `serve` it returns once every startup mission has
/// finished, or once the missions are held (a stop, a pause, a lost pose: they need a person,
/// and a run without an API has none) and none is active — also when that is so from the start;
/// with it, only on a signal, an actor's exit or a closed channel.
pub async fn event_loop(started: &mut Started, serve: bool) -> Outcome {
    let Started {
        signals,
        robot,
        sim,
        mission_events,
        expected,
        known,
        ..
    } = started;
    let mut ledger = Ledger::new(std::mem::take(known));
    let mut finished: BTreeSet<MissionId> = BTreeSet::new();
    let mut stopped_by = None;
    let mut broken = None;
    let mut fixes = robot.relocaliser.subscribe();
    // The odometry pose the last fix started from, until the mission that made it finishes.
    let mut fix_before = None;
    let mut authority = robot.authority.subscribe();
    let mut control = authority.borrow_and_update().control.clone();
    if !matches!(control, Mode::Autonomous | Mode::Relocalising) {
        say!("mode: {}", describe_mode(&control));
    }
    // Without `serve`, held missions end the run once the queue has settled: the mission a stop
    // held, or whose failure paused it, sends its final record only after the stop.
    let mut ending = !serve && authority.borrow().missions_held_by.is_some();
    let queue = robot.missions.clone();
    while serve || !expected.is_subset(&finished) {
        tokio::select! {
            settled = queue.wait_idle(), if ending => {
                let _ = settled;
                break;
            }
            signal = signals.recv() => {
                say!("{}: stopping the motors", signal.name);
                stopped_by = Some(signal);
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
            changed = authority.changed() => {
                if changed.is_err() {
                    break;
                }
                let view = authority.borrow_and_update().clone();
                if view.control != control {
                    control = view.control.clone();
                    if !matches!(control, Mode::Autonomous | Mode::Relocalising) {
                        say!("mode: {}", describe_mode(&control));
                    }
                }
                ending = !serve && view.missions_held_by.is_some();
            }
            event = mission_events.recv() => match event {
                Ok(MissionEvent::Queued { id, mission }) => {
                    if serve {
                        say!("mission {id} queued: {mission}");
                    }
                    ledger.queued(id, mission);
                }
                Ok(MissionEvent::Waiting { .. }) => {}
                Ok(MissionEvent::Resumed) => say!("queue resumed"),
                Ok(MissionEvent::PoseConfirmed { pose }) => say!("pose confirmed: {pose}"),
                Ok(MissionEvent::Route { via, .. }) => say!("    route: {}", via.join(" → ")),
                Ok(MissionEvent::Motion { event, .. }) => print_motion(&event),
                Ok(MissionEvent::StepStarted { id, step, description }) => {
                    say!("mission {id} step {}: {description}", step + 1);
                    ledger.step_started(id, step, &description);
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
                    ledger.finished(MissionReport { record, true_pose, odometry_before_fix });
                }
                Ok(MissionEvent::Held(record)) => {
                    if let Some(held) = &record.held {
                        say!(
                            "mission {} held at step {}: {}",
                            record.id,
                            held.step + 1,
                            Escaped(&held.reason)
                        );
                    }
                    ledger.held(record);
                }
                Ok(MissionEvent::Paused { reason }) => {
                    say!("queue paused: {}", Escaped(&reason));
                }
                Err(RecvError::Lagged(n)) => tracing::warn!(missed = n, "mission events lagged"),
                Err(RecvError::Closed) => break,
            },
        }
    }
    // What was sent before the loop ended but not yet read: the last mission's end, a home
    // mission the policy queued.
    while let Ok(event) = mission_events.try_recv() {
        match event {
            MissionEvent::Queued { id, mission } => ledger.queued(id, mission),
            MissionEvent::Held(record) => ledger.held(record),
            MissionEvent::Finished(record) => {
                say!(
                    "mission {} {}: {}",
                    record.id,
                    record.mission,
                    state_word(&record.state)
                );
                let true_pose = sim.as_ref().map(|s| s.true_pose());
                ledger.finished(MissionReport {
                    record,
                    true_pose,
                    odometry_before_fix: fix_before.take(),
                });
            }
            _ => {}
        }
    }
    Outcome {
        missions: ledger.into_reports(),
        stopped_by,
        broken,
    }
}

/// A mode as its `mode:` line says it: words, not the enum's `Debug` form.
fn describe_mode(mode: &Mode) -> String {
    match mode {
        Mode::Autonomous => "autonomous".into(),
        Mode::Relocalising => "re-localising at home".into(),
        Mode::Lost { reason } => {
            format!("lost ({reason}): steer the robot home and say it is at home")
        }
        Mode::Manual { lost: false } => "manual (the joystick has control)".into(),
        Mode::Manual { lost: true } => {
            "manual (the joystick has control; the position is not trusted)".into()
        }
        Mode::StoppedOnFault { fault, lost: None } => format!("stopped on a fault: {fault}"),
        Mode::StoppedOnFault {
            fault,
            lost: Some(reason),
        } => format!("stopped on a fault: {fault}; and lost ({reason})"),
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
        FixEvent::Interrupted { reason } => {
            say!("    re-localisation interrupted: {reason}");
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The defect of issue 14 (17): `mode: Manual { lost: false }` on stdout. Every mode reads as
    /// words, none as Rust's `Debug` form.
    #[test]
    fn modes_are_described_in_words_not_debug_form() {
        let modes = [
            Mode::Autonomous,
            Mode::Relocalising,
            Mode::Lost {
                reason: "the fix failed".into(),
            },
            Mode::Manual { lost: false },
            Mode::Manual { lost: true },
            Mode::StoppedOnFault {
                fault: "bumper closed".into(),
                lost: None,
            },
            Mode::StoppedOnFault {
                fault: "bumper closed".into(),
                lost: Some("the fix failed".into()),
            },
        ];
        for mode in modes {
            let text = describe_mode(&mode);
            assert!(
                !text.contains('{') && !text.contains("Manual") && !text.contains("lost:"),
                "{text}"
            );
        }
        assert_eq!(
            describe_mode(&Mode::Manual { lost: false }),
            "manual (the joystick has control)"
        );
        assert!(
            describe_mode(&Mode::StoppedOnFault {
                fault: "bumper closed".into(),
                lost: None,
            })
            .ends_with("bumper closed")
        );
    }
}
