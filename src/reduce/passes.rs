//! The streamed passes over the timestreams: the run's frames cut into memory-budgeted,
//! overlapping blocks, each read into reused buffers with its spikes masked; the light
//! clock pass over a few channels; and the main pass that accumulates every channel's QA
//! and lock-ins block by block.

use std::collections::BTreeMap;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::instrument::channels::ChannelInfo;
use crate::instrument::stream::{size_for_overwrite, StreamSet};
use crate::progress::Progress;
use crate::reduce::block::{median_rate, ChannelBlock};
use crate::reduce::despike::{glitch_stride, MaskSpan};
use crate::reduce::lockin::LockIn;
use crate::reduce::qa::{flag_noisy, ChannelQa, QaAccumulator};
use crate::reduce::{clock, clock_search};
use crate::reduce::{DwellWindow, ReduceConfig};

/// How the run's frames are cut into blocks: the cores tile the frames; a block reads
/// its core plus `overlap` frames either side, so a window that starts in the core lies
/// wholly inside the block and a flux jump near a core's edge has its context.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Segments {
    core: usize,
    overlap: usize,
    frames: usize,
}

/// Bytes held per frame and channel while a block is reduced: the frame-major block as
/// read (f32), its channel-major copy (f32), the spike mask, and the despiking scratch.
const BYTES_PER_SAMPLE: f64 = 16.0;

impl Segments {
    pub(crate) fn plan(frames: usize, channels: usize, overlap: usize, memory_mb: f64) -> Segments {
        let affordable = (memory_mb * 1e6 / (BYTES_PER_SAMPLE * channels.max(1) as f64)) as usize;
        // Below a few overlaps per core the re-read margins would dominate.
        let core = affordable.saturating_sub(2 * overlap).max(2 * overlap).max(1);
        Segments { core, overlap, frames }
    }

    pub(crate) fn count(&self) -> usize {
        self.frames.div_ceil(self.core).max(1)
    }

    pub(crate) fn core_range(&self, segment: usize) -> std::ops::Range<usize> {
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
pub(crate) struct Pass<'a> {
    pub(crate) set: &'a StreamSet,
    pub(crate) segments: &'a Segments,
    pub(crate) columns: &'a [usize],
    pub(crate) config: &'a ReduceConfig,
    /// Whether the windows are the dwells' own chop windows (the main pass), so samples can
    /// be compared with their same-phase neighbours; widened search windows are not.
    pub(crate) chop_windows: bool,
}

impl Pass<'_> {
    /// Reads block `segment` (its extended range) into the reused `buffers`, masking
    /// spikes in the spans of `windows` placed at `offset`.
    pub(crate) fn read(
        &self,
        segment: usize,
        windows: &[&DwellWindow],
        offset: f64,
        buffers: (Vec<f32>, Vec<bool>),
    ) -> Result<ChannelBlock> {
        let (mut samples, masks) = buffers;
        self.read_samples(segment, &mut samples)?;
        self.masked(segment, windows, offset, (samples, masks))
    }

    /// Frames `rows` (any range, not a planned block) read and masked like a block: what a
    /// live reduction demodulates one dwell from as soon as its window is recorded.
    pub(crate) fn read_rows(
        &self,
        rows: std::ops::Range<usize>,
        windows: &[&DwellWindow],
        offset: f64,
    ) -> Result<ChannelBlock> {
        let mut samples = Vec::new();
        self.set.read_into(rows.clone(), self.columns, &mut samples)?;
        self.masked_rows(rows, windows, offset, (samples, Vec::new()))
    }

    /// Block `segment`'s samples of the pass's channels (channel-major), unmasked.
    pub(crate) fn read_samples(&self, segment: usize, samples: &mut Vec<f32>) -> Result<()> {
        self.set.read_into(self.segments.extended(segment), self.columns, samples)
    }

    /// Block `segment` from its samples already read, its spikes masked in the spans of
    /// `windows` placed at `offset`.
    fn masked(
        &self,
        segment: usize,
        windows: &[&DwellWindow],
        offset: f64,
        buffers: (Vec<f32>, Vec<bool>),
    ) -> Result<ChannelBlock> {
        self.masked_rows(self.segments.extended(segment), windows, offset, buffers)
    }

