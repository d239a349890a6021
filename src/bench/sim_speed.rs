//! `bedside bench sim-speed`: how many times faster than real time the simulator runs missions
//! on a paused clock, in the worlds a user meets — the error-free simulator beside the realistic
//! one (or beside the world `--config` makes, layered as `bedside run --config` layers it) — per
//! wall second and per CPU second, and where a simulated second's CPU time goes.
//!
//! A world runs the real robot (every actor, the mission queue and its store, the control loop,
//! the simulated devices) through a repeating mission script ([`super::timing::mission_script`])
//! for a span of simulated time. The worlds alternate run by run, so that a burst of load on a
//! shared machine hits each alike, and the figures are medians over the runs.
//!
//! The parts are measured by doing them again on their own, on what one more run of the world
//! recorded: the physics by replaying the devices' calls on a copy of the world
//! ([`bedside_sim::WorldLog`], checked to end where the run did, bit for bit), the error
//! sources' share by replaying the same calls on the world without them, the control core by
//! stepping the controller and odometry through the run's loop records (the flight recorder's
//! tap), the timing metrics by recording as many cycles as the loop did. What is left of a run's
//! CPU time is the async shell: the actors, channels and timers, the mission store.
//!
//! [`guard`] is the regression check CI runs: the simulator's CPU time against a fixed
//! reference workload's, in the same process, as a ratio — machines differ, the ratio much less.

use super::timing::mission_script;
use crate::ConfigError;
use crate::backends::{open, start_pose};
use crate::settings::BedsideSettings;
use crate::supervisor::Robot;
use bedside_mission::{MissionEvent, MissionState};
use bedside_runtime::actors::control_thread::process_cpu_time;
use bedside_runtime::controller::{SegmentController, Step};
use bedside_runtime::odometry::Odometry;
use bedside_runtime::pose::Pose;
use bedside_runtime::record_tap::{LoopRecord, record_tap};
use bedside_runtime::timing::{CycleRecord, LoopKind, PHASES, loop_metrics, median};
use bedside_runtime::wheels::WheelPair;
use bedside_sim::{SimHandle, SimWorld};
use std::path::PathBuf;
use std::time::Duration;

/// Issue 30's targets, real time over wall time, median of three runs on a 2-core machine.
pub const ERROR_FREE_TARGET: f64 = 20_000.0;
pub const REALISTIC_TARGET: f64 = 15_000.0;

/// The longest stretch the phase breakdown's instrumented run records (its loop records and the
/// world's calls are kept in memory): the breakdown is per simulated second, so a shorter run
/// gives the same shares.
const PHASE_RUN_LIMIT: Duration = Duration::from_secs(600);

/// How often each replay is timed (the median is taken).
const REPLAYS: usize = 3;

/// One world the bench runs.
#[derive(Debug, Clone)]
pub struct World {
    pub name: String,
    pub config: BedsideSettings,
    /// The target for this world, where it has one (the built-in worlds).
    pub target: Option<f64>,
}

/// The simulator with nothing but the paper's platform: the built-in defaults, hermetic.
pub fn error_free() -> Result<World, ConfigError> {
    Ok(World {
        name: "error-free".into(),
        config: super::hermetic_defaults()?,
        target: Some(ERROR_FREE_TARGET),
    })
}

/// The realistic simulator (`config/sim-realistic.toml`, built in), hermetic.
pub fn realistic() -> Result<World, ConfigError> {
    Ok(World {
        name: "realistic".into(),
        config: super::hermetic(&[super::profiles::REALISTIC])?,
        target: Some(REALISTIC_TARGET),
    })
}

/// The world `files` make, layered exactly as `bedside run --config` layers them (the defaults,
/// each file in order, `BEDSIDE__…` from the environment).
pub fn configured(files: &[PathBuf]) -> Result<World, ConfigError> {
    let name = files
        .iter()
        .map(|f| f.display().to_string())
        .collect::<Vec<_>>()
        .join(" + ");
    Ok(World {
        name,
        config: BedsideSettings::load(files)?,
        target: None,
    })
}

/// What the bench runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Simulated time per run.
    pub simulated: Duration,
    /// Timed runs per world.
    pub runs: usize,
    /// Also measure the phase breakdown (one more run per world, and the replays).
    pub phases: bool,
}

