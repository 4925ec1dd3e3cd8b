//! Figures for an alignment review beyond the maps themselves: the focal-plane quiver of
//! measured − predicted centres with the FWHM ratio per beam (one figure per mirror), and
//! per beam the residual (data − fitted model) map with cuts through the fitted centre
//! along both axes.

use std::path::Path;

use plotters::prelude::*;

use crate::assess::BandSeries;
use crate::beam::fit::FitStatus;
use crate::beam::results::FeedResult;
use crate::error::Result;
use crate::plot::{draw_png, drawing_error, mm_chart, render_png, FONT};
use crate::reduce::products::MapImage;

/// A value with its ±1σ bar (the bar left out when σ is not finite), as the review's
/// per-beam panels draw them.
pub(crate) fn point_with_bar<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    (x, value, sigma): (f64, f64, f64),
    colour: RGBAColor,
    (bar_width, radius): (u32, i32),
) -> std::result::Result<(), String> {
    if sigma.is_finite() {
        chart
            .draw_series(LineSeries::new([(x, value - sigma), (x, value + sigma)], colour.stroke_width(bar_width)))
            .map_err(drawing_error)?;
    }
    chart.draw_series(std::iter::once(Circle::new((x, value), radius, colour.filled()))).map_err(drawing_error)?;
    Ok(())
}

/// How a per-feed panel frames its values: its captions, the reference value drawn as a
/// line, the y range always shown, and the margin beyond the values (a fraction of their
/// span, at least a floor).
pub(crate) struct FeedPanel<'a> {
    pub caption: &'a str,
    pub y_desc: &'a str,
    pub reference: f64,
    pub shown: (f64, f64),
    pub margin: (f64, f64),
}

/// One value per beam against its feed with its ±1σ bar, polarisations side by side, over
/// a horizontal reference line: the per-feed panels of the review figures. `points` are
/// (feed, pol, value, σ); `colour` picks each point's colour from its feed and pol.
pub(crate) fn feed_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &FeedPanel<'_>,
    points: &[(u32, u32, f64, f64)],
    colour: impl Fn(u32, u32) -> RGBAColor,
) -> std::result::Result<(), String> {
    let (lo, hi) = points.iter().fold(panel.shown, |(a, b), &(_, _, v, e)| {
        let e = if e.is_finite() { e } else { 0.0 };
        (a.min(v - e), b.max(v + e))
    });
    let margin = ((hi - lo) * panel.margin.0).max(panel.margin.1);
    let last_feed = f64::from(points.iter().map(|p| p.0).max().unwrap_or(0));
    let mut chart = ChartBuilder::on(area)
        .caption(panel.caption, (FONT, 16))
        .margin(10)
        .x_label_area_size(38)
        .y_label_area_size(52)
        .build_cartesian_2d(
            crate::plot::axis_range(-0.5..last_feed + 0.5),
            crate::plot::axis_range((lo - margin)..(hi + margin)),
        )
        .map_err(drawing_error)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels((last_feed as usize + 1).min(40))
        .x_label_formatter(&|v| if (v - v.round()).abs() < 1e-6 { format!("{v:.0}") } else { String::new() })
        .x_desc("feed")
        .y_desc(panel.y_desc)
        .label_style((FONT, 11))
        .draw()
        .map_err(drawing_error)?;
    let line = [(-0.5, panel.reference), (last_feed + 0.5, panel.reference)];
    chart.draw_series(LineSeries::new(line, BLACK.stroke_width(1))).map_err(drawing_error)?;
    for &(feed, pol, v, e) in points {
        // Polarisations side by side at their feed.
        let x = f64::from(feed)
            + match pol {
                0 => -0.15,
                1 => 0.15,
                _ => 0.0,
            };
        point_with_bar(&mut chart, (x, v, e), colour(feed, pol), (2, 4))?;
    }
    Ok(())
}

