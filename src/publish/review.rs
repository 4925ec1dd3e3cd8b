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
use crate::plot::{draw_png, drawing_error, mm_chart, render_png, tick, ColourScale, FONT};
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
        .y_label_formatter(&|v| tick(*v))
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

/// One beam's arrow: (feed, pol, predicted centre (mm), tip (mm), 1σ ellipse full axes
/// (x, y, mm) after the gain).
pub type Arrow = (u32, u32, (f64, f64), (f64, f64), (f64, f64));

/// The focal-plane quiver's plotting data: an arrow per converged beam with a prediction,
/// from its predicted centre along measured − predicted × `gain`, with its 1σ error
/// ellipse's full axes (x, y, mm) at the tip.
#[derive(Debug, Clone, PartialEq)]
pub struct Quiver {
    pub arrows: Vec<Arrow>,
    /// The smallest distance (mm) between two feeds' predicted centres.
    pub pitch: f64,
    /// How much the offsets are magnified (or shrunk) on the figure.
    pub gain: f64,
    /// The reference arrow's true length (mm).
    pub reference: f64,
}

/// Share of the feed pitch the longest arrow with its 1σ ellipse may reach: arrows of
/// neighbouring feeds never cross.
const QUIVER_REACH: f64 = 0.7;

/// The quiver of `results`: offsets scaled so the longest arrow, 1σ ellipse included,
/// spans [`QUIVER_REACH`] of the feed pitch (a single feed: 50 mm). None without a
/// converged, predicted beam.
pub fn quiver(results: &[FeedResult]) -> Option<Quiver> {
    let beams: Vec<&FeedResult> = results
        .iter()
        .filter(|r| r.band.is_none() && r.fit.status == FitStatus::Converged && r.predicted.is_some())
        .filter(|r| r.comparison().is_some_and(|c| c.offset.x.is_finite() && c.offset.y.is_finite()))
        .collect();
    if beams.is_empty() {
        return None;
    }
    let centre = |r: &FeedResult| r.predicted.map(|p| (p.center.x * 1e3, p.center.y * 1e3)).unwrap_or_default();
    let mut pitch = f64::INFINITY;
    for a in &beams {
        for b in beams.iter().filter(|b| b.feed != a.feed) {
            let (p, q) = (centre(a), centre(b));
            pitch = pitch.min((p.0 - q.0).hypot(p.1 - q.1));
        }
    }
    if !(pitch.is_finite() && pitch > 0.0) {
        pitch = 50.0;
    }
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    let reach = |r: &FeedResult| {
        let c = r.comparison().map(|c| c.offset).unwrap_or_default();
        (c.x.hypot(c.y) + finite(r.fit.x0_err).max(finite(r.fit.y0_err))) * 1e3
    };
    let longest = beams.iter().map(|r| reach(r)).fold(0.0, f64::max);
    let gain = if longest > 0.0 { QUIVER_REACH * pitch / longest } else { 1.0 };
    // The reference arrow: a round length near the longest offset.
    let reference = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
        .into_iter()
        .rev()
        .find(|&l| l <= longest.max(0.1))
        .unwrap_or(0.1);
    let arrows = beams
        .iter()
        .map(|r| {
            let (x, y) = centre(r);
            let offset = r.comparison().map(|c| c.offset).unwrap_or_default();
            let tip = (x + offset.x * 1e3 * gain, y + offset.y * 1e3 * gain);
            let axes = (2.0 * finite(r.fit.x0_err) * 1e3 * gain, 2.0 * finite(r.fit.y0_err) * 1e3 * gain);
            (r.feed, r.pol, (x, y), tip, axes)
        })
        .collect();
    Some(Quiver { arrows, pitch, gain, reference })
}

