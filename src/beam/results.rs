//! Fits of every map in `maps.parquet`, compared with the predicted beams, written as
//! `fits.csv` (docs/formats.md), with the per-mirror summary that points at causes: a
//! common offset (frame registration or mirror alignment) or a common FWHM ratio (focus).

use std::collections::BTreeMap;
use std::path::Path;

use crate::beam::fit::{fit_map, BeamFit, FitStatus, Sample};
use crate::beam::spectral::{coadded, interpolate, prediction_for, CoaddMiss, MapWeights, Prediction};
use crate::beam::{Band, BeamEntry, GaussianBeam, COADD_BAND};
use crate::csvio::{fmt_f64, write_csv, CsvTable};
use crate::error::{Error, Result};
use crate::geometry::Point;

/// One feed/pol's fit — of the co-add of all its spectral channels, or of one spectral
/// band — and, when predicted, the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedResult {
    pub feed: u32,
    pub pol: u32,
    /// None for the co-add of every spectral channel.
    pub band: Option<Band>,
    pub fit: BeamFit,
    pub predicted: Option<crate::beam::GaussianBeam>,
    /// The frequency (GHz) the prediction compared with is of: the band's (or the
    /// predicted frequency matching it), the co-add's effective frequency; None for a
    /// frequency-independent prediction or none.
    pub predicted_freq_ghz: Option<f64>,
}

/// A fit that a prediction was given for but is not compared with it, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Uncompared {
    pub feed: u32,
    pub pol: u32,
    pub band: Option<Band>,
    pub reason: CoaddMiss,
    /// The predicted frequencies' range (GHz).
    pub range: Option<(f64, f64)>,
}

/// The fits of one kind of map (co-adds or bands), and those left uncompared.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fitted {
    pub results: Vec<FeedResult>,
    pub uncompared: Vec<Uncompared>,
}

/// The prediction a map is compared with and the frequency it is of, or why there is none
/// (Ok(None): nothing predicts this feed/pol).
type Attached = std::result::Result<Option<(GaussianBeam, Option<f64>)>, CoaddMiss>;

/// What a map at `band` (None: the co-add, whose channels weigh as `weights` says) is
/// compared with: a frequency-independent prediction as it is; a band with the prediction
/// at its frequency; the co-add with the prediction co-added with its own weights and
/// sampled like its map (`samples`).
fn attach(
    prediction: Option<Prediction>,
    band: Option<Band>,
    weights: Option<&[crate::beam::spectral::ChannelWeight]>,
    samples: &[Sample],
) -> Attached {
    match (prediction, band) {
        (None, _) => Ok(None),
        (Some(Prediction::Independent(beam)), _) => Ok(Some((beam, None))),
        // A band is a co-add too (of fewer channels): compared like the co-add with the
        // prediction co-added with its channels' weights — at high SNR its nominal centre
        // frequency is not its effective one — and at its centre when no weights are known.
        // (When some of its channels lie beyond the predicted frequencies, at its centre.)
        (Some(Prediction::Spectral(nodes)), Some(band)) => {
            match weights.filter(|w| !w.is_empty()).map(|own| coadded(&nodes, own, samples)) {
                Some(Ok(p)) => Ok(Some((p.beam, Some(p.effective_ghz)))),
                Some(Err(miss)) if !matches!(miss, CoaddMiss::OutOfRange(_)) => Err(miss),
                _ => interpolate(&nodes, band.frequency_ghz)
                    .map(|(ghz, beam)| Some((beam, Some(ghz))))
                    .ok_or(CoaddMiss::OutOfRange(band.frequency_ghz)),
            }
        }
        (Some(Prediction::Spectral(nodes)), None) => {
            let p = coadded(&nodes, weights.unwrap_or_default(), samples)?;
            Ok(Some((p.beam, Some(p.effective_ghz))))
        }
    }
}

