//! The command line: the clap types of `bedside`'s top level, and one module per command family
//! that turns its parsed arguments into work and an exit code.
//!
//! The families' own subcommands and arguments live with the code that runs them, so a command
//! is read in one place; this module holds only what they share (the exit codes, `say!`).

/// Prints a line to stdout, ignoring a closed pipe (`bedside run | head` must not panic the
/// process that drives the motors). Nothing more: stdout is line-buffered, so the line goes out
/// when it is written.
///
/// Defined before the family modules so that they, and only they, can use it.
macro_rules! say {
    () => { say!("") };
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

pub mod bench;
pub mod calibrate;
pub mod client;
pub mod config;
pub mod joystick;
pub mod run;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "bedside",
    version,
    about = "Control runtime for the mobile base of a nursing robot"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run the robot: queue the startup missions and carry them out.
    Run(run::RunArgs),
    /// Missions of a running robot (through its API).
    Mission {
        #[command(subcommand)]
        command: client::MissionCommand,
        #[command(flatten)]
        target: client::Target,
    },
    /// Pause or resume a running robot's queue.
    Queue {
        #[command(subcommand)]
        command: client::QueueCommand,
        #[command(flatten)]
        target: client::Target,
    },
    /// Confirm a running robot's pose.
    Pose {
        #[command(subcommand)]
        command: client::PoseCommand,
        #[command(flatten)]
        target: client::Target,
    },
    /// A running robot's pose, queue, motion, speeds, fault and active mission.
    Status {
        #[command(flatten)]
        target: client::Target,
    },
    /// Emergency stop a running robot: the motors stop and a fault is latched.
    Estop {
        #[arg(long)]
        reason: Option<String>,
        #[command(flatten)]
        target: client::Target,
    },
    /// Clear a running robot's latched fault, if its cause has gone.
    Reset {
        #[command(flatten)]
        target: client::Target,
    },
    /// Tell a running robot it is at home now: it re-localises against the home corner (after
    /// being steered home when lost).
    AtHome {
        #[command(flatten)]
        target: client::Target,
    },
    /// Give a running robot's manual (joystick) control back to its missions.
    Release {
        #[command(flatten)]
        target: client::Target,
    },
    /// Joystick tools.
    Joystick {
        #[command(subcommand)]
        command: joystick::JoystickCommand,
    },
    /// Emulate motor drives on a CAN interface, with the simulator's physics behind them.
    Emulate {
        #[command(subcommand)]
        drive: bedside::emulate::EmulateCommand,
    },
    /// Configuration tools.
    Config {
        #[command(subcommand)]
        command: config::ConfigCommand,
    },
    /// Benchmarks on the simulator.
    Bench {
        #[command(subcommand)]
        command: bench::BenchCommand,
    },
    /// Calibration procedures.
    Calibrate {
        #[command(subcommand)]
        command: calibrate::CalibrateCommand,
    },
    /// Drive the motor outputs to zero and disable them, starting nothing else: the systemd
    /// unit's ExecStopPost, for the ways out (a kill, an abort) that skip the runtime's own stop.
    OutputsOff {
        #[arg(long)]
        config: Vec<PathBuf>,
    },
}

/// Exit codes: 0 all missions done, 1 a mission failed or the runtime broke, 2 bad configuration,
/// 130 stopped by a signal.
pub const EXIT_FAILED: u8 = 1;
pub const EXIT_CONFIG: u8 = 2;
pub const EXIT_SIGNAL: u8 = 130;

/// Prints a configuration error and exits with [`EXIT_CONFIG`].
pub fn config_error(e: &bedside::ConfigError) -> ExitCode {
    eprintln!("{e}");
    ExitCode::from(EXIT_CONFIG)
}
