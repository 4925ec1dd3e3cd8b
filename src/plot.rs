//! Rendering plotters drawings to PNG files with an embedded font.
//!
//! Figures are drawn into memory and encoded to a temporary file that is renamed into
//! place, so a failed render never leaves a truncated PNG. The DejaVu Sans font comes
//! from the `dejavu` crate and is registered with plotters once; no system font is read.

use std::path::Path;
use std::sync::Once;

use image::ImageEncoder as _;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::csvio::write_atomically;
use crate::error::{Error, Result};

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
    (width, height): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> std::result::Result<(), String>,
) -> Result<()> {
    register_font();
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
        draw(&root).map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
        root.present().map_err(|e| Error::Runtime(format!("drawing {}: {e}", path.display())))?;
    }
    write_atomically(path, |out| {
        image::codecs::png::PngEncoder::new(out)
            .write_image(&pixels, width, height, image::ColorType::Rgb8)
            .map_err(std::io::Error::other)
    })
}

/// A chart with axes in millimetres of the mapper frame: titled, mesh-free, labelled.
pub fn mm_chart<'a, DB: DrawingBackend + 'a>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> std::result::Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 18))
        .margin(10)
        .x_label_area_size(38)
        .y_label_area_size(52)
        .build_cartesian_2d(x, y)
        .map_err(drawing_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (mm)")
        .y_desc("y (mm)")
        .label_style((FONT, 12))
        .draw()
        .map_err(drawing_error)?;
    Ok(chart)
}

/// Converts any drawing error into the string `render_png` callbacks return.
pub fn drawing_error<E: std::fmt::Display>(error: E) -> String {
    error.to_string()
}
