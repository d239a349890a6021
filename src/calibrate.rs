//! `bedside calibrate umbmark`: drives UMBmark's bidirectional square test and turns the return
//! errors into odometry corrections (per-wheel scale and effective wheel base), written as a
//! config profile to layer over the robot's own.
//!
//! On the simulator the return errors come from its ground truth. On a real robot (`--manual`)
//! the robot drives each square in real time and the user types the measured return error.

use crate::bench::{Scenario, ScenarioError, Strategy};
use crate::settings::BedsideSettings;
use crate::{ConfigError, Robot};
use bedside_runtime::actors::motion::MotionError;
use bedside_runtime::actors::navigator::Navigator;
use bedside_runtime::planner::Goal;
use bedside_runtime::pose::Pose;
use bedside_runtime::umbmark::{Corrections, ReturnError, Umbmark, UmbmarkError};
use std::io::{BufRead, Write};
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct UmbmarkArgs {
    /// The robot's configuration, repeatable as for `run` (a [sim] section holds the simulated
    /// mechanical errors).
    #[arg(long)]
    pub config: Vec<PathBuf>,
    /// Side of the square.
    #[arg(long, default_value_t = 4000.0)]
    pub side_mm: f64,
    /// Runs in each direction.
    #[arg(long, default_value_t = 5)]
    pub runs: u32,
    /// Real robot: drive in real time and type each run's measured return error.
    #[arg(long)]
    pub manual: bool,
    /// Where to write the corrections profile.
    #[arg(long, default_value = "umbmark.toml")]
    pub out: PathBuf,
    /// Simulator: run the test again with the corrections applied and report the improvement.
    #[arg(long)]
    pub verify: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("--runs must be 1 to 50, got {0}")]
    Runs(u32),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Umbmark(#[from] UmbmarkError),
    #[error(
        "without --manual the test needs the simulator's ground truth; on a real robot use --manual"
    )]
    NeedsGroundTruth,
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Standard input closed while a run waited for the operator.
    #[error("input ended")]
    InputEnded,
    #[error(transparent)]
    Open(#[from] crate::backends::BackendError),
    #[error(transparent)]
    Start(#[from] crate::StartError),
    #[error("the run failed: {0}")]
    Run(#[source] MotionError),
}

/// The square of one UMBmark run: start at `start` heading +x, four corners, back on the start
/// heading. Counter-clockwise turns left.
fn square(start: Pose, side: f64, clockwise: bool) -> Vec<Goal> {
    let s = if clockwise { -side } else { side };
    let corners = [(side, 0.0), (side, s), (0.0, s)];
    let mut goals: Vec<Goal> = corners
        .iter()
        .map(|&(dx, dy)| Goal {
            x_mm: start.x_mm + dx,
            y_mm: start.y_mm + dy,
            heading_rad: None,
        })
        .collect();
    goals.push(start.into());
    goals
}

/// Start poses and room for the test: the squares fit with the body's clearance.
fn layout(config: &BedsideSettings, side: f64) -> (f64, Pose, Pose) {
    // Room for the true path to stray from the square by a metre before it meets a wall.
    let margin = config.platform.body_radius_mm + 1000.0;
    let room = side + 2.0 * margin;
    (
        room,
        Pose::new(margin, margin, 0.0),
        Pose::new(margin, margin + side, 0.0),
    )
}

/// Drives the test on the simulator and evaluates it.
pub fn umbmark_on_sim(
    config: &BedsideSettings,
    side: f64,
    runs: u32,
) -> Result<Umbmark, CalibrateError> {
    let mut config = config.clone();
    let (room, ccw_start, cw_start) = layout(&config, side);
    config.make_empty_room(room, room);
    if let Some(sim) = config.sim.as_mut() {
        sim.loads.clear();
    }
    let errors = |start: Pose, clockwise: bool| -> Result<Vec<ReturnError>, CalibrateError> {
        (0..runs)
            .map(|run| {
                let mut c = config.clone();
                // Each run its own slip, as each real run meets the floor anew.
                if let Some(slip) = c.sim.as_mut().and_then(|s| s.slip.as_mut()) {
                    slip.seed = slip
                        .seed
                        .wrapping_add(u64::from(run) * 2 + u64::from(clockwise));
                }
                let trace = Scenario {
                    config: c,
                    start,
                    goals: square(start, side, clockwise),
                    strategy: Strategy::RUNTIME,
                }
                .run()?;
                Ok(ReturnError {
                    x_mm: trace.truth.x_mm - trace.odometry.x_mm,
                    y_mm: trace.truth.y_mm - trace.odometry.y_mm,
                })
            })
            .collect()
    };
    let cw = errors(cw_start, true)?;
    let ccw = errors(ccw_start, false)?;
    Ok(Umbmark::evaluate(side, &cw, &ccw)?)
}

/// Applies corrections to a configuration (composing with any it already has).
pub fn apply(config: &mut BedsideSettings, c: &Corrections) {
    config.platform.wheel_base_mm = c.wheel_base_mm;
    config.platform.left_wheel_scale *= c.left_scale;
    config.platform.right_wheel_scale *= c.right_scale;
}

/// The profile that carries the corrections.
pub fn profile(config: &BedsideSettings, u: &Umbmark, c: &Corrections) -> String {
    format!(
        "# UMBmark odometry corrections, written by `bedside calibrate umbmark`.\n\
         # Square {side} mm, return error centres of gravity cw ({cwx:.1}, {cwy:.1}) mm, ccw ({ccwx:.1}, {ccwy:.1}) mm,\n\
         # E_max,syst = {e:.1} mm, α = {a:.4}°, β = {b:.4}°, E_d = {ed:.6}, E_b = {eb:.6}.\n\
         # Layer it over the robot's profile: bedside run --config ROBOT.toml --config THIS.toml\n\
         [platform]\n\
         wheel_base_mm = {base:.3}\n\
         left_wheel_scale = {l:.6}\n\
         right_wheel_scale = {r:.6}\n",
        side = u.side_mm,
        cwx = u.cg_cw.x_mm,
        cwy = u.cg_cw.y_mm,
        ccwx = u.cg_ccw.x_mm,
        ccwy = u.cg_ccw.y_mm,
        e = u.e_max_syst_mm,
        a = u.alpha_deg,
        b = u.beta_deg,
        ed = c.diameter_ratio,
        eb = c.wheel_base_ratio,
        base = c.wheel_base_mm,
        l = config.platform.left_wheel_scale * c.left_scale,
        r = config.platform.right_wheel_scale * c.right_scale,
    )
}

/// The command.
pub fn umbmark(args: &UmbmarkArgs) -> Result<(), CalibrateError> {
    if !(1..=50).contains(&args.runs) {
        return Err(CalibrateError::Runs(args.runs));
    }
    let config = BedsideSettings::load(&args.config)?;
    let result = if args.manual {
        umbmark_manual(&config, args.side_mm, args.runs)?
    } else {
        if config.sim.is_none() || !config.backend.uses_sim() {
            return Err(CalibrateError::NeedsGroundTruth);
        }
        umbmark_on_sim(&config, args.side_mm, args.runs)?
    };
    let corrections = result.corrections(config.platform.wheel_base_mm)?;
    println!(
        "UMBmark {} mm square, {} runs each way\n  centre of gravity cw  ({:8.2}, {:8.2}) mm\n  centre of gravity ccw ({:8.2}, {:8.2}) mm\n  E_max,syst {:.2} mm   α {:.4}°   β {:.4}°\n  E_d {:.6}   E_b {:.6}   → wheel base {:.2} mm, wheel scales L {:.6} R {:.6}",
        args.side_mm,
        args.runs,
        result.cg_cw.x_mm,
        result.cg_cw.y_mm,
        result.cg_ccw.x_mm,
        result.cg_ccw.y_mm,
        result.e_max_syst_mm,
        result.alpha_deg,
        result.beta_deg,
        corrections.diameter_ratio,
        corrections.wheel_base_ratio,
        corrections.wheel_base_mm,
        config.platform.left_wheel_scale * corrections.left_scale,
        config.platform.right_wheel_scale * corrections.right_scale,
    );
    std::fs::write(&args.out, profile(&config, &result, &corrections)).map_err(|source| {
        CalibrateError::Write {
            path: args.out.clone(),
            source,
        }
    })?;
    println!("corrections written to {}", args.out.display());
    if args.verify && !args.manual {
        let mut corrected = config.clone();
        apply(&mut corrected, &corrections);
        corrected.validate()?;
        let after = umbmark_on_sim(&corrected, args.side_mm, args.runs)?;
        println!(
            "verification with the corrections applied: E_max,syst {:.2} mm → {:.2} mm ({:.1}× smaller)",
            result.e_max_syst_mm,
            after.e_max_syst_mm,
            result.e_max_syst_mm / after.e_max_syst_mm
        );
    }
    Ok(())
}

/// Real robot: drive each run in real time, ask for the measured return error.
fn umbmark_manual(
    config: &BedsideSettings,
    side: f64,
    runs: u32,
) -> Result<Umbmark, CalibrateError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    let mut collect = |clockwise: bool| -> Result<Vec<ReturnError>, CalibrateError> {
        let mut errors = Vec::new();
        for run in 1..=runs {
            let way = if clockwise {
                "clockwise"
            } else {
                "counter-clockwise"
            };
            println!(
                "run {run}/{runs} {way}: place the robot on the start mark heading along +x (the square turns {}), then press Enter",
                if clockwise { "right" } else { "left" }
            );
            lines.next().ok_or(CalibrateError::InputEnded)??;
            runtime.block_on(drive_square(config, side, clockwise))?;
            errors.push(ask_return_error(&mut lines)?);
        }
        Ok(errors)
    };
    let cw = collect(true)?;
    let ccw = collect(false)?;
    Ok(Umbmark::evaluate(side, &cw, &ccw)?)
}

async fn drive_square(
    config: &BedsideSettings,
    side: f64,
    clockwise: bool,
) -> Result<(), CalibrateError> {
    let opened = crate::open(config)?;
    let robot = Robot::start(config, opened.devices).await?;
    let start = robot.odometer.pose();
    let navigator = Navigator {
        geometry: config.platform.geometry(),
        plans: robot.plans.clone(),
        odometer: robot.odometer.clone(),
        tolerance: config.navigation.tolerance(&config.platform),
        longest_leg_mm: config.room.diagonal_mm(),
    };
    let goals = square(Pose::new(start.x_mm, start.y_mm, 0.0), side, clockwise);
    let result = navigator.drive(&goals).await;
    robot.shutdown().await;
    result.map(|_| ()).map_err(CalibrateError::Run)
}

/// Asks until it gets two finite numbers.
fn ask_return_error(
    lines: &mut impl Iterator<Item = std::io::Result<String>>,
) -> Result<ReturnError, CalibrateError> {
    loop {
        print!("measured return error, true minus start mark, x y in mm (e.g. `-12.5 30`): ");
        let _ = std::io::stdout().flush();
        let line = lines.next().ok_or(CalibrateError::InputEnded)??;
        match parse_return_error(&line) {
            Ok(e) => return Ok(e),
            Err(why) => println!("{why}; try again"),
        }
    }
}

/// Parses `x y` (millimetres).
pub fn parse_return_error(line: &str) -> Result<ReturnError, String> {
    let numbers: Vec<&str> = line
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .collect();
    let [x, y] = numbers.as_slice() else {
        return Err(format!("expected two numbers, got `{}`", line.trim()));
    };
    let parse = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{s}` is not a number of millimetres"))
    };
    Ok(ReturnError {
        x_mm: parse(x)?,
        y_mm: parse(y)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typed_return_errors_are_parsed_or_refused_with_a_reason() {
        assert_eq!(
            parse_return_error(" -12.5  30 ").unwrap(),
            ReturnError {
                x_mm: -12.5,
                y_mm: 30.0
            }
        );
        assert_eq!(
            parse_return_error("4,5").unwrap(),
            ReturnError {
                x_mm: 4.0,
                y_mm: 5.0
            }
        );
        assert!(
            parse_return_error("12")
                .unwrap_err()
                .contains("two numbers")
        );
        assert!(parse_return_error("1 abc").unwrap_err().contains("`abc`"));
        assert!(parse_return_error("1 NaN").is_err());
    }

    #[test]
    fn squares_turn_the_right_way_and_close() {
        let start = Pose::new(500.0, 4500.0, 0.0);
        let cw = square(start, 4000.0, true);
        assert_eq!(
            (cw[1].x_mm, cw[1].y_mm),
            (4500.0, 500.0),
            "clockwise goes right (down) first"
        );
        assert_eq!(
            cw.last().map(|g| (g.x_mm, g.y_mm, g.heading_rad)),
            Some((500.0, 4500.0, Some(0.0)))
        );
        let ccw = square(Pose::new(500.0, 500.0, 0.0), 4000.0, false);
        assert_eq!((ccw[1].x_mm, ccw[1].y_mm), (4500.0, 4500.0));
    }
}
