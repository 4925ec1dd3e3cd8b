//! Beams on the mirror: the elliptical Gaussian model and the predicted-beam table.
//!
//! Convention (docs/formats.md): centroid (x0, y0) in m; `fwhm_major >= fwhm_minor`; `theta` is
//! the angle of the major axis from +x toward +y, in [0, π); FWHM = 2√(2 ln 2) σ.

pub mod fit;
pub mod optics;
pub mod predicted;
pub mod results;
pub mod spectral;

use std::path::Path;

use crate::csvio::CsvTable;
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

/// FWHM / σ of a Gaussian.
pub fn fwhm_per_sigma() -> f64 {
    2.0 * (2.0 * 2f64.ln()).sqrt()
}

/// An elliptical Gaussian beam with unit peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianBeam {
    pub center: Point,
    pub fwhm_major: f64,
    pub fwhm_minor: f64,
    pub theta: f64,
}

impl GaussianBeam {
    /// Relative response at `p` (1 at the centroid).
    pub fn response(&self, p: Point) -> f64 {
        let d = p - self.center;
        let (s, c) = self.theta.sin_cos();
        let along = d.x * c + d.y * s;
        let across = -d.x * s + d.y * c;
        let (sa, sb) = (self.fwhm_major / fwhm_per_sigma(), self.fwhm_minor / fwhm_per_sigma());
        (-0.5 * ((along / sa).powi(2) + (across / sb).powi(2))).exp()
    }

    /// The same beam with both widths scaled.
    pub fn scaled(&self, factor: f64) -> GaussianBeam {
        GaussianBeam { fwhm_major: self.fwhm_major * factor, fwhm_minor: self.fwhm_minor * factor, ..*self }
    }
}

/// One row of a Gaussian-parameter predicted-beam table; `pol` None stands for `*`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamEntry {
    pub feed: u32,
    pub pol: Option<u32>,
    pub beam: GaussianBeam,
    /// The frequency (GHz) this beam is predicted at; None: the same at every frequency.
    pub freq_ghz: Option<f64>,
}

/// Frequencies (GHz) a prediction may be made at: TIME observes 186–324 GHz, and anything
/// from 1 GHz to 10 THz is a frequency an optical model can be asked about; beyond, the
/// value is a unit mistake (Hz, MHz) or a corrupt number.
pub const PREDICTED_FREQUENCY_GHZ: std::ops::RangeInclusive<f64> = 1.0..=10_000.0;

/// The optional `freq_ghz` of a prediction row at `column`: None when the column is absent
/// or the cell empty (a frequency-independent row), else a finite frequency in
/// [`PREDICTED_FREQUENCY_GHZ`].
pub fn read_frequency(r: &crate::csvio::CsvRow, column: Option<usize>) -> Result<Option<f64>> {
    let Some(column) = column.filter(|&c| !r.raw(c).trim().is_empty()) else { return Ok(None) };
    let ghz = r.parse::<f64>(column, "a frequency in GHz")?;
    if !(ghz.is_finite() && PREDICTED_FREQUENCY_GHZ.contains(&ghz)) {
        return Err(Error::input(
            r.location(column),
            format!(
                "{ghz} GHz: expected a frequency from {} to {} GHz",
                PREDICTED_FREQUENCY_GHZ.start(),
                PREDICTED_FREQUENCY_GHZ.end()
            ),
        ));
    }
    Ok(Some(ghz))
}

/// Refuses a prediction in which one (feed, pol) mixes rows with and without a frequency
/// (which of them would a map be compared with?) or predicts one frequency twice (within
/// [`spectral::SAME_FREQUENCY_GHZ`]). `line` gives each entry's line in `source` (None for a
/// fitted grid, whose rows are many).
pub fn check_frequencies(entries: &[BeamEntry], source: &Path, line: &dyn Fn(usize) -> Option<u64>) -> Result<()> {
    for (k, e) in entries.iter().enumerate() {
        for earlier in entries[..k].iter().filter(|o| o.feed == e.feed && o.pol == e.pol) {
            let problem = match (earlier.freq_ghz, e.freq_ghz) {
                (Some(_), None) | (None, Some(_)) => Some("mixes rows with and without freq_ghz".to_string()),
                (Some(a), Some(b)) if (a - b).abs() <= spectral::SAME_FREQUENCY_GHZ => {
                    Some(format!("is predicted twice at {b} GHz (rows within {} GHz)", spectral::SAME_FREQUENCY_GHZ))
                }
                _ => None,
            };
            if let Some(problem) = problem {
                let pol = e.pol.map_or_else(|| "*".to_string(), |p| p.to_string());
                let mut at = Location::file(source).at_column("freq_ghz");
                if let Some(n) = line(k) {
                    at = at.at_line(n);
                }
                return Err(Error::input(at, format!("feed {} pol {pol} {problem}", e.feed)));
            }
        }
    }
    Ok(())
}

