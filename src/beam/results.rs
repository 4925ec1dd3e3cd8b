//! Fits of every map in `maps.parquet`, compared with the predicted beams, written as
//! `fits.csv` (docs/formats.md), with the per-mirror summary that points at causes: a
//! common offset (frame registration or mirror alignment) or a common FWHM ratio (focus).

use std::collections::BTreeMap;
use std::path::Path;

use polars::prelude::*;

use crate::beam::fit::{fit_map, BeamFit, FitStatus, Sample};
use crate::beam::predicted::read_predicted;
use crate::beam::{beam_for, BeamEntry};
use crate::csvio::{fmt_f64, write_csv};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

/// One feed/pol's fit and, when predicted, the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedResult {
    pub feed: u32,
    pub pol: u32,
    pub fit: BeamFit,
    pub predicted: Option<crate::beam::GaussianBeam>,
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

/// Reads `maps.parquet` into samples per (feed, pol).
pub fn read_maps(path: &Path) -> Result<BTreeMap<(u32, u32), Vec<Sample>>> {
    let file = std::fs::File::open(path).map_err(|e| Error::reading(path, e))?;
    let frame =
        ParquetReader::new(file).finish().map_err(|e| Error::input(Location::file(path), format!("Parquet: {e}")))?;
    let column = |name: &str| -> Result<Vec<f64>> {
        let c = frame.column(name).map_err(|_| Error::input(Location::file(path).at_column(name), "missing column"))?;
        let c = c
            .cast(&DataType::Float64)
            .map_err(|e| Error::input(Location::file(path).at_column(name), e.to_string()))?;
        Ok(c.f64().map_err(|e| Error::Runtime(e.to_string()))?.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    };
    let (feed, pol, x, y, value, sigma) =
        (column("feed")?, column("pol")?, column("x_m")?, column("y_m")?, column("value")?, column("sigma")?);
    let mut maps: BTreeMap<(u32, u32), Vec<Sample>> = BTreeMap::new();
    for k in 0..feed.len() {
        maps.entry((feed[k] as u32, pol[k] as u32)).or_default().push(Sample {
            position: Point::new(x[k], y[k]),
            value: value[k],
            sigma: sigma[k],
        });
    }
    Ok(maps)
}

/// Fits every map and attaches the prediction of its feed/pol.
pub fn fit_all(maps: &BTreeMap<(u32, u32), Vec<Sample>>, predicted: &[BeamEntry], snr_min: f64) -> Vec<FeedResult> {
    maps.iter()
        .map(|(&(feed, pol), samples)| FeedResult {
            feed,
            pol,
            fit: fit_map(samples, snr_min),
            predicted: beam_for(predicted, feed, pol),
        })
        .collect()
}

/// Writes `fits.csv`.
pub fn write_fits(path: &Path, results: &[FeedResult]) -> Result<()> {
    let names = ["x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m", "theta_rad", "peak", "offset"];
    let mut header: Vec<String> = vec!["feed".into(), "pol".into()];
    header.extend(names.iter().map(|n| n.to_string()));
    header.extend(names.iter().map(|n| format!("{n}_err")));
    header.extend(["chi2_red", "status", "round"].map(String::from));
    header.extend(
        [
            "pred_x0_m",
            "pred_y0_m",
            "pred_fwhm_major_m",
            "pred_fwhm_minor_m",
            "pred_theta_rad",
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
        ]
        .map(String::from),
    );
    let rows = results.iter().map(|r| {
        let f = &r.fit;
        let b = &f.beam;
        let mut row = vec![r.feed.to_string(), r.pol.to_string()];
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

/// Fits every map of a `maps.parquet` file against the predictions (if any).
pub fn fit_file(maps_path: &Path, predicted: Option<&Path>, snr_min: f64) -> Result<Vec<FeedResult>> {
    let maps = read_maps(maps_path)?;
    let predicted = predicted.map(read_predicted).transpose()?.unwrap_or_default();
    Ok(fit_all(&maps, &predicted, snr_min))
}

/// `hotspot fit`: fits `maps.parquet`, compares with predictions, writes `fits.csv`.
pub fn fit_maps(
    maps_path: &Path,
    predicted: Option<&Path>,
    out: &Path,
    snr_min: f64,
) -> Result<(Vec<FeedResult>, Option<MirrorSummary>)> {
    let results = fit_file(maps_path, predicted, snr_min)?;
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    write_fits(&out.join("fits.csv"), &results)?;
    let summary = summarise(&results);
    Ok((results, summary))
}
