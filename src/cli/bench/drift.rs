//! `bedside bench drift`: odometry drift over a day of missions, with and without the home fix.

use crate::cli::{EXIT_CONFIG, EXIT_FAILED, config_error};
use bedside::BedsideSettings;
use std::path::PathBuf;
use std::process::ExitCode;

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

/// Runs the drift bench; exits 1 if the day's end with home fixes misses the target (or a day
/// could not run), 2 for a configuration the bench cannot use.
pub fn main(args: &DriftArgs) -> ExitCode {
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
    let built_in: &[bedside::settings::Profile] = if files.is_empty() {
        drift::DEFAULT_PROFILES
    } else {
        &[]
    };
    let config = match BedsideSettings::load_with_profiles(built_in, files) {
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
            let profiles: Vec<String> = built_in
                .iter()
                .map(|p| format!("`{}` (built in: `bench::drift::DEFAULT_PROFILES`)", p.name))
                .chain(files.iter().map(|f| format!("`{}`", f.display())))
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
