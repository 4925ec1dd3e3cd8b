//! Predicted beams from the optical model, in either of the two docs/formats.md forms: a table
//! of Gaussian parameters, or gridded predicted intensity (`feed,pol,x_m,y_m,intensity`,
//! optionally with `freq_ghz` after `pol`) that is fitted here with the measurement's own
//! fitter, so that both sides of the comparison are reduced to Gaussian parameters by one
//! method.

use std::collections::BTreeMap;
use std::path::Path;

use crate::beam::fit::{fit_map, FitStatus, Sample};
use crate::beam::{check_frequencies, read_beam_table, read_frequency, BeamEntry, GaussianBeam};
use crate::csvio::CsvTable;
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

/// Reads a predicted-beam file, choosing the form from its header.
pub fn read_predicted(path: &Path) -> Result<Vec<BeamEntry>> {
    let table = CsvTable::read(path)?;
    if table.optional_column("intensity").is_some() {
        fit_gridded(&table)
    } else {
        read_beam_table(path)
    }
}

/// A model position and its predicted intensity.
type GridPoint = (Point, f64);

/// Fits one Gaussian per (feed, pol, frequency) of a gridded prediction.
fn fit_gridded(table: &CsvTable) -> Result<Vec<BeamEntry>> {
    let c: Vec<usize> =
        ["feed", "pol", "x_m", "y_m", "intensity"].iter().map(|n| table.column(n)).collect::<Result<_>>()?;
    let frequency = table.optional_column("freq_ghz");
    table.require_rows("gridded predicted intensity, several points per feed")?;
    // Keyed by the frequency's bits: one grid per exact value written (`predict` writes
    // each frequency's rows with one value).
    type GridKey = (u32, Option<u32>, Option<u64>);
    let mut grids: BTreeMap<GridKey, Vec<GridPoint>> = BTreeMap::new();
    for r in table.rows() {
        let pol = match r.raw(c[1]) {
            "*" => None,
            _ => Some(r.parse::<u32>(c[1], "a polarisation index or *")?),
        };
        let feed = r.parse::<u32>(c[0], "a feed index")?;
        let ghz = read_frequency(&r, frequency)?.map(f64::to_bits);
        grids.entry((feed, pol, ghz)).or_default().push((Point::new(r.f64(c[2])?, r.f64(c[3])?), r.f64(c[4])?));
    }
    let entries = grids
        .into_iter()
        .map(|((feed, pol, ghz), points)| {
            let freq_ghz = ghz.map(f64::from_bits);
            match fit_intensity(&points) {
                Ok(beam) => Ok(BeamEntry { feed, pol, beam, freq_ghz }),
                Err(status) => {
                    let pol_text = pol.map_or_else(|| "*".to_string(), |p| p.to_string());
                    let at = freq_ghz.map_or_else(String::new, |f| format!(" at {f} GHz"));
                    Err(Error::input(
                        Location::file(table.source()),
                        format!(
                            "the gridded prediction for feed {feed} pol {pol_text}{at} ({} points) could not be \
                             fitted with a Gaussian (status {status}); it must contain the whole main lobe",
                            points.len(),
                        ),
                    ))
                }
            }
        })
        .collect::<Result<Vec<_>>>()?;
    check_frequencies(&entries, table.source(), &|_| None)?;
    Ok(entries)
}

/// The Gaussian that the measurement's fitter finds in a noise-free gridded intensity (model
/// positions and values), or the fitter's status when it finds none.
pub fn fit_intensity(points: &[(Point, f64)]) -> std::result::Result<GaussianBeam, FitStatus> {
    // The model is noise-free: a uniform σ far below the peak makes every sample count
    // equally and keeps the detection test out of the way; the parameters do not depend on
    // the σ's scale.
    let peak = points.iter().map(|(_, v)| v.abs()).fold(0.0, f64::max);
    let sigma = if peak > 0.0 { peak * 1e-6 } else { 1.0 };
    let samples: Vec<Sample> = points.iter().map(|&(position, value)| Sample { position, value, sigma }).collect();
    let fit = fit_map(&samples, 5.0);
    if fit.status == FitStatus::Converged {
        Ok(fit.beam)
    } else {
        Err(fit.status)
    }
}