    /// Frames `rows` from their samples already read, spikes masked in the spans of `windows`.
    fn masked_rows(
        &self,
        rows: std::ops::Range<usize>,
        windows: &[&DwellWindow],
        offset: f64,
        (samples, masks): (Vec<f32>, Vec<bool>),
    ) -> Result<ChannelBlock> {
        let Pass { set, columns, config, chop_windows, .. } = *self;
        let times = &set.times[rows];
        let rate = median_rate(times);
        let mut spans: Vec<MaskSpan> = windows
            .iter()
            .map(|w| {
                let range =
                    times.partition_point(|&t| t < w.start + offset)..times.partition_point(|&t| t < w.end + offset);
                // The shorter of the chop's ON and OFF stretches, in samples.
                let period = std::f64::consts::TAU / w.omega * rate;
                let half_period = w.duty.min(1.0 - w.duty) * period;
                MaskSpan { range, stride: glitch_stride(half_period), period: chop_windows.then_some(period) }
            })
            .filter(|s| !s.range.is_empty())
            .collect();
        spans.sort_by_key(|s| s.range.start);
        let mut merged: Vec<MaskSpan> = Vec::with_capacity(spans.len());
        for span in spans {
            match merged.last_mut() {
                Some(last) if span.range.start <= last.range.end => {
                    last.range.end = last.range.end.max(span.range.end);
                    last.stride = last.stride.min(span.stride);
                    // Two windows in one stretch: its periods are no longer one chop's.
                    last.period = None;
                }
                _ => merged.push(span),
            }
        }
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
pub(crate) fn accumulate_qa(
    accumulators: &mut [QaAccumulator],
    block: &ChannelBlock,
    segments: &Segments,
    segment: usize,
) {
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
pub(crate) fn assign_windows(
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
pub(crate) fn clock_candidates(selected: &[&ChannelInfo], columns: &[usize]) -> Vec<usize> {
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
///
/// `main` is the main pass (its files, blocks, channels and settings); `first` its first
/// block's samples, already read: the candidates' rows are copied out of it
/// rather than read again. Holding it beside this pass's own smaller block stays within the
/// memory budget (4 of the main pass's 16 bytes per sample), and the main pass then keeps it
/// as its block, so a run that fits one block is read once in all.
pub(crate) fn clock_pass(
    main: &Pass<'_>,
    windows: &[DwellWindow],
    candidates: &[usize],
    first: &[f32],
    range: f64,
    progress: &dyn Progress,
) -> Result<clock::OffsetEstimate> {
    let Pass { set, segments, config, .. } = *main;
    let widened: Vec<DwellWindow> =
        windows.iter().map(|w| DwellWindow { start: w.start - range, end: w.end + range, ..w.clone() }).collect();
    let assigned = assign_windows(&set.times, segments, &widened, 0.0, 0.0);
    let mut quality = vec![QaAccumulator::default(); candidates.len()];
    // (score, dwell, first frame of its samples, the samples)
    let mut kept: Vec<(f64, usize, usize, ChannelBlock)> = Vec::new();
    let rate = median_rate(&set.times);
    let pass = Pass { set, segments, columns: candidates, config, chop_windows: false };
    let bar = progress.stage("clock", segments.frames as u64);
    let mut buffers = (Vec::new(), Vec::new());
    for (segment, assigned) in assigned.iter().enumerate() {
        let mine: Vec<&DwellWindow> = assigned.iter().map(|&k| &widened[k]).collect();
        let (rows, core) = (segments.extended(segment), segments.core_range(segment));
        let block = if segment == 0 {
            let (mut samples, masks) = std::mem::take(&mut buffers);
            let n = rows.len();
            size_for_overwrite(&mut samples, candidates.len() * n);
            // Row by row on every core (a first block's copy is tens of MB of fresh pages).
            samples.par_chunks_mut(n.max(1)).zip(candidates).for_each(|(row, c)| {
                let p = main.columns.iter().position(|m| m == c).expect("candidates are mapped columns");
                row.copy_from_slice(&first[p * n..(p + 1) * n]);
            });
            pass.masked(segment, &mine, 0.0, (samples, masks))?
        } else {
            pass.read(segment, &mine, 0.0, std::mem::take(&mut buffers))?
        };
        accumulate_qa(&mut quality, &block, segments, segment);
        // Every dwell is scored (in parallel); only those that can still be among the
        // brightest have their samples copied.
        let mut scores: Vec<(f64, usize)> = assigned
            .par_iter()
            .map(|&k| {
                let lockins = block.lockin(&widened[k], 0.0, 1, rate);
                let score =
                    lockins.iter().flatten().filter(|l| l.sigma > 0.0).map(|l| (l.amplitude() / l.sigma).powi(2));
                (score.sum(), k)
            })
            .collect();
        scores.sort_by(|a, b| b.0.total_cmp(&a.0));
        scores.truncate(CLOCK_DWELLS);
        for (score, k) in scores {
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
        bar.advance(core.len() as u64);
    }
    drop(bar);
    let mut qa: Vec<ChannelQa> = quality.iter().map(QaAccumulator::finish).collect();
    flag_noisy(&mut qa);
    let mut quiet: Vec<usize> = (0..qa.len()).filter(|&c| qa[c].flag.is_none()).collect();
    quiet.sort_by(|&a, &b| qa[a].sigma.total_cmp(&qa[b].sigma));
    quiet.truncate(CLOCK_CHANNELS);
    if quiet.is_empty() || kept.is_empty() {
        return Err(Error::Rejected(
            "no usable channel or dwell to estimate the clock offset from: give a fixed clock offset".into(),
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

/// Channels the wide clock search demodulates: every other candidate (still every feed's),
/// so its sub-block sums stay a few tens of MB for a long run.
const WIDE_SEARCH_CHANNELS: usize = CLOCK_CANDIDATES / 2;

/// The wide clock search: the candidates' samples streamed block by block into their
/// demodulated sub-block sums (nothing else kept), then every offset within ±`range` tried.
pub(crate) fn wide_clock_pass(
    main: &Pass<'_>,
    windows: &[DwellWindow],
    candidates: &[usize],
    range: f64,
    progress: &dyn Progress,
) -> Result<Option<clock_search::WideSearch>> {
    let Pass { set, segments, config, .. } = *main;
    let (Some(first), Some(&t_first), Some(&t_last)) = (windows.first(), set.times.first(), set.times.last()) else {
        return Ok(None);
    };
    let step = candidates.len().div_ceil(WIDE_SEARCH_CHANNELS).max(1);
    let columns: Vec<usize> = candidates.iter().step_by(step).copied().collect();
    let pass = Pass { set, segments, columns: &columns, config, chop_windows: false };
    let mut demodulated = clock_search::Demodulated::new(columns.len(), first.omega, t_first, t_last);
    let bar = progress.stage("clock search", segments.frames as u64);
    let mut buffers = (Vec::new(), Vec::new());
    for segment in 0..segments.count() {
        // No windows: nothing is masked, only each channel's σ is measured.
        let block = pass.read(segment, &[], 0.0, std::mem::take(&mut buffers))?;
        let (rows, core) = (segments.extended(segment), segments.core_range(segment));
        demodulated.add(&block, core.start - rows.start..core.end - rows.start);
        buffers = block.into_buffers();
        bar.advance(core.len() as u64);
    }
    Ok(clock_search::search(&demodulated, windows, range))
}

/// What the main pass leaves: every channel's QA accumulators and its lock-in at every dwell.
pub(crate) struct MainPass {
    pub(crate) accumulators: Vec<QaAccumulator>,
    pub(crate) lockins: Vec<Vec<Option<LockIn>>>,
}

/// The main pass: QA, spike masks and the lock-in of every channel at every dwell, block
/// by block, with the windows placed at the clock `offset`.
pub(crate) fn main_pass(
    pass: &Pass<'_>,
    windows: &[DwellWindow],
    offset: f64,
    mut first: Option<Vec<f32>>,
    progress: &dyn Progress,
) -> Result<MainPass> {
    let (set, segments, columns, config) = (pass.set, pass.segments, pass.columns, pass.config);
    let rate = median_rate(&set.times);
    let assigned = assign_windows(&set.times, segments, windows, offset, 0.0);
    let mut accumulators = vec![QaAccumulator::default(); columns.len()];
    let mut lockins: Vec<Vec<Option<LockIn>>> = vec![vec![None; windows.len()]; columns.len()];
    let bar = progress.stage("lock-in", segments.frames as u64);
    // One pair of sample and mask buffers serves every block (no fresh pages per block).
    let mut buffers = (Vec::new(), Vec::new());
    for (segment, assigned) in assigned.iter().enumerate() {
        let mine: Vec<&DwellWindow> = assigned.iter().map(|&k| &windows[k]).collect();
        let block = match first.take().filter(|_| segment == 0) {
            Some(samples) => pass.masked(segment, &mine, offset, (samples, std::mem::take(&mut buffers).1))?,
            None => pass.read(segment, &mine, offset, std::mem::take(&mut buffers))?,
        };
        let core = segments.core_range(segment);
        accumulate_qa(&mut accumulators, &block, segments, segment);
        let results: Vec<(usize, Vec<Option<LockIn>>)> =
            assigned.par_iter().map(|&k| (k, block.lockin(&windows[k], offset, config.baseline_order, rate))).collect();
        for (k, per_channel) in results {
            for (channel, l) in lockins.iter_mut().zip(per_channel) {
                channel[k] = l;
            }
        }
        buffers = block.into_buffers();
        bar.advance(core.len() as u64);
    }
    Ok(MainPass { accumulators, lockins })
}
