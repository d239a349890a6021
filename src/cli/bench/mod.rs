//! `bedside bench`: the benchmarks on the simulator, their progress bars, and the files they
//! write. The benches themselves are in the library (`bedside::bench`); this is their command line.

mod accuracy;
mod drift;
mod gains;
mod recording;
mod sim_speed;
mod stops;
mod timing;
mod voice;

use clap::Subcommand;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// The paper's accuracy experiments as a Monte Carlo bench of one robot: every experiment
    /// run N times with different seeds per controller and setup; table, CSV, JSON, Markdown and
    /// SVG plots. Exits 1 if the cross-coupled PI controller misses a target, 2 on bad
    /// configuration.
    Accuracy(accuracy::AccuracyArgs),
    /// The gain sweep the defaults were chosen from (cross-coupled PI and independent loops).
    Gains {
        /// Sample period in milliseconds (the settings are physical: the same grid at any period).
        #[arg(long, default_value_t = 50)]
        period_ms: u64,
    },
    /// The control loop on the wall clock: lateness, sample → command latency and CPU of both
    /// loop implementations, idle and with a CPU hog on the other core.
    Timing {
        /// Sample period: `50ms` (the paper) or `1ms` (a modern drive), any whole milliseconds.
        #[arg(long, default_value = "50ms", value_parser = parse_period)]
        period: std::time::Duration,
        /// Measured seconds per run.
        #[arg(long, default_value_t = 5.0, value_parser = parse_seconds)]
        seconds: f64,
        /// Runs per implementation and condition (the figures are medians over them).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
        runs: u32,
        /// SCHED_FIFO priority of the dedicated thread (0: normal scheduling; needs
        /// CAP_SYS_NICE, falls back with a warning).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
        priority: u8,
        /// The dedicated thread wakes this many µs before each deadline, then sleeps the rest
        /// (`[sampler] wake_ahead_us`; 0: straight to the deadline). Less than the period.
        #[arg(long, default_value_t = 0)]
        wake_ahead_us: u64,
        /// Lock the process's memory (`mlockall`, `[sampler] lock_memory`) for the dedicated
        /// thread and the floor loop, and pass `-m` to cyclictest (needs CAP_IPC_LOCK or a
        /// large enough RLIMIT_MEMLOCK; falls back with a warning).
        #[arg(long)]
        lock_memory: bool,
        /// Also run the dedicated thread reading its counters through the Linux backend's
        /// LS7366R driver over an emulated SPI bus at this clock in Hz (each transfer takes its
        /// bytes' wire time): the read a board pays for. 0: not run.
        #[arg(long, default_value_t = 1_000_000, value_parser = parse_spi_hz)]
        board_read_spi_hz: u32,
        /// Hold `/dev/cpu_dma_latency` at 0 (`[sampler] cpu_dma_latency_zero`): no deep CPU
        /// idle states, as cyclictest runs by default. Held for the whole benchmark: both loops
        /// and the floor run under it.
        #[arg(long)]
        cpu_dma_latency_zero: bool,
    },
    /// The flight recorder's cost: loop lateness and process CPU with and without recording,
    /// alternating run by run, on the dedicated thread; and MB per hour of recording.
    Recording {
        /// Sample period: `50ms` or `1ms`, any whole milliseconds.
        #[arg(long, default_value = "1ms", value_parser = parse_period)]
        period: std::time::Duration,
        /// Measured seconds per run.
        #[arg(long, default_value_t = 5.0, value_parser = parse_seconds)]
        seconds: f64,
        /// Runs each way (the figures are medians over them, with their range).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
        runs: u32,
        /// SCHED_FIFO priority of the loop thread (0: normal scheduling).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
        priority: u8,
    },
    /// How many times faster than real time the simulator runs missions on a paused clock, per
    /// wall and per CPU second, in the error-free and the realistic world (or `--config`'s),
    /// and where a simulated second's time goes; `--guard`: the regression check CI runs.
    SimSpeed(sim_speed::SimSpeedArgs),
    /// Odometry drift over a day of fetch missions, with and without the home re-localisation:
    /// the true pose error after each mission and before and after each fix; table, CSV, SVG.
    /// Exits 1 if the p95 error at the day's end with fixes is over 10 mm.
    Drift(drift::DriftArgs),
    /// Each interface's stop timed from the request to the motors and to the wheels at rest, in
    /// real time on the simulator; with `--soak-minutes`, missions back to back on a loaded
    /// machine counting the stops latched, and the counters made silent at the end.
    Stops(stops::StopsArgs),
    /// Spoken requests on a synthesized corpus (espeak-ng, sox): command accuracy per noise
    /// level, false accepts, "stop", latency and CPU of the recogniser.
    Voice(voice::VoiceArgs),
}

/// `50ms`, `1ms` or a bare number of milliseconds, 1 to 1000 (what `[sampler] period_ms` allows).
fn parse_period(text: &str) -> Result<std::time::Duration, String> {
    let digits = text.trim().strip_suffix("ms").unwrap_or(text.trim());
    match digits.parse::<u64>() {
        Ok(ms) if (1..=1000).contains(&ms) => Ok(std::time::Duration::from_millis(ms)),
        _ => Err(format!(
            "`{text}` is not a period: expected whole milliseconds from 1 to 1000, e.g. 50ms or 1ms"
        )),
    }
}

/// Seconds from 0.5 to 3600, as `bench timing --seconds` takes them.
fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && (0.5..=3600.0).contains(&s) => Ok(s),
        _ => Err(format!("`{text}`: expected seconds from 0.5 to 3600")),
    }
}

/// An SPI clock for `bench timing --board-read-spi-hz`: 0 (off), or what
/// `linux.counters.ls7366r.spi_hz` allows (10 kHz to 20 MHz).
fn parse_spi_hz(text: &str) -> Result<u32, String> {
    match text.parse::<u32>() {
        Ok(hz) if hz == 0 || (10_000..=20_000_000).contains(&hz) => Ok(hz),
        _ => Err(format!(
            "`{text}` is not an SPI clock: expected 0 (off) or 10000 to 20000000 Hz"
        )),
    }
}

/// Runs the bench `command` names.
pub fn main(command: BenchCommand) -> ExitCode {
    match command {
        BenchCommand::Accuracy(args) => accuracy::main(args),
        BenchCommand::Gains { period_ms } => gains::main(period_ms),
        BenchCommand::Timing {
            period,
            seconds,
            runs,
            priority,
            wake_ahead_us,
            lock_memory,
            board_read_spi_hz,
            cpu_dma_latency_zero,
        } => timing::main(bedside::bench::timing::Options {
            period,
            seconds,
            runs: runs as usize,
            priority,
            wake_ahead_us,
            lock_memory,
            board_read_spi_hz: (board_read_spi_hz > 0).then_some(board_read_spi_hz),
            cpu_dma_latency_zero,
        }),
        BenchCommand::Recording {
            period,
            seconds,
            runs,
            priority,
        } => recording::main(bedside::bench::timing::Options {
            period,
            seconds,
            runs: runs as usize,
            priority,
            wake_ahead_us: 0,
            lock_memory: false,
            board_read_spi_hz: None,
            cpu_dma_latency_zero: false,
        }),
        BenchCommand::SimSpeed(args) => sim_speed::main(args),
        BenchCommand::Drift(args) => drift::main(&args),
        BenchCommand::Voice(args) => voice::main(args),
        BenchCommand::Stops(args) => stops::main(args),
    }
}
