//! Beam maps out: FITS per feed/pol (value + σ, axes in metres) and PNG figures in the
//! style of the paper's map figures — colour map and bar, axes in mm, the measured
//! half-maximum contour and the predicted one, the mapped area and the emitter pattern's
//! size — plus one panel of every map.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::assess::off_edge;
use crate::beam::fit::FitStatus;
use crate::beam::results::FeedResult;
use crate::beam::GaussianBeam;
use crate::csvio::write_atomically;
use crate::error::Result;
use crate::plot::{draw_png, drawing_error, mm_chart, ColourScale, FONT};
use crate::publish::fits::{fits_bytes, linear_wcs, Card, Image, Pixels, Value};
use crate::reduce::products::MapImage;

/// The extension names astropy's `CCDData.read` looks for by default.
pub const UNCERTAINTY_EXTENSION: &str = "UNCERT";
pub const MASK_EXTENSION: &str = "MASK";

/// Where a map came from, for its FITS header.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MapOrigin {
    /// The mirror (geometry) name: OBJECT.
    pub mirror: String,
    /// The run directory's name: RUNDIR.
    pub run_dir: String,
    /// The run's start (UNIX s, mapper clock): DATE-OBS, and with the directory RUNID.
    pub start: Option<f64>,
    pub end: Option<f64>,
}

