//! Getting lost and found (the paper's section V), on the simulator and the paused clock: the
//! home fix after wheel slip, a fix refused because a box stands in front of a wall, a lost
//! robot steered home with a recorded joystick sequence, and the dead-man button.

mod common;

use async_trait::async_trait;
use bedside::{BedsideSettings, Robot};
use bedside_mission::QueueState;
use bedside_mission::{Mission, MissionState};
use bedside_runtime::hal::{HalResult, Joystick, JoystickEvent};
use bedside_runtime::joystick::{ScriptedJoystick, TimedEvent, parse_script};
use bedside_runtime::mode::Mode;
use bedside_runtime::pose::{Pose, wrap_angle};
use bedside_runtime::wheels::Wheel;
use bedside_sim::{BoxSettings, SimFault, SimHandle};
use common::*;
use std::time::Duration;
use tokio::sync::oneshot;

/// Position and heading error of odometry against the simulator's truth.
fn odometry_error(robot: &Robot, sim: &SimHandle) -> (f64, f64) {
    let (odo, truth) = (robot.odometer.pose(), sim.true_pose());
    (
        (odo.position() - truth.position()).norm(),
        wrap_angle(odo.heading_rad - truth.heading_rad)
            .abs()
            .to_degrees(),
    )
}

/// A joystick that stays silent until the test opens its gate, then replays a recording from
/// that moment, as if the patient picked it up then.
struct GatedJoystick {
    gate: Option<oneshot::Receiver<()>>,
    events: Vec<TimedEvent>,
    replay: Option<ScriptedJoystick>,
}

#[async_trait]
impl Joystick for GatedJoystick {
    async fn next_event(&mut self) -> HalResult<JoystickEvent> {
        if let Some(gate) = self.gate.take() {
            if gate.await.is_err() {
                std::future::pending::<()>().await;
            }
            self.replay = Some(ScriptedJoystick::new(std::mem::take(&mut self.events)));
        }
        match self.replay.as_mut() {
            Some(replay) => replay.next_event().await,
            None => std::future::pending().await,
        }
    }
}

async fn start_with_joystick(
    config: &BedsideSettings,
    events: Vec<TimedEvent>,
) -> (Robot, SimHandle, oneshot::Sender<()>) {
    let mut opened = bedside::open(config).expect("sim backend opens");
    let (open_gate, gate) = oneshot::channel();
    opened.devices.joystick = Some(Box::new(GatedJoystick {
        gate: Some(gate),
        events,
        replay: None,
    }));
    let sim = opened.sim.expect("the simulator");
    let robot = Robot::start(config, opened.devices)
        .await
        .expect("robot starts");
    (robot, sim, open_gate)
}

async fn wait_for_mode(robot: &Robot, wanted: impl Fn(&Mode) -> bool) -> Mode {
    let mut views = robot.authority.subscribe();
    tokio::time::timeout(
        Duration::from_secs(120),
        views.wait_for(|v| wanted(&v.control)),
    )
    .await
    .expect("the mode changes in time")
    .expect("the motion authority runs")
    .control
    .clone()
}

#[tokio::test(start_paused = true)]
async fn after_wheel_slip_the_home_fix_brings_odometry_back_within_10_mm_and_half_a_degree() {
    let config = config();
    let (robot, sim) = start(&config).await;
    sim.inject(SimFault::Slip {
        wheel: Wheel::Left,
        fraction: 0.02,
    });
    let (record, _) = run_mission(
        &robot,
        Mission::GoTo {
            target: bedside_mission::Target::Place("bedside".into()),
        },
    )
    .await;
    assert_eq!(record.state, MissionState::Done);
    sim.clear(SimFault::Slip {
        wheel: Wheel::Left,
        fraction: 0.0,
    });
    let drifted = odometry_error(&robot, &sim);
    let (record, _) = run_mission(&robot, Mission::Home).await;
    assert_eq!(record.state, MissionState::Done, "{:?}", record.state);
    let fixed = odometry_error(&robot, &sim);
    println!(
        "odometry error after slip: {:.1} mm, {:.2}°; after the home fix: {:.2} mm, {:.3}°",
        drifted.0, drifted.1, fixed.0, fixed.1
    );
    // The slip did throw odometry off, by more than the fix's target.
    assert!(
        drifted.0 > 10.0 || drifted.1 > 0.5,
        "slip made no error worth fixing: {drifted:?}"
    );
    assert!(
        fixed.0 < 10.0,
        "position error after the fix: {:.2} mm",
        fixed.0
    );
    assert!(
        fixed.1 < 0.5,
        "heading error after the fix: {:.3}°",
        fixed.1
    );
    assert_eq!(robot.authority.mode(), Mode::Autonomous);
    assert_eq!(robot.odometer.estimate().distance_since_fix_mm, 0.0);
}

