//! The files a reduction leaves in its output directory, each with its one typed writer
//! and reader: `lockin.parquet`, `maps.parquet` (with its `channel_weights.csv`), `qa.csv`,
//! `phases.csv` and `provenance.json` (columns in docs/formats.md), plus the names of every other file
//! later stages put there, so no stage spells a file name itself.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use polars::prelude::*;
use serde::{Deserialize, Serialize};

use crate::beam::fit::Sample;
use crate::beam::spectral::{ChannelWeight, MapWeights};
use crate::beam::{Band, COADD_BAND};
use crate::csvio::{fmt_f64, write_atomically, write_csv, CsvTable};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::reduce::calibrate::PhaseCal;
use crate::reduce::coadd::Pixel;
use crate::reduce::parquet_writer::write_table;
use crate::reduce::qa::ChannelQa;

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

/// One dwell × channel lock-in: in units of the on–off step.
#[derive(Debug, Clone, PartialEq)]
pub struct LockinRow {
    pub point_id: u32,
    pub channel: String,
    /// The channel's detector and the dwell's position, so the table reads without joins.
    pub feed: u32,
    pub pol: u32,
    pub spec: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub i: f64,
    pub q: f64,
    pub amp: f64,
    pub phase: f64,
    pub sigma: f64,
    pub n_used: u32,
    pub n_masked: u32,
}

/// `lockin.parquet` as its columns, a row per channel and dwell: built straight from the
/// lock-ins (a row struct with its own copy of the channel name, then the columns copied
/// out of those rows, cost a quarter of a second on a 1920-channel mirror).
#[derive(Debug, Default)]
pub struct LockinColumns<'a> {
    pub point_id: Vec<u32>,
    pub channel: Vec<&'a str>,
    pub feed: Vec<u32>,
    pub pol: Vec<u32>,
    pub spec: Vec<u32>,
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub i: Vec<f64>,
    pub q: Vec<f64>,
    pub amp: Vec<f64>,
    pub phase: Vec<f64>,
    pub sigma: Vec<f64>,
    pub n_used: Vec<u32>,
    pub n_masked: Vec<u32>,
}

/// Writes `lockin.parquet` (its rows read back as [`LockinRow`]s with [`read_lockin`]).
pub fn write_lockin(path: &Path, table: LockinColumns<'_>) -> Result<()> {
    write_table(
        path,
        vec![
            Column::new("point_id".into(), table.point_id),
            Column::new("channel".into(), table.channel),
            Column::new("feed".into(), table.feed),
            Column::new("pol".into(), table.pol),
            Column::new("spec".into(), table.spec),
            Column::new("x_m".into(), table.x_m),
            Column::new("y_m".into(), table.y_m),
            Column::new("i".into(), table.i),
            Column::new("q".into(), table.q),
            Column::new("amp".into(), table.amp),
            Column::new("phase".into(), table.phase),
            Column::new("sigma".into(), table.sigma),
            Column::new("n_used".into(), table.n_used),
            Column::new("n_masked".into(), table.n_masked),
        ],
    )
}

/// Reads `lockin.parquet`.
pub fn read_lockin(path: &Path) -> Result<Vec<LockinRow>> {
    let table = ParquetTable::read(path)?;
    let (ids, channels) = (table.integers::<u32>("point_id")?, table.strings("channel")?);
    let (i, q, amp, phase, sigma) =
        (table.f64s("i")?, table.f64s("q")?, table.f64s("amp")?, table.f64s("phase")?, table.f64s("sigma")?);
    let (used, masked) = (table.integers::<u32>("n_used")?, table.integers::<u32>("n_masked")?);
    let (feed, pol, spec) =
        (table.integers::<u32>("feed")?, table.integers::<u32>("pol")?, table.integers::<u32>("spec")?);
    let (x, y) = (table.f64s("x_m")?, table.f64s("y_m")?);
    Ok((0..ids.len())
        .map(|k| LockinRow {
            point_id: ids[k],
            channel: channels[k].clone(),
            feed: feed[k],
            pol: pol[k],
            spec: spec[k],
            x_m: x[k],
            y_m: y[k],
            i: i[k],
            q: q[k],
            amp: amp[k],
            phase: phase[k],
            sigma: sigma[k],
            n_used: used[k],
            n_masked: masked[k],
        })
        .collect())
}

