//! The dedicated-thread loop end to end on the wall clock: the sampler cycle and the motion actor
//! on their own thread drive a real mission through the mission queue on the main runtime.
//! Nothing here asserts a duration (the machine is shared); only that the loop ran, confirmed
//! commands and measured itself, and that shutdown stops the thread with the motors stopped.

mod common;

use bedside_mission::MissionState;
use bedside_runtime::timing::LoopKind;
use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dedicated_thread_drives_a_mission_and_reports_its_timing() {
    let mut config = empty_room(4000.0, 3000.0, place(800.0, 1500.0, 0.0));
    config.sampler.loop_kind = LoopKind::DedicatedThread;
    config.sampler.period_ms = 20;
    // Wide bounds: a descheduled test process is not what this test is about.
    config.watchdog.stale_after_periods = 50;
    config.watchdog.overrun_limit_periods = 1000;
    config.validate().expect("valid configuration");
    let (robot, sim) = start(&config).await;
    let goal = place(1100.0, 1500.0, 0.0);
    let (record, events) = run_mission(&robot, go_to(goal)).await;
    let timing = robot.sampler.metrics().snapshot();
    // On failure: where the robot is, where it believes it is, what each segment did, and how
    // the loop kept time, so a failure on a loaded CI host says which of them went wrong.
    let context = format!(
        "true {:?}\nbelieved {:?}\nsegments {events:#?}\ntiming {timing:?}",
        sim.true_pose(),
        robot.odometer.pose()
    );
    assert_eq!(record.state, MissionState::Done, "{context}");
    // Position and heading: a segment that ends short (a stall misjudged at this period) sends
    // the navigator into correction moves that turn the robot round.
    let miss = goal.pose().error_of(&sim.true_pose());
    assert!(miss.distance_mm < 10.0, "{context}");
    assert!(miss.heading_rad.abs() < 0.02, "{context}");
    assert_eq!(timing.loop_kind, LoopKind::DedicatedThread);
    assert!(timing.cycles > 10, "{timing:?}");
    assert!(timing.sample_to_command.count > 0, "{timing:?}");
    assert!(
        timing.loop_thread_cpu_s.is_some_and(|s| s > 0.0),
        "{timing:?}"
    );
    let metrics = robot.sampler.metrics().clone();
    let report = robot.shutdown().await;
    assert!(report.motors_stopped);
    assert!(sim.command().left.is_stop() && sim.command().right.is_stop());
    // The thread has ended (shutdown joined it): no cycle runs after shutdown.
    let after = metrics.snapshot().cycles;
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    assert_eq!(metrics.snapshot().cycles, after);
}
