//! `bedside joystick`: joystick tools (the recorder itself is `bedside::joystick::record`).

use super::{EXIT_FAILED, config_error};
use bedside::BedsideSettings;
use clap::Subcommand;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum JoystickCommand {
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

/// Runs the joystick tool `command` names.
pub fn main(command: JoystickCommand) -> ExitCode {
    match command {
        JoystickCommand::Record {
            config,
            device,
            out,
        } => record(&config, device, out.as_deref()),
    }
}

/// `bedside joystick record`.
fn record(files: &[PathBuf], device: Option<String>, out: Option<&Path>) -> ExitCode {
    let mut config = match BedsideSettings::load(files) {
        Ok(config) => config,
        Err(e) => return config_error(&e),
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
