//! `bedside bench timing`: the real control loop on the wall clock (simulator backend), both loop
//! implementations in the same run, idle and with a CPU hog on the other core. (`bench
//! sim-speed`, the simulator on a paused clock, is [`super::sim_speed`]; it drives the same
//! [`mission_script`].)
//!
//! Timings on a shared machine are noisy, so every figure is the median over repeated runs, the
//! two implementations alternate run by run (so a burst of load hits both alike), and they are
//! compared by ratio. Nothing here is a test: no figure fails CI.

use super::board_read::{EmulatedBoardCounters, PAIR_READ_BYTES};
use super::cyclictest;
use crate::backends::open;
use crate::settings::BedsideSettings;
use crate::supervisor::Robot;
use bedside_mission::{Mission, MissionEvent};
use bedside_runtime::actors::control_thread::{RealtimeConfig, pin_to_cpu, process_cpu_time};
use bedside_runtime::actors::floor::measure_floor;
use bedside_runtime::timing::{LoopKind, PHASES, Percentiles, Phase, TimingSnapshot, median};
use std::time::Duration;

/// What `bench timing` runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    pub period: Duration,
    /// Measured seconds per run (after a warm-up).
    pub seconds: f64,
    /// Runs per implementation and condition.
    pub runs: usize,
    /// SCHED_FIFO priority for the dedicated thread (0: normal scheduling).
    pub priority: u8,
    /// The dedicated thread's `[sampler] wake_ahead_us`.
    pub wake_ahead_us: u64,
    /// The dedicated thread's `[sampler] lock_memory` (and the floor's, and cyclictest's `-m`).
    pub lock_memory: bool,
    /// Also run the dedicated thread reading its counters through the LS7366R driver over an
    /// emulated SPI bus at this clock ([`super::board_read`]): the read a board pays for.
    pub board_read_spi_hz: Option<u32>,
    /// The dedicated thread's (and the floor's) `[sampler] cpu_dma_latency_zero`.
    pub cpu_dma_latency_zero: bool,
}

impl Options {
    /// The realtime options the dedicated thread, the floor loop and cyclictest all run with.
    pub fn realtime(&self) -> RealtimeConfig {
        RealtimeConfig {
            priority: self.priority,
            lock_memory: self.lock_memory,
            cpu: Some(LOOP_CPU),
            wake_ahead: Duration::from_micros(self.wake_ahead_us),
            cpu_dma_latency_zero: self.cpu_dma_latency_zero,
        }
    }
}

/// Whether a CPU hog runs on the other core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Condition {
    Idle,
    Loaded,
}

impl std::fmt::Display for Condition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Condition::Idle => "idle",
            Condition::Loaded => "CPU hog on the other core",
        })
    }
}

/// Where the control loop's counter readings come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadPath {
    /// The simulator's counters: almost free.
    Simulated,
    /// The LS7366R driver over an emulated SPI bus at `spi_hz` ([`super::board_read`]).
    Ls7366r { spi_hz: u32 },
}

/// One measured run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Run {
    pub timing: TimingSnapshot,
    /// CPU seconds of the whole process per second of operation.
    pub process_cpu_per_s: f64,
    /// CPU seconds of the loop thread per second, where the loop has a thread.
    pub thread_cpu_per_s: Option<f64>,
    /// How long each [`Phase`] of a cycle took.
    pub phases: [Percentiles; PHASES],
}

/// The medians over the runs of one implementation under one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub condition: Condition,
    pub loop_kind: LoopKind,
    pub read: ReadPath,
    pub runs: usize,
    pub lateness: Percentiles,
    pub latency: Percentiles,
    /// The lowest and highest of the runs' p99s: the spread behind the medians.
    pub lateness_p99_spread: Spread,
    pub latency_p99_spread: Spread,
    pub process_cpu_per_s: f64,
    pub thread_cpu_per_s: Option<f64>,
    pub missed_ticks: f64,
    pub overruns: f64,
    pub cycles: f64,
    pub phases: [Percentiles; PHASES],
}

