//! Issue 25 item 15: the stop goes out before the fault's log line is written. A test binary of
//! its own: it installs the process's tracing subscriber.

mod common;

use common::logged::{Entry, LatchLines, Log, chair_ahead, drive_into_the_chair, start_logged};

/// Issue 25 item 15: the stop goes out before the log line is written (a slow terminal or
/// journal must not delay it).
#[tokio::test(start_paused = true)]
async fn the_stop_command_goes_out_before_the_faults_log_line() {
    use tracing_subscriber::layer::SubscriberExt;
    let config = chair_ahead();
    let log = Log::default();
    // The only test in this binary, so the subscriber can be the process's own: a thread's
    // default misses a log line whose callsite another thread saw first.
    tracing::subscriber::set_global_default(
        tracing_subscriber::registry().with(LatchLines(log.clone())),
    )
    .expect("the only subscriber");
    let robot = start_logged(&config, &log).await;
    drive_into_the_chair(&robot).await;
    let entries: Vec<Entry> = log.entries().into_iter().map(|(_, e)| e).collect();
    let pressed = entries
        .iter()
        .position(|e| *e == Entry::BumperClosed)
        .expect("the bumper closed");
    let stop = pressed
        + entries[pressed..]
            .iter()
            .position(|e| *e == Entry::Command { stop: true })
            .expect("a stop after the press");
    let logged = entries
        .iter()
        .position(|e| *e == Entry::LatchLogged)
        .expect("the fault's log line");
    assert!(
        stop < logged,
        "the log line came before the stop: {:?}",
        &entries[pressed..=logged.max(stop)]
    );
    robot.shutdown().await;
}
