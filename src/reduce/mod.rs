//! The beam-map reduction: channel QA → spike masking → complex lock-in per dwell and
//! channel → clock alignment → phase alignment → tie-point drift → co-add per (feed,
//! pol) → maps. Writes `lockin.parquet`, `maps.parquet`, `qa.csv`, `phases.csv` and
//! `provenance.json` (docs/formats.md).
//!
//! The timestreams are streamed in blocks of frames sized by a memory budget, overlapping
//! by a whole chop window so each dwell's window lies inside one block; with an automatic
//! clock offset a light first pass over a few channels finds it. Within a block, channels
//! (QA, despiking) and dwells (lock-in) run in parallel (rayon).

pub mod block;
pub mod calibrate;
pub mod clock;
pub mod coadd;
pub mod despike;
pub mod lockin;
pub mod qa;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use polars::prelude::*;
use rayon::prelude::*;

use crate::beam::COMBINED_POL;
use crate::error::{Error, Location, Result};
use crate::executive::run_dir::{read_run_log, sha256_file, RunLog};
use crate::geometry::Point;
use crate::instrument::channels::ChannelMap;
use crate::instrument::stream::StreamSet;
use block::{median_rate, ChannelBlock};
use lockin::LockIn;
use qa::{flag_noisy, ChannelQa, Flag, QaAccumulator};

/// Where the clock offset comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClockOffset {
    /// Search ±`range` s for the offset that maximises the demodulated power.
    Auto {
        range: f64,
    },
    Fixed(f64),
}

/// Every parameter of the reduction.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceConfig {
    pub specs: Option<Vec<u32>>,
    pub pols: Option<Vec<u32>>,
    pub spike_threshold: f64,
    pub spike_dilate: usize,
    pub baseline_order: usize,
    /// Largest fraction of a dwell's window that may be masked before the dwell is flagged.
    pub max_masked_fraction: f64,
    pub clock_offset: ClockOffset,
    pub drift: bool,
    /// Per-dwell SNR above which a dwell pins a channel's phase.
    pub phase_snr_min: f64,
    /// Pixel size for plans without a grid.
    pub pixel: Option<Point>,
    /// Co-add a feed's polarisations into one map labelled [`COMBINED_POL`].
    pub combine_pols: bool,
    /// Memory (MB) a block of samples may take; the run is streamed in such blocks.
    pub memory_mb: f64,
    pub progress: bool,
}

impl Default for ReduceConfig {
    fn default() -> Self {
        ReduceConfig {
            specs: None,
            pols: None,
            spike_threshold: 6.0,
            spike_dilate: 2,
            baseline_order: 1,
            max_masked_fraction: 0.2,
            clock_offset: ClockOffset::Auto { range: 1.5 },
            drift: true,
            phase_snr_min: 5.0,
            pixel: None,
            combine_pols: false,
            memory_mb: 1024.0,
            progress: false,
        }
    }
}

impl ReduceConfig {
    /// Refuses settings no reduction can use, naming the option.
    pub fn validate(&self) -> Result<()> {
        let checks = [
            (
                self.spike_threshold.is_finite() && self.spike_threshold > 0.0,
                "--spike-threshold must be a positive number of σ",
            ),
            ((0.0..=1.0).contains(&self.max_masked_fraction), "--max-masked-fraction must lie in [0, 1]"),
            (self.phase_snr_min.is_finite() && self.phase_snr_min >= 0.0, "--phase-snr-min must be a non-negative SNR"),
            (self.memory_mb.is_finite() && self.memory_mb > 0.0, "--memory-mb must be a positive size"),
            (self.baseline_order <= 5, "--baseline-order must be 0 to 5"),
            (self.pixel.is_none_or(|p| p.x > 0.0 && p.y > 0.0), "--pixel must be two positive sizes (m)"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, message)) => Err(Error::Rejected((*message).to_string())),
            None => Ok(()),
        }
    }
}

/// A dwell's chop window on the mapper clock.
#[derive(Debug, Clone, PartialEq)]
pub struct DwellWindow {
    pub point_id: u32,
    pub role: String,
    pub row: i32,
    pub col: i32,
    pub position: Point,
    /// First edge (the initial OFF) and last OFF edge: a whole number of chop periods.
    pub start: f64,
    pub end: f64,
    /// First ON edge: the phase reference.
    pub t_on: f64,
    pub omega: f64,
    pub duty: f64,
}

