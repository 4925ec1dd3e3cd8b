//! The beam-map reduction: channel QA → spike masking → complex lock-in per dwell and
//! channel → clock alignment → phase alignment → tie-point drift → co-add per (feed,
//! pol) → maps. Writes `lockin.parquet`, `maps.parquet`, `qa.csv`, `phases.csv` and
//! `provenance.json` (docs/formats.md).
//!
//! The timestreams are streamed in blocks of frames sized by a memory budget, overlapping
//! by a whole chop window so each dwell's window lies inside one block; with an automatic
//! clock offset a light first pass over a few channels finds it. Within a block, channels
//! (QA, despiking) and dwells (lock-in) run in parallel (rayon).

pub mod bands;
pub mod block;
pub mod calibrate;
pub mod channel_check;
pub mod clock;
pub mod clock_search;
pub mod coadd;
mod config;
pub mod despike;
pub mod drift;
pub mod live;
pub mod lockin;
pub mod output_set;
mod parquet_writer;
pub mod passes;
pub mod products;
mod provenance_record;
pub mod qa;
mod windows;

pub use config::{ClockOffset, ReduceConfig};
pub use windows::{dwell_windows, DwellWindow};

use std::collections::BTreeMap;
use std::path::PathBuf;

use rayon::prelude::*;

use crate::beam::COMBINED_POL;
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::instrument::channels::{ChannelInfo, ChannelMap};
use crate::instrument::stream::StreamSet;
use crate::plan::lattice::index_by_pitch;
use crate::progress::{Progress, Timings};
use crate::rundir::{read_run_log, utc_string, RunFiles};
use bands::SpectralBand;
use block::median_rate;
use channel_check::{check_channel_map, MisassignedChannel};
use lockin::LockIn;
use passes::{clock_candidates, clock_pass, main_pass, wide_clock_pass, Pass, Segments};
use products::{LockinColumns, MapRow, Maps, Provenance, ReductionPaths};
use qa::{flag_noisy, ChannelQa, Flag, QaAccumulator};

/// Inputs of a reduction.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceInputs {
    pub timestreams: Vec<PathBuf>,
    pub runfile: Option<PathBuf>,
    /// UNIX time of the first frame of archive files that hold no times of their own.
    pub archive_t0: Option<f64>,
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
    /// The wide clock search, when one ran: its grid, best and competing offsets, significance.
    pub clock_search: Option<clock_search::WideSearch>,
    pub channels_used: usize,
    /// Channels whose beam lies away from their feed's (left out of the co-add).
    pub misassigned: Vec<MisassignedChannel>,
    pub channels_flagged: BTreeMap<String, usize>,
    pub dwells: usize,
    pub dwells_flagged: usize,
    /// The tie-point drift test and what was applied (none without tie points).
    pub drift: Option<drift::DriftReport>,
    pub maps: usize,
    /// The spectral bands mapped beside the co-add (empty: the co-add only).
    pub bands: Vec<SpectralBand>,
    /// Blocks the timestreams were streamed in.
    pub blocks: usize,
    /// Gaps the timestream files record (masked: their frames are absent).
    pub timestream_gaps: Vec<String>,
    /// Wall time of each stage (read, clock, lock-in, QA, calibration, co-add, write).
    pub timings: Timings,
}

/// A finished reduction, handed to the fits, the report and the recording in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Reduction {
    pub outcome: ReduceOutcome,
    pub maps: Maps,
    pub provenance: Provenance,
}

/// The inputs opened and the channels chosen.
struct Selection {
    windows: Vec<DwellWindow>,
    set: StreamSet,
    /// The selected channels of the map, in file order.
    channels: Vec<ChannelInfo>,
    /// Each selected channel's column in the stream set.
    columns: Vec<usize>,
}

