//! `reduce --follow`: a reduction that follows a run while the robot scans. The run
//! directory grows a dwell at a time and the timestreams a frame (or an archive file) at a
//! time; each dwell is demodulated once, as soon as the frames cover its window, and the
//! maps of the dwells so far are refitted every few dwells for a headline with σ. When the
//! plan is complete (or the run records that it ended, or Ctrl-C) the batch reduction runs
//! over the files as they then are, so the products are exactly `reduce`'s.
//!
//! Live lock-ins are of one dwell's frames (the batch demodulates the same window from a
//! longer block, with each channel's QA over the whole run): the live numbers are a preview;
//! the products are the batch's.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use serde::Serialize;

use crate::beam::results::{fit_all, summarise, MirrorSummary};
use crate::beam::BeamEntry;
use crate::clock::Clock;
use crate::error::{Error, Location, Result};
use crate::instrument::channels::{ChannelInfo, ChannelMap};
use crate::instrument::stream::StreamSet;
use crate::progress::Progress;
use crate::publish::live_view::LiveView;
use crate::publish::rerun_log::RerunTarget;
use crate::reduce::lockin::LockIn;
use crate::reduce::products::ReductionPaths;
use crate::reduce::{live, ClockOffset, DwellWindow, ReduceConfig, ReduceInputs};
use crate::rundir::{read_run_log, RunFiles, RunMeta};

use super::{Extras, PipelineOutcome, DETECTION_SNR};

/// How a live reduction polls and when it gives up waiting.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowSettings {
    /// Seconds between looks at the files.
    pub poll_s: f64,
    /// Seconds without a new frame or dwell after which the wait is said on stdout.
    pub stall_s: f64,
    /// Seconds without new data after which the reduction stops waiting and writes what it
    /// has, marked partial (None: wait until the run ends or Ctrl-C).
    pub give_up_s: Option<f64>,
    /// Dwells between refits of the maps for the headline.
    pub headline_every: usize,
    /// Where the live view streams (None: no live view).
    pub view: Option<RerunTarget>,
}

impl Default for FollowSettings {
    fn default() -> Self {
        FollowSettings { poll_s: 0.25, stall_s: 30.0, give_up_s: None, headline_every: 10, view: None }
    }
}

/// Why the live reduction stopped following.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Every point of the plan has a dwell and the timestreams cover the last.
    PlanComplete,
    /// The run directory records that the run ended (finished, stopped or failed).
    RunEnded,
    /// Ctrl-C.
    Interrupted,
    /// No new data for the give-up time.
    GaveUp,
}

/// The live reduction's record, beside the products (this module owns it).
pub const FOLLOW_RECORD: &str = "follow.json";

/// `follow.json`: how the live reduction went (beside the batch products it ended with).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FollowRecord {
    pub ended_by: Ending,
    /// Whether the products cover the whole plan (false: marked partial).
    pub complete: bool,
    pub dwells_planned: usize,
    pub dwells_logged: usize,
    /// Dwells demodulated live (each once).
    pub dwells_followed: usize,
    /// The live clock offset and, when it was estimated, how many dwells it came from.
    pub clock_offset_s: Option<f64>,
    pub clock_offset_from_dwells: Option<usize>,
    /// Seconds from a dwell's last sample (on the data's clock, placed by the offset) to
    /// its live line: median and 95th percentile.
    pub latency_median_s: Option<f64>,
    pub latency_p95_s: Option<f64>,
    /// The last line of the run's events.log when it records an end.
    pub run_end: Option<String>,
}

/// What a live reduction ends with.
pub struct Followed {
    pub record: FollowRecord,
    pub outcome: PipelineOutcome,
}

/// Refuses inputs that cannot grow: a Parquet file is written once, at the end.
pub fn refuse_static_inputs(timestreams: &[PathBuf]) -> Result<()> {
    match timestreams.iter().find(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("parquet"))) {
        Some(parquet) => Err(Error::input(
            Location::file(parquet),
            "a Parquet file is not a live format (it is written whole, after the run): reduce it without following",
        )),
        None => Ok(()),
    }
}

