//! Beam commands: reduce (the whole pipeline), fit, report, publish and batch, and the
//! one-screen tables they print.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::pipeline::{self, FitSet, PipelineOutcome, ReportOutcome};
use crate::progress::Progress;
use crate::publish::rerun_log::RerunTarget;
use crate::reduce::products::ReductionPaths;
use crate::reduce::{ReduceConfig, ReduceInputs};

/// The one-screen table of fits (and comparison, when predicted).
fn fit_summary(fits: &FitSet, fits_csv: &Path) -> String {
    let (results, summary, predicted) = (&fits.results, fits.summary.as_ref(), fits.predicted);
    let mut text = format!("fitted {} maps -> {}\n", results.len(), fits_csv.display());
    text.push_str("feed pol status        x0 (mm)  y0 (mm)  FWHM maj x min (mm)  theta (deg)");
    if predicted {
        text.push_str("  dx (mm)  dy (mm)  ratio maj/min");
    }
    for r in results {
        let f = &r.fit;
        // What a fit that did not converge stopped at is no measurement: not printed.
        if f.status != crate::beam::fit::FitStatus::Converged {
            text.push_str(&format!(
                "\n{:>4} {:>3} {:<12} {:>8} {:>8}  {:>7}   {:>7}  {:>8}",
                r.feed,
                r.pol,
                f.status.to_string(),
                "—",
                "—",
                "—",
                "—",
                "—"
            ));
            continue;
        }
        text.push_str(&format!(
            "\n{:>4} {:>3} {:<12} {:>8.2} {:>8.2}  {:>7.2} x {:>7.2}  {:>8}",
            r.feed,
            r.pol,
            f.status.to_string(),
            f.beam.center.x * 1e3,
            f.beam.center.y * 1e3,
            f.beam.fwhm_major * 1e3,
            f.beam.fwhm_minor * 1e3,
            // A round beam has no axis: its angle is undefined, not a number to print.
            if f.beam.theta.is_finite() { format!("{:.1}", f.beam.theta.to_degrees()) } else { "n/a".into() }
        ));
        if let Some(c) = r.comparison() {
            text.push_str(&format!(
                "  {:>+7.2}  {:>+7.2}  {:.3}/{:.3}",
                c.offset.x * 1e3,
                c.offset.y * 1e3,
                c.fwhm_major_ratio,
                c.fwhm_minor_ratio
            ));
        }
    }
    if let Some(s) = summary {
        text.push_str(&format!(
            "\nmirror: mean offset ({:+.2}, {:+.2}) mm, spread ({:.2}, {:.2}) mm over {} beams; mean FWHM ratio {:.3} (spread {:.3})",
            s.mean_offset.x * 1e3,
            s.mean_offset.y * 1e3,
            s.offset_spread.x * 1e3,
            s.offset_spread.y * 1e3,
            s.beams,
            s.mean_fwhm_ratio,
            s.fwhm_ratio_spread
        ));
    }
    text
}

/// One line on the spectral bands, when there are any: how many, and how the beams'
/// sizes scale with frequency.
fn band_summary(fits: &FitSet, assessment: &crate::assess::Assessment) -> String {
    if fits.bands.is_empty() {
        return String::new();
    }
    let mut bands: Vec<(u32, f64)> =
        fits.bands.iter().filter_map(|r| r.band.map(|b| (b.index, b.frequency_ghz))).collect();
    bands.sort_by_key(|b| b.0);
    bands.dedup_by_key(|b| b.0);
    let centres: Vec<String> = bands.iter().map(|b| format!("{:.0}", b.1)).collect();
    let scaling = match assessment.scaling {
        Some((a, e, beams)) => format!("beam size ∝ ν^α, α = {a:.3} ± {e:.3} over {beams} beams (diffraction: −1)"),
        None => "too few converged band fits for a frequency scaling".into(),
    };
    format!("\n{} spectral bands at {} GHz: {scaling}", bands.len(), centres.join(", "))
}

