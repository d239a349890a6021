//! The embedded Linux board profiles as a user meets them on a machine without the hardware:
//! `config/raspberry-pi.toml` and `config/beaglebone.toml` are valid, bad `[linux]` values exit 2
//! naming key, value and what is allowed, `--fast` is refused, missing devices are a clear error
//! rather than a hang, and `bedside outputs-off` (the systemd unit's ExecStopPost) zeroes PWM
//! outputs found under the configured sysfs root.

mod common;

use common::cli::*;
use std::time::{Duration, Instant};

const PI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/raspberry-pi.toml");
const BEAGLEBONE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/beaglebone.toml");

#[test]
fn the_board_profiles_are_valid() {
    for (profile, expect) in [
        (PI, "spi = \"/dev/spidev0.1\""),
        (BEAGLEBONE, "source = \"sysfs\""),
    ] {
        let out = bedside(&["config", "check", profile]);
        let all = text(&out);
        assert!(out.status.success(), "{profile}: {all}");
        assert!(all.contains(expect), "{expect} not in: {all}");
    }
}

#[test]
fn bad_linux_values_exit_2_naming_each() {
    let base = std::fs::read_to_string(PI).unwrap();
    let bad = base
        .replace("\"/dev/spidev0.1\"", "\"/dev/spidev0.0\"")
        .replace("period_ns = 50000 ", "period_ns = 5 ")
        .replace("lines = [5, 6, 16, 26]", "lines = [5, 6, 16, 23]")
        .replace("debounce_ms = 20 ", "debounce_ms = 900 ");
    assert_refused_naming(
        &bad,
        &[
            "`linux.counters.ls7366r.right.spi` = \"/dev/spidev0.0\"",
            "`linux.motors.pwm.period_ns` = 5",
            "`linux.bumpers.debounce_ms` = 900",
            "`linux.motors.left.direction_line` = 23",
        ],
    );
}

#[test]
fn a_linux_role_without_its_section_is_refused() {
    for (toml, expected) in [
        ("[backend]\nbumpers = \"linux\"\n", "a [linux] section"),
        (
            "[backend]\nmotors = \"linux\"\n[linux]\nsysfs_root = \"/sys\"\n",
            "a [linux.motors] section",
        ),
    ] {
        let file = profile(toml);
        let out = bedside(&["config", "check", file.path().to_str().unwrap()]);
        let all = text(&out);
        assert_eq!(out.status.code(), Some(2), "{all}");
        assert!(all.contains(expected), "{expected:?} not in: {all}");
    }
}

#[test]
fn fast_is_refused_on_the_board() {
    let out = bedside(&["run", "--fast", "--config", PI]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).contains("uses no simulator"), "{}", text(&out));
    // With the simulator's bumpers kept, the hardware counters and motors still refuse it.
    let out = bedside_with_env(
        &["run", "--fast", "--config", PI],
        &[("BEDSIDE__BACKEND__BUMPERS", "sim")],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("a hardware backend needs real time"),
        "{}",
        text(&out)
    );
}

#[test]
fn missing_devices_are_a_clear_error_not_a_hang() {
    // No LS7366R here: /dev/spidev7.0 does not exist on a build machine.
    let started = Instant::now();
    let out = bedside_with_env(
        &["run", "--config", PI],
        &[(
            "BEDSIDE__LINUX__COUNTERS__LS7366R__LEFT__SPI",
            "/dev/spidev7.0",
        )],
    );
    let all = text(&out);
    // Hardware unavailable (69), not a configuration error (2): the node may appear later.
    assert_eq!(out.status.code(), Some(69), "{all}");
    assert!(all.contains("/dev/spidev7.0 does not exist"), "{all}");
    assert!(
        all.contains("wheel counters (linux): NotConnected"),
        "{all}"
    );
    assert!(started.elapsed() < Duration::from_secs(10));
}

#[test]
fn outputs_off_zeroes_and_disables_the_pwm_channels() {
    let root = tempfile::tempdir().unwrap();
    for ch in ["pwm0", "pwm1"] {
        let dir = root.path().join("class/pwm/pwmchip0").join(ch);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("duty_cycle"), "40000\n").unwrap();
        std::fs::write(dir.join("enable"), "1\n").unwrap();
    }
    let out = bedside_with_env(
        &["outputs-off", "--config", PI],
        &[("BEDSIDE__LINUX__SYSFS_ROOT", root.path().to_str().unwrap())],
    );
    assert!(out.status.success(), "{}", text(&out));
    for ch in ["pwm0", "pwm1"] {
        let dir = root.path().join("class/pwm/pwmchip0").join(ch);
        assert_eq!(
            std::fs::read_to_string(dir.join("duty_cycle")).unwrap(),
            "0"
        );
        assert_eq!(std::fs::read_to_string(dir.join("enable")).unwrap(), "0");
    }
    // A channel that cannot be written is reported, and the command fails.
    let stuck = root.path().join("class/pwm/pwmchip0/pwm1/enable");
    std::fs::remove_file(&stuck).unwrap();
    std::fs::create_dir(&stuck).unwrap();
    let out = bedside_with_env(
        &["outputs-off", "--config", PI],
        &[("BEDSIDE__LINUX__SYSFS_ROOT", root.path().to_str().unwrap())],
    );
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        text(&out).contains("pwm1/enable is a directory"),
        "{}",
        text(&out)
    );
}

#[test]
fn outputs_off_on_the_simulator_does_nothing_and_succeeds() {
    let out = bedside(&["outputs-off"]);
    assert!(out.status.success(), "{}", text(&out));
}
