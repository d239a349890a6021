//! A limit is a limit (issue 25, item 14): with the gamepad at full stick the robot's true speed
//! peaked at 222 mm/s over 0.1 s and 214 mm/s over 0.5 s against `joystick.max_speed_mm_s = 200`
//! (32.4 °/s against 30). On the simulator and the paused clock, the robot is driven at full
//! stick — forward, a full turn on the spot, both at once, full reverse — and on a mission of
//! turn–drive–turn, and its true motion (the simulator's ground truth, sampled every
//! millisecond) is measured over every 0.1 s and 0.5 s window: the centre's speed, its turn rate
//! and each wheel's rim speed. None may exceed its configured maximum, on the error-free and the
//! realistic simulator (several seeds) and on other platforms (a fine encoder, a 1 ms and a
//! 100 ms period).
//!
//! `cargo test --test speed_limits -- --nocapture` prints every peak.

mod common;

use bedside::BedsideSettings;
use bedside_mission::MissionState;
use bedside_runtime::hal::JoystickEvent;
use bedside_runtime::joystick::{ScriptedJoystick, TimedEvent};
use bedside_runtime::pose::wrap_angle;
use bedside_runtime::wheels::WheelPair;
use bedside_sim::SimHandle;
use common::*;
use std::time::Duration;

/// The windows the peaks are taken over.
const WINDOWS_S: [f64; 2] = [0.1, 0.5];

/// How often the ground truth is sampled.
const STEP: Duration = Duration::from_millis(1);

/// An open floor with the robot at `home`, no range finders (nothing here is about the home fix).
fn open_floor(mut config: BedsideSettings) -> BedsideSettings {
    config.missions.startup.clear();
    config.missions.database = None;
    config.make_empty_room(20_000.0, 20_000.0);
    config
        .places
        .insert("home".into(), place(5000.0, 10_000.0, 0.0));
    config.ranging.sensors.clear();
    config
}

/// The robots: (name, configuration).
fn robots() -> Vec<(String, BedsideSettings)> {
    let mut robots = vec![("paper, error-free simulator".to_string(), config())];
    for seed in 1..=4 {
        let mut c = load_profile(include_str!("../config/sim-realistic.toml"))
            .expect("the realistic profile loads");
        c.sim.as_mut().expect("[sim]").seed = seed;
        robots.push((format!("realistic simulator, seed {seed}"), c));
    }
    let mut fine = config();
    fine.platform.mm_per_pulse = 0.02;
    robots.push(("0.02 mm per pulse".into(), fine));
    let mut fast = config();
    fast.sampler.period_ms = 1;
    robots.push(("1 ms period".into(), fast));
    let mut slow = config();
    slow.sampler.period_ms = 100;
    // At 100 ms the default 100 ms coupling time constant is a loop gain of 1 (refused).
    slow.controller.coupling_time_constant_ms = 300.0;
    slow.controller.coupling_integral_time_ms = 1200.0;
    robots.push(("100 ms period".into(), slow));
    robots
        .into_iter()
        .map(|(name, c)| {
            let c = open_floor(c);
            c.validate()
                .unwrap_or_else(|e| panic!("{name} must be valid: {e}"));
            (name, c)
        })
        .collect()
}

/// The true motion, one sample per [`STEP`].
#[derive(Default)]
struct Truth {
    /// The centre's path length (mm).
    path_mm: Vec<f64>,
    /// The heading, unwrapped (rad).
    heading_rad: Vec<f64>,
    /// Each wheel's rim travel at the nominal radius (mm), integrated from its speed.
    wheel_mm: Vec<WheelPair<f64>>,
}

impl Truth {
    async fn record(sim: &SimHandle, duration: Duration) -> Truth {
        let mut truth = Truth::default();
        let mut wheels = WheelPair::splat(0.0);
        let mut last_speed = sim.wheel_speeds_mm_s();
        let mut last_heading = sim.true_pose().heading_rad;
        let mut heading = 0.0;
        let end = tokio::time::Instant::now() + duration;
        while tokio::time::Instant::now() < end {
            tokio::time::sleep(STEP).await;
            let pose = sim.true_pose();
            heading += wrap_angle(pose.heading_rad - last_heading);
            last_heading = pose.heading_rad;
            let speed = sim.wheel_speeds_mm_s();
            let dt = STEP.as_secs_f64();
            wheels = wheels.zip_with(speed.zip_with(last_speed, |a, b| (a + b) / 2.0), |w, v| {
                w + v * dt
            });
            last_speed = speed;
            truth.path_mm.push(sim.path_length_mm());
            truth.heading_rad.push(heading);
            truth.wheel_mm.push(wheels);
        }
        truth
    }

    /// The largest change of `series` over `window_s`, per second.
    fn peak_rate(series: &[f64], window_s: f64) -> f64 {
        let n = (window_s / STEP.as_secs_f64()).round() as usize;
        series
            .windows(n + 1)
            .map(|w| (w[n] - w[0]).abs() / window_s)
            .fold(0.0, f64::max)
    }

    /// (centre mm/s, turn °/s, fastest wheel mm/s) at their peaks over `window_s`.
    fn peaks(&self, window_s: f64) -> (f64, f64, f64) {
        let wheel = |pick: fn(&WheelPair<f64>) -> f64| {
            let series: Vec<f64> = self.wheel_mm.iter().map(pick).collect();
            Self::peak_rate(&series, window_s)
        };
        (
            Self::peak_rate(&self.path_mm, window_s),
            Self::peak_rate(&self.heading_rad, window_s).to_degrees(),
            wheel(|w| w.left).max(wheel(|w| w.right)),
        )
    }
}

