//! The command line as a user meets it: the default run completes, and bad configuration exits
//! with code 2 naming the key, the value and what is allowed, before anything moves.

mod common;

use common::cli::*;

#[test]
fn run_fast_completes_the_default_missions_and_prints_the_table() {
    let out = bedside_with_env(&["run", "--fast"], &[]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(
        all.contains("mission #1 fetch water from shelf to bedside: done"),
        "{all}"
    );
    assert!(all.contains("mission #2 home: done"), "{all}");
    assert!(all.contains("odometry error"), "{all}");
    assert!(all.contains("motors stopped"), "{all}");
}

#[test]
fn bad_values_exit_2_naming_key_value_and_what_is_allowed() {
    let cases = [
        (
            "[platform]\nwheel_base_mm = -600.0\n",
            "platform.wheel_base_mm",
            "-600",
            "from 10 to 10000 millimetres",
        ),
        (
            "[sampler]\nperiod_ms = 0\n",
            "sampler.period_ms",
            "0",
            "from 1 to 1000",
        ),
        (
            "[sampler]\nloop = \"dedicated-thread\"\npriority = 120\n",
            "sampler.priority",
            "120",
            "SCHED_FIFO priority from 1 to 99",
        ),
        (
            "[sampler]\ncpu = 3\n",
            "sampler.cpu",
            "3",
            "applies only with sampler.loop = \"dedicated-thread\"",
        ),
        (
            "[sampler]\nloop = \"dedicated-thread\"\nperiod_ms = 1\nwake_ahead_us = 1000\n",
            "sampler.wake_ahead_us",
            "1000",
            "fewer microseconds than the period (1000 µs)",
        ),
        (
            "[watchdog]\noverrun_limit_periods = 1\n",
            "watchdog.overrun_limit_periods",
            "1",
            "2 or more periods",
        ),
        (
            "[places]\nfridge = { x_mm = 9000.0, y_mm = 100.0, heading_deg = 0.0 }\n",
            "places.fridge",
            "9000",
            "inside the 5000 × 4000 mm room",
        ),
    ];
    for (toml, key, value, allowed) in cases {
        let file = profile(toml);
        let path = file.path().to_str().unwrap();
        for args in [
            vec!["config", "check", path],
            vec!["run", "--fast", "--config", path],
        ] {
            let out = bedside_with_env(&args, &[]);
            let all = text(&out);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {all}");
            assert!(
                all.contains(key) && all.contains(value) && all.contains(allowed),
                "{all}"
            );
            assert!(!all.contains("segment"), "nothing may move: {all}");
        }
    }
}

#[test]
fn an_unknown_controller_mode_is_named_with_the_allowed_ones() {
    let file = profile("[controller]\nmode = \"fuzzy\"\n");
    let out = bedside_with_env(&["config", "check", file.path().to_str().unwrap()], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(
        all.contains("fuzzy") && all.contains("cross-coupled-pi") && all.contains("independent"),
        "{all}"
    );
}

#[test]
fn an_unknown_sampler_loop_is_named_with_the_allowed_ones() {
    let file = profile("[sampler]\nloop = \"threads\"\n");
    let out = bedside_with_env(&["config", "check", file.path().to_str().unwrap()], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(
        all.contains("threads") && all.contains("tokio") && all.contains("dedicated-thread"),
        "{all}"
    );
}

#[test]
fn run_fast_runs_a_dedicated_thread_profile_on_the_tokio_loop_and_says_so() {
    let out = bedside_with_env(
        &["run", "--fast"],
        &[("BEDSIDE__SAMPLER__LOOP", "dedicated-thread")],
    );
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("replaced by \"tokio\""), "{all}");
    assert!(all.contains("timing: tokio loop"), "{all}");
}

#[test]
fn a_complete_profile_must_not_miss_a_section() {
    let file = profile("inherit_defaults = false\n[sampler]\nperiod_ms = 50\n");
    let out = bedside_with_env(&["config", "check", file.path().to_str().unwrap()], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    // Every missing section, not only the first.
    assert!(
        all.contains("missing section(s) [backend], [controller]") && all.contains("[platform]"),
        "{all}"
    );
    assert!(!all.contains("[sampler]"), "{all}");
}

#[test]
fn environment_overrides_the_files() {
    let out = bedside_with_env(
        &["config", "check", "config/default.toml"],
        &[("BEDSIDE__CONTROLLER__MODE", "independent")],
    );
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("mode = \"independent\""), "{all}");
    let out = bedside_with_env(
        &["config", "check", "config/default.toml"],
        &[("BEDSIDE__SAMPLER__PERIOD_MS", "0")],
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
}

#[test]
fn unknown_keys_are_refused_so_typos_do_not_pass_silently() {
    let file = profile("[controller]\nkp_gain = 0.5\n");
    let out = bedside_with_env(&["config", "check", file.path().to_str().unwrap()], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(all.contains("kp_gain"), "{all}");
}

#[test]
fn a_non_loopback_api_without_a_token_is_refused_before_anything_starts() {
    let out = bedside_with_env(
        &["run", "--serve"],
        &[("BEDSIDE__API__LISTEN", "0.0.0.0:7477")],
    );
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(
        all.contains("api.listen") && all.contains("0.0.0.0") && all.contains("api.token"),
        "{all}"
    );
    assert!(
        !all.contains("segment") && !all.contains("listening"),
        "{all}"
    );
    // With a token the same address is a valid configuration.
    let out = bedside_with_env(
        &["config", "check", "config/default.toml"],
        &[
            ("BEDSIDE__API__LISTEN", "0.0.0.0:7477"),
            ("BEDSIDE__API__TOKEN", "s3cret"),
        ],
    );
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(!all.contains("s3cret"), "the token is not printed: {all}");
}

#[test]
fn client_commands_say_when_no_runtime_answers() {
    // Port 1 on loopback: nothing listens there.
    let out = bedside_with_env(&["status", "--api", "127.0.0.1:1"], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(1), "{all}");
    assert!(
        all.contains("cannot reach the runtime at http://127.0.0.1:1"),
        "{all}"
    );
}

/// Issue 14 (15, 17): a run that ends on a fault exits 3, not 1 or 0; its table lists every
/// mission with its final state — the failed one and the home mission that never started (it
/// printed the header and no rows) — and the fault is named.
#[test]
fn a_run_that_ends_on_a_fault_exits_3_and_lists_every_mission() {
    let file = profile(
        "[[sim.faults]]\nafter_ms = 5000\nfor_ms = 1000\nfault = { kind = \"bumper-press\", mask = 1 }\n",
    );
    let out = bedside(&["run", "--fast", "--config", file.path().to_str().unwrap()]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(3), "{all}");
    let table = &all[all.find("commanded x y θ").expect("the table")..];
    assert!(table.contains("#1   fetch water"), "{table}");
    assert!(
        table.contains("held at step 1 by a stop (protective stop: bumper closed"),
        "{table}"
    );
    assert!(table.contains("#2   home"), "{table}");
    assert!(
        table.contains("not started: still queued when the run ended"),
        "{table}"
    );
    assert!(
        table.contains("stopped: protective stop (bumper closed"),
        "{table}"
    );
    assert!(
        !all.contains("StoppedOnFault") && !all.contains("{ "),
        "Debug form: {all}"
    );
}

/// Issue 25 item 12: a box touching the robot at home latches a protective stop before the first
/// mission starts. The run must end with exit 3 naming it — on the paused clock (`--fast`, which
/// once busy-spun) and in real time (which once hung until a signal).
#[test]
fn a_stop_before_the_first_mission_ends_the_run_with_exit_3() {
    // Home is (700, 700) facing the x = 0 wall; the body's radius is 380 mm.
    let file = profile(
        "[[sim.boxes]]\nname = \"box\"\nx_min_mm = 1000.0\ny_min_mm = 300.0\nx_max_mm = 1200.0\ny_max_mm = 1100.0\n",
    );
    let path = file.path().to_str().unwrap();
    for args in [
        &["run", "--fast", "--config", path][..],
        &["run", "--config", path][..],
    ] {
        let started = std::time::Instant::now();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_bedside"))
            .args(args)
            .env_remove("RUST_LOG")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("bedside runs");
        let pid = out.id();
        // A run that hangs is killed after a minute, and the test fails on its exit code.
        let watchdog = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs(60));
            let _ = std::process::Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        });
        let out = out.wait_with_output().expect("bedside ends");
        drop(watchdog);
        let all = text(&out);
        assert_eq!(
            out.status.code(),
            Some(3),
            "{args:?} after {:?}: {all}",
            started.elapsed()
        );
        assert!(
            all.contains("stopped: protective stop (bumper closed"),
            "{all}"
        );
        assert!(
            all.contains("not started: still queued when the run ended"),
            "{all}"
        );
    }
}

/// `bedside --help` carries the exit codes' table, every code of it.
#[test]
fn help_lists_every_exit_code() {
    let out = bedside(&["--help"]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    for code in ["  0 ", "  1 ", "  2 ", "  3 ", "  69 ", "  130 "] {
        assert!(all.contains(code), "{code:?} not in: {all}");
    }
}

/// Issue 14 (16): `config check` of the ODrive profile says that its home fix is unavailable
/// and why; the simulator's default profile has a fix and says nothing.
#[test]
fn config_check_says_when_the_home_fix_is_unavailable() {
    let out = bedside(&["config", "check", "config/odrive-can.toml"]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(
        all.contains("note: home fix unavailable: the range finders are the simulator's"),
        "{all}"
    );
    let out = bedside(&["config", "check", "config/default.toml"]);
    assert!(
        !text(&out).contains("home fix unavailable"),
        "{}",
        text(&out)
    );
}
