//! `bedside`: run the robot, check a configuration, and talk to a running robot.

mod remote;
mod signals;

use bedside::report::{self, MissionReport};
use bedside::{BedsideConfig, ConfigError, Robot, api};
use bedside_mission::{MissionEvent, MissionId, MissionState, QueueState};
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::actors::relocaliser::FixEvent;
use bedside_runtime::mode::Mode;
use bedside_runtime::timing::LoopKind;
use clap::{Parser, Subcommand};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;
use tokio::sync::broadcast::error::RecvError;

#[derive(Parser)]
#[command(
    name = "bedside",
    version,
    about = "Control runtime for the mobile base of a nursing robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the robot: queue the startup missions and carry them out.
    Run {
        /// Configuration profile layered over the built-in defaults; repeat to layer several
        /// (e.g. the robot's profile, then its calibration).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Simulator only: run on a paused clock, as fast as the machine can.
        #[arg(long, conflicts_with = "serve")]
        fast: bool,
        /// Write every CAN frame sent and received to FILE in candump's log format.
        #[arg(long, value_name = "FILE")]
        can_log: Option<PathBuf>,
        /// Serve the API and keep running (until SIGINT or SIGTERM) to carry out the missions
        /// it is given; without it the run ends when the startup missions are done.
        #[arg(long)]
        serve: bool,
    },
    /// Missions of a running robot (through its API).
    Mission {
        #[command(subcommand)]
        command: remote::MissionCommand,
        #[command(flatten)]
        target: remote::Target,
    },
    /// Pause or resume a running robot's queue.
    Queue {
        #[command(subcommand)]
        command: remote::QueueCommand,
        #[command(flatten)]
        target: remote::Target,
    },
    /// Confirm a running robot's pose.
    Pose {
        #[command(subcommand)]
        command: remote::PoseCommand,
        #[command(flatten)]
        target: remote::Target,
    },
    /// A running robot's pose, queue, motion, speeds, fault and active mission.
    Status {
        #[command(flatten)]
        target: remote::Target,
    },
    /// Emergency stop a running robot: the motors stop and a fault is latched.
    Estop {
        #[arg(long)]
        reason: Option<String>,
        #[command(flatten)]
        target: remote::Target,
    },
    /// Clear a running robot's latched fault, if its cause has gone.
    Reset {
        #[command(flatten)]
        target: remote::Target,
    },
    /// Tell a running robot it is at home now: it re-localises against the home corner (after
    /// being steered home when lost).
    AtHome {
        #[command(flatten)]
        target: remote::Target,
    },
    /// Give a running robot's manual (joystick) control back to its missions.
    Release {
        #[command(flatten)]
        target: remote::Target,
    },
    /// Joystick tools.
    Joystick {
        #[command(subcommand)]
        command: JoystickCommand,
    },
    /// Emulate motor drives on a CAN interface, with the simulator's physics behind them.
    Emulate {
        #[command(subcommand)]
        drive: bedside::emulate::EmulateCommand,
    },
    /// Configuration tools.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Benchmarks on the simulator.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Calibration procedures.
    Calibrate {
        #[command(subcommand)]
        command: CalibrateCommand,
    },
    /// Drive the motor outputs to zero and disable them, starting nothing else: the systemd
    /// unit's ExecStopPost, for the ways out (a kill, an abort) that skip the runtime's own stop.
    OutputsOff {
        #[arg(long)]
        config: Vec<PathBuf>,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// The paper's accuracy experiments as a Monte Carlo bench of one robot: every experiment
    /// run N times with different seeds per controller and setup; table, CSV, JSON, Markdown and
    /// SVG plots. Exits 1 if the cross-coupled PI controller misses a target, 2 on bad
    /// configuration.
    Accuracy {
        /// Configuration profile layered over the built-in defaults, as for `run` (environment
        /// `BEDSIDE__…` overrides apply too); repeat to layer several. Without it the bench's
        /// default profiles are layered (`DEFAULT_PROFILES` in src/bench/accuracy.rs).
        #[arg(long, value_name = "FILE")]
        config: Vec<PathBuf>,
        /// Runs per experiment, controller and setup [default: 100, or 20 with --quick].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
        runs: Option<u32>,
        /// Seed of run 0 (run i uses sim.seed = S + i) [default: the configuration's sim.seed].
        #[arg(long, value_name = "S")]
        seed: Option<u64>,
        /// CI mode: fewer runs, no plots.
        #[arg(long)]
        quick: bool,
        /// Threads to spread the runs over [default: the available cores].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
        jobs: Option<u32>,
        /// Where to write accuracy.csv, accuracy.json and the plots.
        #[arg(long, default_value = "target/bench-accuracy")]
        out: PathBuf,
        /// Also write the table as a Markdown document (with the command that made it).
        #[arg(long, value_name = "FILE")]
        markdown: Option<PathBuf>,
    },
    /// The gain sweep the defaults were chosen from (cross-coupled PI and independent loops).
    Gains {
        /// Sample period in milliseconds (the settings are physical: the same grid at any period).
        #[arg(long, default_value_t = 50)]
        period_ms: u64,
    },
    /// The control loop on the wall clock: lateness, sample → command latency and CPU of both
    /// loop implementations, idle and with a CPU hog on the other core.
    Timing {
        /// Sample period: `50ms` (the paper) or `1ms` (a modern drive), any whole milliseconds.
        #[arg(long, default_value = "50ms", value_parser = parse_period)]
        period: std::time::Duration,
        /// Measured seconds per run.
        #[arg(long, default_value_t = 5.0, value_parser = parse_seconds)]
        seconds: f64,
        /// Runs per implementation and condition (the figures are medians over them).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
        runs: u32,
        /// SCHED_FIFO priority of the dedicated thread (0: normal scheduling; needs
        /// CAP_SYS_NICE, falls back with a warning).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
        priority: u8,
        /// The dedicated thread wakes this many µs before each deadline, then sleeps the rest
        /// (`[sampler] wake_ahead_us`; 0: straight to the deadline). Less than the period.
        #[arg(long, default_value_t = 0)]
        wake_ahead_us: u64,
    },
    /// How many times faster than real time the simulator runs an hour of missions (paused clock).
    SimSpeed {
        /// Simulated minutes of missions.
        #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u64).range(1..=1440))]
        minutes: u64,
    },
    /// Odometry drift over a day of fetch missions, with and without the home re-localisation:
    /// the true pose error after each mission and before and after each fix; table, CSV, SVG.
    /// Exits 1 if the p95 error at the day's end with fixes is over 10 mm.
    Drift {
        /// Profiles layered over the built-in defaults as `run` loads them (repeatable);
        /// without it, the bench's default profiles (mechanical errors and slip).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Fetch missions a day (default 50; 16 with --quick).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1000))]
        missions: Option<u32>,
        /// Days per arm, on seeds S, S+1, … (default 10; 2 with --quick).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=200))]
        runs: Option<u32>,
        /// First seed S (default: the configuration's `sim.seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// Where to write the CSVs, the plot and the default profiles used.
        #[arg(long, default_value = "target/bench-drift")]
        out: PathBuf,
        /// Also write the tables and the command as a Markdown page (e.g. docs/drift/README.md).
        #[arg(long, value_name = "FILE")]
        markdown: Option<PathBuf>,
        /// CI mode: a short day on two seeds.
        #[arg(long)]
        quick: bool,
    },
}

