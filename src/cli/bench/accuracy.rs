//! `bedside bench accuracy`: the paper's accuracy experiments, their table and their files.

use crate::cli::{EXIT_CONFIG, EXIT_FAILED, config_error};
use bedside::BedsideSettings;
use std::path::PathBuf;
use std::process::ExitCode;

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

/// Runs the accuracy benchmark on the layered configuration; exits 2 if it is invalid, 1 if the
/// PI controller misses a target (each miss printed with its value and target), so CI notices a
/// regression.
pub fn main(args: AccuracyArgs) -> ExitCode {
    use bedside::bench::{accuracy, table};
    let profiles = if args.config.is_empty() {
        accuracy::DEFAULT_PROFILES
    } else {
        &[]
    };
    let files = &args.config;
    let base = match BedsideSettings::load_with_profiles(profiles, files) {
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