/// One map pixel of one (feed, pol): of the co-add of every spectral channel (`band`
/// None) or of one spectral band.
#[derive(Debug, Clone, PartialEq)]
pub struct MapRow {
    pub feed: u32,
    pub pol: u32,
    pub band: Option<u32>,
    pub pixel: Pixel,
}

/// Every map of a reduction, pixel by pixel, in file order, the spectral bands some of
/// them are of, and the spectral channels each co-adds with their weights (empty for a
/// maps file without its `channel_weights.csv`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Maps {
    pub rows: Vec<MapRow>,
    pub bands: Vec<Band>,
    pub weights: MapWeights,
}

/// The file of channel weights, beside `maps.parquet`.
const CHANNEL_WEIGHTS: &str = "channel_weights.csv";

/// `channel_weights.csv`'s columns.
const WEIGHT_COLUMNS: [&str; 6] = ["feed", "pol", "band", "spec", "freq_ghz", "weight"];

/// Writes `channel_weights.csv`: a row per co-added map (band −1: the co-add) and channel.
fn write_weights(path: &Path, weights: &MapWeights) -> Result<()> {
    let rows = weights.iter().flat_map(|(&(feed, pol, band), channels)| {
        channels.iter().map(move |c| {
            vec![
                feed.to_string(),
                pol.to_string(),
                band.map_or(COADD_BAND, |b| b as i32).to_string(),
                c.spec.to_string(),
                fmt_f64(c.freq_ghz),
                fmt_f64(c.weight),
            ]
        })
    });
    write_csv(path, &WEIGHT_COLUMNS, rows)
}

/// Reads `channel_weights.csv`, refusing values no reduction writes.
fn read_weights(path: &Path) -> Result<MapWeights> {
    let table = CsvTable::read(path)?;
    let c: Vec<usize> = WEIGHT_COLUMNS.iter().map(|n| table.column(n)).collect::<Result<_>>()?;
    let mut weights = MapWeights::new();
    for r in table.rows() {
        let band = r.parse::<i64>(c[2], "a band index (−1: the co-add)")?;
        let band = match band {
            b if b == i64::from(COADD_BAND) => None,
            b => {
                Some(u32::try_from(b).ok().filter(|b| *b < crate::instrument::channels::SPECTRAL_CHANNELS).ok_or_else(
                    || Error::input(r.location(c[2]), format!("band {b} is neither −1 (the co-add) nor a band")),
                )?)
            }
        };
        let spec = r.parse::<u32>(c[3], "a spectral channel index")?;
        if spec >= crate::instrument::channels::SPECTRAL_CHANNELS {
            return Err(Error::input(r.location(c[3]), format!("spectral channel {spec}: TIME has 0 to 59")));
        }
        let freq_ghz = r.f64(c[4])?;
        if !Band::plausible_frequency_ghz(freq_ghz) {
            return Err(Error::input(r.location(c[4]), format!("{freq_ghz} GHz is not a channel's frequency")));
        }
        let weight = r.f64(c[5])?;
        if weight < 0.0 {
            return Err(Error::input(r.location(c[5]), format!("{weight}: a weight is ≥ 0")));
        }
        let key = (r.parse::<u32>(c[0], "a feed index")?, r.parse::<u32>(c[1], "a polarisation index")?, band);
        weights.entry(key).or_default().push(ChannelWeight { spec, freq_ghz, weight });
    }
    Ok(weights)
}

/// One gridded map, ready to draw or save as an image.
#[derive(Debug, Clone, PartialEq)]
pub struct MapImage {
    pub feed: u32,
    pub pol: u32,
    /// None: the co-add of every spectral channel.
    pub band: Option<Band>,
    pub cols: usize,
    pub rows: usize,
    /// Centre of pixel (0, 0) and the pixel pitch (m).
    pub x0: f64,
    pub y0: f64,
    pub dx: f64,
    pub dy: f64,
    /// Row-major, row 0 = lowest y; NaN where there is no value.
    pub values: Vec<f64>,
    pub sigmas: Vec<f64>,
}

impl MapImage {
    pub fn extent_mm(&self) -> ((f64, f64), (f64, f64)) {
        // One row or column has no pitch of its own: draw its pixel 1 cm wide.
        let pitch = |d: f64| if d != 0.0 && d.is_finite() { d.abs() } else { 0.01 };
        let half = (pitch(self.dx) / 2.0, pitch(self.dy) / 2.0);
        let x1 = self.x0 + (self.cols as f64 - 1.0) * self.dx;
        let y1 = self.y0 + (self.rows as f64 - 1.0) * self.dy;
        (((self.x0 - half.0) * 1e3, (x1 + half.0) * 1e3), ((self.y0 - half.1) * 1e3, (y1 + half.1) * 1e3))
    }
}

