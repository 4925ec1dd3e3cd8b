//! The alignment report: `report.md` and a self-contained `report.html` (the map panel
//! embedded), with the run summary, the fit-versus-prediction table and diagnosis
//! sentences that quote the numbers behind them.

use std::fmt::Write as _;
use std::path::Path;

use base64::Engine as _;

use crate::assess::{mean_exponent, Assessment, BandSeries, ReportContext};
use crate::beam::results::{FeedResult, MirrorSummary};
use crate::csvio::write_atomically;
use crate::error::Result;
use crate::reduce::products::ReductionPaths;
use crate::rundir::utc_string;

fn table(results: &[FeedResult]) -> String {
    let mut text = String::from(
        "| feed | pol | status | x0 (mm) | y0 (mm) | FWHM major (mm) | FWHM minor (mm) | θ (°) | dx (mm) | dy (mm) | dx/σ | dy/σ | FWHM ratio maj / min | ratio Δ/σ maj / min | Δθ (°) | compared at |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let f = &r.fit;
        let b = &f.beam;
        let _ = write!(
            text,
            "| {} | {} | {} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.1} ± {:.1} | {:.1} ± {:.1} | {} |",
            r.feed,
            r.pol,
            f.status,
            b.center.x * 1e3,
            f.x0_err * 1e3,
            b.center.y * 1e3,
            f.y0_err * 1e3,
            b.fwhm_major * 1e3,
            f.fwhm_major_err * 1e3,
            b.fwhm_minor * 1e3,
            f.fwhm_minor_err * 1e3,
            if b.theta.is_finite() {
                format!("{:.1} ± {:.1}", b.theta.to_degrees(), f.theta_err.to_degrees())
            } else {
                "round".into()
            }
        );
        match r.comparison() {
            Some(c) => {
                let angle = if c.theta_diff.is_finite() {
                    format!("{:+.1} ({:+.1}σ)", c.theta_diff.to_degrees(), c.theta_diff_sig)
                } else {
                    "round".into()
                };
                // The frequency of the prediction compared with: a co-add's is its
                // effective frequency; a frequency-independent prediction has none.
                let at = r.predicted_freq_ghz.map_or_else(|| "all ν".to_string(), |f| format!("{f:.1} GHz"));
                let _ = writeln!(
                    text,
                    " {:+.2} | {:+.2} | {:+.1} | {:+.1} | {:.3} / {:.3} | {:+.1} / {:+.1} | {angle} | {at} |",
                    c.offset.x * 1e3,
                    c.offset.y * 1e3,
                    c.offset_sig.x,
                    c.offset_sig.y,
                    c.fwhm_major_ratio,
                    c.fwhm_minor_ratio,
                    c.fwhm_major_sig,
                    c.fwhm_minor_sig,
                );
            }
            None => text.push_str(" | | | | | | | |\n"),
        }
    }
    text
}

/// The table of beam sizes per band: each beam's co-add size, its band sizes (up to
/// eight bands as columns) and the exponent α of FWHM ∝ ν^α.
fn band_table(series: &[BandSeries]) -> String {
    let mut frequencies: Vec<f64> = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
    frequencies.sort_by(f64::total_cmp);
    frequencies.dedup();
    let columns = if frequencies.len() <= 8 { frequencies.as_slice() } else { &[] };
    let mut text = String::from("Sizes are √(FWHM_maj·FWHM_min) in mm, ±1σ, of the co-add of every spectral channel and of each band (by its nominal centre frequency); diffraction predicts α = −1.\n\n| feed | pol | co-add |");
    for f in columns {
        let _ = write!(text, " {f:.0} GHz |");
    }
    text.push_str(" α | bands |\n|---|---|---|");
    text.push_str(&"---|".repeat(columns.len() + 2));
    text.push('\n');
    for s in series {
        let (size, sigma) = s.coadd.fit.size_with_error();
        let _ = write!(text, "| {} | {} | {:.2} ± {:.2} |", s.coadd.feed, s.coadd.pol, size * 1e3, sigma * 1e3);
        for f in columns {
            match s.points.iter().find(|p| p.0 == *f) {
                Some(&(_, v, e)) => {
                    let _ = write!(text, " {:.2} ± {:.2} |", v * 1e3, e * 1e3);
                }
                None => text.push_str(" — |"),
            }
        }
        match s.exponent {
            Some((a, e, n)) => {
                let _ = writeln!(text, " {a:.3} ± {e:.3} | {n} |");
            }
            None => {
                let _ = writeln!(text, " n/a | {} |", s.points.len());
            }
        }
    }
    if let Some((mean, error, beams)) = mean_exponent(series) {
        let verdict = if (mean + 1.0).abs() <= 3.0 * error.max(0.01) {
            "consistent with diffraction (α = −1)"
        } else {
            "not the scaling diffraction predicts (α = −1): the beams are not set by the aperture alone"
        };
        let _ = writeln!(
            text,
            "\nOver {beams} beams the sizes scale as ν^α with α = {mean:.3} ± {error:.3} (inverse-variance mean): {verdict}."
        );
    }
    text
}