/// One timed run of one world.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub simulated_s: f64,
    pub wall_s: f64,
    /// CPU seconds the process used: on a shared machine the wall time also counts the time the
    /// process waited for a CPU, this does not.
    pub cpu_s: f64,
    /// Of `cpu_s`, the drive itself: from the robot started to its shutdown.
    pub driving_cpu_s: f64,
    pub missions: u64,
    pub samples: u64,
    pub sub_steps: u64,
    /// Where the run ended, exactly: the same in every run of a world, and the same before and
    /// after a change that claims to leave the simulation bit for bit as it was.
    pub end: EndState,
}

impl Run {
    /// Simulated seconds per wall second.
    pub fn per_wall_s(&self) -> f64 {
        self.simulated_s / self.wall_s
    }

    /// Simulated seconds per CPU second.
    pub fn per_cpu_s(&self) -> f64 {
        self.simulated_s / self.cpu_s
    }
}

/// The world at the end of a run: its true pose and counts, printed in full (Rust's shortest
/// round-trip form: two runs printing the same text ended on the same bits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndState {
    pub true_pose: Pose,
    pub counts: WheelPair<i64>,
    pub path_mm: f64,
}

impl EndState {
    fn of(world: &SimWorld) -> Self {
        EndState {
            true_pose: world.true_pose(),
            counts: world.counts(),
            path_mm: world.path_length_mm(),
        }
    }
}

impl std::fmt::Display for EndState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = self.true_pose;
        write!(
            f,
            "true pose ({:?}, {:?}, {:?} rad), counts L {} R {}, path {:?} mm",
            p.x_mm, p.y_mm, p.heading_rad, self.counts.left, self.counts.right, self.path_mm
        )
    }
}

/// CPU microseconds per simulated second of each part of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    /// The world's physics, replayed from the run's log.
    pub physics_us: f64,
    /// Of which the non-systematic error sources (the physics less its replay without them).
    pub error_sources_us: f64,
    /// Controller steps and odometry updates, replayed from the run's loop records.
    pub control_us: f64,
    /// The loop's timing metrics, as many cycles recorded as the loop did.
    pub metrics_us: f64,
    /// The median timed run's CPU per simulated second (what the parts are out of).
    pub total_us: f64,
    pub sub_steps_per_s: f64,
    pub samples_per_s: f64,
    /// Whether the physics replay ended where its run did, bit for bit.
    pub replay_exact: bool,
    /// Controller steps replayed, and of them those whose command differed from the recorded
    /// one (0 unless the replay is wrong).
    pub controller_steps: u64,
    pub controller_mismatches: u64,
}

impl Phases {
    /// The rest of a run: actors, channels, timers, the mission store, the devices' locks.
    pub fn shell_us(&self) -> f64 {
        self.total_us - self.physics_us - self.control_us - self.metrics_us
    }
}

/// Everything measured for one world.
#[derive(Debug, Clone)]
pub struct WorldResult {
    pub world: World,
    pub runs: Vec<Run>,
    pub phases: Option<Phases>,
}

impl WorldResult {
    fn median_of(&self, f: impl Fn(&Run) -> f64) -> f64 {
        median(&self.runs.iter().map(f).collect::<Vec<_>>()).unwrap_or(f64::NAN)
    }

    pub fn per_wall_s(&self) -> f64 {
        self.median_of(Run::per_wall_s)
    }

    pub fn per_cpu_s(&self) -> f64 {
        self.median_of(Run::per_cpu_s)
    }

    /// The lowest and highest of a figure over the runs.
    pub fn range_of(&self, f: impl Fn(&Run) -> f64) -> (f64, f64) {
        let values = || self.runs.iter().map(&f);
        (
            values().fold(f64::INFINITY, f64::min),
            values().fold(f64::NEG_INFINITY, f64::max),
        )
    }

    /// CPU microseconds per simulated second, median over the runs.
    pub fn cpu_us_per_simulated_s(&self) -> f64 {
        self.median_of(|r| r.cpu_s / r.simulated_s * 1e6)
    }

    /// Whether every run ended on the same state (a simulation is deterministic; one that is
    /// not would make every bit-for-bit claim about it meaningless).
    pub fn deterministic(&self) -> bool {
        self.runs.windows(2).all(|w| w[0].end == w[1].end)
    }
}

