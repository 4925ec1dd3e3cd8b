//! `maps.parquet` and the `channel_weights.csv` beside it: every gridded map of a reduction
//! pixel by pixel, checked as it is read, and the images and fitter samples made from it.

use std::collections::BTreeMap;
use std::path::Path;

use polars::prelude::*;

use super::{ParquetTable, ReductionPaths};
use crate::beam::fit::Sample;
use crate::beam::spectral::{ChannelWeight, MapWeights};
use crate::beam::{Band, COADD_BAND};
use crate::csvio::{fmt_f64, write_csv, CsvTable};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::reduce::coadd::Pixel;
use crate::reduce::parquet_writer::write_table;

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
