//! `bedside bench stops`: each interface's stop timed to the motors and to the wheels at rest,
//! and a soak on a loaded machine (the library's `bedside::bench::stops`).

use crate::cli::{EXIT_FAILED, config_error};
use bedside::BedsideSettings;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Args)]
pub struct StopsArgs {
    /// Configuration profile layered over the built-in defaults (repeat to layer).
    #[arg(long)]
    config: Vec<PathBuf>,
    /// Trials per interface.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=100))]
    runs: u32,
    /// Then missions back to back for this many minutes, counting the stops latched, and the
    /// counters made silent mid-drive at the end.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1440))]
    soak_minutes: Option<u64>,
    /// Busy processes beside the robot for the whole run (`2` keeps both cores of a 2-core
    /// machine busy).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=64))]
    load: u32,
}

pub fn main(args: StopsArgs) -> ExitCode {
    let config = match BedsideSettings::load(&args.config) {
        Ok(config) => config,
        Err(e) => return config_error(&e),
    };
    if !config.backend.uses_sim() || config.backend.uses_hardware() {
        eprintln!("the stops bench runs on the simulator only (it reads the wheels' true speed)");
        return ExitCode::from(crate::cli::EXIT_CONFIG);
    }
    let options = bedside::bench::stops::Options {
        runs: args.runs as usize,
        soak: args.soak_minutes.map(|m| Duration::from_secs(m * 60)),
        load: args.load as usize,
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("cannot start the async runtime: {e}");
            return ExitCode::from(EXIT_FAILED);
        }
    };
    let bar = indicatif::ProgressBar::new_spinner();
    let result = runtime.block_on(bedside::bench::stops::run(&config, &options, &|what| {
        bar.set_message(what.to_string());
        bar.tick();
    }));
    bar.finish_and_clear();
    match result {
        Ok(report) => {
            say!("{}", bedside::bench::stops::render(&report).trim_end());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("the stops bench could not run: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}