/// Chop windows of every dwell of a run log.
pub fn dwell_windows(log: &RunLog) -> Vec<DwellWindow> {
    log.dwells
        .iter()
        .filter_map(|d| {
            let edges: Vec<&(u32, f64, bool)> = log.edges.iter().filter(|e| e.0 == d.point_id).collect();
            let start = edges.first()?.1;
            let end = edges.last()?.1;
            Some(DwellWindow {
                point_id: d.point_id,
                role: d.role.clone(),
                row: d.row,
                col: d.col,
                position: d.position,
                start,
                end,
                t_on: d.t_start,
                omega: 2.0 * std::f64::consts::PI * d.chop.hz,
                duty: d.chop.duty,
            })
        })
        .collect()
}

/// Inputs of a reduction.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceInputs {
    pub timestreams: Vec<PathBuf>,
    pub runfile: Option<PathBuf>,
    pub channels: PathBuf,
    pub run: PathBuf,
    pub out: PathBuf,
}

/// What the reduction found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceOutcome {
    pub clock_offset: f64,
    /// 68 % interval of an estimated clock offset (none when it was given).
    pub clock_offset_interval: Option<(f64, f64)>,
    pub channels_used: usize,
    pub channels_flagged: BTreeMap<String, usize>,
    pub dwells: usize,
    pub dwells_flagged: usize,
    pub tie_scatter: Option<f64>,
    pub maps: usize,
    /// Blocks the timestreams were streamed in.
    pub blocks: usize,
}

fn stage(progress: bool, len: usize, name: &str) -> ProgressBar {
    if !progress {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    bar.set_style(ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}").expect("template"));
    bar.set_message(name.to_string());
    bar
}

/// How the run's frames are cut into blocks: the cores tile the frames; a block reads
/// its core plus `overlap` frames either side, so a window that starts in the core lies
/// wholly inside the block and a flux jump near a core's edge has its context.
#[derive(Debug, Clone, Copy)]
struct Segments {
    core: usize,
    overlap: usize,
    frames: usize,
}

/// Bytes held per frame and channel while a block is reduced: the frame-major block as
/// read (f32), its channel-major copy (f32), the spike mask, and the despiking scratch.
const BYTES_PER_SAMPLE: f64 = 16.0;

impl Segments {
    fn plan(frames: usize, channels: usize, overlap: usize, memory_mb: f64) -> Segments {
        let affordable = (memory_mb * 1e6 / (BYTES_PER_SAMPLE * channels.max(1) as f64)) as usize;
        // Below a few overlaps per core the re-read margins would dominate.
        let core = affordable.saturating_sub(2 * overlap).max(2 * overlap).max(1);
        Segments { core, overlap, frames }
    }

    fn count(&self) -> usize {
        self.frames.div_ceil(self.core).max(1)
    }

    fn core_range(&self, segment: usize) -> std::ops::Range<usize> {
        segment * self.core..((segment + 1) * self.core).min(self.frames)
    }

    fn extended(&self, segment: usize) -> std::ops::Range<usize> {
        let core = self.core_range(segment);
        core.start.saturating_sub(self.overlap)..(core.end + self.overlap).min(self.frames)
    }

    fn of_frame(&self, frame: usize) -> usize {
        (frame / self.core).min(self.count() - 1)
    }
}

/// One streamed pass over the run: which channels, in which blocks, with which settings.
struct Pass<'a> {
    set: &'a StreamSet,
    segments: &'a Segments,
    columns: &'a [usize],
    config: &'a ReduceConfig,
}