/// What the report says beyond the run: the fits, the mirror's summary, the beams across
/// the band and the warnings.
#[derive(Clone, Copy)]
pub struct ReportSections<'a> {
    pub results: &'a [FeedResult],
    pub summary: Option<&'a MirrorSummary>,
    pub assessment: &'a Assessment,
}

/// Writes `report.md` and `report.html` into `out` (the figures must already exist there).
pub fn write_report(out: &Path, context: &ReportContext, sections: ReportSections<'_>) -> Result<String> {
    let ReportSections { results, summary: _, assessment } = sections;
    let (bands, warnings) = (&assessment.bands, &assessment.warnings);
    let duration = context.start.zip(context.end).map(|(a, b)| b - a);
    let mut md = format!(
        "# hotspot alignment report: {}\n\n## Run\n\n",
        if context.mirror.is_empty() { "mirror" } else { &context.mirror }
    );
    if !warnings.is_empty() {
        md.push_str("**Warnings**\n\n");
        for w in warnings {
            let _ = writeln!(md, "- **{w}**");
        }
        md.push('\n');
    }
    let _ = writeln!(md, "- mirror: {}", if context.mirror.is_empty() { "unknown" } else { &context.mirror });
    let _ = writeln!(md, "- plan: {}", if context.plan.is_empty() { "unknown" } else { &context.plan });
    let _ = writeln!(md, "- run directory: {}", context.run_dir);
    if let (Some(a), Some(b)) = (context.start, context.end) {
        let _ = writeln!(
            md,
            "- first dwell {} UTC, last {} UTC ({:.1} min)",
            utc_string(a),
            utc_string(b),
            duration.unwrap_or(0.0) / 60.0
        );
    }
    let _ = writeln!(md, "- dwells: {}", context.dwells);
    if let Some(n) = context.channels_used {
        let _ = writeln!(md, "- channels used: {n}; flagged: {}", context.channels_flagged);
    }
    if let Some(o) = context.clock_offset {
        let _ = writeln!(md, "- clock offset (detector − mapper): {:+.1} ms", o * 1e3);
    }
    if let Some(verdict) = &context.drift {
        let _ = writeln!(md, "- drift: {verdict}");
    }
    md.push_str("\n## Fits versus prediction\n\nConvention: FWHM major ≥ minor; θ = major axis from +x toward +y in [0°, 180°); dx, dy = measured − predicted.\n\n");
    md.push_str(&table(results));
    md.push_str("\n## Diagnosis\n\n");
    for sentence in &assessment.diagnosis {
        let _ = writeln!(md, "- {sentence}");
    }
    let paths = ReductionPaths::new(out);
    if let Some(solution) = &assessment.alignment {
        let mirror = if context.mirror.is_empty() { "the mirror" } else { &context.mirror };
        md.push('\n');
        md.push_str(&crate::publish::alignment::markdown(solution, mirror, "##"));
        md.push_str(
            "\n![measured and solved offsets and sizes per feed, and the pulls left](alignment/alignment.png)\n",
        );
    }
    if paths.alignment().exists() {
        md.push_str("\n## Alignment\n\n![offsets and FWHM ratios per feed](maps/alignment.png)\n");
    }
    if !bands.is_empty() {
        md.push_str("\n## Beams across the band\n\n");
        md.push_str(&band_table(bands));
        if paths.band_sizes().exists() {
            md.push_str("\n![beam size against frequency](maps/band_sizes.png)\n");
        }
    }
    md.push_str("\n## Maps\n\n![all maps](maps/panel.png)\n");
    write_atomically(&paths.report_md(), |w| w.write_all(md.as_bytes()))?;

    // Self-contained: the figures travel inside the page.
    let mut body = markdown_to_html(&md);
    let figures = [
        ("maps/panel.png", paths.panel()),
        ("maps/alignment.png", paths.alignment()),
        ("alignment/alignment.png", paths.dir.join("alignment/alignment.png")),
        ("maps/band_sizes.png", paths.band_sizes()),
    ];
    for (name, file) in figures {
        let image = base64::engine::general_purpose::STANDARD.encode(std::fs::read(file).unwrap_or_default());
        body = body.replace(&format!("src=\"{name}\""), &format!("src=\"data:image/png;base64,{image}\""));
    }
    let html = format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>hotspot alignment report</title><style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto}}table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 6px;text-align:right}}img{{max-width:100%}}</style></head><body>\n{body}</body></html>\n"
    );
    write_atomically(&paths.report_html(), |w| w.write_all(html.as_bytes()))?;
    Ok(md)
}

/// Markdown to HTML (tables on).
fn markdown_to_html(md: &str) -> String {
    let parser = pulldown_cmark::Parser::new_ext(md, pulldown_cmark::Options::ENABLE_TABLES);
    let mut html = String::new();
    pulldown_cmark::html::push_html(&mut html, parser);
    html
}