/// One map's fit with its prediction attached (or its miss recorded).
fn fit_one(
    key: (u32, u32, Option<Band>),
    samples: &[Sample],
    predicted: &[BeamEntry],
    weights: &MapWeights,
    snr_min: f64,
    fitted: &mut Fitted,
) {
    let (feed, pol, band) = key;
    let prediction = prediction_for(predicted, feed, pol);
    let range = prediction.as_ref().and_then(Prediction::range);
    let own = weights.get(&(feed, pol, band.map(|b| b.index))).map(Vec::as_slice);
    let (predicted, predicted_freq_ghz) = match attach(prediction, band, own, samples) {
        Ok(Some((beam, ghz))) => (Some(beam), ghz),
        Ok(None) => (None, None),
        Err(reason) => {
            fitted.uncompared.push(Uncompared { feed, pol, band, reason, range });
            (None, None)
        }
    };
    fitted.results.push(FeedResult { feed, pol, band, fit: fit_map(samples, snr_min), predicted, predicted_freq_ghz });
}

/// One sentence on the fits a prediction was given for but not compared with (None when
/// every one was), naming them: the report and summary say it once.
pub fn uncompared_note(uncompared: &[Uncompared]) -> Option<String> {
    let name = |u: &Uncompared| match u.band {
        Some(b) => format!("feed {} pol {} band {} ({:.1} GHz)", u.feed, u.pol, b.index, b.frequency_ghz),
        None => format!("feed {} pol {} co-add", u.feed, u.pol),
    };
    let list = |which: &dyn Fn(&CoaddMiss) -> bool| -> Vec<String> {
        uncompared.iter().filter(|u| which(&u.reason)).map(name).collect()
    };
    let mut parts = Vec::new();
    let outside = list(&|r| matches!(r, CoaddMiss::OutOfRange(_)));
    if !outside.is_empty() {
        let range =
            uncompared.iter().find_map(|u| u.range).map_or_else(String::new, |(a, b)| format!(" ({a:.1}–{b:.1} GHz)"));
        parts.push(format!(
            "{} lie outside the predicted frequencies{range} (or co-add channels that do) and are not compared with the prediction: {}",
            outside.len(),
            outside.join(", ")
        ));
    }
    let unweighted = list(&|r| matches!(r, CoaddMiss::NoWeights));
    if !unweighted.is_empty() {
        parts.push(format!(
            "{} not compared with the frequency-dependent prediction: no channel weights are recorded beside the maps (channel_weights.csv): {}",
            unweighted.len(),
            unweighted.join(", ")
        ));
    }
    let unfitted = list(&|r| matches!(r, CoaddMiss::Unfitted(_)));
    if !unfitted.is_empty() {
        parts.push(format!("the co-added prediction could not be fitted for {}", unfitted.join(", ")));
    }
    (!parts.is_empty()).then(|| format!("Fits not compared: {}.", parts.join("; ")))
}

/// Measured − predicted for one beam, each difference with its significance Δ/σ, where σ
/// is the measurement's uncertainty (the prediction is taken as exact).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// Centroid offset (m).
    pub offset: Point,
    pub offset_sig: Point,
    pub fwhm_major_ratio: f64,
    pub fwhm_minor_ratio: f64,
    /// (measured − predicted FWHM) / σ, per axis.
    pub fwhm_major_sig: f64,
    pub fwhm_minor_sig: f64,
    /// Major-axis angle difference wrapped into [−π/2, π/2) (an axis has no sense); NaN when
    /// either beam is round, since its angle is undefined.
    pub theta_diff: f64,
    pub theta_diff_sig: f64,
}

impl Comparison {
    /// Geometric mean of the two FWHM ratios: the beam's size relative to prediction.
    pub fn size_ratio(&self) -> f64 {
        (self.fwhm_major_ratio * self.fwhm_minor_ratio).sqrt()
    }
}

impl FeedResult {
    pub fn comparison(&self) -> Option<Comparison> {
        let p = self.predicted?;
        let f = &self.fit;
        let m = &f.beam;
        let offset = m.center - p.center;
        let half_turn = std::f64::consts::PI;
        let theta_diff = (m.theta - p.theta + half_turn / 2.0).rem_euclid(half_turn) - half_turn / 2.0;
        Some(Comparison {
            offset,
            offset_sig: Point::new(offset.x / f.x0_err, offset.y / f.y0_err),
            fwhm_major_ratio: m.fwhm_major / p.fwhm_major,
            fwhm_minor_ratio: m.fwhm_minor / p.fwhm_minor,
            fwhm_major_sig: (m.fwhm_major - p.fwhm_major) / f.fwhm_major_err,
            fwhm_minor_sig: (m.fwhm_minor - p.fwhm_minor) / f.fwhm_minor_err,
            theta_diff,
            theta_diff_sig: theta_diff / f.theta_err,
        })
    }
}