/// The figure an alignment review starts from, for converged beams with a prediction:
/// left, the focal-plane quiver — an arrow per beam from its predicted centre along
/// measured − predicted, magnified so the largest is a fifth of the field (the scale is
/// in the title); right, each beam's FWHM ratio (measured ÷ predicted, the geometric mean
/// of both axes) with its 1σ bar. Returns false (writing nothing) when no beam qualifies.
pub fn plot_alignment(path: &Path, results: &[FeedResult], mirror: &str) -> Result<bool> {
    let beams: Vec<(&FeedResult, crate::beam::results::Comparison, crate::beam::GaussianBeam)> = results
        .iter()
        .filter(|r| r.fit.status == FitStatus::Converged)
        .filter_map(|r| Some((r, r.comparison()?, r.predicted?)))
        .collect();
    if beams.is_empty() {
        return Ok(false);
    }
    let centres: Vec<(f64, f64)> = beams.iter().map(|(_, _, p)| (p.center.x * 1e3, p.center.y * 1e3)).collect();
    let (mut x0, mut x1, mut y0, mut y1) = centres
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, c, d), &(x, y)| {
            (a.min(x), b.max(x), c.min(y), d.max(y))
        });
    let field = (x1 - x0).max(y1 - y0).max(50.0);
    let pad = field * 0.25;
    (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let largest = beams.iter().map(|(_, c, _)| c.offset.norm() * 1e3).fold(0.0, f64::max);
    // Arrows magnified so the largest spans a fifth of the field; never shrunk.
    let gain = if largest > 0.0 { (field / 5.0 / largest).max(1.0) } else { 1.0 };
    render_png(path, (1200, 560), |root| {
        let (left, right) = root.split_horizontally(620);
        let title = format!("{mirror}: measured − predicted centres ×{gain:.0} (largest {largest:.1} mm), by feed");
        let mut chart = mm_chart(&left, &title, x0..x1, y0..y1)?;
        let pol_colour = |pol: u32| match pol {
            0 => RGBColor(214, 39, 40),
            1 => RGBColor(31, 119, 180),
            _ => RGBColor(44, 160, 44),
        };
        let mut labelled = Vec::new();
        for ((r, c, _), &(x, y)) in beams.iter().zip(&centres) {
            let colour = pol_colour(r.pol);
            let tip = (x + c.offset.x * 1e3 * gain, y + c.offset.y * 1e3 * gain);
            chart.draw_series(LineSeries::new([(x, y), tip], colour.stroke_width(2))).map_err(drawing_error)?;
            chart.draw_series(std::iter::once(Circle::new(tip, 3, colour.filled()))).map_err(drawing_error)?;
            chart.draw_series(std::iter::once(Circle::new((x, y), 2, BLACK.filled()))).map_err(drawing_error)?;
            // One label per feed, above its predicted centre, clear of the arrows below.
            if !labelled.contains(&r.feed) {
                labelled.push(r.feed);
                let label =
                    Text::new(format!("{}", r.feed), (x - field * 0.01, y + field * 0.05), (FONT, 11).into_font());
                chart.draw_series(std::iter::once(label)).map_err(drawing_error)?;
            }
        }
        let ratios: Vec<(u32, u32, f64, f64)> = beams
            .iter()
            .map(|(r, c, _)| {
                // The ratio's relative error is the size's (the prediction is taken as exact).
                let (size, sigma) = r.fit.size_with_error();
                (r.feed, r.pol, c.size_ratio(), c.size_ratio() * sigma / size)
            })
            .collect();
        let panel = FeedPanel {
            caption: "FWHM ratio (measured ÷ predicted), ±1σ; red pol 0, blue pol 1",
            y_desc: "FWHM ratio",
            reference: 1.0,
            shown: (1.0, 1.0),
            margin: (0.15, 0.02),
        };
        feed_panel(&right, &panel, &ratios, |_, pol| pol_colour(pol).to_rgba())
    })?;
    Ok(true)
}

