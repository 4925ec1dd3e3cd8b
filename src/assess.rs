//! Interpretation in one place: what a reduction's fits say — the detection verdict, the
//! warnings a reader must see first, the beams across the band, the alignment solution and
//! the diagnosis sentences that quote it — computed once and carried in the pipeline's
//! results; the report, `summary.json` and the terminal only render it.

use std::path::Path;

use crate::align::Solution;
use crate::beam::fit::FitStatus;
use crate::beam::results::{FeedResult, MirrorSummary};
use crate::beam::GaussianBeam;
use crate::reduce::products::{InputFile, MapImage, Provenance};
use crate::rundir::{read_run_log, RunMeta};

/// Everything the outputs say about a reduction beyond its numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// What a reader must know before trusting the numbers.
    pub warnings: Vec<String>,
    /// Each converged co-add's band sizes, and the mean exponent of FWHM ∝ ν^α.
    pub bands: Vec<BandSeries>,
    pub scaling: Option<(f64, f64, usize)>,
    /// The alignment solution, when a model was given.
    pub alignment: Option<Solution>,
    /// The diagnosis sentences, quoting the numbers (and the solution) behind them.
    pub diagnosis: Vec<String>,
}

impl Assessment {
    /// The assessment of `results` (co-adds) and `bands` in `context`; `notes` are warnings
    /// the fit stage raised (e.g. bands beyond the predicted frequencies).
    pub fn of(
        results: &[FeedResult],
        bands: &[FeedResult],
        summary: Option<&MirrorSummary>,
        context: &ReportContext,
        notes: &[String],
        alignment: Option<Solution>,
    ) -> Assessment {
        let mut warnings = warnings(results, context);
        warnings.extend(notes.iter().cloned());
        if let Some(solution) = &alignment {
            for d in &solution.degenerate {
                warnings.push(format!("alignment: {} not solved: {}", d.parameters.join(" and "), d.why));
            }
        }
        let series = band_series(results, bands);
        let scaling = mean_exponent(&series);
        let mirror = if context.mirror.is_empty() { "the mirror" } else { context.mirror.as_str() };
        let diagnosis = diagnose(summary, results, alignment.as_ref(), mirror);
        Assessment { warnings, bands: series, scaling, alignment, diagnosis }
    }
}