impl Pass<'_> {
    /// Reads block `segment` (its extended range) into the reused `buffers`, masking
    /// spikes in the spans of `windows` placed at `offset`.
    fn read(
        &self,
        segment: usize,
        windows: &[&DwellWindow],
        offset: f64,
        buffers: (Vec<f32>, Vec<bool>),
    ) -> Result<ChannelBlock> {
        let Pass { set, segments, columns, config } = *self;
        let rows = segments.extended(segment);
        let times = &set.times[rows.clone()];
        let mut spans: Vec<std::ops::Range<usize>> = windows
            .iter()
            .map(|w| times.partition_point(|&t| t < w.start + offset)..times.partition_point(|&t| t < w.end + offset))
            .filter(|s| !s.is_empty())
            .collect();
        spans.sort_by_key(|s| s.start);
        let mut merged: Vec<std::ops::Range<usize>> = Vec::with_capacity(spans.len());
        for span in spans {
            match merged.last_mut() {
                Some(last) if span.start <= last.end => last.end = last.end.max(span.end),
                _ => merged.push(span),
            }
        }
        let (mut samples, masks) = buffers;
        set.read_into(rows, columns, &mut samples)?;
        let data = ndarray::Array2::from_shape_vec((columns.len(), times.len()), samples)
            .map_err(|e| Error::Runtime(e.to_string()))?;
        Ok(ChannelBlock::from_channels(
            times.to_vec(),
            data,
            masks,
            &merged,
            config.spike_threshold,
            config.spike_dilate,
        ))
    }
}

/// Adds a block's core samples to each channel's QA.
fn accumulate_qa(accumulators: &mut [QaAccumulator], block: &ChannelBlock, segments: &Segments, segment: usize) {
    let (rows, core) = (segments.extended(segment), segments.core_range(segment));
    let local = core.start - rows.start..core.end - rows.start;
    accumulators
        .par_iter_mut()
        .zip(block.channel_rows())
        .zip(&block.sigma)
        .for_each(|((q, row), &sigma)| q.add(row, local.clone(), sigma));
}

/// Windows grouped by the segment whose core holds their first sample (each window
/// widened by `margin` s either side and placed at `offset`).
fn assign_windows(
    times: &[f64],
    segments: &Segments,
    windows: &[DwellWindow],
    offset: f64,
    margin: f64,
) -> Vec<Vec<usize>> {
    let mut assigned = vec![Vec::new(); segments.count()];
    for (k, w) in windows.iter().enumerate() {
        let first = times.partition_point(|&t| t < w.start + offset - margin);
        assigned[segments.of_frame(first)].push(k);
    }
    assigned
}

/// Up to [`CLOCK_CANDIDATES`] mapped channels for the clock search, taken in turn from
/// each (feed, pol) so every beam contributes; returns their set columns.
fn clock_candidates(selected: &[&crate::instrument::channels::ChannelInfo], columns: &[usize]) -> Vec<usize> {
    let mut groups: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for (k, c) in selected.iter().enumerate().filter(|(_, c)| c.good) {
        groups.entry((c.feed, c.pol)).or_default().push(columns[k]);
    }
    let mut chosen = Vec::new();
    let deepest = groups.values().map(Vec::len).max().unwrap_or(0);
    for depth in 0..deepest {
        chosen.extend(groups.values().filter_map(|g| g.get(depth)));
    }
    chosen.truncate(CLOCK_CANDIDATES);
    chosen.sort_unstable();
    chosen
}

/// Dwells kept for the clock search: the brightest, as many as this.
const CLOCK_DWELLS: usize = 60;
/// Channels read for the clock search, and how many of the quietest good ones are used.
const CLOCK_CANDIDATES: usize = 96;
const CLOCK_CHANNELS: usize = 48;