/// A map, its σ and its unsampled pixels as a FITS file's bytes in astropy's `CCDData`
/// convention, so `CCDData.read(path)` needs no arguments: the map in the primary HDU, σ
/// in an `UNCERT` extension typed `UTYPE = 'StdDevUncertainty'`, and a `MASK` extension of
/// bytes (1 = unsampled, the pixels whose value is NaN). A linear WCS in metres and the keywords astropy and DS9 read: `BUNIT = 'adu'` (the on–off
/// step in raw detector units, channel gains normalised to mean 1), `DATE-OBS`/`DATE-END`
/// (UTC), `OBJECT` (the mirror), `TELESCOP`, `INSTRUME`, and the fit with its 1σ errors.
pub fn map_fits(map: &MapImage, origin: &MapOrigin, fit: Option<&FeedResult>) -> Vec<u8> {
    let mut cards = linear_wcs(map.x0, map.y0, map.dx, map.dy);
    let fits_time = |t: f64| crate::rundir::utc_string(t).trim_end_matches('Z').to_string();
    let run_id = match origin.start {
        Some(t) => format!("{} {}", origin.run_dir, fits_time(t)),
        None => origin.run_dir.clone(),
    };
    cards.extend([
        Card::new("BUNIT", Value::Text("adu".into()), "on-off step, detector units, gains mean 1"),
        Card::new("OBJECT", Value::Text(origin.mirror.clone()), "mirror mapped"),
        Card::new("TELESCOP", Value::Text("TIME relay optics".into()), "lab beam map with the hotspot mapper"),
        Card::new("INSTRUME", Value::Text("TIME".into()), "Tomographic Ionized-carbon Mapping Experiment"),
        Card::new("FEED", Value::Int(i64::from(map.feed)), "TIME spatial feed"),
        Card::new("POL", Value::Int(i64::from(map.pol)), "polarisation (= MCE; 2 = both co-added)"),
        Card::new("BAND", Value::Int(map.band.map_or(-1, |b| i64::from(b.index))), "spectral band (-1 = co-add)"),
        Card::new("RUNDIR", Value::Text(origin.run_dir.clone()), "run directory name"),
        Card::new("RUNID", Value::Text(run_id), "run directory and start (UTC)"),
        Card::new("ORIGIN", Value::Text(format!("hotspot {}", env!("CARGO_PKG_VERSION"))), ""),
    ]);
    if let Some(b) = map.band {
        cards.push(Card::new("FREQ", Value::Float(b.frequency_ghz * 1e9), "[Hz] band's nominal centre frequency"));
    }
    for (keyword, t) in [("DATE-OBS", origin.start), ("DATE-END", origin.end)] {
        if let Some(t) = t {
            cards.push(Card::new(keyword, Value::Text(fits_time(t)), "UTC, mapper clock"));
        }
    }
    // The same instants as MJD (UTC), as WCS readers expect beside DATE-OBS (astropy
    // otherwise derives them itself and warns).
    for (keyword, t) in [("MJD-OBS", origin.start), ("MJD-END", origin.end)] {
        if let Some(t) = t {
            cards.push(Card::new(keyword, Value::Float(t / 86_400.0 + 40_587.0), "[d] MJD (UTC), mapper clock"));
        }
    }
    if let Some(r) = fit {
        let f = &r.fit;
        let b = &f.beam;
        cards.push(Card::new("FITSTAT", Value::Text(f.status.to_string()), "Gaussian fit status"));
        // Undefined values (a failed fit, a round beam's angle) are left out, not written as NaN.
        let values = [
            ("FIT_X0", b.center.x, "fitted centroid x (m)"),
            ("FIT_X0E", f.x0_err, "1 sigma error of FIT_X0 (m)"),
            ("FIT_Y0", b.center.y, "fitted centroid y (m)"),
            ("FIT_Y0E", f.y0_err, "1 sigma error of FIT_Y0 (m)"),
            ("FIT_FWMJ", b.fwhm_major, "fitted FWHM, major axis (m)"),
            ("FIT_FWJE", f.fwhm_major_err, "1 sigma error of FIT_FWMJ (m)"),
            ("FIT_FWMN", b.fwhm_minor, "fitted FWHM, minor axis (m)"),
            ("FIT_FWNE", f.fwhm_minor_err, "1 sigma error of FIT_FWMN (m)"),
            ("FIT_THET", b.theta, "major axis from +x toward +y (rad)"),
            ("FIT_THEE", f.theta_err, "1 sigma error of FIT_THET (rad)"),
            ("FIT_PEAK", f.peak, "fitted peak (adu)"),
            ("FIT_PKE", f.peak_err, "1 sigma error of FIT_PEAK (adu)"),
            ("FIT_CHI2", f.chi2_red, "reduced chi-squared"),
        ];
        cards.extend(values.into_iter().filter(|v| v.1.is_finite()).map(|(k, v, c)| Card::new(k, Value::Float(v), c)));
    }
    let image = |data: Pixels, cards: Vec<Card>| Image { width: map.cols, height: map.rows, data, cards };
    let value = image(Pixels::F64(map.values.clone()), cards.clone());
    // The extensions repeat the WCS (DS9 and astropy show each HDU on its own axes) and
    // the uncertainty its unit, which astropy reads from that HDU's BUNIT.
    let wcs = linear_wcs(map.x0, map.y0, map.dx, map.dy);
    let mut sigma_cards = vec![Card::new("UTYPE", Value::Text("StdDevUncertainty".into()), "1 sigma of each pixel")];
    sigma_cards.extend(cards);
    let sigma = image(Pixels::F64(map.sigmas.clone()), sigma_cards);
    let unsampled: Vec<u8> = map.values.iter().map(|v| u8::from(!v.is_finite())).collect();
    let mut mask_cards = vec![Card::new("MASKINFO", Value::Text("1 = unsampled pixel".into()), "value is NaN")];
    mask_cards.extend(wcs);
    let mask = image(Pixels::U8(unsampled), mask_cards);
    fits_bytes(&value, &[(UNCERTAINTY_EXTENSION, &sigma), (MASK_EXTENSION, &mask)])
}

/// The half-maximum contour of a beam (mm), as a closed polyline.
pub fn half_max_contour(beam: &GaussianBeam) -> Vec<(f64, f64)> {
    crate::plot::ellipse(
        (beam.center.x * 1e3, beam.center.y * 1e3),
        (beam.fwhm_major * 1e3, beam.fwhm_minor * 1e3),
        beam.theta,
    )
}

/// The colour of a fitted contour whose beam runs off the map.
pub const OFF_EDGE: RGBColor = RGBColor(255, 150, 0);

type MapChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws one map into a chart: pixels, mapped area, contours, emitter size.
fn draw_map<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    map: &MapImage,
    result: Option<&FeedResult>,
    range: (f64, f64),
    footprint: Option<f64>,
    label_edge: bool,
) -> std::result::Result<(), String> {
    let (lo, hi) = range;
    let (hx, hy) = (map.dx.abs() * 500.0, map.dy.abs() * 500.0);
    let cells = (0..map.rows).flat_map(|r| (0..map.cols).map(move |c| (r, c))).filter_map(|(r, c)| {
        let v = map.values[r * map.cols + c];
        v.is_finite().then(|| {
            let (x, y) = ((map.x0 + c as f64 * map.dx) * 1e3, (map.y0 + r as f64 * map.dy) * 1e3);
            Rectangle::new([(x - hx, y - hy), (x + hx, y + hy)], crate::plot::colour(v, lo, hi).filled())
        })
    });
    chart.draw_series(cells).map_err(drawing_error)?;
    let ((x0, x1), (y0, y1)) = map.extent_mm();
    chart
        .draw_series(LineSeries::new(
            [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)],
            RGBColor(150, 150, 150).stroke_width(1),
        ))
        .map_err(drawing_error)?;
    if let Some(r) = result.filter(|r| r.fit.beam.center.x.is_finite()) {
        // A beam running off the map is drawn dashed in orange and labelled, as its
        // warning in the report says, so its size is not read as the mirror's.
        let off_edge = (r.fit.status == FitStatus::Converged).then(|| off_edge(&r.fit.beam, map)).flatten();
        match off_edge {
            None => {
                chart.draw_series(LineSeries::new(half_max_contour(&r.fit.beam), WHITE.stroke_width(2))).map(|_| ())
            }
            Some(e) => {
                let contour = half_max_contour(&r.fit.beam);
                chart
                    .draw_series(DashedLineSeries::new(contour, 6, 4, OFF_EDGE.stroke_width(2)))
                    .map_err(drawing_error)?;
                // The panel says it in the tile's caption instead.
                let label = if label_edge { format!("off the map's {} edge", e.edge) } else { String::new() };
                chart
                    .draw_series(std::iter::once(Text::new(
                        label,
                        (x0 + 0.03 * (x1 - x0), y1 - 0.03 * (y1 - y0)),
                        (FONT, 12).into_font().color(&OFF_EDGE),
                    )))
                    .map(|_| ())
            }
        }
        .map_err(drawing_error)?;
        if let Some(p) = r.predicted {
            chart.draw_series(LineSeries::new(half_max_contour(&p), RED.stroke_width(2))).map_err(drawing_error)?;
        }
    }
    // The lit emitters' footprint (the outermost lit ring), bottom-left inside the mapped
    // area, for scale — only when the run lit a ring, and labelled so it is not taken for a
    // beam.
    let Some(radius) = footprint.map(|r| r * 1e3) else { return Ok(()) };
    let centre = (x0 + radius + 4.0, y0 + radius + 4.0);
    let ring: Vec<(f64, f64)> = (0..=48)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * f64::from(k) / 48.0;
            (centre.0 + radius * a.cos(), centre.1 + radius * a.sin())
        })
        .collect();
    chart.draw_series(LineSeries::new(ring, YELLOW.stroke_width(1))).map_err(drawing_error)?;
    let label = format!("lit emitters ⌀ {:.0} mm", 2.0 * radius);
    chart
        .draw_series(std::iter::once(Text::new(
            label,
            (centre.0 - radius, centre.1 + radius + 2.0),
            (FONT, 11).into_font().color(&YELLOW),
        )))
        .map_err(drawing_error)?;
    Ok(())
}