/// What the report says about the run and the reduction.
#[derive(Debug, Clone, Default, PartialEq)]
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
pub fn diagnose(
    summary: Option<&MirrorSummary>,
    results: &[FeedResult],
    alignment: Option<&Solution>,
    mirror: &str,
) -> Vec<String> {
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
    // With a solution, the sentence says what to move rather than what it might be.
    let focus = alignment.and_then(|solution| {
        let dz = solution.parameter(crate::align::Dof::Dz)?;
        let (value, sigma) = (dz.value?, dz.sigma?);
        let side = if value >= 0.0 { "too close to" } else { "too far from" };
        let mut text = format!(
            "the alignment solution puts the feed plane {:.1} ± {:.1} mm {side} {mirror} (dz = {:+.1} ± {:.1} mm)",
            value.abs() * 1e3,
            sigma * 1e3,
            value * 1e3,
            sigma * 1e3
        );
        if let Some(m2) = &solution.secondary {
            text.push_str(&format!(
                "; move the secondary by {:+.3} ± {:.3} mm (Δz_M2 ≈ dz / M², M = {})",
                m2.value * 1e3,
                m2.sigma * 1e3,
                m2.magnification
            ));
        }
        Some(text)
    });
    if (s.mean_fwhm_ratio - 1.0).abs() > 3.0 * ratio_error.max(1e-6) && (s.mean_fwhm_ratio - 1.0).abs() > 0.02 {
        let size = if s.mean_fwhm_ratio < 1.0 { "smaller" } else { "larger" };
        let cause = focus.clone().unwrap_or_else(|| {
            "a common scale points at focus, e.g. an axial offset of the feedhorns (give an alignment model to solve for it)".into()
        });
        sentences.push(format!(
            "The beams are on average {size} than predicted (FWHM ratio {:.3} ± {:.3}): {cause}.",
            s.mean_fwhm_ratio, ratio_error
        ));
    } else {
        sentences.push(format!(
            "The beam sizes agree with the prediction (FWHM ratio {:.3} ± {:.3}){}.",
            s.mean_fwhm_ratio,
            ratio_error,
            focus.map_or_else(String::new, |f| format!("; {f}"))
        ));
    }
    sentences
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

/// A co-added beam and its converged band fits, for the frequency figure and tables:
/// the co-add, and per band (frequency GHz, size √(FWHM_maj·FWHM_min) m, its 1σ).
#[derive(Debug, Clone, PartialEq)]
pub struct BandSeries {
    pub coadd: FeedResult,
    pub points: Vec<(f64, f64, f64)>,
    /// FWHM ∝ ν^α through the bands: (α, σ_α, bands used).
    pub exponent: Option<(f64, f64, usize)>,
}

impl BandSeries {
    /// The diffraction law through the points: A of size = A/ν (GHz·m), weighted by 1/σ².
    pub fn lambda_law(&self) -> Option<f64> {
        let usable = self.points.iter().filter(|p| p.2.is_finite() && p.2 > 0.0);
        let (num, den) = usable.fold((0.0, 0.0), |(n, d), &(f, s, e)| (n + s / f / (e * e), d + 1.0 / (f * f * e * e)));
        (den > 0.0).then(|| num / den)
    }
}

/// The inverse-variance mean of the beams' exponents α and its σ, with how many beams
/// (those whose α has a usable σ) it rests on.
pub fn mean_exponent(series: &[BandSeries]) -> Option<(f64, f64, usize)> {
    let usable: Vec<(f64, f64)> = series
        .iter()
        .filter_map(|s| s.exponent.map(|(a, e, _)| (a, e)))
        .filter(|(a, e)| a.is_finite() && e.is_finite() && *e > 0.0)
        .collect();
    let total: f64 = usable.iter().map(|(_, e)| e.powi(-2)).sum();
    let mean = usable.iter().map(|(a, e)| a * e.powi(-2)).sum::<f64>() / total;
    (total > 0.0).then(|| (mean, total.sqrt().recip(), usable.len()))
}

/// The band series of every converged co-add with band fits.
pub fn band_series(coadds: &[FeedResult], bands: &[FeedResult]) -> Vec<BandSeries> {
    coadds
        .iter()
        .filter(|c| c.fit.status == FitStatus::Converged)
        .filter_map(|coadd| {
            let own: Vec<&FeedResult> = bands.iter().filter(|b| b.feed == coadd.feed && b.pol == coadd.pol).collect();
            let points: Vec<(f64, f64, f64)> = own
                .iter()
                .filter(|b| b.fit.status == FitStatus::Converged)
                .filter_map(|b| {
                    let (size, sigma) = b.fit.size_with_error();
                    Some((b.band?.frequency_ghz, size, sigma))
                })
                .collect();
            (!points.is_empty()).then(|| BandSeries {
                coadd: coadd.clone(),
                points,
                exponent: crate::beam::results::frequency_exponent(&own),
            })
        })
        .collect()
}

/// The share of a fitted centre's distance to the scanned area's edge, in FWHM of the beam
/// along the direction to that edge, below which the fit is flagged. At 0.5 the
/// half-maximum contour reaches the outermost dwells: the fitter then sees the beam's
/// falling flank on one side only and its size and centroid are biased (the demo's
/// feed 15, 0.35 FWHM from the +x edge, fits 3 % wider than its neighbours). Beams 0.6
/// FWHM from the edge (the demo's feeds 0 and 14) still fit their true size, so a full
/// FWHM would flag good fits.
const EDGE_MARGIN_FWHM: f64 = 0.5;

/// Share of the half-maximum ellipse's area over unsampled pixels (outside the map or
/// holes in it) above which the fit is flagged even with its centre well inside.
const OUTSIDE_SHARE: f64 = 0.1;

/// A converged fit whose beam runs off the mapped area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffEdge {
    /// The nearest edge of the sampled area: "+x", "−x", "+y (north)" or "−y (south)".
    pub edge: &'static str,
    /// The centre's distance inside that edge (m; negative when the centre lies outside).
    pub margin: f64,
    /// The same in FWHM of the beam along the direction to that edge.
    pub margin_fwhm: f64,
    /// Share of the half-maximum ellipse's area over unsampled pixels, 0–1.
    pub outside: f64,
}