/// The clock offset from a first, light pass: up to 96 mapped channels spread over the
/// feeds are streamed, QA'd, and the samples around the brightest 60 dwells (widened by
/// the search range) are kept — bounded memory whatever the run length — for the search
/// over the 48 quietest good channels.
fn clock_pass(
    set: &StreamSet,
    segments: &Segments,
    windows: &[DwellWindow],
    candidates: &[usize],
    range: f64,
    config: &ReduceConfig,
) -> Result<clock::OffsetEstimate> {
    let widened: Vec<DwellWindow> =
        windows.iter().map(|w| DwellWindow { start: w.start - range, end: w.end + range, ..w.clone() }).collect();
    let assigned = assign_windows(&set.times, segments, &widened, 0.0, 0.0);
    let mut quality = vec![QaAccumulator::default(); candidates.len()];
    // (score, dwell, first frame of its samples, the samples)
    let mut kept: Vec<(f64, usize, usize, ChannelBlock)> = Vec::new();
    let rate = median_rate(&set.times);
    let pass = Pass { set, segments, columns: candidates, config };
    let bar = stage(config.progress, segments.frames, "clock");
    let mut buffers = (Vec::new(), Vec::new());
    for (segment, assigned) in assigned.iter().enumerate() {
        let mine: Vec<&DwellWindow> = assigned.iter().map(|&k| &widened[k]).collect();
        let block = pass.read(segment, &mine, 0.0, std::mem::take(&mut buffers))?;
        let (rows, core) = (segments.extended(segment), segments.core_range(segment));
        accumulate_qa(&mut quality, &block, segments, segment);
        for &k in assigned {
            let score: f64 = block
                .lockin(&widened[k], 0.0, 1, rate)
                .iter()
                .flatten()
                .filter(|l| l.sigma > 0.0)
                .map(|l| (l.amplitude() / l.sigma).powi(2))
                .sum();
            let span = block.span(widened[k].start, widened[k].end);
            let samples = ChannelBlock {
                times: block.times[span.clone()].to_vec(),
                data: block.data.slice(ndarray::s![.., span.clone()]).to_owned(),
                mask: block.mask.slice(ndarray::s![.., span.clone()]).to_owned(),
                sigma: block.sigma.clone(),
            };
            kept.push((score, k, rows.start + span.start, samples));
        }
        kept.sort_by(|a, b| b.0.total_cmp(&a.0));
        kept.truncate(CLOCK_DWELLS);
        buffers = block.into_buffers();
        bar.inc(core.len() as u64);
    }
    bar.finish_and_clear();
    let mut qa: Vec<ChannelQa> = quality.iter().map(QaAccumulator::finish).collect();
    flag_noisy(&mut qa);
    let mut quiet: Vec<usize> = (0..qa.len()).filter(|&c| qa[c].flag.is_none()).collect();
    quiet.sort_by(|&a, &b| qa[a].sigma.total_cmp(&qa[b].sigma));
    quiet.truncate(CLOCK_CHANNELS);
    if quiet.is_empty() || kept.is_empty() {
        return Err(Error::Rejected(
            "no usable channel or dwell to estimate the clock offset from: give --clock-offset SECONDS".into(),
        ));
    }
    // The kept stretches, merged on their frame numbers (neighbouring dwells overlap).
    let mut frames: BTreeMap<usize, (f64, Vec<f32>, Vec<bool>)> = BTreeMap::new();
    for (_, _, first, samples) in &kept {
        for i in 0..samples.times.len() {
            frames.entry(first + i).or_insert_with(|| {
                let column = samples.data.column(i);
                let mask = samples.mask.column(i);
                (samples.times[i], quiet.iter().map(|&c| column[c]).collect(), quiet.iter().map(|&c| mask[c]).collect())
            });
        }
    }
    let n = frames.len();
    let times: Vec<f64> = frames.values().map(|f| f.0).collect();
    let mut data = ndarray::Array2::<f32>::zeros((quiet.len(), n));
    let mut mask = ndarray::Array2::<bool>::from_elem((quiet.len(), n), false);
    for (i, (_, values, masked)) in frames.values().enumerate() {
        data.column_mut(i).assign(&ndarray::ArrayView1::from(values));
        mask.column_mut(i).assign(&ndarray::ArrayView1::from(masked));
    }
    let mut bright: Vec<DwellWindow> = kept.iter().map(|k| windows[k.1].clone()).collect();
    bright.sort_by(|a, b| a.start.total_cmp(&b.start));
    let sigma = quiet.iter().map(|&c| qa[c].sigma).collect();
    Ok(clock::estimate_offset(&ChannelBlock { times, data, mask, sigma }, &bright, range))
}

