//! One reduction end to end — reduce → fit → report → publish — with the results handed
//! along in memory: every map is fitted once, and the files are outputs, not the bus
//! between stages. `report` and `publish` on an existing reduction directory read the
//! same typed files instead.

pub mod align;
pub mod batch;
pub mod follow;

use std::path::{Path, PathBuf};

use crate::assess::{Assessment, ReportContext};
use crate::beam::predicted::read_predicted;
use crate::beam::results::{
    fit_all, fit_bands, read_coadd_fits, summarise, uncompared_note, write_fits, FeedResult, MirrorSummary,
};
use crate::beam::BeamEntry;
use crate::csvio::write_files_atomically;
use crate::error::{Error, Result};
use crate::instrument::channels::ChannelMap;
use crate::instrument::stream::StreamSet;
use crate::progress::{Progress, Timings};
use crate::publish::maps::{map_fits, map_png, plot_panel, MapOrigin};
use crate::publish::report::{write_report, ReportSections};
use crate::publish::rerun_log::{publish as publish_recording, PublishInputs, RerunTarget, Series};
use crate::publish::review::{plot_alignment, plot_band_sizes, residuals_png};
use crate::publish::summary::Summary;
use crate::reduce::output_set::{is_complete, require_complete, OutputSet, Stage};
use crate::reduce::products::{InputFile, MapImage, Maps, Provenance, ReductionPaths};
use crate::reduce::{reduce_with, ReduceConfig, ReduceInputs, Reduction};
use crate::rundir::sha256_file;

/// Peak SNR below which a map counts as no detection.
pub const DETECTION_SNR: f64 = 5.0;

/// The fits of a reduction's maps and what they say about the mirror.
#[derive(Debug, Clone, PartialEq)]
pub struct FitSet {
    /// The co-added maps' fits.
    pub results: Vec<FeedResult>,
    /// The spectral bands' fits (empty without bands), by feed, pol and band.
    pub bands: Vec<FeedResult>,
    pub summary: Option<MirrorSummary>,
    /// Whether a prediction was compared with.
    pub predicted: bool,
    /// What the reader must know about the comparison: the fits a prediction was given for
    /// but not compared with, and why (said once, in the report's and summary's warnings).
    pub notes: Vec<String>,
}

/// Fits every map once — co-adds against the predictions co-added with their channel
/// weights, then each band's against the prediction at its frequency — and writes
/// `fits.csv` (co-adds first). `images` are the co-adds gridded (the caller's, so that a
/// reduction grids its maps once), against whose edges each fit is checked.
pub fn fit_maps(
    maps: &Maps,
    images: &[MapImage],
    predicted: &[BeamEntry],
    snr_min: f64,
    fits_csv: &Path,
) -> Result<FitSet> {
    let coadds = fit_all(&maps.samples(), predicted, &maps.weights, snr_min);
    let bands = fit_bands(&maps.band_samples(), &maps.bands, predicted, &maps.weights, snr_min);
    let mut notes: Vec<String> = uncompared_note(&[coadds.uncompared, bands.uncompared].concat()).into_iter().collect();
    notes.extend(crate::assess::edge_warnings(&coadds.results, images));
    let (results, bands) = (coadds.results, bands.results);
    write_fits(fits_csv, &[results.as_slice(), bands.as_slice()].concat())?;
    let summary = summarise(&results);
    Ok(FitSet { results, bands, summary, predicted: !predicted.is_empty(), notes })
}

/// What the report stage wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutcome {
    /// What the fits say — warnings, band series, alignment solution, diagnosis — computed
    /// once; the report, the summary and the terminal render it.
    pub assessment: Assessment,
    pub maps: usize,
    pub map_dir: PathBuf,
    pub report_md: PathBuf,
    pub report_html: PathBuf,
    /// Every file the report stage wrote (fits, prediction kept, maps, panel, report).
    pub files: Vec<PathBuf>,
    /// `report.md`'s text, for the recording.
    pub markdown: String,
}

/// Everything one `reduce` did.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineOutcome {
    pub reduction: Reduction,
    pub fits: FitSet,
    pub report: ReportOutcome,
    /// Where the recording went.
    pub recording: String,
    /// Wall time of every stage: the reduction's, then fit, report and publish.
    pub timings: Timings,
}