/// The last line of `events.log` when it records that the run ended.
fn run_end(run: &Path) -> Option<String> {
    let text = std::fs::read_to_string(RunFiles::new(run).events()).ok()?;
    let last = text.lines().rev().find(|l| !l.trim().is_empty())?;
    crate::rundir::run_end::ALL.iter().any(|e| last.contains(e)).then(|| last.trim().to_string())
}

/// The live state: each dwell demodulated once, in the order the run logged them.
struct Live {
    channels: Vec<ChannelInfo>,
    columns: Vec<usize>,
    windows: Vec<DwellWindow>,
    /// `lockins[channel][dwell]`, dwells in `windows` order.
    lockins: Vec<Vec<Option<LockIn>>>,
    /// The clock offset the windows are placed at (None: not yet estimated).
    offset: Option<f64>,
    /// Dwells the latest estimate came from (None: the offset was given).
    offset_from: Option<usize>,
    /// Covered dwells at which the offset is next estimated (None: it was given).
    next_estimate_at: Option<usize>,
    /// Dwells said on stdout (a refined offset demodulates the done ones again, silently).
    reported: usize,
    latencies: Vec<f64>,
    /// The live view, when one was asked for, and the latest headline for its progress.
    view: Option<LiveView>,
    headline: String,
}

impl Live {
    fn dwell_done(&self) -> usize {
        self.lockins.first().map_or(0, Vec::len)
    }
}

/// One look at the files: the run log and a snapshot of the timestreams, or why not yet (a
/// row or file caught mid-write is read again at the next look).
fn look(inputs: &ReduceInputs, config: &ReduceConfig) -> std::result::Result<(Vec<DwellWindow>, StreamSet), String> {
    let log = read_run_log(&inputs.run).map_err(|e| e.to_string())?;
    let windows = live::windows(&log, &inputs.run, config).map_err(|e| e.to_string())?;
    let set = StreamSet::open_snapshot(&inputs.timestreams, inputs.runfile.as_deref(), inputs.archive_t0)
        .map_err(|e| e.to_string())?;
    Ok((windows, set))
}

fn median_and_p95(values: &[f64]) -> (Option<f64>, Option<f64>) {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted.get(((sorted.len() as f64 - 1.0) * q).round() as usize).copied();
    (at(0.5), at(0.95))
}

/// The headline of the maps so far: offset and FWHM ratio with the σ of their means.
fn headline(summary: Option<&MirrorSummary>, fitted: usize) -> String {
    match summary {
        Some(s) => {
            let n = (s.beams as f64).sqrt().max(1.0);
            format!(
                "headline: {} beams, offset ({:+.2} ± {:.2}, {:+.2} ± {:.2}) mm, FWHM ratio {:.3} ± {:.3}",
                s.beams,
                s.mean_offset.x * 1e3,
                s.offset_spread.x * 1e3 / n,
                s.mean_offset.y * 1e3,
                s.offset_spread.y * 1e3 / n,
                s.mean_fwhm_ratio,
                s.fwhm_ratio_spread / n
            )
        }
        None => format!("headline: {fitted} maps fitted, none compared with a prediction yet"),
    }
}

