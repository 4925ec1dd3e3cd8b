//! `summary.json`: the result of a reduction for scripts — the mirror's headline (mean
//! offset, FWHM ratio and their spreads), the diagnosis, and one record per beam with the
//! fit, its 1σ errors, the prediction and the comparison. Undefined numbers (a failed
//! fit, a round beam's angle, no prediction) are `null`, never NaN.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::assess::ReportContext;
use crate::beam::fit::FitStatus;
use crate::beam::results::FeedResult;
use crate::csvio::write_atomically;
use crate::error::{Error, Location, Result};
use crate::publish::report::ReportSections;
use crate::rundir::utc_string;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub software: String,
    pub version: String,
    /// The command that wrote this summary (program arguments).
    pub command: Vec<String>,
    pub created_utc: String,
    /// What was reduced: each input's path relative to this file's folder (when they
    /// share a root), where it was when reduced, and its SHA-256. `null` (as `mirror`,
    /// `run_dir` and `dwells`) where it is not known — `hotspot fit` on a maps file alone —
    /// so a script cannot take an empty value for a measured one.
    #[serde(default)]
    pub inputs: Option<Vec<crate::reduce::products::InputFile>>,
    #[serde(default)]
    pub mirror: Option<String>,
    #[serde(default)]
    pub run_dir: Option<String>,
    pub run_start_utc: Option<String>,
    pub run_end_utc: Option<String>,
    #[serde(default)]
    pub dwells: Option<usize>,
    /// Detector clock minus mapper clock (s).
    pub clock_offset_s: Option<f64>,
    /// What the tie-point drift test found and applied (older summaries have none).
    #[serde(default)]
    pub drift: Option<String>,
    pub maps: usize,
    pub converged: usize,
    /// Over converged beams with a prediction; absent without one.
    pub headline: Option<Headline>,
    pub diagnosis: Vec<String>,
    /// What a reader must know before trusting the numbers (e.g. most maps did not detect
    /// the source, the clock offset is poorly constrained); empty when nothing is amiss.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// The co-added maps' fits, one per feed/pol.
    pub beams: Vec<BeamRecord>,
    /// The spectral bands' fits (with `--spec-bins`/`--spec-group`), one per feed/pol/band.
    #[serde(default)]
    pub band_beams: Vec<BeamRecord>,
    /// Per co-added beam with band fits: how its size scales with frequency.
    #[serde(default)]
    pub band_scaling: Vec<ScalingRecord>,
    /// The alignment solution (with a model): what to move and by how much; null without.
    #[serde(default)]
    pub alignment: Option<AlignmentRecord>,
    /// Wall time of each stage before this summary was written (`stage`, `seconds`).
    #[serde(default)]
    pub stage_seconds: crate::progress::Timings,
}

/// The mirror's headline numbers (measured − predicted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Headline {
    pub beams: usize,
    pub mean_offset_m: [f64; 2],
    pub offset_spread_m: [f64; 2],
    pub mean_fwhm_ratio: f64,
    pub fwhm_ratio_spread: f64,
}

/// The alignment solution's headline, as `alignment.json` gives it in full (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentRecord {
    pub model: String,
    pub parameters: Vec<crate::align::solve::ParameterValue>,
    pub chi2: f64,
    pub ndof: usize,
    pub degenerate: Vec<crate::align::solve::Degeneracy>,
    pub secondary: Option<crate::align::solve::SecondaryMove>,
    pub sentences: Vec<String>,
}

impl AlignmentRecord {
    fn of(s: &crate::align::Solution) -> AlignmentRecord {
        AlignmentRecord {
            model: s.model.display().to_string(),
            parameters: s.parameters.clone(),
            chi2: s.chi2,
            ndof: s.ndof,
            degenerate: s.degenerate.clone(),
            secondary: s.secondary.clone(),
            sentences: s.sentences("the mirror"),
        }
    }
}

/// How one beam's size scales across the band: FWHM ∝ ν^α (diffraction: α = −1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScalingRecord {
    pub feed: u32,
    pub pol: u32,
    pub alpha: Option<f64>,
    pub alpha_err: Option<f64>,
    /// Converged band fits it rests on.
    pub bands: usize,
}

/// One beam: fit, errors, prediction, comparison (metres and radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeamRecord {
    pub feed: u32,
    pub pol: u32,
    /// The spectral band (absent or null: the co-add of every spectral channel).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub freq_ghz: Option<f64>,
    pub status: String,
    pub x0_m: Option<f64>,
    pub x0_err_m: Option<f64>,
    pub y0_m: Option<f64>,
    pub y0_err_m: Option<f64>,
    pub fwhm_major_m: Option<f64>,
    pub fwhm_major_err_m: Option<f64>,
    pub fwhm_minor_m: Option<f64>,
    pub fwhm_minor_err_m: Option<f64>,
    pub theta_rad: Option<f64>,
    pub theta_err_rad: Option<f64>,
    pub peak: Option<f64>,
    pub chi2_red: Option<f64>,
    pub predicted: Option<PredictedRecord>,
    pub dx_m: Option<f64>,
    pub dy_m: Option<f64>,
    pub dx_sig: Option<f64>,
    pub dy_sig: Option<f64>,
    pub fwhm_major_ratio: Option<f64>,
    pub fwhm_minor_ratio: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictedRecord {
    pub x0_m: f64,
    pub y0_m: f64,
    pub fwhm_major_m: f64,
    pub fwhm_minor_m: f64,
    pub theta_rad: Option<f64>,
    /// The frequency (GHz) the prediction is of: the band's, the co-add's effective
    /// frequency; null for a frequency-independent prediction (and in older summaries).
    #[serde(default)]
    pub freq_ghz: Option<f64>,
}