/// Runs `worlds` alternately, `options.runs` times each, then the phase breakdown of each.
pub fn run(
    worlds: &[World],
    options: Options,
    progress: &dyn Fn(&str),
) -> Result<Vec<WorldResult>, String> {
    let mut results: Vec<WorldResult> = worlds
        .iter()
        .map(|w| WorldResult {
            world: w.clone(),
            runs: Vec::new(),
            phases: None,
        })
        .collect();
    for i in 0..options.runs {
        for result in &mut results {
            progress(&format!("{}: run {}", result.world.name, i + 1));
            result
                .runs
                .push(timed_run(&result.world.config, options.simulated)?);
        }
    }
    if options.phases {
        for result in &mut results {
            progress(&format!("{}: phases", result.world.name));
            let total_us = result.cpu_us_per_simulated_s();
            result.phases = Some(phases(
                &result.world.config,
                options.simulated.min(PHASE_RUN_LIMIT),
                total_us,
            )?);
        }
    }
    Ok(results)
}

/// The configuration a world runs with: the run's own, fitted to a paused clock as `bedside run
/// --fast` fits it (the tokio loop), its missions only the bench's (no startup missions, the
/// queue in memory: a bench must not write into a robot's database).
fn bench_config(config: &BedsideSettings) -> Result<BedsideSettings, String> {
    if !config.backend.uses_sim() || config.backend.uses_hardware() {
        return Err(
            "sim-speed runs the simulator on a paused clock: this configuration uses hardware"
                .into(),
        );
    }
    let mut config = config.clone();
    config.missions.startup.clear();
    config.missions.database = None;
    if config.sampler.loop_kind != LoopKind::Tokio {
        config.sampler.loop_kind = LoopKind::Tokio;
        config.sampler.priority = 0;
        config.sampler.lock_memory = false;
        config.sampler.cpu = None;
    }
    config.validate().map_err(|e| e.to_string())?;
    Ok(config)
}

fn paused_runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .start_paused(true)
        .build()
        .map_err(|e| e.to_string())
}

/// What a run needs from the robot it drives, besides the robot.
struct Driven {
    missions: u64,
    samples: u64,
    simulated_s: f64,
    /// CPU seconds from the robot started to the end of its drive (its start and shutdown not
    /// counted).
    driving_cpu_s: f64,
    end: SimWorld,
}

/// Runs the mission script on `robot` for `simulated` of simulated time, then shuts it down.
async fn drive(robot: Robot, sim: &SimHandle, simulated: Duration) -> Result<Driven, String> {
    let start = tokio::time::Instant::now();
    let cpu0 = process_cpu_time();
    let mut events = robot.missions.subscribe();
    let mut done = 0_u64;
    'script: while start.elapsed() < simulated {
        for mission in mission_script() {
            let id = robot
                .missions
                .submit(mission)
                .await
                .map_err(|e| e.to_string())?;
            loop {
                match events.recv().await {
                    Ok(MissionEvent::Finished(record)) if record.id == id => {
                        if !matches!(record.state, MissionState::Done) {
                            return Err(format!(
                                "mission {} did not complete: {:?}",
                                record.mission, record.state
                            ));
                        }
                        done += 1;
                        break;
                    }
                    Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(e) => return Err(e.to_string()),
                }
            }
            if start.elapsed() >= simulated {
                break 'script;
            }
        }
    }
    let samples = robot.sampler.latest().map_or(0, |s| s.seq);
    let simulated_s = start.elapsed().as_secs_f64();
    let driving_cpu_s = match (cpu0, process_cpu_time()) {
        (Some(a), Some(b)) => (b - a).as_secs_f64(),
        _ => f64::NAN,
    };
    let end = sim.world();
    robot.shutdown().await;
    Ok(Driven {
        missions: done,
        samples,
        simulated_s,
        driving_cpu_s,
        end,
    })
}

