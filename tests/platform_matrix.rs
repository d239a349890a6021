//! Robots other than the paper's: the default missions and the 10 m line on a grid of platforms
//! (wheel base 300–800 mm, wheel diameter 60–200 mm, 0.02–5 mm per pulse including an ODrive's
//! native resolution, periods 1–50 ms), with the controller's physical default settings and
//! nothing tuned per robot. On every one: every mission done (within tolerance: a drive off
//! target fails its mission), no segment whose overshoot correction timed out, the cross-coupled
//! PI controller's 10 m line within its target and better than the independent loops. And the
//! combinations the sampled loop cannot hold are refused by `config check`, naming the key.

mod common;

use bedside::BedsideSettings;
use bedside::bench::accuracy::{Mechanics, line, peak_lateral};
use bedside::bench::{Strategy, Trace};
use bedside_mission::{Mission, MissionState};
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::controller::ControllerMode;
use bedside_sim::LoadKind;
use common::*;

/// One robot of the grid.
#[derive(Debug, Clone, Copy)]
struct Platform {
    wheel_base_mm: f64,
    wheel_diameter_mm: f64,
    mm_per_pulse: f64,
    period_ms: u64,
}

/// An ODrive's own encoder on the paper's wheel: 8192 counts per turn of a 114 mm wheel.
const ODRIVE_MM_PER_PULSE: f64 = std::f64::consts::PI * 114.0 / 8192.0;

/// The corners and the middle of the grid rather than its whole product (which would be 180
/// robots): every extreme of each dimension appears, coarse with fast and fine with slow.
const GRID: [Platform; 8] = [
    Platform {
        wheel_base_mm: 600.0,
        wheel_diameter_mm: 114.0,
        mm_per_pulse: 2.0,
        period_ms: 50,
    },
    Platform {
        wheel_base_mm: 600.0,
        wheel_diameter_mm: 114.0,
        mm_per_pulse: ODRIVE_MM_PER_PULSE,
        period_ms: 10,
    },
    Platform {
        wheel_base_mm: 600.0,
        wheel_diameter_mm: 114.0,
        mm_per_pulse: 0.1,
        period_ms: 50,
    },
    Platform {
        wheel_base_mm: 300.0,
        wheel_diameter_mm: 60.0,
        mm_per_pulse: 0.02,
        period_ms: 1,
    },
    Platform {
        wheel_base_mm: 800.0,
        wheel_diameter_mm: 60.0,
        mm_per_pulse: 0.02,
        period_ms: 50,
    },
    Platform {
        wheel_base_mm: 800.0,
        wheel_diameter_mm: 200.0,
        mm_per_pulse: 5.0,
        period_ms: 50,
    },
    Platform {
        wheel_base_mm: 300.0,
        wheel_diameter_mm: 200.0,
        mm_per_pulse: 5.0,
        period_ms: 1,
    },
    Platform {
        wheel_base_mm: 450.0,
        wheel_diameter_mm: 150.0,
        mm_per_pulse: 1.0,
        period_ms: 20,
    },
];

impl Platform {
    fn apply(&self, config: &mut BedsideSettings) {
        let p = &mut config.platform;
        p.wheel_base_mm = self.wheel_base_mm;
        p.wheel_diameter_mm = self.wheel_diameter_mm;
        p.mm_per_pulse = self.mm_per_pulse;
        // The shell must hold the wheels; the default room's places leave room for this.
        p.body_radius_mm = p.body_radius_mm.max(self.wheel_base_mm / 2.0 + 20.0);
        config.sampler.period_ms = self.period_ms;
    }
}

/// The default configuration on `platform`, validated.
fn on(platform: &Platform) -> BedsideSettings {
    let mut c = config();
    platform.apply(&mut c);
    c.validate()
        .unwrap_or_else(|e| panic!("{platform:?} must be valid: {e}"));
    c
}

