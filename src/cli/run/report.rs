//! The end of a run: the robot stopped, the end-of-run table, and the exit code.

use super::events::Outcome;
use super::start::Started;
use crate::cli::{EXIT_FAILED, EXIT_SIGNAL};
use bedside::report;
use bedside_mission::MissionState;
use std::process::ExitCode;

/// How long a stopping API server may take to close its connections.
const SERVER_STOP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

/// Stops the robot (motors first) and the API, prints the timing and the missions' table, and
/// returns the exit code: 130 after a signal, 1 after an actor broke, a mission failed or did not
/// finish, or the motors were not confirmed stopped; 0 otherwise.
pub async fn report(started: Started, outcome: Outcome) -> ExitCode {
    let Started {
        robot,
        expected,
        api,
        ..
    } = started;
    let Outcome {
        reports,
        stopped_by,
        broken,
    } = outcome;
    let shutdown = robot.shutdown().await;
    say!(
        "motors {}",
        if shutdown.motors_stopped {
            "stopped"
        } else {
            "NOT confirmed stopped"
        }
    );
    say!("timing: {}", shutdown.timing.summary());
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
    say!("{}", report::render(&reports).trim_end());
    let all_done = expected.iter().all(|id| {
        reports
            .iter()
            .any(|r| r.record.id == *id && r.record.state == MissionState::Done)
    });
    let any_failed = reports
        .iter()
        .any(|r| matches!(r.record.state, MissionState::Failed { .. }));
    match (stopped_by, broken) {
        (Some(_), _) => ExitCode::from(EXIT_SIGNAL),
        (None, Some(_)) => ExitCode::from(EXIT_FAILED),
        (None, None) if all_done && !any_failed && shutdown.motors_stopped => ExitCode::SUCCESS,
        _ => ExitCode::from(EXIT_FAILED),
    }
}