/// One timed run: the real robot on the simulator for `simulated`, startup included in the
/// wall and CPU time.
fn timed_run(config: &BedsideSettings, simulated: Duration) -> Result<Run, String> {
    let config = bench_config(config)?;
    let runtime = paused_runtime()?;
    let wall0 = std::time::Instant::now();
    let cpu0 = process_cpu_time();
    let driven = runtime.block_on(async {
        let opened = open(&config).map_err(|e| e.to_string())?;
        let sim = opened.sim.ok_or("sim-speed needs the simulator's motors")?;
        let robot = Robot::start(&config, opened.devices)
            .await
            .map_err(|e| e.to_string())?;
        drive(robot, &sim, simulated).await
    })?;
    let wall_s = wall0.elapsed().as_secs_f64();
    let cpu_s = match (cpu0, process_cpu_time()) {
        (Some(a), Some(b)) => (b - a).as_secs_f64(),
        _ => f64::NAN,
    };
    Ok(Run {
        simulated_s: driven.simulated_s,
        wall_s,
        cpu_s,
        driving_cpu_s: driven.driving_cpu_s,
        missions: driven.missions,
        samples: driven.samples,
        sub_steps: driven.end.sub_steps(),
        end: EndState::of(&driven.end),
    })
}

/// One more run of the world, recording the devices' calls and the loop's records, and the parts
/// done again on their own from what it recorded.
fn phases(config: &BedsideSettings, simulated: Duration, total_us: f64) -> Result<Phases, String> {
    let config = bench_config(config)?;
    let runtime = paused_runtime()?;
    let (log, records, driven) = runtime.block_on(async {
        let opened = open(&config).map_err(|e| e.to_string())?;
        let sim = opened.sim.ok_or("sim-speed needs the simulator's motors")?;
        sim.start_log();
        let slots = (simulated.as_secs_f64() / config.sampler.period().as_secs_f64()) as usize;
        let (tap, mut consumer, _) = record_tap(slots + 1024, tokio::time::Instant::now());
        let robot = Robot::start_recorded(&config, opened.devices, Some(tap))
            .await
            .map_err(|e| e.to_string())?;
        let driven = drive(robot, &sim, simulated).await?;
        let log = sim.take_log().ok_or("the world's log was lost")?;
        let records: Vec<LoopRecord> = std::iter::from_fn(|| consumer.pop().ok()).collect();
        Ok::<_, String>((log, records, driven))
    })?;
    if !log.is_replayable() {
        return Err("the run changed the world in a way its log cannot repeat".into());
    }
    let simulated_s = driven.simulated_s;
    let per_simulated_s = |cpu: Duration| cpu.as_secs_f64() / simulated_s * 1e6;
    let mut replayed = None;
    let physics = cpu_median(|| replayed = Some(log.replay()));
    let replay_exact = replayed
        .as_ref()
        .is_some_and(|w| EndState::of(w) == EndState::of(&driven.end));
    let error_free = cpu_median(|| drop(log.replay_on(log.start().without_error_sources())));
    let mut control = ControlReplay::default();
    let control_cpu = cpu_median(|| control = replay_control(&config, &records));
    let metrics_cpu = cpu_median(|| record_metrics(&config, records.len()));
    let physics_us = per_simulated_s(physics);
    Ok(Phases {
        physics_us,
        error_sources_us: (physics_us - per_simulated_s(error_free)).max(0.0),
        control_us: per_simulated_s(control_cpu),
        metrics_us: per_simulated_s(metrics_cpu),
        total_us,
        sub_steps_per_s: (driven.end.sub_steps() - log.start().sub_steps()) as f64 / simulated_s,
        samples_per_s: driven.samples as f64 / simulated_s,
        replay_exact,
        controller_steps: control.steps,
        controller_mismatches: control.mismatches,
    })
}

/// The median CPU time of [`REPLAYS`] runs of `work`.
fn cpu_median(mut work: impl FnMut()) -> Duration {
    let mut times: Vec<f64> = (0..REPLAYS)
        .map(|_| {
            let before = process_cpu_time();
            work();
            match (before, process_cpu_time()) {
                (Some(a), Some(b)) => (b - a).as_secs_f64(),
                _ => f64::NAN,
            }
        })
        .collect();
    times.retain(|t| !t.is_nan());
    Duration::from_secs_f64(median(&times).unwrap_or(0.0))
}

/// What a control replay did.
#[derive(Debug, Clone, Copy, Default)]
struct ControlReplay {
    steps: u64,
    mismatches: u64,
}