/// The limits a run is held to: (centre mm/s, turn °/s or none, each wheel mm/s).
type Limits = (f64, Option<f64>, f64);

/// Every peak of `truth` over its limit, described; and the peaks printed.
fn over_limits(what: &str, truth: &Truth, (speed, turn, wheel): Limits) -> Vec<String> {
    let mut over = Vec::new();
    for window in WINDOWS_S {
        let (v, w, rim) = truth.peaks(window);
        eprintln!(
            "{what}, over {window} s: centre {v:.1} mm/s (max {speed}), turn {w:.2} °/s{}, \
             fastest wheel {rim:.1} mm/s (max {wheel})",
            turn.map(|t| format!(" (max {t})")).unwrap_or_default()
        );
        if v > speed {
            over.push(format!(
                "{what}: centre {v:.1} mm/s over {window} s > {speed}"
            ));
        }
        if let Some(t) = turn.filter(|t| w > *t) {
            over.push(format!("{what}: turn {w:.2} °/s over {window} s > {t}"));
        }
        if rim > wheel {
            over.push(format!(
                "{what}: a wheel at {rim:.1} mm/s over {window} s > {wheel}"
            ));
        }
    }
    over
}

const DEADMAN: u16 = 311;

/// The gamepad at full deflection: forward, a full turn on the spot, both at once, full reverse,
/// three seconds each (stick up and left read negative: `invert_forward`, `invert_turn`).
fn full_stick() -> (Vec<TimedEvent>, Duration) {
    let at = |at_ms, event| TimedEvent { at_ms, event };
    let axis = |axis, value| JoystickEvent::Axis { axis, value };
    let events = vec![
        at(
            0,
            JoystickEvent::Button {
                button: DEADMAN,
                pressed: true,
            },
        ),
        at(100, axis(1, -1.0)),
        at(3100, axis(1, 0.0)),
        at(3100, axis(0, -1.0)),
        at(6100, axis(1, -1.0)),
        at(9100, axis(0, 0.0)),
        at(9100, axis(1, 1.0)),
        at(12_100, axis(1, 0.0)),
        at(
            13_000,
            JoystickEvent::Button {
                button: DEADMAN,
                pressed: false,
            },
        ),
    ];
    (events, Duration::from_millis(13_500))
}

/// Drives `config`'s robot at full stick and on a mission; what went over its limits.
async fn drive(name: &str, config: &BedsideSettings, manual: bool) -> Vec<String> {
    let mut over = Vec::new();
    if manual {
        let (events, length) = full_stick();
        let mut opened = bedside::open(config).expect("the simulator opens");
        opened.devices.joystick = Some(Box::new(ScriptedJoystick::new(events)));
        let sim = opened.sim.expect("the simulator's truth");
        let robot = bedside::Robot::start(config, opened.devices)
            .await
            .expect("the robot starts");
        let truth = Truth::record(&sim, length).await;
        let joystick = &config.joystick;
        over.extend(over_limits(
            &format!("{name}, manual"),
            &truth,
            (
                joystick.max_speed_mm_s,
                Some(joystick.max_turn_deg_s),
                joystick.max_speed_mm_s,
            ),
        ));
        robot.shutdown().await;
    }

    // Autonomous: 3 m ahead, arriving turned by 90°.
    let (robot, sim) = start(config).await;
    let home = config.places["home"];
    let mission = go_to(place(home.x_mm + 3000.0, home.y_mm, 90.0));
    let recording = tokio::spawn({
        let sim = sim.clone();
        async move { Truth::record(&sim, Duration::from_secs(30)).await }
    });
    let (record, _) = run_mission(&robot, mission).await;
    assert_eq!(record.state, MissionState::Done, "{name}: {record:#?}");
    let truth = recording.await.expect("the recording");
    let max = config.controller.max_speed_mm_s;
    over.extend(over_limits(
        &format!("{name}, autonomous"),
        &truth,
        (max, None, max),
    ));
    robot.shutdown().await;
    over
}

#[tokio::test(start_paused = true)]
async fn manual_and_autonomous_speeds_never_exceed_their_maxima() {
    let mut over = Vec::new();
    for (name, config) in robots() {
        over.extend(drive(&name, &config, true).await);
    }
    assert!(over.is_empty(), "over the limits:\n{}", over.join("\n"));
}

/// The conventional controller (`controller.mode = "independent"`, the paper's baseline) on an
/// autonomous drive: its own PI speed loops (gain 1, 20 ms integral time) overshoot the 300 mm/s
/// cruise — 368 mm/s over 0.1 s, 310 over 0.5 s on the error-free simulator. Not fixed yet:
/// re-tuning the baseline changes the accuracy figures it is compared by. Known to fail:
/// `cargo test --test speed_limits -- --ignored --nocapture`.
#[tokio::test(start_paused = true)]
#[ignore = "the independent loops overshoot the autonomous speed limit (issue 25, item 14)"]
async fn the_independent_loops_never_exceed_the_autonomous_maximum() {
    let mut over = Vec::new();
    for seed in [None, Some(1)] {
        let mut config = match seed {
            None => config(),
            Some(seed) => {
                let mut c = load_profile(include_str!("../config/sim-realistic.toml"))
                    .expect("the realistic profile loads");
                c.sim.as_mut().expect("[sim]").seed = seed;
                c
            }
        };
        config.controller.mode = bedside_runtime::controller::ControllerMode::Independent;
        let config = open_floor(config);
        config.validate().expect("valid");
        let name = match seed {
            None => "independent loops, error-free simulator".to_string(),
            Some(seed) => format!("independent loops, realistic simulator, seed {seed}"),
        };
        over.extend(drive(&name, &config, false).await);
    }
    assert!(over.is_empty(), "over the limits:\n{}", over.join("\n"));
}