/// The prediction to compare with: the one given, else the one kept with the reduction.
/// Returns the beams, when a new one was given its path (to keep once it is used), and the
/// file read with its SHA-256 (an input of the reduction like any other).
fn prediction(
    paths: &ReductionPaths,
    given: Option<&Path>,
) -> Result<(Vec<BeamEntry>, Option<PathBuf>, Option<InputFile>)> {
    let kept = paths.predicted();
    let given = given.filter(|p| *p != kept);
    let source = given.map(Path::to_path_buf).or_else(|| kept.exists().then(|| kept.clone()));
    let beams = source.as_deref().map(read_predicted).transpose()?.unwrap_or_default();
    let hashed = source.map(|p| Ok::<_, Error>(InputFile::located(&p, sha256_file(&p)?))).transpose()?;
    Ok((beams, given.map(Path::to_path_buf), hashed))
}

/// The alignment model's nominal beams as a prediction (each beam propagated once).
fn model_prediction(model: &crate::align::Model) -> Result<Vec<BeamEntry>> {
    let beams = model.optics_at(&crate::align::model::Parameters::default())?;
    Ok(model
        .beams
        .iter()
        .zip(beams)
        .map(|(m, beam)| BeamEntry { feed: m.feed, pol: m.pol, beam, freq_ghz: None })
        .collect())
}

/// Adds the prediction to the reduction's hashed inputs and rewrites `provenance.json`
/// (written by the reduction, which does not read predictions): a changed prediction
/// changes the fits, so a reduction's record of what it was made from must name it.
fn record_prediction(paths: &ReductionPaths, reduction: &mut Reduction, hashed: Option<InputFile>) -> Result<()> {
    if let Some(input) = hashed {
        reduction.provenance.inputs.push(input);
        reduction.provenance.write(&paths.provenance())?;
    }
    Ok(())
}

/// Keeps a prediction with the reduction, so later `publish`/`report` runs see it too. It
/// is copied only once it has been read and fitted, so a bad file leaves nothing behind.
fn keep_prediction(paths: &ReductionPaths, given: Option<PathBuf>) -> Result<()> {
    if let Some(p) = given {
        let kept = paths.predicted();
        std::fs::copy(&p, &kept).map_err(|e| Error::writing(&kept, e))?;
    }
    Ok(())
}

/// What the report stage knows beside the fits: the run, the reduction's provenance, the
/// stages' timings so far and the alignment model (if one was given).
#[derive(Clone, Copy)]
struct Known<'a> {
    run: Option<&'a Path>,
    provenance: Option<&'a Provenance>,
    timings: &'a Timings,
    model: Option<&'a crate::align::Model>,
}

