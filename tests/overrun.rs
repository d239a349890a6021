//! Control-loop overruns, provoked with the simulator's injected counter-read delay on the paused
//! clock: a slow read is counted as an overrun, a short burst is only counted, and a run of them
//! past `watchdog.overrun_limit_periods` latches `Fault::Overrun` and stops the robot.

mod common;

use bedside::{BedsideSettings, Robot};
use bedside_mission::{MissionEvent, MissionRecord, MissionState};
use bedside_runtime::actors::Fault;
use common::*;
use std::time::Duration;
use tokio::sync::broadcast;

const PERIOD: Duration = Duration::from_millis(50);
const LIMIT: u32 = 4;

/// A long straight drive in an empty room, with the stale-sample bound far enough out that the
/// slow reads are judged as overruns, not as missing samples.
fn config() -> BedsideSettings {
    let mut c = empty_room(8000.0, 3000.0, place(800.0, 1500.0, 0.0));
    c.watchdog.stale_after_periods = 20;
    c.watchdog.overrun_limit_periods = LIMIT;
    c.validate().expect("valid test configuration");
    c
}

/// Starts a drive to the far wall and waits until the robot is moving; the returned receiver was
/// subscribed before the mission started, so it sees the mission finish.
async fn moving_robot(
    config: &BedsideSettings,
) -> (
    Robot,
    bedside_sim::SimHandle,
    broadcast::Receiver<MissionEvent>,
) {
    let (robot, sim) = start(config).await;
    let missions = robot.missions.subscribe();
    robot
        .missions
        .submit(go_to(place(7000.0, 1500.0, 0.0)))
        .await
        .expect("mission accepted");
    let mut estimate = robot.odometer.subscribe();
    estimate
        .wait_for(|e| e.pose.x_mm > 1000.0)
        .await
        .expect("the robot drives");
    (robot, sim, missions)
}

/// The next mission a stop held.
async fn held(events: &mut broadcast::Receiver<MissionEvent>) -> MissionRecord {
    loop {
        if let MissionEvent::Held(record) = events.recv().await.expect("events flow") {
            return record;
        }
    }
}

async fn finished(events: &mut broadcast::Receiver<MissionEvent>) -> MissionRecord {
    loop {
        if let MissionEvent::Finished(record) = events.recv().await.expect("events flow") {
            return record;
        }
    }
}

#[tokio::test(start_paused = true)]
async fn slow_counter_reads_past_the_bound_are_an_overrun_fault_that_stops_the_robot() {
    let config = config();
    let (robot, sim, mut missions) = moving_robot(&config).await;
    assert_eq!(robot.sampler.metrics().snapshot().overruns, 0);
    // Every read now takes one and a half periods: no cycle can get its command out in time.
    sim.set_counter_read_delay(PERIOD * 3 / 2);
    let mut safety = robot.watchdog.subscribe();
    let latched = safety
        .wait_for(|s| s.fault().is_some())
        .await
        .expect("the watchdog runs")
        .fault()
        .cloned();
    assert_eq!(
        latched,
        Some(Fault::Overrun {
            consecutive: LIMIT,
            limit: LIMIT
        })
    );
    let record = held(&mut missions).await;
    let reason = &record.held.as_ref().expect("held").reason;
    assert!(reason.contains("overran"), "{reason}");
    assert_eq!(record.state, MissionState::Queued, "held, not failed");
    // The motors stopped, and the robot stopped well short of the goal.
    assert!(sim.command().left.is_stop() && sim.command().right.is_stop());
    assert!(sim.true_pose().x_mm < 6000.0);
    let timing = robot.sampler.metrics().snapshot();
    assert!(timing.overruns >= u64::from(LIMIT), "{timing:?}");
    assert!(timing.missed_ticks > 0, "{timing:?}");
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn a_burst_of_slow_reads_shorter_than_the_bound_is_counted_but_does_not_stop() {
    let config = config();
    let (robot, sim, mut missions) = moving_robot(&config).await;
    sim.set_counter_read_delay(PERIOD * 3 / 2);
    // Two slow cycles (each 1.5 periods), then back to normal: below the limit of four.
    tokio::time::sleep(PERIOD * 3).await;
    sim.set_counter_read_delay(Duration::ZERO);
    let record = finished(&mut missions).await;
    assert_eq!(record.state, MissionState::Done);
    assert_eq!(robot.watchdog.safety().fault(), None);
    let timing = robot.sampler.metrics().snapshot();
    assert!(
        (1..u64::from(LIMIT)).contains(&timing.overruns),
        "some overruns, fewer than the limit in a row: {timing:?}"
    );
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn a_read_slower_than_usual_but_within_the_period_is_no_overrun() {
    let config = config();
    let (robot, sim, mut missions) = moving_robot(&config).await;
    sim.set_counter_read_delay(PERIOD / 3);
    let record = finished(&mut missions).await;
    assert_eq!(record.state, MissionState::Done);
    let timing = robot.sampler.metrics().snapshot();
    assert_eq!(timing.overruns, 0, "{timing:?}");
    assert_eq!(timing.missed_ticks, 0, "{timing:?}");
    // Latency counts from the counters' latch, which comes after the slow transfer: what is
    // left is the controller's own time, nothing on a paused clock.
    assert!(timing.sample_to_command.count > 0, "{timing:?}");
    assert!(timing.sample_to_command.max_us < 1.0, "{timing:?}");
    robot.shutdown().await;
}