/// The figure an alignment review starts from, for converged beams with a prediction:
/// left, the focal-plane quiver — an arrow per beam from its predicted centre along
/// measured − predicted, scaled so arrows stay within the feed pitch ([`quiver`]), with
/// its 1σ error ellipse and a reference arrow; right, each beam's FWHM ratio (measured ÷
/// predicted) along the major and along the minor axis, each with its 1σ bar. Returns
/// false (writing nothing) when no beam qualifies.
pub fn plot_alignment(path: &Path, results: &[FeedResult], mirror: &str) -> Result<bool> {
    let Some(q) = quiver(results) else { return Ok(false) };
    let (mut x0, mut x1, mut y0, mut y1) = q.arrows.iter().fold(
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY),
        |(a, b, c, d), &(_, _, (x, y), _, _)| (a.min(x), b.max(x), c.min(y), d.max(y)),
    );
    let field = (x1 - x0).max(y1 - y0).max(50.0);
    let lowest = y0;
    // Room for a feed's arrow and label on every side, and for the reference arrow below.
    let pad = (q.pitch * 1.5).max(field * 0.05);
    (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - 2.0 * pad, y1 + pad);
    render_png(path, (1300, 620), |root| {
        let (left, right) = root.split_horizontally(680);
        let title = format!(
            "{mirror}: measured − predicted centres ×{}, 1σ ellipses (feed pitch {} mm)",
            tick((q.gain * 10.0).round() / 10.0),
            tick(q.pitch.round())
        );
        let mut chart = mm_chart(&left, &title, x0..x1, y0..y1)?;
        let pol_colour = |pol: u32| match pol {
            0 => RGBColor(214, 39, 40),
            1 => RGBColor(31, 119, 180),
            _ => RGBColor(44, 160, 44),
        };
        let mut labelled = Vec::new();
        for &(feed, pol, (x, y), tip, axes) in &q.arrows {
            let colour = pol_colour(pol);
            chart.draw_series(LineSeries::new([(x, y), tip], colour.stroke_width(2))).map_err(drawing_error)?;
            chart
                .draw_series(LineSeries::new(crate::plot::ellipse(tip, axes, 0.0), colour.stroke_width(1)))
                .map_err(drawing_error)?;
            chart.draw_series(std::iter::once(Circle::new(tip, 2, colour.filled()))).map_err(drawing_error)?;
            chart.draw_series(std::iter::once(Circle::new((x, y), 2, BLACK.filled()))).map_err(drawing_error)?;
            // One label per feed, below its predicted centre, clear of the arrows.
            if !labelled.contains(&feed) {
                labelled.push(feed);
                let at = (x - q.pitch * 0.1, y - q.pitch * 0.45);
                chart
                    .draw_series(std::iter::once(Text::new(format!("{feed}"), at, (FONT, 11).into_font())))
                    .map_err(drawing_error)?;
            }
        }
        // The reference arrow, bottom left: its true length in mm.
        let start = (x0 + pad * 0.3, lowest - 1.5 * pad);
        let end = (start.0 + q.reference * q.gain, start.1);
        chart.draw_series(LineSeries::new([start, end], BLACK.stroke_width(2))).map_err(drawing_error)?;
        chart.draw_series(std::iter::once(Circle::new(end, 2, BLACK.filled()))).map_err(drawing_error)?;
        let label = format!("{} mm offset; red pol 0, blue pol 1", tick(q.reference));
        chart
            .draw_series(std::iter::once(Text::new(label, (start.0, start.1 + pad * 0.4), (FONT, 12).into_font())))
            .map_err(drawing_error)?;
        let ratios = |major: bool| -> Vec<(u32, u32, f64, f64)> {
            results
                .iter()
                .filter(|r| r.band.is_none() && r.fit.status == FitStatus::Converged)
                .filter_map(|r| {
                    let (p, c) = (r.predicted?, r.comparison()?);
                    // The ratio's error is the measurement's (the prediction is taken as exact).
                    Some(if major {
                        (r.feed, r.pol, c.fwhm_major_ratio, r.fit.fwhm_major_err / p.fwhm_major)
                    } else {
                        (r.feed, r.pol, c.fwhm_minor_ratio, r.fit.fwhm_minor_err / p.fwhm_minor)
                    })
                })
                .collect()
        };
        let (top, bottom) = right.split_vertically(310);
        for (area, major) in [(&top, true), (&bottom, false)] {
            let axis = if major { "major" } else { "minor" };
            let caption = format!("FWHM along the {axis} axis, measured ÷ predicted, ±1σ");
            let y_desc = format!("{axis}-axis FWHM ratio");
            let panel = FeedPanel {
                caption: &caption,
                y_desc: &y_desc,
                reference: 1.0,
                shown: (1.0, 1.0),
                margin: (0.15, 0.02),
            };
            feed_panel(area, &panel, &ratios(major), |_, pol| pol_colour(pol).to_rgba())?;
        }
        Ok(())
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
    let scale = ColourScale::Diverging(extreme);
    draw_png(path, (1630, 520), |root| {
        let (left, rest) = root.split_horizontally(690);
        let (left, bar) = left.split_horizontally(570);
        let (middle, right) = rest.split_horizontally(470);
        let ((x0, x1), (y0, y1)) = map.extent_mm();
        let title = format!("{mirror} feed {} pol {}: data − fitted model", map.feed, map.pol);
        let mut chart = mm_chart(&left, &title, x0..x1, y0..y1)?;
        crate::plot::colour_bar(&bar, scale, "data − model (adu)", (36, 48))?;
        let (hx, hy) = (map.dx.abs() * 500.0, map.dy.abs() * 500.0);
        let cells = (0..map.rows * map.cols).filter(|&k| residual[k].is_finite()).map(|k| {
            let p = at(k / map.cols, k % map.cols);
            let (x, y) = (p.x * 1e3, p.y * 1e3);
            Rectangle::new([(x - hx, y - hy), (x + hx, y + hy)], scale.colour(residual[k]).filled())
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
                .x_label_formatter(&|v| tick(*v))
                .y_label_formatter(&|v| tick(*v))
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
        let caption = format!("{mirror}: beam size per band ÷ its λ law at {mean_frequency:.0} GHz, ±1σ; black: ∝ λ");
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
            .y_desc(format!("√(FWHM_maj·FWHM_min) ÷ λ law at {mean_frequency:.0} GHz"))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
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
        // The legend: one entry per feed in its colour.
        let mut feeds: Vec<u32> = normalised.iter().map(|p| p.0).collect();
        feeds.sort_unstable();
        feeds.dedup();
        for &feed in &feeds {
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map_err(drawing_error)?
                .label(format!("feed {feed}"))
                .legend(move |(x, y)| Circle::new((x, y), 4, colour(feed).filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 11))
            .draw()
            .map_err(drawing_error)?;
        let exponents: Vec<(u32, u32, f64, f64)> =
            series.iter().filter_map(|s| s.exponent.map(|(a, e, _)| (s.coadd.feed, s.coadd.pol, a, e))).collect();
        let panel = FeedPanel {
            caption: "power-law index α of FWHM(ν), ±1σ (diffraction: α = −1)",
            y_desc: "α",
            reference: -1.0,
            shown: (-1.2, -0.8),
            margin: (0.0, 0.05),
        };
        feed_panel(&right, &panel, &exponents, |feed, _| colour(feed))
    })?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::beam::fit::BeamFit;
    use crate::beam::GaussianBeam;
    use crate::geometry::Point;

    fn result(feed: u32, pol: u32, predicted: Point, offset: Point, sigma: f64) -> FeedResult {
        let beam = |c: Point| GaussianBeam { center: c, fwhm_major: 0.06, fwhm_minor: 0.05, theta: 0.3 };
        FeedResult {
            feed,
            pol,
            band: None,
            fit: BeamFit {
                beam: beam(predicted + offset),
                peak: 1.0,
                offset: 0.0,
                x0_err: sigma,
                y0_err: sigma * 0.5,
                fwhm_major_err: 1e-4,
                fwhm_minor_err: 1e-4,
                theta_err: 0.01,
                peak_err: 0.01,
                offset_err: 0.01,
                chi2_red: 1.0,
                status: FitStatus::Converged,
                round: false,
            },
            predicted: Some(beam(predicted)),
            predicted_freq_ghz: None,
        }
    }

    /// Offsets of 3–64 mm on a 21 mm feed pitch (the demo crossed its arrows):
    /// every arrow with its 1σ ellipse stays within the pitch, the longest at 0.7 of it.
    #[test]
    fn quiver_arrows_stay_within_the_feed_pitch() {
        let results: Vec<FeedResult> = (0..4)
            .flat_map(|feed| {
                let centre = Point::new(0.2 + 0.021 * f64::from(feed), 0.23);
                let offset = Point::new(0.003 * f64::from(feed + 1), -0.064 * f64::from(feed) / 3.0);
                [result(feed, 0, centre, offset, 5e-4), result(feed, 1, centre, offset * 0.5, 5e-4)]
            })
            .collect();
        let q = quiver(&results).unwrap();
        assert!((q.pitch - 21.0).abs() < 1e-9, "{}", q.pitch);
        assert_eq!(q.arrows.len(), 8);
        let reach = |&(_, _, (x, y), (tx, ty), (ax, ay)): &Arrow| (tx - x).hypot(ty - y) + ax.max(ay) / 2.0;
        let longest = q.arrows.iter().map(reach).fold(0.0, f64::max);
        assert!((longest - 0.7 * 21.0).abs() < 1e-9, "{longest}");
        // The arrows are the offsets × gain, the ellipses the 1σ × gain.
        let (_, _, (x, y), (tx, ty), (ax, ay)) = q.arrows[0];
        assert!(((tx - x) / q.gain - 3.0).abs() < 1e-9 && (ty - y).abs() < 1e-9);
        assert!((ax / q.gain - 1.0).abs() < 1e-9 && (ay / q.gain - 0.5).abs() < 1e-9);
        assert!(q.reference <= 64.1 && q.reference >= 10.0, "{}", q.reference);
        let dir = tempfile::tempdir().unwrap();
        assert!(plot_alignment(&dir.path().join("alignment.png"), &results, "K1").unwrap());
    }

    /// The residual figure's colour bar is the diverging map centred on zero: white at
    /// its middle, red at the top and blue at the bottom equally far from white.
    #[test]
    fn the_residual_map_has_a_diverging_bar_centred_on_zero() {
        let r = result(2, 0, Point::new(0.3, 0.23), Point::new(0.0, 0.0), 1e-4);
        let (cols, rows) = (21, 15);
        let values: Vec<f64> = (0..cols * rows)
            .map(|k| {
                let p = Point::new(0.2 + (k % cols) as f64 * 0.01, 0.16 + (k / cols) as f64 * 0.01);
                r.fit.beam.response(p) + if k % 2 == 0 { 0.05 } else { -0.03 }
            })
            .collect();
        let map = MapImage {
            feed: 2,
            pol: 0,
            band: None,
            cols,
            rows,
            x0: 0.2,
            y0: 0.16,
            dx: 0.01,
            dy: 0.01,
            sigmas: vec![0.01; cols * rows],
            values,
        };
        let png = residuals_png(Path::new("r.png"), &map, &r, "K1").unwrap().unwrap();
        let picture = image::load_from_memory(&png).unwrap().to_rgb8();
        // The bar's strip: the column right of the map holding the diverging map's red end.
        let red = crate::plot::diverging(1.0, 1.0);
        let near =
            |p: [u8; 3], q: RGBColor| p[0].abs_diff(q.0) < 10 && p[1].abs_diff(q.1) < 10 && p[2].abs_diff(q.2) < 10;
        let h = picture.height();
        let x = (570..690).find(|&x| (0..h).any(|y| near(picture.get_pixel(x, y).0, red))).expect("a red bar end");
        let top = (0..h).find(|&y| near(picture.get_pixel(x, y).0, red)).unwrap();
        let blue = crate::plot::diverging(-1.0, 1.0);
        let bottom = (0..h).rev().find(|&y| near(picture.get_pixel(x, y).0, blue)).expect("a blue bar end");
        assert!(bottom > top + 100, "{top}..{bottom}");
        let middle = picture.get_pixel(x, (top + bottom) / 2).0;
        assert!(middle.iter().all(|&c| c > 245), "white at zero: {middle:?}");
    }
}
