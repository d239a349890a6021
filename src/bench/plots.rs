//! SVG plots of the accuracy bench in the style of the paper's figures, drawn with plotters. The
//! Monte Carlo runs are shown as a spread: the lines' lateral deviation as the p5–p95 band over
//! the runs with its median, one panel per controller so that each has its own scale (the PI
//! controller's millimetres would be flat on the independent loops' scale); the figure-eight's
//! true paths of every run.

use super::accuracy::Traces;
use super::stats::percentile;
use super::{Trace, TracePoint};
use bedside_runtime::controller::ControllerMode;
use bedside_runtime::pose::Pose;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Why a plot was not written.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    pub path: PathBuf,
    pub message: String,
}

fn colour(mode: ControllerMode) -> RGBColor {
    match mode {
        ControllerMode::Independent => RGBColor(200, 60, 40),
        ControllerMode::CrossCoupledP => RGBColor(230, 160, 20),
        ControllerMode::CrossCoupledPi => RGBColor(30, 90, 200),
    }
}

/// One line of a plot.
pub struct Series {
    pub label: Option<String>,
    pub colour: RGBColor,
    pub width: u32,
    pub points: Vec<(f64, f64)>,
}

/// The spread of the runs at one abscissa.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    pub x: f64,
    pub p5: f64,
    pub median: f64,
    pub p95: f64,
}

/// The p5, median and p95 over runs of `y(x)`, in `bins` equal bins of x over `x_range`: each
/// run contributes the mean of its samples in a bin, so a run sampled more densely (a slower
/// robot) does not weigh more. Bins no run has samples in are left out.
pub fn band(runs: &[Vec<(f64, f64)>], x_range: Range<f64>, bins: usize) -> Vec<BandPoint> {
    let width = (x_range.end - x_range.start) / bins.max(1) as f64;
    if width.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let mut per_bin: Vec<Vec<f64>> = vec![Vec::new(); bins];
    for run in runs {
        let mut sums = vec![(0.0, 0usize); bins];
        for &(x, y) in run {
            let b = ((x - x_range.start) / width).floor();
            if b >= 0.0 && (b as usize) < bins && y.is_finite() {
                let s = &mut sums[b as usize];
                *s = (s.0 + y, s.1 + 1);
            }
        }
        for (b, (sum, n)) in sums.into_iter().enumerate() {
            if n > 0 {
                per_bin[b].push(sum / n as f64);
            }
        }
    }
    per_bin
        .iter()
        .enumerate()
        .filter_map(|(b, ys)| {
            Some(BandPoint {
                x: x_range.start + (b as f64 + 0.5) * width,
                p5: percentile(ys, 5.0).ok()?,
                median: percentile(ys, 50.0).ok()?,
                p95: percentile(ys, 95.0).ok()?,
            })
        })
        .collect()
}

/// What a panel shows.
struct Chart<'a> {
    title: &'a str,
    x_desc: &'a str,
    y_desc: &'a str,
    x: Range<f64>,
    y: Range<f64>,
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn draw_on(
    area: &Area<'_>,
    chart: &Chart<'_>,
    bands: &[(RGBColor, &[BandPoint])],
    series: &[Series],
) -> Result<(), String> {
    let s = |e: &dyn std::fmt::Display| e.to_string();
    let mut plot = ChartBuilder::on(area)
        .caption(chart.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(chart.x.clone(), chart.y.clone())
        .map_err(|e| s(&e))?;
    plot.configure_mesh()
        .x_desc(chart.x_desc)
        .y_desc(chart.y_desc)
        .draw()
        .map_err(|e| s(&e))?;
    for (c, band) in bands {
        let outline: Vec<(f64, f64)> = band
            .iter()
            .map(|b| (b.x, b.p95))
            .chain(band.iter().rev().map(|b| (b.x, b.p5)))
            .collect();
        plot.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.25).filled())))
            .map_err(|e| s(&e))?
            .label("p5–p95 over runs")
            .legend({
                let c = *c;
                move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], c.mix(0.25).filled())
            });
        plot.draw_series(LineSeries::new(
            band.iter().map(|b| (b.x, b.median)),
            c.stroke_width(2),
        ))
        .map_err(|e| s(&e))?
        .label("median")
        .legend({
            let c = *c;
            move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
        });
    }
    for line in series {
        let style = line.colour.stroke_width(line.width);
        let drawn = plot
            .draw_series(LineSeries::new(line.points.iter().copied(), style))
            .map_err(|e| s(&e))?;
        if let Some(label) = &line.label {
            drawn
                .label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    plot.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| s(&e))
}

