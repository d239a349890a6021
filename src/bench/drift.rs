//! Odometry drift over a day of fetch missions, with and without the home re-localisation (the
//! paper's section V): how far the pose the robot believes in is from the simulator's ground
//! truth after every mission, and at every home fix just before and just after it.
//!
//! Two arms run on the same seeds. *With fixes* keeps the configuration's home policy
//! (`missions.home_every_missions`, `missions.home_after_odometry_mm`): the queue inserts Home
//! missions, which renew the absolute position from the ultrasonic ranges to the home corner.
//! *Without fixes* turns the policy off, so odometry is never corrected. Without fixes the error
//! should grow with the distance driven; with them it should stay bounded by what accumulates
//! between two visits home.
//!
//! Each day runs in-process on a fresh robot in a paused-clock runtime, like [`super::Scenario`],
//! so a simulated day takes seconds and a seed always gives the same day.

mod plot;
mod summary;

pub use plot::write_svg;
pub use summary::{Stats, Verdict, markdown, render};

use crate::backends::open;
use crate::settings::{BedsideSettings, Profile};
use crate::supervisor::Robot;
use bedside_mission::mission::DEFAULT_DESTINATION;
use bedside_mission::{ConfirmBy, Mission, MissionEvent, MissionState};
use bedside_runtime::actors::relocaliser::{FixEvent, FixReport};
use bedside_runtime::pose::Pose;
use bedside_sim::SimHandle;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::broadcast::error::RecvError;

/// What the bench layers over the defaults when no `--config` is given: the accuracy bench's
/// realistic robot, calibrated with UMBmark as a builder would before putting it in service
/// (uncalibrated, its systematic errors take it into the bed or the fridge within a few dozen
/// fetches even with the home fixes: docs/drift).
pub const DEFAULT_PROFILES: &[Profile] = &[
    super::profiles::REALISTIC,
    super::profiles::REALISTIC_UMBMARK,
];

/// Writes `profiles` into `dir` and returns their paths, in order, to load as `--config` files:
/// the run then loads exactly as `bedside run` would, environment included, and the files stay
/// beside the results to reproduce them.
pub fn write_profiles(dir: &Path, profiles: &[Profile]) -> Result<Vec<PathBuf>, DriftError> {
    std::fs::create_dir_all(dir).map_err(|e| DriftError::Io(format!("{}: {e}", dir.display())))?;
    profiles
        .iter()
        .map(|p| {
            // Written under its file name: the profiles' names are repository paths.
            let path = dir.join(Path::new(p.name).file_name().unwrap_or(p.name.as_ref()));
            std::fs::write(&path, p.toml)
                .map_err(|e| DriftError::Io(format!("{}: {e}", path.display())))?;
            Ok(path)
        })
        .collect()
}

/// Whether a day's odometry is renewed at home.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arm {
    WithFixes,
    WithoutFixes,
}

impl Arm {
    pub const BOTH: [Arm; 2] = [Arm::WithFixes, Arm::WithoutFixes];
}

impl std::fmt::Display for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Arm::WithFixes => "with home fixes",
            Arm::WithoutFixes => "without fixes",
        })
    }
}

/// The size of the experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    /// Fetch missions per day (Home missions inserted by the policy come on top).
    pub missions: u32,
    /// Days per arm; day `r` runs on seed `seed + r`.
    pub runs: u32,
    pub seed: u64,
}

/// How long a fetch waits at either end: long enough to be a stop, short so a day runs fast.
pub const LOAD_DWELL_MS: u64 = 100;

/// A mission that has not finished after this much simulated time is stuck: the day fails
/// instead of the simulator running forever.
const MISSION_TIME_LIMIT: Duration = Duration::from_secs(600);

/// Where the believed pose is after a mission.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MissionPoint {
    pub arm: Arm,
    pub run: u32,
    pub seed: u64,
    /// Fetch missions finished so far (0: the start of the day).
    pub mission: u32,
    /// `start`, `fetch`, or `home` (a Home the policy inserted before fetch `mission + 1`).
    pub kind: &'static str,
    pub sim_time_s: f64,
    /// Path length of the robot's centre since the start of the day.
    pub distance_m: f64,
    /// The believed (odometry) pose against the simulator's true pose.
    pub position_error_mm: f64,
    pub heading_error_deg: f64,
}

/// The true error just before and just after a home fix.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FixPoint {
    pub run: u32,
    pub seed: u64,
    /// Fetch missions finished before the fix.
    pub after_mission: u32,
    pub sim_time_s: f64,
    pub before_position_error_mm: f64,
    pub before_heading_error_deg: f64,
    pub after_position_error_mm: f64,
    pub after_heading_error_deg: f64,
    pub max_residual_mm: f64,
}

