//! Accuracy figures: the error quiver (errors × 10, as in the paper), maps of the
//! in-plane error magnitude and of the out-of-plane deviation, and a corner plot of the
//! residuals. Axes in millimetres.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::accuracy::AccuracyReport;
use crate::error::Result;
use crate::plot::{drawing_error, mm_chart, render_png, FONT};

/// Arrow exaggeration of the quiver plot.
pub const QUIVER_SCALE: f64 = 10.0;

fn extent(report: &AccuracyReport) -> ((f64, f64), (f64, f64)) {
    let xs = report.points.iter().map(|p| p.target.x * 1e3);
    let ys = report.points.iter().map(|p| p.target.y * 1e3);
    let range = |v: Vec<f64>| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(10.0);
        (lo - pad, hi + pad)
    };
    (range(xs.collect()), range(ys.collect()))
}

/// A titled chart over the grid's extent in millimetres, axes drawn.
fn mirror_chart<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, plotters::coord::Shift>,
    report: &AccuracyReport,
    title: &str,
) -> std::result::Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let ((x0, x1), (y0, y1)) = extent(report);
    mm_chart(area, title, x0..x1, y0..y1)
}

/// Arrows from each target to target + 10 × error.
pub fn quiver(path: &Path, report: &AccuracyReport, title: &str) -> Result<()> {
    render_png(path, (900, 700), |root| {
        let mut chart = mirror_chart(root, report, &format!("{title}: in-plane errors x{QUIVER_SCALE:.0}"))?;
        for p in &report.points {
            let (tx, ty) = (p.target.x * 1e3, p.target.y * 1e3);
            let (hx, hy) = (tx + p.error.x * 1e3 * QUIVER_SCALE, ty + p.error.y * 1e3 * QUIVER_SCALE);
            chart.draw_series(LineSeries::new([(tx, ty), (hx, hy)], BLUE.stroke_width(2))).map_err(drawing_error)?;
            chart.draw_series([Circle::new((hx, hy), 2, BLUE.filled())]).map_err(drawing_error)?;
            chart.draw_series([Circle::new((tx, ty), 2, BLACK.filled())]).map_err(drawing_error)?;
        }
        Ok(())
    })
}

/// A scalar per grid point as coloured squares with a colour bar.
pub fn scalar_map(
    path: &Path,
    report: &AccuracyReport,
    title: &str,
    label: &str,
    value: impl Fn(usize) -> f64,
) -> Result<()> {
    let values: Vec<f64> = (0..report.points.len()).map(&value).collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max).max(lo + 1e-12);
    render_png(path, (1000, 700), |root| {
        let (main, bar) = root.split_horizontally(860);
        let mut chart = mirror_chart(&main, report, title)?;
        let squares = report.points.iter().zip(&values).map(|(p, v)| {
            let color = crate::plot::colour(*v, lo, hi);
            Circle::new((p.target.x * 1e3, p.target.y * 1e3), 7, color.filled())
        });
        chart.draw_series(squares).map_err(drawing_error)?;
        let mut scale = ChartBuilder::on(&bar)
            .margin_top(40)
            .margin_bottom(52)
            .margin_right(10)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..1.0, crate::plot::axis_range(lo..hi))
            .map_err(drawing_error)?;
        scale
            .configure_mesh()
            .disable_x_axis()
            .disable_mesh()
            .y_desc(label)
            .label_style((FONT, 12))
            .draw()
            .map_err(drawing_error)?;
        let steps = 100;
        let cells = (0..steps).map(|k| {
            let (a, b) = (lo + (hi - lo) * k as f64 / steps as f64, lo + (hi - lo) * (k + 1) as f64 / steps as f64);
            Rectangle::new([(0.0, a), (1.0, b)], crate::plot::colour(a, lo, hi).filled())
        });
        scale.draw_series(cells).map_err(drawing_error)?;
        Ok(())
    })
}

/// Corner plot of the residuals (dx, dy, z deviation, mm): histograms on the diagonal,
/// pairwise scatter below it.
pub fn corner(path: &Path, report: &AccuracyReport, title: &str) -> Result<()> {
    let series: [(&str, Vec<f64>); 3] = [
        ("dx (mm)", report.points.iter().map(|p| p.error.x * 1e3).collect()),
        ("dy (mm)", report.points.iter().map(|p| p.error.y * 1e3).collect()),
        ("dz (mm)", report.points.iter().map(|p| p.z_dev * 1e3).collect()),
    ];
    let range = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.1).max(1e-3);
        (lo - pad, hi + pad)
    };
    render_png(path, (900, 900), |root| {
        let root = root.titled(&format!("{title}: residuals"), (FONT, 20)).map_err(drawing_error)?;
        let panels = root.split_evenly((3, 3));
        for (index, panel) in panels.iter().enumerate() {
            let (row, col) = (index / 3, index % 3);
            if col > row {
                continue;
            }
            let (xl, xv) = (&series[col].0, &series[col].1);
            let (xlo, xhi) = range(xv);
            if row == col {
                let bins = 15;
                let width = (xhi - xlo) / bins as f64;
                let mut counts = vec![0usize; bins];
                for v in xv {
                    counts[(((v - xlo) / width) as usize).min(bins - 1)] += 1;
                }
                let top = *counts.iter().max().unwrap_or(&1) as f64 * 1.1;
                let mut chart = ChartBuilder::on(panel)
                    .margin(8)
                    .x_label_area_size(30)
                    .y_label_area_size(35)
                    .build_cartesian_2d(crate::plot::axis_range(xlo..xhi), crate::plot::axis_range(0.0..top))
                    .map_err(drawing_error)?;
                chart.configure_mesh().x_desc(*xl).label_style((FONT, 11)).draw().map_err(drawing_error)?;
                let bars = counts.iter().enumerate().map(|(k, c)| {
                    let a = xlo + k as f64 * width;
                    Rectangle::new([(a, 0.0), (a + width, *c as f64)], BLUE.mix(0.6).filled())
                });
                chart.draw_series(bars).map_err(drawing_error)?;
            } else {
                let (yl, yv) = (&series[row].0, &series[row].1);
                let (ylo, yhi) = range(yv);
                let mut chart = ChartBuilder::on(panel)
                    .margin(8)
                    .x_label_area_size(30)
                    .y_label_area_size(35)
                    .build_cartesian_2d(crate::plot::axis_range(xlo..xhi), crate::plot::axis_range(ylo..yhi))
                    .map_err(drawing_error)?;
                chart.configure_mesh().x_desc(*xl).y_desc(*yl).label_style((FONT, 11)).draw().map_err(drawing_error)?;
                let dots = xv.iter().zip(yv).map(|(x, y)| Circle::new((*x, *y), 2, BLACK.filled()));
                chart.draw_series(dots).map_err(drawing_error)?;
            }
        }
        Ok(())
    })
}
