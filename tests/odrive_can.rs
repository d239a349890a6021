//! The runtime on the ODrive CAN backend against the drive emulator, over a vcan interface each
//! test creates for itself, in real time.
//!
//! These need a kernel with CAN and the right to create interfaces (root, or `sudo modprobe vcan`
//! plus CAP_NET_ADMIN). Without them each test prints why and skips; `.ci/can-tests` runs them
//! natively or in a qemu guest with `BEDSIDE_REQUIRE_VCAN=1`, which turns a skip into a failure
//! so that CI's count is of tests that really ran.

mod common;

use bedside::emulate::OdriveArgs;
use bedside::{BedsideSettings, Robot};
use bedside_mission::{Mission, MissionRecord, MissionState};
use bedside_runtime::actors::Fault;
use bedside_runtime::hal::ErrorKind;
use bedside_socketcan::candump::parse_line;
use bedside_socketcan::emulator::{Emulator, EmulatorStatus, Injection};
use bedside_socketcan::protocol::{AxisState, Message};
use bedside_socketcan::vcan::Vcan;
use bedside_socketcan::{EstimateSource, OdriveSettings};
use common::*;
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;
use tokio::time::Instant;

/// The vendor's DBC, as copied into the project.
const DBC: &str = include_str!("../backends/socketcan/dbc/odrive-cansimple.dbc");

/// Missed heartbeats before a stop, in these tests (see `can_config`): 500 ms.
const HEARTBEAT_MISSES: u32 = 5;
/// What the tests allow beyond a deadline: the monitor's 25 ms check period and the emulated
/// guest's scheduling.
const SLACK: Duration = Duration::from_millis(200);

/// A fresh vcan interface, or `None` (with the reason printed) where none can be made.
fn bus() -> Option<Vcan> {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let name = format!(
        "bsd{}n{}",
        std::process::id() % 100_000,
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    match Vcan::create(&name) {
        Ok(vcan) => Some(vcan),
        Err(reason) if std::env::var_os("BEDSIDE_REQUIRE_VCAN").is_some() => {
            panic!("BEDSIDE_REQUIRE_VCAN is set but {reason}")
        }
        Err(reason) => {
            // Straight to stderr, past the test harness' capture, so the skip is seen.
            use std::io::Write as _;
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED (no vcan here; .ci/can-tests runs these in a guest): {reason}"
            );
            None
        }
    }
}

/// The defaults with both wheels on the ODrive backend on `iface`, places close together and
/// short dwells so that a fetch and a home take seconds, not a minute.
fn can_config(iface: &str) -> BedsideSettings {
    let mut c = config();
    c.backend.counters = bedside::settings::BackendName::from("odrive-can");
    c.backend.motors = bedside::settings::BackendName::from("odrive-can");
    c.odrive = Some(OdriveSettings {
        interface: iface.to_string(),
        startup_timeout_ms: 2000,
        heartbeat_misses: HEARTBEAT_MISSES,
        ..OdriveSettings::default()
    });
    c.places.clear();
    // The web app's items name the default places.
    c.items.clear();
    c.routes = Default::default();
    c.places.insert("home".into(), place(1500.0, 700.0, 0.0));
    // This home faces away from any corner: no range finders (a home mission only drives home).
    c.ranging.sensors.clear();
    c.places.insert("shelf".into(), place(2200.0, 900.0, 90.0));
    c.places
        .insert("bedside".into(), place(1900.0, 1400.0, 180.0));
    c.missions.load_dwell_ms = 200;
    // The guest these run in emulates its CPU (qemu TCG) on a shared machine: scheduling gaps of
    // 100–200 ms happen there, and would trip the sampler's staleness bound (2 periods) or the
    // heartbeat deadline (3 × 100 ms) without any fault on the bus. The tests that inject a
    // fault measure against the deadline configured here.
    c.watchdog.stale_after_periods = 6;
    c.validate().expect("test configuration must be valid");
    c
}

fn args(iface: &str, nodes: [u8; 2]) -> OdriveArgs {
    OdriveArgs {
        iface: iface.to_string(),
        nodes: nodes.to_vec(),
        config: None,
        can_log: None,
        // The drives' watchdog is on: the host's keepalive must keep it fed, idle or not.
        watchdog_ms: 300,
        rtr_only: false,
    }
}

