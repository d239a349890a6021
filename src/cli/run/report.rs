//! The end of a run: the robot stopped, the end-of-run table, and the exit code.

use super::events::Outcome;
use super::signals::Stopping;
use super::start::Started;
use crate::cli::Exit;
use bedside::report;
use bedside_mission::MissionState;
use std::process::ExitCode;

/// How long a stopping API server may take to close its connections.
const SERVER_STOP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

/// Stops the robot (motors first) and the API, prints the timing and the missions' table, and
/// returns the exit code (see [`exit_code`]).
pub async fn report(started: Started, outcome: Outcome) -> ExitCode {
    let Started {
        robot,
        expected,
        api,
        closing,
        recording,
        fleet,
        voice,
        ..
    } = started;
    // Nothing heard from here on is acted on (the listener ends at its next chunk).
    drop(voice);
    let Outcome {
        missions,
        stopped_by,
        broken,
    } = outcome;
    // Read before the shutdown, whose own stop is not a fault of the run.
    let view = robot.authority.view();
    let fault = view
        .estop
        .as_ref()
        .map(|e| format!("emergency stop ({}) by {}", e.reason, e.by))
        .or_else(|| {
            view.protective
                .as_ref()
                .map(|p| format!("protective stop ({})", p.latch.reason))
        });
    let shutdown = robot.shutdown().await;
    // The devices are dropped now; their backends' last frames (ODrive axes idle) go out
    // before the process can exit.
    let closed = closing.finish().await;
    say!(
        "motors {}",
        if shutdown.motors_stopped {
            "stopped"
        } else {
            "NOT confirmed stopped"
        }
    );
    if !closed {
        say!("a backend did not confirm it closed (see the log)");
    }
    say!("timing: {}", shutdown.timing.summary());
    if let Some(recording) = recording {
        say!("recording: {}", recording.finish().await);
    }
    if let Some(fleet) = fleet {
        // After the motors: `OFFLINE`, then a clean disconnect (no last will).
        fleet.stop().await;
    }
    if let Some(api) = api {
        let _ = api.stop.send(());
        // Open status streams would hold a graceful shutdown forever; the motors are already
        // stopped, so the server gets a moment and is then dropped.
        if tokio::time::timeout(SERVER_STOP_TIMEOUT, api.task)
            .await
            .is_err()
        {
            tracing::warn!("the API server did not stop in time; dropping its connections");
        }
    }
    say!();
    say!("{}", report::render(&missions).trim_end());
    if let Some(fault) = &fault {
        say!("stopped: {fault}");
    }
    let all_done = expected.iter().all(|id| {
        missions
            .iter()
            .any(|r| r.record.id == *id && r.record.state == MissionState::Done)
    });
    let any_failed = missions
        .iter()
        .any(|r| matches!(r.record.state, MissionState::Failed { .. }));
    exit_code(&Ending {
        stopped_by,
        broken: broken.is_some(),
        motors_stopped: shutdown.motors_stopped,
        faulted: fault.is_some(),
        all_done: all_done && !any_failed,
    })
    .into()
}

/// How a run ended, as far as its exit code cares.
struct Ending {
    /// The signal that stopped it.
    stopped_by: Option<Stopping>,
    /// An actor broke the run.
    broken: bool,
    motors_stopped: bool,
    /// An e-stop or protective stop was latched when the run ended.
    faulted: bool,
    /// Every startup mission done, none failed.
    all_done: bool,
}

/// The exit code of a run, the first that applies: stopped by a signal (130); an
/// actor broke or the motors were not confirmed stopped (1); a fault latched (3); a mission
/// failed or did not finish (1); otherwise 0.
fn exit_code(end: &Ending) -> Exit {
    match end {
        Ending {
            stopped_by: Some(_),
            ..
        } => Exit::Signal,
        Ending { broken: true, .. }
        | Ending {
            motors_stopped: false,
            ..
        } => Exit::Failed,
        Ending { faulted: true, .. } => Exit::Fault,
        Ending {
            all_done: false, ..
        } => Exit::Failed,
        _ => Exit::Success,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CLEAN: Ending = Ending {
        stopped_by: None,
        broken: false,
        motors_stopped: true,
        faulted: false,
        all_done: true,
    };

    /// Each way a run ends has its code, and the more serious cause wins when several hold.
    #[test]
    fn each_ending_has_its_exit_code() {
        assert_eq!(exit_code(&CLEAN), Exit::Success);
        let failed = Ending {
            all_done: false,
            ..CLEAN
        };
        assert_eq!(exit_code(&failed), Exit::Failed);
        let faulted = Ending {
            faulted: true,
            ..failed
        };
        assert_eq!(exit_code(&faulted).code(), 3);
        let unconfirmed = Ending {
            motors_stopped: false,
            ..faulted
        };
        assert_eq!(exit_code(&unconfirmed), Exit::Failed);
        let hup = Ending {
            stopped_by: Some(Stopping {
                name: "SIGHUP",
                number: libc::SIGHUP,
            }),
            ..unconfirmed
        };
        assert_eq!(exit_code(&hup).code(), 130);
    }
}