/// Largest grid a map may span (rows × columns of cells): 4 million cells is a 2000 × 2000
/// map, beyond any scan; a corrupt index must not size the image buffer.
const MAX_MAP_CELLS: usize = 4_000_000;

/// Which map each row of `maps.parquet` belongs to.
#[derive(Clone, Copy)]
struct MapKeys<'a> {
    feed: &'a [u32],
    pol: &'a [u32],
    band: &'a [i32],
}

/// Refuses rows no reduction writes: indices beyond any grid, two pixels in one cell,
/// positions that are not finite or lie beyond ±100 m, infinite values or negative σ.
fn check_map_rows(path: &Path, keys: MapKeys<'_>, row: &[i32], col: &[i32], f: [&Vec<f64>; 4]) -> Result<()> {
    let [x, y, value, sigma] = f;
    let MapKeys { feed, pol, band } = keys;
    let grid = -1..=crate::plan::MAX_GRID_INDEX;
    let mut cells = std::collections::HashSet::new();
    let mut extent: BTreeMap<(u32, u32), (usize, usize)> = BTreeMap::new();
    for k in 0..feed.len() {
        let at = |column: &str| Location::file(path).at_column(column);
        let problem = if !grid.contains(&row[k]) || !grid.contains(&col[k]) {
            Some(("row", format!("grid cell ({}, {}) lies outside -1 .. {}", row[k], col[k], grid.end())))
        } else if !(x[k].is_finite() && y[k].is_finite()) || x[k].abs().max(y[k].abs()) > crate::geometry::LARGEST_M {
            Some(("x_m", format!("position ({}, {}) m is not within ±100 m", x[k], y[k])))
        } else if value[k].is_infinite() {
            Some(("value", format!("{} is not a map value (finite, or NaN for no data)", value[k])))
        } else if sigma[k] < 0.0 || sigma[k].is_infinite() {
            Some(("sigma", format!("{} is not an uncertainty (finite and ≥ 0, or NaN)", sigma[k])))
        } else if row[k] >= 0 && col[k] >= 0 && !cells.insert((feed[k], pol[k], band[k], row[k], col[k])) {
            let what = format!("feed {} pol {} band {}", feed[k], pol[k], band[k]);
            Some(("row", format!("{what} has two pixels in cell ({}, {})", row[k], col[k])))
        } else {
            None
        };
        if let Some((column, message)) = problem {
            return Err(Error::input(at(column), format!("row {}: {message}", k + 1)));
        }
        if row[k] >= 0 && col[k] >= 0 && band[k] == COADD_BAND {
            let e = extent.entry((feed[k], pol[k])).or_default();
            *e = (e.0.max(row[k] as usize + 1), e.1.max(col[k] as usize + 1));
        }
    }
    if let Some(((f, p), (rows, cols))) = extent.into_iter().find(|(_, (r, c))| r * c > MAX_MAP_CELLS) {
        return Err(Error::input(
            Location::file(path).at_column("row"),
            format!("the map of feed {f} pol {p} spans {rows} × {cols} cells: at most {MAX_MAP_CELLS}"),
        ));
    }
    Ok(())
}

/// The fitter's samples of a map's pixels.
fn samples_of(rows: &[&MapRow]) -> Vec<Sample> {
    rows.iter().map(|r| Sample { position: r.pixel.position, value: r.pixel.value, sigma: r.pixel.sigma }).collect()
}

/// The bands a `maps.parquet` holds: one frequency per band index, finite and positive.
fn band_list(path: &Path, band: &[i32], frequency: &[f64]) -> Result<Vec<Band>> {
    let mut bands: BTreeMap<u32, f64> = BTreeMap::new();
    for (k, (&b, &f)) in band.iter().zip(frequency).enumerate() {
        let at = |column: &str| Location::file(path).at_column(column);
        let Ok(index) = u32::try_from(b) else {
            if b != COADD_BAND {
                return Err(Error::input(
                    at("band"),
                    format!("row {}: band {b} is neither −1 (co-add) nor ≥ 0", k + 1),
                ));
            }
            continue;
        };
        if !Band::plausible_frequency_ghz(f) {
            return Err(Error::input(at("freq_ghz"), format!("row {}: band {index} at {f} GHz", k + 1)));
        }
        if bands.insert(index, f).is_some_and(|earlier| earlier != f) {
            return Err(Error::input(at("freq_ghz"), format!("row {}: band {index} has two frequencies", k + 1)));
        }
    }
    if bands.len() > crate::instrument::channels::SPECTRAL_CHANNELS as usize {
        return Err(Error::input(Location::file(path).at_column("band"), format!("{} bands: at most 60", bands.len())));
    }
    Ok(bands.into_iter().map(|(index, f)| Band { index, frequency_ghz: f }).collect())
}