/// Runs the whole reduction and writes its outputs.
pub fn reduce(inputs: &ReduceInputs, config: &ReduceConfig) -> Result<ReduceOutcome> {
    config.validate()?;
    let log = read_run_log(&inputs.run)?;
    let windows = dwell_windows(&log);
    let ungridded = windows.iter().any(|w| w.role != "tie" && (w.row < 0 || w.col < 0));
    if config.pixel.is_none() && ungridded {
        return Err(Error::input(
            Location::file(&inputs.run.join("dwells.csv")).at_column("row"),
            "the plan has points without a grid row/col: give --pixel DX,DY to bin them to a regular grid",
        ));
    }
    let map = ChannelMap::read(&inputs.channels)?;
    let set = StreamSet::open(&inputs.timestreams, inputs.runfile.as_deref())?;
    let source = inputs.timestreams.first().cloned().unwrap_or_default();
    let selected: Vec<&crate::instrument::channels::ChannelInfo> = map
        .channels
        .iter()
        .filter(|c| config.specs.as_ref().is_none_or(|s| s.contains(&c.spec)))
        .filter(|c| config.pols.as_ref().is_none_or(|p| p.contains(&c.pol)))
        .collect();
    ChannelMap { channels: selected.iter().map(|c| (*c).clone()).collect() }.check_against(
        &set.channels,
        &inputs.channels,
        &source,
    )?;
    if set.frames() < 2 {
        return Err(Error::input(Location::file(&source), "fewer than two samples: nothing to reduce"));
    }
    let (t_first, t_last) = (set.times[0], set.times[set.frames() - 1]);
    let overlap = windows.iter().filter(|w| w.end > t_first - 5.0 && w.start < t_last + 5.0).count();
    if overlap == 0 {
        return Err(Error::input(
            Location::file(&inputs.run.join("dwells.csv")),
            format!(
                "no dwell of the run overlaps the timestreams ({} .. {} s UNIX): wrong run, wrong files, or a clock offset beyond reach",
                t_first, t_last
            ),
        ));
    }
    let index: BTreeMap<&str, usize> = set.channels.iter().enumerate().map(|(i, c)| (c.as_str(), i)).collect();
    // Channels in file order, so each file's block is decoded straight into its rows.
    let mut selected = selected;
    selected.sort_by_key(|c| index[c.channel.as_str()]);
    let columns: Vec<usize> = selected.iter().map(|c| index[c.channel.as_str()]).collect();

    // Blocks: long enough for the memory budget, overlapping by a whole (widened) window
    // and by the flux-jump context.
    let rate = median_rate(&set.times);
    let range = match config.clock_offset {
        ClockOffset::Auto { range } => range,
        ClockOffset::Fixed(_) => 0.0,
    };
    let longest = windows.iter().map(|w| w.end - w.start).fold(0.0, f64::max);
    let overlap_frames = (((longest + 2.0 * range + 1.0) * rate).ceil() as usize).max(qa::JUMP_WINDOW + 2);
    let segments = Segments::plan(set.frames(), columns.len(), overlap_frames, config.memory_mb);

    // Clock offset: a light first pass over a few channels.
    let estimate = match config.clock_offset {
        ClockOffset::Fixed(s) => clock::OffsetEstimate { offset: s, interval: None },
        ClockOffset::Auto { range } => {
            let candidates = clock_candidates(&selected, &columns);
            clock_pass(&set, &segments, &windows, &candidates, range, config)?
        }
    };
    let offset = estimate.offset;

    // The main pass: QA, spike masks and the lock-in of every channel at every dwell,
    // block by block.
    let assigned = assign_windows(&set.times, &segments, &windows, offset, 0.0);
    let mut accumulators = vec![QaAccumulator::default(); columns.len()];
    let mut lockins: Vec<Vec<Option<LockIn>>> = vec![vec![None; windows.len()]; columns.len()];
    let pass = Pass { set: &set, segments: &segments, columns: &columns, config };
    let bar = stage(config.progress, segments.frames, "lock-in");
    // One pair of sample and mask buffers serves every block (no fresh pages per block).
    let mut buffers = (Vec::new(), Vec::new());
    for (segment, assigned) in assigned.iter().enumerate() {
        let mine: Vec<&DwellWindow> = assigned.iter().map(|&k| &windows[k]).collect();
        let block = pass.read(segment, &mine, offset, std::mem::take(&mut buffers))?;
        let core = segments.core_range(segment);
        accumulate_qa(&mut accumulators, &block, &segments, segment);
        let results: Vec<(usize, Vec<Option<LockIn>>)> =
            assigned.par_iter().map(|&k| (k, block.lockin(&windows[k], offset, config.baseline_order, rate))).collect();
        for (k, per_channel) in results {
            for (channel, l) in lockins.iter_mut().zip(per_channel) {
                channel[k] = l;
            }
        }
        buffers = block.into_buffers();
        bar.inc(core.len() as u64);
    }
    bar.finish_and_clear();
    let mut quality: Vec<ChannelQa> = accumulators.iter().map(QaAccumulator::finish).collect();
    flag_noisy(&mut quality);
    for (q, c) in quality.iter_mut().zip(&selected) {
        if q.flag.is_none() && !c.good {
            q.flag = Some(Flag::NotMapped);
        }
    }
    let good: Vec<usize> = (0..selected.len()).filter(|&k| quality[k].flag.is_none()).collect();
    if good.is_empty() {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for q in &quality {
            *counts.entry(q.flag.map_or_else(|| "none".into(), |f| f.to_string())).or_default() += 1;
        }
        return Err(Error::Rejected(format!("every selected channel was flagged by QA: {counts:?}")));
    }
    let flagged_dwell = |l: &LockIn| l.n_masked as f64 > config.max_masked_fraction * (l.n_used + l.n_masked) as f64;
    let dwells_flagged = (0..windows.len())
        .filter(|&k| {
            good.iter().filter(|&&c| lockins[c][k].as_ref().is_some_and(flagged_dwell)).count() * 2 > good.len()
        })
        .count();

    // Phase per channel (group median for channels too faint to pin their own).
    let omega = windows.first().map_or(2.0 * std::f64::consts::PI * 5.0, |w| w.omega);
    let mut phases: Vec<Option<calibrate::PhaseCal>> =
        lockins.iter().map(|l| calibrate::channel_phase(l, config.phase_snr_min, omega)).collect();
    let mut group_phase: BTreeMap<(u32, u32), Vec<f64>> = BTreeMap::new();
    for &k in &good {
        if let Some(p) = phases[k] {
            group_phase.entry((selected[k].feed, selected[k].pol)).or_default().push(p.phase);
        }
    }
    // Fallbacks for channels that see too little to pin their own phase: the median of
    // their feed/pol group, else of the whole array (detector lags are alike), else 0.
    let median = |list: &[f64]| {
        let mut sorted = list.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted.get(sorted.len() / 2).copied()
    };
    let array_phase = median(&group_phase.values().flatten().copied().collect::<Vec<_>>()).unwrap_or(0.0);
    for &k in &good {
        if phases[k].is_none() {
            let phase =
                group_phase.get(&(selected[k].feed, selected[k].pol)).and_then(|l| median(l)).unwrap_or(array_phase);
            phases[k] = Some(calibrate::PhaseCal { phase, tau: None, dwells_used: 0 });
        }
    }

    // In-phase values per channel and dwell.
    let mut values: Vec<coadd::ChannelValues> = (0..selected.len())
        .map(|k| {
            lockins[k]
                .iter()
                .map(|l| match (l, phases[k], quality[k].flag) {
                    (Some(l), Some(p), None) if !flagged_dwell(l) && l.sigma > 0.0 => {
                        Some(calibrate::in_phase(l, p.phase))
                    }
                    _ => None,
                })
                .collect()
        })
        .collect();

    // Drift from tie points.
    let ties: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role == "tie").collect();
    let mut tie_scatter = None;
    if config.drift && ties.len() >= 2 {
        let tie_values: Vec<Vec<Option<(f64, f64)>>> =
            values.iter().map(|v| ties.iter().map(|&k| v[k]).collect()).collect();
        if let Some((gains, scatter)) = calibrate::tie_gains(&tie_values, ties.len()) {
            tie_scatter = Some(scatter);
            let times: Vec<f64> = ties.iter().map(|&k| windows[k].t_on).collect();
            for channel in &mut values {
                for (k, v) in channel.iter_mut().enumerate() {
                    if let Some((value, sigma)) = v {
                        let g = calibrate::gain_at(&times, &gains, windows[k].t_on);
                        *v = Some((*value / g, *sigma / g));
                    }
                }
            }
        }
    }

    // Co-add and grid per (feed, pol), over the grid dwells.
    let grid_dwells: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role != "tie").collect();
    let mut groups: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for &k in &good {
        let pol = if config.combine_pols { COMBINED_POL } else { selected[k].pol };
        groups.entry((selected[k].feed, pol)).or_default().push(k);
    }
    let mut map_rows = Vec::new();
    for (&(feed, pol), members) in &groups {
        let channels: Vec<coadd::ChannelValues> =
            members.iter().map(|&k| grid_dwells.iter().map(|&d| values[k][d]).collect()).collect();
        let (combined, _) = coadd::coadd(&channels, grid_dwells.len());
        let places: Vec<(i32, i32, Point)> =
            grid_dwells.iter().map(|&d| (windows[d].row, windows[d].col, windows[d].position)).collect();
        for pixel in coadd::grid(&places, &combined, config.pixel) {
            map_rows.push((feed, pol, pixel));
        }
    }

    std::fs::create_dir_all(&inputs.out).map_err(|e| Error::writing(&inputs.out, e))?;
    write_lockin(&inputs.out.join("lockin.parquet"), &windows, &selected, &lockins)?;
    write_maps(&inputs.out.join("maps.parquet"), &map_rows)?;
    write_qa(&inputs.out.join("qa.csv"), &selected, &quality)?;
    write_phases(&inputs.out.join("phases.csv"), &selected, &phases)?;
    let mut flagged: BTreeMap<String, usize> = BTreeMap::new();
    for q in &quality {
        if let Some(flag) = q.flag {
            *flagged.entry(flag.to_string()).or_default() += 1;
        }
    }
    let outcome = ReduceOutcome {
        clock_offset: offset,
        clock_offset_interval: estimate.interval,
        channels_used: good.len(),
        channels_flagged: flagged,
        dwells: windows.len(),
        dwells_flagged,
        tie_scatter,
        maps: groups.len(),
        blocks: segments.count(),
    };
    write_provenance(&inputs.out.join("provenance.json"), inputs, &set.hashes(), config, &outcome)?;
    Ok(outcome)
}