/// FITS and PNG maps (of the co-adds and of each band), the panel, `report.md` and
/// `report.html`.
fn write_report_files(
    paths: &ReductionPaths,
    (images, band_images): (&[MapImage], &[MapImage]),
    fits: &FitSet,
    known: &Known<'_>,
    progress: &dyn Progress,
) -> Result<ReportOutcome> {
    let Known { run, provenance, timings, model } = *known;
    let context = ReportContext::gather(run, provenance, &paths.dir);
    let mirror = if context.mirror.is_empty() { "mirror".to_string() } else { context.mirror.clone() };
    let map_dir = paths.map_dir();
    std::fs::create_dir_all(&map_dir).map_err(|e| Error::writing(&map_dir, e))?;
    let mut files: Vec<PathBuf> = [paths.fits(), paths.predicted()].into_iter().filter(|p| p.exists()).collect();
    let footprint = crate::hardware::emitter::lit_ring_radius(context.sources);
    let origin = MapOrigin {
        mirror: mirror.clone(),
        run_dir: Path::new(&context.run_dir)
            .file_name()
            .map_or_else(|| context.run_dir.clone(), |n| n.to_string_lossy().into_owned()),
        start: context.start,
        end: context.end,
    };
    // Each beam's files are independent: drawn in parallel (most of the report's time),
    // then written together, so that their flushes to the disk overlap.
    let per_beam = |image: &MapImage| -> Result<Vec<(PathBuf, Vec<u8>)>> {
        let of_image = |r: &&FeedResult| {
            r.feed == image.feed && r.pol == image.pol && r.band.map(|b| b.index) == image.band.map(|b| b.index)
        };
        let result = fits.results.iter().chain(&fits.bands).find(of_image);
        let (map_fits_path, map_png_path) = paths.image_files(image);
        let png = map_png(&map_png_path, image, result, &mirror, footprint)?;
        let mut drawn = vec![(map_fits_path, map_fits(image, &origin, result)), (map_png_path, png)];
        // Residuals are drawn for the co-adds only (the bands' maps are their noisier parts).
        if image.band.is_some() {
            return Ok(drawn);
        }
        let residual = paths.residual_png(image.feed, image.pol);
        match result.map(|r| residuals_png(&residual, image, r, &mirror)).transpose()?.flatten() {
            Some(png) => drawn.push((residual, png)),
            None => {
                let _ = std::fs::remove_file(&residual);
            }
        }
        Ok(drawn)
    };
    use rayon::prelude::*;
    let stage = progress.stage("report maps", (images.len() + band_images.len()) as u64);
    let drawn: Vec<(PathBuf, Vec<u8>)> = images
        .par_iter()
        .chain(band_images)
        .map(|image| {
            let files = per_beam(image);
            stage.advance(1);
            files
        })
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    drop(stage);
    write_files_atomically(&drawn)?;
    files.extend(drawn.into_iter().map(|(path, _)| path));
    plot_panel(&paths.panel(), images, &fits.results, &mirror, footprint)?;
    if plot_alignment(&paths.alignment(), &fits.results, &mirror)? {
        files.push(paths.alignment());
    } else {
        // No comparison this time: an earlier reduction's figure would mislead.
        let _ = std::fs::remove_file(paths.alignment());
    }
    // A model given: the solution from these fits, its files in DIR/alignment/.
    let alignment = match model {
        Some(model) => {
            let (solution, written) = align::align_reduction(&paths.dir, &fits.results, model, &mirror)?;
            files.extend([written.json, written.markdown, written.figure, written.cache]);
            Some(solution)
        }
        None => None,
    };
    let assessment =
        Assessment::of(&fits.results, &fits.bands, fits.summary.as_ref(), &context, &fits.notes, alignment);
    if plot_band_sizes(&paths.band_sizes(), &assessment.bands, &mirror)? {
        files.push(paths.band_sizes());
    } else {
        let _ = std::fs::remove_file(paths.band_sizes());
    }
    let sections = ReportSections { results: &fits.results, summary: fits.summary.as_ref(), assessment: &assessment };
    let markdown = write_report(&paths.dir, &context, sections)?;
    let mut summary = Summary::new(&context, sections, &fits.bands);
    summary.stage_seconds = timings.clone();
    summary.write(&paths.summary())?;
    files.extend([paths.panel(), paths.report_md(), paths.report_html(), paths.summary()]);
    Ok(ReportOutcome {
        assessment,
        maps: images.len(),
        map_dir,
        report_md: paths.report_md(),
        report_html: paths.report_html(),
        files,
        markdown,
    })
}

/// How many samples of a timestream the recording keeps at most (every k-th frame): a
/// 40-minute map at 100 Hz is kept at 25 Hz, five samples per period of a 5 Hz chop —
/// enough to see the chop, spikes and drifts; the encoding of the recording costs in
/// proportion (it is most of the publish stage).
const RECORDED_SAMPLES: usize = 50_000;

/// Most channels a recording carries as timestreams (each up to [`RECORDED_SAMPLES`]).
const MOST_RECORDED_CHANNELS: usize = 64;

/// Refuses more channels to record than a recording carries.
fn within_recorded_limit(chosen: &[String]) -> Result<()> {
    if chosen.len() > MOST_RECORDED_CHANNELS {
        return Err(Error::Rejected(format!(
            "{} channels to log: a recording carries at most {MOST_RECORDED_CHANNELS} timestreams",
            chosen.len()
        )));
    }
    Ok(())
}

