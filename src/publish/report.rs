//! The alignment report: `report.md` and a self-contained `report.html` (the map panel
//! embedded), with the run summary, the fit-versus-prediction table and diagnosis
//! sentences that quote the numbers behind them.

use std::fmt::Write as _;
use std::path::Path;

use base64::Engine as _;

use crate::beam::fit::FitStatus;
use crate::beam::results::{FeedResult, MirrorSummary};
use crate::csvio::write_atomically;
use crate::error::Result;
use crate::publish::review::{mean_exponent, BandSeries};
use crate::reduce::products::{InputFile, Provenance, ReductionPaths};
use crate::rundir::{read_run_log, utc_string, RunMeta};

/// What the report says about the run and the reduction.
#[derive(Debug, Clone, Default)]
pub struct ReportContext {
    pub mirror: String,
    pub plan: String,
    pub run_dir: String,
    pub start: Option<f64>,
    pub end: Option<f64>,
    pub dwells: usize,
    pub channels_used: Option<u64>,
    pub channels_flagged: String,
    pub clock_offset: Option<f64>,
    /// 68 % interval of an estimated clock offset (s); none when it was given.
    pub clock_offset_interval: Option<(f64, f64)>,
    /// Whether the offset was searched for (not given).
    pub clock_offset_estimated: bool,
    /// The run's (median) chop frequency (Hz).
    pub chop_hz: Option<f64>,
    /// What the tie-point drift test found and applied, and whether the tie point was too
    /// faint to constrain a 1 % drift.
    pub drift: Option<String>,
    pub drift_unconstrained: bool,
    /// Warnings for channels that see their beam away from their feed's.
    pub misassigned: Vec<String>,
    /// Every emitter group any dwell lit (bitmask; 0 when the run is unknown).
    pub sources: u8,
    /// The reduction's inputs with their SHA-256, paths relative to its folder.
    pub inputs: Vec<InputFile>,
}

impl ReportContext {
    /// Gathers what is known from a run directory (given, or the one the reduction read)
    /// and the reduction's provenance. Missing pieces stay empty: a report is still useful.
    pub fn gather(run: Option<&Path>, provenance: Option<&Provenance>, folder: &Path) -> ReportContext {
        let mut context = ReportContext::default();
        if let Some(p) = provenance {
            context.inputs = p.inputs_from(folder);
            let results = &p.results;
            context.channels_used = Some(results.channels_used as u64);
            context.channels_flagged = serde_json::to_string(&results.channels_flagged).unwrap_or_default();
            context.clock_offset = Some(results.clock_offset_s);
            context.clock_offset_interval = results.clock_offset_interval_s.map(|[low, high]| (low, high));
            context.clock_offset_estimated = p.parameters.clock_offset.starts_with("auto");
            context.drift = results.drift.as_ref().map(|d| d.verdict.clone());
            context.drift_unconstrained = results.drift.as_ref().is_some_and(|d| d.too_faint());
            context.misassigned = results.misassigned_channels.iter().map(|m| m.warning()).collect();
        }
        let run = run.map(Path::to_path_buf).or_else(|| provenance.and_then(Provenance::run_dir));
        if let Some(run) = run {
            context.run_dir = run.display().to_string();
            if let Ok(log) = read_run_log(&run) {
                context.dwells = log.dwells.len();
                context.start = log.dwells.iter().map(|d| d.t_start).reduce(f64::min);
                context.end = log.dwells.iter().map(|d| d.t_end).reduce(f64::max);
                context.sources = log.dwells.iter().fold(0, |lit, d| lit | d.sources);
                let mut rates: Vec<f64> = log.dwells.iter().map(|d| d.chop.hz).collect();
                rates.sort_by(f64::total_cmp);
                context.chop_hz = rates.get(rates.len() / 2).copied();
            }
            if let Ok(meta) = RunMeta::read(&run) {
                context.mirror = meta.geometry;
                context.plan = meta.plan_path;
            }
        }
        context
    }
}