/// Least-squares line v = a + b·i through (index, value) pairs: a grid's origin and pitch
/// from its pixels' indices and positions.
fn line(points: &[(f64, f64)]) -> (f64, f64) {
    let n = points.len() as f64;
    let (sx, sy) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
    let (mx, my) = (sx / n, sy / n);
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    (my - b * mx, b)
}

impl Maps {
    /// Writes `maps.parquet` and, beside it, `channel_weights.csv` (the two travel together:
    /// the weights say what each map co-adds).
    pub fn write(&self, path: &Path) -> Result<()> {
        let beside = path.parent().unwrap_or(Path::new("."));
        write_weights(&ReductionPaths::new(beside).channel_weights(), &self.weights)?;
        let rows = &self.rows;
        let f = |get: fn(&MapRow) -> f64| rows.iter().map(get).collect::<Vec<f64>>();
        write_table(
            path,
            vec![
                Column::new("feed".into(), rows.iter().map(|r| r.feed).collect::<Vec<_>>()),
                Column::new("pol".into(), rows.iter().map(|r| r.pol).collect::<Vec<_>>()),
                Column::new(
                    "band".into(),
                    rows.iter().map(|r| r.band.map_or(COADD_BAND, |b| b as i32)).collect::<Vec<_>>(),
                ),
                Column::new("freq_ghz".into(), rows.iter().map(|r| self.frequency_ghz(r.band)).collect::<Vec<_>>()),
                Column::new("row".into(), rows.iter().map(|r| r.pixel.row).collect::<Vec<_>>()),
                Column::new("col".into(), rows.iter().map(|r| r.pixel.col).collect::<Vec<_>>()),
                Column::new("x_m".into(), f(|r| r.pixel.position.x)),
                Column::new("y_m".into(), f(|r| r.pixel.position.y)),
                Column::new("value".into(), f(|r| r.pixel.value)),
                Column::new("sigma".into(), f(|r| r.pixel.sigma)),
                Column::new("n_channels".into(), rows.iter().map(|r| r.pixel.n_channels as u32).collect::<Vec<_>>()),
            ],
        )
    }

    /// Reads `maps.parquet`.
    pub fn read(path: &Path) -> Result<Maps> {
        let table = ParquetTable::read(path)?;
        let (feed, pol) = (table.integers::<u32>("feed")?, table.integers::<u32>("pol")?);
        let (row, col) = (table.integers::<i32>("row")?, table.integers::<i32>("col")?);
        let (x, y, value, sigma) = (table.f64s("x_m")?, table.f64s("y_m")?, table.f64s("value")?, table.f64s("sigma")?);
        // Older files may lack the channel count; it is informative only.
        let n = table.integers::<u32>("n_channels").unwrap_or_else(|_| vec![0; feed.len()]);
        // Files from before spectral bands hold the co-add only.
        let band: Vec<i32> = match table.has("band") {
            true => table.integers::<i32>("band")?,
            false => vec![COADD_BAND; feed.len()],
        };
        let frequency = if table.has("freq_ghz") { table.f64s("freq_ghz")? } else { vec![f64::NAN; feed.len()] };
        check_map_rows(path, MapKeys { feed: &feed, pol: &pol, band: &band }, &row, &col, [&x, &y, &value, &sigma])?;
        let bands = band_list(path, &band, &frequency)?;
        // Maps from before channel weights (or copied without them) have none.
        let weights_file = ReductionPaths::new(path.parent().unwrap_or(Path::new("."))).channel_weights();
        let weights = if weights_file.exists() { read_weights(&weights_file)? } else { MapWeights::new() };
        let rows = (0..feed.len())
            .map(|k| MapRow {
                feed: feed[k],
                pol: pol[k],
                band: u32::try_from(band[k]).ok(),
                pixel: Pixel {
                    row: row[k],
                    col: col[k],
                    position: Point::new(x[k], y[k]),
                    value: value[k],
                    sigma: sigma[k],
                    n_channels: n[k] as usize,
                },
            })
            .collect();
        Ok(Maps { rows, bands, weights })
    }