/// Whether `beam`, fitted to `map`, lies near or beyond the map's sampled area: its centre
/// within [`EDGE_MARGIN_FWHM`] of the outermost sampled pixel centres, or more than
/// [`OUTSIDE_SHARE`] of its half-maximum ellipse over unsampled pixels. None when it lies
/// well inside, or the beam or map are not usable (no finite pixel, undefined size).
pub fn off_edge(beam: &GaussianBeam, map: &MapImage) -> Option<OffEdge> {
    let (c, (a, b)) = (beam.center, (beam.fwhm_major, beam.fwhm_minor));
    if !(c.x.is_finite() && c.y.is_finite() && a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite()) {
        return None;
    }
    let theta = if beam.theta.is_finite() { beam.theta } else { 0.0 };
    let (s, co) = theta.sin_cos();
    let position = |row: usize, col: usize| (map.x0 + col as f64 * map.dx, map.y0 + row as f64 * map.dy);
    let sampled = |row: usize, col: usize| map.values.get(row * map.cols + col).is_some_and(|v| v.is_finite());
    let mut extent = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for row in 0..map.rows {
        for col in (0..map.cols).filter(|&col| sampled(row, col)) {
            let (x, y) = position(row, col);
            extent = (extent.0.min(x), extent.1.max(x), extent.2.min(y), extent.3.max(y));
        }
    }
    if !extent.0.is_finite() {
        return None;
    }
    // The half-maximum ellipse's full width along x and along y.
    let width = ((a * co).powi(2) + (b * s).powi(2)).sqrt();
    let height = ((a * s).powi(2) + (b * co).powi(2)).sqrt();
    let edges = [
        ("−x", c.x - extent.0, width),
        ("+x", extent.1 - c.x, width),
        ("−y (south)", c.y - extent.2, height),
        ("+y (north)", extent.3 - c.y, height),
    ];
    let (edge, margin, fwhm) = edges.into_iter().min_by(|p, q| (p.1 / p.2).total_cmp(&(q.1 / q.2)))?;
    // The ellipse's area sampled on a 41 × 41 grid of its own axes; a point counts as
    // measured when the pixel it falls in was sampled.
    let steps = 41;
    let (mut inside, mut unsampled) = (0usize, 0usize);
    for i in 0..steps {
        for j in 0..steps {
            let (u, v) = (2.0 * (i as f64 + 0.5) / steps as f64 - 1.0, 2.0 * (j as f64 + 0.5) / steps as f64 - 1.0);
            if u * u + v * v > 1.0 {
                continue;
            }
            inside += 1;
            let (du, dv) = (u * a / 2.0, v * b / 2.0);
            let (x, y) = (c.x + du * co - dv * s, c.y + du * s + dv * co);
            let col = ((x - map.x0) / map.dx).round();
            let row = ((y - map.y0) / map.dy).round();
            let within = (0.0..map.cols as f64).contains(&col) && (0.0..map.rows as f64).contains(&row);
            if !(within && sampled(row as usize, col as usize)) {
                unsampled += 1;
            }
        }
    }
    let outside = unsampled as f64 / inside.max(1) as f64;
    let margin_fwhm = margin / fwhm;
    (margin_fwhm < EDGE_MARGIN_FWHM || outside > OUTSIDE_SHARE).then_some(OffEdge {
        edge,
        margin,
        margin_fwhm,
        outside,
    })
}

