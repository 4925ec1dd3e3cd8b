//! The reduction's pieces a live reduction runs as a run grows: the run's dwells as
//! windows, the channels chosen, one dwell demodulated from the frames around its window,
//! and maps co-added from the lock-ins so far — the batch reduction's own functions, so a
//! live map is what the batch would make of the same dwells.

use std::path::Path;

use crate::error::Result;
use crate::instrument::channels::{ChannelInfo, ChannelMap};
use crate::instrument::stream::StreamSet;
use crate::reduce::block::median_rate;
use crate::reduce::lockin::LockIn;
use crate::reduce::passes::{Pass, Segments};
use crate::reduce::products::Maps;
use crate::reduce::qa::ChannelQa;
use crate::reduce::{DwellWindow, ReduceConfig, ReduceInputs};
use crate::rundir::RunLog;

/// The run log's dwells as the reduction's windows (grid indices from the lattice where the
/// log has none).
pub fn windows(log: &RunLog, run: &Path, config: &ReduceConfig) -> Result<Vec<DwellWindow>> {
    super::run_windows(log, run, config)
}

/// The channels a reduction with `config` uses, in the set's file order, and their columns.
pub fn channels(
    map: &ChannelMap,
    set: &StreamSet,
    inputs: &ReduceInputs,
    config: &ReduceConfig,
) -> Result<(Vec<ChannelInfo>, Vec<usize>)> {
    super::choose_channels(map, set, inputs, config)
}

/// Frames either side of a window a live lock-in reads, so the window lies wholly inside
/// what is read. Few: every frame waited for is latency.
const CONTEXT_FRAMES: usize = 2;

/// Whether the set's frames cover `window` placed at `offset`, with the context either side.
pub fn covers(set: &StreamSet, window: &DwellWindow, offset: f64) -> bool {
    let end = set.times.partition_point(|&t| t < window.end + offset);
    set.frames() >= 2 && end + CONTEXT_FRAMES <= set.frames()
}

/// Every channel's lock-in of one dwell, from the frames about its window (masked and
/// demodulated as the batch does within a block).
pub fn dwell_lockins(
    set: &StreamSet,
    columns: &[usize],
    config: &ReduceConfig,
    window: &DwellWindow,
    offset: f64,
) -> Result<Vec<Option<LockIn>>> {
    let start = set.times.partition_point(|&t| t < window.start + offset).saturating_sub(CONTEXT_FRAMES);
    let end = (set.times.partition_point(|&t| t < window.end + offset) + CONTEXT_FRAMES).min(set.frames());
    let segments = Segments::plan(set.frames(), columns.len(), 0, config.memory_mb);
    let pass = Pass { set, segments: &segments, columns, config, chop_windows: true };
    let block = pass.read_rows(start..end, &[window], offset)?;
    Ok(block.lockin(window, offset, config.baseline_order, median_rate(&block.times)))
}

/// The clock offset the batch reduction would find in the dwells and frames so far (the
/// configured one when it is given).
pub fn clock_offset(
    set: &StreamSet,
    channels: &[ChannelInfo],
    columns: &[usize],
    windows: &[DwellWindow],
    config: &ReduceConfig,
) -> Result<crate::reduce::clock::OffsetEstimate> {
    let segments = super::plan_blocks(set, windows, columns, config);
    let pass = Pass { set, segments: &segments, columns, config, chop_windows: true };
    Ok(super::estimate_offset(&pass, windows, channels, &crate::progress::Silent)?.estimate)
}

/// The maps of the dwells so far: phases, in-phase values, drift and co-add as the batch
/// reduction computes them (every channel counted good: QA needs the whole run).
/// `lockins[channel][dwell]` pairs with `windows[dwell]`.
pub fn maps(
    lockins: &[Vec<Option<LockIn>>],
    channels: &[ChannelInfo],
    windows: &[DwellWindow],
    config: &ReduceConfig,
) -> Maps {
    let unflagged = ChannelQa { sigma: 0.0, nan_fraction: 0.0, railed_fraction: 0.0, jumps: 0, flag: None };
    let quality = vec![unflagged; channels.len()];
    let good: Vec<usize> = (0..channels.len()).collect();
    let calibrated = super::calibrate_channels(lockins, &quality, &good, channels, windows, config);
    super::coadd_maps(&calibrated.values, &good, channels, windows, &[], config).0
}