async fn start_robot(config: &BedsideSettings, log: Option<&Path>) -> Robot {
    let opened = bedside::backends::connect(config, log)
        .await
        .expect("the ODrive backend starts against the emulator");
    assert!(opened.sim.is_none(), "no simulator truth: the drives move");
    Robot::start(config, opened.devices)
        .await
        .expect("robot starts")
}

async fn run_missions(robot: &Robot, missions: Vec<Mission>) -> Vec<MissionState> {
    let mut events = robot.missions.subscribe();
    let mut states = Vec::new();
    for mission in missions {
        let id = robot.missions.submit(mission).await.expect("queued");
        let (record, _) =
            tokio::time::timeout(Duration::from_secs(60), run_to_end(&mut events, id))
                .await
                .expect("the mission ends within a minute");
        states.push(record.state);
    }
    states
}

/// Waits until the emulator's status satisfies `f`; returns when it did. On a timeout the panic
/// shows the emulator's state and the robot's fault, if any.
async fn wait_for(
    emulator: &Emulator,
    robot: &Robot,
    what: &str,
    limit: Duration,
    f: impl Fn(&EmulatorStatus) -> bool,
) -> Instant {
    let mut status = emulator.subscribe();
    let reached = tokio::time::timeout(limit, status.wait_for(|s| f(s))).await;
    if !matches!(reached, Ok(Ok(_))) {
        panic!(
            "not {what} within {limit:?}; robot fault: {:?}; emulator: {:?}",
            robot.watchdog.safety().fault(),
            emulator.status()
        );
    }
    Instant::now()
}

fn both_stopped(s: &EmulatorStatus) -> bool {
    s.axes.left.velocity_setpoint() == 0.0 && s.axes.right.velocity_setpoint() == 0.0
}