/// The report stage's lines: the fit table, the diagnosis, and what was written.
fn report_summary(fits: &FitSet, report: &ReportOutcome, fits_csv: &Path) -> String {
    let mut text = fit_summary(fits, fits_csv);
    let assessment = &report.assessment;
    for sentence in &assessment.diagnosis {
        text.push_str(&format!("\n{sentence}"));
    }
    text.push_str(&band_summary(fits, assessment));
    if let Some(solution) = &assessment.alignment {
        text.push_str("\nalignment:");
        for sentence in solution.sentences("the mirror") {
            text.push_str(&format!("\n  {sentence}"));
        }
        text.push_str(&format!(
            "\n  (alignment.json, alignment.md, alignment.png in {})",
            report.report_md.with_file_name("alignment").display()
        ));
    }
    for warning in &assessment.warnings {
        text.push_str(&format!("\nwarning: {warning}"));
    }
    text.push_str(&format!(
        "\nwrote {} FITS and PNG maps in {}, panel.png, {}, {}",
        report.maps,
        report.map_dir.display(),
        report.report_md.display(),
        report.report_html.display()
    ));
    text
}

/// Flagged channels counted by reason, as `3: noisy 2, dead 1` (`none` when there are none).
fn flag_counts(flagged: &std::collections::BTreeMap<String, usize>) -> String {
    if flagged.is_empty() {
        return "none".into();
    }
    let reasons: Vec<String> = flagged.iter().map(|(reason, n)| format!("{reason} {n}")).collect();
    format!("{}: {}", flagged.values().sum::<usize>(), reasons.join(", "))
}

/// What `reduce` prints: the reduction, the fits and report, and the recording.
pub fn reduction_summary(result: &PipelineOutcome, out: &Path) -> String {
    let outcome = &result.reduction.outcome;
    let fits = report_summary(&result.fits, &result.report, &ReductionPaths::new(out).fits());
    let published = &result.recording;
    let gaps = if outcome.timestream_gaps.is_empty() {
        String::new()
    } else {
        format!("\ntimestream gaps (masked, {}): {}", outcome.timestream_gaps.len(), outcome.timestream_gaps.join("; "))
    };
    // What was applied and why; a tie point too faint to trust, and channels of the wrong
    // feed, come again among the report's warnings below.
    let drift = outcome.drift.as_ref().map_or_else(String::new, |d| format!("\ndrift: {}", d.verdict));
    format!(
        "reduced {} dwells ({} flagged) with {} channels ({} flagged) in {} blocks; clock offset {:+.4} s{}; {} maps{gaps}{drift}\nwrote {}/lockin.parquet, maps.parquet, qa.csv, phases.csv, provenance.json\n{fits}\n{published}",
        outcome.dwells,
        outcome.dwells_flagged,
        outcome.channels_used,
        flag_counts(&outcome.channels_flagged),
        outcome.blocks,
        outcome.clock_offset,
        outcome.clock_offset_interval.map_or_else(String::new, |(low, high)| format!(
            " (68 % interval {:+.1} .. {:+.1} ms about it{})",
            (low - outcome.clock_offset) * 1e3,
            (high - outcome.clock_offset) * 1e3,
            outcome.clock_search.map_or_else(String::new, |w| match (w.significance, w.runner_up) {
                (Some(z), Some(other)) => {
                    format!("; singled out at {z:.1}σ over the next offset, {other:+.2} s, within ±{} s", w.range)
                }
                _ => format!("; searched within ±{} s", w.range),
            })
        )),
        outcome.maps,
        out.display()
    )
}

/// How a command prints its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Printing {
    /// A last line with every stage's wall time.
    pub timings: bool,
    /// The result as JSON (the `summary.json` document) instead of the tables.
    pub json: bool,
}

/// What `reduce` compares with and records beyond the reduction's own settings.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReduceChoice<'a> {
    pub predicted: Option<&'a Path>,
    /// Channels whose timestreams the recording carries (empty: one per fitted feed).
    pub channels_to_log: &'a [String],
    /// An alignment model: the report gains the alignment solution (`DIR/alignment/`).
    pub model: Option<&'a Path>,
}