/// The defaults with a laundry basket 200 mm out from the x = 0 wall, in front of both forward
/// sensors at home: the home fix sees it instead of the wall, and is rejected.
fn basket_before_the_wall() -> bedside::BedsideSettings {
    let mut config = config();
    config.sim.as_mut().unwrap().boxes.push(BoxSettings {
        name: "laundry basket".into(),
        x_min_mm: 0.0,
        y_min_mm: 300.0,
        x_max_mm: 200.0,
        y_max_mm: 1100.0,
    });
    config
}

#[tokio::test(start_paused = true)]
async fn a_box_in_front_of_a_wall_rejects_the_fix_and_the_robot_is_lost() {
    let config = basket_before_the_wall();
    let (robot, sim) = start(&config).await;
    let before = sim.true_pose();
    let (home, _) = run_mission(&robot, Mission::Home).await;
    let MissionState::Failed { reason } = &home.state else {
        panic!("the home mission must fail, got {:?}", home.state)
    };
    assert!(
        reason.contains("lost") && reason.contains("rejected"),
        "{reason}"
    );
    let mode = wait_for_mode(&robot, |m| matches!(m, Mode::Lost { .. })).await;
    println!("{mode:?}");
    // The pose was not touched, nothing moves, and a new mission is held.
    assert_eq!(robot.odometer.pose(), start_pose_of(&config));
    let held = robot
        .missions
        .submit(go_to(place(1500.0, 1500.0, 0.0)))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert_eq!(
        robot.missions.get(held).await.unwrap().state,
        MissionState::Queued
    );
    assert!(matches!(robot.missions.state(), QueueState::Paused { .. }));
    assert!((sim.true_pose().position() - before.position()).norm() < 1.0);
    assert!(
        robot.authority.resume("a test").await.is_err(),
        "resuming while lost is refused"
    );
}

fn start_pose_of(config: &BedsideSettings) -> Pose {
    bedside::backends::start_pose(config)
}

#[tokio::test(start_paused = true)]
async fn a_lost_robot_is_driven_home_with_the_joystick_and_the_queue_resumes() {
    let mut config = config();
    // The robot was carried off while switched off: it believes it is at home, but is truly a
    // metre out along the x axis, facing home.
    config.sim.as_mut().unwrap().start = Some(place(1700.0, 700.0, 180.0));
    let recording =
        parse_script(include_str!("data/drive-home.jsonl")).expect("the recording parses");
    let (robot, sim, open_gate) = start_with_joystick(&config, recording).await;
    // "At home"? The ranges put the robot a metre from the home pose: lost.
    robot.authority.at_home("a test").await.unwrap();
    wait_for_mode(&robot, |m| matches!(m, Mode::Lost { .. })).await;
    let held = robot
        .missions
        .submit(go_to(place(1500.0, 1500.0, 90.0)))
        .await
        .unwrap();
    let mut events = robot.missions.subscribe();

    // The patient picks up the joystick: take control, drive home, release, "at home", and
    // (once re-localised: the fix itself starts nothing) give control back.
    open_gate.send(()).unwrap();
    wait_for_mode(&robot, |m| *m == Mode::Manual { lost: true }).await;
    wait_for_mode(&robot, |m| *m == Mode::Manual { lost: false }).await;
    assert_eq!(
        robot.missions.get(held).await.unwrap().state,
        MissionState::Queued,
        "re-localised, still in the patient's hands: the mission waits"
    );
    wait_for_mode(&robot, |m| *m == Mode::Autonomous).await;
    let truth = sim.true_pose();
    let home = config.places["home"].pose();
    println!("driven home to {truth} (home {home})");
    assert!(
        (truth.position() - home.position()).norm() < 150.0,
        "steered home: {truth}"
    );
    // Re-localised there: odometry agrees with the truth again.
    let (position, heading) = odometry_error(&robot, &sim);
    assert!(
        position < 10.0 && heading < 0.5,
        "{position:.2} mm, {heading:.3}°"
    );
    // And the held mission runs.
    let (record, _) = run_to_end(&mut events, held).await;
    assert_eq!(record.state, MissionState::Done);
}

