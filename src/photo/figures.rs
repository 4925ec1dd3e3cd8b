//! The calibration's two figures, as in the paper's appendix: where the corners fell on
//! the sensor (`coverage.png`, the sensor drawn to scale, y down as in the image) and the
//! reprojection residuals (`residuals.png`, equal scale on both axes, the RMS circled).

use std::path::Path;

use plotters::prelude::*;

use crate::error::Result;
use crate::photo::calibrate::Calibration;
use crate::plot::{drawing_error, equal_aspect, render_png, FONT};

/// Detected corners over the sensor, one colour per view.
pub fn plot_coverage(path: &Path, calibration: &Calibration) -> Result<()> {
    let (w, h) = (f64::from(calibration.camera.width), f64::from(calibration.camera.height));
    // Plotting area 930 px wide (margins and labels take 70), as tall as the sensor's aspect
    // asks, plus the caption, margins and labels (about 80 px).
    let plot_height = (930.0 * h / w).round() as u32;
    let size = (1000u32, plot_height + 62);
    render_png(path, size, |root| {
        let title = format!(
            "Corner coverage: {} views, {} corners ({} × {} px sensor)",
            calibration.views.len(),
            calibration.views.iter().map(|v| v.corners).sum::<usize>(),
            w,
            h
        );
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..w, h..0.0)
            .map_err(drawing_error)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("u (px)")
            .y_desc("v (px)")
            .label_style((FONT, 12))
            .draw()
            .map_err(drawing_error)?;
        for (k, view) in calibration.views.iter().enumerate() {
            let colour = Palette99::pick(k).mix(0.8);
            chart
                .draw_series(view.image.iter().map(|p| Circle::new((p.x, p.y), 2, colour.filled())))
                .map_err(drawing_error)?;
        }
        Ok(())
    })
}

/// Reprojection residuals of every corner (px), with a circle at the RMS.
pub fn plot_residuals(path: &Path, calibration: &Calibration) -> Result<()> {
    let all: Vec<(f64, f64)> = calibration.views.iter().flat_map(|v| v.residuals.iter().map(|r| (r.x, r.y))).collect();
    let reach = all.iter().map(|(x, y)| x.abs().max(y.abs())).fold(calibration.rms_px * 1.5, f64::max) * 1.1;
    render_png(path, (760, 800), |root| {
        let title = format!("Reprojection residuals: RMS {:.3} px over {} corners", calibration.rms_px, all.len());
        let (x, y) = equal_aspect(-reach..reach, -reach..reach, (680, 680));
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT, 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(x, y)
            .map_err(drawing_error)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("Δu (px)")
            .y_desc("Δv (px)")
            .label_style((FONT, 12))
            .draw()
            .map_err(drawing_error)?;
        for (k, view) in calibration.views.iter().enumerate() {
            let colour = Palette99::pick(k).mix(0.6);
            chart
                .draw_series(view.residuals.iter().map(|r| Circle::new((r.x, r.y), 2, colour.filled())))
                .map_err(drawing_error)?;
        }
        let rms = calibration.rms_px;
        chart
            .draw_series(std::iter::once(PathElement::new(
                (0..=100)
                    .map(|k| {
                        let a = f64::from(k) / 100.0 * std::f64::consts::TAU;
                        (rms * a.cos(), rms * a.sin())
                    })
                    .collect::<Vec<_>>(),
                BLACK.stroke_width(2),
            )))
            .map_err(drawing_error)?
            .label(format!("RMS {rms:.3} px"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .background_style(WHITE)
            .border_style(BLACK)
            .label_font((FONT, 12))
            .draw()
            .map_err(drawing_error)?;
        Ok(())
    })
}