/// The machine's floor under one condition: the bare sleep loop (medians over runs) and
/// cyclictest where it is installed.
#[derive(Debug, Clone, PartialEq)]
pub struct Floor {
    pub condition: Condition,
    pub lateness: Percentiles,
    pub lateness_p99_spread: Spread,
    /// cyclictest's p99 spread over its runs (empty where it did not run).
    pub cyclictest_p99_spread: Spread,
    pub missed: f64,
    pub cyclictest: Cyclictest,
}

/// The lowest and highest of one figure over the runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// The range of each run's p99 (NaN both ways for no runs).
    pub fn of_p99(runs: &[Percentiles]) -> Self {
        let p99 = || runs.iter().map(|p| p.p99_us);
        Spread {
            min: p99().reduce(f64::min).unwrap_or(f64::NAN),
            max: p99().reduce(f64::max).unwrap_or(f64::NAN),
        }
    }
}

impl std::fmt::Display for Spread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.1}–{:.1}", self.min, self.max)
    }
}

/// What became of cyclictest.
#[derive(Debug, Clone, PartialEq)]
pub enum Cyclictest {
    NotFound,
    Failed(String),
    Measured(Percentiles),
}

/// Everything `bench timing` measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Results {
    pub loops: Vec<Summary>,
    pub floors: Vec<Floor>,
}

/// The CPU this machine's loop thread is pinned to, and the one the hog is pinned to.
const LOOP_CPU: usize = 0;
const HOG_CPU: usize = 1;
/// Discarded at the start of each run: thread start-up, first page faults, the first plan.
const WARM_UP: Duration = Duration::from_millis(500);

/// Measures one run of one implementation.
pub fn run_once(options: Options, loop_kind: LoopKind, read: ReadPath) -> Result<Run, String> {
    let config = config_for(options, loop_kind)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    runtime.block_on(measure(config, options.seconds, read))
}

pub(crate) fn config_for(options: Options, loop_kind: LoopKind) -> Result<BedsideSettings, String> {
    let mut config = super::hermetic_defaults().map_err(|e| e.to_string())?;
    config.sampler.period_ms = options.period.as_millis() as u64;
    config.sampler.loop_kind = loop_kind;
    if loop_kind == LoopKind::DedicatedThread {
        config.sampler.cpu = Some(LOOP_CPU);
        config.sampler.priority = options.priority;
        config.sampler.wake_ahead_us = options.wake_ahead_us;
        config.sampler.lock_memory = options.lock_memory;
        config.sampler.cpu_dma_latency_zero = options.cpu_dma_latency_zero;
    }
    // The safety bounds are counted in periods; at 1 ms the defaults (2 periods stale, 10
    // overruns) are a few milliseconds, and one host stall would stop the robot — or fail its
    // start — and the run would measure an idle loop instead of one stepping and commanding. The
    // benchmark holds both at no less than their 50 ms values in time (100 ms stale, 500 ms of
    // overruns); it still counts every missed tick and overrun.
    let periods_in = |d: Duration| (d.as_millis() / options.period.as_millis().max(1)) as u32;
    config.watchdog.stale_after_periods = config
        .watchdog
        .stale_after_periods
        .max(periods_in(Duration::from_millis(100)));
    config.watchdog.overrun_limit_periods = config
        .watchdog
        .overrun_limit_periods
        .max(periods_in(Duration::from_millis(500)));
    // The default fetch-and-home missions keep the controller stepping and commanding; long
    // dwell-free runs are repeated below for as long as the run lasts.
    config.missions.load_dwell_ms = 0;
    config.validate().map_err(|e| e.to_string())?;
    Ok(config)
}