/// Steps a controller through every segment step the loop recorded, each with the counts the
/// loop stepped it with (a new controller for each segment, as the motion stage makes one), and
/// the odometry through every sample: the control core's whole work in the run.
fn replay_control(config: &BedsideSettings, records: &[LoopRecord]) -> ControlReplay {
    let period = config.sampler.period();
    let tolerance = config.navigation.tolerance(&config.platform);
    let params = config
        .controller
        .params(&config.platform, tolerance.position_mm, period);
    let mut odometry = Odometry::new(config.platform.geometry(), start_pose(config));
    let mut replay = ControlReplay::default();
    // The running segment: its serial, its controller and the counts it started from.
    let mut current: Option<(u64, SegmentController, WheelPair<i64>)> = None;
    for record in records {
        std::hint::black_box(odometry.update(record.counts));
        let step = record.step;
        let Some(trace) = step.controller else {
            continue;
        };
        // A segment that finished on this sample before the next one started on it.
        if step.finished_before != 0
            && let Some((serial, controller, start)) = current.as_mut()
            && *serial == step.finished_before
        {
            std::hint::black_box(controller.step(record.counts.since(*start)));
            replay.steps += 1;
        }
        if current
            .as_ref()
            .is_none_or(|(serial, ..)| *serial != trace.serial)
        {
            let start = record.counts.since(trace.counts);
            current = Some((
                trace.serial,
                SegmentController::new(params, trace.tpc),
                start,
            ));
        }
        let Some((_, controller, _)) = current.as_mut() else {
            continue;
        };
        replay.steps += 1;
        let replayed = match controller.step(trace.counts) {
            Step::Drive(command) => Some(command.map(|c| c.fraction().to_bits())),
            Step::Finished(_) => None,
        };
        let recorded = step.command.map(|c| c.map(f64::to_bits));
        if replayed.is_some() && replayed != recorded {
            replay.mismatches += 1;
        }
    }
    replay
}

/// Records `cycles` cycles into a loop's metrics as the control loop records them on a paused
/// clock (every duration zero, every phase reached).
fn record_metrics(config: &BedsideSettings, cycles: usize) {
    let (mut writer, reader) = loop_metrics(LoopKind::Tokio, config.sampler.period());
    let cycle = CycleRecord {
        latency: Some(Duration::ZERO),
        phases: [Some(Duration::ZERO); PHASES],
        ..CycleRecord::default()
    };
    for _ in 0..cycles {
        writer.record(std::hint::black_box(&cycle));
    }
    std::hint::black_box(reader.snapshot());
}

/// The table of speeds, the phase breakdown, the runs' end states and the targets.
pub fn render(options: Options, results: &[WorldResult]) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "machine: {}", super::timing::machine());
    let _ = writeln!(
        out,
        "{} simulated minutes per run, {} run(s) per world (the worlds alternating), medians (lowest–highest)",
        options.simulated.as_secs() / 60,
        options.runs,
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<24} {:>8} {:>9} {:>10}  {:>26}  {:>26}  {:>10}",
        "world",
        "missions",
        "samples",
        "sub-steps",
        "× real time per wall s",
        "× real time per CPU s",
        "CPU µs/s"
    );
    for r in results {
        let (Some(first), (wall_lo, wall_hi), (cpu_lo, cpu_hi)) = (
            r.runs.first(),
            r.range_of(Run::per_wall_s),
            r.range_of(Run::per_cpu_s),
        ) else {
            continue;
        };
        let _ = writeln!(
            out,
            "{:<24} {:>8} {:>9} {:>10}  {:>26}  {:>26}  {:>10.1}",
            r.world.name,
            first.missions,
            first.samples,
            first.sub_steps,
            format!("{:.0} ({:.0}–{:.0})", r.per_wall_s(), wall_lo, wall_hi),
            format!("{:.0} ({:.0}–{:.0})", r.per_cpu_s(), cpu_lo, cpu_hi),
            r.cpu_us_per_simulated_s(),
        );
    }
    if results.iter().any(|r| r.phases.is_some()) {
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "where a simulated second's CPU time goes (µs; each part done again on its own from one more run of the world):"
        );
        let _ = writeln!(
            out,
            "{:<24} {:>8} {:>9} {:>14} {:>9} {:>9} {:>9}  per simulated s",
            "world", "total", "physics", "error sources", "control", "metrics", "shell",
        );
        for r in results {
            let Some(p) = &r.phases else { continue };
            let _ = writeln!(
                out,
                "{:<24} {:>8.1} {:>9.1} {:>14.1} {:>9.2} {:>9.2} {:>9.1}  {:.0} sub-steps ({:.0} ns each), {:.0} samples",
                r.world.name,
                p.total_us,
                p.physics_us,
                p.error_sources_us,
                p.control_us,
                p.metrics_us,
                p.shell_us(),
                p.sub_steps_per_s,
                p.physics_us * 1000.0 / p.sub_steps_per_s.max(1.0),
                p.samples_per_s,
            );
        }
        let _ = writeln!(
            out,
            "physics: the devices' calls on the world replayed; error sources: of the physics, what its replay without them saves; \
             control: controller steps and odometry updates replayed from the loop's records; metrics: the loop's timing \
             metrics, as many cycles recorded; shell: the rest — actors, channels, timers, the mission store"
        );
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "where each world's runs ended (the same bits in every run, and after any change that keeps the simulation as it was):"
    );
    for r in results {
        if let Some(first) = r.runs.first() {
            let _ = writeln!(out, "{}: {}", r.world.name, first.end);
        }
    }
    for line in warnings(results) {
        let _ = writeln!(out, "{line}");
    }
    let _ = writeln!(out);
    for r in results {
        if let Some(target) = r.world.target {
            let factor = r.per_wall_s();
            let _ = writeln!(
                out,
                "target {} ≥ {target:.0}× real time (median over wall time): {factor:.0}× — {}",
                r.world.name,
                if factor >= target { "MET" } else { "MISSED" }
            );
        }
    }
    out
}

