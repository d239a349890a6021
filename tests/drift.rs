//! A short day of fetch missions (calibrated mechanical errors and random slip), with and without
//! the home fix: odometry alone drifts away from the truth, the fix brings it back to within the
//! ranging accuracy and keeps the day bounded. (The bench's own default is the realistic
//! simulator, whose day is reported in docs/drift; this test pins the mechanism on a robot whose
//! drift between two visits home stays within the fix's bounds.)

use bedside::bench::drift::{self, Arm, Options, Report};
use bedside::settings::Profile;

/// UMBmark's textbook systematic errors, as the mechanical-errors profile gives them, with the
/// corrections `bedside calibrate umbmark --config config/sim-mechanical-errors.toml` wrote for
/// them (5 runs each way of the 4 m square): a robot goes on its day calibrated, and the drift a
/// home fix has to catch is what calibration leaves, plus slip.
const PROFILES: &[Profile] = &[
    Profile {
        name: "config/sim-mechanical-errors.toml",
        toml: include_str!("../config/sim-mechanical-errors.toml"),
    },
    Profile {
        name: "umbmark-sim-mechanical-errors.toml",
        toml: "[platform]\nwheel_base_mm = 605.771\n\
               left_wheel_scale = 0.999051\nright_wheel_scale = 1.000949\n",
    },
    Profile {
        name: "slip.toml",
        toml: "[sim.slip]\nstddev = 0.05\nseed = 11\n",
    },
];

/// Fetches a day: 16 gives four home visits (after every 4) and ends 4 fetches after the last.
const MISSIONS: u32 = 16;
const SEEDS: u32 = 2;

/// The true error right after a fix: the ultrasonic ranges are good to a few millimetres.
const AFTER_FIX_MM: f64 = 10.0;
/// The true error at the day's end with fixes (four fetches since home; 5–6 mm measured).
const END_WITH_FIXES_MM: f64 = 15.0;
/// Odometry alone must end at least this much worse than after its first fetch.
const GROWTH_MM: f64 = 15.0;

fn day() -> Report {
    let dir = tempfile::tempdir().expect("temporary directory");
    let files = drift::write_profiles(dir.path(), PROFILES).expect("profiles");
    let env =
        config::Environment::with_prefix("BEDSIDE").source(Some(std::collections::HashMap::new()));
    let config = bedside::BedsideSettings::load_with_env(&files, env).expect("the profiles load");
    let options = Options {
        missions: MISSIONS,
        runs: SEEDS,
        seed: 1,
    };
    let report = drift::run(&config, options, &|_| {}).expect("the day runs");
    assert!(
        report.ended.is_empty(),
        "days stopped early: {:?}",
        report.ended
    );
    report
}

/// The true position error of `arm`, seed `run`, after `mission` fetches.
fn error(report: &Report, arm: Arm, run: u32, mission: u32) -> f64 {
    report
        .missions
        .iter()
        .find(|p| p.arm == arm && p.run == run && p.mission == mission && p.kind == "fetch")
        .unwrap_or_else(|| panic!("no point for {arm}, run {run}, fetch {mission}"))
        .position_error_mm
}

#[test]
fn odometry_alone_drifts_and_the_home_fix_keeps_the_day_bounded() {
    let report = day();
    for run in 0..SEEDS {
        let first = error(&report, Arm::WithoutFixes, run, 1);
        let end = error(&report, Arm::WithoutFixes, run, MISSIONS);
        assert!(
            end >= first + GROWTH_MM && end >= 2.0 * first,
            "seed {run}: without fixes the error should grow: {first:.1} mm after the first \
             fetch, {end:.1} mm after {MISSIONS}"
        );
        let fixes: Vec<_> = report.fixes.iter().filter(|f| f.run == run).collect();
        assert!(
            fixes.len() >= 3,
            "seed {run}: a home every 4 fetches makes 3 fixes in {MISSIONS}, not {}",
            fixes.len()
        );
        for f in &fixes {
            assert!(
                f.after_position_error_mm <= AFTER_FIX_MM,
                "seed {run}: after the fix after fetch {}: {:.1} mm (before it {:.1} mm)",
                f.after_mission,
                f.after_position_error_mm,
                f.before_position_error_mm
            );
            assert!(
                f.after_position_error_mm < f.before_position_error_mm,
                "seed {run}: the fix after fetch {} did not improve the pose: {f:?}",
                f.after_mission
            );
        }
        let with_end = error(&report, Arm::WithFixes, run, MISSIONS);
        assert!(
            with_end <= END_WITH_FIXES_MM,
            "seed {run}: with fixes the day ends {with_end:.1} mm off"
        );
        assert!(
            with_end < end,
            "seed {run}: with fixes the day ends {with_end:.1} mm off, without {end:.1} mm"
        );
    }
    // The arms share their seeds: up to the first home visit they drove the same day.
    for run in 0..SEEDS {
        let (with, without) = (
            error(&report, Arm::WithFixes, run, 4),
            error(&report, Arm::WithoutFixes, run, 4),
        );
        assert!(
            (with - without).abs() < 1e-9,
            "{with} vs {without} before any fix"
        );
    }
}
