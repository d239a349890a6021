//! `bedside bench stops`: how fast each interface's stop reaches the motors and the wheels, on
//! the simulator in real time with the API served on loopback (as `bedside run --serve` serves
//! it); and a soak — missions back to back for as long as asked, on the default loop, with
//! whatever load the machine is under — counting the stops latched for stalls, ending with the
//! counters made silent mid-drive to measure how far the robot went blind before it stood.
//!
//! Each trial drives a long leg, waits until the wheels run at cruise speed, then sends the stop
//! through its interface and times, from the moment the request leaves: the first command the
//! motion stage writes that stops or brakes (zero, or below the last command before the
//! request), and the wheels at rest (the simulator's truth). Figures, not assertions: they
//! describe the machine they ran on as much as the runtime.

use crate::BedsideSettings;
use crate::api::{self, ApiSettings, ApiState};
use crate::supervisor::Robot;
use bedside_mission::{Mission, Target};
use bedside_runtime::hal::{DriveCommand, HalFuture, WheelMotors};
use bedside_runtime::wheels::WheelPair;
use bedside_sim::{SimFault, SimHandle};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::time::Instant;

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Trials per interface.
    pub runs: usize,
    /// Soak this long (none: only the interfaces' trials).
    pub soak: Option<Duration>,
    /// Busy processes to start beside the robot for the run (a loaded machine).
    pub load: usize,
}

/// One interface's trials.
#[derive(Debug, Clone, Default)]
pub struct Trials {
    pub interface: &'static str,
    pub stop: &'static str,
    /// Request → the first command that stops or brakes.
    pub to_command: Vec<Duration>,
    /// Request → the wheels at rest.
    pub to_rest: Vec<Duration>,
    /// Centre travel from the last sample before the request to rest, true (mm).
    pub travel_mm: Vec<f64>,
}

/// The soak's outcome.
#[derive(Debug, Clone, Default)]
pub struct Soak {
    pub ran_for: Duration,
    pub missions_done: u64,
    /// Every protective stop latched, by its text.
    pub stops: Vec<String>,
    /// The silent counters at the end: the fault latched and how far the robot truly went
    /// between its last sample and rest (mm), against the blind-travel bound.
    pub silent: Option<(String, f64, f64)>,
}

#[derive(Debug, Clone, Default)]
pub struct Report {
    pub period: Duration,
    pub cruise_mm_s: f64,
    pub decel_s: f64,
    pub trials: Vec<Trials>,
    pub soak: Option<Soak>,
}

/// Every command the motors were given, with when.
type CommandLog = Arc<Mutex<Vec<(Instant, f64)>>>;

/// The simulator's motors, with every command's instant and size logged.
struct Probe {
    inner: Box<dyn WheelMotors>,
    log: CommandLog,
}

impl WheelMotors for Probe {
    fn command(&mut self, command: WheelPair<DriveCommand>) -> HalFuture<'_, ()> {
        let size = command
            .left
            .fraction()
            .abs()
            .max(command.right.fraction().abs());
        if let Ok(mut log) = self.log.lock() {
            log.push((Instant::now(), size));
        }
        self.inner.command(command)
    }
}

/// The robot, its API on loopback and the probe.
struct Rig {
    robot: Robot,
    sim: SimHandle,
    log: CommandLog,
    base: String,
    api: ApiState,
    stop_server: Option<tokio::sync::oneshot::Sender<()>>,
    config: BedsideSettings,
    /// Which end of the long leg the robot drives to next.
    outbound: bool,
}

/// The interfaces, as the requests they send.
#[derive(Debug, Clone, Copy)]
enum Interface {
    HttpEstop,
    HttpPause,
    CliEstop,
    CliPause,
    Spoken,
    PadLetGo,
    PadLeaseLapses,
}

impl Interface {
    const ALL: [Interface; 7] = [
        Interface::HttpEstop,
        Interface::HttpPause,
        Interface::CliEstop,
        Interface::CliPause,
        Interface::Spoken,
        Interface::PadLetGo,
        Interface::PadLeaseLapses,
    ];

    fn names(self) -> (&'static str, &'static str) {
        match self {
            Interface::HttpEstop => ("POST /estop (the web app's STOP)", "e-stop"),
            Interface::HttpPause => ("POST /queue/pause (the web app's Pause)", "pause"),
            Interface::CliEstop => ("bedside estop", "e-stop"),
            Interface::CliPause => ("bedside pause", "pause"),
            Interface::Spoken => ("a spoken \"stop\"", "e-stop"),
            Interface::PadLetGo => ("the pad let go (POST /manual/drive/stop)", "dead-man"),
            Interface::PadLeaseLapses => ("the pad's tab closed (the lease lapses)", "dead-man"),
        }
    }

