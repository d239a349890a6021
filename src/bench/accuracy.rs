//! `bedside bench accuracy`: the paper's experiments (section IV) on the simulator, for each
//! controller mode, side by side with the paper's figures and this project's targets.

use super::{Scenario, ScenarioError, Strategy, Trace, hermetic_defaults};
use bedside_runtime::controller::ControllerMode;
use bedside_runtime::planner::{Goal, PlanOptions};
use bedside_runtime::pose::{Pose, PoseError};
use bedside_runtime::wheels::Wheel;
use bedside_sim::{LoadKind, LoadSettings, SlipSettings};
use serde::Serialize;

/// The asymmetric load of the line experiments: extra friction on the right wheel, as a fraction
/// of full drive (the paper does not give its load; 5 % of full drive is a clearly visible one on
/// a 60 % cruise command).
pub const LOAD_FRACTION: f64 = 0.05;

/// Mechanical errors of experiment 5: UMBmark's classic pair (E_d = 1.002, a 1 % wheel-base
/// error) and random slip.
pub const TRUE_RIGHT_DIAMETER_MM: f64 = 114.0 * 1.002;
pub const TRUE_WHEEL_BASE_MM: f64 = 606.0;
pub const SLIP_STDDEV: f64 = 0.01;

/// How much to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    /// CI mode: the slip runs once instead of over five seeds, no plots.
    pub quick: bool,
}

/// A target this project sets for the cross-coupled PI controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", content = "value", rename_all = "kebab-case")]
pub enum Target {
    AtMost(f64),
    AtLeast(f64),
}

impl Target {
    pub fn met_by(&self, value: f64) -> bool {
        match *self {
            Target::AtMost(limit) => value <= limit,
            Target::AtLeast(limit) => value >= limit,
        }
    }
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::AtMost(v) => write!(f, "≤ {v}"),
            Target::AtLeast(v) => write!(f, "≥ {v}"),
        }
    }
}

/// One line of the table: a metric of an experiment for each controller mode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub experiment: String,
    pub metric: String,
    pub unit: &'static str,
    /// The paper's figure for this metric, where it gives one.
    pub paper: &'static str,
    pub target: Option<Target>,
    pub independent: f64,
    pub cross_coupled_p: f64,
    pub cross_coupled_pi: f64,
}

impl Row {
    pub fn value(&self, mode: ControllerMode) -> f64 {
        match mode {
            ControllerMode::Independent => self.independent,
            ControllerMode::CrossCoupledP => self.cross_coupled_p,
            ControllerMode::CrossCoupledPi => self.cross_coupled_pi,
        }
    }

    /// Whether the PI controller meets the target (None: no target).
    pub fn pi_meets_target(&self) -> Option<bool> {
        self.target.map(|t| t.met_by(self.cross_coupled_pi))
    }
}

/// The traces the plots are drawn from, one per controller mode.
#[derive(Debug, Clone, Default)]
pub struct Traces {
    pub line_constant: Vec<(ControllerMode, Trace)>,
    pub line_step: Vec<(ControllerMode, Trace)>,
    pub figure_eight: Vec<(ControllerMode, Trace)>,
    /// The PI controller's figure-eight with mechanical errors (first slip seed).
    pub figure_eight_mechanical: Option<Trace>,
    pub line_start: Pose,
    pub eight_start: Pose,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub rows: Vec<Row>,
    pub traces: Traces,
    pub options: Options,
}

impl Report {
    /// Rows whose target the PI controller misses.
    pub fn missed(&self) -> Vec<&Row> {
        self.rows
            .iter()
            .filter(|r| r.pi_meets_target() == Some(false))
            .collect()
    }
}

/// Simulated mechanical errors.
#[derive(Debug, Clone, Copy, Default)]
pub struct Mechanics {
    /// E_d = 1.002 and a 1 % wheel-base error.
    pub faulty: bool,
    /// Random slip with this seed.
    pub slip_seed: Option<u64>,
}

const LINE_Y_MM: f64 = 1500.0;
const LINE_X0_MM: f64 = 700.0;