fn unsettled(motion: &[MotionEvent]) -> Vec<String> {
    motion
        .iter()
        .filter_map(|e| match e {
            MotionEvent::SegmentFinished { index, outcome } if !outcome.settled => {
                Some(format!("segment {index}: {outcome:?}"))
            }
            _ => None,
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn the_default_missions_are_done_on_every_platform_of_the_grid() {
    for platform in &GRID {
        let config = on(platform);
        let (robot, _sim) = start(&config).await;
        let fetch = Mission::Fetch {
            item: "water".into(),
            from: "shelf".into(),
            to: Some("bedside".into()),
        };
        for mission in [fetch, Mission::Home] {
            let (record, motion) = run_mission(&robot, mission).await;
            assert_eq!(
                record.state,
                MissionState::Done,
                "{platform:?}: {record:#?}"
            );
            assert!(record.off_target.is_empty(), "{platform:?}: {record:#?}");
            let timed_out = unsettled(&motion);
            assert!(
                timed_out.is_empty(),
                "{platform:?}: correction timed out in {timed_out:#?}"
            );
        }
        robot.shutdown().await;
    }
}

/// The 10 m line under the paper's asymmetric load, the controller on its own (one plan, no
/// correction moves), for one mode on one platform.
fn ten_metre_line(platform: &Platform, mode: ControllerMode) -> Trace {
    let mut scenario = line(
        mode,
        10_000.0,
        Some(LoadKind::Constant),
        Mechanics::default(),
        Strategy::CONTROLLER_ONLY,
    )
    .expect("line scenario");
    platform.apply(&mut scenario.config);
    scenario
        .run()
        .unwrap_or_else(|e| panic!("{platform:?} {mode}: {e}"))
}

/// The line target of the accuracy bench: a parallel distortion of at most 5 mm per 10 m.
const LINE_TARGET_MM: f64 = 5.0;

#[test]
fn the_cross_coupled_line_meets_its_target_and_beats_independent_loops_on_every_platform() {
    for platform in &GRID {
        let pi = ten_metre_line(platform, ControllerMode::CrossCoupledPi);
        let independent = ten_metre_line(platform, ControllerMode::Independent);
        let distortion = (pi.odometry.y_mm - pi.points[0].odometry.y_mm).abs();
        assert!(
            distortion <= LINE_TARGET_MM,
            "{platform:?}: PI ends the 10 m line {distortion:.2} mm off it"
        );
        let (pi_peak, ind_peak) = (peak_lateral(&pi), peak_lateral(&independent));
        assert!(
            pi_peak < ind_peak,
            "{platform:?}: PI peak {pi_peak:.2} mm, independent {ind_peak:.2} mm"
        );
    }
}

/// What the loop cannot hold is refused before anything moves, with the key and the figure.
#[test]
fn combinations_the_loop_cannot_hold_are_refused_naming_the_key() {
    let refused = |edit: &dyn Fn(&mut BedsideSettings), key: &str, figure: &str| {
        let mut c = config();
        edit(&mut c);
        let message = c.validate().expect_err("must be refused").to_string();
        assert!(
            message.contains(key) && message.contains(figure),
            "expected `{key}` with `{figure}` in: {message}"
        );
    };
    // 100 ms sampling with the 100 ms coupling time constant: loop gain 1.
    refused(
        &|c| c.sampler.period_ms = 100,
        "controller.coupling_time_constant_ms",
        "loop gain T/τc would be 1.00",
    );
    // A 5 mm encoder cannot hold a 1.5 mm tolerance.
    refused(
        &|c| {
            c.platform.mm_per_pulse = 5.0;
            c.navigation.goal_tolerance_mm = Some(1.5);
        },
        "navigation.goal_tolerance_mm",
        "half a pulse of wheel travel (2.5 mm",
    );
    // A stiff coupling on a coarse encoder: one pulse is most of the cruise command.
    refused(
        &|c| {
            c.platform.mm_per_pulse = 5.0;
            c.sampler.period_ms = 10;
            c.controller.coupling_time_constant_ms = 40.0;
        },
        "controller.coupling_time_constant_ms",
        "one pulse of wheel difference would ask for 42 % of the cruise command",
    );
    // A creep that cannot cross the correction window before the correction gives up.
    refused(
        &|c| c.controller.creep_speed_mm_s = 2.0,
        "controller.creep_speed_mm_s",
        "within half of controller.correction_timeout_ms",
    );
}
