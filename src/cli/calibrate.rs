//! `bedside calibrate`: the calibration procedures' command line (the procedures are
//! `bedside::calibrate`).

use super::{EXIT_FAILED, config_error};
use bedside::calibrate::{CalibrateError, UmbmarkArgs, umbmark};
use clap::Subcommand;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum CalibrateCommand {
    /// UMBmark: the bidirectional square test; writes odometry corrections as a config profile.
    Umbmark(UmbmarkArgs),
}

/// Runs the procedure `command` names; exits 2 on a bad configuration, 1 if it failed.
pub fn main(command: CalibrateCommand) -> ExitCode {
    match command {
        CalibrateCommand::Umbmark(args) => match umbmark(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(CalibrateError::Config(e)) => config_error(&e),
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(EXIT_FAILED)
            }
        },
    }
}