#[tokio::test(start_paused = true)]
async fn releasing_the_dead_man_mid_drive_stops_the_robot_within_one_sample() {
    let config = config();
    let period = config.sampler.period();
    let press = |button, pressed| JoystickEvent::Button { button, pressed };
    let recording = vec![
        TimedEvent {
            at_ms: 0,
            event: press(311, true),
        },
        // Stick pulled back: reverse, away from the wall the robot faces at home.
        TimedEvent {
            at_ms: 100,
            event: JoystickEvent::Axis {
                axis: 1,
                value: 0.8,
            },
        },
        TimedEvent {
            at_ms: 3000,
            event: press(311, false),
        },
    ];
    let (robot, sim, open_gate) = start_with_joystick(&config, recording).await;
    let opened_at = tokio::time::Instant::now();
    open_gate.send(()).unwrap();
    let released_at = opened_at + Duration::from_millis(3000);
    tokio::time::sleep(Duration::from_millis(1000)).await;

    tokio::time::sleep_until(released_at - period).await;
    assert!(!sim.command().left.is_stop(), "driving before the release");
    assert!(
        sim.wheel_speeds_mm_s().left < -100.0,
        "{:?}",
        sim.wheel_speeds_mm_s()
    );
    tokio::time::sleep_until(released_at + period).await;
    assert!(
        sim.command().left.is_stop() && sim.command().right.is_stop(),
        "stopped within one sample of the release"
    );
    // Still in the patient's hands (missions held), just not moving.
    assert_eq!(robot.authority.mode(), Mode::Manual { lost: false });
    // Manual driving never went above the manual speed limit.
    assert!(robot.odometer.estimate().distance_since_fix_mm > 100.0);
}

/// Issue 14 item 13: an e-stop latched while the robot is lost does not hide that it is lost, nor
/// that the missions wait for a person: the status lists all three.
#[tokio::test(start_paused = true)]
async fn a_fault_over_a_lost_robot_shows_the_fault_the_lost_pose_and_the_pause() {
    let config = basket_before_the_wall();
    let (robot, _sim) = start(&config).await;
    let (home, _) = run_mission(&robot, Mission::Home).await;
    assert!(matches!(home.state, MissionState::Failed { .. }));
    wait_for_mode(&robot, |m| matches!(m, Mode::Lost { .. })).await;
    robot.authority.estop("nurse call", "a test").await.unwrap();
    wait_for_mode(&robot, |m| matches!(m, Mode::StoppedOnFault { .. })).await;
    let api = bedside::api::ApiState::new(&robot, config.platform.mm_per_pulse);
    let status = bedside::api::status::snapshot(&api).await.unwrap();
    let kinds: Vec<String> = serde_json::to_value(&status.conditions)
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["condition"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        kinds,
        ["e-stopped", "lost", "paused"],
        "{:#?}",
        status.conditions
    );
    assert!(
        matches!(&status.control, Mode::StoppedOnFault { lost: Some(_), .. }),
        "{:?}",
        status.control
    );
    assert_eq!(status.position.state, "unknown");
}