async fn measure(config: BedsideSettings, seconds: f64, read: ReadPath) -> Result<Run, String> {
    let mut opened = open(&config).map_err(|e| e.to_string())?;
    if let ReadPath::Ls7366r { spi_hz } = read {
        let world = opened
            .sim
            .clone()
            .ok_or("the board read path needs the simulator backend")?;
        opened.devices.counters = Box::new(EmulatedBoardCounters::new(world, spi_hz)?);
    }
    let robot = Robot::start(&config, opened.devices)
        .await
        .map_err(|e| e.to_string())?;
    let keep_driving = drive_the_script(&robot);
    let measured = async {
        tokio::time::sleep(WARM_UP).await;
        robot.sampler.metrics().reset();
        let cpu0 = process_cpu_time();
        let thread0 = robot.sampler.metrics().thread_cpu();
        let wall0 = std::time::Instant::now();
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        let wall = wall0.elapsed().as_secs_f64();
        let cpu1 = process_cpu_time();
        let thread1 = robot.sampler.metrics().thread_cpu();
        let timing = robot.sampler.metrics().snapshot();
        let stats = robot.sampler.metrics().stats();
        let phases = Phase::ALL.map(|p| stats.phase(p).percentiles());
        let process_cpu_per_s = match (cpu0, cpu1) {
            (Some(a), Some(b)) => (b - a).as_secs_f64() / wall,
            _ => f64::NAN,
        };
        let thread_cpu_per_s = thread0.zip(thread1).map(|(a, b)| (b - a) / wall);
        Run {
            timing,
            process_cpu_per_s,
            thread_cpu_per_s,
            phases,
        }
    };
    let run = tokio::select! {
        run = measured => run,
        () = keep_driving => return Err("the mission queue stopped during the run".into()),
    };
    robot.shutdown().await;
    Ok(run)
}

/// Submits [`mission_script`] over and over, each once the one before has finished, so the
/// robot drives for as long as a measurement lasts; returns only if the queue stops.
pub(crate) async fn drive_the_script(robot: &Robot) {
    let mut events = robot.missions.subscribe();
    for mission in mission_script().iter().cycle() {
        if robot.missions.submit(mission.clone()).await.is_err() {
            return;
        }
        while let Ok(event) = events.recv().await {
            if matches!(event, MissionEvent::Finished(_)) {
                break;
            }
        }
    }
}

/// The missions a run (and each sim-speed run) repeats: a fetch, a visit, a return home.
pub fn mission_script() -> Vec<Mission> {
    let fetch = |item: &str, from: &str| Mission::Fetch {
        item: item.into(),
        from: from.into(),
        to: None,
    };
    vec![
        fetch("water", "shelf"),
        fetch("juice", "fridge"),
        Mission::GoTo {
            target: bedside_mission::Target::Place("door".into()),
        },
        Mission::Home,
    ]
}

/// Busy-loops a shell on `cpu` until dropped: load on the core the loop is not pinned to.
pub struct CpuHog {
    child: std::process::Child,
}

impl CpuHog {
    pub fn start(cpu: usize) -> Result<Self, String> {
        let child = std::process::Command::new("sh")
            .args(["-c", "while :; do :; done"])
            .stdin(std::process::Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot start the CPU hog: {e}"))?;
        let hog = CpuHog { child };
        pin_to_cpu(hog.child.id() as libc::pid_t, cpu)
            .map_err(|e| format!("cannot pin the CPU hog to CPU {cpu}: {e}"))?;
        Ok(hog)
    }
}

impl Drop for CpuHog {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Summary {
    /// The loop column: the implementation, and the read path where it is not the simulator's.
    pub fn label(&self) -> String {
        match self.read {
            ReadPath::Simulated => self.loop_kind.to_string(),
            ReadPath::Ls7366r { .. } => "dedicated+LS7366R".into(),
        }
    }

