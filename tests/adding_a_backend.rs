//! The book's "Adding a backend", done from outside the crate: a toy backend is written here,
//! registered with `Backends::builtin().with(..)`, chosen for the counters and motors in
//! `[backend]`, and a mission is driven on it on the paused clock, while the bumpers and range
//! finders stay on the simulator.
//!
//! The toy, "ideal", is a pair of perfect wheels: its motors reach the commanded speed at once
//! and its counters count exactly what they turned. Counters and motors share those wheels, the
//! way the ODrive's share a bus, so it opens both roles together and refuses to serve one alone.

mod common;

use bedside::Robot;
use bedside::backends::{Backend, BackendError, Backends, Parts};
use bedside::settings::{BackendSettings, BedsideSettings, Role};
use bedside_mission::MissionState;
use bedside_runtime::hal::{CounterReading, DriveCommand, HalFuture, WheelCounters, WheelMotors};
use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::WheelPair;
use common::*;
use std::sync::{Arc, Mutex};
use tokio::time::Instant;

/// The wheels both devices of the toy act on, and what the test reads back.
struct Wheels {
    /// Millimetres each wheel has turned.
    turned_mm: WheelPair<f64>,
    /// The command in force, as a fraction of full speed.
    command: WheelPair<f64>,
    since: Instant,
    full_speed_mm_s: f64,
    mm_per_pulse: f64,
    reads: usize,
    commands: Vec<WheelPair<DriveCommand>>,
}

impl Wheels {
    /// Turns the wheels at the command in force up to now.
    fn advance(&mut self) {
        let now = Instant::now();
        let dt = (now - self.since).as_secs_f64();
        self.since = now;
        let speed = self.full_speed_mm_s;
        self.turned_mm = self.turned_mm.zip_with(self.command, |turned, command| {
            turned + command * speed * dt
        });
    }
}

type Shared = Arc<Mutex<Option<Wheels>>>;

struct IdealCounters(Shared);
struct IdealMotors(Shared);

fn with_wheels<T>(shared: &Shared, f: impl FnOnce(&mut Wheels) -> T) -> T {
    f(shared.lock().unwrap().as_mut().expect("opened"))
}

impl WheelCounters for IdealCounters {
    fn read(&mut self) -> HalFuture<'_, CounterReading> {
        HalFuture::from(std::future::ready(Ok(with_wheels(&self.0, |w| {
            w.advance();
            w.reads += 1;
            let pulses = w.mm_per_pulse;
            CounterReading {
                counts: w.turned_mm.map(|mm| (mm / pulses).round() as i64),
                taken_at: w.since,
            }
        }))))
    }
}

impl WheelMotors for IdealMotors {
    fn command(&mut self, command: WheelPair<DriveCommand>) -> HalFuture<'_, ()> {
        with_wheels(&self.0, |w| {
            w.advance();
            w.command = command.map(DriveCommand::fraction);
            w.commands.push(command);
        });
        HalFuture::from(std::future::ready(Ok(())))
    }
}

/// The toy backend. It keeps a handle on the wheels it opens so that the test can see them.
#[derive(Default, Clone)]
struct Ideal(Shared);

const NAME: &str = "ideal";

impl Backend for Ideal {
    fn name(&self) -> &'static str {
        NAME
    }

    fn serves(&self) -> &'static [Role] {
        &[Role::Counters, Role::Motors]
    }

    /// It has no section of its own; what it needs is that both wheel roles are on it.
    fn check(&self, config: &BedsideSettings, roles: &[Role], c: &mut Checker) {
        if !roles.is_empty() && config.backend.counters != config.backend.motors {
            c.invalid(
                "backend.counters",
                format!("\"{}\"", config.backend.counters),
                "the same backend as backend.motors: the ideal counters count the ideal motors",
            );
        }
    }

    fn open(&self, config: &BedsideSettings, roles: &[Role]) -> Result<Parts, BackendError> {
        *self.0.lock().unwrap() = Some(Wheels {
            turned_mm: WheelPair::splat(0.0),
            command: WheelPair::splat(0.0),
            since: Instant::now(),
            full_speed_mm_s: config.platform.full_command_speed_mm_s,
            mm_per_pulse: config.platform.mm_per_pulse,
            reads: 0,
            commands: Vec::new(),
        });
        let wants = |role| roles.contains(&role);
        Ok(Parts {
            counters: wants(Role::Counters).then(|| Box::new(IdealCounters(self.0.clone())) as _),
            motors: wants(Role::Motors).then(|| Box::new(IdealMotors(self.0.clone())) as _),
            ..Parts::default()
        })
    }
}

/// The defaults in an empty room, with `backend` as the `[backend]` section.
fn configured(backend: &str) -> BedsideSettings {
    let mut config = empty_room(4000.0, 3000.0, place(800.0, 1500.0, 0.0));
    config.backend = toml::from_str::<BackendSettings>(backend).expect("[backend] parses");
    config
}

const ON_IDEAL: &str = "counters = \"ideal\"\nmotors = \"ideal\"\n";