    /// The centre frequency (GHz) of a band's maps; for the co-add, the mean of the bands'
    /// (NaN without bands: the co-add's channels are not known here).
    fn frequency_ghz(&self, band: Option<u32>) -> f64 {
        let of = |b: &Band| b.frequency_ghz;
        match band {
            Some(index) => self.bands.iter().find(|b| b.index == index).map_or(f64::NAN, of),
            None if self.bands.is_empty() => f64::NAN,
            None => self.bands.iter().map(of).sum::<f64>() / self.bands.len() as f64,
        }
    }

    /// The co-added maps' rows per (feed, pol).
    fn groups(&self) -> BTreeMap<(u32, u32), Vec<&MapRow>> {
        let mut groups: BTreeMap<(u32, u32), Vec<&MapRow>> = BTreeMap::new();
        for r in self.rows.iter().filter(|r| r.band.is_none()) {
            groups.entry((r.feed, r.pol)).or_default().push(r);
        }
        groups
    }

    /// The fitter's samples of the co-added maps, per (feed, pol).
    pub fn samples(&self) -> BTreeMap<(u32, u32), Vec<Sample>> {
        self.groups().into_iter().map(|(key, rows)| (key, samples_of(&rows))).collect()
    }

    /// The fitter's samples of each spectral band's maps, per (feed, pol, band).
    pub fn band_samples(&self) -> BTreeMap<(u32, u32, u32), Vec<Sample>> {
        let mut groups: BTreeMap<(u32, u32, u32), Vec<&MapRow>> = BTreeMap::new();
        for r in &self.rows {
            if let Some(band) = r.band {
                groups.entry((r.feed, r.pol, band)).or_default().push(r);
            }
        }
        groups.into_iter().map(|(key, rows)| (key, samples_of(&rows))).collect()
    }

    /// One image per (feed, pol) of the co-adds; pixels with a negative row or column are
    /// left out.
    pub fn images(&self) -> Vec<MapImage> {
        images_of(self.groups().into_iter().map(|((feed, pol), rows)| ((feed, pol, None), rows)).collect(), &[])
    }

    /// One image per (feed, pol, band) of the spectral bands' maps.
    pub fn band_images(&self) -> Vec<MapImage> {
        let mut groups: BTreeMap<(u32, u32, Option<u32>), Vec<&MapRow>> = BTreeMap::new();
        for r in self.rows.iter().filter(|r| r.band.is_some()) {
            groups.entry((r.feed, r.pol, r.band)).or_default().push(r);
        }
        images_of(groups, &self.bands)
    }
}

/// The images of maps grouped by (feed, pol, band index among `bands`).
fn images_of(groups: BTreeMap<(u32, u32, Option<u32>), Vec<&MapRow>>, bands: &[Band]) -> Vec<MapImage> {
    // Maps without one gridded pixel have no image.
    groups
        .into_iter()
        .filter_map(|(key, members)| {
            let members: Vec<&MapRow> = members.into_iter().filter(|r| r.pixel.row >= 0 && r.pixel.col >= 0).collect();
            (!members.is_empty()).then_some((key, members))
        })
        .map(|((feed, pol, index), members)| {
            let band = index.and_then(|i| bands.iter().find(|b| b.index == i).copied());
            let rows = members.iter().map(|r| r.pixel.row as usize).max().unwrap_or(0) + 1;
            let cols = members.iter().map(|r| r.pixel.col as usize).max().unwrap_or(0) + 1;
            let along_x: Vec<(f64, f64)> =
                members.iter().map(|r| (f64::from(r.pixel.col), r.pixel.position.x)).collect();
            let along_y: Vec<(f64, f64)> =
                members.iter().map(|r| (f64::from(r.pixel.row), r.pixel.position.y)).collect();
            let ((x0, dx), (y0, dy)) = (line(&along_x), line(&along_y));
            let mut values = vec![f64::NAN; rows * cols];
            let mut sigmas = vec![f64::NAN; rows * cols];
            for r in &members {
                let index = r.pixel.row as usize * cols + r.pixel.col as usize;
                values[index] = r.pixel.value;
                sigmas[index] = r.pixel.sigma;
            }
            MapImage { feed, pol, band, cols, rows, x0, y0, dx, dy, values, sigmas }
        })
        .collect()
}

