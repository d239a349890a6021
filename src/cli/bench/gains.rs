//! `bedside bench gains`: the gain sweep the defaults were chosen from.

use crate::cli::{EXIT_FAILED, config_error};
use std::process::ExitCode;

/// Sweeps the gain grids of both controllers, marking the defaults.
pub fn main(period_ms: u64) -> ExitCode {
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
