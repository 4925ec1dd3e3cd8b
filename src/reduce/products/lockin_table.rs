//! `lockin.parquet`: a row per dwell and channel of lock-in results, written straight from
//! the reduction's columns and read back as typed rows.

use std::path::Path;

use polars::prelude::*;

use super::ParquetTable;
use crate::error::Result;
use crate::reduce::parquet_writer::write_table;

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