/// A day that stopped before its last fetch: a mission failed (a bumper touched the bed: drift
/// is what the bench measures, so that is a result, not a broken bench), a fix failed, or a
/// mission never finished. Its points up to there are kept.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EndedDay {
    pub arm: Arm,
    pub run: u32,
    pub seed: u64,
    /// The fetch it stopped in.
    pub mission: u32,
    pub reason: String,
}

/// Every point of every day.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub options: Options,
    pub missions: Vec<MissionPoint>,
    pub fixes: Vec<FixPoint>,
    pub ended: Vec<EndedDay>,
}

/// Why the experiment could not run.
#[derive(Debug, thiserror::Error)]
pub enum DriftError {
    #[error("{0}")]
    Config(String),
    #[error("the robot did not start: {0}")]
    Start(String),
    #[error("{0}")]
    Io(String),
}

/// How far `believed` is from `truth`: distance (mm) and heading (degrees, believed − true).
fn true_error(believed: &Pose, truth: &Pose) -> (f64, f64) {
    let e = truth.error_of(believed);
    (e.distance_mm, e.heading_rad.to_degrees())
}

/// The day's errands: a fetch from every place but home and the destination to the destination,
/// in the order of `[places]`.
pub fn errands(config: &BedsideSettings) -> Result<Vec<Mission>, DriftError> {
    let errands: Vec<Mission> = config
        .places
        .keys()
        .filter(|name| *name != "home" && *name != DEFAULT_DESTINATION)
        .map(|from| Mission::Fetch {
            item: format!("item from {from}").into(),
            from: from.clone(),
            to: None,
        })
        .collect();
    if errands.is_empty() || !config.places.contains_key(DEFAULT_DESTINATION) {
        return Err(DriftError::Config(format!(
            "the drift bench fetches from the places to `{DEFAULT_DESTINATION}`: [places] needs \
             `{DEFAULT_DESTINATION}` and at least one other place besides `home`"
        )));
    }
    Ok(errands)
}

/// The configuration of one day of one arm: the seeds of run `run`, the home policy on or off,
/// short dwells, no startup missions and no database.
pub fn day_config(
    base: &BedsideSettings,
    arm: Arm,
    run: u32,
    seed: u64,
) -> Result<BedsideSettings, DriftError> {
    let mut config = base.clone();
    let sim = config.sim.as_mut().ok_or_else(|| {
        DriftError::Config(
            "the drift bench runs on the simulator: the configuration has no [sim]".into(),
        )
    })?;
    sim.seed = seed.wrapping_add(u64::from(run));
    if let Some(slip) = sim.slip.as_mut() {
        slip.seed = slip.seed.wrapping_add(u64::from(run));
    }
    sim.ranging.seed = sim.ranging.seed.wrapping_add(u64::from(run));
    let missions = &mut config.missions;
    missions.startup.clear();
    missions.database = None;
    missions.confirm = ConfirmBy::Dwell;
    missions.load_dwell_ms = LOAD_DWELL_MS;
    match arm {
        Arm::WithFixes => {
            if missions.home_every_missions == 0 && missions.home_after_odometry_mm <= 0.0 {
                return Err(DriftError::Config(
                    "the home policy is off (missions.home_every_missions = 0 and \
                     missions.home_after_odometry_mm = 0): the arm with fixes would never go home"
                        .into(),
                ));
            }
            if config.ranging.sensors.is_empty() {
                return Err(DriftError::Config(
                    "no range finders in [ranging]: a home mission could not re-localise".into(),
                ));
            }
        }
        Arm::WithoutFixes => {
            missions.home_every_missions = 0;
            missions.home_after_odometry_mm = 0.0;
        }
    }
    config
        .validate()
        .map_err(|e| DriftError::Config(e.to_string()))?;
    Ok(config)
}

/// Runs both arms on `options.runs` seeds; `progress` is called before each day.
pub fn run(
    base: &BedsideSettings,
    options: Options,
    progress: &dyn Fn(&str),
) -> Result<Report, DriftError> {
    let errands = errands(base)?;
    let mut report = Report {
        options,
        missions: Vec::new(),
        fixes: Vec::new(),
        ended: Vec::new(),
    };
    for run in 0..options.runs {
        for arm in Arm::BOTH {
            let seed = options.seed.wrapping_add(u64::from(run));
            progress(&format!("{arm}, seed {seed}"));
            let config = day_config(base, arm, run, options.seed)?;
            let day = Day { arm, run, seed };
            let log = day.run(&config, &errands, options.missions)?;
            report.missions.extend(log.missions);
            report.fixes.extend(log.fixes);
            report.ended.extend(log.ended);
        }
    }
    Ok(report)
}

/// One day of one arm.
#[derive(Debug, Clone, Copy)]
struct Day {
    arm: Arm,
    run: u32,
    seed: u64,
}

