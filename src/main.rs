//! `bedside`: run the robot, check a configuration, and talk to a running robot.
//!
//! This file only parses the command line and hands each command to its family's module in
//! [`cli`].

mod cli;

use clap::Parser;
use cli::{Cli, Command, client};
use std::process::ExitCode;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Run(args) => cli::run::main(args),
        Command::FleetSim(args) => cli::fleet_sim::main(args),
        Command::OutputsOff { config } => cli::run::outputs_off(&config),
        Command::Mission { command, target } => {
            client::run(&target, client::Call::Mission(command))
        }
        Command::Queue { command, target } => client::run(&target, client::Call::Queue(command)),
        Command::Pose { command, target } => client::run(&target, client::Call::Pose(command)),
        Command::Status { target } => client::run(&target, client::Call::Status),
        Command::Estop { reason, target } => client::run(&target, client::Call::Estop { reason }),
        Command::Pause { reason, target } => client::run(
            &target,
            client::Call::Queue(client::QueueCommand::Pause { reason }),
        ),
        Command::Resume { target } => {
            client::run(&target, client::Call::Queue(client::QueueCommand::Resume))
        }
        Command::Reset { target } => client::run(&target, client::Call::Reset),
        Command::AtHome { target } => client::run(&target, client::Call::AtHome),
        Command::Release { target } => client::run(&target, client::Call::ReleaseManual),
        Command::Bench { command } => cli::bench::main(command),
        Command::Calibrate { command } => cli::calibrate::main(command),
        Command::Joystick { command } => cli::joystick::main(command),
        Command::Listen(args) => cli::listen::main(args),
        Command::Emulate { drive } => cli::emulate(drive),
        Command::Config { command } => cli::config::main(command),
        Command::Replay(args) => cli::replay::main(args),
        Command::Record { command } => cli::record::main(command),
    }
}
