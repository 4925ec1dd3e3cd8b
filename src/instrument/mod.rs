//! TIME timestreams: the MCE runfile and flat-file format, channel maps, Parquet
//! timestreams, and the one in-memory form every reader produces: sample times (f64 UNIX
//! seconds, detector clock) and data `[n_samples, n_channels]` f32.

pub mod channels;
pub mod inspect;
pub mod mce;
pub mod netcdf;
pub mod parquet;
pub mod runfile;
pub mod stream;
pub mod synth;

use std::path::Path;

use ndarray::Array2;

use crate::csvio::CsvTable;
use crate::error::{Error, Location, Result};
use mce::{BadFrames, FlatFile};
use runfile::Runfile;

/// Timestreams of many channels on one time axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Timestreams {
    pub times: Vec<f64>,
    pub channels: Vec<String>,
    /// `[n_samples, n_channels]`.
    pub data: Array2<f32>,
}

impl Timestreams {
    pub fn samples(&self) -> usize {
        self.times.len()
    }

    /// Only the named channels, in the order named; names the timestreams lack are left out
    /// (check them against the map first to refuse those).
    pub fn keep(self, names: &[&str]) -> Timestreams {
        let (kept, indices): (Vec<String>, Vec<usize>) =
            names.iter().filter_map(|n| self.channels.iter().position(|c| c == n).map(|j| (n.to_string(), j))).unzip();
        Timestreams { times: self.times, channels: kept, data: self.data.select(ndarray::Axis(1), &indices) }
    }

    /// Checks the time axis: UNIX times, strictly increasing; names the first offending sample.
    pub fn check_times(&self, source: &Path) -> Result<()> {
        check_sample_times(&self.times, source)
    }
}

/// Checks sample times are UNIX times ([`crate::clock::UNIX_TIMES`]) that strictly
/// increase; names the first offending sample of `source`. Every reader applies it, so
/// no later stage meets a NaN, an infinite or a fill-value time (they would become
/// impossible durations and window searches that never end).
pub fn check_sample_times(times: &[f64], source: &Path) -> Result<()> {
    let at = Location::file(source).at_column("t");
    if let Some(i) = times.iter().position(|t| !crate::clock::UNIX_TIMES.contains(t)) {
        return Err(Error::input(
            at,
            format!(
                "sample {i} at {} is not a UNIX time (expected seconds in 1e9..1e11): give the start time or a sync table",
                times[i]
            ),
        ));
    }
    if let Some(i) = times.windows(2).position(|w| w[1] <= w[0]) {
        return Err(Error::input(
            at,
            format!("sample times must increase: sample {} at {} follows {}", i + 1, times[i + 1], times[i]),
        ));
    }
    Ok(())
}

/// Refuses a file whose name says it holds no timestreams (a table, a setting, a figure),
/// before it is taken for an MCE flat file — which has no extension of its own — and the
/// user is told about a missing `.run` file instead.
pub fn refuse_non_timestream(path: &Path) -> Result<()> {
    const NOT_TIMESTREAMS: [&str; 14] =
        ["csv", "toml", "json", "txt", "md", "html", "png", "jpg", "fits", "rrd", "run", "hdf5", "h5", "zbf"];
    let extension = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    match extension.filter(|e| NOT_TIMESTREAMS.contains(&e.as_str())) {
        Some(e) => Err(Error::input(
            Location::file(path),
            format!(
                "a .{e} file holds no timestreams: give MCE flat files, Parquet timestreams (.parquet) or TIME \
                 netCDF archives (.nc, or their folder)"
            ),
        )),
        None => Ok(()),
    }
}

/// Where frame times come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameTiming {
    /// The first good frame starts at this UNIX time.
    Start(f64),
    /// The runfile's `FRAMEACQ <CTIME>` is the first frame's time.
    Ctime,
    /// A table of sync-box numbers and their UNIX times (`sync,t`), interpolated.
    SyncTable(Vec<(f64, f64)>),
}

