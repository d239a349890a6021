//! Stopping: the supervisor's shutdown stops the motors before the actors, and every signal that
//! would end a running `bedside run` — Ctrl-C (SIGINT), SIGTERM, SIGHUP (its terminal closed),
//! SIGQUIT (Ctrl-\) — does the same and exits with 130; a closed stdout (SIGPIPE's case) ends
//! nothing early.

mod common;

use common::*;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

#[tokio::test(start_paused = true)]
async fn shutdown_mid_drive_stops_the_motors_first() {
    let config = empty_room(6000.0, 3000.0, place(800.0, 1500.0, 0.0));
    let (robot, sim) = start(&config).await;
    robot
        .missions
        .submit(go_to(place(5000.0, 1500.0, 0.0)))
        .await
        .unwrap();
    // Well into the straight line, at full speed.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let moving = sim.wheel_speeds_mm_s();
    assert!(
        moving.left > 100.0 && moving.right > 100.0,
        "driving: {moving:?}"
    );

    let report = robot.shutdown().await;
    assert!(report.motors_stopped);
    assert!(sim.command().left.is_stop() && sim.command().right.is_stop());
    tokio::time::sleep(Duration::from_secs(1)).await;
    let speeds = sim.wheel_speeds_mm_s();
    assert!(
        speeds.left.abs() < 1e-6 && speeds.right.abs() < 1e-6,
        "wheels still turning: {speeds:?}"
    );
}

/// After `Robot::shutdown` no task of the robot is left running: every actor was ended and
/// joined, not merely detached (a dropped `JoinHandle` leaves its task running). Counted with
/// tokio's alive-task metric against the count before the robot started, mid-mission so that
/// every actor has work in flight.
#[tokio::test(start_paused = true)]
async fn shutdown_ends_and_joins_every_actor() {
    let runtime = tokio::runtime::Handle::current();
    let before = runtime.metrics().num_alive_tasks();
    let config = config();
    let (robot, _sim) = start(&config).await;
    robot
        .missions
        .submit(bedside_mission::Mission::Home)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let running = runtime.metrics().num_alive_tasks();
    assert!(running > before + 5, "the actors run as tasks: {running}");
    let report = robot.shutdown().await;
    assert!(report.motors_stopped);
    let after = runtime.metrics().num_alive_tasks();
    assert_eq!(
        after,
        before,
        "{} task(s) outlived the shutdown",
        after as i64 - before as i64
    );
}

/// Starts `bedside run` in real time, waits until it is driving, sends `signal`, and returns
/// (exit code, stdout).
fn interrupt_a_running_robot(signal: &str) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_bedside"))
        .arg("run")
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("bedside starts");
    let stdout = child.stdout.take().expect("piped stdout");
    let mut lines = BufReader::new(stdout).lines();
    let mut seen = String::new();
    // Wait for the first segment: the robot is moving.
    for line in lines.by_ref() {
        let line = line.expect("utf-8 output");
        seen.push_str(&line);
        seen.push('\n');
        if line.contains("segment 1/") {
            break;
        }
    }
    let status = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    for line in lines {
        seen.push_str(&line.expect("utf-8 output"));
        seen.push('\n');
    }
    let code = child.wait().expect("bedside exits").code();
    (code, seen)
}

/// `signal` stopped the running robot the way SIGINT does: the run said so, the motors were
/// confirmed stopped (the report's line, printed after the supervisor's stop), exit 130.
fn assert_stopped_by(signal: &str, name: &str) {
    let (code, out) = interrupt_a_running_robot(signal);
    assert_eq!(code, Some(130), "{out}");
    assert!(
        out.contains(&format!("{name}: stopping the motors")),
        "{out}"
    );
    assert!(out.contains("motors stopped"), "{out}");
}

#[test]
fn ctrl_c_stops_the_motors_and_exits_130() {
    assert_stopped_by("-INT", "SIGINT");
}

#[test]
fn sigterm_stops_the_motors_too() {
    assert_stopped_by("-TERM", "SIGTERM");
}

/// Issue 14 (5): closing the terminal that runs the robot (SIGHUP) killed it with the drives
/// at their last command.
#[test]
fn sighup_stops_the_motors_too() {
    assert_stopped_by("-HUP", "SIGHUP");
}

/// Issue 14 (5): SIGQUIT (Ctrl-\\) killed it with a core dump and the drives at their last command.
#[test]
fn sigquit_stops_the_motors_too() {
    assert_stopped_by("-QUIT", "SIGQUIT");
}

/// `bedside run --fast | head -1`: the reader goes away after the first line. SIGPIPE is
/// ignored (the Rust runtime's convention), each later write fails with EPIPE and is dropped,
/// and the run carries on to its normal end: every startup mission done and the motors
/// confirmed stopped (exit 0 says both), not killed by a signal.
#[test]
fn a_closed_stdout_does_not_end_the_run_early() {
    use std::os::unix::process::ExitStatusExt as _;
    let mut child = Command::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["run", "--fast"])
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bedside starts");
    let stdout = child.stdout.take().expect("piped stdout");
    let mut first = String::new();
    BufReader::new(stdout)
        .read_line(&mut first)
        .expect("a first line");
    assert!(first.starts_with("bedside:"), "{first}");
    // The reader and the pipe are dropped here, as `head -1` exits.
    let out = child.wait_with_output().expect("bedside exits");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.signal(), None, "killed by a signal: {stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