/// Fits every co-added map and attaches the prediction of its feed/pol: as given when it
/// is frequency-independent, else co-added with the map's channel `weights`.
pub fn fit_all(
    maps: &BTreeMap<(u32, u32), Vec<Sample>>,
    predicted: &[BeamEntry],
    weights: &MapWeights,
    snr_min: f64,
) -> Fitted {
    let mut fitted = Fitted::default();
    for (&(feed, pol), samples) in maps {
        fit_one((feed, pol, None), samples, predicted, weights, snr_min, &mut fitted);
    }
    fitted
}

/// Fits every spectral band's map, each compared with the prediction at its frequency.
pub fn fit_bands(
    maps: &BTreeMap<(u32, u32, u32), Vec<Sample>>,
    bands: &[Band],
    predicted: &[BeamEntry],
    weights: &MapWeights,
    snr_min: f64,
) -> Fitted {
    let mut fitted = Fitted::default();
    for (&(feed, pol, index), samples) in maps {
        if let Some(&band) = bands.iter().find(|b| b.index == index) {
            fit_one((feed, pol, Some(band)), samples, predicted, weights, snr_min, &mut fitted);
        }
    }
    fitted
}

/// The power law FWHM ∝ ν^α through a beam's band fits (geometric-mean FWHM, weighted by
/// its uncertainty in log space): (α, σ_α, bands used). A beam limited by diffraction has
/// α = −1. Needs two converged bands at different frequencies.
pub fn frequency_exponent(bands: &[&FeedResult]) -> Option<(f64, f64, usize)> {
    let points: Vec<(f64, f64, f64)> = bands
        .iter()
        .filter(|r| r.fit.status == FitStatus::Converged)
        .filter_map(|r| {
            let (size, sigma) = r.fit.size_with_error();
            let frequency = r.band?.frequency_ghz;
            (size > 0.0 && sigma > 0.0 && sigma.is_finite()).then(|| (frequency.ln(), size.ln(), sigma / size))
        })
        .collect();
    if points.len() < 2 {
        return None;
    }
    let weight = |p: &(f64, f64, f64)| p.2.powi(-2);
    let total: f64 = points.iter().map(weight).sum();
    let mean_x = points.iter().map(|p| weight(p) * p.0).sum::<f64>() / total;
    let mean_y = points.iter().map(|p| weight(p) * p.1).sum::<f64>() / total;
    let sxx: f64 = points.iter().map(|p| weight(p) * (p.0 - mean_x).powi(2)).sum();
    // All bands at one frequency (or a degenerate weight) leave the slope undefined.
    if sxx.is_nan() || sxx <= 0.0 {
        return None;
    }
    let slope = points.iter().map(|p| weight(p) * (p.0 - mean_x) * (p.1 - mean_y)).sum::<f64>() / sxx;
    Some((slope, sxx.sqrt().recip(), points.len()))
}

/// The seven fitted parameters, in `fits.csv` order (each followed later by its `_err`).
const FIT_PARAMETERS: [&str; 7] = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m", "theta_rad", "peak", "offset"];
/// The prediction's parameters, in `fits.csv` order.
const PREDICTED_PARAMETERS: [&str; 5] =
    ["pred_x0_m", "pred_y0_m", "pred_fwhm_major_m", "pred_fwhm_minor_m", "pred_theta_rad"];

/// The column of the frequency (GHz) the prediction compared with is of (last, so older
/// readers that count columns still find the rest where they were).
const PREDICTED_FREQUENCY: &str = "pred_freq_ghz";

