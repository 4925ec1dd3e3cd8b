//! PNG of a workspace map: reachable and wrench-feasible cells, frame and mirror outlines.

use std::path::Path;

use plotters::prelude::*;

use crate::error::Result;
use crate::geometry::Geometry;
use crate::plot::{drawing_error, mm_chart, render_png, FONT};
use crate::workspace::WorkspaceMap;

const FEASIBLE: RGBColor = RGBColor(46, 139, 87);
const REACHABLE_ONLY: RGBColor = RGBColor(230, 145, 56);
const UNREACHABLE: RGBColor = RGBColor(215, 215, 215);

/// Draws the map in millimetres with a legend.
pub fn plot_workspace(path: &Path, geometry: &Geometry, map: &WorkspaceMap) -> Result<()> {
    let mm = |v: f64| v * 1e3;
    // The axes hold the map, the frame's eyelets and the mirror's envelope (which may lie
    // beyond the map), and below them a band for the legend, clear of every eyelet.
    let mut points: Vec<(f64, f64)> = vec![
        (mm(map.xs[0]), mm(map.ys[0])),
        (mm(*map.xs.last().unwrap_or(&map.xs[0])), mm(*map.ys.last().unwrap_or(&map.ys[0]))),
    ];
    points.extend(geometry.frame_ring().iter().map(|p| (mm(p.x), mm(p.y))));
    if let Some(mirror) = &geometry.mirror {
        points.extend([(0.0, 0.0), (mm(mirror.width_m), mm(mirror.height_m))]);
    }
    let (x0, x1, y0, y1) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, c, d), &(x, y)| {
            (a.min(x), b.max(x), c.min(y), d.max(y))
        });
    let legend_band = 0.3 * (y1 - y0).max(1.0);
    let y0 = y0 - legend_band;
    let pad = 20.0;
    let aspect = (y1 - y0 + 2.0 * pad) / (x1 - x0 + 2.0 * pad);
    let width = 900u32;
    let height = ((width as f64 - 120.0) * aspect + 140.0) as u32;
    render_png(path, (width, height), |root| {
        let (reachable, feasible) = map.coverage();
        let title = format!(
            "{} workspace: {:.0}% reachable, {:.0}% wrench-feasible",
            geometry.label(),
            reachable * 100.0,
            feasible * 100.0
        );
        let mut chart = mm_chart(root, &title, (x0 - pad)..(x1 + pad), (y0 - pad)..(y1 + pad))?;
        let half = mm(map.step_m) / 2.0;
        let cells = (0..map.ys.len()).flat_map(|iy| (0..map.xs.len()).map(move |ix| (ix, iy))).map(|(ix, iy)| {
            let cell = map.cell(ix, iy);
            let color = if cell.ok() {
                FEASIBLE
            } else if cell.reachable() {
                REACHABLE_ONLY
            } else {
                UNREACHABLE
            };
            let (cx, cy) = (mm(cell.center.x), mm(cell.center.y));
            Rectangle::new([(cx - half, cy - half), (cx + half, cy + half)], color.filled())
        });
        chart.draw_series(cells).map_err(drawing_error)?;
        let mut ring: Vec<(f64, f64)> = geometry.frame_ring().iter().map(|p| (mm(p.x), mm(p.y))).collect();
        ring.push(ring[0]);
        chart
            .draw_series(LineSeries::new(ring, BLACK.stroke_width(2)))
            .map_err(drawing_error)?
            .label("frame eyelets")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK.stroke_width(2)));
        if let Some(mirror) = &geometry.mirror {
            let (w, h) = (mm(mirror.width_m), mm(mirror.height_m));
            let outline = vec![(0.0, 0.0), (w, 0.0), (w, h), (0.0, h), (0.0, 0.0)];
            chart
                .draw_series(LineSeries::new(outline, BLUE.stroke_width(1)))
                .map_err(drawing_error)?
                .label(format!("mirror {} envelope", mirror.name))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLUE));
        }
        for (color, label) in [
            (FEASIBLE, "reachable + wrench-feasible"),
            (REACHABLE_ONLY, "reachable, tensions infeasible"),
            (UNREACHABLE, "unreachable"),
        ] {
            chart
                .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
                .map_err(drawing_error)?
                .label(label)
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled()));
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerMiddle)
            .draw()
            .map_err(drawing_error)?;
        Ok(())
    })
}