    fn is_simulated_dedicated(&self) -> bool {
        self.loop_kind == LoopKind::DedicatedThread && self.read == ReadPath::Simulated
    }
}

/// The medians of `runs`.
pub fn summarise(
    condition: Condition,
    loop_kind: LoopKind,
    read: ReadPath,
    runs: &[Run],
) -> Summary {
    let med = |f: &dyn Fn(&Run) -> f64| {
        median(&runs.iter().map(f).collect::<Vec<_>>()).unwrap_or(f64::NAN)
    };
    let pct = |get: &dyn Fn(&Run) -> Percentiles| {
        median_percentiles(&runs.iter().map(get).collect::<Vec<_>>())
    };
    let thread: Vec<f64> = runs.iter().filter_map(|r| r.thread_cpu_per_s).collect();
    Summary {
        condition,
        loop_kind,
        read,
        runs: runs.len(),
        lateness: pct(&|r| r.timing.lateness),
        latency: pct(&|r| r.timing.sample_to_command),
        lateness_p99_spread: Spread::of_p99(
            &runs.iter().map(|r| r.timing.lateness).collect::<Vec<_>>(),
        ),
        latency_p99_spread: Spread::of_p99(
            &runs
                .iter()
                .map(|r| r.timing.sample_to_command)
                .collect::<Vec<_>>(),
        ),
        process_cpu_per_s: med(&|r| r.process_cpu_per_s),
        thread_cpu_per_s: median(&thread),
        missed_ticks: med(&|r| r.timing.missed_ticks as f64),
        overruns: med(&|r| r.timing.overruns as f64),
        cycles: med(&|r| r.timing.cycles as f64),
        phases: Phase::ALL.map(|p| pct(&|r| r.phases[p as usize])),
    }
}

/// Each percentile's median over runs; the counts summed.
pub fn median_percentiles(runs: &[Percentiles]) -> Percentiles {
    let med = |f: fn(&Percentiles) -> f64| {
        median(&runs.iter().map(f).collect::<Vec<_>>()).unwrap_or(f64::NAN)
    };
    Percentiles {
        count: runs.iter().map(|p| p.count).sum(),
        p50_us: med(|p| p.p50_us),
        p99_us: med(|p| p.p99_us),
        p999_us: med(|p| p.p999_us),
        max_us: med(|p| p.max_us),
    }
}

/// Progress steps per run of one condition: tokio, dedicated thread, floor, cyclictest, and the
/// dedicated thread with the board read if it runs.
pub fn steps_per_run(options: Options) -> usize {
    4 + usize::from(options.board_read_spi_hz.is_some())
}

/// Runs every condition and implementation, and the floor beside them, alternating run by run
/// (a burst of host load hits all alike).
pub fn run(options: Options, progress: &dyn Fn(&str)) -> Result<Results, String> {
    let mut results = Results {
        loops: Vec::new(),
        floors: Vec::new(),
    };
    let measured = Duration::from_secs_f64(options.seconds);
    if options.cpu_dma_latency_zero {
        // Before the first run, so that every loop and the floor run under it alike.
        bedside_runtime::pm_qos::hold_cpu_dma_latency_zero()
            .map_err(|e| format!("cannot hold cpu_dma_latency at 0: {e}"))?;
    }
    for condition in [Condition::Idle, Condition::Loaded] {
        let _hog = match condition {
            Condition::Idle => None,
            Condition::Loaded => Some(CpuHog::start(HOG_CPU)?),
        };
        let mut tokio_runs = Vec::new();
        let mut thread_runs = Vec::new();
        let mut board_runs = Vec::new();
        let mut floor_runs = Vec::new();
        let mut cyclictest_runs = Vec::new();
        let mut cyclictest_outcome = None;
        for i in 0..options.runs {
            progress(&format!("{condition}: tokio run {}", i + 1));
            tokio_runs.push(run_once(options, LoopKind::Tokio, ReadPath::Simulated)?);
            progress(&format!("{condition}: dedicated-thread run {}", i + 1));
            thread_runs.push(run_once(
                options,
                LoopKind::DedicatedThread,
                ReadPath::Simulated,
            )?);
            if let Some(spi_hz) = options.board_read_spi_hz {
                progress(&format!(
                    "{condition}: dedicated-thread LS7366R run {}",
                    i + 1
                ));
                board_runs.push(run_once(
                    options,
                    LoopKind::DedicatedThread,
                    ReadPath::Ls7366r { spi_hz },
                )?);
            }
            progress(&format!("{condition}: floor run {}", i + 1));
            floor_runs.push(
                measure_floor(options.period, options.realtime(), measured)
                    .map_err(|e| format!("the floor loop could not run: {e}"))?,
            );
            progress(&format!("{condition}: cyclictest run {}", i + 1));
            if cyclictest_outcome.is_none() {
                match cyclictest::run(cyclictest_setup(options)) {
                    Ok(Some(p)) => cyclictest_runs.push(p),
                    Ok(None) => cyclictest_outcome = Some(Cyclictest::NotFound),
                    Err(e) => cyclictest_outcome = Some(Cyclictest::Failed(e)),
                }
            }
        }
        results.loops.push(summarise(
            condition,
            LoopKind::Tokio,
            ReadPath::Simulated,
            &tokio_runs,
        ));
        results.loops.push(summarise(
            condition,
            LoopKind::DedicatedThread,
            ReadPath::Simulated,
            &thread_runs,
        ));
        if let Some(spi_hz) = options.board_read_spi_hz {
            results.loops.push(summarise(
                condition,
                LoopKind::DedicatedThread,
                ReadPath::Ls7366r { spi_hz },
                &board_runs,
            ));
        }
        let lateness: Vec<Percentiles> = floor_runs.iter().map(|r| r.lateness).collect();
        let missed: Vec<f64> = floor_runs.iter().map(|r| r.missed as f64).collect();
        results.floors.push(Floor {
            condition,
            lateness: median_percentiles(&lateness),
            lateness_p99_spread: Spread::of_p99(&lateness),
            cyclictest_p99_spread: Spread::of_p99(&cyclictest_runs),
            missed: median(&missed).unwrap_or(f64::NAN),
            cyclictest: cyclictest_outcome
                .unwrap_or_else(|| Cyclictest::Measured(median_percentiles(&cyclictest_runs))),
        });
    }
    Ok(results)
}

/// cyclictest under the bench's conditions (whole seconds: what its `-D` takes).
fn cyclictest_setup(options: Options) -> cyclictest::Setup {
    cyclictest::Setup {
        period: options.period,
        duration: Duration::from_secs(options.seconds.ceil() as u64),
        cpu: LOOP_CPU,
        priority: options.priority,
        lock_memory: options.lock_memory,
    }
}

/// The aggregate CPU line of /proc/stat: total and stolen jiffies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuStat {
    pub total: u64,
    pub steal: u64,
}

impl CpuStat {
    /// Reads /proc/stat; `None` where it is not Linux's.
    pub fn read() -> Option<Self> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        Self::parse(stat.lines().next()?)
    }