/// Residual map and cuts of one converged beam: left, data − model (blue below, red
/// above, white zero, symmetric about zero); middle and right, the data with their 1σ
/// bars and the model along the row and the column nearest the fitted centre: the PNG for
/// `path` (named in errors; written by the caller), or none when the fit did not converge.
pub fn residuals_png(path: &Path, map: &MapImage, result: &FeedResult, mirror: &str) -> Result<Option<Vec<u8>>> {
    let fit = &result.fit;
    if fit.status != FitStatus::Converged || map.rows == 0 || map.cols == 0 {
        return Ok(None);
    }
    let at = |row: usize, col: usize| {
        crate::geometry::Point::new(map.x0 + col as f64 * map.dx, map.y0 + row as f64 * map.dy)
    };
    let model = |row: usize, col: usize| fit.peak * fit.beam.response(at(row, col)) + fit.offset;
    let residual: Vec<f64> =
        (0..map.rows * map.cols).map(|k| map.values[k] - model(k / map.cols, k % map.cols)).collect();
    let extreme = residual.iter().filter(|v| v.is_finite()).fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12);
    let nearest = |value: f64, origin: f64, pitch: f64, n: usize| {
        if pitch == 0.0 {
            0
        } else {
            (((value - origin) / pitch).round().max(0.0) as usize).min(n - 1)
        }
    };
    let (row, col) =
        (nearest(fit.beam.center.y, map.y0, map.dy, map.rows), nearest(fit.beam.center.x, map.x0, map.dx, map.cols));
    draw_png(path, (1500, 520), |root| {
        let (left, rest) = root.split_horizontally(560);
        let (middle, right) = rest.split_horizontally(470);
        let ((x0, x1), (y0, y1)) = map.extent_mm();
        let title =
            format!("{mirror} feed {} pol {}: data − model (colour range ±{extreme:.1} adu)", map.feed, map.pol);
        let mut chart = mm_chart(&left, &title, x0..x1, y0..y1)?;
        let (hx, hy) = (map.dx.abs() * 500.0, map.dy.abs() * 500.0);
        let cells = (0..map.rows * map.cols).filter(|&k| residual[k].is_finite()).map(|k| {
            let p = at(k / map.cols, k % map.cols);
            let (x, y) = (p.x * 1e3, p.y * 1e3);
            Rectangle::new([(x - hx, y - hy), (x + hx, y + hy)], diverging(residual[k] / extreme).filled())
        });
        chart.draw_series(cells).map_err(drawing_error)?;
        let cuts = [
            ("x (mm) along the row nearest the centre", (0..map.cols).map(|c| (row, c)).collect::<Vec<_>>(), true),
            ("y (mm) along the column nearest the centre", (0..map.rows).map(|r| (r, col)).collect::<Vec<_>>(), false),
        ];
        for (area, (label, cells, along_x)) in [&middle, &right].into_iter().zip(cuts) {
            let coordinate = |&(r, c): &(usize, usize)| if along_x { at(r, c).x * 1e3 } else { at(r, c).y * 1e3 };
            let (lo_c, hi_c) =
                cells.iter().map(coordinate).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
            let values: Vec<(f64, f64, f64)> = cells
                .iter()
                .map(|&(r, c)| (coordinate(&(r, c)), map.values[r * map.cols + c], map.sigmas[r * map.cols + c]))
                .filter(|v| v.1.is_finite())
                .collect();
            let (lo_v, hi_v) = values.iter().fold((fit.offset, fit.offset + fit.peak), |(a, b), v| {
                let e = if v.2.is_finite() { v.2 } else { 0.0 };
                (a.min(v.1 - e), b.max(v.1 + e))
            });
            let pad = ((hi_v - lo_v) * 0.08).max(1e-9);
            let span = (hi_c - lo_c).max(1e-6);
            let mut cut = ChartBuilder::on(area)
                .caption("cut through the fitted centre: data ±1σ, model", (FONT, 14))
                .margin(10)
                .x_label_area_size(38)
                .y_label_area_size(60)
                .build_cartesian_2d(
                    crate::plot::axis_range((lo_c - span * 0.05)..(hi_c + span * 0.05)),
                    crate::plot::axis_range((lo_v - pad)..(hi_v + pad)),
                )
                .map_err(drawing_error)?;
            cut.configure_mesh()
                .disable_mesh()
                .x_desc(label)
                .y_desc("adu")
                .label_style((FONT, 11))
                .draw()
                .map_err(drawing_error)?;
            let curve = (0..=200).map(|k| {
                let t = lo_c + (hi_c - lo_c) * f64::from(k) / 200.0;
                let p = if along_x {
                    crate::geometry::Point::new(t / 1e3, map.y0 + row as f64 * map.dy)
                } else {
                    crate::geometry::Point::new(map.x0 + col as f64 * map.dx, t / 1e3)
                };
                (t, fit.peak * fit.beam.response(p) + fit.offset)
            });
            cut.draw_series(LineSeries::new(curve, RED.stroke_width(2))).map_err(drawing_error)?;
            for &(c, v, e) in &values {
                if e.is_finite() {
                    cut.draw_series(LineSeries::new([(c, v - e), (c, v + e)], BLACK.stroke_width(1)))
                        .map_err(drawing_error)?;
                }
                cut.draw_series(std::iter::once(Circle::new((c, v), 3, BLACK.filled()))).map_err(drawing_error)?;
            }
        }
        Ok(())
    })
    .map(Some)
}

