//! The Monte Carlo accuracy bench as a whole: the shape of its report, that its seeds matter
//! once the simulator has a random source, and its command line's configuration handling.
//! Short courses and few runs keep it fast in a debug build; the targets are checked at the
//! paper's lengths in tests/accuracy.rs.

mod common;

use bedside::BedsideSettings;
use bedside::bench::accuracy::{self, Experiment, Lengths, Options, Report, Setup};
use bedside::bench::hermetic_defaults;
use bedside_runtime::controller::ControllerMode;
use common::cli::*;
use std::path::PathBuf;

fn small(runs: u32, seed: Option<u64>) -> Options {
    Options {
        runs,
        seed,
        workers: 2,
        lengths: Lengths {
            long_line_mm: 2000.0,
            short_line_mm: 1000.0,
            eight_side_mm: 800.0,
        },
    }
}

/// The defaults with `profiles` layered, environment ignored.
fn layered(profiles: &[&str]) -> BedsideSettings {
    let files: Vec<PathBuf> = profiles
        .iter()
        .map(|p| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p))
        .collect();
    let env =
        config::Environment::with_prefix("BEDSIDE").source(Some(std::collections::HashMap::new()));
    BedsideSettings::load_with_env(&files, env).expect("the profiles are valid")
}

fn run(base: &BedsideSettings, options: Options) -> Report {
    accuracy::run(base, options, &|_| {}).expect("the bench runs")
}

#[test]
fn every_metric_of_every_experiment_and_setup_has_its_statistics_for_every_mode() {
    let report = run(&hermetic_defaults().unwrap(), small(2, None));
    let lengths = small(2, None).lengths;
    for experiment in Experiment::ALL {
        for setup in Setup::ALL {
            let rows: Vec<_> = report
                .rows
                .iter()
                .filter(|r| r.experiment == experiment.name(&lengths) && r.setup == setup)
                .collect();
            let names: Vec<&str> = rows.iter().map(|r| r.metric).collect();
            let expected: Vec<&str> = experiment.metrics().iter().map(|m| m.name).collect();
            assert_eq!(names, expected, "{experiment:?} {setup}");
            for row in rows {
                for mode in ControllerMode::ALL {
                    let s = row.summary(mode);
                    assert_eq!(s.n, 2, "{row:?}");
                    for v in [s.mean, s.sd, s.p95] {
                        assert!(v.is_finite() && v >= 0.0, "{mode} {row:?}");
                    }
                    assert!(s.p5 <= s.median && s.median <= s.p95, "{row:?}");
                }
            }
        }
    }
    // Every target of the metric list appears once, on the setup it names.
    let targets = report.rows.iter().filter(|r| r.target.is_some()).count();
    let defined: usize = Experiment::ALL
        .iter()
        .map(|e| e.metrics().iter().filter(|m| m.target.is_some()).count())
        .sum();
    assert_eq!(targets, defined);
    // The plots get every run of each mode.
    for (_, runs) in &report.traces.line_step {
        assert_eq!(runs.len(), 2);
    }
}

#[test]
fn with_slip_the_seeds_give_different_runs_and_the_same_seed_the_same_run() {
    let base = layered(&["config/sim-slip.toml"]);
    let a = run(&base, small(3, None));
    // Slip moves the contact points, not the encoders: odometry does not see it, the truth does.
    let truth: Vec<_> = a
        .rows
        .iter()
        .filter(|r| r.metric.contains("(true)"))
        .collect();
    assert!(!truth.is_empty());
    for row in truth {
        assert!(
            row.cross_coupled_pi.sd > 0.0,
            "no spread over seeds: {row:?}"
        );
    }
    // Runs are independent of the thread they ran on, and repeatable.
    let again = run(
        &base,
        Options {
            workers: 1,
            ..small(3, None)
        },
    );
    assert!(a.rows == again.rows, "the same seeds gave other results");
    // Another first seed is another sample.
    let other = run(&base, small(3, Some(1000)));
    assert_eq!(other.first_seed, 1000);
    assert!(a.rows != other.rows, "--seed 1000 gave the same results");
}

#[test]
fn without_a_random_source_every_run_is_the_same() {
    let report = run(&hermetic_defaults().unwrap(), small(2, None));
    assert!(report.rows.iter().all(|r| r.cross_coupled_pi.sd == 0.0));
}

#[test]
fn a_bad_profile_exits_2_naming_the_key_before_anything_runs() {
    let cases = [
        (
            "[platform]\nwheel_base_mm = -600.0\n",
            "platform.wheel_base_mm",
        ),
        ("[sim]\nwheel_bsae_mm = 600.0\n", "wheel_bsae_mm"),
    ];
    for (toml, key) in cases {
        let file = profile(toml);
        let path = file.path().to_str().expect("temp path is UTF-8");
        let out = bedside(&["bench", "accuracy", "--quick", "--config", path]);
        let all = text(&out);
        assert_eq!(out.status.code(), Some(2), "{all}");
        assert!(all.contains(key), "{key} not named in: {all}");
    }
}

#[test]
fn the_environment_overrides_the_bench_configuration_as_it_does_for_run() {
    let out = bedside_with_env(
        &["bench", "accuracy", "--quick"],
        &[("BEDSIDE__PLATFORM__WHEEL_BASE_MM", "-1")],
    );
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(all.contains("platform.wheel_base_mm"), "{all}");
}

#[test]
fn a_hardware_profile_is_refused_with_exit_2() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/odrive-can.toml");
    let out = bedside(&["bench", "accuracy", "--quick", "--config", path]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    assert!(
        all.contains("the accuracy bench drives the simulator"),
        "{all}"
    );
}

#[test]
fn markdown_output_holds_the_table_and_the_command_that_made_it() {
    let dir = tempfile::tempdir().unwrap();
    let md = dir.path().join("results.md");
    let out_dir = dir.path().join("out");
    let args = [
        "bench",
        "accuracy",
        "--runs",
        "1",
        "--quick",
        "--out",
        out_dir.to_str().unwrap(),
        "--markdown",
        md.to_str().unwrap(),
        // The error-free simulator, where every target is met: this test is about the page, and
        // the exit code must be 0 for it (the default robot misses one target, docs/accuracy).
        "--config",
        concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml"),
    ];
    let out = bedside(&args);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    let text = std::fs::read_to_string(&md).unwrap();
    assert!(
        text.contains("`bedside bench accuracy --runs 1 --quick"),
        "{text}"
    );
    assert!(text.contains("| experiment | setup | metric |"), "{text}");
    assert!(text.contains("Every target met."), "{text}");
    assert!(out_dir.join("accuracy.csv").exists());
}