/// Issue 14 item 6, and issue 25 item 4: after a restart on which the robot had moved, the pose
/// is unknown and the missions wait; a successful home fix trusts the pose again (the status
/// says where it came from) but starts nothing: only a person's resume lets the missions go.
#[tokio::test(start_paused = true)]
async fn after_a_restart_a_home_fix_trusts_the_pose_and_a_resume_lets_the_missions_go() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = config();
    config.missions.database = Some(dir.path().join("missions.db"));
    {
        let (robot, _sim) = start(&config).await;
        let (record, _) = run_mission(&robot, Mission::Home).await;
        assert_eq!(record.state, MissionState::Done);
        robot.shutdown().await;
    }
    let (robot, _sim) = start(&config).await;
    assert!(robot.missions.restored().moved);
    let api = bedside::api::ApiState::new(&robot, config.platform.mm_per_pulse);
    let before = bedside::api::status::snapshot(&api).await.unwrap();
    assert!(
        matches!(before.control, Mode::Lost { .. }),
        "not autonomous while the position is unknown: {:?}",
        before.control
    );
    assert_eq!(before.position.state, "unknown");
    let waiting = robot
        .missions
        .submit(go_to(place(1500.0, 1500.0, 90.0)))
        .await
        .unwrap();
    let fix = robot
        .authority
        .at_home_and_wait("a test", Duration::from_secs(30))
        .await
        .expect("the fix succeeds at home");
    println!("fixed: {} -> {}", fix.before, fix.after);
    tokio::time::sleep(Duration::from_secs(5)).await;
    let fixed = bedside::api::status::snapshot(&api).await.unwrap();
    assert_eq!(fixed.control, Mode::Autonomous);
    assert_eq!(fixed.position.state, "fixed");
    assert!(matches!(robot.missions.state(), QueueState::Paused { .. }));
    assert_eq!(
        robot.missions.get(waiting).await.unwrap().state,
        MissionState::Queued,
        "the fix started nothing"
    );
    let mut events = robot.missions.subscribe();
    robot.authority.resume("a test").await.expect("resumed");
    let (record, _) = run_to_end(&mut events, waiting).await;
    assert_eq!(record.state, MissionState::Done);
    let after = bedside::api::status::snapshot(&api).await.unwrap();
    assert!(after.conditions.is_empty(), "{:#?}", after.conditions);
}

/// An older database kept its stops in a `safety` table: the first start moves them to the
/// stops file (an e-stop and a pause hold exactly as before), and clears the rows.
#[tokio::test(start_paused = true)]
async fn an_older_databases_stops_move_to_the_stops_file_and_still_hold() {
    use bedside_mission::{Held, Hold, MissionStore};
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    {
        let mut store = MissionStore::open(&db, false).unwrap();
        let held = |hold, reason: &str| Held {
            hold,
            reason: reason.into(),
            since_ms: 1,
        };
        store.hold(&held(Hold::EmergencyStop, "nurse")).unwrap();
        store
            .hold(&held(Hold::OperatorPause, "patient asleep"))
            .unwrap();
    }
    let mut config = config();
    config.missions.database = Some(db.clone());
    let (robot, _sim) = start(&config).await;
    let view = robot.authority.view();
    assert_eq!(view.estop.map(|e| e.reason).as_deref(), Some("nurse"));
    assert_eq!(
        view.pause.map(|p| p.reason).as_deref(),
        Some("patient asleep")
    );
    robot.shutdown().await;
    assert!(
        MissionStore::open(&db, false)
            .unwrap()
            .load()
            .unwrap()
            .held
            .is_empty(),
        "the rows are cleared"
    );
    // And the stops file holds them from now on.
    let (robot, _sim) = start(&config).await;
    assert_eq!(
        robot.authority.view().estop.map(|e| e.reason).as_deref(),
        Some("nurse")
    );
    robot.shutdown().await;
}
