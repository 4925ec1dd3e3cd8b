//! Rendering plotters drawings to PNG files with an embedded font, and the figure style
//! every figure goes through: font and sizes, the sequential and diverging colour maps,
//! colour bars with units, tick labels without spurious decimals, ellipses.
//!
//! Every figure's colours and axis ranges go through [`colour`] and [`axis_range`]: plotters
//! panics on a NaN colour-map value and on non-finite axis ranges, and a figure of data
//! that holds a NaN or ±∞ (no detection, an input at the edge of f64) must still be drawn.
//!
//! Figures are drawn into memory and encoded to a temporary file that is renamed into
//! place, so a failed render never leaves a truncated PNG. The DejaVu Sans font comes
//! from the `dejavu` crate and is registered with plotters once; no system font is read.

use std::path::Path;
use std::sync::Once;

use image::codecs::png::{CompressionType, FilterType};
use image::ImageEncoder as _;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::csvio::write_atomically;
use crate::error::{Error, Result};

/// What a non-finite value is drawn in: mid grey, outside the colour map.
pub const NO_VALUE: RGBColor = RGBColor(160, 160, 160);

/// `value`'s viridis colour on the scale `lo..hi`: clamped into it, [`NO_VALUE`] for a NaN
/// or ±∞ value, the scale's middle when the scale itself is not a finite, non-empty range.
pub fn colour(value: f64, lo: f64, hi: f64) -> RGBColor {
    use plotters::style::colors::colormaps::ViridisRGB;
    if !value.is_finite() {
        return NO_VALUE;
    }
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return ViridisRGB.get_color_normalized(0.5, 0.0, 1.0);
    }
    ViridisRGB.get_color_normalized(value.clamp(lo, hi), lo, hi)
}

/// Blue (−limit) through white (0) to red (+limit): the colour map of signed quantities,
/// centred on zero and symmetric; [`NO_VALUE`] for a non-finite value, white for a limit
/// that is not a positive finite number.
pub fn diverging(value: f64, limit: f64) -> RGBColor {
    if !value.is_finite() {
        return NO_VALUE;
    }
    let t = if limit.is_finite() && limit > 0.0 { (value / limit).clamp(-1.0, 1.0) } else { 0.0 };
    let fade = |full: f64| (255.0 - (255.0 - full) * t.abs()).round() as u8;
    if t < 0.0 {
        RGBColor(fade(33.0), fade(102.0), fade(172.0))
    } else {
        RGBColor(fade(178.0), fade(24.0), fade(43.0))
    }
}

/// Which colour map a quantity is drawn in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ColourScale {
    /// Viridis from `lo` to `hi`.
    Sequential(f64, f64),
    /// [`diverging`] over ±limit.
    Diverging(f64),
}

impl ColourScale {
    pub fn colour(&self, value: f64) -> RGBColor {
        match *self {
            ColourScale::Sequential(lo, hi) => colour(value, lo, hi),
            ColourScale::Diverging(limit) => diverging(value, limit),
        }
    }

    /// The values the bar spans.
    pub fn range(&self) -> (f64, f64) {
        match *self {
            ColourScale::Sequential(lo, hi) => (lo, hi),
            ColourScale::Diverging(limit) => (-limit, limit),
        }
    }
}

/// A tick label without spurious decimals: whole numbers without a fraction ("900", not
/// "900.0"), others with the fewest of up to four decimals that show them, and never
/// "−0".
pub fn tick(value: f64) -> String {
    if !value.is_finite() {
        return String::new();
    }
    let scale = value.abs().max(1.0);
    if (value - value.round()).abs() < 1e-9 * scale {
        let whole = value.round();
        return format!("{}", if whole == 0.0 { 0.0 } else { whole });
    }
    let text = format!("{value:.4}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".to_string()
    } else {
        text.to_string()
    }
}

/// Colour bar: a vertical strip of `scale`'s colours in `area`, its axis on the right
/// labelled `label` (the quantity and its unit) with [`tick`] labels.
pub fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scale: ColourScale,
    label: &str,
    (top, bottom): (u32, u32),
) -> std::result::Result<(), String> {
    let (lo, hi) = scale.range();
    let range = axis_range(lo..hi);
    let mut bar = ChartBuilder::on(area)
        .margin_top(top)
        .margin_bottom(bottom)
        .margin_left(8)
        .margin_right(16)
        .right_y_label_area_size(BAR_LABELS)
        .build_cartesian_2d(0.0..1.0, range.clone())
        .map_err(drawing_error)?;
    bar.configure_mesh()
        .disable_x_axis()
        .disable_mesh()
        .y_desc(label)
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, LABEL_SIZE))
        .draw()
        .map_err(drawing_error)?;
    let steps = 100;
    let cells = (0..steps).map(|k| {
        let a = range.start + (range.end - range.start) * f64::from(k) / f64::from(steps);
        let b = range.start + (range.end - range.start) * f64::from(k + 1) / f64::from(steps);
        Rectangle::new([(0.0, a), (1.0, b)], scale.colour((a + b) / 2.0).filled())
    });
    bar.draw_series(cells).map_err(drawing_error)?;
    Ok(())
}

