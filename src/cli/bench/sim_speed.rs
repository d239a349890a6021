//! `bedside bench sim-speed`: the simulator on a paused clock, per wall and per CPU second, in
//! the error-free world and the realistic one (or the one `--config` makes); `--guard`, the
//! regression check CI runs.

use crate::cli::{EXIT_FAILED, config_error};
use std::path::PathBuf;
use std::process::ExitCode;

/// `bench sim-speed`'s arguments.
#[derive(clap::Args)]
pub struct SimSpeedArgs {
    /// The world to run beside the error-free one, layered over the built-in defaults exactly as
    /// for `run` (environment `BEDSIDE__…` overrides apply too); repeat to layer several.
    /// Without it the realistic simulator (config/sim-realistic.toml, built in) runs beside the
    /// error-free one.
    #[arg(long, value_name = "FILE")]
    config: Vec<PathBuf>,
    /// Simulated minutes per run.
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u64).range(1..=1440))]
    minutes: u64,
    /// Runs per world, the worlds alternating (the figures are medians over them).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    runs: u32,
    /// Leave out the phase breakdown (one more run per world, and its replays).
    #[arg(long)]
    no_phases: bool,
    /// Run one world only: `--config`'s, or without it the error-free one (for a profiler).
    #[arg(long)]
    alone: bool,
    /// The regression guard instead: the error-free simulator against a fixed reference
    /// workload, alternately in this process; exits 1 if their ratio is over its limit.
    #[arg(long, conflicts_with_all = ["config", "minutes", "runs", "no_phases", "alone"])]
    guard: bool,
}

pub fn main(args: SimSpeedArgs) -> ExitCode {
    use bedside::bench::sim_speed;
    if args.guard {
        return guard();
    }
    let worlds = match (args.config.is_empty(), args.alone) {
        (true, true) => sim_speed::error_free().map(|w| vec![w]),
        (true, false) => sim_speed::error_free().and_then(|e| Ok(vec![e, sim_speed::realistic()?])),
        (false, true) => sim_speed::configured(&args.config).map(|w| vec![w]),
        (false, false) => {
            sim_speed::error_free().and_then(|e| Ok(vec![e, sim_speed::configured(&args.config)?]))
        }
    };
    let worlds = match worlds {
        Ok(worlds) => worlds,
        Err(e) => return config_error(&e),
    };
    let options = sim_speed::Options {
        simulated: std::time::Duration::from_secs(args.minutes * 60),
        runs: args.runs as usize,
        phases: !args.no_phases,
    };
    let steps = worlds.len() * (options.runs + usize::from(options.phases));
    let bar = indicatif::ProgressBar::new(steps as u64);
    let results = sim_speed::run(&worlds, options, &|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    bar.finish_and_clear();
    match results {
        Ok(results) => {
            say!("{}", sim_speed::render(options, &results).trim_end());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("the benchmark could not run: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}

fn guard() -> ExitCode {
    use bedside::bench::sim_speed;
    say!("machine: {}", bedside::bench::timing::machine());
    let bar = indicatif::ProgressBar::new(sim_speed::GUARD_ROUNDS as u64);
    let guard = sim_speed::guard(&|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    bar.finish_and_clear();
    match guard {
        Ok(g) => {
            let (lowest, highest) = g
                .ratios
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                    (lo.min(r), hi.max(r))
                });
            say!(
                "simulator: {:.4} CPU s per simulated minute (error-free world, {:.0}× real time per CPU second); reference workload: {:.4} CPU s (medians of {} rounds)",
                g.simulator_cpu_s,
                60.0 / g.simulator_cpu_s,
                g.reference_cpu_s,
                g.ratios.len(),
            );
            say!(
                "ratio {:.4} (rounds {lowest:.4}–{highest:.4}), limit {:.4}: {}",
                g.ratio(),
                g.limit,
                if g.passed() {
                    "passed"
                } else {
                    "FAILED — the simulator got slower against the same reference (docs/book/src/sim-speed.md)"
                }
            );
            if g.passed() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(EXIT_FAILED)
            }
        }
        Err(e) => {
            eprintln!("the guard could not run: {e}");
            ExitCode::from(EXIT_FAILED)
        }
    }
}