fn write_svg(
    path: &Path,
    size: (u32, u32),
    paint: impl FnOnce(&Area<'_>) -> Result<(), String>,
) -> Result<(), PlotError> {
    let fail = |message: String| PlotError {
        path: path.to_path_buf(),
        message,
    };
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    paint(&root).map_err(fail)?;
    root.present().map_err(|e| fail(e.to_string()))
}

/// The paper's Fig. 7 over the runs: lateral deviation (odometry) against distance, the p5–p95
/// band and the median, one panel per controller, each on its own exaggerated Y scale.
pub fn lateral_band(
    path: &Path,
    title: &str,
    traces: &[(ControllerMode, Vec<Trace>)],
    start: Pose,
) -> Result<(), PlotError> {
    let lateral = |p: &TracePoint| {
        (
            (p.odometry.x_mm - start.x_mm) / 1000.0,
            p.odometry.y_mm - start.y_mm,
        )
    };
    let per_mode: Vec<(ControllerMode, usize, Vec<BandPoint>)> = traces
        .iter()
        .map(|(mode, runs)| {
            let runs: Vec<Vec<(f64, f64)>> = runs
                .iter()
                .map(|t| t.points.iter().map(lateral).collect())
                .collect();
            let x_max = runs.iter().flatten().map(|p| p.0).fold(1.0, f64::max);
            (*mode, runs.len(), band(&runs, 0.0..x_max, 200))
        })
        .collect();
    let x_max = per_mode
        .iter()
        .flat_map(|(_, _, b)| b.iter().map(|p| p.x))
        .fold(1.0, f64::max);
    let panels = per_mode.len().max(1);
    write_svg(path, (900, 260 * panels as u32), |root| {
        let areas = root.split_evenly((panels, 1));
        for ((mode, runs, band), area) in per_mode.iter().zip(&areas) {
            let y_abs = band
                .iter()
                .map(|b| b.p5.abs().max(b.p95.abs()))
                .fold(0.5, f64::max)
                * 1.15;
            let caption = format!("{title}: {mode}, {runs} runs");
            let chart = Chart {
                title: &caption,
                x_desc: "distance travelled (m)",
                y_desc: "lateral deviation (mm)",
                x: 0.0..x_max,
                y: -y_abs..y_abs,
            };
            draw_on(area, &chart, &[(colour(*mode), band)], &[])?;
        }
        Ok(())
    })
}

fn metres(p: Pose) -> (f64, f64) {
    (p.x_mm / 1000.0, p.y_mm / 1000.0)
}

/// A square view around every point of `series`, half a metre of margin.
fn room_chart<'a>(title: &'a str, series: &[Series]) -> Chart<'a> {
    let points = || series.iter().flat_map(|s| s.points.iter());
    let lo = points().map(|p| p.0.min(p.1)).fold(f64::INFINITY, f64::min);
    let hi = points()
        .map(|p| p.0.max(p.1))
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo - 0.5, hi + 0.5)
    } else {
        (0.0, 1.0)
    };
    Chart {
        title,
        x_desc: "x (m)",
        y_desc: "y (m)",
        x: lo..hi,
        y: lo..hi,
    }
}

/// The paper's Fig. 8: the figure-eight as odometry calculated it, the first run of each
/// controller.
pub fn figure_eight(path: &Path, traces: &[(ControllerMode, Vec<Trace>)]) -> Result<(), PlotError> {
    let series: Vec<Series> = traces
        .iter()
        .filter_map(|(mode, runs)| {
            Some(Series {
                label: Some(mode.to_string()),
                colour: colour(*mode),
                width: 2,
                points: runs
                    .first()?
                    .points
                    .iter()
                    .map(|p| metres(p.odometry))
                    .collect(),
            })
        })
        .collect();
    let chart = room_chart("figure-eight, odometry-calculated path (run 0)", &series);
    write_svg(path, (640, 640), |root| draw_on(root, &chart, &[], &series))
}

/// True paths drawn at most: enough to show the spread, few enough for a small SVG.
const MAX_TRUE_PATHS: usize = 20;