/// Diagnosis sentences from the per-mirror summary.
pub fn diagnose(summary: Option<&MirrorSummary>, results: &[FeedResult]) -> Vec<String> {
    let mut sentences = Vec::new();
    let failed: Vec<String> = results
        .iter()
        .filter(|r| r.fit.status != FitStatus::Converged)
        .map(|r| format!("feed {} pol {} ({})", r.feed, r.pol, r.fit.status))
        .collect();
    if !failed.is_empty() {
        sentences.push(format!("{} maps gave no usable fit: {}.", failed.len(), failed.join(", ")));
    }
    let Some(s) = summary else {
        sentences.push("No prediction was given (or no fit converged), so there is nothing to compare.".into());
        return sentences;
    };
    let n = s.beams as f64;
    let (mx, my) = (s.mean_offset.x * 1e3, s.mean_offset.y * 1e3);
    let (ex, ey) = (s.offset_spread.x * 1e3 / n.sqrt(), s.offset_spread.y * 1e3 / n.sqrt());
    let significant = |m: f64, e: f64| m.abs() > 1.0 && m.abs() > 3.0 * e.max(1e-6);
    if significant(mx, ex) || significant(my, ey) {
        sentences.push(format!(
            "The beams land on average ({mx:+.1}, {my:+.1}) mm from the prediction (spread {:.1}, {:.1} mm over {} beams): a common shift like this points at frame registration or mirror alignment.",
            s.offset_spread.x * 1e3, s.offset_spread.y * 1e3, s.beams
        ));
    } else {
        sentences.push(format!(
            "The mean offset from the prediction, ({mx:+.1}, {my:+.1}) mm ± ({ex:.1}, {ey:.1}) mm, is consistent with no common shift."
        ));
    }
    let ratio_error = s.fwhm_ratio_spread / n.sqrt();
    if (s.mean_fwhm_ratio - 1.0).abs() > 3.0 * ratio_error.max(1e-6) && (s.mean_fwhm_ratio - 1.0).abs() > 0.02 {
        let size = if s.mean_fwhm_ratio < 1.0 { "smaller" } else { "larger" };
        sentences.push(format!(
            "The beams are on average {size} than predicted (FWHM ratio {:.3} ± {:.3}): a common scale points at focus, e.g. an axial offset of the feedhorns.",
            s.mean_fwhm_ratio, ratio_error
        ));
    } else {
        sentences.push(format!(
            "The beam sizes agree with the prediction (FWHM ratio {:.3} ± {:.3}).",
            s.mean_fwhm_ratio, ratio_error
        ));
    }
    sentences
}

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

/// Widest 68 % clock-offset interval trusted, as a fraction of the chop period: beyond it
/// the lock-in's phase is uncertain by more than ±0.08 rad, ~0.3 % of amplitude lost and,
/// worse, the offset the data chose is not pinned down.
const CLOCK_INTERVAL_PERIODS: f64 = 0.025;

/// What a reader must know before trusting a reduction's numbers: most maps without a
/// fit (judged by the signal, not by how much of the timestreams the run covers — an
/// archive holds the whole night), and a clock offset the data barely constrain.
pub fn warnings(results: &[FeedResult], context: &ReportContext) -> Vec<String> {
    let mut warnings = Vec::new();
    let converged = results.iter().filter(|r| r.fit.status == FitStatus::Converged).count();
    if !results.is_empty() && converged * 2 < results.len() {
        warnings.push(format!(
            "only {converged} of {} maps detected the source and gave a converged fit: most often the run directory does not belong to these timestreams (other chop windows), or the emitters were not seen",
            results.len()
        ));
    }
    if let (true, Some(hz)) = (context.clock_offset_estimated, context.chop_hz) {
        let period = 1.0 / hz;
        match context.clock_offset_interval {
            None => warnings.push(
                "the clock offset could not be estimated from the data (no channel pinned a phase): the maps use the search's best guess".into(),
            ),
            Some((low, high)) if (high - low) / 2.0 > CLOCK_INTERVAL_PERIODS * period => warnings.push(format!(
                "the clock offset is poorly constrained: its 68 % interval spans {:.1} ms, {:.1} % of the {:.2} s chop period (give --clock-offset if it is known)",
                (high - low) * 1e3,
                (high - low) / period * 100.0,
                period
            )),
            Some(_) => {}
        }
    }
    if let (true, Some(verdict)) = (context.drift_unconstrained, &context.drift) {
        warnings.push(format!("drift: {verdict}"));
    }
    warnings.extend(context.misassigned.iter().cloned());
    warnings
}

/// The table of beam sizes per band: each beam's co-add size, its band sizes (up to
/// eight bands as columns) and the exponent α of FWHM ∝ ν^α.
fn band_table(series: &[BandSeries<'_>]) -> String {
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
    pub bands: &'a [BandSeries<'a>],
    pub warnings: &'a [String],
}

/// Writes `report.md` and `report.html` into `out` (the figures must already exist there).
pub fn write_report(out: &Path, context: &ReportContext, sections: ReportSections<'_>) -> Result<String> {
    let ReportSections { results, summary, bands, warnings } = sections;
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
    for sentence in diagnose(summary, results) {
        let _ = writeln!(md, "- {sentence}");
    }
    let paths = ReductionPaths::new(out);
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
