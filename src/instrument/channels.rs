//! Channel maps (`channels.csv`: `channel,mce,mux_row,mux_col,feed,pol,spec,good`): which
//! detector each timestream channel is — spatial feed, polarisation, spectral channel.
//!
//! The full TIME map is built from the real one-MCE layout (`mux_col,mux_row,feed,spec`,
//! 960 optical detectors: 30 columns × 32 rows; the dark-SQUID row 32 and columns 30–31
//! carry no detector) by taking MCE index = polarisation and the same layout on both.
//! That is an assumption; a user-supplied map always overrides it.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use crate::csvio::{write_csv, CsvTable};
use crate::error::{Error, Location, Result};

pub const CHANNEL_COLUMNS: [&str; 8] = ["channel", "mce", "mux_row", "mux_col", "feed", "pol", "spec", "good"];
/// TIME's band edges (Hz): its spectral channels span 186–324 GHz.
pub const TIME_BAND_HZ: (f64, f64) = (186e9, 324e9);
/// Spectral channels across the band (`spec` 0 is the lowest frequency).
pub const SPECTRAL_CHANNELS: u32 = 60;

/// Nominal centre frequency (Hz) of spectral channel `spec`: evenly spaced across the band,
/// channel 0 at its low edge and channel 59 at its high edge. Nominal — the real channels'
/// centres are set by the grating and have not been measured into this project — but every
/// stage (the synthetic instrument, spectral bands, the report) uses this one model.
pub fn nominal_frequency_hz(spec: u32) -> f64 {
    let (low, high) = TIME_BAND_HZ;
    low + (high - low) * f64::from(spec) / f64::from(SPECTRAL_CHANNELS - 1)
}

/// The dark-SQUID mux row of TIME's MCEs.
pub const DARK_ROW: u32 = 32;

/// Index limits (exclusive): an MCE has 41 rows (32 on TIME's) of 32 columns; feeds,
/// polarisations and spectral channels are counted by the map itself, and these caps only
/// keep an impossible index from sizing an allocation.
const MCES: u32 = 16;
const MUX_ROWS: u32 = 41;
const MUX_COLUMNS: u32 = 32;
const POLARISATIONS: u32 = 16;
const INDICES: u32 = 10_000;

/// An index in `0..limit`, refused naming the row and column otherwise.
fn bounded(row: &crate::csvio::CsvRow, column: usize, what: &str, limit: u32) -> Result<u32> {
    let value = row.parse::<u32>(column, "a non-negative integer")?;
    if value >= limit {
        return Err(Error::input(row.location(column), format!("{what} {value} is out of range (0..{limit})")));
    }
    Ok(value)
}

/// One detector channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub channel: String,
    pub mce: u32,
    pub mux_row: u32,
    pub mux_col: u32,
    pub feed: u32,
    pub pol: u32,
    pub spec: u32,
    pub good: bool,
}

/// A channel map.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChannelMap {
    pub channels: Vec<ChannelInfo>,
}

/// The MCE channel name of a mux position.
pub fn channel_name(mce: u32, row: u32, col: u32) -> String {
    format!("m{mce}r{row:02}c{col:02}")
}