/// `50ms`, `1ms` or a bare number of milliseconds, 1 to 1000 (what `[sampler] period_ms` allows).
fn parse_period(text: &str) -> Result<std::time::Duration, String> {
    let digits = text.trim().strip_suffix("ms").unwrap_or(text.trim());
    match digits.parse::<u64>() {
        Ok(ms) if (1..=1000).contains(&ms) => Ok(std::time::Duration::from_millis(ms)),
        _ => Err(format!(
            "`{text}` is not a period: expected whole milliseconds from 1 to 1000, e.g. 50ms or 1ms"
        )),
    }
}

fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && (0.5..=3600.0).contains(&s) => Ok(s),
        _ => Err(format!("`{text}`: expected seconds from 0.5 to 3600")),
    }
}

#[derive(Subcommand)]
enum JoystickCommand {
    /// Record a real joystick's events as JSON lines (the format the `script` joystick backend
    /// and the tests replay), until the device goes away or Ctrl-C.
    Record {
        /// Configuration profile (its `[joystick]` names the device and the codes).
        #[arg(long)]
        config: Vec<PathBuf>,
        /// Input device, e.g. /dev/input/event3 (overrides `joystick.device`).
        #[arg(long)]
        device: Option<String>,
        /// Write the recording here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// UMBmark: the bidirectional square test; writes odometry corrections as a config profile.
    Umbmark(bedside::calibrate::UmbmarkArgs),
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate configuration files (layered as `run` would, in order) and print what they
    /// resolve to.
    Check {
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

/// Prints a line to stdout, ignoring a closed pipe (`bedside run | head` must not panic the
/// process that drives the motors).
#[macro_export]
macro_rules! say {
    () => { say!("") };
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// Exit codes: 0 all missions done, 1 a mission failed or the runtime broke, 2 bad configuration,
/// 130 stopped by a signal.
const EXIT_FAILED: u8 = 1;
const EXIT_CONFIG: u8 = 2;
const EXIT_SIGNAL: u8 = 130;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Config {
            command: ConfigCommand::Check { files },
        } => match BedsideConfig::load(&files) {
            Ok(config) => {
                let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
                say!("{}: valid\n\n{}", names.join(" + "), config.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => config_error(&e),
        },
        Command::Emulate { drive } => bedside::emulate::main(drive),
        Command::OutputsOff { config } => match BedsideConfig::load(&config) {
            Ok(config) => {
                let failures = bedside::backends::outputs_off(&config);
                for e in &failures {
                    eprintln!("bedside: {e}");
                }
                if failures.is_empty() {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(EXIT_FAILED)
                }
            }
            Err(e) => config_error(&e),
        },
        Command::Bench {
            command:
                BenchCommand::Accuracy {
                    config,
                    runs,
                    seed,
                    quick,
                    jobs,
                    out,
                    markdown,
                },
        } => bench_accuracy(AccuracyArgs {
            config,
            runs,
            seed,
            quick,
            jobs,
            out,
            markdown,
        }),
        Command::Bench {
            command: BenchCommand::Gains { period_ms },
        } => bench_gains(period_ms),
        Command::Bench {
            command:
                BenchCommand::Timing {
                    period,
                    seconds,
                    runs,
                    priority,
                    wake_ahead_us,
                },
        } => bench_timing(bedside::bench::timing::Options {
            period,
            seconds,
            runs: runs as usize,
            priority,
            wake_ahead_us,
        }),
        Command::Bench {
            command: BenchCommand::SimSpeed { minutes },
        } => bench_sim_speed(std::time::Duration::from_secs(minutes * 60)),
        Command::Bench {
            command:
                BenchCommand::Drift {
                    config,
                    missions,
                    runs,
                    seed,
                    out,
                    markdown,
                    quick,
                },
        } => bench_drift(
            &config,
            (missions, runs, seed),
            &out,
            markdown.as_deref(),
            quick,
        ),
        Command::Calibrate {
            command: CalibrateCommand::Umbmark(args),
        } => match bedside::calibrate::umbmark(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(bedside::calibrate::CalibrateError::Config(e)) => config_error(&e),
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(EXIT_FAILED)
            }
        },
        Command::Mission { command, target } => {
            remote::run(&target, remote::Call::Mission(command))
        }
        Command::Queue { command, target } => remote::run(&target, remote::Call::Queue(command)),
        Command::Pose { command, target } => remote::run(&target, remote::Call::Pose(command)),
        Command::Status { target } => remote::run(&target, remote::Call::Status),
        Command::Estop { reason, target } => remote::run(&target, remote::Call::Estop { reason }),
        Command::Reset { target } => remote::run(&target, remote::Call::Reset),
        Command::AtHome { target } => remote::run(&target, remote::Call::AtHome),
        Command::Release { target } => remote::run(&target, remote::Call::ReleaseManual),
        Command::Joystick {
            command:
                JoystickCommand::Record {
                    config,
                    device,
                    out,
                },
        } => record_joystick(&config, device, out.as_deref()),
        Command::Run {
            config,
            fast,
            serve,
            can_log,
        } => {
            let mut config = match BedsideConfig::load(&config) {
                Ok(config) => config,
                Err(e) => return config_error(&e),
            };
            if fast && !config.backend.uses_sim() {
                eprintln!(
                    "--fast runs the simulator on a paused clock; this configuration uses no simulator"
                );
                return ExitCode::from(EXIT_CONFIG);
            }
            if fast && config.backend.uses_hardware() {
                eprintln!("--fast runs on a paused clock; a hardware backend needs real time");
                return ExitCode::from(EXIT_CONFIG);
            }
            if fast && config.sampler.loop_kind != LoopKind::Tokio {
                // A paused clock only moves when every task waits; a thread sleeping on the
                // machine's clock would not. The same cycle runs as a tokio task instead.
                eprintln!(
                    "--fast runs on a paused clock: sampler.loop = \"{}\" is replaced by \"tokio\" for this run",
                    config.sampler.loop_kind
                );
                config.sampler.loop_kind = LoopKind::Tokio;
                config.sampler.priority = 0;
                config.sampler.lock_memory = false;
                config.sampler.cpu = None;
            }
            let runtime = if fast {
                // A paused clock jumps to the next timer whenever every task waits: simulated
                // time runs as fast as the machine can compute it, and deterministically.
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .start_paused(true)
                    .build()
            } else {
                tokio::runtime::Builder::new_multi_thread()
                    .enable_all()
                    .build()
            };
            match runtime {
                Ok(runtime) => runtime.block_on(run(config, serve, can_log)),
                Err(e) => {
                    eprintln!("cannot start the async runtime: {e}");
                    ExitCode::from(EXIT_FAILED)
                }
            }
        }
    }
}

/// `bench accuracy`'s arguments.
struct AccuracyArgs {
    config: Vec<PathBuf>,
    runs: Option<u32>,
    seed: Option<u64>,
    quick: bool,
    jobs: Option<u32>,
    out: PathBuf,
    markdown: Option<PathBuf>,
}

/// Runs the accuracy benchmark on the layered configuration; exits 2 if it is invalid, 1 if the
/// PI controller misses a target (each miss printed with its value and target), so CI notices a
/// regression.
fn bench_accuracy(args: AccuracyArgs) -> ExitCode {
    use bedside::bench::{accuracy, table};
    let profiles = if args.config.is_empty() {
        accuracy::DEFAULT_PROFILES
    } else {
        &[]
    };
    let files = &args.config;
    let base = match BedsideConfig::load_with_profiles(profiles, files) {
        Ok(config) => config,
        Err(e) => return config_error(&e),
    };
    if let Err(e) = accuracy::check_suitable(&base) {
        eprintln!("{e}");
        return ExitCode::from(EXIT_CONFIG);
    }
    let mut options = accuracy::Options::new(args.quick);
    options.runs = args.runs.unwrap_or(options.runs);
    options.seed = args.seed;
    options.workers = args.jobs.map_or(options.workers, |j| j as usize);
    let layers: Vec<String> = std::iter::once("built-in defaults".to_string())
        .chain(profiles.iter().map(|p| format!("{} (built in)", p.name)))
        .chain(files.iter().map(|f| f.display().to_string()))
        .chain(
            std::env::vars()
                .filter(|(k, _)| k.starts_with(&format!("{}__", bedside::settings::ENV_PREFIX)))
                .map(|(k, v)| format!("{k}={v}")),
        )
        .collect();
    let bar = indicatif::ProgressBar::new(accuracy::run_count(&options));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let report = accuracy::run(&base, options, &|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    bar.finish_and_clear();
    let wall_time_s = started.elapsed().as_secs_f64();
    let report = match report {
        Ok(report) => report,
        Err(e) => {
            eprintln!("the benchmark could not run: {e}");
            return ExitCode::from(EXIT_FAILED);
        }
    };
    say!("configuration: {}\n", layers.join(" + "));
    say!("{}", table::render_text(&report).trim_end());
    say!(
        "\n{} drives in {wall_time_s:.1} s of wall time on {} threads",
        accuracy::run_count(&report.options),
        report.options.workers
    );
    if let Err(e) = write_accuracy_outputs(&args.out, &report, !args.quick) {
        eprintln!("{e}");
        return ExitCode::from(EXIT_FAILED);
    }
    if let Some(path) = &args.markdown {
        let command = std::iter::once("bedside".to_string())
            .chain(std::env::args().skip(1))
            .collect::<Vec<_>>()
            .join(" ");
        let provenance = table::Provenance {
            command: &command,
            layers: &layers,
            wall_time_s,
            workers: report.options.workers,
        };
        if let Err(e) = std::fs::write(path, table::render_markdown(&report, &provenance)) {
            eprintln!("cannot write {}: {e}", path.display());
            return ExitCode::from(EXIT_FAILED);
        }
    }
    let missed = report.missed();
    if missed.is_empty() {
        say!("all targets met; results in {}", args.out.display());
        ExitCode::SUCCESS
    } else {
        for r in missed {
            say!("{}", table::missed_line(r));
        }
        ExitCode::from(EXIT_FAILED)
    }
}

/// Runs the drift bench; exits 1 if the day's end with home fixes misses the target (or a day
/// could not run), 2 for a configuration the bench cannot use.
fn bench_drift(
    files: &[PathBuf],
    (missions, runs, seed): (Option<u32>, Option<u32>, Option<u64>),
    out: &std::path::Path,
    markdown: Option<&std::path::Path>,
    quick: bool,
) -> ExitCode {
    use bedside::bench::drift;
    let built_in = files.is_empty();
    let files = if built_in {
        match drift::write_profiles(&out.join("profiles"), drift::DEFAULT_PROFILES) {
            Ok(files) => files,
            Err(e) => {
                eprintln!("{e}");
                return ExitCode::from(EXIT_FAILED);
            }
        }
    } else {
        files.to_vec()
    };
    let config = match BedsideConfig::load(&files) {
        Ok(config) => config,
        Err(e) => return config_error(&e),
    };
    let options = drift::Options {
        missions: missions.unwrap_or(if quick { 16 } else { 50 }),
        runs: runs.unwrap_or(if quick { 2 } else { 10 }),
        seed: seed.unwrap_or_else(|| config.sim.as_ref().map_or(1, |s| s.seed)),
    };
    let bar = indicatif::ProgressBar::new(u64::from(options.runs) * 2);
    let started = std::time::Instant::now();
    let report = drift::run(&config, options, &|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    bar.finish_and_clear();
    let report = match report {
        Ok(report) => report,
        Err(e @ drift::DriftError::Config(_)) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG);
        }
        Err(e) => {
            eprintln!("the benchmark could not run: {e}");
            return ExitCode::from(EXIT_FAILED);
        }
    };
    let wall_s = started.elapsed().as_secs_f64();
    say!("{}", drift::render(&report).trim_end());
    say!("\n{} days in {wall_s:.1} s of wall time", options.runs * 2);
    let written = drift::write_outputs(out, &report).and_then(|written| match markdown {
        Some(path) => {
            let command: Vec<String> = std::env::args().collect();
            let origin = if built_in {
                " (built in: `bench::drift::DEFAULT_PROFILES`, written there)"
            } else {
                ""
            };
            let profiles: Vec<String> = files
                .iter()
                .map(|f| format!("`{}`{origin}", f.display()))
                .collect();
            let page = drift::markdown(&report, &command.join(" "), &profiles, wall_s);
            std::fs::write(path, page)
                .map(|()| written)
                .map_err(|e| drift::DriftError::Io(format!("{}: {e}", path.display())))
        }
        None => Ok(written),
    });
    if let Err(e) = written {
        eprintln!("{e}");
        return ExitCode::from(EXIT_FAILED);
    }
    say!("results in {}", out.display());
    if report.verdict().met() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_FAILED)
    }
}

fn bench_timing(options: bedside::bench::timing::Options) -> ExitCode {
    use bedside::bench::timing;
    let bar = indicatif::ProgressBar::new((options.runs * 4) as u64);
    let before = timing::CpuStat::read();
    let summaries = timing::run(options, &|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    let after = timing::CpuStat::read();
    bar.finish_and_clear();
    match summaries {
        Ok(summaries) => {
            say!("{}", timing::render(options, &summaries).trim_end());
            if let (Some(before), Some(after)) = (before, after) {
                say!(
                    "CPU time stolen by the hypervisor during the benchmark: {:.0} %",
                    before.steal_share_until(&after) * 100.0
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("the benchmark could not run: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}

fn bench_sim_speed(simulated: std::time::Duration) -> ExitCode {
    use bedside::bench::timing;
    say!("machine: {}", timing::machine());
    match timing::sim_speed(simulated) {
        Ok(speed) => {
            say!(
                "simulated {:.0} s ({} missions, {} samples) in {:.3} s of wall time ({:.3} s of CPU): {:.0}× real time, {:.0}× per CPU second (target ≥ 10000× real time: {})",
                speed.simulated_s,
                speed.missions,
                speed.samples,
                speed.wall_s,
                speed.cpu_s,
                speed.factor(),
                speed.simulated_s / speed.cpu_s,
                if speed.factor() >= 10_000.0 {
                    "MET"
                } else {
                    "MISSED"
                }
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("the benchmark could not run: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}

fn bench_gains(period_ms: u64) -> ExitCode {
    use bedside::bench::gains;
    let defaults = match bedside::bench::hermetic_defaults() {
        Ok(c) => c.controller,
        Err(e) => return config_error(&e),
    };
    let grids = [gains::PI_GRID, gains::INDEPENDENT_GRID];
    let total = grids.iter().map(|g| g.len() as u64).sum();
    let bar = indicatif::ProgressBar::new(total);
    let tick = || bar.inc(1);
    for grid in &grids {
        match gains::sweep(grid, period_ms, &tick) {
            Ok(points) => say!(
                "{}",
                gains::render(grid, period_ms, &points, grid.point_of(&defaults))
            ),
            Err(e) => {
                bar.finish_and_clear();
                eprintln!("the sweep could not run: {e}");
                return ExitCode::from(EXIT_FAILED);
            }
        }
    }
    bar.finish_and_clear();
    say!("* = the default in config/default.toml");
    ExitCode::SUCCESS
}

fn write_accuracy_outputs(
    out: &std::path::Path,
    report: &bedside::bench::accuracy::Report,
    plots: bool,
) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let csv_path = out.join("accuracy.csv");
    let mut writer =
        csv::Writer::from_path(&csv_path).map_err(|e| format!("{}: {e}", csv_path.display()))?;
    for row in &report.rows {
        writer
            .serialize(bedside::bench::table::FlatRow::from(row))
            .map_err(|e| format!("{}: {e}", csv_path.display()))?;
    }
    writer
        .flush()
        .map_err(|e| format!("{}: {e}", csv_path.display()))?;
    let json_path = out.join("accuracy.json");
    let json = serde_json::to_string_pretty(&report.rows).map_err(|e| e.to_string())?;
    std::fs::write(&json_path, json).map_err(|e| format!("{}: {e}", json_path.display()))?;
    if plots {
        bedside::bench::plots::write_all(out, &report.traces).map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn config_error(e: &ConfigError) -> ExitCode {
    eprintln!("{e}");
    ExitCode::from(EXIT_CONFIG)
}

/// Runs the robot. Without `serve` the run ends when the startup missions are done (or the queue
/// pauses); with it the API is served and the run goes on until a signal.
async fn run(config: BedsideConfig, serve: bool, can_log: Option<PathBuf>) -> ExitCode {
    // Before anything can move (see `signals`).
    let mut signals = match signals::ShutdownSignals::listen() {
        Ok(signals) => signals,
        Err(e) => {
            eprintln!(
                "cannot listen for SIGINT and SIGTERM: {e}; not starting a robot that a signal could not stop"
            );
            return ExitCode::from(EXIT_FAILED);
        }
    };
    let opened = match bedside::backends::connect(&config, can_log.as_deref()).await {
        Ok(opened) => opened,
        Err(e) => {
            eprintln!("cannot open the backends: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let sim = opened.sim;
    let mut robot = match Robot::start(&config, opened.devices).await {
        Ok(robot) => robot,
        Err(e) => {
            eprintln!("the robot did not start: {e}");
            return ExitCode::from(EXIT_FAILED);
        }
    };
    let mut mission_events = robot.missions.subscribe();

    let restored = robot.missions.restored().clone();
    if restored.missions > 0 {
        say!(
            "restored {} mission(s) from the database",
            restored.missions
        );
    }
    for id in &restored.interrupted {
        say!("mission {id} was active when the runtime stopped: interrupted");
    }
    let mut expected = BTreeSet::new();
    if restored.is_fresh() {
        for mission in &config.missions.startup {
            match robot.missions.submit(mission.clone()).await {
                Ok(id) => {
                    expected.insert(id);
                }
                Err(e) => eprintln!("startup mission `{mission}` refused: {e}"),
            }
        }
    } else if !config.missions.startup.is_empty() {
        say!("startup missions not queued: the database already holds this robot's queue");
    }
    let queued = match robot.missions.list().await {
        Ok(list) => list.iter().filter(|r| !r.state.is_finished()).count(),
        Err(_) => 0,
    };
    say!(
        "bedside: {} on {} — {queued} mission(s) queued",
        config.controller.mode,
        if sim.is_some() {
            "the simulator"
        } else {
            "hardware"
        },
    );
    match &config.missions.database {
        Some(path) => say!("missions kept in {}", path.display()),
        None => say!(
            "missions kept in memory only (set missions.database to keep them across a restart)"
        ),
    }
    if let QueueState::Paused { reason } = robot.missions.state() {
        say!("queue paused: {reason}");
    }

    let (stop_server, server) = if serve {
        match start_api(&config, &robot).await {
            Ok(started) => started,
            Err(message) => {
                eprintln!("{message}");
                robot.shutdown().await;
                return ExitCode::from(EXIT_FAILED);
            }
        }
    } else {
        (None, None)
    };

    let mut reports: Vec<MissionReport> = Vec::new();
    let mut finished: BTreeSet<MissionId> = BTreeSet::new();
    let mut stopped_by = None;
    let mut broken = None;
    let mut fixes = robot.relocaliser.subscribe();
    // The odometry pose the last fix started from, until the mission that made it finishes.
    let mut fix_before = None;
    let mut modes = robot.modes.subscribe();
    while serve || !expected.is_subset(&finished) {
        tokio::select! {
            name = signals.recv() => {
                say!("{name}: stopping the motors");
                stopped_by = Some(name);
                break;
            }
            actor = robot.actor_exited() => {
                eprintln!("the {actor} actor stopped unexpectedly: shutting down");
                broken = Some(actor);
                break;
            }
            fix = fixes.recv() => match fix {
                Ok(fix) => fix_before = print_fix(&fix).or(fix_before),
                Err(RecvError::Lagged(_)) => {}
                Err(RecvError::Closed) => break,
            },
            changed = modes.changed() => {
                if changed.is_err() {
                    break;
                }
                let mode = modes.borrow_and_update().clone();
                if !matches!(mode, Mode::Autonomous | Mode::Relocalising) {
                    say!("mode: {mode:?}");
                }
            }
            event = mission_events.recv() => match event {
                Ok(MissionEvent::Queued { id, mission }) => {
                    if serve {
                        say!("mission {id} queued: {mission}");
                    }
                }
                Ok(MissionEvent::Waiting { .. }) => {}
                Ok(MissionEvent::Resumed) => say!("queue resumed"),
                Ok(MissionEvent::PoseConfirmed { pose }) => say!("pose confirmed: {pose}"),
                Ok(MissionEvent::Route { via, .. }) => say!("    route: {}", via.join(" → ")),
                Ok(MissionEvent::Motion { event, .. }) => print_motion(&event),
                Ok(MissionEvent::StepStarted { id, step, description }) => {
                    say!("mission {id} step {}: {description}", step + 1);
                }
                Ok(MissionEvent::OffTarget { drive, .. }) => say!("    {drive}"),
                Ok(MissionEvent::Finished(record)) => {
                    // The relocaliser sends its event before it answers the mission, so a fix
                    // of this mission is already in its channel: print it first.
                    while let Ok(fix) = fixes.try_recv() {
                        fix_before = print_fix(&fix).or(fix_before);
                    }
                    let odometry_before_fix = fix_before.take();
                    let true_pose = sim.as_ref().map(|s| s.true_pose());
                    say!("mission {} {}: {}", record.id, record.mission, state_word(&record.state));
                    finished.insert(record.id);
                    reports.push(MissionReport { record, true_pose, odometry_before_fix });
                }
                Ok(MissionEvent::Paused { reason }) => {
                    say!("queue paused: {reason}");
                    if !serve {
                        break;
                    }
                }
                Err(RecvError::Lagged(n)) => tracing::warn!(missed = n, "mission events lagged"),
                Err(RecvError::Closed) => break,
            },
        }
    }

    let shutdown = robot.shutdown().await;
    say!(
        "motors {}",
        if shutdown.motors_stopped {
            "stopped"
        } else {
            "NOT confirmed stopped"
        }
    );
    say!("timing: {}", shutdown.timing.summary());
    if let (Some(stop), Some(server)) = (stop_server, server) {
        let _ = stop.send(());
        // Open status streams would hold a graceful shutdown forever; the motors are already
        // stopped, so the server gets a moment and is then dropped.
        if tokio::time::timeout(SERVER_STOP_TIMEOUT, server)
            .await
            .is_err()
        {
            tracing::warn!("the API server did not stop in time; dropping its connections");
        }
    }
    say!();
    say!("{}", report::render(&reports).trim_end());
    let all_done = expected.iter().all(|id| {
        reports
            .iter()
            .any(|r| r.record.id == *id && r.record.state == MissionState::Done)
    });
    let any_failed = reports
        .iter()
        .any(|r| matches!(r.record.state, MissionState::Failed { .. }));
    match (stopped_by, broken) {
        (Some(_), _) => ExitCode::from(EXIT_SIGNAL),
        (None, Some(_)) => ExitCode::from(EXIT_FAILED),
        (None, None) if all_done && !any_failed && shutdown.motors_stopped => ExitCode::SUCCESS,
        _ => ExitCode::from(EXIT_FAILED),
    }
}

/// How long a stopping API server may take to close its connections.
const SERVER_STOP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

type ServerTask = tokio::task::JoinHandle<std::io::Result<()>>;

/// Binds the API and serves it in a task; prints the readiness line the tests wait for.
async fn start_api(
    config: &BedsideConfig,
    robot: &Robot,
) -> Result<(Option<tokio::sync::oneshot::Sender<()>>, Option<ServerTask>), String> {
    let listener = api::bind(&config.api)
        .await
        .map_err(|e| format!("cannot listen on {}: {e}", config.api.listen))?;
    let addr = listener
        .local_addr()
        .map_err(|e| format!("cannot read the listening address: {e}"))?;
    let state = api::ApiState::new(robot, config.platform.mm_per_pulse);
    let router = api::router(state, &config.api);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(api::serve(listener, router, async move {
        let _ = stop_rx.await;
    }));
    say!("api: listening on http://{addr}");
    Ok((Some(stop_tx), Some(server)))
}

/// Prints a re-localisation event; returns the odometry pose a successful fix started from.
fn print_fix(fix: &FixEvent) -> Option<bedside_runtime::pose::Pose> {
    match fix {
        FixEvent::Succeeded(r) => {
            say!(
                "    re-localised from {} range(s): odometry {} → {} (largest residual {:.1} mm)",
                r.observations,
                r.before,
                r.after,
                r.max_residual_mm
            );
            Some(r.before)
        }
        FixEvent::Failed { reason } => {
            say!("    re-localisation failed: {reason}");
            None
        }
        FixEvent::Started => None,
    }
}

fn print_motion(event: &MotionEvent) {
    match event {
        MotionEvent::SegmentStarted { index, of, segment } => {
            let tpc = segment.tpc();
            say!(
                "    segment {}/{of}: {} (TPC L {} R {})",
                index + 1,
                segment.kind,
                tpc.left,
                tpc.right
            );
        }
        MotionEvent::SegmentFinished { outcome, .. } => {
            let r = outcome.residual();
            say!(
                "      done in {} samples, residual L {:+} R {:+} pulses{}",
                outcome.samples,
                r.left,
                r.right,
                if outcome.settled {
                    ""
                } else {
                    " (correction timed out: off target)"
                }
            );
        }
        MotionEvent::Stopped { reason } => say!("      stopped: {reason}"),
    }
}

fn state_word(state: &MissionState) -> String {
    match state {
        MissionState::Done => "done".into(),
        MissionState::Failed { reason } => format!("failed: {reason}"),
        MissionState::Cancelled => "cancelled".into(),
        MissionState::Interrupted { during } => format!("interrupted during {during}"),
        MissionState::Queued | MissionState::Active { .. } => "unfinished".into(),
    }
}

/// `bedside joystick record`.
fn record_joystick(
    files: &[PathBuf],
    device: Option<String>,
    out: Option<&std::path::Path>,
) -> ExitCode {
    let mut config = match BedsideConfig::load(files) {
        Ok(config) => config,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    if device.is_some() {
        config.joystick.device = device;
    }
    let mut sink: Box<dyn std::io::Write> = match out {
        Some(path) => match std::fs::File::create(path) {
            Ok(f) => Box::new(f),
            Err(e) => {
                eprintln!("cannot create {}: {e}", path.display());
                return ExitCode::from(EXIT_FAILED);
            }
        },
        None => Box::new(std::io::stdout()),
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("cannot start the runtime: {e}");
            return ExitCode::from(EXIT_FAILED);
        }
    };
    let recorded = runtime.block_on(async {
        tokio::select! {
            r = bedside::joystick::record(&config.joystick, sink.as_mut()) => r,
            _ = tokio::signal::ctrl_c() => Ok(0),
        }
    });
    match recorded {
        Ok(n) => {
            eprintln!("recorded {n} events");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("joystick: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}
