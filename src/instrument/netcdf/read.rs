//! Frames of chosen channels read from an opened archive: runs of a few records at a time,
//! in parallel, straight into the caller's buffer, and in place where records are stored
//! plainly.

use std::ops::Range;

use netcdf_reader::{NcSliceInfo, NcSliceInfoElem};
use rayon::prelude::*;

use super::chunks::{self, RecordChunks, CHANNEL_BYTES};
use super::{
    nc_error, Archive, ArchiveFile, ChannelAt, FrameAt, FRAMES_PER_RECORD, RAW_COLS, RAW_ROWS, RECORDS_PER_READ,
};
use crate::error::Result;

impl Archive {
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
