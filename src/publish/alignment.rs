//! The alignment solution rendered: `alignment.md` (what to move and by how much, the
//! parameter table, the degeneracies, the per-beam residuals) and `alignment.png` (measured
//! and solved-model offsets and sizes per feed, and what the model leaves).

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use crate::align::solve::BeamResidual;
use crate::align::{Dof, Solution};
use crate::csvio::write_atomically;
use crate::error::Result;
use crate::plot::{drawing_error, mm_chart, render_png, FONT};
use crate::publish::review::{feed_panel, FeedPanel};

/// `alignment.md`.
pub fn write_markdown(path: &Path, solution: &Solution, mirror: &str) -> Result<String> {
    let text = markdown(solution, mirror, "#");
    write_atomically(path, |w| w.write_all(text.as_bytes()))?;
    Ok(text)
}

/// The solution as Markdown, headings from `level` (e.g. "##" inside a report).
pub fn markdown(solution: &Solution, mirror: &str, level: &str) -> String {
    let mut md = format!("{level} Alignment solution: {mirror}\n\n");
    for sentence in solution.sentences(mirror) {
        let _ = writeln!(md, "- {sentence}");
    }
    let _ = writeln!(
        md,
        "\n{level}# Parameters\n\nSI values in `alignment.json`; here in mm and degrees, ±1σ. Conventions: dz along the source plane's chief ray, positive toward the mirror; dx, dy across it; rotation, tilt_x, tilt_y right-handed about the source plane's z, x, y; mapper_dx, mapper_dy, mapper_rotation move where the mapper sees the model's beams (counter-clockwise).\n\n| parameter | value | σ | unit |\n|---|---|---|---|"
    );
    for p in &solution.parameters {
        let dof = Dof::parse(&p.name);
        let shown = |v: Option<f64>| match (v, dof) {
            (Some(v), Some(d)) => format!("{:+.3}", d.display(v).0),
            _ => "not determined".into(),
        };
        let unit = dof.map_or("", |d| d.display(0.0).1);
        let _ = writeln!(md, "| {} | {} | {} | {unit} |", p.name, shown(p.value), shown(p.sigma).replace('+', ""));
    }
    if !solution.correlation.names.is_empty() {
        let _ = writeln!(md, "\n{level}# Correlations\n\n| | {} |", solution.correlation.names.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(solution.correlation.names.len()));
        for (name, row) in solution.correlation.names.iter().zip(&solution.correlation.matrix) {
            let cells: Vec<String> = row.iter().map(|c| format!("{c:+.2}")).collect();
            let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
        }
    }
    let _ = writeln!(
        md,
        "\n{level}# Per beam: measured, predicted (nominal) and solved model\n\nCentres and FWHMs in mm, θ in degrees; pull = (measured − model)/σ.\n\n| feed | pol | quantity | measured | σ | predicted | model | pull |\n|---|---|---|---|---|---|---|---|"
    );
    for b in &solution.beams {
        for o in &b.observables {
            let scale = if o.name == "theta_rad" { 180.0 / std::f64::consts::PI } else { 1e3 };
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:+.2} |",
                b.feed,
                b.pol,
                o.name.trim_end_matches("_m").trim_end_matches("_rad"),
                o.measured * scale,
                o.sigma * scale,
                o.predicted * scale,
                o.model * scale,
                o.pull
            );
        }
    }
    if !solution.unused.is_empty() {
        let _ = writeln!(md, "\nLeft out: {}.", solution.unused.join("; "));
    }
    md
}

/// Each beam's size (geometric mean of the axes) from its observables.
fn size_of(b: &BeamResidual, pick: impl Fn(&crate::align::solve::Observable) -> f64) -> Option<(f64, f64)> {
    let get = |name: &str| b.observables.iter().find(|o| o.name == name);
    if let Some(size) = get("fwhm_size_m") {
        return Some((pick(size), size.sigma));
    }
    let (major, minor) = (get("fwhm_major_m")?, get("fwhm_minor_m")?);
    let size = (pick(major) * pick(minor)).sqrt();
    let relative = (major.sigma / major.measured).hypot(minor.sigma / minor.measured) / 2.0;
    Some((size, size * relative))
}