/// What would make the figures or their bit-for-bit claims untrustworthy.
fn warnings(results: &[WorldResult]) -> Vec<String> {
    let mut lines = Vec::new();
    for r in results {
        if !r.deterministic() {
            lines.push(format!(
                "WARNING: the runs of {} ended in different states: the simulation is not deterministic",
                r.world.name
            ));
        }
        if let Some(p) = &r.phases {
            if !p.replay_exact {
                lines.push(format!(
                    "WARNING: {}: the physics replay did not end where its run did",
                    r.world.name
                ));
            }
            if p.controller_mismatches > 0 {
                lines.push(format!(
                    "WARNING: {}: {} of {} replayed controller steps gave another command than the loop's",
                    r.world.name, p.controller_mismatches, p.controller_steps
                ));
            }
        }
    }
    lines
}

/// The result of the regression guard.
#[derive(Debug, Clone, PartialEq)]
pub struct Guard {
    /// Each round's simulator CPU time per simulated minute over the reference workload's CPU
    /// time, the two measured one right after the other.
    pub ratios: Vec<f64>,
    /// The simulator's CPU seconds per simulated minute, median over the rounds (reported).
    pub simulator_cpu_s: f64,
    /// The reference workload's CPU seconds, median over the rounds (reported).
    pub reference_cpu_s: f64,
    pub limit: f64,
}

impl Guard {
    /// The median of the rounds' ratios: what the guard checks.
    pub fn ratio(&self) -> f64 {
        median(&self.ratios).unwrap_or(f64::NAN)
    }

    pub fn passed(&self) -> bool {
        self.ratio() <= self.limit
    }
}

/// Simulated time per guard round: long enough that the robot's start is a small part of it.
const GUARD_SIMULATED: Duration = Duration::from_secs(300);
/// Rounds of simulator then reference workload. Each round's ratio is taken from two
/// measurements a few tens of milliseconds apart, so load that comes and goes on a shared
/// machine (another build on the sibling hyperthread) slows both sides of it alike; the median
/// over the rounds leaves out the rounds that load hit on one side only.
pub const GUARD_ROUNDS: usize = 15;
/// The ratio the guard allows, simulator CPU per simulated minute over one reference workload.
/// Measured with the release build on the 2-core development machine, shared with two other
/// engineers' builds (load 1.0–4.2): 24 runs gave medians of 0.53–0.73, 0.61 typically. The limit
/// is 1.5 × the typical ratio, 1.27 × the worst the load gave: a simulator half as fast again
/// fails, the spread between runs does not (docs/book/src/sim-speed.md).
pub const GUARD_LIMIT: f64 = 0.92;