    /// Parses `cpu user nice system idle iowait irq softirq steal ...`.
    pub fn parse(line: &str) -> Option<Self> {
        let mut fields = line.split_whitespace();
        if fields.next()? != "cpu" {
            return None;
        }
        let values: Vec<u64> = fields
            .take(8)
            .map(|f| f.parse().ok())
            .collect::<Option<_>>()?;
        Some(CpuStat {
            total: values.iter().sum(),
            steal: *values.get(7)?,
        })
    }

    /// The share of CPU time between `self` and `later` that the hypervisor gave to others: a
    /// virtual CPU that is not running cannot wake on time, whatever the guest's scheduler does.
    pub fn steal_share_until(&self, later: &CpuStat) -> f64 {
        let total = later.total.saturating_sub(self.total);
        if total == 0 {
            return 0.0;
        }
        later.steal.saturating_sub(self.steal) as f64 / total as f64
    }
}

/// The machine, as the results must state it.
pub fn machine() -> String {
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|k| k.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    let load = std::fs::read_to_string("/proc/loadavg")
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into());
    format!("{cpus} CPUs, {model}, Linux {kernel}; load average at start {load}")
}

fn fmt_pct(p: &Percentiles) -> String {
    format!(
        "{:>8.1} {:>8.1} {:>8.1} {:>8.1}",
        p.p50_us, p.p99_us, p.p999_us, p.max_us
    )
}