/// `alignment.png`: left, the offsets from the nominal prediction on the mirror — measured
/// (black, with its 1σ ellipse's axes as bars) and the solved model (orange), magnified so
/// the longest arrow stays within the beams' spacing; middle, size ratio to the nominal
/// prediction per feed, measured and model; right, the pulls the solution leaves.
pub fn plot_solution(path: &Path, solution: &Solution, mirror: &str) -> Result<()> {
    let value = |b: &BeamResidual, name: &str, pick: fn(&crate::align::solve::Observable) -> f64| {
        b.observables.iter().find(|o| o.name == name).map(pick)
    };
    let beams: Vec<&BeamResidual> =
        solution.beams.iter().filter(|b| value(b, "x0_m", |o| o.predicted).is_some()).collect();
    let centre = |b: &BeamResidual| {
        (value(b, "x0_m", |o| o.predicted).unwrap_or(0.0) * 1e3, value(b, "y0_m", |o| o.predicted).unwrap_or(0.0) * 1e3)
    };
    let offsets = |b: &BeamResidual, pick: fn(&crate::align::solve::Observable) -> f64| {
        let (x, y) = (value(b, "x0_m", pick).unwrap_or(0.0), value(b, "y0_m", pick).unwrap_or(0.0));
        let (px, py) =
            (value(b, "x0_m", |o| o.predicted).unwrap_or(0.0), value(b, "y0_m", |o| o.predicted).unwrap_or(0.0));
        ((x - px) * 1e3, (y - py) * 1e3)
    };
    let centres: Vec<(f64, f64)> = beams.iter().map(|b| centre(b)).collect();
    let (mut x0, mut x1, mut y0, mut y1) = centres
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, c, d), &(x, y)| {
            (a.min(x), b.max(x), c.min(y), d.max(y))
        });
    // The closest pair of beams sets how long an arrow may be without crossing a neighbour.
    let mut spacing = f64::INFINITY;
    for (i, a) in centres.iter().enumerate() {
        for b in &centres[i + 1..] {
            let d = (a.0 - b.0).hypot(a.1 - b.1);
            if d > 1e-3 {
                spacing = spacing.min(d);
            }
        }
    }
    let field = (x1 - x0).max(y1 - y0).max(40.0);
    if !spacing.is_finite() {
        spacing = field / 4.0;
    }
    let pad = spacing.max(field * 0.15);
    (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let longest = beams
        .iter()
        .flat_map(|b| [offsets(b, |o| o.measured), offsets(b, |o| o.model)])
        .map(|(dx, dy)| dx.hypot(dy))
        .fold(0.0, f64::max);
    let gain = if longest > 0.0 { 0.8 * spacing / longest } else { 1.0 };
    let measured_colour = RGBColor(30, 30, 30);
    let model_colour = RGBColor(230, 120, 0);
    render_png(path, (1800, 600), |root| {
        let (left, rest) = root.split_horizontally(640);
        let (middle, right) = rest.split_horizontally(580);
        let title = format!("{mirror}: offsets from nominal ×{gain:.0} (black measured, orange solved)");
        let mut chart = mm_chart(&left, &title, x0..x1, y0..y1)?;
        for (b, &(x, y)) in beams.iter().zip(&centres) {
            let (mx, my) = offsets(b, |o| o.measured);
            let (sx, sy) = offsets(b, |o| o.model);
            for ((dx, dy), colour, width) in [((mx, my), measured_colour, 2), ((sx, sy), model_colour, 3)] {
                let tip = (x + dx * gain, y + dy * gain);
                chart.draw_series(LineSeries::new([(x, y), tip], colour.stroke_width(width))).map_err(drawing_error)?;
                chart.draw_series(std::iter::once(Circle::new(tip, 3, colour.filled()))).map_err(drawing_error)?;
            }
            // The measurement's 1σ as bars through the measured tip (magnified alike).
            let (ex, ey) = (
                value(b, "x0_m", |o| o.sigma).unwrap_or(0.0) * 1e3,
                value(b, "y0_m", |o| o.sigma).unwrap_or(0.0) * 1e3,
            );
            let tip = (x + mx * gain, y + my * gain);
            for bar in [
                [(tip.0 - ex * gain, tip.1), (tip.0 + ex * gain, tip.1)],
                [(tip.0, tip.1 - ey * gain), (tip.0, tip.1 + ey * gain)],
            ] {
                chart.draw_series(LineSeries::new(bar, measured_colour.stroke_width(1))).map_err(drawing_error)?;
            }
            chart.draw_series(std::iter::once(Circle::new((x, y), 2, BLUE.filled()))).map_err(drawing_error)?;
            let label =
                Text::new(format!("{}", b.feed), (x + spacing * 0.08, y - spacing * 0.12), (FONT, 12).into_font());
            chart.draw_series(std::iter::once(label)).map_err(drawing_error)?;
        }
        // A reference arrow: 1 mm at the same magnification, in the lower-left corner.
        let (rx, ry) = (x0 + pad * 0.3, y0 + pad * 0.3);
        chart
            .draw_series(LineSeries::new([(rx, ry), (rx + gain, ry)], measured_colour.stroke_width(2)))
            .map_err(drawing_error)?;
        chart
            .draw_series(std::iter::once(Text::new("1 mm", (rx, ry + pad * 0.12), (FONT, 12).into_font())))
            .map_err(drawing_error)?;

        let ratio = |b: &BeamResidual, pick: fn(&crate::align::solve::Observable) -> f64| {
            let (size, sigma) = size_of(b, pick)?;
            let (nominal, _) = size_of(b, |o| o.predicted)?;
            Some((size / nominal, sigma / nominal))
        };
        let mut sizes: Vec<(u32, u32, f64, f64)> = Vec::new();
        let mut models: Vec<(u32, u32, f64, f64)> = Vec::new();
        for b in &beams {
            if let (Some(m), Some(s)) = (ratio(b, |o| o.measured), ratio(b, |o| o.model)) {
                sizes.push((b.feed, 0, m.0, m.1));
                models.push((b.feed, 1, s.0, f64::NAN));
            }
        }
        let panel = FeedPanel {
            caption: "beam size ÷ nominal: measured ±1σ (black), solved (orange)",
            y_desc: "geometric-mean FWHM ÷ nominal",
            reference: 1.0,
            shown: (1.0, 1.0),
            margin: (0.15, 0.01),
        };
        let all: Vec<(u32, u32, f64, f64)> = sizes.iter().chain(&models).copied().collect();
        feed_panel(
            &middle,
            &panel,
            &all,
            |_, side| {
                if side == 0 {
                    measured_colour.to_rgba()
                } else {
                    model_colour.to_rgba()
                }
            },
        )?;
        let pulls: Vec<(u32, u32, f64, f64)> =
            beams.iter().flat_map(|b| b.observables.iter().map(move |o| (b.feed, 2, o.pull, f64::NAN))).collect();
        let panel = FeedPanel {
            caption: "left by the solution: (measured − model)/σ",
            y_desc: "pull (σ)",
            reference: 0.0,
            shown: (-2.0, 2.0),
            margin: (0.1, 0.2),
        };
        feed_panel(&right, &panel, &pulls, |_, _| RGBColor(44, 100, 160).to_rgba())
    })
}
