//! `bedside bench`: the benchmarks on the simulator, their progress bars, and the files they
//! write. The benches themselves are in the library (`bedside::bench`); this is their command line.

use super::{EXIT_CONFIG, EXIT_FAILED, config_error};
use bedside::BedsideConfig;
use clap::Subcommand;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// The paper's accuracy experiments as a Monte Carlo bench of one robot: every experiment
    /// run N times with different seeds per controller and setup; table, CSV, JSON, Markdown and
    /// SVG plots. Exits 1 if the cross-coupled PI controller misses a target, 2 on bad
    /// configuration.
    Accuracy(AccuracyArgs),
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
    Drift(DriftArgs),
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

/// Seconds from 0.5 to 3600, as `bench timing --seconds` takes them.
fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && (0.5..=3600.0).contains(&s) => Ok(s),
        _ => Err(format!("`{text}`: expected seconds from 0.5 to 3600")),
    }
}

/// `bench accuracy`'s arguments.
#[derive(clap::Args)]
pub struct AccuracyArgs {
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
}

/// `bench drift`'s arguments.
#[derive(clap::Args)]
pub struct DriftArgs {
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
}

/// Runs the bench `command` names.
pub fn main(command: BenchCommand) -> ExitCode {
    match command {
        BenchCommand::Accuracy(args) => bench_accuracy(args),
        BenchCommand::Gains { period_ms } => bench_gains(period_ms),
        BenchCommand::Timing {
            period,
            seconds,
            runs,
            priority,
            wake_ahead_us,
        } => bench_timing(bedside::bench::timing::Options {
            period,
            seconds,
            runs: runs as usize,
            priority,
            wake_ahead_us,
        }),
        BenchCommand::SimSpeed { minutes } => {
            bench_sim_speed(std::time::Duration::from_secs(minutes * 60))
        }
        BenchCommand::Drift(args) => bench_drift(&args),
    }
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
fn bench_drift(args: &DriftArgs) -> ExitCode {
    use bedside::bench::drift;
    let DriftArgs {
        config: files,
        missions,
        runs,
        seed,
        out,
        markdown,
        quick,
    } = args;
    let (markdown, quick) = (markdown.as_deref(), *quick);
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

/// Runs the wall-clock timing bench and prints its table (and the hypervisor's steal, where
/// the kernel reports it).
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

/// Measures how much faster than real time the simulator runs `simulated` time of missions.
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

/// Sweeps the gain grids of both controllers, marking the defaults.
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

/// Writes `accuracy.csv`, `accuracy.json` and (with `plots`) the SVG plots into `out`.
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