/// Writes `fits.csv`.
pub fn write_fits(path: &Path, results: &[FeedResult]) -> Result<()> {
    let names = FIT_PARAMETERS;
    let mut header: Vec<String> = ["feed", "pol", "band", "freq_ghz"].map(String::from).to_vec();
    header.extend(names.iter().map(|n| n.to_string()));
    header.extend(names.iter().map(|n| format!("{n}_err")));
    header.extend(["chi2_red", "status", "round"].map(String::from));
    header.extend(
        PREDICTED_PARAMETERS
            .into_iter()
            .chain([
                "dx_m",
                "dy_m",
                "fwhm_major_ratio",
                "fwhm_minor_ratio",
                "dx_sig",
                "dy_sig",
                "fwhm_major_sig",
                "fwhm_minor_sig",
                "theta_diff_rad",
                "theta_diff_sig",
                PREDICTED_FREQUENCY,
            ])
            .map(String::from),
    );
    let rows = results.iter().map(|r| {
        let f = &r.fit;
        let b = &f.beam;
        let mut row = vec![r.feed.to_string(), r.pol.to_string()];
        row.extend(match r.band {
            Some(b) => [b.index.to_string(), fmt_f64(b.frequency_ghz)],
            None => [COADD_BAND.to_string(), String::new()],
        });
        row.extend([b.center.x, b.center.y, b.fwhm_major, b.fwhm_minor, b.theta, f.peak, f.offset].map(fmt_f64));
        row.extend(
            [f.x0_err, f.y0_err, f.fwhm_major_err, f.fwhm_minor_err, f.theta_err, f.peak_err, f.offset_err]
                .map(fmt_f64),
        );
        row.extend([fmt_f64(f.chi2_red), f.status.to_string(), u8::from(f.round).to_string()]);
        match (r.predicted, r.comparison()) {
            (Some(p), Some(c)) => row.extend(
                [
                    p.center.x,
                    p.center.y,
                    p.fwhm_major,
                    p.fwhm_minor,
                    p.theta,
                    c.offset.x,
                    c.offset.y,
                    c.fwhm_major_ratio,
                    c.fwhm_minor_ratio,
                    c.offset_sig.x,
                    c.offset_sig.y,
                    c.fwhm_major_sig,
                    c.fwhm_minor_sig,
                    c.theta_diff,
                    c.theta_diff_sig,
                ]
                .map(fmt_f64),
            ),
            _ => row.extend(std::iter::repeat_n(String::new(), 15)),
        }
        row.push(r.predicted_freq_ghz.filter(|_| r.predicted.is_some()).map_or_else(String::new, fmt_f64));
        row
    });
    let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
    write_csv(path, &header_refs, rows)
}

/// The per-mirror comparison: mean offset and its spread, mean FWHM ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MirrorSummary {
    pub beams: usize,
    pub mean_offset: Point,
    pub offset_spread: Point,
    pub mean_fwhm_ratio: f64,
    pub fwhm_ratio_spread: f64,
}