/// Follows the run and the timestreams of `inputs` until the run is over, saying one line
/// per dwell through `say`, then writes the batch reduction's products and `follow.json`.
#[allow(clippy::too_many_arguments)] // the batch reduction's inputs plus how to follow
pub fn follow(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    predicted: Option<&Path>,
    extras: &Extras<'_>,
    settings: &FollowSettings,
    clock: &dyn Clock,
    stop: &AtomicBool,
    say: &dyn Fn(&str),
    progress: &dyn Progress,
) -> Result<Followed> {
    config.validate()?;
    refuse_static_inputs(&inputs.timestreams)?;
    let map = ChannelMap::read(&inputs.channels)?;
    let meta = wait_for_meta(&inputs.run, clock, stop, settings)?;
    let beams = live_prediction(&inputs.out, predicted, extras)?;
    let mut live: Option<Live> = None;
    let (mut last_change, mut seen, mut stall_said, mut last_problem) = (clock.now(), (0usize, 0usize), false, None);
    let ending = loop {
        if stop.load(Ordering::Relaxed) {
            break Ending::Interrupted;
        }
        let looked = look(inputs, config);
        let end = run_end(&inputs.run);
        match looked {
            Err(problem) => {
                // A first look before anything is written, or a file caught mid-write.
                if last_problem.as_ref() != Some(&problem) && clock.now() - last_change > settings.poll_s * 8.0 {
                    say(&format!("live: waiting: {problem}"));
                    last_problem = Some(problem);
                }
            }
            Ok((windows, set)) => {
                last_problem = None;
                let state = match live.as_mut() {
                    Some(state) => state,
                    None => {
                        let (channels, columns) = live::channels(&map, &set, inputs, config)?;
                        let lockins = vec![Vec::new(); channels.len()];
                        let (offset, next_estimate_at) = match config.clock_offset {
                            ClockOffset::Fixed(s) => (Some(s), None),
                            ClockOffset::Auto { .. } => (None, Some(FIRST_ESTIMATE_DWELLS)),
                        };
                        live.insert(Live {
                            channels,
                            columns,
                            windows: Vec::new(),
                            lockins,
                            offset,
                            offset_from: None,
                            next_estimate_at,
                            reported: 0,
                            latencies: vec![],
                            view: settings.view.as_ref().map(|t| LiveView::open(t, &inputs.run)).transpose()?,
                            headline: String::new(),
                        })
                    }
                };
                if (windows.len(), set.frames()) != seen {
                    seen = (windows.len(), set.frames());
                    last_change = clock.now();
                    stall_said = false;
                }
                advance(state, &windows, &set, config, &beams, settings, meta.plan_points, clock, say)?;
                let planned = meta.plan_points.max(windows.len());
                let logged_points: std::collections::BTreeSet<u32> = windows.iter().map(|w| w.point_id).collect();
                let all_done = state.reported == windows.len();
                if all_done && logged_points.len() >= meta.plan_points && !windows.is_empty() {
                    say(&format!(
                        "live: every point of the plan has a dwell ({} of {planned}): finishing",
                        windows.len()
                    ));
                    break Ending::PlanComplete;
                }
                // Every point logged and nothing new for the stall time: the run is over even
                // if the dwells left cannot be placed in the frames (they are said).
                if logged_points.len() >= meta.plan_points && clock.now() - last_change > settings.stall_s {
                    say(&format!(
                        "live: every point is logged and nothing new came for {:.0} s: finishing; {} of {planned} dwells demodulated live",
                        settings.stall_s,
                        state.reported
                    ));
                    break Ending::RunEnded;
                }
                if let Some(line) = &end {
                    if all_done || clock.now() - last_change > settings.stall_s.min(10.0) {
                        let missing = windows.len() - state.reported;
                        say(&format!(
                            "live: the run ended ({line}); {} of {planned} dwells, {missing} without timestreams",
                            windows.len()
                        ));
                        break Ending::RunEnded;
                    }
                }
            }
        }
        let quiet = clock.now() - last_change;
        if quiet > settings.stall_s && !stall_said {
            say(&format!(
                "live: no new frame or dwell for {quiet:.0} s ({} dwells logged, {} frames): still waiting; Ctrl-C writes what there is",
                seen.0, seen.1
            ));
            stall_said = true;
        }
        if settings.give_up_s.is_some_and(|g| quiet > g) {
            say(&format!("live: no new data for {quiet:.0} s: writing what there is, marked partial"));
            break Ending::GaveUp;
        }
        clock.sleep(settings.poll_s);
    };
    finish(inputs, config, predicted, extras, &meta, live, ending, say, progress)
}