fn base(
    mode: ControllerMode,
    width_mm: f64,
    depth_mm: f64,
    loads: Vec<LoadSettings>,
    mechanics: Mechanics,
) -> Result<crate::BedsideConfig, ScenarioError> {
    let mut config = hermetic_defaults()?;
    config.controller.mode = mode;
    config.room.width_mm = width_mm;
    config.room.depth_mm = depth_mm;
    config.places.retain(|name, _| name == "home");
    // The benchmark rooms are empty: every straight line is clear.
    config.routes = Default::default();
    if let Some(sim) = config.sim.as_mut() {
        sim.boxes.clear();
        sim.loads = loads;
        if mechanics.faulty {
            sim.right_wheel_diameter_mm = Some(TRUE_RIGHT_DIAMETER_MM);
            sim.wheel_base_mm = Some(TRUE_WHEEL_BASE_MM);
        }
        sim.slip = mechanics.slip_seed.map(|seed| SlipSettings {
            stddev: SLIP_STDDEV,
            seed,
        });
    }
    Ok(config)
}

/// A straight line along +x of `length_mm`, optionally under the asymmetric load.
pub fn line(
    mode: ControllerMode,
    length_mm: f64,
    load: Option<LoadKind>,
    mechanics: Mechanics,
    strategy: Strategy,
) -> Result<Scenario, ScenarioError> {
    let loads = load
        .map(|kind| vec![LoadSettings::new(Wheel::Right, LOAD_FRACTION, kind)])
        .unwrap_or_default();
    let config = base(
        mode,
        length_mm + 2.0 * LINE_X0_MM,
        2.0 * LINE_Y_MM,
        loads,
        mechanics,
    )?;
    let start = Pose::new(LINE_X0_MM, LINE_Y_MM, 0.0);
    let goal = Pose::new(LINE_X0_MM + length_mm, LINE_Y_MM, 0.0);
    Ok(Scenario {
        config,
        start,
        goals: vec![goal.into()],
        strategy,
    })
}

const EIGHT_CENTRE_MM: f64 = 3000.0;

/// The figure-eight: two 2 × 2 m squares meeting at the start, the first driven
/// counter-clockwise and the second clockwise, stopping at every corner (as the paper's
/// platform did), back to the start pose.
pub fn figure_eight(
    mode: ControllerMode,
    mechanics: Mechanics,
    strategy: Strategy,
) -> Result<Scenario, ScenarioError> {
    let config = base(
        mode,
        2.0 * EIGHT_CENTRE_MM,
        2.0 * EIGHT_CENTRE_MM,
        Vec::new(),
        mechanics,
    )?;
    let (c, side) = (EIGHT_CENTRE_MM, 2000.0);
    let start = Pose::new(c, c, 0.0);
    let corners = [
        (side, 0.0),
        (side, side),
        (0.0, side),
        (0.0, 0.0),
        (0.0, -side),
        (-side, -side),
        (-side, 0.0),
    ];
    let mut goals: Vec<Goal> = corners
        .iter()
        .map(|&(dx, dy)| Goal {
            x_mm: c + dx,
            y_mm: c + dy,
            heading_rad: None,
        })
        .collect();
    goals.push(start.into());
    Ok(Scenario {
        config,
        start,
        goals,
        strategy,
    })
}

/// Lateral deviation from the commanded line at every sample.
fn lateral(trace: &Trace) -> impl Iterator<Item = f64> + '_ {
    trace.points.iter().map(|p| p.odometry.y_mm - LINE_Y_MM)
}

pub fn peak_lateral(trace: &Trace) -> f64 {
    lateral(trace).map(f64::abs).fold(0.0, f64::max)
}

/// ε: the lateral offset of the path once the line is driven (the run has no correction move).
fn parallel_distortion(trace: &Trace) -> f64 {
    (trace.odometry.y_mm - LINE_Y_MM).abs()
}

/// Mean heading error (odometry) over the middle half of the line: the steady orientation error.
pub fn steady_heading_mrad(trace: &Trace, length_mm: f64) -> f64 {
    let middle: Vec<f64> = trace
        .points
        .iter()
        .filter(|p| {
            let x = p.odometry.x_mm - LINE_X0_MM;
            x > length_mm / 4.0 && x < 3.0 * length_mm / 4.0
        })
        .map(|p| p.odometry.heading_rad * 1000.0)
        .collect();
    if middle.is_empty() {
        0.0
    } else {
        (middle.iter().sum::<f64>() / middle.len() as f64).abs()
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

/// A metric measured for each mode, in [`ControllerMode::ALL`] order.
type PerMode = [f64; 3];

/// Drives one scenario per controller mode.
struct Runner<'a> {
    tick: &'a dyn Fn(&str),
}

impl Runner<'_> {
    fn each(
        &self,
        what: &str,
        scenario: impl Fn(ControllerMode) -> Result<Scenario, ScenarioError>,
    ) -> Result<Vec<(ControllerMode, Trace)>, ScenarioError> {
        ControllerMode::ALL
            .into_iter()
            .map(|mode| {
                (self.tick)(&format!("{what}, {mode}"));
                Ok((mode, scenario(mode)?.run()?))
            })
            .collect()
    }
}