/// Blue (−1) through white (0) to red (+1).
fn diverging(t: f64) -> RGBColor {
    let t = t.clamp(-1.0, 1.0);
    let fade = |full: f64| (255.0 - (255.0 - full) * t.abs()).round() as u8;
    if t < 0.0 {
        RGBColor(fade(33.0), fade(102.0), fade(172.0))
    } else {
        RGBColor(fade(178.0), fade(24.0), fade(43.0))
    }
}

/// Beam size across the band: left, every beam's band sizes (±1σ, coloured by feed)
/// divided by the diffraction law A/ν fitted through them at the bands' mean frequency ν̄,
/// against frequency, with that law (ν̄/ν) — a beam limited by diffraction follows the
/// curve; right, each beam's fitted exponent α of FWHM ∝ ν^α with its 1σ, and α = −1.
/// Returns false (writing nothing) without band fits.
pub fn plot_band_sizes(path: &Path, series: &[BandSeries], mirror: &str) -> Result<bool> {
    let frequencies: Vec<f64> = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
    if frequencies.is_empty() {
        return Ok(false);
    }
    let (f0, f1) = frequencies.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &f| (a.min(f), b.max(f)));
    let mean_frequency = frequencies.iter().sum::<f64>() / frequencies.len() as f64;
    let pad = ((f1 - f0) * 0.08).max(5.0);
    let (f0, f1) = (f0 - pad, f1 + pad);
    let expected = |f: f64| mean_frequency / f;
    // Each beam's sizes in units of its own law at ν̄: (feed, pol, frequency, value, σ).
    let normalised: Vec<(u32, u32, f64, f64, f64)> = series
        .iter()
        .filter_map(|s| Some((s, s.lambda_law()?)))
        .flat_map(|(s, law)| {
            let unit = law / mean_frequency;
            s.points.iter().map(move |&(f, v, e)| (s.coadd.feed, s.coadd.pol, f, v / unit, e / unit))
        })
        .collect();
    let (mut lo, mut hi) = (expected(f1), expected(f0));
    for &(_, _, _, v, e) in &normalised {
        let e = if e.is_finite() { e } else { 0.0 };
        (lo, hi) = (lo.min(v - e), hi.max(v + e));
    }
    let margin = (hi - lo) * 0.08;
    let colour = |feed: u32| Palette99::pick(feed as usize).to_rgba();
    render_png(path, (1200, 560), |root| {
        let (left, right) = root.split_horizontally(700);
        let caption = format!("{mirror}: band sizes ÷ their λ law at {mean_frequency:.0} GHz, ±1σ; black: ∝ λ");
        let mut chart = ChartBuilder::on(&left)
            .caption(caption, (FONT, 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(crate::plot::axis_range(f0..f1), crate::plot::axis_range((lo - margin)..(hi + margin)))
            .map_err(drawing_error)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .x_desc("band centre frequency (GHz)")
            .y_desc("√(FWHM_maj·FWHM_min), relative")
            .label_style((FONT, 12))
            .draw()
            .map_err(drawing_error)?;
        let curve: Vec<(f64, f64)> =
            (0..=100).map(|k| f0 + (f1 - f0) * f64::from(k) / 100.0).map(|f| (f, expected(f))).collect();
        chart.draw_series(LineSeries::new(curve, BLACK.stroke_width(2))).map_err(drawing_error)?;
        for &(feed, pol, f, v, e) in &normalised {
            // Polarisations a little apart so their bars do not hide each other.
            let x = f + f64::from(pol.min(2)) * 0.6 - 0.6;
            point_with_bar(&mut chart, (x, v, e), colour(feed), (1, 3))?;
        }
        let exponents: Vec<(u32, u32, f64, f64)> =
            series.iter().filter_map(|s| s.exponent.map(|(a, e, _)| (s.coadd.feed, s.coadd.pol, a, e))).collect();
        let panel = FeedPanel {
            caption: "exponent α of FWHM ∝ ν^α, ±1σ (diffraction: −1)",
            y_desc: "α",
            reference: -1.0,
            shown: (-1.2, -0.8),
            margin: (0.0, 0.05),
        };
        feed_panel(&right, &panel, &exponents, |feed, _| colour(feed))
    })?;
    Ok(true)
}
