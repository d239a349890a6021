//! The stop contract through the HTTP API and the CLI, against a real `bedside run --serve` on
//! the simulator in real time ([the stops](../docs/book/src/stops.md)). Timings are printed as
//! figures, never asserted.

mod common;

use common::cli::{bedside_with_env, text};
use common::runtime::{Runtime, TOKEN};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(60);

fn speeds(status: &Value) -> (f64, f64) {
    let v = &status["wheel_speed_mm_s"];
    (v["left"].as_f64().unwrap(), v["right"].as_f64().unwrap())
}

fn pose(status: &Value) -> (f64, f64) {
    let p = &status["pose"];
    (p["x_mm"].as_f64().unwrap(), p["y_mm"].as_f64().unwrap())
}

/// A CLI command against `runtime`; its exit code and output.
fn cli(runtime: &Runtime, args: &[&str]) -> (Option<i32>, String) {
    let mut all = args.to_vec();
    all.extend(["--api", runtime.base.as_str()]);
    let out = bedside_with_env(&all, &[("BEDSIDE__API__TOKEN", TOKEN)]);
    (out.status.code(), text(&out))
}

/// Watches for `how_long`: no mission active, nothing driving.
fn stays_still(runtime: &Runtime, how_long: Duration) {
    let watched = Instant::now();
    while watched.elapsed() < how_long {
        let s = runtime.get("/status").1;
        assert!(s["active"].is_null(), "something started by itself: {s:#}");
        assert_eq!(speeds(&s), (0.0, 0.0), "{s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Issue 25 item 2: `POST /queue/pause` ("patient asleep, do not move") stops the robot now, at
/// the configured deceleration — not at the end of the leg — and holds; `resume` continues the
/// same mission, re-planned from where the robot stands, to its end.
#[test]
fn a_pause_stops_the_robot_now_and_a_resume_goes_on_with_the_same_mission() {
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start("", &dir.path().join("missions.db"));
    let (code, record) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "door" } })),
    );
    assert_eq!(code, 201, "{record}");
    let id = record["id"].as_u64().unwrap();
    // Under way on the long leg, at speed.
    let driving = robot.wait_for("/status", WAIT, |s| {
        s["motion"]["state"] == "running" && speeds(s).0 > 250.0 && speeds(s).1 > 250.0
    });
    let asked = Instant::now();
    let (code, answer) = robot.post(
        "/queue/pause",
        Some(json!({ "reason": "patient asleep, do not move" })),
    );
    assert_eq!(code, 200, "{answer}");
    let answered = asked.elapsed();
    let stood = robot.wait_for("/status", WAIT, |s| speeds(s) == (0.0, 0.0));
    let to_rest = asked.elapsed();
    let (a, b) = (pose(&driving), pose(&stood));
    let braked = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    println!(
        "figure: POST /queue/pause answered in {} ms, the wheels at rest {} ms after it, {braked:.0} mm from where the pause was asked (450 mm/s braking at 900 mm/s²: 112 mm, plus a sample or two of travel)",
        answered.as_millis(),
        to_rest.as_millis()
    );
    // Stopped short of the door (2600, 500), well before the leg's end.
    assert!(b.0 < 2400.0, "ran on to {b:?}: {stood:#}");
    let held = robot.get(&format!("/missions/{id}")).1;
    assert_eq!(held["state"]["state"], "queued", "{held:#}");
    assert!(
        held["held"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("patient asleep")),
        "{held:#}"
    );
    stays_still(&robot, Duration::from_secs(1));
    let (code, answer) = robot.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
    let done = robot.wait_for(&format!("/missions/{id}"), WAIT, |m| {
        m["state"]["state"] == "done"
    });
    assert_eq!(done["state"]["state"], "done");
}

/// Issue 25 item 4: a mission accepted while an e-stop is latched does not start when `bedside
/// reset` clears it; `bedside resume` starts it. `bedside pause`, `resume` and `reset` are the
/// CLI's words for the three.
#[test]
fn a_reset_starts_nothing_and_a_resume_does() {
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start("", &dir.path().join("missions.db"));
    let (code, out) = cli(&robot, &["estop", "--reason", "nurse"]);
    assert_eq!(code, Some(0), "{out}");
    let (code, record) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "shelf" } })),
    );
    assert_eq!(code, 201, "accepted while stopped: {record}");
    let (code, out) = cli(&robot, &["resume"]);
    assert_eq!(code, Some(1), "a resume under an e-stop is refused: {out}");
    assert!(out.contains("reset it first"), "{out}");
    let (code, out) = cli(&robot, &["reset"]);
    assert_eq!(code, Some(0), "{out}");
    stays_still(&robot, Duration::from_secs(2));
    let status = robot.get("/status").1;
    assert!(status["stops"]["estop"].is_null(), "{status:#}");
    assert!(!status["stops"]["waiting"].is_null(), "{status:#}");
    let (code, out) = cli(&robot, &["resume"]);
    assert_eq!(code, Some(0), "{out}");
    robot.wait_for("/status", WAIT, |s| s["active"]["id"] == record["id"]);
    // A pause from the CLI holds it again.
    let (code, out) = cli(&robot, &["pause", "--reason", "lunch"]);
    assert_eq!(code, Some(0), "{out}");
    let status = robot.wait_for("/status", WAIT, |s| speeds(s) == (0.0, 0.0));
    assert_eq!(status["stops"]["pause"]["reason"], "lunch", "{status:#}");
    assert_eq!(robot.stop(), Some(130));
}