/// What one day recorded.
#[derive(Debug, Default)]
struct DayLog {
    missions: Vec<MissionPoint>,
    fixes: Vec<FixPoint>,
    ended: Option<EndedDay>,
}

impl Day {
    fn ended(&self, mission: u32, reason: String) -> EndedDay {
        EndedDay {
            arm: self.arm,
            run: self.run,
            seed: self.seed,
            mission,
            reason,
        }
    }

    /// Drives `missions` fetches, cycling through `errands`, on a fresh robot in a fresh
    /// paused-clock runtime.
    fn run(
        &self,
        config: &BedsideSettings,
        errands: &[Mission],
        missions: u32,
    ) -> Result<DayLog, DriftError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build()
            .map_err(|e| DriftError::Start(e.to_string()))?;
        runtime.block_on(async {
            let opened = open(config).map_err(|e| DriftError::Start(e.to_string()))?;
            let sim = opened
                .sim
                .ok_or_else(|| DriftError::Start("the drift bench needs the simulator".into()))?;
            let robot = Robot::start(config, opened.devices)
                .await
                .map_err(|e| DriftError::Start(e.to_string()))?;
            let log = self.record(&robot, &sim, errands, missions).await;
            robot.shutdown().await;
            Ok(log)
        })
    }

    async fn record(
        &self,
        robot: &Robot,
        sim: &SimHandle,
        errands: &[Mission],
        missions: u32,
    ) -> DayLog {
        let mut events = robot.missions.subscribe();
        let mut fix_events = robot.relocaliser.subscribe();
        let start = tokio::time::Instant::now();
        let point = |mission: u32, kind: &'static str| {
            let (position_error_mm, heading_error_deg) =
                true_error(&robot.odometer.pose(), &sim.true_pose());
            MissionPoint {
                arm: self.arm,
                run: self.run,
                seed: self.seed,
                mission,
                kind,
                sim_time_s: start.elapsed().as_secs_f64(),
                distance_m: sim.path_length_mm() / 1000.0,
                position_error_mm,
                heading_error_deg,
            }
        };
        let fix_point = |after_mission: u32, r: &FixReport| {
            // The robot is at rest while it ranges: the truth now is the truth at the fix.
            let truth = sim.true_pose();
            let before = true_error(&r.before, &truth);
            let after = true_error(&r.after, &truth);
            FixPoint {
                run: self.run,
                seed: self.seed,
                after_mission,
                sim_time_s: start.elapsed().as_secs_f64(),
                before_position_error_mm: before.0,
                before_heading_error_deg: before.1,
                after_position_error_mm: after.0,
                after_heading_error_deg: after.1,
                max_residual_mm: r.max_residual_mm,
            }
        };
        let mut log = DayLog {
            missions: vec![point(0, "start")],
            ..DayLog::default()
        };
        for (index, errand) in (1..=missions).zip(errands.iter().cycle()) {
            let id = match robot.missions.submit(errand.clone()).await {
                Ok(id) => id,
                Err(e) => {
                    log.ended = Some(self.ended(index, format!("{errand} refused: {e}")));
                    return log;
                }
            };
            let finished = async {
                loop {
                    tokio::select! {
                        // A fix is announced before its Home mission finishes: take it first.
                        biased;
                        fix = fix_events.recv() => match fix {
                            Ok(FixEvent::Succeeded(r)) => log.fixes.push(fix_point(index - 1, &r)),
                            Ok(FixEvent::Failed { reason } | FixEvent::Interrupted { reason }) => {
                                return Err(format!("the home fix failed: {reason}"));
                            }
                            Ok(FixEvent::Started) | Err(RecvError::Lagged(_)) => {}
                            Err(RecvError::Closed) => return Err("the relocaliser stopped".into()),
                        },
                        event = events.recv() => match event {
                            Ok(MissionEvent::Finished(record)) => {
                                if record.state != MissionState::Done {
                                    return Err(format!("{}: {:?}", record.mission, record.state));
                                }
                                if record.id == id {
                                    log.missions.push(point(index, "fetch"));
                                    return Ok(());
                                }
                                let kind = if record.mission == Mission::Home { "home" } else { "other" };
                                log.missions.push(point(index - 1, kind));
                            }
                            Ok(MissionEvent::Paused { reason }) => {
                                return Err(format!("the queue paused: {reason}"));
                            }
                            Ok(_) => {}
                            // A lost Finished would leave the day waiting for ever.
                            Err(RecvError::Lagged(n)) => {
                                return Err(format!("{n} mission events were missed"));
                            }
                            Err(RecvError::Closed) => return Err("the mission queue stopped".into()),
                        },
                    }
                }
            };
            let reason = match tokio::time::timeout(MISSION_TIME_LIMIT, finished).await {
                Ok(Ok(())) => continue,
                Ok(Err(reason)) => reason,
                Err(_) => format!(
                    "not finished after {} s of simulated time",
                    MISSION_TIME_LIMIT.as_secs()
                ),
            };
            log.ended = Some(self.ended(index, reason));
            break;
        }
        log
    }
}