impl ChannelMap {
    /// Reads `channels.csv`.
    pub fn read(path: &Path) -> Result<ChannelMap> {
        let table = CsvTable::read(path)?;
        let columns: Vec<usize> = CHANNEL_COLUMNS.iter().map(|c| table.column(c)).collect::<Result<_>>()?;
        table.require_rows("one row per detector channel")?;
        let mut seen = HashSet::new();
        let mut channels = Vec::with_capacity(table.len());
        for row in table.rows() {
            let limits = [0, MCES, MUX_ROWS, MUX_COLUMNS, INDICES, POLARISATIONS, INDICES];
            let names = ["", "MCE index", "mux row", "mux column", "feed", "polarisation", "spectral index"];
            let number = |i: usize| bounded(&row, columns[i], names[i], limits[i]);
            let good = match row.raw(columns[7]) {
                "1" | "true" | "True" => true,
                "0" | "false" | "False" => false,
                other => {
                    return Err(Error::input(row.location(columns[7]), format!("expected 0 or 1, found {other:?}")))
                }
            };
            let info = ChannelInfo {
                channel: row.raw(columns[0]).to_string(),
                mce: number(1)?,
                mux_row: number(2)?,
                mux_col: number(3)?,
                feed: number(4)?,
                pol: number(5)?,
                spec: number(6)?,
                good,
            };
            if !seen.insert(info.channel.clone()) {
                return Err(Error::input(row.location(columns[0]), format!("channel {} listed twice", info.channel)));
            }
            channels.push(info);
        }
        Ok(ChannelMap { channels })
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let rows = self.channels.iter().map(|c| {
            vec![
                c.channel.clone(),
                c.mce.to_string(),
                c.mux_row.to_string(),
                c.mux_col.to_string(),
                c.feed.to_string(),
                c.pol.to_string(),
                c.spec.to_string(),
                u8::from(c.good).to_string(),
            ]
        });
        write_csv(path, &CHANNEL_COLUMNS, rows)
    }

    /// The full TIME array from the one-MCE layout file (`mux_col,mux_row,feed,spec,…`):
    /// both MCEs, MCE index = polarisation, same layout on both.
    pub fn time_from_layout(layout: &Path) -> Result<ChannelMap> {
        let table = CsvTable::read(layout)?;
        let (col, row, feed, spec) =
            (table.column("mux_col")?, table.column("mux_row")?, table.column("feed")?, table.column("spec")?);
        table.require_rows("one row per optical detector")?;
        let mut entries = Vec::new();
        let mut positions = HashSet::new();
        for r in table.rows() {
            let (c, m) = (bounded(&r, col, "mux column", MUX_COLUMNS)?, bounded(&r, row, "mux row", MUX_ROWS)?);
            if m >= DARK_ROW {
                return Err(Error::input(
                    r.location(row),
                    format!("mux row {m} is the dark-SQUID row, not an optical detector"),
                ));
            }
            // One detector per mux position: a repeat would give two channels one name.
            if !positions.insert((c, m)) {
                return Err(Error::input(
                    r.location(col),
                    format!("mux position row {m}, column {c} is listed twice: each position is one detector"),
                ));
            }
            entries.push((c, m, bounded(&r, feed, "feed", INDICES)?, bounded(&r, spec, "spectral index", INDICES)?));
        }
        let channels = (0..2u32)
            .flat_map(|mce| {
                entries.iter().map(move |&(c, m, f, s)| ChannelInfo {
                    channel: channel_name(mce, m, c),
                    mce,
                    mux_row: m,
                    mux_col: c,
                    feed: f,
                    pol: mce,
                    spec: s,
                    good: true,
                })
            })
            .collect();
        Ok(ChannelMap { channels })
    }

    /// The built-in TIME layout (`data/instrument/time_layout_pol0.csv`, a copy of the
    /// real one-MCE map): (mux_col, mux_row, feed, spec) per optical detector.
    pub fn time_layout() -> Vec<(u32, u32, u32, u32)> {
        let text = include_str!("../../data/instrument/time_layout_pol0.csv");
        let table =
            CsvTable::parse(Path::new("<built-in TIME layout>"), text.as_bytes()).expect("built-in layout parses");
        let c = ["mux_col", "mux_row", "feed", "spec"].map(|n| table.column(n).expect("built-in layout columns"));
        table.rows().map(|r| c.map(|i| r.parse::<u32>(i, "an index").expect("built-in layout values")).into()).collect()
    }

    /// The channels read out by one MCE (a flat file holds one MCE's channels).
    pub fn of_mce(&self, mce: usize) -> ChannelMap {
        ChannelMap { channels: self.channels.iter().filter(|c| c.mce as usize == mce).cloned().collect() }
    }

