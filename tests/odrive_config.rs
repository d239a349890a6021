//! The ODrive CAN profile as a user meets it without a bus: `config/odrive-can.toml` is valid,
//! bad `[odrive]` values and impossible backend combinations exit 2 naming key, value and what is
//! allowed, `--fast` is refused, and a missing interface is a clear error, not a hang.

mod common;

use common::cli::*;
use std::process::Command;
use std::time::{Duration, Instant};

const PROFILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/odrive-can.toml");

#[test]
fn the_odrive_profile_is_valid() {
    let out = bedside(&["config", "check", PROFILE]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(
        all.contains("[odrive.right]") && all.contains("direction = -1"),
        "{all}"
    );
}

#[test]
fn bad_odrive_values_exit_2_naming_each() {
    let base = std::fs::read_to_string(PROFILE).unwrap();
    let bad = base
        .replace("node_id = 1", "node_id = 64")
        .replace("keepalive_ms = 50 ", "keepalive_ms = 500 ")
        .replace("direction = 1 ", "direction = 2 ");
    assert_refused_naming(
        &bad,
        &[
            "`odrive.right.node_id` = 64",
            "`odrive.keepalive_ms` = 500",
            "`odrive.left.direction` = 2",
        ],
    );
}

#[test]
fn impossible_backend_combinations_are_refused() {
    let cases = [
        (
            "[backend]\ncounters = \"odrive-can\"\nmotors = \"odrive-can\"\n",
            "an [odrive] section",
        ),
        (
            "[backend]\ncounters = \"sim\"\nmotors = \"odrive-can\"\n[odrive]\ninterface = \"can0\"\ngear_ratio = 1.0\nheartbeat_period_ms = 100\nheartbeat_misses = 3\nkeepalive_ms = 50\nstartup_timeout_ms = 3000\nencoder_estimates = \"cyclic\"\nrequest_timeout_ms = 20\nleft = { node_id = 0, direction = 1 }\nright = { node_id = 1, direction = -1 }\n",
            "the same backend as backend.motors",
        ),
    ];
    for (toml, expected) in cases {
        let file = profile(toml);
        let out = bedside(&["config", "check", file.path().to_str().unwrap()]);
        let all = text(&out);
        assert_eq!(out.status.code(), Some(2), "{all}");
        assert!(all.contains(expected), "{expected:?} not in: {all}");
    }
}

#[test]
fn fast_is_refused_with_the_can_backend() {
    let out = bedside(&["run", "--fast", "--config", PROFILE]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).contains("needs real time"), "{}", text(&out));
}

/// A missing CAN interface is hardware unavailable (69), not a configuration error (2, which it
/// was before issue 14): a script or systemd may retry it.
#[test]
fn a_missing_interface_is_a_clear_error_not_a_hang() {
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["run", "--config", PROFILE])
        .env("BEDSIDE__ODRIVE__INTERFACE", "nocan7")
        .env_remove("RUST_LOG")
        .output()
        .expect("bedside runs");
    let all = text(&out);
    assert_eq!(out.status.code(), Some(69), "{all}");
    assert!(all.contains("cannot open CAN interface `nocan7`"), "{all}");
    assert!(started.elapsed() < Duration::from_secs(10));
}

#[test]
fn the_emulator_refuses_bad_node_lists() {
    let out = bedside(&["emulate", "odrive", "--iface", "vcan0", "--nodes", "1,1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("two different node ids"),
        "{}",
        text(&out)
    );
}

/// The emulator exits by kind too: a missing interface is hardware unavailable (69).
#[test]
fn the_emulator_on_a_missing_interface_exits_69() {
    let out = bedside(&["emulate", "odrive", "--iface", "nocan7"]);
    assert_eq!(out.status.code(), Some(69), "{}", text(&out));
    assert!(
        text(&out).contains("cannot open CAN interface `nocan7`"),
        "{}",
        text(&out)
    );
}
