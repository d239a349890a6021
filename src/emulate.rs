//! `bedside emulate odrive`: two emulated ODrive axes on a CAN interface, with the simulator's
//! physics (from the configuration's `[platform]`, `[sim]` and `[room]`) behind them, so the
//! runtime can be run against `config/odrive-can.toml` without hardware.
//!
//! Faults are injected by typing on standard input, one per line: `heartbeat-stop NODE`,
//! `axis-error NODE CODE`, `silence NODE`, `resume NODE`.

use crate::backends::start_pose;
use crate::settings::BedsideSettings;
use bedside_runtime::wheels::WheelPair;
use bedside_sim::SimWorld;
use bedside_socketcan::candump::CanLog;
use bedside_socketcan::emulator::{Emulator, EmulatorConfig, Injection};
use bedside_socketcan::link::Link;
use clap::{Args, Subcommand};
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Subcommand)]
pub enum EmulateCommand {
    /// Two ODrive axes speaking CANSimple (heartbeats every 100 ms, estimates every 10 ms).
    Odrive(OdriveArgs),
}

#[derive(Args, Debug, Clone)]
pub struct OdriveArgs {
    /// CAN interface, e.g. vcan0.
    #[arg(long)]
    pub iface: String,
    /// Node ids of the left and the right axis.
    #[arg(long, value_delimiter = ',', default_value = "0,1")]
    pub nodes: Vec<u8>,
    /// Profile for the physics and the gearing (the same file the runtime runs with).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write every frame sent and received to FILE in candump's log format.
    #[arg(long, value_name = "FILE")]
    pub can_log: Option<PathBuf>,
    /// Enable each axis' watchdog with this timeout (0: off, as the drives ship).
    #[arg(long, default_value_t = 0)]
    pub watchdog_ms: u64,
    /// Send no cyclic encoder estimates; answer RTR requests only.
    #[arg(long)]
    pub rtr_only: bool,
}

/// Why the emulator did not run, by kind: the command line maps each to its exit code.
#[derive(Debug, thiserror::Error)]
pub enum EmulateError {
    /// The configuration or the arguments cannot work as given.
    #[error("{0}")]
    Config(String),
    /// The CAN interface cannot be opened (it does not exist or is down).
    #[error("{0}")]
    Unavailable(String),
    /// Anything else: a log file that cannot be created, the runtime, the emulator's task.
    #[error("{0}")]
    Failed(String),
}

/// Builds the emulator from a configuration: its `[odrive]` gearing and directions (the
/// defaults when it has none), its simulator section for the physics, `args.nodes` as node ids.
/// Must be called inside a tokio runtime.
pub fn start(config: &BedsideSettings, args: &OdriveArgs) -> Result<Emulator, EmulateError> {
    let nodes = match args.nodes.as_slice() {
        [left, right] if left != right && *left <= 63 && *right <= 63 => {
            WheelPair::new(*left, *right)
        }
        other => {
            return Err(EmulateError::Config(format!(
                "--nodes {other:?}: expected two different node ids from 0 to 63, left first"
            )));
        }
    };
    let sim = config.sim.as_ref().ok_or_else(|| {
        EmulateError::Config(
            "the configuration has no [sim] section for the emulator's physics".into(),
        )
    })?;
    let odrive = config.odrive.clone().unwrap_or_default();
    let log = match &args.can_log {
        Some(path) => Some(Arc::new(CanLog::create(path, &args.iface).map_err(
            |e| EmulateError::Failed(format!("cannot create {}: {e}", path.display())),
        )?)),
        None => None,
    };
    let link = Link::open(&args.iface, log).map_err(|e| {
        EmulateError::Unavailable(format!("cannot open CAN interface `{}`: {e}", args.iface))
    })?;
    let start = sim.start.map_or_else(|| start_pose(config), |p| p.pose());
    let world = SimWorld::new(sim, &config.platform, &config.room, start);
    let emulator_config = EmulatorConfig {
        nodes,
        scale: odrive.scale(&config.platform),
        heartbeat_period: Duration::from_millis(odrive.heartbeat_period_ms),
        estimate_period: (!args.rtr_only).then_some(Duration::from_millis(10)),
        watchdog: (args.watchdog_ms > 0).then(|| Duration::from_millis(args.watchdog_ms)),
    };
    Ok(Emulator::start(link, emulator_config, world))
}

/// Runs the emulator until Ctrl-C, taking injections from standard input.
pub fn run(command: EmulateCommand) -> Result<(), EmulateError> {
    let EmulateCommand::Odrive(args) = command;
    let config = BedsideSettings::load(args.config.as_slice())
        .map_err(|e| EmulateError::Config(e.to_string()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| EmulateError::Failed(format!("cannot start the async runtime: {e}")))?;
    runtime.block_on(async move {
        let mut emulator = start(&config, &args)?;
        eprintln!(
            "emulating ODrive nodes {:?} on {}; type `heartbeat-stop N`, `axis-error N CODE`, `silence N` or `resume N`",
            args.nodes, args.iface
        );
        let (lines_tx, mut lines) = tokio::sync::mpsc::channel::<String>(8);
        // Standard input blocks; a thread of its own feeds its lines in.
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines().map_while(Result::ok) {
                if lines_tx.blocking_send(line).is_err() {
                    break;
                }
            }
        });
        let mut stdin_open = true;
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => return Ok(()),
                () = emulator.join() => {
                    return Err(EmulateError::Failed("the emulator stopped".into()));
                }
                line = lines.recv(), if stdin_open => match line {
                    Some(line) if line.trim().is_empty() => {}
                    Some(line) => match Injection::parse(&line) {
                        Ok(injection) => emulator.inject(injection).await,
                        Err(e) => eprintln!("{e}"),
                    },
                    None => stdin_open = false,
                },
            }
        }
    })
}
