//! Accuracy figures: the error quiver (errors × 10, as in the paper), maps of the
//! in-plane error magnitude and of the out-of-plane deviation, and a corner plot of the
//! residuals. Axes in millimetres.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::accuracy::AccuracyReport;
use crate::error::Result;
use crate::plot::{drawing_error, mm_chart, render_png, ColourScale, FONT};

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

/// A scalar per grid point as coloured discs with a colour bar labelled `label`: a
/// `signed` quantity on the diverging map centred on zero (±its largest magnitude), else
/// on the sequential map over its range.
pub fn scalar_map(
    path: &Path,
    report: &AccuracyReport,
    title: &str,
    label: &str,
    signed: bool,
    value: impl Fn(usize) -> f64,
) -> Result<()> {
    let values: Vec<f64> = (0..report.points.len()).map(&value).collect();
    let scale = scalar_scale(&values, signed);
    render_png(path, (1000, 700), |root| {
        let (main, bar) = root.split_horizontally(860);
        let mut chart = mirror_chart(&main, report, title)?;
        let squares = report
            .points
            .iter()
            .zip(&values)
            .map(|(p, v)| Circle::new((p.target.x * 1e3, p.target.y * 1e3), 7, scale.colour(*v).filled()));
        chart.draw_series(squares).map_err(drawing_error)?;
        crate::plot::colour_bar(&bar, scale, label, (40, 52))
    })
}

/// The colour scale of [`scalar_map`]'s values.
pub fn scalar_scale(values: &[f64], signed: bool) -> ColourScale {
    let finite = values.iter().copied().filter(|v| v.is_finite());
    if signed {
        let limit = finite.fold(0.0f64, |m, v| m.max(v.abs()));
        return ColourScale::Diverging(if limit > 0.0 { limit } else { 1.0 });
    }
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if lo.is_finite() && hi > lo {
        ColourScale::Sequential(lo, hi)
    } else {
        ColourScale::Sequential(0.0, 1.0)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_deviations_take_the_diverging_map_centred_on_zero() {
        // A one-sided set (the "−0.0" tick came from a viridis bar over it).
        let z = [-0.02, -0.3, -0.11, 0.05];
        assert_eq!(scalar_scale(&z, true), ColourScale::Diverging(0.3));
        assert_eq!(scalar_scale(&z, true).colour(0.0), RGBColor(255, 255, 255));
        assert_eq!(scalar_scale(&[0.0, 0.0], true), ColourScale::Diverging(1.0));
        assert_eq!(scalar_scale(&[1.0, f64::NAN, 3.0], false), ColourScale::Sequential(1.0, 3.0));
    }
}
