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
pub mod fleet_sim;
pub mod joystick;
pub mod listen;
pub mod record;
pub mod replay;
pub mod run;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "bedside",
    version,
    about = "Control runtime for the mobile base of a nursing robot",
    after_help = EXIT_CODES_HELP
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
    /// Emergency stop a running robot: the motors stop now, latched until a reset.
    Estop {
        #[arg(long)]
        reason: Option<String>,
        #[command(flatten)]
        target: client::Target,
    },
    /// Pause a running robot: its missions brake to a stop now and hold until a resume.
    Pause {
        #[arg(long)]
        reason: Option<String>,
        #[command(flatten)]
        target: client::Target,
    },
    /// A person's "go on": lifts a pause (and a protective stop whose cause is gone); the
    /// missions go on. Refused under an e-stop: reset it first.
    Resume {
        #[command(flatten)]
        target: client::Target,
    },
    /// Clear a running robot's e-stop or protective stop (once its cause has gone); nothing moves
    /// until a resume.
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
    /// Spoken requests (offline, PocketSphinx): from a WAV file or stdin to a running robot.
    Listen(listen::ListenArgs),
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
    /// Replay a flight recording through the controller and odometry, and compare.
    Replay(replay::ReplayArgs),
    /// Flight recordings (`bedside run --record`).
    Record {
        #[command(subcommand)]
        command: record::RecordCommand,
    },
    /// A simulated care home: N robots, each with its own room, queue and VDA 5050 client,
    /// against one MQTT broker, kept busy by a minimal dispatcher; reports what the machine held.
    FleetSim(fleet_sim::FleetSimArgs),
    /// Drive the motor outputs to zero and disable them, starting nothing else: the systemd
    /// unit's ExecStopPost, for the ways out (a kill, an abort) that skip the runtime's own stop.
    OutputsOff {
        #[arg(long)]
        config: Vec<PathBuf>,
    },
}

/// Every way `bedside` ends, and its exit code: the one place they are defined (the book's
/// "Running the robot" page and `bedside --help` show the same table). Scripts and systemd tell
/// the cases apart by the code alone: a configuration error will not go away by retrying, a
/// missing device may (a CAN interface or an overlay that appears late at boot), a fault needs a
/// person, a signal was someone's decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// 0: everything asked was done (every startup mission done, the motors confirmed stopped).
    Success,
    /// 1: a mission failed or did not finish, the runtime broke, the motors were not confirmed
    /// stopped; for the client commands: the robot refused or could not be reached.
    Failed,
    /// 2: invalid configuration or command line; nothing was started.
    Config,
    /// 3: the run ended with a fault latched (bumper, drive, CAN, e-stop): the motors were
    /// stopped on it and someone must look before the robot drives again.
    Fault,
    /// 69 (`EX_UNAVAILABLE` of sysexits.h): the configuration is valid but its hardware is not
    /// there: a missing CAN interface, a drive that does not answer, a device node that cannot
    /// be opened.
    Unavailable,
    /// 130: the run was stopped by a signal (SIGINT, SIGTERM, SIGHUP or SIGQUIT), motors first.
    /// One code for all of them (the one of SIGINT, 128 + 2) so that a unit's
    /// `SuccessExitStatus=130` and the scripts written for it hold; the run's output names the
    /// signal.
    Signal,
}

impl Exit {
    /// The process exit code.
    pub const fn code(self) -> u8 {
        match self {
            Exit::Success => 0,
            Exit::Failed => 1,
            Exit::Config => 2,
            Exit::Fault => 3,
            Exit::Unavailable => 69,
            Exit::Signal => 130,
        }
    }
}

impl From<Exit> for ExitCode {
    fn from(exit: Exit) -> Self {
        ExitCode::from(exit.code())
    }
}

/// The table of [`Exit`], for `bedside --help`.
pub const EXIT_CODES_HELP: &str = "\
Exit codes:
  0    everything asked was done
  1    a mission failed or did not finish, the runtime broke; a client command was refused
  2    invalid configuration or command line (nothing was started)
  3    the run ended on a latched fault (motors stopped on it)
  69   hardware unavailable: a missing CAN interface, a drive that does not answer, a device
  130  stopped by SIGINT, SIGTERM, SIGHUP or SIGQUIT (motors stopped first)";

/// Shorthands of [`Exit`] for the commands that only know these two.
pub const EXIT_FAILED: u8 = Exit::Failed.code();
pub const EXIT_CONFIG: u8 = Exit::Config.code();

/// `bedside emulate`: runs the drive emulator; its failures exit by kind like `run`'s.
pub fn emulate(command: bedside::emulate::EmulateCommand) -> ExitCode {
    use bedside::emulate::EmulateError;
    match bedside::emulate::run(command) {
        Ok(()) => Exit::Success.into(),
        Err(e) => {
            eprintln!("{e}");
            match e {
                EmulateError::Config(_) => Exit::Config,
                EmulateError::Unavailable(_) => Exit::Unavailable,
                EmulateError::Failed(_) => Exit::Failed,
            }
            .into()
        }
    }
}

/// Prints a configuration error and exits with [`Exit::Config`].
pub fn config_error(e: &bedside::ConfigError) -> ExitCode {
    eprintln!("{e}");
    Exit::Config.into()
}
