//! A turn–drive–turn mission to a pose: every segment ends within one pulse of each wheel's
//! terminal pulse count, and the robot ends at the pose.

mod common;

use bedside_mission::MissionState;
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::planner::SegmentKind;
use common::*;

#[tokio::test(start_paused = true)]
async fn each_segment_ends_within_one_pulse_of_its_tpc() {
    turn_drive_turn_at_period(50).await;
}

/// The controller's gains and timeouts are given per second and converted per sample, so the
/// same mission ends the same way at a faster loop.
#[tokio::test(start_paused = true)]
async fn each_segment_ends_within_one_pulse_of_its_tpc_at_20_ms() {
    turn_drive_turn_at_period(20).await;
}

#[tokio::test(start_paused = true)]
async fn each_segment_ends_within_one_pulse_of_its_tpc_at_10_ms() {
    turn_drive_turn_at_period(10).await;
}

#[tokio::test(start_paused = true)]
async fn each_segment_ends_within_one_pulse_of_its_tpc_at_1_ms() {
    turn_drive_turn_at_period(1).await;
}

async fn turn_drive_turn_at_period(period_ms: u64) {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    let mut config = empty_room(5000.0, 4000.0, place(700.0, 700.0, 180.0));
    config.sampler.period_ms = period_ms;
    config.validate().expect("valid configuration");
    let (robot, sim) = start(&config).await;
    let goal = place(3900.0, 2800.0, -45.0);
    let (record, motion) = run_mission(&robot, go_to(goal)).await;
    assert_eq!(record.state, MissionState::Done, "{motion:#?}");

    let kinds: Vec<_> = motion
        .iter()
        .filter_map(|e| match e {
            MotionEvent::SegmentStarted { segment, .. } => Some(segment.kind),
            _ => None,
        })
        .collect();
    // The leg itself is turn, drive, turn; correction moves (if any) follow it.
    assert!(
        matches!(
            kinds.as_slice(),
            [
                SegmentKind::Rotate { .. },
                SegmentKind::Straight { .. },
                SegmentKind::Rotate { .. },
                ..
            ]
        ),
        "turn, drive, turn: {kinds:?}"
    );
    let outcomes: Vec<_> = motion
        .iter()
        .filter_map(|e| match e {
            MotionEvent::SegmentFinished { outcome, .. } => Some(*outcome),
            _ => None,
        })
        .collect();
    assert_eq!(outcomes.len(), kinds.len());
    for outcome in &outcomes {
        let r = outcome.residual();
        assert!(
            r.left.abs() <= 1 && r.right.abs() <= 1,
            "residual {r:?} of {outcome:?} in {motion:#?}"
        );
        assert!(outcome.tpc.left.abs() > 0 && outcome.tpc.right.abs() > 0);
    }
    // The rotations really were rotations: wheels in opposite directions.
    assert!(outcomes[0].tpc.left.signum() == -outcomes[0].tpc.right.signum());
    assert!(outcomes[1].tpc.left == outcomes[1].tpc.right);

    // Half a heading quantum over the 3.5 m leg, plus a pulse: the planner's own floor.
    let odometry = goal.pose().error_of(&record.odometry.unwrap());
    assert!(odometry.distance_mm < 10.0, "odometry {odometry:?}");
    assert!(odometry.heading_rad.abs() < 0.0067, "odometry {odometry:?}");
    let truth = goal.pose().error_of(&sim.true_pose());
    assert!(truth.distance_mm < 10.0, "true {truth:?}");
    assert!(truth.heading_rad.abs() < 0.02, "true {truth:?}");
    robot.shutdown().await;
}
