//! `bedside bench timing`: the control loop on the wall clock.

use crate::cli::EXIT_FAILED;
use std::process::ExitCode;

/// Runs the wall-clock timing bench and prints its table (and the hypervisor's steal, where
/// the kernel reports it).
pub fn main(options: bedside::bench::timing::Options) -> ExitCode {
    use bedside::bench::timing;
    let bar =
        indicatif::ProgressBar::new((options.runs * 2 * timing::steps_per_run(options)) as u64);
    let before = timing::CpuStat::read();
    let results = timing::run(options, &|what| {
        bar.set_message(what.to_string());
        bar.inc(1);
    });
    let after = timing::CpuStat::read();
    bar.finish_and_clear();
    match results {
        Ok(results) => {
            say!("{}", timing::render(options, &results).trim_end());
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
