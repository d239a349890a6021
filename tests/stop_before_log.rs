//! Issue 25 item 15: the stop goes out before the fault's log line is written. A test binary of
//! its own: it installs the process's tracing subscriber.

mod common;

use bedside_sim::BoxSettings;
use common::logged::{Entry, LatchLines, Log, LoggedBumpers, LoggedMotors};
use common::*;

/// Issue 25 item 15: the stop goes out before the log line is written (a slow terminal or
/// journal must not delay it).
#[tokio::test(start_paused = true)]
async fn the_stop_command_goes_out_before_the_faults_log_line() {
    use tracing_subscriber::layer::SubscriberExt;
    let mut config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    config.sim.as_mut().unwrap().boxes = vec![BoxSettings {
        name: "chair".into(),
        x_min_mm: 2500.0,
        y_min_mm: 1200.0,
        x_max_mm: 2900.0,
        y_max_mm: 1800.0,
    }];
    let log = Log::default();
    let _logging = tracing::subscriber::set_default(
        tracing_subscriber::registry().with(LatchLines(log.clone())),
    );
    let mut opened = bedside::open(&config).unwrap();
    opened.devices.motors = Box::new(LoggedMotors(opened.devices.motors, log.clone()));
    opened.devices.bumpers = Box::new(LoggedBumpers(opened.devices.bumpers, log.clone()));
    let robot = bedside::Robot::start(&config, opened.devices)
        .await
        .unwrap();
    let id = robot
        .missions
        .submit(go_to(place(5000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    wait_held(&robot, id).await;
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