    fn manual(self) -> bool {
        matches!(self, Interface::PadLetGo | Interface::PadLeaseLapses)
    }
}

fn http(base: &str, path: &str, body: serde_json::Value) -> Result<(), String> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .into();
    agent
        .post(format!("{base}{path}"))
        .header("Content-Type", "application/json")
        .header(api::CLIENT_HEADER, "bench")
        .send(body.to_string().as_bytes())
        .map(|_| ())
        .map_err(|e| format!("POST {path}: {e}"))
}

/// The same binary's CLI against the rig's API.
fn cli(base: &str, args: &[&str]) -> Result<(), String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let address = base.trim_start_matches("http://");
    let status = std::process::Command::new(exe)
        .args(args)
        .args(["--api", address])
        .stdout(std::process::Stdio::null())
        .status()
        .map_err(|e| e.to_string())?;
    status
        .success()
        .then_some(())
        .ok_or_else(|| format!("bedside {}: {status}", args.join(" ")))
}

impl Rig {
    async fn start(config: &BedsideSettings) -> Result<Rig, String> {
        let mut opened = crate::open(config).map_err(|e| e.to_string())?;
        let sim = opened
            .sim
            .clone()
            .ok_or("the stops bench needs the simulator")?;
        let log = CommandLog::default();
        opened.devices.motors = Box::new(Probe {
            inner: opened.devices.motors,
            log: log.clone(),
        });
        let robot = Robot::start(config, opened.devices)
            .await
            .map_err(|e| e.to_string())?;
        let settings = ApiSettings {
            listen: "127.0.0.1:0".into(),
            ..config.api.clone()
        };
        let listener = api::bind(&settings).await.map_err(|e| e.to_string())?;
        let base = format!(
            "http://{}",
            listener.local_addr().map_err(|e| e.to_string())?
        );
        let state = ApiState::new(&robot, config.platform.mm_per_pulse).with_web(config);
        let router = api::router(state.clone(), &settings);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(api::serve(listener, router, &settings, async move {
            let _ = stopped.await;
        }));
        Ok(Rig {
            robot,
            sim,
            log,
            base,
            api: state,
            stop_server: Some(stop),
            config: config.clone(),
            outbound: true,
        })
    }