/// The results table, the ratios to the floor, the phase breakdown and the targets.
pub fn render(options: Options, results: &Results) -> String {
    use std::fmt::Write as _;
    let summaries = &results.loops;
    let mut out = String::new();
    let _ = writeln!(out, "machine: {}", machine());
    let _ = writeln!(
        out,
        "period {} ms; {} runs × {:.0} s per implementation and condition, medians over runs; \
         dedicated thread and floor pinned to CPU {LOOP_CPU}{}{}, hog on CPU {HOG_CPU}",
        options.period.as_millis(),
        options.runs,
        options.seconds,
        if options.priority > 0 {
            format!(" at SCHED_FIFO {}", options.priority)
        } else {
            String::new()
        },
        if options.lock_memory {
            ", memory locked"
        } else {
            ""
        },
    );
    if options.cpu_dma_latency_zero {
        let _ = writeln!(
            out,
            "cpu_dma_latency held at 0 for the whole benchmark (both loops, the floor; \
             cyclictest holds it itself)"
        );
    }
    if let Some(hz) = options.board_read_spi_hz {
        let _ = writeln!(
            out,
            "dedicated+LS7366R: the dedicated thread reading its counters through the LS7366R \
             driver over an emulated SPI bus at {:.2} MHz ({PAIR_READ_BYTES} bytes a read: {:.1} µs \
             of wire time, busy-waited; spidev's syscall overhead not included)",
            f64::from(hz) / 1e6,
            bedside_linux::ls7366r_emulator::transfer_time(PAIR_READ_BYTES, hz).as_secs_f64() * 1e6
        );
    }
    if options.wake_ahead_us > 0 {
        let _ = writeln!(
            out,
            "dedicated thread wakes {} µs ahead of each deadline ([sampler] wake_ahead_us)",
            options.wake_ahead_us
        );
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<26} {:<17} {:^35} {:^35} {:>9} {:>9} {:>7} {:>8}",
        "condition",
        "loop",
        "lateness µs p50 p99 p99.9 max",
        "sample→command µs p50 p99 p99.9 max",
        "CPU %",
        "thread %",
        "missed",
        "overruns"
    );
    for s in summaries {
        let _ = writeln!(
            out,
            "{:<26} {:<17} {} {} {:>9.3} {:>9} {:>7.0} {:>8.0}",
            s.condition.to_string(),
            s.label(),
            fmt_pct(&s.lateness),
            fmt_pct(&s.latency),
            s.process_cpu_per_s * 100.0,
            s.thread_cpu_per_s
                .map_or("-".into(), |t| format!("{:.3}", t * 100.0)),
            s.missed_ticks,
            s.overruns,
        );
    }
    for f in &results.floors {
        let _ = writeln!(
            out,
            "{:<26} {:<17} {} {:>35} {:>9} {:>9} {:>7.0} {:>8}",
            f.condition.to_string(),
            "floor (bare loop)",
            fmt_pct(&f.lateness),
            "",
            "",
            "",
            f.missed,
            "",
        );
        match &f.cyclictest {
            Cyclictest::Measured(p) => {
                let _ = writeln!(
                    out,
                    "{:<26} {:<17} {}",
                    f.condition.to_string(),
                    "cyclictest",
                    fmt_pct(p)
                );
            }
            Cyclictest::NotFound => {
                let _ = writeln!(
                    out,
                    "{:<26} {:<17} not found on PATH (rt-tests): not run",
                    f.condition.to_string(),
                    "cyclictest"
                );
            }
            Cyclictest::Failed(e) => {
                let _ = writeln!(
                    out,
                    "{:<26} {:<17} did not run: {e}",
                    f.condition.to_string(),
                    "cyclictest"
                );
            }
        }
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<26} {:<17} {:>22} {:>22}",
        "spread over runs", "loop", "p99 lateness µs", "p99 sample→command µs"
    );
    for s in summaries {
        let _ = writeln!(
            out,
            "{:<26} {:<17} {:>22} {:>22}",
            s.condition.to_string(),
            s.label(),
            s.lateness_p99_spread.to_string(),
            s.latency_p99_spread.to_string(),
        );
    }
    for f in &results.floors {
        let _ = writeln!(
            out,
            "{:<26} {:<17} {:>22}",
            f.condition.to_string(),
            "floor (bare loop)",
            f.lateness_p99_spread.to_string(),
        );
        if matches!(f.cyclictest, Cyclictest::Measured(_)) {
            let _ = writeln!(
                out,
                "{:<26} {:<17} {:>22}",
                f.condition.to_string(),
                "cyclictest",
                f.cyclictest_p99_spread.to_string(),
            );
        }
    }
    let _ = writeln!(out);
    for line in floor_ratios(results) {
        let _ = writeln!(out, "{line}");
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "{}", render_phases(results).trim_end());
    let _ = writeln!(out);
    for line in targets(options, summaries) {
        let _ = writeln!(out, "{line}");
    }
    for line in floor_targets(options, results) {
        let _ = writeln!(out, "{line}");
    }
    out
}