pub fn summarise(results: &[FeedResult]) -> Option<MirrorSummary> {
    let usable: Vec<&FeedResult> =
        results.iter().filter(|r| r.fit.status == FitStatus::Converged && r.predicted.is_some()).collect();
    if usable.is_empty() {
        return None;
    }
    let n = usable.len() as f64;
    let comparisons: Vec<Comparison> = usable.iter().filter_map(|r| r.comparison()).collect();
    let offsets: Vec<Point> = comparisons.iter().map(|c| c.offset).collect();
    let ratios: Vec<f64> = comparisons.iter().map(Comparison::size_ratio).collect();
    let mean_offset = offsets.iter().sum::<Point>() / n;
    let spread = |values: Vec<f64>, mean: f64| (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    let mean_ratio = ratios.iter().sum::<f64>() / n;
    Some(MirrorSummary {
        beams: usable.len(),
        mean_offset,
        offset_spread: Point::new(
            spread(offsets.iter().map(|o| o.x).collect(), mean_offset.x),
            spread(offsets.iter().map(|o| o.y).collect(), mean_offset.y),
        ),
        mean_fwhm_ratio: mean_ratio,
        fwhm_ratio_spread: spread(ratios, mean_ratio),
    })
}

/// The co-added maps' fits of a `fits.csv` (band fits left out), as the stages that
/// compare with predictions and record maps use them.
pub fn read_coadd_fits(path: &Path) -> Result<Vec<FeedResult>> {
    Ok(read_fits(path)?.into_iter().filter(|r| r.band.is_none()).collect())
}

/// A row's band: None for the co-add ([`COADD_BAND`]), else its index and frequency.
fn read_band(r: &crate::csvio::CsvRow, column: usize, frequency: Option<usize>) -> Result<Option<Band>> {
    let index = r.parse::<i64>(column, "a band index (−1: the co-add)")?;
    if index == i64::from(COADD_BAND) {
        return Ok(None);
    }
    let index = u32::try_from(index).ok().filter(|i| *i < 10_000).ok_or_else(|| {
        Error::input(r.location(column), format!("band {index} is neither −1 (the co-add) nor a band"))
    })?;
    let at = frequency.ok_or_else(|| Error::input(r.location(column), "a band, but no freq_ghz column"))?;
    let ghz = r.parse::<f64>(at, "a frequency in GHz")?;
    if !Band::plausible_frequency_ghz(ghz) {
        return Err(Error::input(r.location(at), format!("{ghz} GHz is not a band's frequency")));
    }
    Ok(Some(Band { index, frequency_ghz: ghz }))
}

/// Reads `fits.csv` back into the fits and predictions it was written from (the
/// comparison columns are derived, so they are recomputed, not read). NaN is a value
/// here: a round beam has no angle, a failed fit no parameters.
pub fn read_fits(path: &Path) -> Result<Vec<FeedResult>> {
    let table = CsvTable::read(path)?;
    let (feed, pol) = (table.column("feed")?, table.column("pol")?);
    // Files from before spectral bands hold co-adds only.
    let (band, frequency) = (table.optional_column("band"), table.optional_column("freq_ghz"));
    let value_columns: Vec<usize> = FIT_PARAMETERS.iter().map(|n| table.column(n)).collect::<Result<_>>()?;
    let error_columns: Vec<usize> =
        FIT_PARAMETERS.iter().map(|n| table.column(&format!("{n}_err"))).collect::<Result<_>>()?;
    let (chi2, status, round) = (table.column("chi2_red")?, table.column("status")?, table.column("round")?);
    let predicted: Vec<Option<usize>> = PREDICTED_PARAMETERS.iter().map(|n| table.optional_column(n)).collect();
    let predicted_frequency = table.optional_column(PREDICTED_FREQUENCY);
    let mut results = Vec::with_capacity(table.len());
    for r in table.rows() {
        let v: Vec<f64> = value_columns.iter().map(|&c| r.parse::<f64>(c, "a number")).collect::<Result<_>>()?;
        let e: Vec<f64> = error_columns.iter().map(|&c| r.parse::<f64>(c, "a number")).collect::<Result<_>>()?;
        let fit = BeamFit {
            beam: crate::beam::GaussianBeam {
                center: Point::new(v[0], v[1]),
                fwhm_major: v[2],
                fwhm_minor: v[3],
                theta: v[4],
            },
            peak: v[5],
            offset: v[6],
            x0_err: e[0],
            y0_err: e[1],
            fwhm_major_err: e[2],
            fwhm_minor_err: e[3],
            theta_err: e[4],
            peak_err: e[5],
            offset_err: e[6],
            chi2_red: r.parse::<f64>(chi2, "a number")?,
            status: r.raw(status).parse().map_err(|m: String| Error::input(r.location(status), m))?,
            round: r.raw(round) == "1",
        };
        let prediction = if predicted.iter().all(|c| c.is_some_and(|c| !r.raw(c).is_empty())) {
            let p: Vec<f64> =
                predicted.iter().map(|c| r.parse::<f64>(c.expect("checked"), "a number")).collect::<Result<_>>()?;
            Some(crate::beam::GaussianBeam {
                center: Point::new(p[0], p[1]),
                fwhm_major: p[2],
                fwhm_minor: p[3],
                theta: p[4],
            })
        } else {
            None
        };
        let band = match band {
            Some(column) => read_band(&r, column, frequency)?,
            None => None,
        };
        let predicted_freq_ghz = match prediction {
            Some(_) => crate::beam::read_frequency(&r, predicted_frequency)?,
            None => None,
        };
        results.push(FeedResult {
            feed: r.parse(feed, "a feed number")?,
            pol: r.parse(pol, "a polarisation")?,
            band,
            fit,
            predicted: prediction,
            predicted_freq_ghz,
        });
    }
    Ok(results)
}