/// Width (px) of a colour bar's label area.
pub const BAR_LABELS: u32 = 62;

/// Tick-label and title font sizes (px) of every figure.
pub const LABEL_SIZE: u32 = 12;
pub const TITLE_SIZE: u32 = 18;

/// An ellipse of full axes `major × minor`, its major axis `theta` from +x toward +y
/// (0 when undefined), about `centre`, as a closed 73-point polyline.
pub fn ellipse(centre: (f64, f64), (major, minor): (f64, f64), theta: f64) -> Vec<(f64, f64)> {
    let theta = if theta.is_finite() { theta } else { 0.0 };
    let (s, c) = theta.sin_cos();
    (0..=72)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * f64::from(k) / 72.0;
            let (u, v) = (major / 2.0 * a.cos(), minor / 2.0 * a.sin());
            (centre.0 + u * c - v * s, centre.1 + u * s + v * c)
        })
        .collect()
}

/// An axis range plotters can draw: finite and not empty. A non-finite end is replaced
/// from the other (or the range becomes 0..1), an empty one is widened about its value.
pub fn axis_range(range: std::ops::Range<f64>) -> std::ops::Range<f64> {
    // Ends beyond ±1e300 are as good as infinite: their span overflows.
    let usable = |v: f64| v.is_finite() && v.abs() < 1e300;
    let (a, b) = match (usable(range.start), usable(range.end)) {
        (true, true) => (range.start, range.end),
        (true, false) => (range.start, range.start + 1.0),
        (false, true) => (range.end - 1.0, range.end),
        (false, false) => (0.0, 1.0),
    };
    if a == b {
        let half = (a.abs() * 1e-6).max(1e-9);
        return (a - half)..(a + half);
    }
    a..b
}

/// Font family name every figure uses.
pub const FONT: &str = "sans-serif";

static REGISTER_FONT: Once = Once::new();

fn register_font() {
    REGISTER_FONT.call_once(|| {
        // The font is compiled into the binary, so failure here is a build defect.
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("embedded DejaVu Sans font is invalid"));
    });
}

/// Draws a `width × height` figure with `draw` and writes it as PNG to `path`.
pub fn render_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> std::result::Result<(), String>,
) -> Result<()> {
    let png = draw_png(path, size, draw)?;
    write_atomically(path, |out| out.write_all(&png))
}

/// The PNG [`render_png`] would write to `path` (named in errors), as bytes.
pub fn draw_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> std::result::Result<(), String>,
) -> Result<Vec<u8>> {
    register_font();
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
        draw(&root).map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
        root.present().map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
    }
    let mut png = Vec::new();
    encode_png(&mut png, &pixels, (width, height)).map_err(|e| Error::writing(path, e))?;
    Ok(png)
}

/// Writes 8-bit RGB `pixels` (row-major, top row first) as a PNG, atomically.
pub fn write_rgb_png(path: &Path, pixels: &[u8], size: (u32, u32)) -> Result<()> {
    write_atomically(path, |out| encode_png(out, pixels, size))
}

/// Encodes 8-bit RGB `pixels` as PNG into `out`.
fn encode_png(out: &mut dyn std::io::Write, pixels: &[u8], (width, height): (u32, u32)) -> std::io::Result<()> {
    // One filter for every row: the default (adaptive) tries all five on each row,
    // which was a fifth of the report's time; on figures Paeth alone compresses
    // nearly as well (the report's maps 3 % larger).
    image::codecs::png::PngEncoder::new_with_quality(out, CompressionType::Fast, FilterType::Paeth)
        .write_image(pixels, width, height, image::ColorType::Rgb8)
        .map_err(std::io::Error::other)
}

/// Margin and label-area sizes (px) of [`mm_chart`]: the plotting area is what is left.
const MARGIN: u32 = 10;
const X_LABELS: u32 = 38;
const Y_LABELS: u32 = 52;

/// Widens the shorter of two ranges about its centre so that one unit is as many pixels
/// along x as along y in a `width × height` plotting area: a millimetre is a millimetre
/// both ways, and a round beam is drawn round.
pub fn equal_aspect(
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    (width, height): (u32, u32),
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (w, h) = (f64::from(width.max(1)), f64::from(height.max(1)));
    let (x, y) = (axis_range(x), axis_range(y));
    let (xs, ys) = ((x.end - x.start).abs().max(1e-9), (y.end - y.start).abs().max(1e-9));
    let per_pixel = (xs / w).max(ys / h);
    let widen = |r: std::ops::Range<f64>, span: f64| {
        let centre = (r.start + r.end) / 2.0;
        (centre - span / 2.0)..(centre + span / 2.0)
    };
    (widen(x, per_pixel * w), widen(y, per_pixel * h))
}