/// Opens the run, the channel map and the timestreams, and picks the channels the
/// settings ask for; refuses inputs that cannot make a map.
fn select(inputs: &ReduceInputs, config: &ReduceConfig) -> Result<Selection> {
    let run_files = RunFiles::new(&inputs.run);
    let windows = run_windows(&read_run_log(&inputs.run)?, &inputs.run, config)?;
    let map = ChannelMap::read(&inputs.channels)?;
    let set = StreamSet::open_with_start(&inputs.timestreams, inputs.runfile.as_deref(), inputs.archive_t0)?;
    let source = inputs.timestreams.first().cloned().unwrap_or_default();
    let (channels, columns) = choose_channels(&map, &set, inputs, config)?;
    if set.frames() < 2 {
        return Err(Error::input(Location::file(&source), "fewer than two samples: nothing to reduce"));
    }
    let (t_first, t_last) = (set.times[0], set.times[set.frames() - 1]);
    // Within reach of the clock offset: a given one shifts the windows, a search widens them.
    let (shift, reach) = match config.clock_offset {
        ClockOffset::Fixed(s) => (s, 5.0),
        ClockOffset::Auto { range } => (0.0, range.max(5.0)),
    };
    let overlap =
        windows.iter().filter(|w| w.end + shift > t_first - reach && w.start + shift < t_last + reach).count();
    // Most dwells outside the recording means another run's log (a wrong folder, an
    // earlier session): a reduction of the few that overlap would report a confident
    // clock offset and maps of mostly empty pixels.
    if overlap * 2 < windows.len() {
        let (run_first, run_last) =
            windows.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), w| (a.min(w.start), b.max(w.end)));
        return Err(Error::input(
            Location::file(&run_files.dwells()),
            format!(
                "only {overlap} of the run's {} dwells ({} to {}) fall within the timestreams ({} to {}): \
                 wrong run, wrong files, or a clock offset beyond reach (at least half must overlap)",
                windows.len(),
                utc_string(run_first),
                utc_string(run_last),
                utc_string(t_first),
                utc_string(t_last)
            ),
        ));
    }
    Ok(Selection { windows, set, channels, columns })
}

/// The run log's dwells as windows, grid indices given by the lattice where the log has
/// none; refuses ungridded points without a pixel size.
fn run_windows(log: &crate::rundir::RunLog, run: &std::path::Path, config: &ReduceConfig) -> Result<Vec<DwellWindow>> {
    let mut windows = dwell_windows(log);
    if config.pixel.is_none() {
        // A run whose log carries no grid indices (a hand-written or imported profile) maps
        // as it is when its grid points lie on a regular lattice: the pitch gives them.
        index_by_pitch(windows.iter_mut().filter(|w| w.role != "tie").map(|w| (w.position, &mut w.row, &mut w.col)));
    }
    let ungridded = windows.iter().any(|w| w.role != "tie" && (w.row < 0 || w.col < 0));
    if config.pixel.is_none() && ungridded {
        return Err(Error::input(
            Location::file(&RunFiles::new(run).dwells()).at_column("row"),
            "the plan has points without a grid row/col: give a pixel size (DX, DY) to bin them to a regular grid",
        ));
    }
    Ok(windows)
}

/// The channels the settings select, in file order (so each file's block is decoded
/// straight into its rows), with each one's column in the stream set.
fn choose_channels(
    map: &ChannelMap,
    set: &StreamSet,
    inputs: &ReduceInputs,
    config: &ReduceConfig,
) -> Result<(Vec<ChannelInfo>, Vec<usize>)> {
    let source = inputs.timestreams.first().cloned().unwrap_or_default();
    let (specs, pols) = (config.specs.as_deref(), config.pols.as_deref());
    if let Some((key, problem)) = map.selection_problem(specs, pols) {
        return Err(Error::input(Location::file(&inputs.channels).at_column(key), problem));
    }
    let subset = map.selected(specs, pols);
    subset.check_against(&set.channels, &inputs.channels, &source)?;
    let index: BTreeMap<&str, usize> = set.channels.iter().enumerate().map(|(i, c)| (c.as_str(), i)).collect();
    let mut channels = subset.channels;
    channels.sort_by_key(|c| index[c.channel.as_str()]);
    let columns: Vec<usize> = channels.iter().map(|c| index[c.channel.as_str()]).collect();
    Ok((channels, columns))
}