/// The finite value range of a map (a unit range around a constant map).
pub fn value_range(map: &MapImage) -> (f64, f64) {
    let finite = map.values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        // Nothing finite (every dwell flagged): an empty map on a unit scale, never a NaN
        // or infinite range (plotting libraries loop forever on those).
        return (0.0, 1.0);
    }
    if lo < hi {
        (lo, hi)
    } else {
        // A constant map: a band around it wide enough to stay distinct in f64.
        let half = (lo.abs() * 1e-6).max(1.0);
        (lo - half, lo + half)
    }
}

/// Whether any pixel of the map holds a finite value.
fn has_data(map: &MapImage) -> bool {
    map.values.iter().any(|v| v.is_finite())
}

/// One map as a PNG: colour map, colour bar, axes in mm, contours and markers.
/// `footprint`: the radius (m) of the outermost emitter ring the run lit, drawn for scale.
pub fn plot_map(
    path: &Path,
    map: &MapImage,
    result: Option<&FeedResult>,
    mirror: &str,
    footprint: Option<f64>,
) -> Result<()> {
    let png = map_png(path, map, result, mirror, footprint)?;
    write_atomically(path, |out| out.write_all(&png))
}

/// The PNG [`plot_map`] writes to `path`, as bytes (written by the caller).
pub fn map_png(
    path: &Path,
    map: &MapImage,
    result: Option<&FeedResult>,
    mirror: &str,
    footprint: Option<f64>,
) -> Result<Vec<u8>> {
    let ((x0, x1), (y0, y1)) = map.extent_mm();
    let range = value_range(map);
    draw_png(path, (900, 640), |root| {
        let (main, bar) = root.split_horizontally(780);
        let band = map.band.map_or_else(String::new, |b| format!(" band {} ({:.1} GHz)", b.index, b.frequency_ghz));
        let title = if has_data(map) {
            format!("{mirror} feed {} pol {}{band}: white = measured, red = predicted half maximum", map.feed, map.pol)
        } else {
            format!("{mirror} feed {} pol {}{band}: no data (no pixel has a finite value)", map.feed, map.pol)
        };
        let mut chart = mm_chart(&main, &title, x0..x1, y0..y1)?;
        draw_map(&mut chart, map, result, range, footprint, true)?;
        crate::plot::colour_bar(&bar, ColourScale::Sequential(range.0, range.1), "on-off step (adu)", (36, 48))
    })
}

/// Every map in one panel: small multiples (one column per feed, up to 8, one row per
/// polarisation) on shared axes in mm at equal scale and a shared colour scale with its
/// bar, each tile labelled with its feed and pol, a scale bar in the first.
pub fn plot_panel(
    path: &Path,
    maps: &[MapImage],
    results: &[FeedResult],
    mirror: &str,
    footprint: Option<f64>,
) -> Result<()> {
    let png = panel_png(path, maps, results, mirror, footprint)?;
    write_atomically(path, |out| out.write_all(&png))
}

/// Plotting width (px) of one tile of the panel; its height follows at equal scale.
const TILE_WIDTH: u32 = 230;
/// Gap (px) between tiles, and the label areas along the panel's left and bottom edges.
const TILE_GAP: u32 = 6;
const PANEL_Y_LABELS: u32 = 58;
const PANEL_X_LABELS: u32 = 44;
const PANEL_TITLE: u32 = 34;
const PANEL_BAR: u32 = 130;

/// The shared layout of the panel: the tiles' common ranges (mm) and pixel sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct PanelLayout {
    pub x: std::ops::Range<f64>,
    pub y: std::ops::Range<f64>,
    /// Plotting area of every tile (px): one millimetre is as many pixels both ways.
    pub tile: (u32, u32),
    pub grid: (usize, usize),
    /// The colour scale shared by every tile (adu).
    pub range: (f64, f64),
}