/// Timestreams for the recording, decimated: the `chosen` channels (each once), or by
/// default one channel of each distinct feed with a converged fit.
fn recorded_timestreams(streams: &StreamSource<'_>, results: &[FeedResult]) -> Result<Vec<Series>> {
    let &StreamSource { files: timestreams, archive_t0, channel_map, chosen, opened } = streams;
    within_recorded_limit(chosen)?;
    let (false, Some(map_path)) = (timestreams.is_empty(), channel_map) else {
        if chosen.is_empty() {
            return Ok(Vec::new());
        }
        return Err(Error::Rejected("the reduction records no timestream files or channel map to choose from".into()));
    };
    let map = ChannelMap::read(map_path)?;
    let reopened;
    let set = match opened {
        Some(set) => set,
        None => {
            reopened = StreamSet::open_for_samples(timestreams, archive_t0)?;
            &reopened
        }
    };
    let columns: Vec<(u32, usize)> = if chosen.is_empty() {
        let mut feeds: Vec<u32> = Vec::new();
        for r in results.iter().filter(|r| r.fit.status == crate::beam::fit::FitStatus::Converged) {
            if !feeds.contains(&r.feed) && feeds.len() < MOST_RECORDED_CHANNELS {
                feeds.push(r.feed);
            }
        }
        feeds
            .into_iter()
            .filter_map(|feed| {
                let mut in_feed = map.channels.iter().filter(|c| c.feed == feed);
                in_feed.find_map(|c| set.channels.iter().position(|n| n == &c.channel)).map(|j| (feed, j))
            })
            .collect()
    } else {
        let mut once: Vec<&String> = Vec::new();
        for name in chosen {
            if !once.contains(&name) {
                once.push(name);
            }
        }
        once.into_iter()
            .map(|name| {
                let info = map.channels.iter().find(|c| &c.channel == name);
                match (info, set.channels.iter().position(|n| n == name)) {
                    (Some(info), Some(j)) => Ok((info.feed, j)),
                    _ => Err(Error::Rejected(format!(
                        "channel {name} is not in both the channel map and the timestreams (e.g. {})",
                        set.channels.iter().take(3).cloned().collect::<Vec<_>>().join(", ")
                    ))),
                }
            })
            .collect::<Result<_>>()?
    };
    if columns.is_empty() {
        return Ok(Vec::new());
    }
    let step = (set.frames() / RECORDED_SAMPLES).max(1);
    let times: Vec<f64> = set.times.iter().step_by(step).copied().collect();
    // One read of every chosen column (channel-major), decimated row by row.
    let indices: Vec<usize> = columns.iter().map(|c| c.1).collect();
    let samples = set.read(0..set.frames(), &indices)?;
    Ok(columns
        .into_iter()
        .zip(samples.rows())
        .map(|((feed, j), row)| {
            let values: Vec<f32> = row.iter().step_by(step).copied().collect();
            (feed, set.channels[j].clone(), times.clone(), values)
        })
        .collect())
}

/// Where the recording's timestreams come from, and which channels it keeps.
struct StreamSource<'a> {
    files: &'a [PathBuf],
    archive_t0: Option<f64>,
    channel_map: Option<&'a Path>,
    /// Empty: the default choice.
    chosen: &'a [String],
    /// The files already opened (by the reduction just run), if they were.
    opened: Option<&'a StreamSet>,
}

/// The recording of a reduction (and its run).
fn record(
    run: Option<&Path>,
    images: &[MapImage],
    results: &[FeedResult],
    streams: &StreamSource<'_>,
    report: Option<&str>,
    target: &RerunTarget,
) -> Result<String> {
    let series = recorded_timestreams(streams, results)?;
    publish_recording(&PublishInputs { run, maps: images, results, timestreams: &series, report }, target)
}

/// Whether the recording goes to the reduction's own `.rrd` (a publish stage of the set).
fn records_into(paths: &ReductionPaths, target: &RerunTarget) -> bool {
    matches!(target, RerunTarget::Save(path) if *path == paths.recording())
}

/// Records the publish stage when the recording went to the reduction's own `.rrd`.
fn finish_publish(set: &OutputSet, paths: &ReductionPaths, target: &RerunTarget) -> Result<()> {
    if records_into(paths, target) {
        set.finish(Stage::Publish, &[paths.recording()])?;
    }
    Ok(())
}