/// Writes `qa.csv`: each selected channel's QA.
pub fn write_qa(path: &Path, channels: &[&str], quality: &[ChannelQa]) -> Result<()> {
    let rows = channels.iter().zip(quality).map(|(c, q)| {
        vec![
            c.to_string(),
            fmt_f64(q.sigma),
            fmt_f64(q.nan_fraction),
            fmt_f64(q.railed_fraction),
            q.jumps.to_string(),
            q.flag.map_or_else(String::new, |f| f.to_string()),
        ]
    });
    write_csv(path, &["channel", "sigma", "nan_fraction", "railed_fraction", "flux_jumps", "flag"], rows)
}

/// Writes `phases.csv`: each channel's phase calibration.
pub fn write_phases(path: &Path, channels: &[&str], phases: &[Option<PhaseCal>]) -> Result<()> {
    let rows = channels.iter().zip(phases).map(|(c, p)| {
        vec![
            c.to_string(),
            p.map_or_else(String::new, |p| fmt_f64(p.phase)),
            p.and_then(|p| p.tau).map_or_else(String::new, fmt_f64),
            p.map_or(0, |p| p.dwells_used).to_string(),
        ]
    });
    write_csv(path, &["channel", "phase_rad", "tau_s", "dwells_used"], rows)
}

/// `provenance.json`: what was reduced, how, and what came out. Fields are in the
/// alphabetical order the file has always had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub inputs: Vec<InputFile>,
    pub parameters: Parameters,
    pub results: ResultsRecord,
    pub software: Software,
}

/// An input file. On disk `path` is relative to the reduction directory when the two
/// share a root, so a reduction moved together with its inputs still finds them, and
/// `absolute` is where it was when reduced; in memory (after [`Provenance::read`]) `path`
/// is wherever the file is found now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub absolute: Option<String>,
    pub sha256: String,
}

impl InputFile {
    /// An input at its absolute, symlink-free location (as given if that cannot be found).
    pub fn located(path: &Path, sha256: String) -> InputFile {
        let absolute = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()).display().to_string();
        InputFile { path: absolute.clone(), absolute: Some(absolute), sha256 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Software {
    pub name: String,
    pub version: String,
    /// The command that made the reduction (program arguments, as given).
    #[serde(default)]
    pub command: Vec<String>,
    /// When it was made (RFC 3339 UTC).
    #[serde(default)]
    pub created_utc: String,
}

/// `target` relative to the directory `base` (both made absolute and free of `..`), or
/// None when they share no root.
fn relative_to(base: &Path, target: &Path) -> Option<PathBuf> {
    let (base, target) = (std::fs::canonicalize(base).ok()?, std::fs::canonicalize(target).ok()?);
    let common = base.components().zip(target.components()).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return None;
    }
    let mut relative = PathBuf::new();
    for _ in base.components().skip(common) {
        relative.push("..");
    }
    relative.extend(target.components().skip(common));
    Some(relative)
}

/// Every setting of the reduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Parameters {
    /// The start time given for archive files without times of their own.
    #[serde(default)]
    pub archive_t0: Option<f64>,
    pub baseline_order: usize,
    /// "auto (±R s)" or "S s".
    pub clock_offset: String,
    pub combine_pols: bool,
    pub drift_correction: bool,
    pub max_masked_fraction: f64,
    pub memory_mb: f64,
    pub phase_snr_min: f64,
    pub pixel_m: Option<[f64; 2]>,
    pub pols: Option<Vec<u32>>,
    /// How spectral channels were grouped into bands mapped on their own (none: co-add only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec_bands: Option<String>,
    pub specs: Option<Vec<u32>>,
    pub spike_dilate_samples: usize,
    pub spike_threshold_sigma: f64,
}

/// A spectral band the reduction mapped: its index in `maps.parquet`/`fits.csv`, its
/// nominal centre frequency and the spectral channels it co-adds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandRecord {
    pub band: u32,
    pub freq_ghz: f64,
    pub specs: Vec<u32>,
}

/// The wide clock search as recorded: its reach and grid, the best offset on the grid, the
/// best competing offset outside its main lobe, and how many σ of power separate them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockSearchRecord {
    pub range_s: f64,
    pub step_s: f64,
    pub best_s: f64,
    pub runner_up_s: Option<f64>,
    pub significance_sigma: Option<f64>,
}