/// Blocks long enough for the memory budget, overlapping by a whole (widened) window and
/// by the flux-jump context.
fn plan_blocks(set: &StreamSet, windows: &[DwellWindow], columns: &[usize], config: &ReduceConfig) -> Segments {
    let rate = median_rate(&set.times);
    // The wide clock search streams sub-block sums only; the blocks need to hold a window
    // and the fine search's reach about it.
    let range = config.clock_offset.fine_range();
    let longest = windows.iter().map(|w| w.end - w.start).fold(0.0, f64::max);
    let overlap_frames = (((longest + 2.0 * range + 1.0) * rate).ceil() as usize).max(qa::JUMP_WINDOW + 2);
    Segments::plan(set.frames(), columns.len(), overlap_frames, config.memory_mb)
}

/// The channels' final QA: the streamed statistics, the array-wide noise outliers, and
/// channels the map marks as not mapped. Refuses a reduction with no good channel left.
fn finish_qa(accumulators: &[QaAccumulator], channels: &[ChannelInfo]) -> Result<(Vec<ChannelQa>, Vec<usize>)> {
    let mut quality: Vec<ChannelQa> = accumulators.iter().map(QaAccumulator::finish).collect();
    flag_noisy(&mut quality);
    for (q, c) in quality.iter_mut().zip(channels) {
        if q.flag.is_none() && !c.good {
            q.flag = Some(Flag::NotMapped);
        }
    }
    let good: Vec<usize> = (0..channels.len()).filter(|&k| quality[k].flag.is_none()).collect();
    if good.is_empty() {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for q in &quality {
            *counts.entry(q.flag.map_or_else(|| "none".into(), |f| f.to_string())).or_default() += 1;
        }
        return Err(Error::Rejected(format!("every selected channel was flagged by QA: {counts:?}")));
    }
    Ok((quality, good))
}

/// Phases, in-phase values and the drift correction of every good channel.
struct Calibrated {
    phases: Vec<Option<calibrate::PhaseCal>>,
    values: Vec<coadd::ChannelValues>,
    drift: Option<drift::DriftReport>,
}

/// A dwell whose window lost too much to masking.
fn masked_too_much(l: &LockIn, config: &ReduceConfig) -> bool {
    l.n_masked as f64 > config.max_masked_fraction * (l.n_used + l.n_masked) as f64
}