/// Runs the error-free world and the reference workload alternately in this process and
/// compares their CPU times.
pub fn guard(progress: &dyn Fn(&str)) -> Result<Guard, String> {
    let world = error_free().map_err(|e| e.to_string())?;
    let cpu = || process_cpu_time().ok_or("no process CPU clock");
    let (mut ratios, mut simulator, mut reference) = (Vec::new(), Vec::new(), Vec::new());
    for round in 1..=GUARD_ROUNDS {
        progress(&format!("round {round}"));
        let run = timed_run(&world.config, GUARD_SIMULATED)?;
        let before = cpu()?;
        std::hint::black_box(reference_workload());
        let reference_s = (cpu()? - before).as_secs_f64();
        // The drive alone: a robot's start (allocations, the store's first statements) is
        // mostly page faults, whose cost the machine's memory pressure decides more than code.
        let simulator_s = run.driving_cpu_s / (run.simulated_s / 60.0);
        ratios.push(simulator_s / reference_s);
        simulator.push(simulator_s);
        reference.push(reference_s);
    }
    Ok(Guard {
        ratios,
        simulator_cpu_s: median(&simulator).unwrap_or(f64::NAN),
        reference_cpu_s: median(&reference).unwrap_or(f64::NAN),
        limit: GUARD_LIMIT,
    })
}