fn per_mode(traces: &[(ControllerMode, Trace)], f: impl Fn(&Trace) -> f64) -> PerMode {
    let mut v = [f64::NAN; 3];
    for (slot, (_, t)) in v.iter_mut().zip(traces) {
        *slot = f(t);
    }
    v
}

struct Table {
    rows: Vec<Row>,
}

impl Table {
    fn add(
        &mut self,
        experiment: &str,
        metric: &str,
        unit: &'static str,
        paper: &'static str,
        target: Option<Target>,
        v: PerMode,
    ) {
        self.rows.push(Row {
            experiment: experiment.into(),
            metric: metric.into(),
            unit,
            paper,
            target,
            independent: v[0],
            cross_coupled_p: v[1],
            cross_coupled_pi: v[2],
        });
    }
}

/// Number of runs `run` makes, for a progress bar.
pub fn run_count(options: Options) -> u64 {
    let seeds = if options.quick { 1 } else { 5 };
    3 * (7 + 2 * seeds)
}

/// Runs every experiment for every controller mode; `tick` is called before each run.
pub fn run(options: Options, tick: &dyn Fn(&str)) -> Result<Report, ScenarioError> {
    let runner = Runner { tick };
    // The 10 m lines keep their length in quick mode too: two targets are defined on them (ε per
    // 10 m, and the ratio of peak errors after a step half-way, which grows with the distance
    // driven after the step), and each takes a few tens of milliseconds.
    let long = 10_000.0;
    let long_name = format!("{} m line", long / 1000.0);
    let seeds: Vec<u64> = if options.quick {
        vec![1]
    } else {
        (1..=5).collect()
    };
    let mut table = Table { rows: Vec::new() };
    let controller = Strategy::CONTROLLER_ONLY;
    let none = Mechanics::default();

    // 1 and 4: the long line under a constant asymmetric load, the controller on its own.
    let constant = runner.each(&format!("{long_name}, constant load"), |m| {
        line(m, long, Some(LoadKind::Constant), none, controller)
    })?;
    let e = format!("{long_name}, constant load");
    table.add(
        &e,
        "parallel distortion ε (odometry)",
        "mm",
        "≈ 10 per 10 m",
        Some(Target::AtMost(5.0)),
        per_mode(&constant, parallel_distortion),
    );
    table.add(
        &e,
        "peak lateral error (odometry)",
        "mm",
        "",
        None,
        per_mode(&constant, peak_lateral),
    );
    table.add(
        &e,
        "steady orientation error (odometry)",
        "mrad",
        "P ≠ 0, PI 0 (Fig. 6)",
        Some(Target::AtMost(3.3)),
        per_mode(&constant, |t| steady_heading_mrad(t, long)),
    );

    // 1: the long line with a step load half-way.
    let step = runner.each(&format!("{long_name}, step load"), |m| {
        line(
            m,
            long,
            Some(LoadKind::Step {
                after_mm: long / 2.0,
            }),
            none,
            controller,
        )
    })?;
    let e = format!("{long_name}, step load half-way");
    table.add(
        &e,
        "parallel distortion ε (odometry)",
        "mm",
        "≈ 10 per 10 m",
        Some(Target::AtMost(5.0)),
        per_mode(&step, parallel_distortion),
    );
    let peaks = per_mode(&step, peak_lateral);
    table.add(
        &e,
        "peak lateral error (odometry)",
        "mm",
        "Fig. 7",
        None,
        peaks,
    );
    table.add(
        &e,
        "independent's peak lateral ÷ this one's",
        "×",
        "",
        Some(Target::AtLeast(5.0)),
        [1.0, peaks[0] / peaks[1], peaks[0] / peaks[2]],
    );

    // 2: 4 m under a constant load: the controller alone, and the runtime's navigation.
    let goal = Pose::new(LINE_X0_MM + 4000.0, LINE_Y_MM, 0.0);
    let e = "4 m line, constant load";
    let alone = runner.each("4 m line, controller only", |m| {
        line(m, 4000.0, Some(LoadKind::Constant), none, controller)
    })?;
    table.add(
        e,
        "final position error, controller only (odometry)",
        "mm",
        "< 3",
        Some(Target::AtMost(2.0)),
        per_mode(&alone, |t| goal.error_of(&t.odometry).distance_mm),
    );
    table.add(
        e,
        "final heading error, controller only (odometry)",
        "deg",
        "",
        None,
        per_mode(&alone, |t| {
            goal.error_of(&t.odometry).heading_rad.to_degrees().abs()
        }),
    );
    let navigated = runner.each("4 m line, runtime navigation", |m| {
        line(m, 4000.0, Some(LoadKind::Constant), none, Strategy::RUNTIME)
    })?;
    table.add(
        e,
        "final position error, with correction moves (odometry)",
        "mm",
        "",
        Some(Target::AtMost(2.0)),
        per_mode(&navigated, |t| goal.error_of(&t.odometry).distance_mm),
    );
    table.add(
        e,
        "final position error, with correction moves (true)",
        "mm",
        "",
        None,
        per_mode(&navigated, |t| goal.error_of(&t.truth).distance_mm),
    );

    // 3: the figure-eight, each part of the navigation added in turn.
    let start = Pose::new(EIGHT_CENTRE_MM, EIGHT_CENTRE_MM, 0.0);
    let e = "figure-eight (Fig. 8)";
    let variants = [
        (
            "one plan, equal rotation counts",
            Strategy::OnePlan(PlanOptions {
                split_rotations: false,
                ..PlanOptions::default()
            }),
        ),
        (
            "one plan, split rotations",
            Strategy::OnePlan(PlanOptions::default()),
        ),
        (
            "goal by goal from odometry",
            Strategy::GoalByGoal { corrections: 0 },
        ),
    ];
    for (name, strategy) in variants {
        let t = runner.each(&format!("figure-eight, {name}"), |m| {
            figure_eight(m, none, strategy)
        })?;
        table.add(
            e,
            &format!("return error, {name} (odometry)"),
            "mm",
            "",
            None,
            per_mode(&t, |t| start.error_of(&t.odometry).distance_mm),
        );
    }
    let eight = runner.each("figure-eight, runtime navigation", |m| {
        figure_eight(m, none, Strategy::RUNTIME)
    })?;
    let runtime_name = "runtime navigation (+ correction moves)";
    table.add(
        e,
        &format!("return error, {runtime_name} (odometry)"),
        "mm",
        "",
        Some(Target::AtMost(5.0)),
        per_mode(&eight, |t| start.error_of(&t.odometry).distance_mm),
    );
    table.add(
        e,
        "  of which transversal (odometry)",
        "mm",
        "8–10",
        None,
        per_mode(&eight, |t| start.error_of(&t.odometry).transversal_mm.abs()),
    );
    table.add(
        e,
        "  of which longitudinal (odometry)",
        "mm",
        "",
        None,
        per_mode(&eight, |t| {
            start.error_of(&t.odometry).longitudinal_mm.abs()
        }),
    );
    table.add(
        e,
        "return error rotational (odometry)",
        "deg",
        "< 1",
        Some(Target::AtMost(0.3)),
        per_mode(&eight, |t| {
            start.error_of(&t.odometry).heading_rad.to_degrees().abs()
        }),
    );
    table.add(
        e,
        "return error (true)",
        "mm",
        "",
        None,
        per_mode(&eight, |t| start.error_of(&t.truth).distance_mm),
    );

    // 5: the runtime with mechanical errors; slip runs repeated over seeds, medians reported.
    let mut eight_mech_trace = None;
    let mut four_mech: Vec<Vec<(PoseError, PoseError)>> = Vec::new();
    let mut eight_mech: Vec<Vec<(PoseError, PoseError)>> = Vec::new();
    for mode in ControllerMode::ALL {
        let (mut f, mut g) = (Vec::new(), Vec::new());
        for &seed in &seeds {
            let mechanics = Mechanics {
                faulty: true,
                slip_seed: Some(seed),
            };
            tick(&format!("mechanical errors, 4 m, seed {seed}, {mode}"));
            let t = line(
                mode,
                4000.0,
                Some(LoadKind::Constant),
                mechanics,
                Strategy::RUNTIME,
            )?
            .run()?;
            f.push((goal.error_of(&t.odometry), goal.error_of(&t.truth)));
            tick(&format!(
                "mechanical errors, figure-eight, seed {seed}, {mode}"
            ));
            let t = figure_eight(mode, mechanics, Strategy::RUNTIME)?.run()?;
            g.push((start.error_of(&t.odometry), start.error_of(&t.truth)));
            if mode == ControllerMode::CrossCoupledPi && eight_mech_trace.is_none() {
                eight_mech_trace = Some(t);
            }
        }
        four_mech.push(f);
        eight_mech.push(g);
    }
    let med = |runs: &[Vec<(PoseError, PoseError)>],
               f: &dyn Fn(&(PoseError, PoseError)) -> f64|
     -> PerMode {
        let mut v = [f64::NAN; 3];
        for (slot, r) in v.iter_mut().zip(runs) {
            *slot = median(r.iter().map(f).collect());
        }
        v
    };
    let m = "4 m line, E_d 1.002, b +1 %, slip";
    table.add(
        m,
        "final position error (odometry)",
        "mm",
        "",
        None,
        med(&four_mech, &|(o, _)| o.distance_mm),
    );
    table.add(
        m,
        "final position error (true)",
        "mm",
        "",
        None,
        med(&four_mech, &|(_, t)| t.distance_mm),
    );
    table.add(
        m,
        "final heading error (true)",
        "deg",
        "",
        None,
        med(&four_mech, &|(_, t)| t.heading_rad.to_degrees().abs()),
    );
    let m = "figure-eight, E_d 1.002, b +1 %, slip";
    table.add(
        m,
        "return error (odometry)",
        "mm",
        "",
        None,
        med(&eight_mech, &|(o, _)| o.distance_mm),
    );
    table.add(
        m,
        "return error transversal (true)",
        "mm",
        "50–80 (real robot)",
        None,
        med(&eight_mech, &|(_, t)| t.transversal_mm.abs()),
    );
    table.add(
        m,
        "return error (true)",
        "mm",
        "",
        None,
        med(&eight_mech, &|(_, t)| t.distance_mm),
    );
    table.add(
        m,
        "return error rotational (true)",
        "deg",
        "≈ 1 (real robot)",
        None,
        med(&eight_mech, &|(_, t)| t.heading_rad.to_degrees().abs()),
    );

    Ok(Report {
        rows: table.rows,
        traces: Traces {
            line_constant: constant,
            line_step: step,
            figure_eight: eight,
            figure_eight_mechanical: eight_mech_trace,
            line_start: Pose::new(LINE_X0_MM, LINE_Y_MM, 0.0),
            eight_start: start,
        },
        options,
    })
}

