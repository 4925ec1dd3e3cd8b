//! TIME's netCDF archives as a timestream source (docs/formats.md): `raw_mce_<UTC>.nc`
//! files, netCDF4-classic (HDF5 storage), one record per second of 100 frames of both
//! MCEs, read with the pure-Rust `netcdf-reader`.
//!
//! A file set is ordered by sync number (not by name) and must not overlap. Sample times
//! are `offset + sync / 100 Hz`; each file's offset comes from its `time` variable where
//! that holds real stamps, else from `hk_time` (the median of NTP − sync/100, its spread
//! reported), else from a given start time. Records the writer left all zero (its "frame
//! size changed" fallback), records whose chunks it never wrote (unallocated: HDF5 gives
//! the fill value 9.97e36 for them, which is not data), sync jumps and frame-counter jumps
//! are reported as gaps; the missing frames are absent from the time axis — gaps in time,
//! never interpolated.
//! An MCE whose variables are all zero is simply absent; channels are named
//! `m{mce}r{row:02}c{col:02}` for every row/column that reported (`mce{m}_on_off`).

use std::path::{Path, PathBuf};

use hdf5_reader::Hdf5File;
use netcdf_reader::NcFile;
use rayon::prelude::*;

use crate::error::{Error, Location, Result};

mod chunks;
mod read;
mod scan;
use chunks::RecordChunks;
use scan::{scan, Scanned};

/// Rows, columns and frames per record of `mce{m}_raw_data_all`.
pub const RAW_ROWS: usize = 33;
pub const RAW_COLS: usize = 32;
pub const FRAMES_PER_RECORD: usize = 100;
/// Header values per frame, and where the frame counter and sync number sit among them.
const HEADER_VALUES: usize = 17;
const FRAME_COUNTER: usize = 6;
const SYNC_BOX_NUM: usize = 15;
/// Sync numbers advance at this rate (Hz).
pub const SYNC_RATE_HZ: f64 = 100.0;
/// Records per unit of parallel work: where records are decoded whole, 16 s of both MCEs
/// stage 2 × 16 × 845 kB of f64; where they are read in place, nothing is staged.
const RECORDS_PER_READ: u32 = 16;
/// Largest archive accepted: records per file (a file holds 100 by the writer's rule).
const MAX_RECORDS: usize = 100_000;

/// Where a file's sample times come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeSource {
    /// The `time` variable's UTC stamps.
    Time,
    /// `hk_time`'s NTP stamps; the spread (s, half the 16–84 % range) of NTP − sync/100.
    HkTime { spread: f64 },
    /// A start time given by the user for the first frame of the set.
    Given,
}

impl std::fmt::Display for TimeSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TimeSource::Time => write!(f, "`time` (UTC stamps)"),
            TimeSource::HkTime { spread } => write!(f, "`hk_time` (NTP, spread {:.2} ms)", spread * 1e3),
            TimeSource::Given => write!(f, "the given start time"),
        }
    }
}

/// A break in the frames of a file set.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    pub file: PathBuf,
    /// Record of the file where the break is seen.
    pub record: usize,
    /// Frames missing (by sync number).
    pub frames: u64,
    pub reason: String,
}

/// One archive file, opened.
struct ArchiveFile {
    path: PathBuf,
    nc: NcFile,
    /// The same mapped bytes seen as HDF5, for the in-place reads of `chunks`.
    hdf5: Hdf5File,
    /// Per MCE, where each record's raw data lies (None: read through `nc`).
    chunks: [Option<RecordChunks>; 2],
    records: usize,
    time_source: TimeSource,
    other_variables: Vec<String>,
    strings: Vec<(String, String)>,
}

/// Where a kept frame lives: file, record, frame within the record.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FrameAt {
    file: u32,
    record: u32,
    k: u8,
}

/// A channel's place in the raw array.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ChannelAt {
    mce: usize,
    row: usize,
    col: usize,
}

/// A set of archive files on one time axis, opened for streaming.
pub struct Archive {
    files: Vec<ArchiveFile>,
    pub times: Vec<f64>,
    pub channels: Vec<String>,
    frames: Vec<FrameAt>,
    places: Vec<ChannelAt>,
    pub gaps: Vec<Gap>,
    /// MCEs read out (0, 1).
    pub mces: Vec<usize>,
}

fn nc_error(path: &Path, variable: &str, e: impl std::fmt::Display) -> Error {
    Error::input(Location::file(path).at_column(variable), format!("netCDF: {e}"))
}

/// The `.nc` files named: files as given, directories expanded to the `.nc` files in them.
pub fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for path in paths {
        if path.is_dir() {
            let entries = std::fs::read_dir(path).map_err(|e| Error::reading(path, e))?;
            let mut found: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "nc"))
                .collect();
            if found.is_empty() {
                return Err(Error::input(Location::file(path), "no .nc archive files in this folder"));
            }
            found.sort();
            out.extend(found);
        } else {
            out.push(path.clone());
        }
    }
    // Only regular files are archive members: opening a FIFO named `*.nc` waits for a
    // writer forever, and a device or socket is no archive either.
    if let Some(odd) = out.iter().find(|p| std::fs::metadata(p).is_ok_and(|m| !m.is_file())) {
        return Err(Error::input(
            Location::file(odd),
            "not a regular file (a FIFO, device, socket or folder): archive members must be regular .nc files",
        ));
    }
    Ok(out)
}

/// Whether a path names archive files (a `.nc` file, or a folder holding some).
pub fn is_archive(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "nc")
        || (path.is_dir()
            && std::fs::read_dir(path)
                .map(|mut d| d.any(|e| e.is_ok_and(|e| e.path().extension().is_some_and(|x| x == "nc"))))
                .unwrap_or(false))
}