/// A fixed amount of work of the simulator's kind, built from tokio and std alone, so that no
/// change to bedside makes it faster or slower: the yardstick [`guard`] measures the simulator
/// against. A miniature of a simulated robot: a loop on a paused clock's 50 ms timer steps a
/// two-wheel world (25 exact motor steps and arcs a sample, under a lock) and publishes the
/// counts on a `watch` to a second task that integrates them — the timer wheel, the wake-ups,
/// the channel and the floating-point physics that the real one is made of, so that a machine,
/// or the load on it, that slows one slows the other alike. **Frozen**: changing it changes what
/// [`GUARD_LIMIT`] means (measure it again and say so).
pub fn reference_workload() -> f64 {
    const SAMPLES: u32 = 6000;
    const SUB_STEPS: u32 = 25;
    const PERIOD: Duration = Duration::from_millis(50);
    let Ok(runtime) = paused_runtime() else {
        return f64::NAN;
    };
    runtime.block_on(async {
        let (tx, mut rx) = tokio::sync::watch::channel((0.0_f64, 0.0_f64));
        let integrator = tokio::spawn(async move {
            let (mut x, mut y, mut heading, mut last) = (0.0_f64, 0.0_f64, 0.0_f64, (0.0, 0.0));
            while rx.changed().await.is_ok() {
                let (left, right) = *rx.borrow_and_update();
                let (dl, dr) = (left - last.0, right - last.1);
                last = (left, right);
                let half = (dr - dl) / 600.0 / 2.0;
                let (sin, cos) = (heading + half).sin_cos();
                x += cos * (dl + dr) / 2.0;
                y += sin * (dl + dr) / 2.0;
                heading += 2.0 * half;
            }
            x + y + heading
        });
        let world = std::sync::Mutex::new([(0.0_f64, 0.0_f64); 2]);
        let decay = |tau: f64| (-0.002 / tau).exp_m1();
        let (keep_left, keep_right) = (decay(0.08), decay(0.081));
        let mut deadline = tokio::time::Instant::now();
        let mut timer = std::pin::pin!(tokio::time::sleep_until(deadline));
        let mut pose = (0.0_f64, 0.0_f64, 0.0_f64);
        for sample in 0..SAMPLES {
            deadline += PERIOD;
            timer.as_mut().reset(deadline);
            timer.as_mut().await;
            let command = if sample % 200 < 120 { 4.0 } else { -1.0 };
            let mut wheels = world
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            for _ in 0..SUB_STEPS {
                let mut travel = [0.0; 2];
                for (i, keep) in [keep_left, keep_right].into_iter().enumerate() {
                    let (angle, speed) = &mut wheels[i];
                    let target = command * (1.0 - 0.02 * f64::from(i as u8));
                    let step = target * 0.002 - (*speed - target) * 0.08 * keep;
                    *angle += step;
                    *speed = target + (*speed - target) * (1.0 + keep);
                    travel[i] = step * 57.0;
                }
                let half = (travel[1] - travel[0]) / 600.0 / 2.0;
                let chord = if half.abs() < 1e-9 {
                    (travel[0] + travel[1]) / 2.0
                } else {
                    (travel[0] + travel[1]) / 2.0 * half.sin() / half
                };
                let (sin, cos) = (pose.2 + half).sin_cos();
                pose = (
                    pose.0 + cos * chord,
                    pose.1 + sin * chord,
                    pose.2 + 2.0 * half,
                );
            }
            let counts = (wheels[0].0.floor(), wheels[1].0.floor());
            drop(wheels);
            if tx.send(counts).is_err() {
                break;
            }
        }
        drop(tx);
        integrator.await.unwrap_or(f64::NAN) + pose.0 + pose.1
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(simulated_s: f64, wall_s: f64, cpu_s: f64) -> Run {
        Run {
            simulated_s,
            wall_s,
            cpu_s,
            driving_cpu_s: cpu_s,
            missions: 1,
            samples: 1,
            sub_steps: 1,
            end: EndState {
                true_pose: Pose::new(1.0, 2.0, 0.5),
                counts: WheelPair::new(3, 4),
                path_mm: 5.0,
            },
        }
    }

    #[test]
    fn a_world_reports_medians_and_ranges_over_its_runs() {
        let result = WorldResult {
            world: error_free().unwrap(),
            runs: vec![
                run(3600.0, 0.3, 0.2),
                run(3600.0, 0.9, 0.3),
                run(3600.0, 0.4, 0.4),
            ],
            phases: None,
        };
        assert_eq!(result.per_wall_s(), 9000.0);
        assert_eq!(result.per_cpu_s(), 12000.0);
        assert_eq!(result.range_of(Run::per_wall_s), (4000.0, 12000.0));
        assert!((result.cpu_us_per_simulated_s() - 83.333).abs() < 0.001);
        assert!(result.deterministic());
        let mut differs = result.clone();
        differs.runs[1].end.counts.left += 1;
        assert!(!differs.deterministic());
    }

    #[test]
    fn the_guard_judges_the_median_of_its_rounds_against_its_limit() {
        let guard = |ratios: &[f64]| Guard {
            ratios: ratios.to_vec(),
            simulator_cpu_s: 0.01,
            reference_cpu_s: 0.2,
            limit: GUARD_LIMIT,
        };
        let at = |factor: f64| GUARD_LIMIT * factor;
        // One round hit by load on the simulator's side does not fail it ...
        assert!(guard(&[at(0.8), at(0.9), at(3.0)]).passed());
        // ... a simulator slower in most rounds does.
        assert!(!guard(&[at(0.9), at(1.1), at(1.2)]).passed());
        assert_eq!(guard(&[at(0.5), at(1.0), at(0.7)]).ratio(), at(0.7));
    }

    #[test]
    fn the_reference_workload_does_the_same_work_every_time() {
        let first = reference_workload();
        assert!(first.is_finite() && first != 0.0, "{first}");
        assert_eq!(first.to_bits(), reference_workload().to_bits());
    }

    #[test]
    fn the_rest_of_a_run_is_what_the_replayed_parts_leave() {
        let phases = Phases {
            physics_us: 40.0,
            error_sources_us: 10.0,
            control_us: 2.0,
            metrics_us: 3.0,
            total_us: 100.0,
            sub_steps_per_s: 450.0,
            samples_per_s: 20.0,
            replay_exact: true,
            controller_steps: 10,
            controller_mismatches: 0,
        };
        assert_eq!(phases.shell_us(), 55.0);
    }

    #[test]
    fn the_built_in_worlds_and_a_configured_one_are_layered_as_run_layers_them() {
        let sim = |w: &World| w.config.sim.clone().unwrap();
        assert!(sim(&error_free().unwrap()).castor.is_none());
        assert!(sim(&realistic().unwrap()).castor.is_some());
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("robot.toml");
        std::fs::write(&file, "[sim]\nseed = 7\n").unwrap();
        let world = configured(std::slice::from_ref(&file)).unwrap();
        assert_eq!(sim(&world).seed, 7);
        assert_eq!(world.name, file.display().to_string());
        assert_eq!(world.target, None);
        assert!(
            bench_config(&world.config)
                .unwrap()
                .missions
                .database
                .is_none()
        );
    }
}