/// `reduce` as the CLI and batch files run it: the reduction, then one fit of every map,
/// the report and the recording, all from the results in memory. The directory is locked
/// for the whole run and each stage is recorded complete only once all its files are
/// written (see [`crate::reduce::output_set`]).
pub fn reduce_report_publish(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    predicted: Option<&Path>,
    progress: &dyn Progress,
) -> Result<PipelineOutcome> {
    reduce_report_publish_logging(inputs, config, predicted, &Extras::default(), progress)
}

/// What `reduce` may do beyond the reduction and its report.
#[derive(Debug, Clone, Copy, Default)]
pub struct Extras<'a> {
    /// Channels whose timestreams the recording carries (empty: one of each fitted feed).
    pub channels_to_log: &'a [String],
    /// An alignment model to solve the fits against (the report's alignment section).
    pub model: Option<&'a Path>,
}

/// [`reduce_report_publish`] with the [`Extras`]: the timestreams recorded, and an
/// alignment solution when a model is given.
pub fn reduce_report_publish_logging(
    inputs: &ReduceInputs,
    config: &ReduceConfig,
    predicted: Option<&Path>,
    extras: &Extras<'_>,
    progress: &dyn Progress,
) -> Result<PipelineOutcome> {
    let channels_to_log = extras.channels_to_log;
    // The model is read before anything is reduced, so a bad file costs nothing.
    let model = extras.model.map(crate::align::Model::read).transpose()?;
    // Channels to record are checked against the map before anything is reduced.
    if !channels_to_log.is_empty() {
        let map = ChannelMap::read(&inputs.channels)?;
        if let Some(unknown) = channels_to_log.iter().find(|c| !map.channels.iter().any(|m| &m.channel == *c)) {
            return Err(Error::Rejected(format!(
                "channel {unknown} (to log) is not in the channel map {}",
                inputs.channels.display()
            )));
        }
        within_recorded_limit(channels_to_log)?;
    }
    let paths = ReductionPaths::new(&inputs.out);
    let set = OutputSet::lock(&inputs.out)?;
    // The prediction is read before anything is reduced, so a bad file costs nothing.
    let (mut beams, given, hashed) = prediction(&paths, predicted)?;
    // The model is the prediction itself: without another, its nominal beams are compared.
    if let (true, Some(model)) = (beams.is_empty(), &model) {
        beams = model_prediction(model)?;
    }
    let (mut reduction, opened) = reduce_with(inputs, config, progress, &|| set.begin(Stage::Reduce))?;
    record_prediction(&paths, &mut reduction, hashed)?;
    set.finish(Stage::Reduce, &paths.reduction_files())?;
    let mut timings = reduction.outcome.timings.clone();
    // Gridded once for the fits' edge check, the figures, the FITS files and the recording.
    let images = reduction.maps.images();
    let fits = timings.time("fit", || fit_maps(&reduction.maps, &images, &beams, DETECTION_SNR, &paths.fits()))?;
    keep_prediction(&paths, given)?;
    let so_far = timings.clone();
    let report = timings.time("report", || {
        let bands = reduction.maps.band_images();
        let provenance = Some(&reduction.provenance);
        let known = Known { run: Some(&inputs.run), provenance, timings: &so_far, model: model.as_ref() };
        write_report_files(&paths, (&images, &bands), &fits, &known, progress)
    })?;
    set.finish(Stage::Report, &report.files)?;
    let target = RerunTarget::Save(paths.recording());
    let recording = timings.time("publish", || {
        let streams = StreamSource {
            files: &inputs.timestreams,
            archive_t0: inputs.archive_t0,
            channel_map: Some(&inputs.channels),
            chosen: channels_to_log,
            opened: Some(&opened),
        };
        // The report's text as written, handed over rather than read back from the disk.
        record(Some(&inputs.run), &images, &fits.results, &streams, Some(&report.markdown), &target)
    })?;
    finish_publish(&set, &paths, &target)?;
    Ok(PipelineOutcome { reduction, fits, report, recording, timings })
}

/// The provenance of an existing reduction, if it has a readable one.
fn existing_provenance(paths: &ReductionPaths) -> Option<Provenance> {
    Provenance::read(&paths.provenance()).ok()
}