/// What the reduction found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsRecord {
    /// The spectral bands mapped beside the co-add; none in older records.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bands: Vec<BandRecord>,
    pub blocks: usize,
    pub channels_flagged: BTreeMap<String, usize>,
    pub channels_used: usize,
    pub clock_offset_interval_s: Option<[f64; 2]>,
    pub clock_offset_s: f64,
    /// Channels that see their beam away from their feed's; older records have none.
    #[serde(default)]
    pub misassigned_channels: Vec<crate::reduce::MisassignedChannel>,
    /// The wide clock search, where one ran; older records have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_search: Option<ClockSearchRecord>,
    pub dwells: usize,
    pub dwells_flagged: usize,
    pub maps: usize,
    pub tie_point_gain_scatter: Option<f64>,
    /// The tie-point drift test and what it applied; older records have none.
    #[serde(default)]
    pub drift: Option<crate::reduce::drift::DriftReport>,
    /// Gaps the timestream files record; older records have none.
    #[serde(default)]
    pub timestream_gaps: Vec<String>,
    /// Wall time of each stage of the reduction, in order (`stage`, `seconds`).
    #[serde(default)]
    pub stage_seconds: crate::progress::Timings,
}

impl Provenance {
    /// The inputs as a file in `folder` records them: each path relative to the folder
    /// when the two share a root (so the folder can move with its inputs), and absolute.
    pub fn inputs_from(&self, folder: &Path) -> Vec<InputFile> {
        let mut inputs = self.inputs.clone();
        for input in &mut inputs {
            let file = PathBuf::from(&input.path);
            if let Some(relative) = relative_to(folder, &file) {
                input.path = relative.display().to_string();
            }
        }
        inputs
    }

    /// Writes the record with input paths relative to the file's folder (and absolute).
    pub fn write(&self, path: &Path) -> Result<()> {
        let base = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let mut stored = self.clone();
        stored.inputs = self.inputs_from(base);
        let text = serde_json::to_string_pretty(&stored).map_err(|e| Error::Runtime(e.to_string()))?;
        write_atomically(path, |out| out.write_all(text.as_bytes()))
    }

    /// Reads the record; each input's `path` becomes where the file is now: the stored
    /// relative path from this folder if the file is there (the reduction moved with its
    /// inputs), else the absolute path it was reduced from.
    pub fn read(path: &Path) -> Result<Provenance> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let mut provenance: Provenance = serde_json::from_str(&text).map_err(|e| {
            Error::input(Location::file(path).at_line(e.line() as u64), format!("not a hotspot provenance record: {e}"))
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for input in &mut provenance.inputs {
            let stored = Path::new(&input.path);
            let here = if stored.is_absolute() { stored.to_path_buf() } else { base.join(stored) };
            // Where it is now, in order: beside the moved reduction, where it was reduced
            // from, or — records older than relative paths — relative to the working folder.
            let candidates =
                [Some(here.clone()), input.absolute.as_ref().map(PathBuf::from), Some(stored.to_path_buf())];
            let found = candidates.into_iter().flatten().find_map(|p| std::fs::canonicalize(p).ok()).unwrap_or(here);
            input.path = found.display().to_string();
        }
        Ok(provenance)
    }

    /// The run directory the reduction read (the folder of its `dwells.csv`).
    pub fn run_dir(&self) -> Option<PathBuf> {
        self.inputs
            .iter()
            .map(|i| Path::new(&i.path))
            .find(|p| p.ends_with("dwells.csv"))?
            .parent()
            .map(Path::to_path_buf)
    }

    /// The timestream files it read (Parquet or MCE flat files).
    pub fn timestreams(&self) -> Vec<PathBuf> {
        self.inputs
            .iter()
            .map(|i| PathBuf::from(&i.path))
            .filter(|p| p.extension().is_some_and(|e| e == "parquet" || e == "dat" || e == "nc"))
            .collect()
    }

    /// The channel map it used.
    pub fn channel_map(&self) -> Option<PathBuf> {
        self.inputs.iter().map(|i| PathBuf::from(&i.path)).find(|p| {
            p.extension().is_some_and(|e| e == "csv") && !p.ends_with("dwells.csv") && !p.ends_with("chop_edges.csv")
        })
    }
}
