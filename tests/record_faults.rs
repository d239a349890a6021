//! The flight recorder around a running robot, in process on the paused clock: a full hand-off
//! drops records (counted) without touching the loop's timing, and an injected fault is in the
//! recording in order with the samples around it and the bumper press that caused it.

mod common;

use bedside::Robot;
use bedside_mission::MissionState;
use bedside_recorder::messages::{Command, Kind, LoopSample};
use bedside_recorder::read::Recording;
use bedside_runtime::record_tap::record_tap;
use bedside_sim::SimFault;
use common::*;
use serde_json::Value;
use std::time::Duration;
use tokio::time::Instant;

#[tokio::test(start_paused = true)]
async fn a_full_hand_off_drops_and_counts_records_and_the_loop_keeps_its_time() {
    let config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let opened = bedside::open(&config).expect("sim opens");
    // A writer that never reads: the ring fills after eight records and stays full.
    let (tap, consumer, counts) = record_tap(8, Instant::now());
    let robot = Robot::start_recorded(&config, opened.devices, Some(tap))
        .await
        .expect("robot starts");
    let (record, _) = run_mission(&robot, go_to(place(4000.0, 1500.0, 0.0))).await;
    assert_eq!(record.state, MissionState::Done);
    let shutdown = robot.shutdown().await;
    let timing = shutdown.timing;
    assert!(timing.cycles > 100, "{}", timing.summary());
    assert_eq!(counts.pushed(), 8);
    assert_eq!(counts.pushed() + counts.dropped(), timing.cycles);
    // Never a blocked loop: not one tick missed, not one overrun, while every push failed.
    assert_eq!(
        (timing.missed_ticks, timing.overruns),
        (0, 0),
        "{}",
        timing.summary()
    );
    assert!(shutdown.motors_stopped);
    drop(consumer);
}

#[tokio::test(start_paused = true)]
async fn an_injected_fault_is_recorded_in_order_with_the_samples_around_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("fault.mcap");
    let config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let opened = bedside::open(&config).expect("sim opens");
    let sim = opened.sim.expect("on the simulator");
    let (recorder, tap) = bedside::recording::start(&config, Some(&path), None)
        .expect("recording starts")
        .expect("asked for");
    let robot = Robot::start_recorded(&config, opened.devices, Some(tap))
        .await
        .expect("robot starts");
    let recording = bedside::recording::attach(recorder, &robot, Some(sim.clone()), None);
    let bumped = sim.clone();
    let bump = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_secs(3)).await;
        bumped.inject(SimFault::BumperPress { mask: 1 });
    });
    let mut events = robot.missions.subscribe();
    let id = robot
        .missions
        .submit(go_to(place(5000.0, 1500.0, 0.0)))
        .await
        .expect("mission accepted");
    let record = run_until_held(&mut events, id).await;
    assert!(held_reason(&record).contains("bumper"), "{record:?}");
    bump.await.expect("bump task");
    let report = {
        // A moment at rest, faulted, so that samples after the stop are recorded too.
        tokio::time::sleep(Duration::from_millis(500)).await;
        robot.shutdown().await;
        recording.finish().await
    };
    assert_eq!(report.writer.error, None);
    assert_eq!(report.records_dropped, 0, "{report}");

    let recording = Recording::open(&path).expect("reads");
    let faults: Vec<(u64, Value)> = recording.decode("/safety").expect("safety");
    let (fault_at, fault) = faults
        .iter()
        .find(|(_, s)| s["state"] == "faulted")
        .expect("the fault is recorded");
    assert!(
        fault["fault"].as_str().expect("text").contains("bumper"),
        "{fault}"
    );
    let samples: Vec<(u64, LoopSample)> = recording.decode("/loop/sample").expect("samples");
    let commands: Vec<(u64, Command)> = recording.decode("/loop/command").expect("commands");
    let before: Vec<&Command> = commands
        .iter()
        .filter(|(t, _)| t < fault_at)
        .map(|(_, c)| c)
        .collect();
    let after: Vec<&Command> = commands
        .iter()
        .filter(|(t, _)| t > fault_at)
        .map(|(_, c)| c)
        .collect();
    // Driving up to the fault …
    let last = before.last().expect("commands before the fault");
    assert_eq!(last.kind, Kind::Segment);
    assert!(last.left > 0.0 && last.right > 0.0, "{last:?}");
    // … held at zero from the first sample after it, every sample until the end.
    assert!(after.len() >= 5, "{} commands after the fault", after.len());
    for c in &after {
        assert_eq!(
            (c.kind, c.left, c.right),
            (Kind::Faulted, 0.0, 0.0),
            "{c:?}"
        );
    }
    // The first held sample follows the fault within a period, and the samples run on without
    // a gap across it.
    let first_after = samples
        .iter()
        .find(|(t, _)| t > fault_at)
        .expect("a sample after");
    assert!(
        first_after.0 - fault_at <= 50_000_000,
        "{} ns",
        first_after.0 - fault_at
    );
    let seqs: Vec<u64> = samples.iter().map(|(_, s)| s.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "samples in order, none missing"
    );
    // The log shows it between the drive's start and the stop holding the mission.
    let log: Vec<(u64, Value)> = recording.decode("/log").expect("log");
    let line_at = |needle: &str| {
        log.iter()
            .find(|(_, l)| l["message"].as_str().is_some_and(|m| m.contains(needle)))
            .map(|(t, _)| *t)
            .unwrap_or_else(|| panic!("no log line with {needle}"))
    };
    let started = line_at("segment-started");
    let faulted = line_at("fault: bumper");
    let held = line_at("\"held\"");
    assert!(
        started < faulted && faulted <= held,
        "{started} {faulted} {held}"
    );
    assert_eq!(faulted, *fault_at);
    // The bumper change is recorded before the fault it latched: switch 0 closed, at (or
    // before) the fault's time, and ahead of it in the file.
    let bumpers: Vec<(u64, Value)> = recording.decode("/bumpers").expect("bumpers");
    assert_eq!(bumpers[0].1["any_closed"], false, "{bumpers:?}");
    let (pressed_at, pressed) = bumpers
        .iter()
        .find(|(_, b)| b["any_closed"] == true)
        .expect("the press is recorded");
    assert_eq!(pressed["closed"], serde_json::json!([0]), "{pressed}");
    assert_eq!(pressed["closed_mask"], 1, "{pressed}");
    assert!(pressed_at <= fault_at, "{pressed_at} {fault_at}");
    let position = |topic: &str, is: &dyn Fn(&Value) -> bool| {
        recording
            .messages
            .iter()
            .position(|m| m.topic == topic && is(&serde_json::from_slice(&m.data).expect("JSON")))
            .unwrap_or_else(|| panic!("no such message on {topic}"))
    };
    let press = position("/bumpers", &|b| b["any_closed"] == true);
    let fault = position("/safety", &|s| s["state"] == "faulted");
    assert!(press < fault, "the press at {press}, the fault at {fault}");
}