/// `hotspot reduce`: reduction, fits, maps, report and `beammap.rrd`.
pub fn reduce(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    choice: ReduceChoice<'_>,
    printing: Printing,
    progress: &dyn Progress,
) -> Result<String> {
    let extras = pipeline::Extras { channels_to_log: choice.channels_to_log, model: choice.model };
    let result = pipeline::reduce_report_publish_logging(inputs, config, choice.predicted, &extras, progress)?;
    let mut text = if printing.json {
        let path = ReductionPaths::new(&inputs.out).summary();
        std::fs::read_to_string(&path).map_err(|e| crate::error::Error::reading(&path, e))?
    } else {
        reduction_summary(&result, &inputs.out)
    };
    if printing.timings && !printing.json {
        text.push_str(&format!("\ntimings: {}", result.timings.line()));
    }
    nothing_detected(&result.fits, &inputs.out, &inputs.run)
        .map_or(Ok(text.clone()), |why| Err(crate::error::Error::Rejected(format!("{text}\n{why}"))))
}

/// `hotspot reduce --follow`: the live reduction, then `reduce`'s products and summary.
/// Products that do not cover the plan (Ctrl-C, given up) are written, and the command
/// fails saying so.
pub fn reduce_follow(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    choice: ReduceChoice<'_>,
    settings: &crate::pipeline::follow::FollowSettings,
    stop: &std::sync::atomic::AtomicBool,
    say: &dyn Fn(&str),
    progress: &dyn Progress,
) -> Result<String> {
    let extras = pipeline::Extras { channels_to_log: choice.channels_to_log, model: choice.model };
    let clock = crate::clock::WallClock;
    let followed =
        pipeline::follow::follow(inputs, config, choice.predicted, &extras, settings, &clock, stop, say, progress)?;
    let text = reduction_summary(&followed.outcome, &inputs.out);
    let record = &followed.record;
    if !record.complete {
        return Err(crate::error::Error::Runtime(format!(
            "{text}\npartial: {} of {} planned dwells ({:?}); {} records how the live reduction ended",
            record.dwells_logged,
            record.dwells_planned,
            record.ended_by,
            inputs.out.join(crate::pipeline::follow::FOLLOW_RECORD).display()
        )));
    }
    nothing_detected(&followed.outcome.fits, &inputs.out, &inputs.run)
        .map_or(Ok(text.clone()), |why| Err(crate::error::Error::Rejected(format!("{text}\n{why}"))))
}

/// Why a reduction whose maps all failed is no result, or None when a map converged. The
/// reduction's files are kept for inspection; the command still fails.
fn nothing_detected(fits: &FitSet, out: &Path, run: &Path) -> Option<String> {
    use crate::beam::fit::FitStatus;
    // Judged by the signal: maps too small to fit at all (status `failed`, e.g. binned to a
    // few pixels) are a choice of the user's, not a sign of the wrong run.
    let unseen = fits.results.iter().filter(|r| matches!(r.fit.status, FitStatus::NoDetection | FitStatus::AtBound));
    let converged = fits.results.iter().any(|r| r.fit.status == FitStatus::Converged);
    if fits.results.is_empty() || converged || unseen.count() * 2 < fits.results.len() {
        return None;
    }
    let mut counts: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    for r in &fits.results {
        *counts.entry(r.fit.status.to_string()).or_default() += 1;
    }
    let counts: Vec<String> = counts.into_iter().map(|(status, n)| format!("{n} {status}")).collect();
    Some(format!(
        "no map detected the source: none of {} maps gave a converged fit ({}). Most often the run directory ({}) does not belong to these timestreams: its chop windows fall where the emitters were not seen. The files in {} are kept for inspection.",
        fits.results.len(),
        counts.join(", "),
        run.display(),
        out.display()
    ))
}

