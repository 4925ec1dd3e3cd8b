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

use std::ops::Range;
use std::path::{Path, PathBuf};

use std::sync::Arc;

use hdf5_reader::storage::{DynStorage, MmapStorage};
use hdf5_reader::Hdf5File;
use memmap2::Mmap;
use netcdf_reader::{NcFile, NcOpenOptions, NcSliceInfo, NcSliceInfoElem};
use rayon::prelude::*;

use crate::error::{Error, Location, Result};

mod chunks;
use chunks::{Element, RecordChunks, CHANNEL_BYTES, RAW_RECORD};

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

/// Checks a variable's shape against the layout (None = any length for `t`).
fn check_shape(nc: &NcFile, path: &Path, name: &str, tail: &[usize]) -> Result<usize> {
    let variable = nc.variable(name).map_err(|_| nc_error(path, name, "variable missing"))?;
    let shape = variable.shape();
    let ok = shape.len() == tail.len() + 1 && shape[1..].iter().zip(tail).all(|(&a, &b)| a as usize == b);
    if !ok {
        return Err(Error::input(
            Location::file(path).at_column(name),
            format!(
                "shape {shape:?}, expected (t, {})",
                tail.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    let records = shape[0] as usize;
    if records > MAX_RECORDS {
        return Err(Error::input(
            Location::file(path).at_column(name),
            format!("{records} records: too many for one file"),
        ));
    }
    Ok(records)
}

fn read_f64(nc: &NcFile, path: &Path, name: &str) -> Result<Vec<f64>> {
    let array = nc.read_variable_as_f64(name).map_err(|e| nc_error(path, name, e))?;
    Ok(array.iter().copied().collect())
}

/// A per-record variable whole, as f64: read in place where its records are stored plainly
/// one per chunk (as TIME's writer leaves them), else through the general read.
fn read_records(
    nc: &NcFile,
    hdf5: &Hdf5File,
    path: &Path,
    name: &str,
    records: usize,
    record: &[usize],
    element: Element,
) -> Result<Vec<f64>> {
    match RecordChunks::locate(hdf5, name, records, record, element) {
        Some(chunks) => chunks.read_all(hdf5).map_err(|e| nc_error(path, name, e)),
        None => read_f64(nc, path, name),
    }
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Half the 16–84 % range: a robust σ.
fn spread(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    (at(0.84) - at(0.16)) / 2.0
}

/// What one file holds, before the set is assembled.
struct Scanned {
    file: ArchiveFile,
    /// Per record and frame: sync number and frame counter; for a record with no data
    /// (all zero, or chunks never written), why.
    frames: Vec<std::result::Result<Vec<(f64, f64)>, String>>,
    /// `offset` of t = offset + sync/100 (None: no time in the file).
    offset: Option<f64>,
    present: [bool; 2],
    reported: [Vec<bool>; 2],
}

fn scan(path: &Path) -> Result<Scanned> {
    let file = std::fs::File::open(path).map_err(|e| Error::reading(path, e))?;
    // SAFETY: opened read-only; as for the MCE flat files, a writer changing the file while
    // it is read changes what is seen (a file cut short under the mapping ends the process).
    let map = unsafe { Mmap::map(&file) }.map_err(|e| Error::reading(path, e))?;
    // One mapping serves the netCDF reader and the in-place chunk reads: reads are views of
    // the page cache, not copies into fresh buffers.
    let storage: DynStorage = Arc::new(MmapStorage::new(map));
    // No chunk cache: each record is read once per pass, and 64 MiB a file over a night's
    // files would be gigabytes held for nothing.
    let options = NcOpenOptions { chunk_cache_bytes: 0, ..NcOpenOptions::default() };
    let not_netcdf =
        |e: &dyn std::fmt::Display| Error::input(Location::file(path), format!("not a readable netCDF file: {e}"));
    let nc = NcFile::from_storage_with_options(storage.clone(), options).map_err(|e| not_netcdf(&e))?;
    let hdf5 =
        Hdf5File::from_storage_with_options(storage, hdf5_reader::OpenOptions::default().with_chunk_cache_bytes(0))
            .map_err(|e| not_netcdf(&e))?;
    let mut records = None;
    let mut present = [false; 2];
    let mut reported = [vec![false; RAW_ROWS * RAW_COLS], vec![false; RAW_ROWS * RAW_COLS]];
    let mut headers: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    // Per MCE and record: which of its variables' chunks were never written.
    let mut unwritten: [Vec<Vec<&str>>; 2] = [Vec::new(), Vec::new()];
    for mce in 0..2 {
        let raw = format!("mce{mce}_raw_data_all");
        if nc.variable(&raw).is_err() {
            continue;
        }
        let n = check_shape(&nc, path, &raw, &[RAW_ROWS, RAW_COLS, FRAMES_PER_RECORD])?;
        let header = format!("mce{mce}_header");
        check_shape(&nc, path, &header, &[HEADER_VALUES * FRAMES_PER_RECORD, 1])?;
        let on_off = format!("mce{mce}_on_off");
        check_shape(&nc, path, &on_off, &[RAW_ROWS, RAW_COLS])?;
        if records.is_some_and(|r| r != n) {
            return Err(Error::input(Location::file(path).at_column(raw), "the two MCEs hold different record counts"));
        }
        records = Some(n);
        // A record without its chunk reads as the fill value: unknown storage counts as written.
        let written = |name: &str| chunks::allocated_records(&hdf5, name, n).unwrap_or_else(|| vec![true; n]);
        let (raw_written, header_written, flags_written) = (written(&raw), written(&header), written(&on_off));
        unwritten[mce] = (0..n)
            .map(|r| {
                [("raw data", raw_written[r]), ("header", header_written[r]), ("on_off", flags_written[r])]
                    .into_iter()
                    .filter_map(|(what, ok)| (!ok).then_some(what))
                    .collect()
            })
            .collect();
        let flags = read_records(&nc, &hdf5, path, &on_off, n, &[RAW_ROWS, RAW_COLS], Element::I32)?;
        for (k, &flag) in flags.iter().enumerate() {
            if flag != 0.0 && flags_written[k / (RAW_ROWS * RAW_COLS)] {
                reported[mce][k % (RAW_ROWS * RAW_COLS)] = true;
            }
        }
        let per_record = HEADER_VALUES * FRAMES_PER_RECORD;
        headers[mce] = read_records(&nc, &hdf5, path, &header, n, &[per_record, 1], Element::F64)?;
        // An unwritten header is no frames (its fill values are not sync numbers).
        for (block, _) in headers[mce].chunks_mut(per_record).zip(&header_written).filter(|(_, &w)| !w) {
            block.fill(0.0);
        }
        present[mce] = reported[mce].iter().any(|&r| r) && headers[mce].iter().any(|&v| v != 0.0);
    }
    let records = records.ok_or_else(|| {
        nc_error(path, "mce0_raw_data_all", "neither mce0_raw_data_all nor mce1_raw_data_all: not a TIME archive file")
    })?;
    let Some(first) = (0..2).find(|&m| present[m]) else {
        return Err(nc_error(path, "mce0_raw_data_all", "no MCE reported any data in this file"));
    };
    // Sync numbers and frame counters per record, from the first MCE read out; the other
    // must agree frame by frame.
    let per_record = HEADER_VALUES * FRAMES_PER_RECORD;
    let frame_values = |mce: usize, record: usize| -> Option<Vec<(f64, f64)>> {
        let block = &headers[mce][record * per_record..(record + 1) * per_record];
        if block.iter().all(|&v| v == 0.0) || !unwritten[mce][record].is_empty() {
            return None;
        }
        Some(
            (0..FRAMES_PER_RECORD)
                .map(|k| (block[k * HEADER_VALUES + SYNC_BOX_NUM], block[k * HEADER_VALUES + FRAME_COUNTER]))
                .collect(),
        )
    };
    // A record some MCE read out did not write is off the time axis for all channels: the
    // fill values are not data, and a gap in time is how the set marks lost frames.
    let lost_in = |record: usize| -> Vec<String> {
        (0..2)
            .filter(|&m| present[m] && !unwritten[m][record].is_empty())
            .map(|m| format!("mce{m} {}", unwritten[m][record].join(", ")))
            .collect()
    };
    let mut frames = Vec::with_capacity(records);
    for record in 0..records {
        let mine = frame_values(first, record);
        if let (Some(other), Some(own)) =
            ((0..2).find(|&m| m != first && present[m]).and_then(|m| frame_values(m, record)), &mine)
        {
            if other.iter().zip(own).any(|(a, b)| a.0 != b.0) {
                return Err(Error::input(
                    Location::file(path).at_column("mce1_header"),
                    format!("record {record}: the two MCEs' sync numbers differ"),
                ));
            }
        }
        let lost = lost_in(record);
        frames.push(match mine {
            _ if !lost.is_empty() => {
                Err(format!("record never written ({} chunk unallocated: fill values, not data)", lost.join("; ")))
            }
            Some(values) => Ok(values),
            None => Err("record of all zeros (the writer's fallback)".into()),
        });
    }
    // The time offset: `time` when it holds real stamps, else hk_time.
    let valid = |t: f64| crate::clock::UNIX_TIMES.contains(&t);
    let mut time_source = None;
    let mut offset = None;
    // Either time variable may be missing; one that is there must have its shape.
    let has = |name: &str| nc.variable(name).is_ok();
    if has("time") {
        check_shape(&nc, path, "time", &[FRAMES_PER_RECORD, 2])?;
        let time = read_f64(&nc, path, "time")?;
        let mut offsets: Vec<f64> =
            time.chunks_exact(2).filter(|p| valid(p[0])).map(|p| p[0] - p[1] / SYNC_RATE_HZ).collect();
        if !offsets.is_empty() {
            offset = Some(median(&mut offsets));
            time_source = Some(TimeSource::Time);
        }
    }
    if offset.is_none() && has("hk_time") {
        check_shape(&nc, path, "hk_time", &[2, FRAMES_PER_RECORD])?;
        let hk = read_f64(&nc, path, "hk_time")?;
        let mut offsets: Vec<f64> = hk
            .chunks_exact(2 * FRAMES_PER_RECORD)
            .flat_map(|r| (0..FRAMES_PER_RECORD).map(move |k| (r[k], r[FRAMES_PER_RECORD + k])))
            .filter(|&(ntp, _)| valid(ntp))
            .map(|(ntp, sync)| ntp - sync / SYNC_RATE_HZ)
            .collect();
        if !offsets.is_empty() {
            let s = spread(&mut offsets);
            offset = Some(median(&mut offsets));
            time_source = Some(TimeSource::HkTime { spread: s });
        }
    }
    let known = [
        "mce0_raw_data_all",
        "mce1_raw_data_all",
        "mce0_header",
        "mce1_header",
        "mce0_on_off",
        "mce1_on_off",
        "hk_time",
        "time",
    ];
    let variables = nc.variables().map_err(|e| nc_error(path, "", e))?;
    let mut other_variables = Vec::new();
    let mut strings = Vec::new();
    for v in variables.iter().filter(|v| !known.contains(&v.name())) {
        other_variables.push(format!("{} {:?}", v.name(), v.shape()));
        if let Ok(text) = nc.read_variable_as_string(v.name()) {
            strings.push((v.name().to_string(), text.trim_matches(char::from(0)).trim().to_string()));
        }
    }
    let chunks = [0, 1].map(|mce| {
        let name = format!("mce{mce}_raw_data_all");
        present[mce].then(|| RecordChunks::locate(&hdf5, &name, records, &RAW_RECORD, Element::F64)).flatten()
    });
    let file = ArchiveFile {
        path: path.to_path_buf(),
        hdf5,
        chunks,
        records,
        time_source: time_source.unwrap_or(TimeSource::Given),
        other_variables,
        strings,
        nc,
    };
    Ok(Scanned { file, frames, offset, present, reported })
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

    /// Frames `rows` of channels `columns` (indices into `channels`), channel-major, into `out`.
    /// Runs of frames are read a few records at a time (bounded staging memory, whatever the
    /// block size), the runs in parallel; plainly stored records are read in place.
    pub fn read_into(&self, rows: Range<usize>, columns: &[usize], out: &mut [f32]) -> Result<()> {
        let n = rows.len();
        let frames = &self.frames[rows];
        let mut runs = Vec::new();
        let mut start = 0;
        while start < frames.len() {
            let (file, first) = (frames[start].file, frames[start].record);
            let len =
                frames[start..].iter().take_while(|f| f.file == file && f.record < first + RECORDS_PER_READ).count();
            runs.push(start..start + len);
            start += len;
        }
        if n == 0 {
            return Ok(());
        }
        // Each run decodes straight into its stretch of every column of `out`.
        let mut targets: Vec<Vec<&mut [f32]>> = runs.iter().map(|_| Vec::with_capacity(columns.len())).collect();
        for column in out.chunks_mut(n) {
            let mut rest = column;
            for (run, target) in runs.iter().zip(&mut targets) {
                let (piece, tail) = std::mem::take(&mut rest).split_at_mut(run.len());
                target.push(piece);
                rest = tail;
            }
        }
        runs.par_iter().zip(targets).try_for_each(|(run, mut target)| {
            let frames = &frames[run.clone()];
            let path = &self.files[frames[0].file as usize].path;
            crate::error::guard_decoder(path, "netCDF", || self.decode_run(frames, columns, &mut target))
        })
    }

    /// One run of frames of one file (whole records) into `target`, one slice per column.
    fn decode_run(&self, frames: &[FrameAt], columns: &[usize], target: &mut [&mut [f32]]) -> Result<()> {
        let m = frames.len();
        let (r0, r1) = (frames[0].record as usize, frames[m - 1].record as usize + 1);
        let archive_file = &self.files[frames[0].file as usize];
        for &mce in &self.mces {
            let wanted: Vec<(usize, ChannelAt)> =
                columns.iter().enumerate().map(|(j, &c)| (j, self.places[c])).filter(|(_, p)| p.mce == mce).collect();
            if wanted.is_empty() {
                continue;
            }
            if let Some(chunks) = &archive_file.chunks[mce] {
                read_in_place(archive_file, chunks, frames, &wanted, target)?;
                continue;
            }
            let name = format!("mce{mce}_raw_data_all");
            let all = |size: usize| NcSliceInfoElem::Slice { start: 0, end: size as u64, step: 1 };
            let selection = NcSliceInfo {
                selections: vec![
                    NcSliceInfoElem::Slice { start: r0 as u64, end: r1 as u64, step: 1 },
                    all(RAW_ROWS),
                    all(RAW_COLS),
                    all(FRAMES_PER_RECORD),
                ],
            };
            let block = archive_file
                .nc
                .read_variable_slice::<f64>(&name, &selection)
                .map_err(|e| nc_error(&archive_file.path, &name, e))?;
            let block = block.as_standard_layout();
            let data = block.as_slice().expect("standard layout");
            let record_size = RAW_ROWS * RAW_COLS * FRAMES_PER_RECORD;
            for (j, place) in &wanted {
                let row = &mut *target[*j];
                let channel = (place.row * RAW_COLS + place.col) * FRAMES_PER_RECORD;
                for (i, f) in frames.iter().enumerate() {
                    row[i] = data[(f.record as usize - r0) * record_size + channel + f.k as usize] as f32;
                }
            }
        }
        Ok(())
    }
}

/// Frames of the `wanted` channels (target slot, place) of one run read where they lie in
/// the file. Each record's chunk is one view of the mapping (not one per channel: the views
/// share a reference count both cores would contend for), and each channel is copied across
/// the run's records in turn, so a channel's output is written in one stretch rather than
/// a few hundred bytes into every channel's row per record.
fn read_in_place(
    file: &ArchiveFile,
    chunks: &RecordChunks,
    frames: &[FrameAt],
    wanted: &[(usize, ChannelAt)],
    target: &mut [&mut [f32]],
) -> Result<()> {
    let storage = file.hdf5.storage();
    // The run's records: first frame, frame count, and the view of the chunk.
    let mut records = Vec::new();
    let mut start = 0;
    while start < frames.len() {
        let record = frames[start].record;
        let n = frames[start..].iter().take_while(|f| f.record == record).count();
        let name = || format!("mce{}_raw_data_all", wanted[0].1.mce);
        let (at, len) = chunks
            .record(record as usize)
            .ok_or_else(|| nc_error(&file.path, &name(), format!("record {record} has no chunk")))?;
        let chunk =
            storage.read_range(at, len).map_err(|e| nc_error(&file.path, &name(), format!("record {record}: {e}")))?;
        records.push((start, n, chunk));
        start += n;
    }
    for (j, place) in wanted {
        let channel = chunks::channel_offset(place.row, place.col);
        for (start, n, chunk) in &records {
            let (values, _) = chunk[channel..channel + CHANNEL_BYTES].as_chunks::<8>();
            for (frame, value) in frames[*start..start + n].iter().zip(&mut target[*j][*start..start + n]) {
                *value = f64::from_le_bytes(values[frame.k as usize]) as f32;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fixture's file (netCDF4-python): mce0's per-record variables plain, mce1's deflated.
    fn two_storages() -> (NcFile, Hdf5File) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/netcdf/two_storages/raw_mce_2026-05-28T20:26:40.nc");
        let storage: DynStorage = Arc::new(hdf5_reader::storage::BytesStorage::new(std::fs::read(path).unwrap()));
        let nc = NcFile::from_storage_with_options(storage.clone(), NcOpenOptions::default()).unwrap();
        (nc, Hdf5File::from_storage_with_options(storage, hdf5_reader::OpenOptions::default()).unwrap())
    }

    #[test]
    fn headers_and_flags_read_in_place_equal_the_general_read() {
        let (nc, hdf5) = two_storages();
        let path = Path::new("two_storages.nc");
        let variables = [
            ("header", vec![HEADER_VALUES * FRAMES_PER_RECORD, 1], Element::F64),
            ("on_off", vec![RAW_ROWS, RAW_COLS], Element::I32),
        ];
        for (name, record, element) in variables {
            for mce in 0..2 {
                let name = format!("mce{mce}_{name}");
                let located = RecordChunks::locate(&hdf5, &name, 2, &record, element);
                // Only the plain copy is read in place; the deflated one is left to the decoder.
                assert_eq!(located.is_some(), mce == 0, "{name}");
                let general = read_f64(&nc, path, &name).unwrap();
                assert_eq!(read_records(&nc, &hdf5, path, &name, 2, &record, element).unwrap(), general, "{name}");
                // Fewer records than stored, the wrong shape or type finds no map (the general
                // read then serves); more (an extent the writer stopped short of) leaves the
                // extra record without a chunk.
                assert!(RecordChunks::locate(&hdf5, &name, 1, &record, element).is_none());
                if mce == 0 {
                    let longer = RecordChunks::locate(&hdf5, &name, 3, &record, element).unwrap();
                    assert!(longer.record(1).is_some() && longer.record(2).is_none());
                    assert_eq!(chunks::allocated_records(&hdf5, &name, 3), Some(vec![true, true, false]));
                }
                assert!(RecordChunks::locate(&hdf5, &name, 2, &record[..1], element).is_none());
                let other = if element == Element::F64 { Element::I32 } else { Element::F64 };
                assert!(RecordChunks::locate(&hdf5, &name, 2, &record, other).is_none());
            }
        }
        // The flags as written: 1 + channel + 5000 · record (+ 20000 for mce1).
        let flags = read_f64(&nc, path, "mce0_on_off").unwrap();
        assert_eq!((flags[0], flags[RAW_ROWS * RAW_COLS + 34]), (1.0, 5035.0));
    }
}