impl Archive {
    /// Opens a file set; `t0` (UNIX s of the first frame) stands in for files without time.
    pub fn open(paths: &[PathBuf], t0: Option<f64>) -> Result<Archive> {
        let paths = expand(paths)?;
        if let Some(t) = t0.filter(|t| !crate::clock::UNIX_TIMES.contains(t)) {
            return Err(Error::input(
                Location::file(paths.first().map_or(Path::new(""), PathBuf::as_path)).at_column("time"),
                format!("start time {t}: not a UNIX time a measurement can carry (2001 to 5138)"),
            ));
        }
        let scanned: Vec<Result<Scanned>> =
            paths.par_iter().map(|p| crate::error::guard_decoder(p, "netCDF", || scan(p))).collect();
        let mut scanned: Vec<Scanned> = scanned.into_iter().collect::<Result<_>>()?;
        let first_sync = |s: &Scanned| s.frames.iter().flatten().next().map_or(f64::INFINITY, |f| f[0].0);
        // Ordered by sync number, not by name.
        scanned.sort_by(|a, b| first_sync(a).total_cmp(&first_sync(b)));
        let mces: Vec<usize> = (0..2).filter(|&m| scanned.iter().any(|s| s.present[m])).collect();
        let mut places = Vec::new();
        for &mce in &mces {
            for row in 0..RAW_ROWS {
                for col in 0..RAW_COLS {
                    if scanned.iter().any(|s| s.reported[mce][row * RAW_COLS + col]) {
                        places.push(ChannelAt { mce, row, col });
                    }
                }
            }
        }
        let channels = places.iter().map(|p| format!("m{}r{:02}c{:02}", p.mce, p.row, p.col)).collect();
        let (mut times, mut frames, mut gaps) = (Vec::new(), Vec::new(), Vec::new());
        let mut last: Option<(f64, f64)> = None;
        // Frames an all-zero record accounts for: the sync jump after it is that record.
        let mut explained = 0.0;
        let given_offset = t0.map(|t| t - scanned.first().map_or(0.0, first_sync) / SYNC_RATE_HZ);
        for (f, s) in scanned.iter().enumerate() {
            let path = &s.file.path;
            let Some(offset) = s.offset.or(given_offset) else {
                return Err(Error::input(
                    Location::file(path).at_column("time"),
                    "neither `time` nor `hk_time` holds times in this file: give the start time of the first frame",
                ));
            };
            for (record, values) in s.frames.iter().enumerate() {
                let values = match values {
                    Ok(values) => values,
                    Err(reason) => {
                        gaps.push(Gap {
                            file: path.clone(),
                            record,
                            frames: FRAMES_PER_RECORD as u64,
                            reason: reason.clone(),
                        });
                        explained += FRAMES_PER_RECORD as f64;
                        continue;
                    }
                };
                for (k, &(sync, counter)) in values.iter().enumerate() {
                    if let Some((previous_sync, previous_counter)) = last {
                        if sync <= previous_sync {
                            let reason = if record == 0 && k == 0 {
                                "overlaps the previous file"
                            } else {
                                "sync numbers do not increase"
                            };
                            return Err(Error::input(
                                Location::file(path).at_column("mce_header"),
                                format!(
                                    "record {record} frame {k}: sync number {sync} after {previous_sync}: {reason}"
                                ),
                            ));
                        }
                        let missing = sync - previous_sync - 1.0 - explained;
                        if missing > 0.0 {
                            gaps.push(Gap {
                                file: path.clone(),
                                record,
                                frames: missing as u64,
                                reason: "sync numbers jump".into(),
                            });
                        } else if sync - previous_sync == 1.0 && counter - previous_counter != 1.0 {
                            gaps.push(Gap {
                                file: path.clone(),
                                record,
                                frames: 0,
                                reason: format!("frame counter jumps by {}", counter - previous_counter),
                            });
                        }
                    }
                    last = Some((sync, counter));
                    explained = 0.0;
                    times.push(offset + sync / SYNC_RATE_HZ);
                    frames.push(FrameAt { file: f as u32, record: record as u32, k: k as u8 });
                }
            }
        }
        if frames.is_empty() {
            return Err(Error::input(Location::file(&paths[0]), "no frames with data in the archive files"));
        }
        let files = scanned.into_iter().map(|s| s.file).collect();
        Ok(Archive { files, times, channels, frames, places, gaps, mces })
    }

    /// Each file, in time order (a stream set hashes them while they are read).
    pub fn files(&self) -> Vec<PathBuf> {
        self.files.iter().map(|f| f.path.clone()).collect()
    }

    /// Per file: path, records, time source, other variables and the character variables.
    pub fn describe_files(&self) -> Vec<String> {
        self.files
            .iter()
            .map(|f| {
                let strings: Vec<String> =
                    f.strings.iter().filter(|(_, v)| !v.is_empty()).map(|(k, v)| format!("{k} = {v:?}")).collect();
                // How each MCE's records are read: a slow archive says why here.
                let storage: Vec<String> = self
                    .mces
                    .iter()
                    .map(|&m| {
                        let how = if f.chunks[m].is_some() { "read in place" } else { "decoded whole" };
                        format!("mce{m} records {how}")
                    })
                    .collect();
                format!(
                    "{}: {} records ({}), times from {}; also {}{}",
                    f.path.display(),
                    f.records,
                    storage.join(", "),
                    f.time_source,
                    f.other_variables.join(", "),
                    if strings.is_empty() { String::new() } else { format!("; {}", strings.join(", ")) }
                )
            })
            .collect()
    }

    /// Where the times of each file come from.
    pub fn time_sources(&self) -> Vec<TimeSource> {
        self.files.iter().map(|f| f.time_source).collect()
    }
}