/// `hotspot report` on an existing reduction: fits its maps (against the prediction
/// given or kept), then writes the maps, the panel and the report.
/// Refuses a directory whose reduction did not finish.
pub fn report(
    reduced: &Path,
    run: Option<&Path>,
    predicted: Option<&Path>,
    progress: &dyn Progress,
) -> Result<(FitSet, ReportOutcome)> {
    let paths = ReductionPaths::new(reduced);
    let set = OutputSet::lock(reduced)?;
    require_complete(reduced, Stage::Reduce)?;
    let maps = Maps::read(&paths.maps())?;
    let (beams, given, hashed) = prediction(&paths, predicted)?;
    set.begin(Stage::Report)?;
    // The report's inputs (summary.json) name the prediction these fits were made against.
    let provenance = existing_provenance(&paths).map(|mut p| {
        if let Some(input) = hashed.filter(|h| !p.inputs.iter().any(|i| i.sha256 == h.sha256)) {
            p.inputs.push(input);
        }
        p
    });
    // The stages known here: the reduction's (from its provenance) and this fit.
    let mut timings = provenance.as_ref().map(|p| p.results.stage_seconds.clone()).unwrap_or_default();
    let (images, bands) = (maps.images(), maps.band_images());
    let fits = timings.time("fit", || fit_maps(&maps, &images, &beams, DETECTION_SNR, &paths.fits()))?;
    keep_prediction(&paths, given)?;
    let known = Known { run, provenance: provenance.as_ref(), timings: &timings, model: None };
    let outcome = write_report_files(&paths, (&images, &bands), &fits, &known, progress)?;
    set.finish(Stage::Report, &outcome.files)?;
    Ok((fits, outcome))
}

/// `hotspot fit`: fits a maps file against a prediction into `out/fits.csv`.
pub fn fit(maps: &Path, predicted: Option<&Path>, snr_min: f64, out: &Path) -> Result<FitSet> {
    let maps = Maps::read(maps)?;
    let beams = predicted.map(read_predicted).transpose()?.unwrap_or_default();
    std::fs::create_dir_all(out).map_err(|e| Error::writing(out, e))?;
    fit_maps(&maps, &maps.images(), &beams, snr_min, &ReductionPaths::new(out).fits())
}

/// The fits of an existing reduction: its `fits.csv` when its report finished, else fitted
/// anew (without writing anything).
fn existing_fits(paths: &ReductionPaths, maps: &Maps) -> Result<Vec<FeedResult>> {
    if is_complete(&paths.dir, Stage::Report)? {
        return read_coadd_fits(&paths.fits());
    }
    let (beams, _, _) = prediction(paths, None)?;
    Ok(fit_all(&maps.samples(), &beams, &maps.weights, DETECTION_SNR).results)
}

/// `hotspot publish` on an existing reduction: its maps, fits and inputs as a recording.
/// Refuses a directory whose reduction did not finish. `channels` chooses the timestreams
/// recorded (empty: one channel of each feed with a converged fit).
pub fn publish(reduced: &Path, run: Option<&Path>, target: &RerunTarget, channels: &[String]) -> Result<String> {
    let paths = ReductionPaths::new(reduced);
    let set = OutputSet::lock(reduced)?;
    require_complete(reduced, Stage::Reduce)?;
    let maps = Maps::read(&paths.maps())?;
    let results = existing_fits(&paths, &maps)?;
    let provenance = existing_provenance(&paths);
    let run = run.map(Path::to_path_buf).or_else(|| provenance.as_ref().and_then(Provenance::run_dir));
    let timestreams = provenance.as_ref().map(Provenance::timestreams).unwrap_or_default();
    let channel_map = provenance.as_ref().and_then(Provenance::channel_map);
    let t0 = provenance.as_ref().and_then(|p| p.parameters.archive_t0);
    if records_into(&paths, target) {
        set.begin(Stage::Publish)?;
    }
    let images = maps.images();
    let streams = StreamSource {
        files: &timestreams,
        archive_t0: t0,
        channel_map: channel_map.as_deref(),
        chosen: channels,
        opened: None,
    };
    let report = std::fs::read_to_string(paths.report_md()).ok();
    let recording = record(run.as_deref(), &images, &results, &streams, report.as_deref(), target)?;
    finish_publish(&set, &paths, target)?;
    Ok(recording)
}
