//! The files a reduction leaves in its output directory, each with its one typed writer
//! and reader: `lockin.parquet`, `maps.parquet` (with its `channel_weights.csv`), `qa.csv`,
//! `phases.csv` and `provenance.json` (columns in docs/formats.md), plus the names of every other file
//! later stages put there, so no stage spells a file name itself.
//!
//! Each format has a submodule of its own (`qa.csv` and `phases.csv`, two small per-channel
//! tables, share one); everything is re-exported here, so callers name
//! `reduce::products::X` whatever file `X` lives in.

use std::path::{Path, PathBuf};

use polars::prelude::*;

use crate::error::{Error, Location, Result};

mod channel_tables;
mod lockin_table;
mod maps;
mod provenance;

pub use channel_tables::{write_phases, write_qa};
pub use lockin_table::{read_lockin, write_lockin, LockinColumns, LockinRow};
pub use maps::{MapImage, MapRow, Maps};
pub use provenance::{BandRecord, ClockSearchRecord, InputFile, Parameters, Provenance, ResultsRecord, Software};

/// Where each output of a reduction lives.
#[derive(Debug, Clone, PartialEq)]
pub struct ReductionPaths {
    pub dir: PathBuf,
}

impl ReductionPaths {
    pub fn new(dir: &Path) -> ReductionPaths {
        ReductionPaths { dir: dir.to_path_buf() }
    }
    pub fn lockin(&self) -> PathBuf {
        self.dir.join("lockin.parquet")
    }
    pub fn maps(&self) -> PathBuf {
        self.dir.join("maps.parquet")
    }
    /// Each co-added map's spectral channels and their weights (beside `maps.parquet`).
    pub fn channel_weights(&self) -> PathBuf {
        self.dir.join(CHANNEL_WEIGHTS)
    }
    pub fn qa(&self) -> PathBuf {
        self.dir.join("qa.csv")
    }
    pub fn phases(&self) -> PathBuf {
        self.dir.join("phases.csv")
    }
    pub fn provenance(&self) -> PathBuf {
        self.dir.join("provenance.json")
    }
    pub fn fits(&self) -> PathBuf {
        self.dir.join("fits.csv")
    }
    /// The prediction a report used, kept with the reduction.
    pub fn predicted(&self) -> PathBuf {
        self.dir.join("predicted_beams.csv")
    }
    pub fn map_dir(&self) -> PathBuf {
        self.dir.join("maps")
    }
    pub fn map_fits(&self, feed: u32, pol: u32) -> PathBuf {
        self.map_dir().join(format!("feed{feed:02}_pol{pol}.fits"))
    }
    pub fn map_png(&self, feed: u32, pol: u32) -> PathBuf {
        self.map_dir().join(format!("feed{feed:02}_pol{pol}.png"))
    }
    /// A spectral band's map: `maps/feed{FF}_pol{P}_band{B}.fits`.
    pub fn band_map_fits(&self, feed: u32, pol: u32, band: u32) -> PathBuf {
        self.map_dir().join(format!("feed{feed:02}_pol{pol}_band{band}.fits"))
    }
    pub fn band_map_png(&self, feed: u32, pol: u32, band: u32) -> PathBuf {
        self.map_dir().join(format!("feed{feed:02}_pol{pol}_band{band}.png"))
    }
    /// An image's FITS and PNG paths: the co-add's or its band's.
    pub fn image_files(&self, image: &MapImage) -> (PathBuf, PathBuf) {
        match image.band {
            None => (self.map_fits(image.feed, image.pol), self.map_png(image.feed, image.pol)),
            Some(b) => {
                (self.band_map_fits(image.feed, image.pol, b.index), self.band_map_png(image.feed, image.pol, b.index))
            }
        }
    }
    /// Residual map and cuts of a converged beam.
    pub fn residual_png(&self, feed: u32, pol: u32) -> PathBuf {
        self.map_dir().join(format!("feed{feed:02}_pol{pol}_residual.png"))
    }
    pub fn panel(&self) -> PathBuf {
        self.map_dir().join("panel.png")
    }
    /// Offsets and FWHM ratios per feed (written when there is a prediction).
    pub fn alignment(&self) -> PathBuf {
        self.map_dir().join("alignment.png")
    }
    /// Beam size against frequency (written when there are band fits).
    pub fn band_sizes(&self) -> PathBuf {
        self.map_dir().join("band_sizes.png")
    }
    pub fn report_md(&self) -> PathBuf {
        self.dir.join("report.md")
    }
    pub fn report_html(&self) -> PathBuf {
        self.dir.join("report.html")
    }
    pub fn summary(&self) -> PathBuf {
        self.dir.join("summary.json")
    }
    pub fn recording(&self) -> PathBuf {
        self.dir.join("beammap.rrd")
    }
    /// The files the reduction stage writes (what `report` and `publish` read).
    pub fn reduction_files(&self) -> Vec<PathBuf> {
        vec![self.lockin(), self.maps(), self.channel_weights(), self.qa(), self.phases(), self.provenance()]
    }
}

/// The file of channel weights, beside `maps.parquet`.
const CHANNEL_WEIGHTS: &str = "channel_weights.csv";

/// A Parquet file read whole, with typed column access that names the file and column.
struct ParquetTable<'a> {
    path: &'a Path,
    frame: DataFrame,
}

impl<'a> ParquetTable<'a> {
    fn read(path: &'a Path) -> Result<ParquetTable<'a>> {
        let file = std::fs::File::open(path).map_err(|e| Error::reading(path, e))?;
        let frame = crate::error::guard_decoder(path, "Parquet", || {
            ParquetReader::new(file).finish().map_err(|e| Error::input(Location::file(path), format!("Parquet: {e}")))
        })?;
        Ok(ParquetTable { path, frame })
    }

    fn has(&self, name: &str) -> bool {
        self.frame.column(name).is_ok()
    }

    /// A numeric column as f64 (NaN for nulls).
    fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        let at = || Location::file(self.path).at_column(name);
        let c = self.frame.column(name).map_err(|_| Error::input(at(), "missing column"))?;
        let c = c.cast(&DataType::Float64).map_err(|e| Error::input(at(), e.to_string()))?;
        Ok(c.f64().map_err(|e| Error::input(at(), e.to_string()))?.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }

    /// A numeric column as whole numbers of type `T`, refusing fractions and out-of-range values.
    fn integers<T: TryFrom<i64>>(&self, name: &str) -> Result<Vec<T>> {
        self.f64s(name)?
            .into_iter()
            .enumerate()
            .map(|(k, v)| {
                let whole = (v.fract() == 0.0 && v.abs() < 9e15).then_some(v as i64);
                whole.and_then(|w| T::try_from(w).ok()).ok_or_else(|| {
                    Error::input(
                        Location::file(self.path).at_column(name),
                        format!("row {}: {v} is not a valid {name}", k + 1),
                    )
                })
            })
            .collect()
    }

    fn strings(&self, name: &str) -> Result<Vec<String>> {
        let at = || Location::file(self.path).at_column(name);
        let c = self.frame.column(name).map_err(|_| Error::input(at(), "missing column"))?;
        let c = c.str().map_err(|e| Error::input(at(), e.to_string()))?;
        Ok(c.iter().map(|v| v.unwrap_or_default().to_string()).collect())
    }
}