/// The table as text, one line per metric, with the paper's figure and the target beside the
/// three controllers.
pub fn render(report: &Report) -> String {
    let w_exp = report
        .rows
        .iter()
        .map(|r| r.experiment.chars().count())
        .max()
        .unwrap_or(10);
    let w_met = report
        .rows
        .iter()
        .map(|r| r.metric.chars().count())
        .max()
        .unwrap_or(10);
    let mut out = format!(
        "{:<w_exp$} {:<w_met$} {:>5} {:>20} {:>7} {:>11} {:>15} {:>16}  {}\n",
        "experiment",
        "metric",
        "unit",
        "paper",
        "target",
        "independent",
        "cross-coupled-p",
        "cross-coupled-pi",
        "PI"
    );
    for r in &report.rows {
        let verdict = match r.pi_meets_target() {
            Some(true) => "meets",
            Some(false) => "MISSES",
            None => "",
        };
        let line = format!(
            "{:<w_exp$} {:<w_met$} {:>5} {:>20} {:>7} {:>11.2} {:>15.2} {:>16.2}  {}",
            r.experiment,
            r.metric,
            r.unit,
            r.paper,
            r.target.map(|t| t.to_string()).unwrap_or_default(),
            r.independent,
            r.cross_coupled_p,
            r.cross_coupled_pi,
            verdict
        );
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}