    /// Sets off along the long leg (home ↔ the farthest place) and waits until the wheels run at
    /// `cruise`.
    async fn drive_at_speed(&mut self, cruise: f64, manual: bool) -> Result<(), String> {
        if manual {
            // Each pad trial starts at home turned towards its longest clear run: driving
            // forwards to cruise and stopping from wherever the last trial ended would, a few
            // trials on, reach the furniture.
            let start = pad_start(&self.config).ok_or("the configuration has no home place")?;
            self.robot
                .missions
                .submit(Mission::GoTo {
                    target: Target::Pose(start),
                })
                .await
                .map_err(|e| e.to_string())?;
            self.missions_done().await?;
            // Full forward on the pad, renewed by the trial itself.
            http(&self.base, "/manual/drive", pad(0.8))?;
        } else {
            let place = far_place(&self.config);
            // Back by way of the home corner, whose fix renews the pose: a realistic world's
            // odometry drifts, and an hour of legs on it alone ends against the furniture.
            let mission = if self.outbound {
                Mission::GoTo {
                    target: Target::Place(place),
                }
            } else {
                Mission::Home
            };
            self.outbound = !self.outbound;
            self.robot
                .missions
                .submit(mission)
                .await
                .map_err(|e| e.to_string())?;
        }
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if manual {
                http(&self.base, "/manual/drive", pad(0.8))?;
            }
            let v = self.sim.wheel_speeds_mm_s();
            if v.left.abs() > cruise * 0.9 && v.right.abs() > cruise * 0.9 {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(format!("never reached cruise speed ({v:?})"));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Sends the stop through `interface` and times it.
    async fn trial(
        &mut self,
        interface: Interface,
        cruise: f64,
    ) -> Result<(Duration, Duration, f64), String> {
        self.drive_at_speed(cruise, interface.manual()).await?;
        let before = self
            .log
            .lock()
            .ok()
            .and_then(|l| l.last().map(|(_, size)| *size))
            .unwrap_or(0.0);
        // Travel is the simulator's truth, which advances as its devices are read: from the
        // last sample before the request to the last at rest.
        let from = self.sim.true_pose();
        let asked = Instant::now();
        match interface {
            Interface::HttpEstop => {
                http(&self.base, "/estop", serde_json::json!({"reason": "bench"}))?
            }
            Interface::HttpPause => http(
                &self.base,
                "/queue/pause",
                serde_json::json!({"reason": "bench"}),
            )?,
            Interface::CliEstop => cli(&self.base, &["estop", "--reason", "bench"])?,
            Interface::CliPause => cli(&self.base, &["pause", "--reason", "bench"])?,
            Interface::Spoken => {
                let action = crate::api::voice::action(&bedside_voice::Command::Stop);
                crate::api::voice::perform(&self.api, &action)
                    .await
                    .map_err(|e| e.message)?;
            }
            Interface::PadLetGo => http(
                &self.base,
                "/manual/drive/stop",
                serde_json::json!({"client": "bench"}),
            )?,
            Interface::PadLeaseLapses => {}
        }
        let deadline = asked + Duration::from_secs(10);
        let to_rest = loop {
            let v = self.sim.wheel_speeds_mm_s();
            if v.left.abs() < 1.0 && v.right.abs() < 1.0 {
                break asked.elapsed();
            }
            if Instant::now() > deadline {
                return Err(format!("still moving 10 s after the stop ({v:?})"));
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        };
        let to_command = self
            .log
            .lock()
            .ok()
            .and_then(|log| stopping_command(&log, asked, before))
            .ok_or("no stopping command before the wheels came to rest")?;
        tokio::time::sleep(self.config.sampler.period() * 2).await;
        let travel = (self.sim.true_pose().position() - from.position()).norm();
        self.recover(interface).await?;
        Ok((to_command, to_rest, travel))
    }

    /// Back to driving order after a trial: the stop reset and resumed, control given back, the
    /// held mission run to its end.
    async fn recover(&mut self, interface: Interface) -> Result<(), String> {
        let authority = &self.robot.authority;
        if interface.manual() {
            authority
                .give_back("the bench")
                .await
                .map_err(|e| e.to_string())?;
        } else {
            authority
                .reset("the bench")
                .await
                .map_err(|e| e.to_string())?;
            authority
                .resume("the bench")
                .await
                .map_err(|e| e.to_string())?;
            self.missions_done().await?;
        }
        if let Ok(mut log) = self.log.lock() {
            log.clear();
        }
        Ok(())
    }

    /// Waits until the queue has nothing left to run.
    async fn missions_done(&self) -> Result<(), String> {
        self.robot
            .missions
            .wait_idle()
            .await
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    async fn shutdown(mut self) {
        if let Some(stop) = self.stop_server.take() {
            let _ = stop.send(());
        }
        self.robot.shutdown().await;
    }
}

/// When the stop began: the first command at or after `asked`, below the last command before it
/// (`before`), from which no later command is larger. A speed loop at cruise trims its command
/// up and down; only the start of the descent that ends at rest is the stop acting.
fn stopping_command(log: &[(Instant, f64)], asked: Instant, before: f64) -> Option<Duration> {
    /// Commands are fractions of full drive: a thousandth is below any trim that speeds up.
    const TRIM: f64 = 1e-3;
    let mut start = None;
    let mut largest_after = 0.0_f64;
    // From the end backwards, while no later command is larger than this one.
    for &(at, size) in log.iter().rev().take_while(|(at, _)| *at >= asked) {
        if size + TRIM < largest_after {
            break;
        }
        largest_after = largest_after.max(size);
        if size < before {
            start = Some(at - asked);
        }
    }
    start
}

fn pad(forward: f64) -> serde_json::Value {
    serde_json::json!({ "forward": forward, "turn": 0.0, "client": "bench" })
}

/// The configured place farthest from home: the longest leg to stop on.
fn far_place(config: &BedsideSettings) -> String {
    let home = config.places.get("home").map(|p| p.pose());
    config
        .places
        .iter()
        .filter(|(name, _)| name.as_str() != "home")
        .max_by(|a, b| {
            let d = |p: &bedside_runtime::settings::PlaceSettings| {
                home.map_or(0.0, |h| (p.pose().position() - h.position()).norm())
            };
            d(a.1).total_cmp(&d(b.1))
        })
        .map(|(name, _)| name.clone())
        .unwrap_or_else(|| "home".into())
}

/// Where the pad's trials start: home, turned towards the longest straight run on which the
/// robot's footprint stays clear of the room's walls and known furniture.
fn pad_start(config: &BedsideSettings) -> Option<bedside_runtime::settings::PlaceSettings> {
    const STEP_MM: f64 = 50.0;
    let home = config.places.get("home").copied()?;
    let radius = config.platform.body_radius_mm;
    let clear_mm = |heading_deg: f64| {
        let (sin, cos) = heading_deg.to_radians().sin_cos();
        let mut run = 0.0;
        while run < config.room.diagonal_mm()
            && config
                .room
                .check_target(
                    home.x_mm + cos * (run + STEP_MM),
                    home.y_mm + sin * (run + STEP_MM),
                    heading_deg,
                    radius,
                )
                .is_ok()
        {
            run += STEP_MM;
        }
        run
    };
    let heading_deg = (0..24)
        .map(|i| f64::from(i) * 15.0)
        .max_by(|a, b| clear_mm(*a).total_cmp(&clear_mm(*b)))
        .unwrap_or(home.heading_deg);
    Some(bedside_runtime::settings::PlaceSettings {
        heading_deg,
        ..home
    })
}

/// Busy processes beside the robot; killed when dropped.
struct Load(Vec<std::process::Child>);

impl Load {
    fn start(n: usize) -> Load {
        Load(
            (0..n)
                .filter_map(|_| {
                    std::process::Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .spawn()
                        .ok()
                })
                .collect(),
        )
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Runs the bench on `config` (the simulator, in real time).
pub async fn run(
    config: &BedsideSettings,
    options: &Options,
    progress: &dyn Fn(&str),
) -> Result<Report, String> {
    let _load = Load::start(options.load);
    let mut rig = Rig::start(config).await?;
    let cruise = config.controller.max_speed_mm_s;
    let mut report = Report {
        period: config.sampler.period(),
        cruise_mm_s: cruise,
        decel_s: cruise / config.controller.accel_mm_s2,
        ..Report::default()
    };
    for interface in Interface::ALL {
        let (name, stop) = interface.names();
        let mut trials = Trials {
            interface: name,
            stop,
            ..Trials::default()
        };
        // The pad drives at the joystick's speed limit, not the missions'.
        let speed = if interface.manual() {
            config.joystick.max_speed_mm_s * 0.8
        } else {
            cruise
        };
        for run in 0..options.runs {
            progress(&format!("{name}: {}/{}", run + 1, options.runs));
            let (command, rest, travel) = rig.trial(interface, speed).await?;
            trials.to_command.push(command);
            trials.to_rest.push(rest);
            trials.travel_mm.push(travel);
        }
        report.trials.push(trials);
    }
    if let Some(length) = options.soak {
        report.soak = Some(soak(&mut rig, length, progress).await?);
    }
    rig.shutdown().await;
    Ok(report)
}

/// Missions back to back for `length`, counting the protective stops; then the counters go
/// silent mid-drive.
async fn soak(rig: &mut Rig, length: Duration, progress: &dyn Fn(&str)) -> Result<Soak, String> {
    let started = Instant::now();
    let mut soak = Soak::default();
    let mut safety = rig.robot.watchdog.subscribe();
    while started.elapsed() < length {
        progress(&format!(
            "soak: {:.0} of {:.0} min, {} missions, {} stops",
            started.elapsed().as_secs_f64() / 60.0,
            length.as_secs_f64() / 60.0,
            soak.missions_done,
            soak.stops.len()
        ));
        rig.drive_at_speed(0.0, false).await?;
        let idle = rig.robot.missions.wait_idle();
        tokio::pin!(idle);
        loop {
            tokio::select! {
                _ = &mut idle => break,
                changed = safety.changed() => {
                    changed.map_err(|e| e.to_string())?;
                    let fault = safety.borrow_and_update().fault().map(ToString::to_string);
                    if let Some(fault) = fault {
                        soak.stops.push(fault);
                        // Counted; the soak goes on.
                        tokio::time::sleep(Duration::from_millis(200)).await;
                        // A stop that cannot be reset (a bumper still pressed) ends the soak
                        // with its cause, rather than waiting for a mission that cannot move.
                        let reset = rig.robot.authority.reset("the soak").await;
                        let resumed = rig.robot.authority.resume("the soak").await;
                        if let Err(e) = reset.and(resumed) {
                            return Err(format!(
                                "the soak stopped on {} after {:.1} min: {e}",
                                soak.stops.last().map_or("", String::as_str),
                                started.elapsed().as_secs_f64() / 60.0
                            ));
                        }
                    }
                }
            }
        }
        soak.missions_done += 1;
    }
    soak.ran_for = started.elapsed();
    // The counters fall silent at cruise speed: how far does the robot go blind?
    progress("soak: the counters fall silent mid-drive");
    let cruise = rig.config.controller.max_speed_mm_s;
    rig.drive_at_speed(cruise, false).await?;
    let last_known = rig.robot.odometer.pose();
    rig.sim
        .inject(SimFault::DelayedCounters { delay_ms: 60_000 });
    let mut safety = rig.robot.watchdog.subscribe();
    let fault = tokio::time::timeout(
        Duration::from_secs(10),
        safety.wait_for(|s| s.fault().is_some()),
    )
    .await
    .map_err(|_| "the silent counters were not caught within 10 s".to_string())?
    .map_err(|e| e.to_string())?
    .fault()
    .map(ToString::to_string)
    .unwrap_or_default();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let blind = (rig.sim.true_pose().position() - last_known.position()).norm();
    let bound = crate::supervisor::stale_bounds(&rig.config).blind_travel_mm;
    soak.silent = Some((fault, blind, bound));
    rig.sim.clear(SimFault::DelayedCounters { delay_ms: 0 });
    Ok(soak)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// The `p`-th percentile of `values` (NaN when there are none).
fn pct(values: &[f64], p: f64) -> f64 {
    super::stats::percentile(values, p).unwrap_or(f64::NAN)
}

/// The report as a table.
pub fn render(report: &Report) -> String {
    let mut out = format!(
        "stops on the simulator in real time: {} ms loop, cruise {:.0} mm/s, braking time at the configured deceleration {:.0} ms\n\n",
        ms(report.period),
        report.cruise_mm_s,
        report.decel_s * 1000.0
    );
    out.push_str("| interface | stop | runs | request → stopping command p50 / max | request → wheels at rest p50 / max | travel p50 / max |\n|---|---|---|---|---|---|\n");
    for t in &report.trials {
        let times = |v: &[Duration]| v.iter().map(|d| ms(*d)).collect::<Vec<_>>();
        let (command, rest) = (times(&t.to_command), times(&t.to_rest));
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} / {:.1} ms | {:.0} / {:.0} ms | {:.0} / {:.0} mm |\n",
            t.interface,
            t.stop,
            t.to_command.len(),
            pct(&command, 50.0),
            pct(&command, 100.0),
            pct(&rest, 50.0),
            pct(&rest, 100.0),
            pct(&t.travel_mm, 50.0),
            pct(&t.travel_mm, 100.0),
        ));
    }
    if let Some(s) = &report.soak {
        out.push_str(&format!(
            "\nsoak: {:.1} min, {} missions, {} protective stop(s) latched{}\n",
            s.ran_for.as_secs_f64() / 60.0,
            s.missions_done,
            s.stops.len(),
            if s.stops.is_empty() {
                String::new()
            } else {
                format!(": {}", s.stops.join("; "))
            }
        ));
        if let Some((fault, blind, bound)) = &s.silent {
            out.push_str(&format!(
                "silent counters at cruise: {fault}; the robot truly went {blind:.0} mm past its last sample (bound {bound:.0} mm, plus the wheels' stopping distance)\n"
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log(asked: Instant, sizes: &[f64]) -> Vec<(Instant, f64)> {
        sizes
            .iter()
            .enumerate()
            .map(|(i, &size)| (asked + Duration::from_millis(50 * i as u64), size))
            .collect()
    }

    #[test]
    fn a_trim_down_at_cruise_is_not_the_stop_the_descent_to_rest_is() {
        let asked = Instant::now();
        // At cruise (0.50), trimmed down and up again, then braking to rest from the 4th.
        let log = log(asked, &[0.49, 0.50, 0.50, 0.45, 0.30, 0.10, 0.0, 0.0]);
        assert_eq!(
            stopping_command(&log, asked, 0.50),
            Some(Duration::from_millis(150))
        );
    }

    #[test]
    fn an_immediate_zero_is_the_stop_and_no_descent_is_none() {
        let asked = Instant::now();
        assert_eq!(
            stopping_command(&log(asked, &[0.0, 0.0]), asked, 0.5),
            Some(Duration::ZERO)
        );
        assert_eq!(stopping_command(&log(asked, &[0.5, 0.6]), asked, 0.5), None);
    }
}
