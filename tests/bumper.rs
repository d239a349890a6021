//! A box in the path closes a bumper: the robot stops before its body reaches the box, the
//! mission is held (back at the head of the queue) with the bumper named, a protective stop is
//! latched, and the rest of the queue waits. The lease holder may then back off the contact at
//! creep speed, for a bounded distance, and the stop can be reset once the shell is free.

mod common;

use bedside_mission::MissionState;
use bedside_mission::QueueState;
use bedside_runtime::actors::Fault;
use bedside_sim::BoxSettings;
use common::logged::{Entry, Log, chair_ahead, drive_into_the_chair, start_logged};
use common::*;
use std::time::Duration;

#[tokio::test(start_paused = true)]
async fn a_box_in_the_path_stops_the_robot_short_of_it() {
    let mut config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let box_face_mm = 3000.0;
    config.sim.as_mut().unwrap().boxes = vec![BoxSettings {
        name: "suitcase".into(),
        x_min_mm: box_face_mm,
        y_min_mm: 1200.0,
        x_max_mm: 3400.0,
        y_max_mm: 1800.0,
    }];
    let (robot, sim) = start(&config).await;
    let id = robot
        .missions
        .submit(go_to(place(5000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    let queued = robot
        .missions
        .submit(go_to(place(800.0, 1500.0, 0.0)))
        .await
        .unwrap();
    let record = wait_held(&robot, id).await;
    let reason = &record.held.as_ref().expect("held").reason;
    assert_eq!(record.state, MissionState::Queued, "kept, not failed");
    assert!(
        reason.contains("bumper"),
        "reason names the bumper: {reason}"
    );
    assert!(matches!(
        robot.watchdog.safety().fault(),
        Some(Fault::Bumper { .. })
    ));
    assert!(
        robot.authority.view().protective.is_some(),
        "a protective stop"
    );

    // Let everything come to rest, then look at where the robot is.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let pose = sim.true_pose();
    let body = config.platform.body_radius_mm;
    let travel = config.sim.as_ref().unwrap().bumper_travel_mm;
    assert!(pose.x_mm < box_face_mm, "centre short of the box");
    assert!(
        box_face_mm - pose.x_mm >= body - travel,
        "the rigid body never reached the box: centre {:.1} mm from it",
        box_face_mm - pose.x_mm
    );
    assert!(
        sim.command().left.is_stop() && sim.command().right.is_stop(),
        "motors at zero"
    );
    let speeds = sim.wheel_speeds_mm_s();
    assert!(
        speeds.left.abs() < 1e-6 && speeds.right.abs() < 1e-6,
        "wheels still {speeds:?}"
    );

    // The next mission is kept, not dropped, and the queue is paused.
    assert!(matches!(robot.missions.state(), QueueState::Paused { .. }));
    let list = robot.missions.list().await.unwrap();
    let next = list.iter().find(|r| r.id == queued).unwrap();
    assert_eq!(next.state, MissionState::Queued);
    // The robot coasted into the shell and leans on the box: the switch is still closed, so the
    // stop cannot be reset.
    assert!(sim.bumpers().any_closed(), "shell still pressed at {pose}");
    assert!(robot.authority.reset("a test").await.is_err());
    robot.shutdown().await;
}

/// Issue 25 item 7: with the bumper closed, the lease holder backs the robot off the contact —
/// only away from it, at creep speed, for a bounded distance — and once the shell is free the
/// stop resets; the held mission then goes on only after a resume.
#[tokio::test(start_paused = true)]
async fn a_contact_is_backed_off_at_creep_and_then_reset() {
    use bedside_runtime::authority::{Mover, Owner};
    let mut config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    config.sim.as_mut().unwrap().boxes = vec![BoxSettings {
        name: "chair".into(),
        x_min_mm: 2000.0,
        y_min_mm: 1200.0,
        x_max_mm: 2400.0,
        y_max_mm: 1800.0,
    }];
    let (robot, sim) = start(&config).await;
    let id = robot
        .missions
        .submit(go_to(place(4000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    wait_held(&robot, id).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(sim.bumpers().any_closed(), "leaning on the chair");
    let pad = Owner::Screen("care".into());
    let lease = Some(Duration::from_millis(150));
    // Forward, into the chair: the recovery lets only the away part through (none).
    let before = sim.true_pose();
    for _ in 0..20 {
        robot
            .authority
            .drive(pad.clone(), 150.0, 150.0, false, lease)
            .await
            .expect("the recovery lease");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(matches!(
        robot.authority.view().permit.mover,
        Mover::Recovery { .. }
    ));
    let pushed = sim.true_pose().x_mm - before.x_mm;
    assert!(
        pushed < 1.0,
        "did not push into the contact: {pushed:.1} mm"
    );
    // Full reverse asked: it creeps back at the recovery speed, no faster, and no further than
    // the recovery distance however long the stick is held.
    let mut fastest = 0.0_f64;
    for _ in 0..200 {
        robot
            .authority
            .drive(pad.clone(), -300.0, -300.0, false, lease)
            .await
            .expect("the recovery lease");
        tokio::time::sleep(Duration::from_millis(50)).await;
        let v = sim.wheel_speeds_mm_s();
        fastest = fastest.max(v.left.abs()).max(v.right.abs());
    }
    let backed = before.x_mm - sim.true_pose().x_mm;
    let limits = config.watchdog.recovery();
    println!("figure: crept back {backed:.1} mm at up to {fastest:.1} mm/s (true wheel speed)");
    assert!(
        fastest <= limits.speed_mm_s * 1.1,
        "crept at {fastest:.1} mm/s (limit {} mm/s)",
        limits.speed_mm_s
    );
    assert!(
        backed > 20.0 && backed <= limits.travel_mm + 10.0,
        "backed off {backed:.1} mm (bound {} mm)",
        limits.travel_mm
    );
    robot.authority.let_go(pad).await.unwrap();
    assert!(!sim.bumpers().any_closed(), "the shell is free");
    robot
        .authority
        .reset("a test")
        .await
        .expect("the cause is gone");
    tokio::time::sleep(Duration::from_secs(1)).await;
    let still = robot.missions.get(id).await.unwrap();
    assert_eq!(
        still.state,
        MissionState::Queued,
        "the reset started nothing"
    );
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn the_motors_get_a_stop_command_the_instant_the_bumper_closes() {
    let config = chair_ahead();
    let log = Log::default();
    let robot = start_logged(&config, &log).await;
    drive_into_the_chair(&robot).await;

    let entries = log.entries();
    let (closed_at, _) = *entries
        .iter()
        .find(|(_, e)| *e == Entry::BumperClosed)
        .expect("the bumper closed");
    let moving_before = entries
        .iter()
        .any(|(t, e)| *t < closed_at && *e == Entry::Command { stop: false });
    assert!(moving_before, "the robot was driving into the box");
    // The first command after the press is a stop, at the same tokio instant: no timer (so no
    // sample, 50 ms apart) fired in between.
    let (stop_at, first_after) = *entries
        .iter()
        .find(|(t, e)| *t >= closed_at && matches!(e, Entry::Command { .. }))
        .expect("a command after the press");
    assert_eq!(first_after, Entry::Command { stop: true });
    assert_eq!(
        stop_at,
        closed_at,
        "stopped {:?} after the press",
        stop_at - closed_at
    );
    robot.shutdown().await;
}