pub const BEAM_COLUMNS: [&str; 7] = ["feed", "pol", "x0_m", "y0_m", "fwhm_major_m", "fwhm_minor_m", "theta_rad"];

/// Narrowest beam (FWHM, m) a beam table may give: a micrometre, far below any beam a
/// millimetre-wave feed makes on a mirror.
pub const MIN_FWHM_M: f64 = 1e-6;

/// Reads `feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad` (pol may be `*`), with an
/// optional `freq_ghz` (rows without one are frequency-independent).
pub fn read_beam_table(path: &Path) -> Result<Vec<BeamEntry>> {
    let table = CsvTable::read(path)?;
    let c: Vec<usize> = BEAM_COLUMNS.iter().map(|n| table.column(n)).collect::<Result<_>>()?;
    let frequency = table.optional_column("freq_ghz");
    table.require_rows("one row per feed (and polarisation)")?;
    let mut lines = Vec::new();
    let entries = table
        .rows()
        .map(|r| {
            let pol = match r.raw(c[1]) {
                "*" => None,
                _ => Some(r.parse::<u32>(c[1], "a polarisation index or *")?),
            };
            let (major, minor) = (r.f64(c[4])?, r.f64(c[5])?);
            if !(major > 0.0 && minor > 0.0 && major >= minor) {
                return Err(Error::input(
                    r.location(c[4]),
                    format!("need fwhm_major >= fwhm_minor > 0, found {major}, {minor}"),
                ));
            }
            // A beam on a mirror: a centre at 1e308 or a width of 1e-300 is no beam, and
            // every figure and grid scaled by it (drawn, sampled, fitted) stops making sense.
            for (k, value) in [(c[4], major), (c[5], minor)] {
                if !(MIN_FWHM_M..=crate::geometry::LARGEST_M).contains(&value) {
                    return Err(Error::input(
                        r.location(k),
                        format!(
                            "{value} m: expected a beam width from {MIN_FWHM_M} to {} m",
                            crate::geometry::LARGEST_M
                        ),
                    ));
                }
            }
            let (x, y) = (r.f64(c[2])?, r.f64(c[3])?);
            for (k, value) in [(c[2], x), (c[3], y)] {
                if value.abs() > crate::geometry::LARGEST_M {
                    return Err(Error::input(
                        r.location(k),
                        format!(
                            "{value} m: expected a centre within ±{} m of the mapper origin",
                            crate::geometry::LARGEST_M
                        ),
                    ));
                }
            }
            lines.push(r.line());
            Ok(BeamEntry {
                feed: r.parse(c[0], "a feed index")?,
                pol,
                beam: GaussianBeam {
                    center: Point::new(x, y),
                    fwhm_major: major,
                    fwhm_minor: minor,
                    theta: r.f64(c[6])?,
                },
                freq_ghz: read_frequency(&r, frequency)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    check_frequencies(&entries, path, &|k| lines.get(k).copied())?;
    Ok(entries)
}

/// The `pol` label of maps that co-add every polarisation of a feed.
pub const COMBINED_POL: u32 = 2;

/// The beam of (feed, pol): an exact pol match first, then a `*` row; for a combined
/// map ([`COMBINED_POL`]), the feed's beam when all its polarisations predict the same.
pub fn beam_for(entries: &[BeamEntry], feed: u32, pol: u32) -> Option<GaussianBeam> {
    let exact = entries.iter().find(|e| e.feed == feed && e.pol == Some(pol));
    let any = || entries.iter().find(|e| e.feed == feed && e.pol.is_none());
    let shared = || {
        let mut beams = entries.iter().filter(|e| e.feed == feed).map(|e| e.beam);
        let first = beams.next()?;
        beams.all(|b| b == first).then_some(first)
    };
    exact.or_else(any).map(|e| e.beam).or_else(|| if pol == COMBINED_POL { shared() } else { None })
}

/// `band` as `maps.parquet` and `fits.csv` store it: −1 for the co-add of every spectral
/// channel.
pub const COADD_BAND: i32 = -1;

/// A spectral band a map was co-added over: its index among the reduction's bands and its
/// centre frequency (the mean nominal frequency of its spectral channels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    pub index: u32,
    /// Centre frequency (GHz), as `maps.parquet` and `fits.csv` store it.
    pub frequency_ghz: f64,
}

impl Band {
    /// Whether `ghz` can be a band's centre frequency as a file records it: finite and in
    /// 1 MHz .. 1 PHz (anything else is a corrupt value, not a band).
    pub fn plausible_frequency_ghz(ghz: f64) -> bool {
        ghz.is_finite() && (1e-3..1e6).contains(&ghz)
    }
}
