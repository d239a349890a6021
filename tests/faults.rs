//! The watchdog stops the robot on a backend error and on samples going stale (past the distance
//! it may travel blind), the mission is held, and a robot whose counters never answer does not
//! start.

mod common;

use bedside::Robot;
use bedside_mission::MissionState;
use bedside_runtime::actors::Fault;
use bedside_runtime::hal::{
    CounterReading, DeviceRole, ErrorKind, HalError, HalFuture, WheelCounters,
};
use common::*;
use std::time::Duration;
use tokio::time::Instant;

/// What the counters do once their time is up.
#[derive(Clone, Copy)]
enum Failure {
    /// Answer with an I/O error.
    Error,
    /// Never answer (a wedged bus).
    Hang,
}

/// Simulator counters that fail after `healthy_for`.
struct FailingCounters {
    inner: Box<dyn WheelCounters>,
    fails_at: Instant,
    failure: Failure,
}

impl WheelCounters for FailingCounters {
    fn read(&mut self) -> HalFuture<'_, CounterReading> {
        if Instant::now() < self.fails_at {
            return self.inner.read();
        }
        match self.failure {
            Failure::Error => HalFuture::from(std::future::ready(Err(HalError::new(
                DeviceRole::Counters,
                "test",
                ErrorKind::Io,
                "EIO reading the counter chip",
            )))),
            Failure::Hang => HalFuture::from(std::future::pending()),
        }
    }
}

/// What a drive ended with: the fault, the simulator, the mission as it stood, and how far the
/// robot truly moved past where odometry last saw it.
async fn drive_until_counters_fail(
    failure: Failure,
) -> (
    Fault,
    bedside_sim::SimHandle,
    bedside_mission::MissionRecord,
    f64,
) {
    let config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let mut opened = bedside::open(&config).unwrap();
    opened.devices.counters = Box::new(FailingCounters {
        inner: opened.devices.counters,
        fails_at: Instant::now() + Duration::from_secs(4),
        failure,
    });
    let sim = opened.sim.unwrap();
    let robot = Robot::start(&config, opened.devices).await.unwrap();
    let id = robot
        .missions
        .submit(go_to(place(5000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    let record = wait_held(&robot, id).await;
    let fault = robot
        .watchdog
        .safety()
        .fault()
        .cloned()
        .expect("a fault is latched");
    // Stopped at once: the motors are at zero the moment the mission is held.
    assert!(sim.command().left.is_stop() && sim.command().right.is_stop());
    tokio::time::sleep(Duration::from_secs(2)).await;
    let blind = (sim.true_pose().position() - robot.odometer.pose().position()).norm();
    robot.shutdown().await;
    (fault, sim, record, blind)
}

#[tokio::test(start_paused = true)]
async fn a_counter_error_mid_drive_stops_the_robot_with_the_error_named() {
    let (fault, sim, record, _) = drive_until_counters_fail(Failure::Error).await;
    let Fault::Backend(error) = fault else {
        panic!("expected a backend fault, got {fault:?}")
    };
    assert_eq!(error.role, DeviceRole::Counters);
    assert_eq!(error.kind, ErrorKind::Io);
    assert_eq!(record.state, MissionState::Queued, "held, not lost");
    assert!(record.held.unwrap().reason.contains("EIO"));
    // It stopped well short of the goal, not after driving on blind.
    assert!(sim.true_pose().x_mm < 3000.0);
}

#[tokio::test(start_paused = true)]
async fn counters_that_go_silent_stop_the_robot_as_stale() {
    let (fault, sim, record, blind) = drive_until_counters_fail(Failure::Hang).await;
    let Fault::StaleSamples {
        age_ms,
        blind_mm,
        bound_mm,
    } = fault
    else {
        panic!("expected stale samples, got {fault:?}")
    };
    // Latched when the robot could have gone its blind bound at the speed it had, within a
    // sample period of it (0.25 s at the fastest configured 300 mm/s: 75 mm).
    assert_eq!(bound_mm, 75.0);
    assert!(
        blind_mm >= bound_mm && blind_mm <= bound_mm + 400.0 * 0.05,
        "{blind_mm:.1} mm blind after {age_ms} ms"
    );
    assert!(
        record.held.is_some(),
        "held, not failed: {:?}",
        record.state
    );
    // Truly stopped within the bound and the wheels' own stopping distance.
    assert!(
        blind <= bound_mm + 40.0,
        "the robot went {blind:.1} mm past its last sample (bound {bound_mm} mm)"
    );
    assert!(sim.true_pose().x_mm < 3000.0);
}

#[tokio::test(start_paused = true)]
async fn a_robot_whose_counters_never_answer_does_not_start() {
    let config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let mut opened = bedside::open(&config).unwrap();
    opened.devices.counters = Box::new(FailingCounters {
        inner: opened.devices.counters,
        fails_at: Instant::now(),
        failure: Failure::Error,
    });
    let error = Robot::start(&config, opened.devices)
        .await
        .err()
        .expect("start must fail");
    let message = error.to_string();
    assert!(
        message.contains("no counter sample") && message.contains("EIO"),
        "{message}"
    );
}