fn polars_write(path: &Path, columns: Vec<Column>) -> Result<()> {
    let mut frame = DataFrame::new_infer_height(columns).map_err(|e| Error::Runtime(e.to_string()))?;
    crate::csvio::write_atomically(path, |out| {
        ParquetWriter::new(out).finish(&mut frame).map(drop).map_err(std::io::Error::other)
    })
}

fn write_lockin(
    path: &Path,
    windows: &[DwellWindow],
    selected: &[&crate::instrument::channels::ChannelInfo],
    lockins: &[Vec<Option<LockIn>>],
) -> Result<()> {
    let (mut id, mut channel, mut i, mut q, mut amp, mut phase, mut sigma, mut used, mut masked) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    for (c, results) in selected.iter().zip(lockins) {
        for (w, l) in windows.iter().zip(results) {
            if let Some(l) = l {
                id.push(w.point_id);
                channel.push(c.channel.clone());
                i.push(l.i);
                q.push(l.q);
                amp.push(l.amplitude());
                phase.push(l.phase());
                sigma.push(l.sigma);
                used.push(l.n_used as u32);
                masked.push(l.n_masked as u32);
            }
        }
    }
    polars_write(
        path,
        vec![
            Column::new("point_id".into(), id),
            Column::new("channel".into(), channel),
            Column::new("i".into(), i),
            Column::new("q".into(), q),
            Column::new("amp".into(), amp),
            Column::new("phase".into(), phase),
            Column::new("sigma".into(), sigma),
            Column::new("n_used".into(), used),
            Column::new("n_masked".into(), masked),
        ],
    )
}