/// Each loop's lateness as a multiple of the floor measured under the same condition.
fn floor_ratios(results: &Results) -> Vec<String> {
    let mut lines = Vec::new();
    for s in &results.loops {
        let Some(f) = results.floors.iter().find(|f| f.condition == s.condition) else {
            continue;
        };
        let r = |a: f64, b: f64| a / b;
        lines.push(format!(
            "{}: {} / floor lateness: p50 {:.1}× p99 {:.1}× p99.9 {:.1}× max {:.1}× (p50 {:+.1} µs)",
            s.condition,
            s.label(),
            r(s.lateness.p50_us, f.lateness.p50_us),
            r(s.lateness.p99_us, f.lateness.p99_us),
            r(s.lateness.p999_us, f.lateness.p999_us),
            r(s.lateness.max_us, f.lateness.max_us),
            s.lateness.p50_us - f.lateness.p50_us,
        ));
    }
    for f in &results.floors {
        if let Cyclictest::Measured(c) = &f.cyclictest {
            lines.push(format!(
                "{}: floor / cyclictest lateness: p50 {:.1}× p99 {:.1}× p99.9 {:.1}× max {:.1}×",
                f.condition,
                f.lateness.p50_us / c.p50_us,
                f.lateness.p99_us / c.p99_us,
                f.lateness.p999_us / c.p999_us,
                f.lateness.max_us / c.max_us,
            ));
        }
    }
    lines
}

/// Where a cycle's time goes: each phase's percentiles, per loop and condition.
fn render_phases(results: &Results) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<26} {:<17} {:<32} {:^35}",
        "phases", "loop", "phase", "µs p50 p99 p99.9 max"
    );
    for s in &results.loops {
        for phase in Phase::ALL {
            let _ = writeln!(
                out,
                "{:<26} {:<17} {:<32} {}",
                s.condition.to_string(),
                s.label(),
                phase.name(),
                fmt_pct(&s.phases[phase as usize]),
            );
        }
    }
    out
}

/// Issue 18's targets, against the floor of the same run: the dedicated loop's p99 lateness
/// within 1.5× the floor's and its p50 within 10 µs of it, under each condition; sample →
/// command p99 ≤ 20 µs at 1 kHz.
pub fn floor_targets(options: Options, results: &Results) -> Vec<String> {
    let verdict = |met: bool| if met { "MET" } else { "MISSED" };
    let mut lines = Vec::new();
    for f in &results.floors {
        let Some(d) = results
            .loops
            .iter()
            .find(|s| s.condition == f.condition && s.is_simulated_dedicated())
        else {
            continue;
        };
        let ratio = d.lateness.p99_us / f.lateness.p99_us;
        lines.push(format!(
            "target {}: dedicated-thread p99 lateness ≤ 1.5× floor: {:.1} / {:.1} µs = {ratio:.2}× — {}",
            f.condition,
            d.lateness.p99_us,
            f.lateness.p99_us,
            verdict(ratio <= 1.5)
        ));
        let over = d.lateness.p50_us - f.lateness.p50_us;
        lines.push(format!(
            "target {}: dedicated-thread p50 lateness ≤ floor + 10 µs: {:.1} µs vs floor {:.1} µs ({over:+.1} µs) — {}",
            f.condition,
            d.lateness.p50_us,
            f.lateness.p50_us,
            verdict(over <= 10.0)
        ));
        if options.period.as_millis() == 1 {
            lines.push(format!(
                "target {}: dedicated-thread p99 sample → command ≤ 20 µs at 1 kHz: {:.1} µs — {}",
                f.condition,
                d.latency.p99_us,
                verdict(d.latency.p99_us <= 20.0)
            ));
        }
        if let Some(b) = results
            .loops
            .iter()
            .find(|s| s.condition == f.condition && matches!(s.read, ReadPath::Ls7366r { .. }))
        {
            lines.push(board_read_line(b, d));
        }
    }
    lines
}

/// Sample → command with the board's read, against the simulator's in the same run, and the bus
/// time the read's bytes alone take.
fn board_read_line(board: &Summary, simulated: &Summary) -> String {
    let ReadPath::Ls7366r { spi_hz } = board.read else {
        return String::new();
    };
    let bus = bedside_linux::ls7366r_emulator::transfer_time(PAIR_READ_BYTES, spi_hz);
    format!(
        "{}: sample → command with the LS7366R read ({PAIR_READ_BYTES} bytes at {:.2} MHz: {:.1} µs \
         on the bus): p50 {:.1} µs, p99 {:.1} µs (simulated read: p50 {:.1}, p99 {:.1} µs)",
        board.condition,
        f64::from(spi_hz) / 1e6,
        bus.as_secs_f64() * 1e6,
        board.latency.p50_us,
        board.latency.p99_us,
        simulated.latency.p50_us,
        simulated.latency.p99_us,
    )
}