/// One warning per converged co-add whose beam runs off its map ([`off_edge`]), naming the
/// feed, the edge and how far, so a biased size is not read as the mirror's.
pub fn edge_warnings(results: &[FeedResult], images: &[MapImage]) -> Vec<String> {
    results
        .iter()
        .filter(|r| r.band.is_none() && r.fit.status == FitStatus::Converged)
        .filter_map(|r| {
            let map = images.iter().find(|m| m.feed == r.feed && m.pol == r.pol && m.band.is_none())?;
            let e = off_edge(&r.fit.beam, map)?;
            let side = if e.margin >= 0.0 { "inside" } else { "outside" };
            Some(format!(
                "feed {} pol {}: the beam runs off the map: its fitted centre is {:.0} mm ({:.2} FWHM) {side} the scanned area's {} edge and {:.0} % of its half-maximum ellipse lies over unsampled pixels; its size and position are likely biased (extend the scan past that edge)",
                r.feed,
                r.pol,
                e.margin.abs() * 1e3,
                e.margin_fwhm.abs(),
                e.edge,
                e.outside * 100.0
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;

    /// A fully sampled 25 × 25 map of 16 × 9 mm pixels, x 0.108–0.492 m, y 0.122–0.338 m.
    fn grid() -> MapImage {
        let (cols, rows) = (25, 25);
        MapImage {
            feed: 15,
            pol: 0,
            band: None,
            cols,
            rows,
            x0: 0.108,
            y0: 0.122,
            dx: 0.016,
            dy: 0.009,
            values: vec![1.0; cols * rows],
            sigmas: vec![0.1; cols * rows],
        }
    }

    fn round(x: f64, y: f64, fwhm: f64) -> GaussianBeam {
        GaussianBeam { center: Point::new(x, y), fwhm_major: fwhm, fwhm_minor: fwhm, theta: f64::NAN }
    }

    /// The area share of a disc of radius `r` beyond a line `d` from its centre.
    fn segment_share(d: f64, r: f64) -> f64 {
        let u = (d / r).clamp(-1.0, 1.0);
        (u.acos() - u * (1.0 - u * u).sqrt()) / std::f64::consts::PI
    }

    #[test]
    fn a_beam_inside_the_map_is_not_flagged() {
        assert_eq!(off_edge(&round(0.30, 0.23, 0.06), &grid()), None);
        // 0.6 FWHM from the +x edge (the demo's feed 14): its half maximum is still mapped.
        assert_eq!(off_edge(&round(0.492 - 0.6 * 0.08, 0.23, 0.08), &grid()), None);
    }

    #[test]
    fn a_beam_at_the_edge_is_flagged_with_its_edge_margin_and_outside_share() {
        // 30 mm inside the outermost +x dwells, an 86 mm beam: the demo's feed 15.
        let beam = round(0.462, 0.23, 0.086);
        let e = off_edge(&beam, &grid()).expect("flagged");
        assert_eq!(e.edge, "+x");
        assert!((e.margin - 0.030).abs() < 1e-9, "{e:?}");
        assert!((e.margin_fwhm - 0.030 / 0.086).abs() < 1e-9, "{e:?}");
        // Unsampled beyond the last pixel's cell, half a pixel (8 mm) past its centre.
        let truth = segment_share(0.038, 0.043);
        assert!((e.outside - truth).abs() < 0.01, "{} vs {truth}", e.outside);
        // Centre beyond the south edge: a negative margin.
        let south = off_edge(&round(0.30, 0.115, 0.05), &grid()).expect("flagged");
        assert_eq!(south.edge, "−y (south)");
        assert!((south.margin + 0.007).abs() < 1e-9, "{south:?}");
        // Its cell boundary 2.5 mm above the centre: all but the segment above is unsampled.
        assert!((south.outside - (1.0 - segment_share(0.0025, 0.025))).abs() < 0.02, "{south:?}");
    }

    #[test]
    fn a_hole_under_the_half_maximum_is_flagged_with_the_centre_inside() {
        let mut map = grid();
        // Unsample a 5 × 5 pixel block (80 × 45 mm) centred on the beam.
        for row in 10..15 {
            for col in 10..15 {
                map.values[row * map.cols + col] = f64::NAN;
            }
        }
        let e = off_edge(&round(0.300, 0.230, 0.04), &map).expect("flagged");
        assert!(e.margin_fwhm > 2.0, "{e:?}");
        assert!(e.outside > 0.5, "{e:?}");
    }

    #[test]
    fn edge_warnings_name_the_feed_and_skip_bands_and_unconverged_fits() {
        use crate::beam::fit::BeamFit;
        let fit = |beam: GaussianBeam, status| BeamFit {
            beam,
            peak: 1.0,
            offset: 0.0,
            x0_err: 1e-4,
            y0_err: 1e-4,
            fwhm_major_err: 1e-4,
            fwhm_minor_err: 1e-4,
            theta_err: f64::NAN,
            peak_err: 0.01,
            offset_err: 0.01,
            chi2_red: 1.0,
            status,
            round: true,
        };
        let result = |pol, beam, status| FeedResult {
            feed: 15,
            pol,
            band: None,
            fit: fit(beam, status),
            predicted: None,
            predicted_freq_ghz: None,
        };
        let edge = round(0.462, 0.23, 0.086);
        let results = [
            result(0, edge, FitStatus::Converged),
            result(1, edge, FitStatus::NoDetection),
            result(2, round(0.3, 0.23, 0.05), FitStatus::Converged),
        ];
        let images: Vec<MapImage> = (0..3).map(|pol| MapImage { pol, ..grid() }).collect();
        let warnings = edge_warnings(&results, &images);
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(warnings[0].starts_with("feed 15 pol 0: the beam runs off the map"), "{}", warnings[0]);
        assert!(warnings[0].contains("30 mm (0.35 FWHM) inside the scanned area's +x edge"), "{}", warnings[0]);
    }
}