    /// The channel names, in map order.
    pub fn names(&self) -> Vec<&str> {
        self.channels.iter().map(|c| c.channel.as_str()).collect()
    }

    /// Channels of the map that the timestreams lack, as an error naming them.
    pub fn check_against(&self, available: &[String], map_source: &Path, data_source: &Path) -> Result<()> {
        let have: HashSet<&str> = available.iter().map(String::as_str).collect();
        let missing: Vec<&str> =
            self.channels.iter().map(|c| c.channel.as_str()).filter(|c| !have.contains(c)).collect();
        if missing.is_empty() {
            return Ok(());
        }
        let shown: Vec<&str> = missing.iter().take(8).copied().collect();
        Err(Error::input(
            Location::file(map_source).at_column("channel"),
            format!(
                "{} mapped channels are not in {} (e.g. {}{})",
                missing.len(),
                data_source.display(),
                shown.join(", "),
                if missing.len() > shown.len() { ", ..." } else { "" }
            ),
        ))
    }

    /// The channels a spectral-channel and polarisation selection keeps (`None`: all).
    pub fn selected(&self, specs: Option<&[u32]>, pols: Option<&[u32]>) -> ChannelMap {
        let keeps = |list: Option<&[u32]>, value: u32| list.is_none_or(|l| l.contains(&value));
        let channels = self.channels.iter().filter(|c| keeps(specs, c.spec) && keeps(pols, c.pol)).cloned().collect();
        ChannelMap { channels }
    }

    /// Why a selection keeps no channel, as (the selection it comes from, `specs` or
    /// `pols`, and what is wrong, with the ranges this map holds); `None` when it keeps one.
    /// Callers name the selection their way (a flag, a batch key).
    pub fn selection_problem(&self, specs: Option<&[u32]>, pols: Option<&[u32]>) -> Option<(&'static str, String)> {
        if self.channels.is_empty() || !self.selected(specs, pols).channels.is_empty() {
            return None;
        }
        let holds = format!(
            "the channel map holds specs {} and pols {}",
            index_ranges(self.channels.iter().map(|c| c.spec)),
            index_ranges(self.channels.iter().map(|c| c.pol))
        );
        // The selection that is empty on its own is the one to name; else the two together.
        let empty_alone = |specs, pols| self.selected(specs, pols).channels.is_empty();
        let shown = |list: &[u32]| index_ranges(list.iter().copied());
        Some(match (specs, pols) {
            (Some(s), _) if empty_alone(Some(s), None) => {
                ("specs", format!("{} selects no channel: {holds}", shown(s)))
            }
            (_, Some(p)) if empty_alone(None, Some(p)) => ("pols", format!("{} selects no channel: {holds}", shown(p))),
            (Some(s), Some(p)) => ("specs", format!("{} with pols {} selects no channel: {holds}", shown(s), shown(p))),
            _ => return None,
        })
    }

    /// Channels per (feed, pol).
    pub fn by_feed_pol(&self) -> BTreeMap<(u32, u32), Vec<&ChannelInfo>> {
        let mut groups: BTreeMap<(u32, u32), Vec<&ChannelInfo>> = BTreeMap::new();
        for c in &self.channels {
            groups.entry((c.feed, c.pol)).or_default().push(c);
        }
        groups
    }
}

/// Indices as compact ranges, `0-59` or `0-3,7,9-10`, for messages.
pub fn index_ranges(values: impl Iterator<Item = u32>) -> String {
    let set: std::collections::BTreeSet<u32> = values.collect();
    let mut parts: Vec<String> = Vec::new();
    let mut run: Option<(u32, u32)> = None;
    for v in set {
        run = match run {
            Some((a, b)) if v == b + 1 => Some((a, v)),
            Some((a, b)) => {
                parts.push(if a == b { a.to_string() } else { format!("{a}-{b}") });
                Some((v, v))
            }
            None => Some((v, v)),
        };
    }
    if let Some((a, b)) = run {
        parts.push(if a == b { a.to_string() } else { format!("{a}-{b}") });
    }
    parts.join(",")
}