/// The targets for this period, each against the idle dedicated-thread figure (the loop
/// a robot builder would run fast), with the tokio figure beside it.
pub fn targets(options: Options, summaries: &[Summary]) -> Vec<String> {
    let find = |k| {
        summaries.iter().find(|s| {
            s.condition == Condition::Idle && s.loop_kind == k && s.read == ReadPath::Simulated
        })
    };
    let (Some(d), Some(t)) = (find(LoopKind::DedicatedThread), find(LoopKind::Tokio)) else {
        return Vec::new();
    };
    let check = |what: &str, measured: f64, tokio: f64, limit: f64, unit: &str| {
        format!(
            "target {what} ≤ {limit} {unit}: dedicated-thread {measured:.2} {unit} — {} (tokio {tokio:.2} {unit})",
            if measured <= limit { "MET" } else { "MISSED" }
        )
    };
    let mut lines = Vec::new();
    let period_ms = options.period.as_millis();
    if period_ms == 50 {
        lines.push(check(
            "p99 lateness",
            d.lateness.p99_us,
            t.lateness.p99_us,
            200.0,
            "µs",
        ));
        lines.push(check(
            "max lateness",
            d.lateness.max_us,
            t.lateness.max_us,
            2000.0,
            "µs",
        ));
        lines.push(check(
            "CPU at 20 Hz",
            d.process_cpu_per_s * 100.0,
            t.process_cpu_per_s * 100.0,
            1.0,
            "% of a core",
        ));
    }
    if period_ms == 1 {
        lines.push(check(
            "p99 lateness",
            d.lateness.p99_us,
            t.lateness.p99_us,
            100.0,
            "µs",
        ));
        lines.push(check(
            "CPU at 1 kHz",
            d.process_cpu_per_s * 100.0,
            t.process_cpu_per_s * 100.0,
            10.0,
            "% of a core",
        ));
    }
    lines.push(check(
        "p99 sample → command",
        d.latency.p99_us,
        t.latency.p99_us,
        50.0,
        "µs",
    ));
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_field_of_the_cpu_line() {
        let a = CpuStat::parse("cpu  100 0 50 800 10 0 5 35 0 0").unwrap();
        assert_eq!(
            a,
            CpuStat {
                total: 1000,
                steal: 35
            }
        );
        let b = CpuStat::parse("cpu  200 0 60 900 10 0 5 135 0 0").unwrap();
        // 310 jiffies passed, 100 of them stolen.
        assert!((a.steal_share_until(&b) - 100.0 / 310.0).abs() < 1e-12);
        assert_eq!(CpuStat::parse("cpu0 1 2 3"), None);
        assert_eq!(CpuStat::parse("intr 1 2 3 4 5 6 7 8"), None);
    }

    #[test]
    fn summaries_are_medians_over_runs() {
        let run = |p99: f64, cpu: f64| Run {
            timing: TimingSnapshot {
                lateness: Percentiles {
                    count: 10,
                    p99_us: p99,
                    ..Percentiles::default()
                },
                ..TimingSnapshot::default()
            },
            process_cpu_per_s: cpu,
            thread_cpu_per_s: None,
            phases: [Percentiles::default(); PHASES],
        };
        let s = summarise(
            Condition::Idle,
            LoopKind::Tokio,
            ReadPath::Simulated,
            &[run(30.0, 0.01), run(10.0, 0.03), run(500.0, 0.02)],
        );
        assert_eq!(s.lateness.p99_us, 30.0);
        assert_eq!(
            s.lateness_p99_spread,
            Spread {
                min: 10.0,
                max: 500.0
            }
        );
        assert_eq!(s.lateness.count, 30);
        assert_eq!(s.process_cpu_per_s, 0.02);
        assert_eq!(s.thread_cpu_per_s, None);
    }
}