/// `run.toml`, once the run has written it.
fn wait_for_meta(run: &Path, clock: &dyn Clock, stop: &AtomicBool, settings: &FollowSettings) -> Result<RunMeta> {
    let started = clock.now();
    loop {
        match RunMeta::read(run) {
            Ok(meta) => return Ok(meta),
            Err(e) if stop.load(Ordering::Relaxed) || settings.give_up_s.is_some_and(|g| clock.now() - started > g) => {
                return Err(e)
            }
            Err(_) => clock.sleep(settings.poll_s),
        }
    }
}

/// The beams the headline compares with: the prediction given, else none.
fn live_prediction(out: &Path, predicted: Option<&Path>, extras: &Extras<'_>) -> Result<Vec<BeamEntry>> {
    let (mut beams, _, _) = super::prediction(&ReductionPaths::new(out), predicted)?;
    if beams.is_empty() {
        if let Some(model) = extras.model {
            beams = super::model_prediction(&crate::align::Model::read(model)?)?;
        }
    }
    Ok(beams)
}

/// Demodulates every dwell the frames now cover, in log order, saying a line for each.
#[allow(clippy::too_many_arguments)]
fn advance(
    state: &mut Live,
    windows: &[DwellWindow],
    set: &StreamSet,
    config: &ReduceConfig,
    beams: &[BeamEntry],
    settings: &FollowSettings,
    plan_points: usize,
    clock: &dyn Clock,
    say: &dyn Fn(&str),
) -> Result<()> {
    estimate_offset(state, windows, set, config, say);
    let Some(offset) = state.offset else { return Ok(()) };
    while let Some(window) = windows.get(state.dwell_done()) {
        if !live::covers(set, window, offset) {
            break;
        }
        let lockins = live::dwell_lockins(set, &state.columns, config, window, offset)?;
        for (channel, l) in state.lockins.iter_mut().zip(lockins) {
            channel.push(l);
        }
        state.windows.push(window.clone());
        let n = state.dwell_done();
        if n <= state.reported {
            continue; // demodulated again at a refined clock offset: said already
        }
        state.reported = n;
        let latency = clock.now() - (window.end + offset);
        state.latencies.push(latency);
        let place =
            if window.role == "tie" { "tie".to_string() } else { format!("row {} col {}", window.row, window.col) };
        let mut line = format!(
            "live: dwell {n}/{} point {} ({place}) at ({:+.1}, {:+.1}) mm, data latency {latency:.2} s",
            plan_points.max(windows.len()),
            window.point_id,
            window.position.x * 1e3,
            window.position.y * 1e3
        );
        let refit = n.is_multiple_of(settings.headline_every.max(1));
        if refit || state.view.is_some() {
            let maps = live::maps(&state.lockins, &state.channels, &state.windows, config);
            let fitted = refit.then(|| fit_all(&maps.samples(), beams, &maps.weights, DETECTION_SNR));
            if let Some(fitted) = &fitted {
                state.headline = headline(summarise(&fitted.results).as_ref(), fitted.results.len());
                line.push_str(&format!("; {}", state.headline));
            }
            if let Some(view) = state.view.as_mut() {
                let planned = plan_points.max(windows.len());
                let elapsed = window.end - state.windows[0].start;
                let left = (planned - n) as f64 * elapsed / n as f64;
                let progress = format!(
                    "**dwell {n} of {planned}**, about {:.1} min left at the run's pace so far\n\n{}",
                    left / 60.0,
                    state.headline
                );
                view.dwell(n, window.start, window.position, &progress)?;
                view.maps(n, window.start, &maps.images())?;
                if let Some(fitted) = &fitted {
                    view.fits(n, window.start, &fitted.results)?;
                }
            }
        }
        say(&line);
    }
    Ok(())
}

/// Dwells covered before the clock offset is first estimated.
const FIRST_ESTIMATE_DWELLS: usize = 8;