fn write_maps(path: &Path, rows: &[(u32, u32, coadd::Pixel)]) -> Result<()> {
    polars_write(
        path,
        vec![
            Column::new("feed".into(), rows.iter().map(|r| r.0).collect::<Vec<_>>()),
            Column::new("pol".into(), rows.iter().map(|r| r.1).collect::<Vec<_>>()),
            Column::new("row".into(), rows.iter().map(|r| r.2.row).collect::<Vec<_>>()),
            Column::new("col".into(), rows.iter().map(|r| r.2.col).collect::<Vec<_>>()),
            Column::new("x_m".into(), rows.iter().map(|r| r.2.position.x).collect::<Vec<_>>()),
            Column::new("y_m".into(), rows.iter().map(|r| r.2.position.y).collect::<Vec<_>>()),
            Column::new("value".into(), rows.iter().map(|r| r.2.value).collect::<Vec<_>>()),
            Column::new("sigma".into(), rows.iter().map(|r| r.2.sigma).collect::<Vec<_>>()),
            Column::new("n_channels".into(), rows.iter().map(|r| r.2.n_channels as u32).collect::<Vec<_>>()),
        ],
    )
}

fn write_qa(path: &Path, selected: &[&crate::instrument::channels::ChannelInfo], quality: &[ChannelQa]) -> Result<()> {
    let rows = selected.iter().zip(quality).map(|(c, q)| {
        vec![
            c.channel.clone(),
            crate::csvio::fmt_f64(q.sigma),
            crate::csvio::fmt_f64(q.nan_fraction),
            crate::csvio::fmt_f64(q.railed_fraction),
            q.jumps.to_string(),
            q.flag.map_or_else(String::new, |f| f.to_string()),
        ]
    });
    crate::csvio::write_csv(path, &["channel", "sigma", "nan_fraction", "railed_fraction", "flux_jumps", "flag"], rows)
}

