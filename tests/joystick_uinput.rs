//! A real input device: a virtual gamepad made through `/dev/uinput` and read back through the
//! same evdev path as a real one (`bedside-input`), driving the simulated robot in real time.
//!
//! This kernel's sandbox has no uinput, so here the test prints why and returns; `.ci/can-tests`
//! runs it in its qemu guest (Debian's kernel builds uinput and evdev as modules) with
//! `BEDSIDE_REQUIRE_UINPUT=1`, where a missing device is a failure.

mod common;

use bedside::Robot;
use bedside_input::EvdevJoystick;
use bedside_runtime::hal::{Joystick, JoystickEvent};
use bedside_runtime::mode::Mode;
use evdev::uinput::VirtualDevice;
use evdev::{
    AbsInfo, AbsoluteAxisCode, AttributeSet, EventType, InputEvent, KeyCode, UinputAbsSetup,
};
use std::path::PathBuf;
use std::time::Duration;

const BTN_TR: u16 = 311;

/// Makes the virtual pad, or says why it cannot.
fn virtual_pad() -> Result<(VirtualDevice, PathBuf), String> {
    let mut keys = AttributeSet::<KeyCode>::new();
    for code in [BTN_TR, 304, 305, 307] {
        keys.insert(KeyCode::new(code));
    }
    let axis = |code| UinputAbsSetup::new(code, AbsInfo::new(0, -32768, 32767, 16, 128, 1));
    let mut pad = VirtualDevice::builder()
        .and_then(|b| b.name("bedside test pad").with_keys(&keys))
        .and_then(|b| b.with_absolute_axis(&axis(AbsoluteAxisCode::ABS_X)))
        .and_then(|b| b.with_absolute_axis(&axis(AbsoluteAxisCode::ABS_Y)))
        .and_then(|b| b.build())
        .map_err(|e| format!("cannot create a uinput device: {e}"))?;
    // udev is absent in the guest: wait for devtmpfs to show the node.
    for _ in 0..50 {
        let nodes = pad
            .enumerate_dev_nodes_blocking()
            .map_err(|e| e.to_string())?;
        if let Some(path) = nodes
            .flatten()
            .find(|p| p.to_string_lossy().contains("event"))
            && path.exists()
        {
            return Ok((pad, path));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Err("the virtual pad's /dev/input node never appeared".into())
}

fn required() -> bool {
    std::env::var("BEDSIDE_REQUIRE_UINPUT").is_ok_and(|v| v == "1")
}

fn press(code: u16, pressed: bool) -> InputEvent {
    InputEvent::new(EventType::KEY.0, code, i32::from(pressed))
}

fn stick_y(value: i32) -> InputEvent {
    InputEvent::new(EventType::ABSOLUTE.0, AbsoluteAxisCode::ABS_Y.0, value)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_uinput_gamepad_drives_the_robot_and_unplugging_it_stops_it() {
    let (mut pad, path) = match virtual_pad() {
        Ok(pad) => pad,
        Err(why) if !required() => {
            println!("skipped: {why} (set BEDSIDE_REQUIRE_UINPUT=1 to make this a failure)");
            return;
        }
        Err(why) => panic!("{why}"),
    };
    println!("virtual pad at {}", path.display());
    // First the device path alone: what the pad sends arrives normalised, button by button.
    let mut reader =
        EvdevJoystick::open(Some(&path), [1, 0], BTN_TR).expect("the pad opens through evdev");
    pad.emit(&[press(307, true)]).unwrap();
    pad.emit(&[stick_y(-32768)]).unwrap();
    for expected in [
        JoystickEvent::Button {
            button: 307,
            pressed: true,
        },
        JoystickEvent::Axis {
            axis: 1,
            value: -1.0,
        },
    ] {
        let event = tokio::time::timeout(Duration::from_secs(10), reader.next_event())
            .await
            .expect("the pad's event arrives")
            .expect("the read succeeds");
        assert_eq!(event, expected);
    }
    drop(reader);
    pad.emit(&[press(307, false), stick_y(0)]).unwrap();

    let mut config = common::config();
    // The guest this runs in emulates its CPU (qemu TCG) on a shared machine: scheduling gaps of
    // 100–200 ms happen there and would trip the staleness bound (2 periods) with nothing wrong
    // (as in tests/odrive_can.rs). This test is about the input device, not the watchdog.
    config.watchdog.stale_after_periods = 6;
    let mut opened = bedside::open(&config).expect("sim backend opens");
    let joystick =
        EvdevJoystick::open(Some(&path), [1, 0], BTN_TR).expect("the pad opens through evdev");
    opened.devices.joystick = Some(Box::new(joystick));
    let sim = opened.sim.expect("the simulator");
    let robot = Robot::start(&config, opened.devices)
        .await
        .expect("robot starts");

    // Hold the dead-man, pull the stick back: reverse, away from the wall at home.
    pad.emit(&[press(BTN_TR, true)]).unwrap();
    pad.emit(&[stick_y(32767)]).unwrap();
    wait(&robot, |m| matches!(m, Mode::Manual { .. })).await;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while sim.wheel_speeds_mm_s().left > -100.0 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the robot never reversed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    println!("reversing at {:?} mm/s", sim.wheel_speeds_mm_s());
    // Unplug it mid-drive: the device disappearing releases the dead-man.
    drop(pad);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while !(sim.command().left.is_stop() && sim.command().right.is_stop()) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "still driving after the pad went away"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Stopped by the pad going away, not by a fault.
    assert_eq!(
        robot.watchdog.safety(),
        bedside_runtime::actors::Safety::Clear
    );
    assert!(
        matches!(robot.authority.mode(), Mode::Manual { .. }),
        "{:?}",
        robot.authority.mode()
    );
    robot.shutdown().await;
}

async fn wait(robot: &Robot, wanted: impl Fn(&Mode) -> bool) {
    let mut views = robot.authority.subscribe();
    let waited = tokio::time::timeout(
        Duration::from_secs(20),
        views.wait_for(|v| wanted(&v.control)),
    )
    .await;
    assert!(
        matches!(waited, Ok(Ok(_))),
        "the mode did not change: it is {:?}, safety {:?}",
        robot.authority.mode(),
        robot.watchdog.safety()
    );
}