/// `hotspot fit`: fits every map, compares with predictions, writes `fits.csv`; returns
/// a one-screen summary.
/// With `json`, prints the fits as a `summary.json` document (its run fields and inputs
/// null: a maps file alone does not say which run it came from).
pub fn fit(maps: &Path, predicted: Option<&Path>, snr_min: f64, out: &Path, json: bool) -> Result<String> {
    let fits = pipeline::fit(maps, predicted, snr_min, out)?;
    if !json {
        return Ok(fit_summary(&fits, &ReductionPaths::new(out).fits()));
    }
    let context = crate::assess::ReportContext::default();
    let assessment =
        crate::assess::Assessment::of(&fits.results, &fits.bands, fits.summary.as_ref(), &context, &fits.notes, None);
    let sections = crate::publish::report::ReportSections {
        results: &fits.results,
        summary: fits.summary.as_ref(),
        assessment: &assessment,
    };
    crate::publish::summary::Summary::new(&context, sections, &fits.bands).to_json()
}

/// `hotspot report`: fits, FITS and PNG maps, the panel, and report.md/report.html for a
/// reduction directory.
pub fn report(reduced: &Path, run: Option<&Path>, predicted: Option<&Path>, progress: &dyn Progress) -> Result<String> {
    let (fits, report) = pipeline::report(reduced, run, predicted, progress)?;
    Ok(report_summary(&fits, &report, &ReductionPaths::new(reduced).fits()))
}

/// `hotspot publish`: the reduction (and its run) as a Rerun recording.
pub fn publish(reduced: &Path, run: Option<&Path>, target: &RerunTarget, channels: &[String]) -> Result<String> {
    pipeline::publish(reduced, run, target, channels)
}

/// `hotspot align`: the alignment solution from reductions' fits and a model; its sentences
/// and where the files went.
pub fn align(reduced: &[std::path::PathBuf], model: &Path, out: &Path) -> Result<String> {
    let (solution, files) = pipeline::align::align(reduced, model, out)?;
    let mut text = String::new();
    for sentence in solution.sentences(&pipeline::align::mirror_of(reduced)) {
        text.push_str(&format!("{sentence}\n"));
    }
    text.push_str(&format!(
        "wrote {}, {}, {} (sensitivities cached in {})",
        files.json.display(),
        files.markdown.display(),
        files.figure.display(),
        files.cache.display()
    ));
    Ok(text)
}

/// `hotspot batch JOB.toml`: the batch's report, and the error to end with when any job
/// failed (naming each and why): bad input (exit 2) when every failure was, else a runtime
/// failure (1).
pub fn batch(job: &Path, progress: &dyn Progress) -> Result<(String, Option<Error>)> {
    let outcome = pipeline::batch::run_batch(job, progress)?;
    if outcome.failed.is_empty() {
        return Ok((outcome.text, None));
    }
    let reasons: Vec<String> = outcome.failed.iter().map(|(name, e)| format!("job {name:?} failed: {e}")).collect();
    let message = format!("{} of the batch's jobs failed\n{}", outcome.failed.len(), reasons.join("\n"));
    let all_input = outcome.failed.iter().all(|(_, e)| e.exit_code() == 2);
    Ok((outcome.text, Some(if all_input { Error::Rejected(message) } else { Error::Runtime(message) })))
}

/// `hotspot predict`: the beam on a mirror from `--source` files (each at its own
/// wavelength) or from one `--source` at each of `--freqs`.
pub fn predict(
    sources: &[PathBuf],
    freqs_ghz: &[f64],
    surface: &Path,
    out: &Path,
    png: bool,
    progress: &dyn Progress,
) -> Result<String> {
    if !freqs_ghz.is_empty() && sources.len() > 1 {
        return Err(Error::Rejected(format!(
            "--freqs scales one --source's aperture field; {} --source files carry their own wavelengths (give either several --source or one with --freqs)",
            sources.len()
        )));
    }
    crate::beam::optics::predict::predict(sources, freqs_ghz, surface, out, png, progress)
}

#[cfg(test)]
mod tests {
    use super::flag_counts;

    #[test]
    fn flagged_channels_print_as_a_total_and_counts_by_reason() {
        assert_eq!(flag_counts(&Default::default()), "none");
        let flagged = [("noisy".to_string(), 2), ("dead".to_string(), 1)].into_iter().collect();
        assert_eq!(flag_counts(&flagged), "3: dead 1, noisy 2");
    }
}