fn write_phases(
    path: &Path,
    selected: &[&crate::instrument::channels::ChannelInfo],
    phases: &[Option<calibrate::PhaseCal>],
) -> Result<()> {
    let rows = selected.iter().zip(phases).map(|(c, p)| {
        vec![
            c.channel.clone(),
            p.map_or_else(String::new, |p| crate::csvio::fmt_f64(p.phase)),
            p.and_then(|p| p.tau).map_or_else(String::new, crate::csvio::fmt_f64),
            p.map_or(0, |p| p.dwells_used).to_string(),
        ]
    });
    crate::csvio::write_csv(path, &["channel", "phase_rad", "tau_s", "dwells_used"], rows)
}

/// `hashes` are the timestream files' SHA-256s, taken while they were opened.
fn write_provenance(
    path: &Path,
    inputs: &ReduceInputs,
    hashes: &[(PathBuf, String)],
    config: &ReduceConfig,
    outcome: &ReduceOutcome,
) -> Result<()> {
    let mut files: Vec<serde_json::Value> =
        hashes.iter().map(|(p, h)| serde_json::json!({ "path": p.display().to_string(), "sha256": h })).collect();
    for p in [inputs.channels.clone(), inputs.run.join("dwells.csv"), inputs.run.join("chop_edges.csv")] {
        files.push(serde_json::json!({ "path": p.display().to_string(), "sha256": sha256_file(&p)? }));
    }
    let document = serde_json::json!({
        "software": { "name": "hotspot", "version": env!("CARGO_PKG_VERSION") },
        "inputs": files,
        "parameters": {
            "specs": config.specs, "pols": config.pols,
            "spike_threshold_sigma": config.spike_threshold, "spike_dilate_samples": config.spike_dilate,
            "baseline_order": config.baseline_order, "max_masked_fraction": config.max_masked_fraction,
            "clock_offset": match config.clock_offset { ClockOffset::Auto { range } => format!("auto (±{range} s)"), ClockOffset::Fixed(s) => format!("{s} s") },
            "drift_correction": config.drift, "phase_snr_min": config.phase_snr_min,
            "combine_pols": config.combine_pols, "memory_mb": config.memory_mb,
            "pixel_m": config.pixel.map(|p| [p.x, p.y]),
        },
        "results": {
            "clock_offset_s": outcome.clock_offset,
            "clock_offset_interval_s": outcome.clock_offset_interval.map(|(low, high)| [low, high]),
            "channels_used": outcome.channels_used,
            "channels_flagged": outcome.channels_flagged, "dwells": outcome.dwells,
            "dwells_flagged": outcome.dwells_flagged, "tie_point_gain_scatter": outcome.tie_scatter, "maps": outcome.maps,
            "blocks": outcome.blocks,
        },
    });
    let text = serde_json::to_string_pretty(&document).map_err(|e| Error::Runtime(e.to_string()))?;
    crate::csvio::write_atomically(path, |out| out.write_all(text.as_bytes()))
}