/// The cross-coupled PI controller's figure-eight: where odometry believed the robot went in
/// run 0, and where it really went in the first [`MAX_TRUE_PATHS`] runs (the spread of the true
/// return).
pub fn figure_eight_truth(path: &Path, runs: &[Trace]) -> Result<(), PlotError> {
    let truth = RGBColor(200, 60, 40);
    let shown = runs.len().min(MAX_TRUE_PATHS);
    let mut series: Vec<Series> = runs[..shown]
        .iter()
        .enumerate()
        .map(|(i, t)| Series {
            label: (i == 0).then(|| format!("true path, runs 0–{} of {}", shown - 1, runs.len())),
            colour: truth,
            width: 1,
            points: t.points.iter().map(|p| metres(p.truth)).collect(),
        })
        .collect();
    if let Some(first) = runs.first() {
        series.push(Series {
            label: Some("odometry, run 0".into()),
            colour: colour(ControllerMode::CrossCoupledPi),
            width: 2,
            points: first.points.iter().map(|p| metres(p.odometry)).collect(),
        });
    }
    let chart = room_chart(
        "figure-eight, cross-coupled-pi: odometry and truth",
        &series,
    );
    write_svg(path, (640, 640), |root| draw_on(root, &chart, &[], &series))
}

/// Writes every plot into `dir`; returns their paths.
pub fn write_all(dir: &Path, traces: &Traces) -> Result<Vec<PathBuf>, PlotError> {
    let step = dir.join("fig7-step-load.svg");
    lateral_band(
        &step,
        "step load half-way",
        &traces.line_step,
        traces.line_start,
    )?;
    let constant = dir.join("fig7-constant-load.svg");
    lateral_band(
        &constant,
        "constant load",
        &traces.line_constant,
        traces.line_start,
    )?;
    let eight = dir.join("fig8-figure-eight.svg");
    figure_eight(&eight, &traces.figure_eight)?;
    let mut written = vec![step, constant, eight];
    if let Some((_, runs)) = traces
        .figure_eight
        .iter()
        .find(|(m, _)| *m == ControllerMode::CrossCoupledPi)
    {
        let truth = dir.join("fig8-truth.svg");
        figure_eight_truth(&truth, runs)?;
        written.push(truth);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_spans_the_runs_in_each_bin() {
        // Three runs, offset by 0, 1 and 2 everywhere: the median is the middle run.
        let runs: Vec<Vec<(f64, f64)>> = (0..3)
            .map(|k| (0..100).map(|i| (i as f64 / 10.0, k as f64)).collect())
            .collect();
        let b = band(&runs, 0.0..10.0, 10);
        assert_eq!(b.len(), 10);
        for p in &b {
            assert_eq!(p.median, 1.0);
            assert!(
                (p.p5 - 0.1).abs() < 1e-12 && (p.p95 - 1.9).abs() < 1e-12,
                "{p:?}"
            );
        }
        assert!((b[0].x - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_densely_sampled_run_counts_once_per_bin() {
        let sparse = vec![(0.5, 0.0)];
        let dense: Vec<(f64, f64)> = (0..50).map(|i| (i as f64 / 100.0, 10.0)).collect();
        let b = band(&[sparse, dense], 0.0..1.0, 1);
        assert_eq!(b[0].median, 5.0);
    }

    #[test]
    fn empty_bins_and_bad_ranges_give_no_points() {
        let runs = vec![vec![(0.1, 1.0)]];
        assert_eq!(band(&runs, 0.0..1.0, 2).len(), 1);
        assert!(band(&runs, 1.0..1.0, 2).is_empty());
        assert!(band(&runs, 0.0..f64::NAN, 2).is_empty());
        assert!(band(&[], 0.0..1.0, 4).is_empty());
    }

    #[test]
    fn write_all_draws_every_plot() {
        let dir = tempfile::tempdir().unwrap();
        let point = |x: f64, y: f64| TracePoint {
            path_mm: x,
            odometry: Pose::new(x, y, 0.0),
            truth: Pose::new(x, y + 1.0, 0.0),
        };
        let trace = |k: f64| Trace {
            points: (0..20).map(|i| point(i as f64 * 100.0, k)).collect(),
            odometry: Pose::new(2000.0, k, 0.0),
            truth: Pose::new(2000.0, k, 0.0),
            corrections: 0,
        };
        let runs = || {
            ControllerMode::ALL
                .into_iter()
                .map(|m| (m, vec![trace(0.0), trace(2.0)]))
                .collect::<Vec<_>>()
        };
        let traces = Traces {
            line_constant: runs(),
            line_step: runs(),
            figure_eight: runs(),
            line_start: Pose::new(0.0, 0.0, 0.0),
            eight_start: Pose::new(0.0, 0.0, 0.0),
        };
        let written = write_all(dir.path(), &traces).unwrap();
        assert_eq!(written.len(), 4);
        for path in written {
            let svg = std::fs::read_to_string(&path).unwrap();
            assert!(
                svg.starts_with("<svg") && svg.contains("polyline"),
                "{path:?}"
            );
        }
    }
}