fn calibrate_channels(
    lockins: &[Vec<Option<LockIn>>],
    quality: &[ChannelQa],
    good: &[usize],
    channels: &[ChannelInfo],
    windows: &[DwellWindow],
    config: &ReduceConfig,
) -> Calibrated {
    // Phase per channel (group median for channels too faint to pin their own).
    let omega = windows.first().map_or(2.0 * std::f64::consts::PI * 5.0, |w| w.omega);
    let mut phases: Vec<Option<calibrate::PhaseCal>> =
        lockins.iter().map(|l| calibrate::channel_phase(l, config.phase_snr_min, omega)).collect();
    let mut group_phase: BTreeMap<(u32, u32), Vec<f64>> = BTreeMap::new();
    for &k in good {
        if let Some(p) = phases[k] {
            group_phase.entry((channels[k].feed, channels[k].pol)).or_default().push(p.phase);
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
    for &k in good {
        if phases[k].is_none() {
            let phase =
                group_phase.get(&(channels[k].feed, channels[k].pol)).and_then(|l| median(l)).unwrap_or(array_phase);
            phases[k] = Some(calibrate::PhaseCal { phase, tau: None, dwells_used: 0 });
        }
    }

    // In-phase values per channel and dwell.
    let mut values: Vec<coadd::ChannelValues> = (0..channels.len())
        .map(|k| {
            lockins[k]
                .iter()
                .map(|l| match (l, phases[k], quality[k].flag) {
                    (Some(l), Some(p), None) if !masked_too_much(l, config) && l.sigma > 0.0 => {
                        Some(calibrate::in_phase(l, p.phase))
                    }
                    _ => None,
                })
                .collect()
        })
        .collect();

    // Drift from tie points: tested, and applied (with its covariance) only where the tie
    // gains are inconsistent with a constant.
    let drift = drift::correct_from_ties(&mut values, good, windows, config.drift);
    Calibrated { phases, values, drift }
}

/// Co-adds and grids each (feed, pol) over the grid dwells — all its spectral channels,
/// then each band's on their own; returns the maps and how many co-adds there are.
fn coadd_maps(
    values: &[coadd::ChannelValues],
    good: &[usize],
    channels: &[ChannelInfo],
    windows: &[DwellWindow],
    bands: &[SpectralBand],
    config: &ReduceConfig,
) -> (Maps, usize) {
    let grid_dwells: Vec<usize> = (0..windows.len()).filter(|&k| windows[k].role != "tie").collect();
    let places: Vec<(i32, i32, Point)> =
        grid_dwells.iter().map(|&d| (windows[d].row, windows[d].col, windows[d].position)).collect();
    let mut groups: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for &k in good {
        let pol = if config.combine_pols { COMBINED_POL } else { channels[k].pol };
        groups.entry((channels[k].feed, pol)).or_default().push(k);
    }
    let mut maps = Maps { bands: bands.iter().map(|b| b.band).collect(), ..Maps::default() };
    for (&(feed, pol), members) in &groups {
        let subsets = std::iter::once((None, members.clone())).chain(bands.iter().map(|b| {
            let inside: Vec<usize> = members.iter().copied().filter(|&k| b.specs.contains(&channels[k].spec)).collect();
            (Some(b.band.index), inside)
        }));
        for (band, subset) in subsets.filter(|(_, subset)| !subset.is_empty()) {
            let per_channel: Vec<coadd::ChannelValues> =
                subset.iter().map(|&k| grid_dwells.iter().map(|&d| values[k][d]).collect()).collect();
            let (combined, gains) = coadd::coadd(&per_channel, grid_dwells.len());
            for pixel in coadd::grid(&places, &combined, config.pixel) {
                maps.rows.push(MapRow { feed, pol, band, pixel });
            }
            // What each channel contributes, so a prediction can be co-added alike.
            let weights = coadd::channel_weights(&per_channel, &gains, grid_dwells.len());
            maps.weights.insert(
                (feed, pol, band),
                subset
                    .iter()
                    .zip(weights)
                    .map(|(&k, weight)| {
                        let spec = channels[k].spec;
                        let freq_ghz = crate::instrument::channels::nominal_frequency_hz(spec) / 1e9;
                        crate::beam::spectral::ChannelWeight { spec, freq_ghz, weight }
                    })
                    .collect(),
            );
        }
    }
    (maps, groups.len())
}

/// Every lock-in as the columns of `lockin.parquet`, channel by channel.
fn lockin_columns<'a>(
    windows: &[DwellWindow],
    channels: &'a [ChannelInfo],
    lockins: &[Vec<Option<LockIn>>],
) -> LockinColumns<'a> {
    // Every (channel, dwell) with a result, in the table's row order; each column is then
    // gathered on its own (1.2 M rows on a 1920-channel mirror: pushed one row at a time
    // into fourteen growing vectors on one core, building them took a third of a second).
    let rows: Vec<(&ChannelInfo, &DwellWindow, &LockIn)> = channels
        .par_iter()
        .zip(lockins)
        .flat_map_iter(|(c, results)| {
            windows.iter().zip(results).filter_map(move |(w, l)| l.as_ref().map(|l| (c, w, l)))
        })
        .collect();
    fn column<'r, T: Send>(
        rows: &[(&'r ChannelInfo, &DwellWindow, &LockIn)],
        get: impl Fn(&'r ChannelInfo, &DwellWindow, &LockIn) -> T + Sync,
    ) -> Vec<T> {
        rows.par_iter().map(|&(c, w, l)| get(c, w, l)).collect()
    }
    LockinColumns {
        point_id: column(&rows, |_, w, _| w.point_id),
        channel: column(&rows, |c, _, _| c.channel.as_str()),
        feed: column(&rows, |c, _, _| c.feed),
        pol: column(&rows, |c, _, _| c.pol),
        spec: column(&rows, |c, _, _| c.spec),
        x_m: column(&rows, |_, w, _| w.position.x),
        y_m: column(&rows, |_, w, _| w.position.y),
        i: column(&rows, |_, _, l| l.i),
        q: column(&rows, |_, _, l| l.q),
        amp: column(&rows, |_, _, l| l.amplitude()),
        phase: column(&rows, |_, _, l| l.phase()),
        sigma: column(&rows, |_, _, l| l.sigma),
        n_used: column(&rows, |_, _, l| l.n_used as u32),
        n_masked: column(&rows, |_, _, l| l.n_masked as u32),
    }
}

/// The clock offset: given, or found by the wide search (when its reach is beyond the
/// fine one's) and then the fine pass; with the first block's samples the fine pass read.
struct ClockFound {
    estimate: clock::OffsetEstimate,
    wide: Option<clock_search::WideSearch>,
    first_samples: Option<Vec<f32>>,
}

fn estimate_offset(
    pass: &Pass<'_>,
    windows: &[DwellWindow],
    channels: &[ChannelInfo],
    progress: &dyn Progress,
) -> Result<ClockFound> {
    let (config, columns) = (pass.config, pass.columns);
    let mut first_samples = None;
    let mut wide = None;
    let estimate = match config.clock_offset {
        ClockOffset::Fixed(s) => clock::OffsetEstimate { offset: s, interval: None },
        ClockOffset::Auto { range } => {
            let chosen: Vec<&ChannelInfo> = channels.iter().collect();
            let candidates = clock_candidates(&chosen, columns);
            (|| -> Result<_> {
                // Wide and coarse first, where the search reaches beyond the fine one.
                let centre = if range > ClockOffset::FINE_RANGE {
                    let found = wide_clock_pass(pass, windows, &candidates, range, progress)?;
                    let centre = clock_search::judge(found.as_ref(), range)?;
                    wide = found;
                    centre
                } else {
                    0.0
                };
                let placed: Vec<DwellWindow> = windows
                    .iter()
                    .map(|w| DwellWindow {
                        start: w.start + centre,
                        end: w.end + centre,
                        t_on: w.t_on + centre,
                        ..w.clone()
                    })
                    .collect();
                let mut first = Vec::new();
                pass.read_samples(0, &mut first)?;
                let fine = config.clock_offset.fine_range();
                let estimate = clock_pass(pass, &placed, &candidates, &first, fine, progress)?;
                first_samples = Some(first);
                Ok(clock::OffsetEstimate {
                    offset: estimate.offset + centre,
                    interval: estimate.interval.map(|(low, high)| (low + centre, high + centre)),
                })
            })()?
        }
    };
    Ok(ClockFound { estimate, wide, first_samples })
}

/// Runs the whole reduction, writes its outputs, and returns the maps for the next stages.
pub fn reduce(inputs: &ReduceInputs, config: &ReduceConfig, progress: &dyn Progress) -> Result<Reduction> {
    reduce_with(inputs, config, progress, &|| Ok(())).map(|(reduction, _)| reduction)
}

/// [`reduce`], calling `before_writing` once everything is computed and just before the
/// first output is written — where a caller withdraws the directory's old completion
/// record, so input that is refused leaves an earlier reduction as it was. The opened
/// timestreams come back too, so a later stage that reads samples again (the recording)
/// does not open, scan and hash the files a second time.
pub fn reduce_with(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    progress: &dyn Progress,
    before_writing: &dyn Fn() -> Result<()>,
) -> Result<(Reduction, StreamSet)> {
    config.validate()?;
    // Wall time per stage; QA is streamed with the lock-in, so its time is in that stage.
    let mut timings = Timings::default();
    let selection = timings.time("read", || select(inputs, config))?;
    let Selection { windows, set, channels, columns } = &selection;
    let segments = plan_blocks(set, windows, columns, config);
    // Bands are settled before the passes, so an impossible binning costs nothing.
    let present: Vec<u32> = channels.iter().map(|c| c.spec).collect();
    let bands = config.spec_bands.as_ref().map(|b| b.resolve(&present)).transpose()?.unwrap_or_default();

    // Clock offset: a light first pass over a few channels. The first block is read once
    // for both passes (its time counts in the clock stage): a run that fits one block is
    // then read once in all.
    let pass = Pass { set, segments: &segments, columns, config, chop_windows: true };
    // Only a search is timed (a given offset costs nothing).
    let found = match config.clock_offset {
        ClockOffset::Auto { .. } => timings.time("clock", || estimate_offset(&pass, windows, channels, progress))?,
        ClockOffset::Fixed(_) => estimate_offset(&pass, windows, channels, progress)?,
    };
    let ClockFound { estimate, wide, first_samples } = found;
    let offset = estimate.offset;

    let streamed = timings.time("lock-in", || main_pass(&pass, windows, offset, first_samples, progress))?;
    let (mut quality, mut good) = timings.time("QA", || finish_qa(&streamed.accumulators, channels))?;
    let lockins = &streamed.lockins;
    let dwells_flagged = (0..windows.len())
        .filter(|&k| {
            good.iter().filter(|&&c| lockins[c][k].as_ref().is_some_and(|l| masked_too_much(l, config))).count() * 2
                > good.len()
        })
        .count();
    let calibrated =
        timings.time("calibration", || calibrate_channels(lockins, &quality, &good, channels, windows, config));
    // Channels that see their beam away from their feed's leave the co-add, named.
    let misassigned = timings.time("channel map", || check_channel_map(&calibrated.values, &good, channels, windows));
    for m in &misassigned {
        quality[m.index].flag = Some(Flag::BeamElsewhere);
    }
    good.retain(|&k| quality[k].flag.is_none());
    if good.is_empty() {
        return Err(Error::Rejected(
            "every channel sees its beam away from its feed's: is the channel map right?".into(),
        ));
    }
    let (maps, map_count) =
        timings.time("co-add", || coadd_maps(&calibrated.values, &good, channels, windows, &bands, config));

    let paths = ReductionPaths::new(&inputs.out);
    before_writing()?;
    let names: Vec<&str> = channels.iter().map(|c| c.channel.as_str()).collect();
    timings.time("write", || -> Result<()> {
        std::fs::create_dir_all(&inputs.out).map_err(|e| Error::writing(&inputs.out, e))?;
        // The lock-in table (a row per channel and dwell) is most of the bytes: it is
        // written beside the smaller products rather than before them.
        let (lockin, rest) = rayon::join(
            || products::write_lockin(&paths.lockin(), lockin_columns(windows, channels, lockins)),
            || -> Result<()> {
                maps.write(&paths.maps())?;
                products::write_qa(&paths.qa(), &names, &quality)?;
                products::write_phases(&paths.phases(), &names, &calibrated.phases)
            },
        );
        lockin.and(rest)
    })?;
    let mut flagged: BTreeMap<String, usize> = BTreeMap::new();
    for q in &quality {
        if let Some(flag) = q.flag {
            *flagged.entry(flag.to_string()).or_default() += 1;
        }
    }
    let outcome = ReduceOutcome {
        clock_offset: offset,
        clock_offset_interval: estimate.interval,
        clock_search: wide,
        channels_used: good.len(),
        misassigned,
        channels_flagged: flagged,
        dwells: windows.len(),
        dwells_flagged,
        drift: calibrated.drift.clone(),
        maps: map_count,
        bands,
        blocks: segments.count(),
        timestream_gaps: set.gaps(),
        timings,
    };
    let provenance = provenance_record::provenance(inputs, &set.hashes()?, config, &outcome)?;
    provenance.write(&paths.provenance())?;
    Ok((Reduction { outcome, maps, provenance }, selection.set))
}
