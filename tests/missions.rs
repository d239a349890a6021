//! The mission queue's policies on the simulator, on the paused clock: a `Home` inserted after N
//! missions, urgent missions first, and a fetch that waits for its load to be confirmed.

mod common;

use bedside_mission::{
    ConfirmBy, Confirmation, Mission, MissionEvent, MissionId, MissionState, Priority, Target,
};
use common::*;
use std::time::Duration;

fn go(place: &str) -> Mission {
    Mission::GoTo {
        target: Target::Place(place.into()),
    }
}

fn room_with_places() -> bedside::BedsideSettings {
    let mut c = empty_room(5000.0, 4000.0, place(700.0, 700.0, 0.0));
    c.places.insert("shelf".into(), place(2000.0, 700.0, 0.0));
    c.places
        .insert("bedside".into(), place(2000.0, 2000.0, 90.0));
    c.validate().expect("valid");
    c
}

/// Ids in the order their missions finished, until `count` have.
async fn finished_order(
    events: &mut tokio::sync::broadcast::Receiver<MissionEvent>,
    count: usize,
) -> Vec<(MissionId, Mission, Option<String>)> {
    let mut done = Vec::new();
    while done.len() < count {
        if let MissionEvent::Finished(r) = events.recv().await.expect("events") {
            assert_eq!(r.state, MissionState::Done, "{r:?}");
            done.push((r.id, r.mission, r.inserted_by_policy));
        }
    }
    done
}

#[tokio::test(start_paused = true)]
async fn a_home_is_inserted_after_n_missions() {
    let mut config = room_with_places();
    config.missions.home_every_missions = 2;
    let (robot, _sim) = start(&config).await;
    let mut events = robot.missions.subscribe();
    for p in ["shelf", "bedside", "shelf"] {
        robot.missions.submit(go(p)).await.unwrap();
    }
    let order = finished_order(&mut events, 4).await;
    let ids: Vec<u64> = order.iter().map(|(id, ..)| id.0).collect();
    assert_eq!(ids, vec![1, 2, 4, 3], "{order:?}");
    assert_eq!(order[2].1, Mission::Home);
    assert_eq!(
        order[2].2.as_deref(),
        Some("2 missions since the last visit home")
    );
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn urgent_missions_run_before_normal_ones() {
    let config = room_with_places();
    let (robot, _sim) = start(&config).await;
    let mut events = robot.missions.subscribe();
    robot.authority.pause("loading", "a test").await.unwrap();
    for (p, priority) in [
        ("shelf", Priority::Normal),
        ("bedside", Priority::Normal),
        ("home", Priority::Urgent),
    ] {
        robot.missions.submit_with(go(p), priority).await.unwrap();
    }
    robot.authority.resume("a test").await.unwrap();
    let ids: Vec<u64> = finished_order(&mut events, 3)
        .await
        .iter()
        .map(|(id, ..)| id.0)
        .collect();
    assert_eq!(ids, vec![3, 1, 2]);
    // Clearing the history forgets them; ids are not given out again.
    let cleared = robot.missions.clear_finished().await.unwrap();
    assert_eq!(cleared, vec![MissionId(1), MissionId(2), MissionId(3)]);
    assert!(robot.missions.list().await.unwrap().is_empty());
    assert_eq!(
        robot.missions.submit(go("shelf")).await.unwrap(),
        MissionId(4)
    );
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn a_fetch_waits_for_its_load_until_it_is_confirmed() {
    let mut config = room_with_places();
    config.missions.confirm = ConfirmBy::Call;
    let (robot, sim) = start(&config).await;
    let mut events = robot.missions.subscribe();
    let id = robot
        .missions
        .submit(Mission::Fetch {
            item: "water".into(),
            from: "shelf".into(),
            to: None,
        })
        .await
        .unwrap();
    let waits_for = |events: &mut tokio::sync::broadcast::Receiver<MissionEvent>| {
        let mut events = events.resubscribe();
        async move {
            loop {
                if let MissionEvent::Waiting { what, .. } = events.recv().await.unwrap() {
                    return what;
                }
            }
        }
    };
    let waiting = waits_for(&mut events);
    assert_eq!(waiting.await, Confirmation::Load);
    // A minute later it still waits at the shelf, not moving.
    tokio::time::sleep(Duration::from_secs(60)).await;
    let record = robot.missions.get(id).await.unwrap();
    assert!(
        matches!(record.state, MissionState::Active { step: 1, .. }),
        "{record:?}"
    );
    assert!((sim.true_pose().x_mm - 2000.0).abs() < 10.0);
    // The wrong confirmation is refused; the right one moves it on.
    assert!(
        robot
            .missions
            .confirm(id, Some(Confirmation::Unload))
            .await
            .is_err()
    );
    let unload = waits_for(&mut events);
    assert_eq!(
        robot.missions.confirm(id, None).await.unwrap(),
        Confirmation::Load
    );
    assert_eq!(unload.await, Confirmation::Unload);
    assert!(
        (sim.true_pose().y_mm - 2000.0).abs() < 10.0,
        "at the bedside"
    );
    robot
        .missions
        .confirm(id, Some(Confirmation::Unload))
        .await
        .unwrap();
    let (record, _) = run_to_end(&mut events, id).await;
    assert_eq!(record.state, MissionState::Done);
    robot.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn a_confirmed_pose_is_where_the_next_drive_starts_from() {
    let config = room_with_places();
    let (robot, _sim) = start(&config).await;
    let told = place(1500.0, 1200.0, 45.0).pose();
    let confirmed = robot
        .missions
        .confirm_pose(Some(told), "a test")
        .await
        .unwrap();
    assert_eq!(confirmed, told);
    // Applied by the time the call returns: the very next plan starts there.
    let estimate = robot.odometer.estimate();
    assert_eq!(estimate.pose, told);
    assert_eq!(estimate.distance_since_fix_mm, 0.0);
    robot.shutdown().await;
}