#[test]
fn only_a_registry_with_the_backend_accepts_its_name() {
    let config = configured(ON_IDEAL);
    let refused = config.validate().unwrap_err().to_string();
    assert!(
        refused.contains("`backend.counters` = \"ideal\"")
            && refused.contains("a known backend: \"odrive-can\", \"linux\", \"sim\""),
        "{refused}"
    );
    let backends = Backends::builtin().with(Ideal::default());
    config
        .validate_with(&backends)
        .expect("ideal is registered");
}

#[test]
fn the_backend_checks_its_roles_and_its_own_rules() {
    let backends = Backends::builtin().with(Ideal::default());
    let refused = configured("bumpers = \"ideal\"\n")
        .validate_with(&backends)
        .unwrap_err()
        .to_string();
    assert!(
        refused.contains("a backend that serves bumpers (\"linux\", \"sim\"): \"ideal\" serves wheel counters and wheel motors"),
        "{refused}"
    );
    let refused = configured("counters = \"ideal\"\n")
        .validate_with(&backends)
        .unwrap_err()
        .to_string();
    assert!(
        refused.contains("the ideal counters count the ideal motors"),
        "{refused}"
    );
}

#[tokio::test(start_paused = true)]
async fn a_mission_drives_on_the_added_backend() {
    let config = configured(ON_IDEAL);
    let ideal = Ideal::default();
    let backends = Backends::builtin().with(ideal.clone());
    config.validate_with(&backends).unwrap();
    let opened = backends.open(&config).expect("opens");
    // The simulator still serves the bumpers and range finders, but its world does not move the
    // robot, so it offers no ground truth.
    assert!(opened.sim.is_none());
    let robot = Robot::start(&config, opened.devices).await.expect("starts");

    let goal = place(2300.0, 1500.0, 0.0);
    let (record, _) = run_mission(&robot, go_to(goal)).await;
    assert_eq!(record.state, MissionState::Done);
    let error = goal.pose().error_of(&record.odometry.unwrap());
    assert!(
        error.distance_mm < 5.0,
        "odometry-calculated error {error:?}"
    );

    // The odometry is the ideal wheels' turning: both turned the 1.5 m straight drive.
    let (turned, reads) = with_wheels(&ideal.0, |w| (w.turned_mm, w.reads));
    for mm in [turned.left, turned.right] {
        assert!((mm - 1500.0).abs() < 10.0, "turned {turned:?}");
    }
    let period = config.sampler.period();
    assert!(
        reads > 10,
        "{reads} counter reads in a drive of seconds ({period:?} period)"
    );

    let report = robot.shutdown().await;
    assert!(report.motors_stopped);
    let last = with_wheels(&ideal.0, |w| w.commands.last().copied());
    assert_eq!(last, Some(WheelPair::splat(DriveCommand::STOP)));
}

/// Issue 14 (16): on a robot whose motors are not the simulator's, the simulator's range finders
/// see a world that never moves; the ODrive profile's home fix "fixed" the pose to the
/// simulated home. Such a robot says the fix is unavailable and why, refuses "at home" with
/// that reason without changing mode, and its home mission drives home without a fix.
#[tokio::test(start_paused = true)]
async fn simulated_range_finders_on_real_motors_give_no_home_fix() {
    use bedside_runtime::actors::authority::AuthorityError;
    use bedside_runtime::mode::Mode;
    // The defaults, with their range finders (`configured`'s empty room has none).
    let mut config = config();
    config.backend = toml::from_str::<BackendSettings>(ON_IDEAL).expect("[backend] parses");
    assert!(
        !config.ranging.sensors.is_empty(),
        "the defaults' range finders"
    );
    let reason = bedside::backends::home_fix_unavailable(&config).expect("unavailable");
    assert!(
        reason.contains("range finders are the simulator's") && reason.contains("\"ideal\""),
        "{reason}"
    );
    let backends = Backends::builtin().with(Ideal::default());
    let opened = backends.open(&config).expect("opens");
    let robot = Robot::start(&config, opened.devices).await.expect("starts");
    let mut fixes = robot.relocaliser.subscribe();

    let refused = robot.authority.at_home("a test").await.unwrap_err();
    assert_eq!(refused, AuthorityError::FixUnavailable(reason.clone()));
    assert!(
        refused
            .to_string()
            .starts_with("the home fix is unavailable: ")
    );
    assert_eq!(robot.authority.mode(), Mode::Autonomous);

    let (record, _) = run_mission(&robot, bedside_mission::Mission::Home).await;
    assert_eq!(record.state, MissionState::Done);
    assert!(fixes.try_recv().is_err(), "no fix was attempted");
    assert_eq!(robot.authority.mode(), Mode::Autonomous);
    assert!(robot.shutdown().await.motors_stopped);
}

/// The simulator on its own (its motors move its world) and a robot without range finders:
/// the first fixes, the second says there is nothing to fix with.
#[test]
fn the_home_fix_is_available_on_the_simulator_and_not_without_range_finders() {
    let mut config = config();
    assert_eq!(bedside::backends::home_fix_unavailable(&config), None);
    config.ranging.sensors.clear();
    assert_eq!(
        bedside::backends::home_fix_unavailable(&config).as_deref(),
        Some("no range finders in [ranging]")
    );
}