/// A number, or None when it is not finite.
fn number(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl BeamRecord {
    fn of(r: &FeedResult) -> BeamRecord {
        let (f, b) = (&r.fit, &r.fit.beam);
        // Only a converged fit's parameters describe the beam; the others are what the
        // optimiser stopped at, and a script should not mistake them for a measurement.
        let fitted = |v: f64| if f.status == FitStatus::Converged { number(v) } else { None };
        let c = r.comparison().filter(|_| f.status == FitStatus::Converged);
        BeamRecord {
            feed: r.feed,
            pol: r.pol,
            band: r.band.map(|b| b.index),
            freq_ghz: r.band.map(|b| b.frequency_ghz),
            status: f.status.to_string(),
            x0_m: fitted(b.center.x),
            x0_err_m: fitted(f.x0_err),
            y0_m: fitted(b.center.y),
            y0_err_m: fitted(f.y0_err),
            fwhm_major_m: fitted(b.fwhm_major),
            fwhm_major_err_m: fitted(f.fwhm_major_err),
            fwhm_minor_m: fitted(b.fwhm_minor),
            fwhm_minor_err_m: fitted(f.fwhm_minor_err),
            theta_rad: fitted(b.theta),
            theta_err_rad: fitted(f.theta_err),
            peak: fitted(f.peak),
            chi2_red: fitted(f.chi2_red),
            predicted: r.predicted.map(|p| PredictedRecord {
                x0_m: p.center.x,
                y0_m: p.center.y,
                fwhm_major_m: p.fwhm_major,
                fwhm_minor_m: p.fwhm_minor,
                theta_rad: number(p.theta),
                freq_ghz: r.predicted_freq_ghz.and_then(number),
            }),
            dx_m: c.and_then(|c| number(c.offset.x)),
            dy_m: c.and_then(|c| number(c.offset.y)),
            dx_sig: c.and_then(|c| number(c.offset_sig.x)),
            dy_sig: c.and_then(|c| number(c.offset_sig.y)),
            fwhm_major_ratio: c.and_then(|c| number(c.fwhm_major_ratio)),
            fwhm_minor_ratio: c.and_then(|c| number(c.fwhm_minor_ratio)),
        }
    }
}

impl Summary {
    /// The summary of what the report says (`sections`) and the band fits behind it.
    pub fn new(context: &ReportContext, sections: ReportSections<'_>, bands: &[FeedResult]) -> Summary {
        let ReportSections { results, summary, assessment } = sections;
        let (series, warnings) = (&assessment.bands, &assessment.warnings);
        Summary {
            software: "hotspot".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            command: std::env::args().collect(),
            created_utc: utc_string(crate::clock::unix_now()),
            // The report's context leaves what it does not know empty (a run has dwells).
            inputs: (!context.inputs.is_empty()).then(|| context.inputs.clone()),
            mirror: (!context.mirror.is_empty()).then(|| context.mirror.clone()),
            run_dir: (!context.run_dir.is_empty()).then(|| context.run_dir.clone()),
            run_start_utc: context.start.map(utc_string),
            run_end_utc: context.end.map(utc_string),
            dwells: (context.dwells > 0).then_some(context.dwells),
            clock_offset_s: context.clock_offset.and_then(number),
            drift: context.drift.clone(),
            maps: results.len(),
            converged: results.iter().filter(|r| r.fit.status == FitStatus::Converged).count(),
            headline: summary.map(|s| Headline {
                beams: s.beams,
                mean_offset_m: [s.mean_offset.x, s.mean_offset.y],
                offset_spread_m: [s.offset_spread.x, s.offset_spread.y],
                mean_fwhm_ratio: s.mean_fwhm_ratio,
                fwhm_ratio_spread: s.fwhm_ratio_spread,
            }),
            diagnosis: assessment.diagnosis.clone(),
            alignment: assessment.alignment.as_ref().map(AlignmentRecord::of),
            warnings: warnings.to_vec(),
            beams: results.iter().map(BeamRecord::of).collect(),
            band_beams: bands.iter().map(BeamRecord::of).collect(),
            band_scaling: series
                .iter()
                .map(|s| ScalingRecord {
                    feed: s.coadd.feed,
                    pol: s.coadd.pol,
                    alpha: s.exponent.and_then(|e| number(e.0)),
                    alpha_err: s.exponent.and_then(|e| number(e.1)),
                    bands: s.exponent.map_or(s.points.len(), |e| e.2),
                })
                .collect(),
            stage_seconds: crate::progress::Timings::default(),
        }
    }

    /// The document as `summary.json` holds it.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| Error::Runtime(e.to_string()))
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let text = self.to_json()?;
        write_atomically(path, |out| out.write_all(text.as_bytes()))
    }

    pub fn read(path: &Path) -> Result<Summary> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            Error::input(Location::file(path).at_line(e.line() as u64), format!("not a hotspot summary: {e}"))
        })
    }
}
