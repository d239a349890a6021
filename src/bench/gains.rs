//! `bedside bench gains [--period MS]`: the sweep the default gains were chosen from. Each
//! controller's two settings over a grid, scored by the peak lateral error (odometry) on the 10 m
//! line with the step load half-way, the experiment where coupling matters most. The same
//! procedure for the cross-coupled PI controller and for the independent loops, and at any sample
//! period, so the baseline is as well tuned as the controller it is compared with. The settings
//! are physical (time constants, a gain on normalised speed), so one grid serves every period;
//! a grid point `config check` refuses at that period shows as "refused".

use super::accuracy::{Mechanics, line, peak_lateral};
use super::{ScenarioError, Strategy};
use bedside_runtime::controller::ControllerMode;
use bedside_runtime::settings::ControllerSettings;
use bedside_sim::LoadKind;

/// What a grid point gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Score {
    /// Peak lateral error in mm.
    PeakLateral(f64),
    /// `config check` refuses the point at this period (the loop cannot hold it).
    Refused,
    /// The drive did not complete.
    Failed,
}

/// One grid point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub proportional: f64,
    pub integral: f64,
    pub score: Score,
}

/// A controller's grid: the proportional setting by rows, the integral time by columns.
#[derive(Debug, Clone, Copy)]
pub struct Grid {
    pub mode: ControllerMode,
    pub title: &'static str,
    pub proportional: &'static [f64],
    pub integral_ms: &'static [f64],
}

/// Cross-coupled PI: `coupling_time_constant_ms` × `coupling_integral_time_ms`.
pub const PI_GRID: Grid = Grid {
    mode: ControllerMode::CrossCoupledPi,
    title: "cross-coupled-pi (coupling_time_constant_ms, coupling_integral_time_ms)",
    proportional: &[50.0, 100.0, 200.0, 400.0, 800.0],
    integral_ms: &[100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0],
};

/// Independent loops: `speed_loop_gain` × `speed_loop_integral_time_ms`.
pub const INDEPENDENT_GRID: Grid = Grid {
    mode: ControllerMode::Independent,
    title: "independent (speed_loop_gain, speed_loop_integral_time_ms)",
    proportional: &[0.25, 0.5, 1.0, 2.0, 4.0],
    integral_ms: &[5.0, 10.0, 20.0, 40.0, 80.0, 160.0],
};

impl Grid {
    pub fn len(&self) -> usize {
        self.proportional.len() * self.integral_ms.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The grid point `settings` sits on.
    pub fn point_of(&self, settings: &ControllerSettings) -> (f64, f64) {
        match self.mode {
            ControllerMode::Independent => (
                settings.speed_loop_gain,
                settings.speed_loop_integral_time_ms,
            ),
            _ => (
                settings.coupling_time_constant_ms,
                settings.coupling_integral_time_ms,
            ),
        }
    }
}

/// Sweeps one controller's grid at `period_ms`.
pub fn sweep(grid: &Grid, period_ms: u64, tick: &dyn Fn()) -> Result<Vec<Point>, ScenarioError> {
    let mut points = Vec::new();
    for &p in grid.proportional {
        for &i in grid.integral_ms {
            tick();
            let mut scenario = line(
                grid.mode,
                10_000.0,
                Some(LoadKind::Step { after_mm: 5000.0 }),
                Mechanics::default(),
                Strategy::CONTROLLER_ONLY,
            )?;
            scenario.config.sampler.period_ms = period_ms;
            let c = &mut scenario.config.controller;
            match grid.mode {
                ControllerMode::Independent => {
                    c.speed_loop_gain = p;
                    c.speed_loop_integral_time_ms = i;
                }
                _ => {
                    c.coupling_time_constant_ms = p;
                    c.coupling_integral_time_ms = i;
                }
            }
            let score = match scenario.run() {
                Ok(trace) => Score::PeakLateral(peak_lateral(&trace)),
                Err(ScenarioError::Config(_)) => Score::Refused,
                Err(_) => Score::Failed,
            };
            points.push(Point {
                proportional: p,
                integral: i,
                score,
            });
        }
    }
    Ok(points)
}

/// A grid as text: rows the proportional setting, columns the integral time; `*` marks
/// `chosen`.
pub fn render(grid: &Grid, period_ms: u64, points: &[Point], chosen: (f64, f64)) -> String {
    let mut out = format!(
        "{} at {period_ms} ms: peak lateral error (mm), 10 m line, step load half-way\n{:>10}",
        grid.title, "P \\ Ti ms"
    );
    for i in grid.integral_ms {
        out.push_str(&format!(" {i:>8}"));
    }
    out.push('\n');
    for &p in grid.proportional {
        out.push_str(&format!("{p:>10}"));
        for &i in grid.integral_ms {
            let cell = points
                .iter()
                .find(|x| x.proportional == p && x.integral == i)
                .map_or_else(
                    || "-".to_string(),
                    |x| match x.score {
                        Score::PeakLateral(v) => format!("{v:.2}"),
                        Score::Refused => "refused".to_string(),
                        Score::Failed => "failed".to_string(),
                    },
                );
            let mark = if (p, i) == chosen { "*" } else { " " };
            out.push_str(&format!(" {cell:>7}{mark}"));
        }
        let trimmed = out.trim_end_matches(' ').len();
        out.truncate(trimmed);
        out.push('\n');
    }
    out
}
