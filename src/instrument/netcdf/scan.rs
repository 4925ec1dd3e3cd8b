//! One archive file scanned when a set is opened: its variables' shapes checked, the
//! headers' sync numbers and frame counters per record (records never written or left all
//! zero marked as such), which channels reported, and the time offset from `time` or
//! `hk_time`.

use std::path::Path;
use std::sync::Arc;

use hdf5_reader::storage::{DynStorage, MmapStorage};
use hdf5_reader::Hdf5File;
use memmap2::Mmap;
use netcdf_reader::{NcFile, NcOpenOptions};

use super::chunks::{self, Element, RecordChunks, RAW_RECORD};
use super::{
    nc_error, ArchiveFile, TimeSource, FRAMES_PER_RECORD, FRAME_COUNTER, HEADER_VALUES, MAX_RECORDS, RAW_COLS,
    RAW_ROWS, SYNC_BOX_NUM, SYNC_RATE_HZ,
};
use crate::error::{Error, Location, Result};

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
pub(super) struct Scanned {
    pub(super) file: ArchiveFile,
    /// Per record and frame: sync number and frame counter; for a record with no data
    /// (all zero, or chunks never written), why.
    pub(super) frames: Vec<std::result::Result<Vec<(f64, f64)>, String>>,
    /// `offset` of t = offset + sync/100 (None: no time in the file).
    pub(super) offset: Option<f64>,
    pub(super) present: [bool; 2],
    pub(super) reported: [Vec<bool>; 2],
}

pub(super) fn scan(path: &Path) -> Result<Scanned> {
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