/// The panel's layout for `maps`: the union of their extents, the union of their value
/// ranges, and tiles whose height follows from that extent at equal scale.
pub fn panel_layout(maps: &[MapImage]) -> PanelLayout {
    let (feeds, pols) = panel_keys(maps);
    let (cols, rows) = (feeds.len().clamp(1, 8), (pols.len() * feeds.len().div_ceil(8)).max(1));
    let mut extent = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut range = (f64::INFINITY, f64::NEG_INFINITY);
    for map in maps {
        let ((x0, x1), (y0, y1)) = map.extent_mm();
        extent = (extent.0.min(x0), extent.1.max(x1), extent.2.min(y0), extent.3.max(y1));
        if has_data(map) {
            let (lo, hi) = value_range(map);
            range = (range.0.min(lo), range.1.max(hi));
        }
    }
    let x = crate::plot::axis_range(extent.0..extent.1);
    let y = crate::plot::axis_range(extent.2..extent.3);
    // Tall or wide extremes are kept readable: between a fifth and twice as tall as wide.
    let aspect = ((y.end - y.start) / (x.end - x.start)).clamp(0.2, 2.0);
    let tile = (TILE_WIDTH, (f64::from(TILE_WIDTH) * aspect).round() as u32);
    let (x, y) = crate::plot::equal_aspect(x, y, tile);
    let range = if range.0 < range.1 { range } else { (0.0, 1.0) };
    PanelLayout { x, y, tile, grid: (cols, rows), range }
}

/// The feeds and polarisations of `maps`, sorted and each once.
fn panel_keys(maps: &[MapImage]) -> (Vec<u32>, Vec<u32>) {
    let mut feeds: Vec<u32> = maps.iter().map(|m| m.feed).collect();
    feeds.sort_unstable();
    feeds.dedup();
    let mut pols: Vec<u32> = maps.iter().map(|m| m.pol).collect();
    pols.sort_unstable();
    pols.dedup();
    (feeds, pols)
}

/// A scale bar's length (mm): the largest of 10, 20, 50, 100, 200, 500 mm within a third
/// of `span`.
fn scale_bar_length(span: f64) -> f64 {
    [500.0, 200.0, 100.0, 50.0, 20.0, 10.0].into_iter().find(|&l| l <= span / 3.0).unwrap_or(10.0)
}