impl FrameTiming {
    /// Reads a `sync,t` table.
    pub fn read_sync_table(path: &Path) -> Result<FrameTiming> {
        let table = CsvTable::read(path)?;
        let (sync_column, t_column) = (table.column("sync")?, table.column("t")?);
        table.require_rows("sync-box numbers with their times")?;
        let mut rows: Vec<(f64, f64)> = table
            .rows()
            .map(|r| {
                let (sync, t) = (r.f64(sync_column)?, r.f64(t_column)?);
                if !sync.is_finite() || !(0.0..=f64::from(u32::MAX)).contains(&sync) {
                    return Err(Error::input(
                        r.location(sync_column),
                        format!("{sync} is not a sync-box number (0..2^32)"),
                    ));
                }
                if !crate::clock::UNIX_TIMES.contains(&t) {
                    return Err(Error::input(
                        r.location(t_column),
                        format!("{t} is not a UNIX time (seconds in 1e9..1e11)"),
                    ));
                }
                Ok((sync, t))
            })
            .collect::<Result<_>>()?;
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
        if rows.len() < 2 {
            return Err(Error::input(Location::file(path), "a sync table needs at least two rows"));
        }
        // Equal sync numbers would divide by zero when interpolating.
        if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(Error::input(
                Location::file(path).at_column("sync"),
                format!("sync-box number {} appears twice: each number has one time", w[0].0),
            ));
        }
        Ok(FrameTiming::SyncTable(rows))
    }
}