/// Writes `drift-missions.csv`, `drift-fixes.csv` and `drift.svg` into `out`; returns the paths.
pub fn write_outputs(out: &Path, report: &Report) -> Result<Vec<PathBuf>, DriftError> {
    std::fs::create_dir_all(out).map_err(|e| DriftError::Io(format!("{}: {e}", out.display())))?;
    let missions = out.join("drift-missions.csv");
    write_csv(&missions, &report.missions)?;
    let fixes = out.join("drift-fixes.csv");
    write_csv(&fixes, &report.fixes)?;
    let svg = out.join("drift.svg");
    write_svg(&svg, report)?;
    Ok(vec![missions, fixes, svg])
}

fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<(), DriftError> {
    let fail = |e: &dyn std::fmt::Display| DriftError::Io(format!("{}: {e}", path.display()));
    let mut writer = csv::Writer::from_path(path).map_err(|e| fail(&e))?;
    for row in rows {
        writer.serialize(row).map_err(|e| fail(&e))?;
    }
    writer.flush().map_err(|e| fail(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> BedsideSettings {
        super::super::hermetic_defaults().expect("defaults")
    }

    #[test]
    fn errands_fetch_from_every_place_but_home_and_the_bedside() {
        let froms: Vec<String> = errands(&base())
            .unwrap()
            .into_iter()
            .map(|m| match m {
                Mission::Fetch { from, to: None, .. } => from,
                other => panic!("not a fetch to the bedside: {other}"),
            })
            .collect();
        assert_eq!(froms, ["door", "fridge", "shelf"]);
        let mut lonely = base();
        lonely
            .places
            .retain(|name, _| name == "home" || name == "bedside");
        assert!(matches!(errands(&lonely), Err(DriftError::Config(_))));
    }

    #[test]
    fn a_day_varies_every_seed_by_its_run_and_the_arm_without_fixes_never_goes_home() {
        let mut base = base();
        base.sim.as_mut().unwrap().slip = Some(bedside_sim::SlipSettings {
            stddev: 0.01,
            seed: 11,
        });
        let with = day_config(&base, Arm::WithFixes, 3, 100).unwrap();
        let sim = with.sim.as_ref().unwrap();
        assert_eq!(sim.seed, 103);
        assert_eq!(sim.slip.unwrap().seed, 14);
        assert_eq!(
            sim.ranging.seed,
            base.sim.as_ref().unwrap().ranging.seed + 3
        );
        assert_eq!(
            with.missions.home_every_missions, 4,
            "the config's policy is kept"
        );
        assert_eq!(with.missions.load_dwell_ms, LOAD_DWELL_MS);
        assert!(with.missions.startup.is_empty());
        let without = day_config(&base, Arm::WithoutFixes, 3, 100).unwrap();
        assert_eq!(without.missions.home_every_missions, 0);
        assert_eq!(without.missions.home_after_odometry_mm, 0.0);
        assert_eq!(without.sim, with.sim, "both arms on the same seeds");
    }

    #[test]
    fn the_arm_with_fixes_refuses_a_configuration_that_never_goes_home() {
        let mut base = base();
        base.missions.home_every_missions = 0;
        base.missions.home_after_odometry_mm = 0.0;
        let e = day_config(&base, Arm::WithFixes, 0, 1).unwrap_err();
        assert!(e.to_string().contains("home policy is off"), "{e}");
        let mut deaf = super::super::hermetic_defaults().unwrap();
        deaf.ranging.sensors.clear();
        let e = day_config(&deaf, Arm::WithFixes, 0, 1).unwrap_err();
        assert!(e.to_string().contains("no range finders"), "{e}");
    }

    #[test]
    fn the_default_profiles_load_as_files_with_the_errors_they_name() {
        let dir = tempfile::tempdir().unwrap();
        let files = write_profiles(dir.path(), DEFAULT_PROFILES).unwrap();
        let env = config::Environment::with_prefix(crate::settings::ENV_PREFIX)
            .source(Some(std::collections::HashMap::new()));
        let config = BedsideSettings::load_with_env(&files, env).unwrap();
        let sim = config.sim.unwrap();
        assert!(sim.traction.is_some() && sim.tyre.is_some() && sim.floor.is_some());
        assert!(files[0].ends_with("sim-realistic.toml"), "{files:?}");
        assert!(config.platform.left_wheel_scale < 1.0, "calibrated");
    }
}