/// A chart with axes in millimetres of the mapper frame, north (+y) up, at equal scale on
/// both axes (the ranges given are widened to fit the area): titled, mesh-free, labelled.
pub fn mm_chart<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> std::result::Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let titled = area.titled(title, (FONT, TITLE_SIZE)).map_err(drawing_error)?;
    let (width, height) = titled.dim_in_pixel();
    let plotting = (width.saturating_sub(2 * MARGIN + Y_LABELS), height.saturating_sub(2 * MARGIN + X_LABELS));
    let (x, y) = equal_aspect(x, y, plotting);
    // The titled area borrows from `area`, so the chart is built on `area` with the title's
    // height as its top margin instead.
    let title_height = area.dim_in_pixel().1 - height;
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .margin_top(MARGIN + title_height)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(x, y)
        .map_err(drawing_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (mm)")
        .y_desc("y (mm)")
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, LABEL_SIZE))
        .draw()
        .map_err(drawing_error)?;
    Ok(chart)
}

/// Converts any drawing error into the string `render_png` callbacks return.
pub fn drawing_error<E: std::fmt::Display>(error: E) -> String {
    error.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_have_no_spurious_decimals() {
        assert_eq!(tick(900.0), "900");
        assert_eq!(tick(-0.0), "0");
        assert_eq!(tick(-1e-17), "0");
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(-12.5), "-12.5");
        assert_eq!(tick(1.0 / 3.0), "0.3333");
        assert_eq!(tick(f64::NAN), "");
    }

    #[test]
    fn the_diverging_map_is_white_at_zero_and_symmetric() {
        assert_eq!(diverging(0.0, 5.0), RGBColor(255, 255, 255));
        for v in [0.5, 2.0, 5.0, 9.0] {
            let (p, n) = (diverging(v, 5.0), diverging(-v, 5.0));
            // Red above, blue below, each the same share of the way from white to its end
            // colour (178, 24, 43) or (33, 102, 172).
            assert!(p.0 > p.2 && n.2 > n.0, "{v}: {p:?} {n:?}");
            let (up, down) = ((255.0 - f64::from(p.1)) / 231.0, (255.0 - f64::from(n.0)) / 222.0);
            assert!((up - down).abs() < 0.01 && (up - (v / 5.0).min(1.0)).abs() < 0.01, "{v}: {p:?} {n:?}");
        }
        assert_eq!(diverging(9.0, 5.0), diverging(5.0, 5.0));
        assert_eq!(diverging(f64::NAN, 5.0), NO_VALUE);
        assert_eq!(ColourScale::Diverging(5.0).range(), (-5.0, 5.0));
    }

    #[test]
    fn ellipses_have_their_axes() {
        let points = ellipse((1.0, 2.0), (4.0, 2.0), std::f64::consts::FRAC_PI_2);
        let far = points.iter().map(|p| (p.0 - 1.0).hypot(p.1 - 2.0)).fold(0.0f64, f64::max);
        assert!((far - 2.0).abs() < 1e-12);
        // The major axis along +y at θ = 90°.
        assert!((points[0].0 - 1.0).abs() < 1e-12 && (points[0].1 - 4.0).abs() < 1e-12, "{:?}", points[0]);
    }

    #[test]
    fn non_finite_values_and_ranges_draw_instead_of_panicking() {
        assert_eq!(colour(f64::NAN, 0.0, 1.0), NO_VALUE);
        assert_eq!(colour(f64::INFINITY, 0.0, 1.0), NO_VALUE);
        // A scale that is not a range gives one colour, the middle of the map.
        let middle = colour(0.5, 0.0, 1.0);
        for (lo, hi) in [(f64::NAN, 1.0), (0.0, f64::INFINITY), (1.0, 1.0), (2.0, 1.0)] {
            assert_eq!(colour(0.3, lo, hi), middle, "{lo}..{hi}");
        }
        // Values beyond the scale take its end colours.
        assert_eq!(colour(-5.0, 0.0, 1.0), colour(0.0, 0.0, 1.0));
        assert_eq!(axis_range(f64::NAN..f64::NAN), 0.0..1.0);
        assert_eq!(axis_range(2.0..f64::INFINITY), 2.0..3.0);
        assert_eq!(axis_range(-1e308..5.0), 4.0..5.0);
        let empty = axis_range(3.0..3.0);
        assert!(empty.start < 3.0 && empty.end > 3.0);
        // A whole figure of such values: an mm chart with NaN and infinite ranges, cells
        // coloured from NaN, points at ±∞ — drawn, not a panic.
        let png = draw_png(Path::new("nan.png"), (300, 200), |root| {
            let mut chart = mm_chart(root, "NaN", f64::NAN..f64::INFINITY, -f64::INFINITY..1e308)?;
            let cells = [f64::NAN, 1.0, f64::INFINITY]
                .map(|v| Rectangle::new([(0.0, 0.0), (1.0, 1.0)], colour(v, v, 2.0).filled()));
            chart.draw_series(cells).map_err(drawing_error)?;
            chart.draw_series([Circle::new((f64::INFINITY, f64::NAN), 3, BLACK.filled())]).map_err(drawing_error)?;
            Ok(())
        })
        .unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