/// The PNG [`plot_panel`] writes to `path`, as bytes.
pub fn panel_png(
    path: &Path,
    maps: &[MapImage],
    results: &[FeedResult],
    mirror: &str,
    footprint: Option<f64>,
) -> Result<Vec<u8>> {
    let (feeds, pols) = panel_keys(maps);
    let layout = panel_layout(maps);
    let (cols, rows) = layout.grid;
    let (tw, th) = layout.tile;
    let width = PANEL_Y_LABELS + cols as u32 * (tw + TILE_GAP) + PANEL_BAR;
    let height = PANEL_TITLE + rows as u32 * (th + TILE_GAP) + PANEL_X_LABELS;
    let band = maps.iter().find_map(|m| m.band);
    let title = match band {
        Some(b) => format!("{mirror}: beam maps, band {} ({:.1} GHz), one colour scale", b.index, b.frequency_ghz),
        None => format!("{mirror}: beam maps (co-added), one colour scale; white = measured, red = predicted"),
    };
    draw_png(path, (width, height), |root| {
        root.draw(&Text::new(title.as_str(), (PANEL_Y_LABELS as i32, 8), (FONT, crate::plot::TITLE_SIZE)))
            .map_err(drawing_error)?;
        let per_row = feeds.len().div_ceil(8).max(1);
        for map in maps {
            let f = feeds.iter().position(|&f| f == map.feed).unwrap_or(0);
            let p = pols.iter().position(|&p| p == map.pol).unwrap_or(0);
            let (row, col) = (p * per_row + f / 8, f % 8);
            let (left, bottom) = (col == 0, row + 1 == rows);
            let ylab = if left { PANEL_Y_LABELS } else { 0 };
            let xlab = if bottom { PANEL_X_LABELS } else { 0 };
            let origin = (
                (PANEL_Y_LABELS - ylab + col as u32 * (tw + TILE_GAP)) as i32,
                (PANEL_TITLE + row as u32 * (th + TILE_GAP)) as i32,
            );
            let area = root.clone().shrink(origin, (tw + ylab, th + xlab));
            let mut chart = ChartBuilder::on(&area)
                .x_label_area_size(xlab)
                .y_label_area_size(ylab)
                .build_cartesian_2d(layout.x.clone(), layout.y.clone())
                .map_err(drawing_error)?;
            let mut mesh = chart.configure_mesh();
            mesh.disable_mesh()
                .x_labels(4)
                .y_labels(4)
                .x_label_formatter(&|v| crate::plot::tick(*v))
                .y_label_formatter(&|v| crate::plot::tick(*v))
                .label_style((FONT, crate::plot::LABEL_SIZE));
            if left {
                mesh.y_desc("y (mm)");
            }
            if bottom {
                mesh.x_desc("x (mm)");
            }
            mesh.draw().map_err(drawing_error)?;
            let result = results.iter().find(|r| r.feed == map.feed && r.pol == map.pol);
            draw_map(&mut chart, map, result, layout.range, footprint, false)?;
            let edge = result.filter(|r| r.fit.status == FitStatus::Converged).and_then(|r| off_edge(&r.fit.beam, map));
            let note = match (has_data(map), edge) {
                (false, _) => " no data",
                (true, Some(_)) => " off edge",
                (true, None) => "",
            };
            let caption = format!("feed {} pol {}{note}", map.feed, map.pol);
            let at = (
                layout.x.start + 0.03 * (layout.x.end - layout.x.start),
                layout.y.end - 0.04 * (layout.y.end - layout.y.start),
            );
            let colour = if edge.is_some() { OFF_EDGE } else { WHITE };
            chart
                .draw_series(std::iter::once(Text::new(caption, at, (FONT, 13).into_font().color(&colour))))
                .map_err(drawing_error)?;
            if row == 0 && col == 0 {
                let span = layout.x.end - layout.x.start;
                let length = scale_bar_length(span);
                let (x1, y) = (layout.x.end - 0.05 * span, layout.y.start + 0.08 * (layout.y.end - layout.y.start));
                chart
                    .draw_series(LineSeries::new([(x1 - length, y), (x1, y)], WHITE.stroke_width(3)))
                    .map_err(drawing_error)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("{length:.0} mm"),
                        (x1 - length, y + 0.1 * (layout.y.end - layout.y.start)),
                        (FONT, 12).into_font().color(&WHITE),
                    )))
                    .map_err(drawing_error)?;
            }
        }
        let bar_left = (PANEL_Y_LABELS + cols as u32 * (tw + TILE_GAP)) as i32;
        let bar = root.clone().shrink((bar_left, 0), (PANEL_BAR, height));
        let scale = ColourScale::Sequential(layout.range.0, layout.range.1);
        crate::plot::colour_bar(&bar, scale, "on-off step (adu)", (PANEL_TITLE, PANEL_X_LABELS))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The FITS file read back with the independent `fitsrs` reader: the unsampled pixel
    /// (NaN) is 1 in the `MASK` extension and every other pixel 0.
    #[test]
    fn unsampled_pixels_are_masked_in_a_byte_extension() {
        use fitsrs::{Fits, Pixels as Read, HDU};
        let mut values = vec![1.0; 12];
        values[5] = f64::NAN;
        let map = MapImage {
            feed: 1,
            pol: 0,
            band: None,
            cols: 4,
            rows: 3,
            x0: 0.0,
            y0: 0.0,
            dx: 0.01,
            dy: 0.01,
            sigmas: vec![0.1; 12],
            values,
        };
        let bytes = map_fits(&map, &MapOrigin::default(), None);
        let mut hdus = Fits::from_reader(std::io::Cursor::new(bytes));
        let mut found = Vec::new();
        while let Some(Ok(hdu)) = hdus.next() {
            if let HDU::Primary(hdu) | HDU::XImage(hdu) = hdu {
                let name = format!("{:?}", hdu.get_header().get("EXTNAME"));
                if let Read::U8(it) = hdus.get_data(&hdu).pixels() {
                    found.push((name, it.collect::<Vec<u8>>()));
                }
            }
        }
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].0.contains("\"MASK\""), "{}", found[0].0);
        let expected: Vec<u8> = (0..12).map(|k| u8::from(k == 5)).collect();
        assert_eq!(found[0].1, expected);
    }

    /// Two maps of different extents and value ranges, the panel's layout and PNG.
    fn two_maps() -> Vec<MapImage> {
        let map = |feed: u32, x0: f64, peak: f64| {
            let (cols, rows) = (20, 12);
            let values = (0..cols * rows)
                .map(|k| peak * (-(((k % cols) as f64 - 10.0).powi(2)) / 8.0).exp())
                .collect::<Vec<_>>();
            MapImage {
                feed,
                pol: 0,
                band: None,
                cols,
                rows,
                x0,
                y0: 0.2,
                dx: 0.01,
                dy: 0.01,
                sigmas: vec![1.0; cols * rows],
                values,
            }
        };
        vec![map(3, 0.10, 500.0), map(4, 0.15, 900.0)]
    }

    #[test]
    fn the_panel_shares_axes_at_equal_scale_and_one_colour_scale_with_its_bar() {
        let maps = two_maps();
        let layout = panel_layout(&maps);
        // The union of both maps' extents (pixel edges, mm) and of their value ranges.
        assert!(layout.x.start <= 95.0 + 1e-9 && layout.x.end >= 345.0 - 1e-9, "{layout:?}");
        assert!(layout.y.start <= 195.0 + 1e-9 && layout.y.end >= 315.0 - 1e-9, "{layout:?}");
        assert!((layout.range.1 - 900.0).abs() < 1e-9 && layout.range.0 < 0.01, "{:?}", layout.range);
        // Equal scale: as many mm per pixel along x as along y.
        let per_x = (layout.x.end - layout.x.start) / f64::from(layout.tile.0);
        let per_y = (layout.y.end - layout.y.start) / f64::from(layout.tile.1);
        assert!((per_x / per_y - 1.0).abs() < 0.01, "{per_x} vs {per_y} mm/px");
        let png = panel_png(Path::new("panel.png"), &maps, &[], "K1", None).unwrap();
        let picture = image::load_from_memory(&png).unwrap().to_rgb8();
        // The colour bar: a column at the right whose colours run from the bottom of
        // viridis to its top.
        let (w, h) = picture.dimensions();
        let RGBColor(r, g, b) = crate::plot::colour(1.0, 0.0, 1.0);
        let near = |p: [u8; 3], q: [u8; 3]| p.iter().zip(q).all(|(a, b)| a.abs_diff(b) < 8);
        let column = (w - PANEL_BAR..w).find(|&x| (0..h).any(|y| near(picture.get_pixel(x, y).0, [r, g, b])));
        let x = column.expect("the top of viridis in the colour bar");
        let top = (0..h).find(|&y| near(picture.get_pixel(x, y).0, [r, g, b])).unwrap();
        let colourful = |y: u32| {
            let p = picture.get_pixel(x, y).0;
            p.iter().max().unwrap() - p.iter().min().unwrap() > 20
        };
        let bottom = (0..h).rev().find(|&y| colourful(y)).unwrap();
        let colour =
            |y: u32| RGBColor(picture.get_pixel(x, y).0[0], picture.get_pixel(x, y).0[1], picture.get_pixel(x, y).0[2]);
        assert!((top..=bottom).all(colourful), "one unbroken strip");
        assert!(
            bottom - top > layout.tile.1 * 3 / 4,
            "a bar {} px tall beside {} px tiles",
            bottom - top,
            layout.tile.1
        );
        let low = crate::plot::colour(layout.range.0, layout.range.0, layout.range.1);
        let c = colour(bottom);
        assert!(
            c.0.abs_diff(low.0) < 8 && c.1.abs_diff(low.1) < 8 && c.2.abs_diff(low.2) < 8,
            "bar bottom {c:?} vs {low:?}"
        );
    }
}
