//! Benchmarks run on the simulator with a paused clock: the harness that drives a scenario and
//! records its trace, and the experiments built on it.

pub mod accuracy;
pub mod board_read;
pub mod cyclictest;
pub mod drift;
pub mod gains;
pub mod parallel;
pub mod plots;
pub mod profiles;
pub mod recording;
pub mod sim_speed;
pub mod stats;
pub mod stops;
pub mod table;
pub mod timing;

use crate::backends::open;
use crate::settings::BedsideSettings;
use crate::supervisor::Robot;
use bedside_runtime::actors::navigator::Navigator;
use bedside_runtime::planner::{Goal, PlanOptions, plan_with};
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::PlaceSettings;
use bedside_runtime::timing::LoopKind;
use serde::Serialize;

/// The built-in defaults with the process environment ignored: a benchmark must measure the
/// same thing wherever it runs.
pub fn hermetic_defaults() -> Result<BedsideSettings, crate::ConfigError> {
    hermetic(&[])
}

/// The built-in defaults with compiled-in `profiles` over them, the environment ignored.
pub fn hermetic(
    profiles: &[crate::settings::Profile],
) -> Result<BedsideSettings, crate::ConfigError> {
    let env = config::Environment::with_prefix(crate::settings::ENV_PREFIX)
        .source(Some(std::collections::HashMap::new()));
    BedsideSettings::load_with_profiles_and_env(profiles, &[], env)
}

/// What to drive: a configuration (room, controller, simulated mechanics), where the robot starts
/// and the goals it drives to, each planned from the odometry pose reached.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub config: BedsideSettings,
    pub start: Pose,
    pub goals: Vec<Goal>,
    pub strategy: Strategy,
}

/// How the goals are driven, to measure what each part of the navigation contributes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// One plan through every goal made at the start, executed as it is: the controller and the
    /// planner's cumulative targets alone.
    OnePlan(PlanOptions),
    /// The runtime's navigation: each goal planned from the odometry pose reached, then at most
    /// this many correction moves at the end (`[navigation]` tolerances).
    GoalByGoal { corrections: u32 },
}

impl Strategy {
    /// What `bedside run` does.
    pub const RUNTIME: Strategy = Strategy::GoalByGoal { corrections: 2 };
    /// The controller on its own: one plan, no correction.
    pub const CONTROLLER_ONLY: Strategy = Strategy::OnePlan(PlanOptions {
        split_rotations: true,
        reverse_where_shorter: false,
    });
}

/// One sample of a drive: path length of the centre point, the odometry pose and the true one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TracePoint {
    pub path_mm: f64,
    pub odometry: Pose,
    pub truth: Pose,
}

/// A recorded drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    pub points: Vec<TracePoint>,
    /// Poses when the drive ended (the robot at rest).
    pub odometry: Pose,
    pub truth: Pose,
    pub corrections: u32,
}

/// Why a scenario could not be driven.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("invalid scenario configuration: {0}")]
    Config(#[from] crate::ConfigError),
    #[error("{0}")]
    Start(String),
    #[error("the drive failed: {0}")]
    Drive(String),
}

impl Scenario {
    /// Drives the scenario on a fresh robot in a fresh paused-clock runtime.
    pub fn run(&self) -> Result<Trace, ScenarioError> {
        let mut config = self.config.clone();
        config.places.insert(
            "home".into(),
            PlaceSettings {
                x_mm: self.start.x_mm,
                y_mm: self.start.y_mm,
                heading_deg: self.start.heading_deg(),
            },
        );
        config.missions.startup.clear();
        if let Some(sim) = config.sim.as_mut() {
            sim.start = None;
        }
        // A scenario's start is its "home" but no corner is in view there: the benchmarks drive
        // on odometry alone, with no range finders.
        config.ranging.sensors.clear();
        // A paused clock only moves when every task waits, and a sampler thread sleeping on the
        // machine's clock never does: the same cycle runs as a tokio task instead, as with
        // `bedside run --fast` (a robot's profile may ask for the dedicated thread).
        if config.sampler.loop_kind != LoopKind::Tokio {
            config.sampler.loop_kind = LoopKind::Tokio;
            config.sampler.priority = 0;
            config.sampler.lock_memory = false;
            config.sampler.cpu = None;
        }
        config.validate()?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build()
            .map_err(|e| ScenarioError::Start(e.to_string()))?;
        runtime.block_on(drive(&config, &self.goals, self.strategy))
    }
}

async fn drive(
    config: &BedsideSettings,
    goals: &[Goal],
    strategy: Strategy,
) -> Result<Trace, ScenarioError> {
    let opened = open(config).map_err(|e| ScenarioError::Start(e.to_string()))?;
    let sim = opened
        .sim
        .ok_or_else(|| ScenarioError::Start("benchmarks need the simulator".into()))?;
    let robot = Robot::start(config, opened.devices)
        .await
        .map_err(|e| ScenarioError::Start(e.to_string()))?;
    let mut tolerance = config.navigation.tolerance(&config.platform);
    let navigator = Navigator {
        geometry: config.platform.geometry(),
        plans: robot.plans.clone(),
        odometer: robot.odometer.clone(),
        tolerance,
        longest_leg_mm: config.room.diagonal_mm(),
    };
    let mut estimates = robot.odometer.subscribe();
    let mut points = Vec::new();
    let driving = async {
        match strategy {
            Strategy::OnePlan(options) => {
                let plan = plan_with(
                    &navigator.geometry,
                    options,
                    navigator.odometer.pose(),
                    goals,
                )
                .map_err(|e| bedside_runtime::actors::motion::MotionError::Plan(e.to_string()))?;
                navigator.plans.execute(plan).await.map(|_| 0)
            }
            Strategy::GoalByGoal { corrections } => {
                tolerance.max_corrections = corrections;
                let navigator = Navigator {
                    tolerance,
                    ..navigator.clone()
                };
                navigator.drive(goals).await.map(|o| o.corrections)
            }
        }
    };
    let result = {
        tokio::pin!(driving);
        loop {
            tokio::select! {
                result = &mut driving => break result,
                changed = estimates.changed() => {
                    if changed.is_err() { break Err(bedside_runtime::actors::motion::MotionError::Stopped); }
                    let odometry = estimates.borrow_and_update().pose;
                    points.push(TracePoint { path_mm: sim.path_length_mm(), odometry, truth: sim.true_pose() });
                }
            }
        }
    };
    let trace = Trace {
        points,
        odometry: robot.odometer.pose(),
        truth: sim.true_pose(),
        corrections: result.as_ref().map_or(0, |c| *c),
    };
    robot.shutdown().await;
    result.map_err(|e| ScenarioError::Drive(e.to_string()))?;
    Ok(trace)
}