fn interpolate(table: &[(f64, f64)], x: f64) -> f64 {
    let i = table.partition_point(|p| p.0 < x).clamp(1, table.len() - 1);
    let ((x0, y0), (x1, y1)) = (table[i - 1], table[i]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

/// An MCE flat file opened for decoding: its good frames with their times, and what was
/// left out.
pub struct OpenedMce {
    pub file: FlatFile,
    /// Frame indices of the good frames, in file order.
    pub frames: Vec<usize>,
    pub times: Vec<f64>,
    pub channels: Vec<String>,
    decoders: Vec<(usize, mce::BitField)>,
    pub bad: BadFrames,
    pub sample_rate: f64,
    /// SHA-256 of the file (hex).
    pub sha256: String,
}

impl OpenedMce {
    /// Decodes good frames `rows` (indices into [`OpenedMce::frames`]) of the given
    /// channels into `[columns, rows]` (channel-major). Channels are decoded in the order
    /// of their words in the frame, in groups run in parallel, each group reading one
    /// contiguous stretch of every frame (the hardware prefetcher does not cross pages,
    /// and frames are a page long, so short stretches would stall on every frame).
    pub fn decode(&self, rows: std::ops::Range<usize>, columns: &[usize]) -> Array2<f32> {
        let mut data = vec![0f32; rows.len() * columns.len()];
        let n = rows.len();
        self.decode_into(rows, columns, &mut data);
        Array2::from_shape_vec((columns.len(), n), data).expect("shape matches the buffer")
    }

    /// [`OpenedMce::decode`] into `out` (`columns.len() × rows.len()`, channel-major), so a
    /// caller can reuse one buffer for every block. Columns already in frame order (the
    /// usual case) are decoded in place; others go through a sorted copy.
    pub fn decode_into(&self, rows: std::ops::Range<usize>, columns: &[usize], out: &mut [f32]) {
        use rayon::prelude::*;
        let n = rows.len();
        if n == 0 {
            return;
        }
        let mut order: Vec<usize> = (0..columns.len()).collect();
        order.sort_by_key(|&k| self.decoders[columns[k]].0);
        let decoders: Vec<(usize, mce::BitField)> = order.iter().map(|&k| self.decoders[columns[k]]).collect();
        let group = (columns.len() / (4 * rayon::current_num_threads())).clamp(16, 256);
        let frames = &self.frames[rows];
        let fill = |target: &mut [f32]| {
            target.par_chunks_mut(n * group).zip(decoders.par_chunks(group)).for_each(|(out, group)| {
                for (k, &frame) in frames.iter().enumerate() {
                    for (j, (offset, field)) in group.iter().enumerate() {
                        out[j * n + k] = field.value(self.file.data_word(frame, *offset)) as f32;
                    }
                }
            });
        };
        if order.iter().enumerate().all(|(position, &k)| position == k) {
            fill(out);
            return;
        }
        let mut sorted = vec![0f32; out.len()];
        fill(&mut sorted);
        for (position, &k) in order.iter().enumerate() {
            out[k * n..(k + 1) * n].copy_from_slice(&sorted[position * n..(position + 1) * n]);
        }
    }
}

/// Opens a flat file: scans its frames and gives every good one its time. Times follow
/// the frame counter, so dropped frames are gaps, not shifts.
pub fn open_mce(path: &Path, runfile: &Runfile, timing: &FrameTiming, mce_index: usize) -> Result<OpenedMce> {
    let file = FlatFile::open(path, runfile)?;
    if file.layout.data_modes.iter().any(|&m| mce::is_raw_mode(m)) {
        return Err(Error::input(
            Location::file(&runfile.source),
            "raw 50 MHz data (mode 12) hold ADC samples, not detector timestreams; inspect them instead",
        ));
    }
    let rate = runfile.sample_rate()?;
    // The file's hash (for provenance) on one core while the other scans its frames.
    let ((good, bad), sha256) = rayon::join(|| file.scan(), || file.sha256());
    let first_counter = good.first().map_or(0, |g| g.1);
    let t0 = match timing {
        FrameTiming::Start(t) => Some(*t),
        FrameTiming::Ctime => Some(runfile.frameacq::<f64>("CTIME").ok_or_else(|| {
            Error::input(Location::file(&runfile.source), "no <CTIME> in FRAMEACQ: give the start time or a sync table")
        })?),
        FrameTiming::SyncTable(_) => None,
    };
    // Zero stands for "no clock" when only the frames are inspected; anything else must be
    // a UNIX time (readers that reduce check every sample time against the UNIX range).
    if let Some(t0) = t0.filter(|&t| t != 0.0 && !crate::clock::UNIX_TIMES.contains(&t)) {
        let source = if matches!(timing, FrameTiming::Ctime) { &runfile.source } else { path };
        return Err(Error::input(
            Location::file(source),
            format!("start time {t0} is not a UNIX time (expected seconds in 1e9..1e11)"),
        ));
    }
    let times: Vec<f64> = good
        .iter()
        .map(|&(index, counter)| match (&timing, t0) {
            (FrameTiming::SyncTable(table), _) => interpolate(table, f64::from(file.header(index).sync_box_number)),
            (_, Some(t0)) => t0 + f64::from(counter.wrapping_sub(first_counter)) / rate,
            _ => unreachable!("t0 is set for start and ctime timing"),
        })
        .collect();
    let channels = file.layout.channel_names(mce_index);
    let decoders = file.decoders();
    let frames = good.iter().map(|g| g.0).collect();
    Ok(OpenedMce { file, frames, times, channels, decoders, bad, sample_rate: rate, sha256 })
}

/// An MCE flat file decoded into timestreams, with what was left out.
pub struct DecodedMce {
    pub timestreams: Timestreams,
    pub bad: BadFrames,
    pub sample_rate: f64,
    pub frames_total: usize,
}

/// Decodes every good frame of a flat file.
pub fn read_mce(path: &Path, runfile: &Runfile, timing: &FrameTiming, mce_index: usize) -> Result<DecodedMce> {
    let opened = open_mce(path, runfile, timing, mce_index)?;
    let columns: Vec<usize> = (0..opened.channels.len()).collect();
    let data = opened.decode(0..opened.frames.len(), &columns).reversed_axes();
    let frames_total = opened.file.frame_count();
    Ok(DecodedMce {
        timestreams: Timestreams { times: opened.times, channels: opened.channels, data },
        bad: opened.bad,
        sample_rate: opened.sample_rate,
        frames_total,
    })
}

/// Per-channel summary statistics for `inspect`.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSummary {
    pub channel: String,
    pub rms: f64,
    pub flat: bool,
    /// Fraction of samples at the data field's full scale.
    pub railed_fraction: f64,
    pub nan: usize,
}

/// Summaries of every channel; `limits` gives each channel's full-scale values if known.
pub fn summarise(streams: &Timestreams, limits: impl Fn(usize) -> Option<(f64, f64)>) -> Vec<ChannelSummary> {
    (0..streams.channels.len())
        .map(|j| {
            let column = streams.data.column(j);
            let finite: Vec<f64> = column.iter().filter(|v| v.is_finite()).map(|&v| f64::from(v)).collect();
            let n = finite.len().max(1) as f64;
            let mean = finite.iter().sum::<f64>() / n;
            let rms = (finite.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            let railed =
                limits(j).map_or(0.0, |(lo, hi)| finite.iter().filter(|&&v| v <= lo || v >= hi).count() as f64 / n);
            ChannelSummary {
                channel: streams.channels[j].clone(),
                rms,
                flat: rms == 0.0,
                railed_fraction: railed,
                nan: column.len() - finite.len(),
            }
        })
        .collect()
}