/// Both axes commanded to move and both wheels turning. (Not "at cruise": how fast the ramp
/// gets going depends on the controller and, in an emulated guest, on its scheduling.)
fn moving(s: &EmulatorStatus) -> bool {
    s.axes.left.velocity_setpoint() != 0.0
        && s.axes.right.velocity_setpoint() != 0.0
        && s.wheel_speeds_mm_s.left.abs() > 1.0
        && s.wheel_speeds_mm_s.right.abs() > 1.0
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fetch_and_home_missions_complete_over_can() {
    let Some(vcan) = bus() else { return };
    let config = can_config(vcan.name());
    let emulator = bedside::emulate::start(&config, &args(vcan.name(), [0, 1])).unwrap();
    let robot = start_robot(&config, None).await;
    let states = run_missions(
        &robot,
        vec![
            Mission::Fetch {
                item: "water".into(),
                from: "shelf".into(),
                to: Some("bedside".into()),
            },
            Mission::Home,
        ],
    )
    .await;
    assert_eq!(states, [MissionState::Done, MissionState::Done]);
    // Idle for longer than the drives' watchdog: the keepalive feeds it.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let status = emulator.status();
    for axis in [&status.axes.left, &status.axes.right] {
        assert_eq!(axis.state, AxisState::CLOSED_LOOP_CONTROL, "{axis:?}");
        assert!(axis.axis_error.is_none(), "{axis:?}");
    }
    // The emulator's physics put the robot back home (true pose, not odometry).
    let pose = status.true_pose;
    let error = ((pose.x_mm - 1500.0).powi(2) + (pose.y_mm - 700.0).powi(2)).sqrt();
    assert!(error < 40.0, "true home error {error:.1} mm: {pose:?}");
    assert!(pose.heading_rad.abs() < 0.05, "{pose:?}");
    assert!(robot.watchdog.safety().fault().is_none());
    assert!(robot.shutdown().await.motors_stopped);
    // The backend leaves the axes idle when the robot shuts down.
    let mut status = emulator.subscribe();
    let idle = |s: &EmulatorStatus| {
        s.axes.left.state == AxisState::IDLE && s.axes.right.state == AxisState::IDLE
    };
    let went_idle = tokio::time::timeout(Duration::from_secs(1), status.wait_for(idle)).await;
    assert!(matches!(went_idle, Ok(Ok(_))), "{:?}", emulator.status());
}

/// Drives towards a far goal, injects `injection` once both wheels move, and returns how long
/// the motors took to stop, the latched fault and the mission as the stop held it.
async fn inject_mid_drive(
    injection: Injection,
) -> Option<(Duration, Fault, MissionRecord, EmulatorStatus)> {
    let vcan = bus()?;
    let config = can_config(vcan.name());
    let emulator = bedside::emulate::start(&config, &args(vcan.name(), [0, 1])).unwrap();
    let robot = start_robot(&config, None).await;
    let mut events = robot.missions.subscribe();
    let id = robot
        .missions
        .submit(go_to(place(3200.0, 700.0, 0.0)))
        .await
        .unwrap();
    tokio::select! {
        _ = wait_for(&emulator, &robot, "moving", Duration::from_secs(10), moving) => {}
        (record, motion) = run_to_end(&mut events, id) => {
            panic!("the mission ended before the wheels moved: {record:?} {motion:?}")
        }
    }
    let injected = Instant::now();
    emulator.inject(injection).await;
    let stopped = wait_for(
        &emulator,
        &robot,
        "stopped",
        Duration::from_secs(2),
        both_stopped,
    )
    .await;
    let record = tokio::time::timeout(Duration::from_secs(5), run_until_held(&mut events, id))
        .await
        .expect("the mission is held");
    let fault = robot
        .watchdog
        .safety()
        .fault()
        .cloned()
        .expect("a latched fault");
    let status = emulator.status();
    robot.shutdown().await;
    drop(emulator);
    Some((stopped - injected, fault, record, status))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_loss_stops_both_motors_within_the_timeout_and_latches_the_fault() {
    let Some((took, fault, state, status)) =
        inject_mid_drive(Injection::StopHeartbeats { node: 0 }).await
    else {
        return;
    };
    // Within the heartbeat timeout (misses × 100 ms) of the injection, plus slack.
    let timeout = Duration::from_millis(100) * HEARTBEAT_MISSES;
    assert!(
        took <= timeout + SLACK,
        "stopped {took:?} after the heartbeats stopped ({timeout:?} allowed)"
    );
    let Fault::Backend(error) = fault else {
        panic!("{fault:?}")
    };
    assert_eq!(error.kind, ErrorKind::Timeout);
    assert_eq!(error.backend, "odrive-can");
    assert!(
        error
            .message
            .contains("heartbeat lost on node 0 (left wheel)"),
        "{error}"
    );
    assert!(held_reason(&state).contains("heartbeat lost"), "{state:?}");
    // Both axes got the Estop, not only the silent one.
    assert!(
        status.axes.left.estops >= 1 && status.axes.right.estops >= 1,
        "{status:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_axis_error_is_decoded_and_reported() {
    let Some((took, fault, state, status)) = inject_mid_drive(Injection::AxisError {
        node: 1,
        error: 0x40 | 0x100,
    })
    .await
    else {
        return;
    };
    // The next heartbeat (≤ 100 ms) carries the error.
    assert!(took <= Duration::from_millis(100) + SLACK, "{took:?}");
    let Fault::Backend(error) = fault else {
        panic!("{fault:?}")
    };
    assert_eq!(error.kind, ErrorKind::DeviceFault);
    assert!(
        error.message.contains(
            "node 1 (right wheel): axis error 0x00000140 (MOTOR_FAILED | ENCODER_FAILED)"
        ),
        "{error}"
    );
    assert!(held_reason(&state).contains("MOTOR_FAILED"), "{state:?}");
    assert!(
        status.axes.left.estops >= 1,
        "the healthy axis is stopped too: {status:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_gone_silent_stops_both_motors() {
    let Some((took, fault, state, _)) = inject_mid_drive(Injection::Silence { node: 1 }).await
    else {
        return;
    };
    // Issue 14 (14): the stop was "no counter sample for 151 ms" and came at the heartbeat
    // deadline. The overdue estimates name the silent node one read before the samples would
    // go stale (6 × 50 ms here, so 250 ms), long before the heartbeat deadline (500 ms).
    let estimates_due = Duration::from_millis(50 * 5);
    assert!(took <= estimates_due + SLACK, "{took:?}");
    let Fault::Backend(error) = &fault else {
        panic!("the cause, not a stale sample: {fault:?}")
    };
    assert!(
        error
            .message
            .contains("encoder estimates lost on node 1 (right wheel)"),
        "{error}"
    );
    held_reason(&state);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_that_never_answers_fails_start_up_naming_it() {
    let Some(vcan) = bus() else { return };
    let mut config = can_config(vcan.name());
    if let Some(o) = config.odrive.as_mut() {
        o.startup_timeout_ms = 500;
    }
    // The emulator answers as nodes 0 and 5; the robot expects 0 and 1.
    let emulator = bedside::emulate::start(&config, &args(vcan.name(), [0, 5])).unwrap();
    let error = bedside::backends::connect(&config, None)
        .await
        .err()
        .expect("start-up must fail")
        .to_string();
    assert!(
        error.contains("node 1 (right wheel) did not reach closed-loop control within 500 ms")
            && error.contains("no heartbeat"),
        "{error}"
    );
    // Issue 25, item 13: node 0, which did reach closed loop, was left there. Its IDLE went out
    // before the error; the emulator takes it in on its own time.
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let left = emulator.status().axes.left;
        if left.state == AxisState::IDLE {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "node 0 still in {:?} after the failed start-up",
            left.state
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn encoder_estimates_requested_by_rtr_drive_a_mission() {
    let Some(vcan) = bus() else { return };
    let mut config = can_config(vcan.name());
    if let Some(o) = config.odrive.as_mut() {
        o.encoder_estimates = EstimateSource::Request;
        // A drive answers in well under a millisecond; the emulated guest CPU needs slack.
        o.request_timeout_ms = 200;
    }
    let emulator_args = OdriveArgs {
        rtr_only: true,
        ..args(vcan.name(), [0, 1])
    };
    let emulator = bedside::emulate::start(&config, &emulator_args).unwrap();
    let robot = start_robot(&config, None).await;
    let states = run_missions(&robot, vec![go_to(place(2000.0, 700.0, 0.0))]).await;
    assert_eq!(states, [MissionState::Done]);
    let x = emulator.status().true_pose.x_mm;
    assert!((x - 2000.0).abs() < 20.0, "{x}");
    robot.shutdown().await;
}

/// One signal of the DBC: little-endian (`@1`) bit field, scaled, maybe an IEEE float.
#[derive(Debug)]
struct Signal {
    name: String,
    start: u32,
    len: u32,
    signed: bool,
    factor: f64,
    offset: f64,
    float: bool,
}

/// An independent reading of the DBC text: message id → signals. Only what this DBC uses.
fn parse_dbc(text: &str) -> HashMap<u32, Vec<Signal>> {
    let mut messages: HashMap<u32, Vec<Signal>> = HashMap::new();
    let mut current = None;
    let mut floats = Vec::new();
    for line in text.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["BO_", id, ..] => {
                let id: u32 = id.parse().unwrap();
                messages.entry(id).or_default();
                current = Some(id);
            }
            ["SG_", name, ":", layout, scale, ..] => {
                let (start, rest) = layout.split_once('|').unwrap();
                let (len, rest) = rest.split_once('@').unwrap();
                assert!(
                    rest.starts_with('1'),
                    "only little-endian signals here: {line}"
                );
                let (factor, offset) = scale
                    .trim_matches(|c| c == '(' || c == ')')
                    .split_once(',')
                    .unwrap();
                messages.get_mut(&current.unwrap()).unwrap().push(Signal {
                    name: name.to_string(),
                    start: start.parse().unwrap(),
                    len: len.parse().unwrap(),
                    signed: rest.ends_with('-'),
                    factor: factor.parse().unwrap(),
                    offset: offset.parse().unwrap(),
                    float: false,
                });
            }
            ["SIG_VALTYPE_", id, name, ":", "1;"] => {
                floats.push((id.parse::<u32>().unwrap(), name.to_string()))
            }
            _ => {}
        }
    }
    for (id, name) in floats {
        for s in messages.get_mut(&id).unwrap() {
            if s.name == name {
                s.float = true;
            }
        }
    }
    messages
}

fn dbc_decode(signals: &[Signal], data: &[u8]) -> HashMap<String, f64> {
    let mut bytes = [0u8; 8];
    bytes[..data.len()].copy_from_slice(data);
    let word = u64::from_le_bytes(bytes);
    signals
        .iter()
        .map(|s| {
            let raw = (word >> s.start) & (u64::MAX >> (64 - s.len));
            let value = if s.float {
                f64::from(f32::from_bits(raw as u32))
            } else if s.signed && raw >> (s.len - 1) & 1 == 1 {
                (raw as i64 - (1_i64 << s.len)) as f64
            } else {
                raw as f64
            };
            (s.name.clone(), value * s.factor + s.offset)
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_on_the_bus_decode_with_the_vendor_dbc_to_the_intended_values() {
    let Some(vcan) = bus() else { return };
    let config = can_config(vcan.name());
    let log_dir = tempfile::tempdir().unwrap();
    let log = log_dir.path().join("bus.log");
    let _emulator = bedside::emulate::start(&config, &args(vcan.name(), [0, 1])).unwrap();
    let robot = start_robot(&config, Some(&log)).await;
    // Straight ahead 500 mm: both wheels forward, the right motor (mirrored) backwards.
    let states = run_missions(&robot, vec![go_to(place(2000.0, 700.0, 0.0))]).await;
    assert_eq!(states, [MissionState::Done]);
    robot.shutdown().await;
    tokio::time::sleep(Duration::from_millis(100)).await;

    let dbc = parse_dbc(DBC);
    let text = std::fs::read_to_string(&log).unwrap();
    let mut checked = 0;
    let mut requested_closed_loop = [false; 2];
    let mut velocity_mode = [false; 2];
    let mut closed_loop_heartbeat = [false; 2];
    let mut max_vel = [0.0_f64; 2];
    for line in text.lines() {
        let parsed = parse_line(line).unwrap_or_else(|| panic!("not candump format: {line:?}"));
        assert_eq!(parsed.iface, vcan.name());
        let frame = parsed.frame;
        if frame.remote || frame.extended {
            continue;
        }
        let (node, message) = frame.decode().expect("every frame is one bedside speaks");
        let n = usize::from(node);
        let Some(signals) = dbc.get(&(frame.id & 0x1F)) else {
            // This (older) DBC lacks the two payload-less commands; nothing to decode in them.
            assert!(
                matches!(message, Message::Estop | Message::ClearErrors),
                "command of {line} not in the DBC"
            );
            continue;
        };
        let v = dbc_decode(signals, frame.payload());
        let close = |name: &str, value: f64| {
            assert!(
                (v[name] - value).abs() < 1e-6,
                "{line}: DBC {name} = {}, codec {value}",
                v[name]
            );
        };
        match message {
            Message::SetInputVel {
                vel_turns_s,
                torque_ff,
            } => {
                close("Input_Vel", f64::from(vel_turns_s));
                close("Input_Torque_FF", f64::from(torque_ff));
                if v["Input_Vel"].abs() > max_vel[n].abs() {
                    max_vel[n] = v["Input_Vel"];
                }
            }
            Message::SetAxisState(state) => {
                close("Axis_Requested_State", f64::from(state.0));
                requested_closed_loop[n] |= v["Axis_Requested_State"] == 8.0;
            }
            Message::SetControllerModes {
                control_mode,
                input_mode,
            } => {
                close("Control_Mode", f64::from(control_mode));
                close("Input_Mode", f64::from(input_mode));
                velocity_mode[n] |= v["Control_Mode"] == 2.0 && v["Input_Mode"] == 1.0;
            }
            Message::EncoderEstimates {
                pos_turns,
                vel_turns_s,
            } => {
                close("Pos_Estimate", f64::from(pos_turns));
                close("Vel_Estimate", f64::from(vel_turns_s));
            }
            Message::Heartbeat(h) => {
                close("Axis_Error", f64::from(h.axis_error.0));
                // The DBC's Axis_State is 32 bits at byte 4 (an older layout); with no flag
                // bits set it reads as the 0.5.x state byte.
                close("Axis_State", f64::from(h.state.0));
                closed_loop_heartbeat[n] |= v["Axis_State"] == 8.0;
            }
            Message::Estop | Message::ClearErrors => {}
            other => panic!("unexpected {other:?} in {line}"),
        }
        checked += 1;
    }
    assert!(checked > 200, "only {checked} frames checked");
    assert_eq!(requested_closed_loop, [true, true]);
    assert_eq!(velocity_mode, [true, true]);
    assert_eq!(closed_loop_heartbeat, [true, true]);
    // Forward on both wheels is a positive left and a negative (mirrored) right setpoint, never
    // above the cruise speed: 300 mm/s on a 114 mm wheel, direct drive, is 0.8377 turns/s. (How
    // close to cruise a 500 mm leg gets depends on the controller's ramp, not on the CAN layer.)
    let cruise = 300.0 / (std::f64::consts::PI * 114.0);
    assert!(
        max_vel[0] > 0.05 && max_vel[0] < cruise + 1e-3,
        "left {}",
        max_vel[0]
    );
    assert!(
        max_vel[1] < -0.05 && max_vel[1] > -cruise - 1e-3,
        "right {}",
        max_vel[1]
    );
}

/// Issue 14 (15, 17, 18), end to end through the binary: `bedside run` on the ODrive profile
/// against the emulator, an axis error injected once the axes are up. The run exits 3 (a
/// fault, not 1 or 2); its table lists both startup missions, the home mission as never
/// started; and — what the book promised, where only `Estop` had been seen — the last state
/// frame to each axis is `Set_Axis_Requested_State(IDLE)`, sent before the process exited.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_ended_by_an_axis_error_exits_3_and_leaves_both_axes_idle() {
    let Some(vcan) = bus() else { return };
    let profile = concat!(env!("CARGO_MANIFEST_DIR"), "/config/odrive-can.toml");
    let mut config = BedsideSettings::load(&[profile.into()]).expect("the profile loads");
    if let Some(o) = config.odrive.as_mut() {
        o.interface = vcan.name().to_string();
    }
    let emulator = bedside::emulate::start(&config, &args(vcan.name(), [0, 1])).unwrap();
    let log = tempfile::NamedTempFile::new().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["run", "--config", profile, "--can-log"])
        .arg(log.path())
        .env("BEDSIDE__ODRIVE__INTERFACE", vcan.name())
        // The emulated guest's scheduling (see `can_config`): debug builds of the binary and
        // the emulator there were seen stalling 265 and 510 ms, so more room than the
        // in-process tests need.
        .env("BEDSIDE__WATCHDOG__STALE_AFTER_PERIODS", "10")
        .env("BEDSIDE__ODRIVE__HEARTBEAT_MISSES", "10")
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("bedside starts");
    // Once the run has started its first mission: the fault comes while it runs, not during
    // start-up. (A debug build of the binary on the guest's emulated CPU is too slow to drive
    // for long — its first cycles were seen 440 ms late — and may stop on stale samples of its
    // own first; the test holds for any fault.)
    let stdout = child.stdout.take().expect("piped stdout");
    let (started_tx, started_rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead as _;
        let mut seen = String::new();
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if line.starts_with("mission #1 step 1") {
                let _ = started_tx.send(());
            }
            seen.push_str(&line);
            seen.push('\n');
        }
        seen
    });
    let started = tokio::task::spawn_blocking(move || {
        started_rx.recv_timeout(Duration::from_secs(60)).is_ok()
    })
    .await
    .unwrap();
    if started {
        emulator
            .inject(Injection::AxisError {
                node: 1,
                error: 0x40,
            })
            .await;
    } else {
        let _ = child.kill();
    }
    let out = tokio::task::spawn_blocking(move || child.wait_with_output())
        .await
        .unwrap()
        .expect("bedside exits");
    let all = format!(
        "{}{}",
        reader.join().expect("the reader ends with the process"),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(started, "the run never started a mission: {all}");
    assert_eq!(out.status.code(), Some(3), "{all}");
    assert!(all.contains("home fix unavailable"), "{all}");
    // The injected axis error, or — should the emulated guest stall the binary past a
    // deadline first — the fault that saw the stall.
    assert!(all.contains("stopped on a fault: "), "{all}");
    assert!(all.contains("#2   home"), "{all}");
    assert!(
        all.contains("not started: still queued when the run ended"),
        "{all}"
    );
    let text = std::fs::read_to_string(log.path()).unwrap();
    for node in [0, 1] {
        let to_node: Vec<Message> = text
            .lines()
            .filter_map(parse_line)
            .filter_map(|l| l.frame.decode().ok())
            .filter(|(n, m)| *n == node && matches!(m, Message::Estop | Message::SetAxisState(_)))
            .map(|(_, m)| m)
            .collect();
        assert_eq!(
            to_node.last(),
            Some(&Message::SetAxisState(AxisState::IDLE)),
            "node {node}: {to_node:?}"
        );
    }
}
