//! `bedside config`: configuration tools.

use super::config_error;
use bedside::BedsideSettings;
use clap::Subcommand;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum ConfigCommand {
    /// Validate configuration files (layered as `run` would, in order) and print what they
    /// resolve to.
    Check {
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

/// Runs the configuration tool `command` names.
pub fn main(command: ConfigCommand) -> ExitCode {
    match command {
        ConfigCommand::Check { files } => check(&files),
    }
}

/// `bedside config check`: loads `files` as `run` would and prints the configuration they make,
/// or exits 2 with what is wrong.
fn check(files: &[PathBuf]) -> ExitCode {
    match BedsideSettings::load(files) {
        Ok(config) => {
            let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
            say!("{}: valid", names.join(" + "));
            if let Some(reason) = bedside::backends::home_fix_unavailable(&config) {
                say!("note: home fix unavailable: {reason}; a home mission only drives home");
            }
            say!("\n{}", config.to_toml());
            ExitCode::SUCCESS
        }
        Err(e) => config_error(&e),
    }
}