/// The clock offset from the dwells the frames cover so far, once there are enough to pin
/// it (the batch's own search, which refuses an ambiguous answer), and again each time the
/// covered dwells have doubled: a few faint dwells can mislead it, and windows placed at a
/// wrong offset might never be covered. When a new estimate moves the windows, the dwells
/// done so far are demodulated again (said once).
fn estimate_offset(
    state: &mut Live,
    windows: &[DwellWindow],
    set: &StreamSet,
    config: &ReduceConfig,
    say: &dyn Fn(&str),
) {
    let Some(due) = state.next_estimate_at else { return };
    let covered: Vec<DwellWindow> = windows.iter().filter(|w| live::covers(set, w, 0.0)).cloned().collect();
    if covered.len() < due {
        return;
    }
    match live::clock_offset(set, &state.channels, &state.columns, &covered, config) {
        Ok(estimate) => {
            let interval = estimate.interval.map_or(String::new(), |(a, b)| format!(" (68 %: {a:+.3} to {b:+.3} s)"));
            let rate = crate::reduce::block::median_rate(&set.times);
            // A shift within a sample or two moves no window; a larger one means the dwells
            // so far were demodulated at the wrong place.
            let redo =
                state.offset.is_some_and(|old| (estimate.offset - old).abs() > 2.0 / rate) && state.dwell_done() > 0;
            let again = if redo {
                format!("; the {} dwells so far are demodulated again", state.dwell_done())
            } else {
                String::new()
            };
            say(&format!(
                "live: clock offset {:+.3} s{interval} from {} dwells{again}",
                estimate.offset,
                covered.len()
            ));
            if redo {
                state.lockins.iter_mut().for_each(Vec::clear);
                state.windows.clear();
            }
            state.offset = Some(estimate.offset);
            state.offset_from = Some(covered.len());
            state.next_estimate_at = Some(2 * covered.len());
        }
        Err(e) => {
            say(&format!("live: clock offset not yet determined from {} dwells: {e}", covered.len()));
            state.next_estimate_at = Some(covered.len() + FIRST_ESTIMATE_DWELLS);
        }
    }
}

/// The batch reduction over the files as they now are, and `follow.json`.
#[allow(clippy::too_many_arguments)]
fn finish(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    predicted: Option<&Path>,
    extras: &Extras<'_>,
    meta: &RunMeta,
    live: Option<Live>,
    ending: Ending,
    say: &dyn Fn(&str),
    progress: &dyn Progress,
) -> Result<Followed> {
    let logged = read_run_log(&inputs.run).map(|l| l.dwells.len()).unwrap_or(0);
    let followed = live.as_ref().map_or(0, |l| l.reported);
    let (latency_median_s, latency_p95_s) = live.as_ref().map_or((None, None), |l| median_and_p95(&l.latencies));
    let complete = ending == Ending::PlanComplete
        || (ending == Ending::RunEnded && followed == logged && logged >= meta.plan_points);
    let record = FollowRecord {
        ended_by: ending,
        complete,
        dwells_planned: meta.plan_points,
        dwells_logged: logged,
        dwells_followed: followed,
        clock_offset_s: live.as_ref().and_then(|l| l.offset),
        clock_offset_from_dwells: live.as_ref().and_then(|l| l.offset_from),
        latency_median_s,
        latency_p95_s,
        run_end: run_end(&inputs.run),
    };
    if let Some(view) = live.and_then(|l| l.view) {
        say(&format!("live: {}", view.close()?));
    }
    say(&format!(
        "live: {followed} dwells followed; the batch reduction of the files as they now are writes the products"
    ));
    let outcome = super::reduce_report_publish_logging(inputs, config, predicted, extras, progress)?;
    let path = inputs.out.join(FOLLOW_RECORD);
    let text = serde_json::to_string_pretty(&record).map_err(|e| Error::Runtime(e.to_string()))?;
    crate::csvio::write_atomically(&path, |w| writeln!(w, "{text}"))?;
    Ok(Followed { record, outcome })
}
