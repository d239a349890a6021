//! The drift plot: true position error against the number of fetch missions, one colour per arm,
//! the median over seeds as a line and the 5–95 % band behind it (the style of the accuracy
//! bench's plots: white ground, legend upper left).

use super::{Arm, DriftError, Report};
use plotters::prelude::*;
use std::path::Path;

fn colour(arm: Arm) -> RGBColor {
    match arm {
        Arm::WithFixes => RGBColor(30, 90, 200),
        Arm::WithoutFixes => RGBColor(200, 60, 40),
    }
}

/// Writes the plot of `report` to `path` (SVG).
pub fn write_svg(path: &Path, report: &Report) -> Result<(), DriftError> {
    let fail =
        |e: &dyn std::fmt::Display| DriftError::Io(format!("cannot draw {}: {e}", path.display()));
    let series: Vec<(Arm, Vec<(u32, super::Stats)>)> = Arm::BOTH
        .iter()
        .map(|&arm| (arm, report.series(arm)))
        .collect();
    let y_max = series
        .iter()
        .flat_map(|(_, s)| s.iter().map(|(_, st)| st.p95))
        .fold(10.0, f64::max)
        * 1.1;
    let x_max = f64::from(report.options.missions.max(1));
    let root = SVGBackend::new(path, (900, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "true position error of the believed pose over a day of fetch missions",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(|e| fail(&e))?;
    chart
        .configure_mesh()
        .x_desc("fetch missions")
        .y_desc("true position error (mm)")
        .draw()
        .map_err(|e| fail(&e))?;
    for (arm, points) in &series {
        let c = colour(*arm);
        let band: Vec<(f64, f64)> = points
            .iter()
            .map(|(m, s)| (f64::from(*m), s.p95))
            .chain(points.iter().rev().map(|(m, s)| (f64::from(*m), s.p5)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.2).filled())))
            .map_err(|e| fail(&e))?;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|(m, s)| (f64::from(*m), s.p50)),
                c.stroke_width(2),
            ))
            .map_err(|e| fail(&e))?
            .label(format!("{arm}: median, 5–95 % band"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}
