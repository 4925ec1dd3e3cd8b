//! Reproducible batch jobs: a TOML file lists reductions (one per mirror or run); each is
//! skipped when a stamp of its inputs' SHA-256 and its parameters says it is up to date;
//! one summary table (`batch_summary.csv` beside the job file) covers them all.
//!
//! ```toml
//! [[job]]
//! name = "K1"
//! timestreams = ["K1/archive"]               # files or folders of .nc files, relative to the job file
//! channels = "K1/channels.csv"
//! run = "K1/run"
//! out = "reduced/K1"
//! predicted = "K1/predicted.csv"            # optional
//! specs = [0, 1, 2]                         # optional, like every key below
//! pols = [0]
//! spec_bins = 4                             # or spec_groups = [[0, 1], [2, 3]]
//! clock_offset = "auto"                     # or seconds, e.g. 0.37
//! drift = false
//! pixel = [0.01, 0.01]
//! ```
//!
//! Every `reduce` setting has a key named as the reduction's field is (`spike_threshold`,
//! `spike_dilate`, `max_masked_fraction`, `phase_snr_min`, `baseline_order`, `combine_pols`,
//! `memory_mb`, …) plus `runfile`, `t0` and `channels_to_log`; a key left out takes
//! [`ReduceConfig`]'s default. A job that fails is reported and the others still run.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::beam::fit::FitStatus;
use crate::beam::results::{read_coadd_fits, FeedResult};
use crate::csvio::{fmt_f64, parse_toml, write_atomically, write_csv};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::pipeline::reduce_report_publish_logging;
use crate::progress::Progress;
use crate::reduce::bands::SpecBinning;
use crate::reduce::products::ReductionPaths;
use crate::reduce::{ClockOffset, ReduceConfig, ReduceInputs};
use crate::rundir::{sha256_file, RunFiles};

/// `clock_offset`: the word `auto` or a detector − mapper offset in seconds.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum ClockSetting {
    Seconds(f64),
    Word(String),
}

/// One reduction of a job file, its paths resolved against the job file's folder. Every
/// setting is optional: absent, the reduction's default holds.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    pub name: String,
    pub timestreams: Vec<PathBuf>,
    pub channels: PathBuf,
    pub run: PathBuf,
    pub out: PathBuf,
    pub predicted: Option<PathBuf>,
    /// Runfile of MCE flat files (default: FILE.run beside each).
    pub runfile: Option<PathBuf>,
    /// UNIX time of the first frame, for archives whose files hold no time stamps.
    pub t0: Option<f64>,
    pub specs: Option<Vec<u32>>,
    pub pols: Option<Vec<u32>>,
    /// Equal spectral bands mapped on their own beside the co-add.
    pub spec_bins: Option<usize>,
    /// Explicit spectral bands, one list of spectral indices each.
    pub spec_groups: Option<Vec<Vec<u32>>>,
    pub spike_threshold: Option<f64>,
    pub spike_dilate: Option<usize>,
    pub baseline_order: Option<usize>,
    pub max_masked_fraction: Option<f64>,
    pub clock_offset: Option<ClockSetting>,
    pub drift: Option<bool>,
    pub phase_snr_min: Option<f64>,
    pub pixel: Option<[f64; 2]>,
    pub combine_pols: Option<bool>,
    pub memory_mb: Option<f64>,
    /// Channels whose timestreams `beammap.rrd` records (default: one of each fitted feed).
    #[serde(default)]
    pub channels_to_log: Vec<String>,
}

impl Job {
    /// The reduction settings the job asks for, the rest the defaults; a setting no
    /// reduction can use is refused naming the job and its key.
    pub fn config(&self) -> Result<ReduceConfig> {
        let refuse =
            |key: &str, problem: &str| Error::Rejected(format!("job {:?}: the setting {key} {problem}", self.name));
        let default = ReduceConfig::default();
        let clock_offset = match &self.clock_offset {
            None => default.clock_offset,
            // The default is the automatic search.
            Some(ClockSetting::Word(w)) if w == "auto" => default.clock_offset,
            Some(ClockSetting::Seconds(s)) => ClockOffset::Fixed(*s),
            Some(ClockSetting::Word(w)) => {
                return Err(refuse("clock_offset", &format!("must be \"auto\" or seconds, found {w:?}")))
            }
        };
        let spec_bands = match (self.spec_bins, &self.spec_groups) {
            (Some(_), Some(_)) => return Err(refuse("spec_bins", "and spec_groups exclude each other: give one")),
            (Some(n), None) => Some(SpecBinning::Equal(n)),
            (None, Some(groups)) => Some(SpecBinning::Groups(groups.clone())),
            (None, None) => default.spec_bands.clone(),
        };
        if let Some(problem) = spec_bands.as_ref().and_then(SpecBinning::problem) {
            let key = if self.spec_bins.is_some() { "spec_bins" } else { "spec_groups" };
            return Err(refuse(key, &problem));
        }
        let config = ReduceConfig {
            specs: self.specs.clone().or(default.specs),
            spec_bands,
            pols: self.pols.clone().or(default.pols),
            spike_threshold: self.spike_threshold.unwrap_or(default.spike_threshold),
            spike_dilate: self.spike_dilate.unwrap_or(default.spike_dilate),
            baseline_order: self.baseline_order.unwrap_or(default.baseline_order),
            max_masked_fraction: self.max_masked_fraction.unwrap_or(default.max_masked_fraction),
            clock_offset,
            drift: self.drift.unwrap_or(default.drift),
            phase_snr_min: self.phase_snr_min.unwrap_or(default.phase_snr_min),
            pixel: self.pixel.map(|[x, y]| Point::new(x, y)).or(default.pixel),
            combine_pols: self.combine_pols.unwrap_or(default.combine_pols),
            memory_mb: self.memory_mb.unwrap_or(default.memory_mb),
        };
        if let Some((key, problem)) = config.invalid_setting() {
            return Err(refuse(key, problem));
        }
        Ok(config)
    }

    fn inputs(&self) -> ReduceInputs {
        ReduceInputs {
            timestreams: self.timestreams.clone(),
            runfile: self.runfile.clone(),
            archive_t0: self.t0,
            channels: self.channels.clone(),
            run: self.run.clone(),
            out: self.out.clone(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobFile {
    job: Vec<Job>,
}

const STAMP: &str = "batch_stamp.txt";

/// The job's identity: every input file's SHA-256 and the parameters (a folder of
/// archives stands for the `.nc` files in it).
fn fingerprint(job: &Job, config: &ReduceConfig) -> Result<String> {
    let mut text = format!("{config:?}\nruntime: {:?} {:?} {:?}\n", job.runfile, job.t0, job.channels_to_log);
    let mut files: Vec<PathBuf> = crate::instrument::netcdf::expand(&job.timestreams)?;
    let run_files = RunFiles::new(&job.run);
    files.extend([job.channels.clone(), run_files.dwells(), run_files.edges()]);
    files.extend(job.runfile.clone());
    files.extend(job.predicted.clone());
    for file in files {
        text.push_str(&format!("{} {}\n", file.display(), sha256_file(&file)?));
    }
    Ok(text)
}

/// Reads a job file: its jobs with every path resolved against the file's folder.
pub fn read_jobs(path: &Path) -> Result<Vec<Job>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
    let file: JobFile = parse_toml(path, &text)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let resolve = |p: &Path| if p.is_absolute() { p.to_path_buf() } else { base.join(p) };
    let mut names = std::collections::HashSet::new();
    let mut jobs = Vec::with_capacity(file.job.len());
    for mut job in file.job {
        if !names.insert(job.name.clone()) {
            return Err(Error::input(
                Location::file(path).at_column("job.name"),
                format!("two jobs are named {:?}: each job needs its own name", job.name),
            ));
        }
        job.timestreams = job.timestreams.iter().map(|p| resolve(p)).collect();
        job.channels = resolve(&job.channels);
        job.run = resolve(&job.run);
        job.out = resolve(&job.out);
        job.predicted = job.predicted.as_deref().map(resolve);
        job.runfile = job.runfile.as_deref().map(resolve);
        // Settings are checked before any job runs: a typo should not cost a night's batch.
        job.config().map_err(|e| Error::input(Location::file(path).at_column("job"), e.to_string()))?;
        if let Some(other) = jobs.iter().find(|j: &&Job| j.out == job.out) {
            return Err(Error::input(
                Location::file(path).at_column("job.out"),
                format!(
                    "jobs {:?} and {:?} both write {}: each job needs its own out",
                    other.name,
                    job.name,
                    job.out.display()
                ),
            ));
        }
        jobs.push(job);
    }
    Ok(jobs)
}

/// What a batch did: its report, and the jobs that failed with why.
#[derive(Debug)]
pub struct BatchOutcome {
    pub text: String,
    pub failed: Vec<(String, Error)>,
}

/// One job: reduced, or skipped when up to date; its co-add fits and a line saying which.
fn run_job(job: &Job, progress: &dyn Progress) -> Result<(Vec<FeedResult>, String)> {
    let config = job.config()?;
    let stamp = fingerprint(job, &config)?;
    let stamp_path = job.out.join(STAMP);
    // Up to date: the same inputs, and a reduction that finished through its report.
    let finished = crate::reduce::output_set::is_complete(&job.out, crate::reduce::output_set::Stage::Report)?;
    if finished && std::fs::read_to_string(&stamp_path).is_ok_and(|s| s == stamp) {
        let results = read_coadd_fits(&ReductionPaths::new(&job.out).fits())?;
        return Ok((results, format!("{}: skipped (up to date)", job.name)));
    }
    let outcome = reduce_report_publish_logging(
        &job.inputs(),
        &config,
        job.predicted.as_deref(),
        &crate::pipeline::Extras { channels_to_log: &job.channels_to_log, model: None },
        progress,
    )?;
    write_atomically(&stamp_path, |w| w.write_all(stamp.as_bytes()))?;
    Ok((outcome.fits.results, format!("{}: reduced into {}", job.name, job.out.display())))
}

/// Runs every job of a job file, each whatever became of the others; writes one summary
/// table with a row per map of every job that ran and one row per job that failed.
pub fn run_batch(path: &Path, progress: &dyn Progress) -> Result<BatchOutcome> {
    let base = path.parent().unwrap_or(Path::new("."));
    let mut lines = Vec::new();
    let mut rows = Vec::new();
    let mut failed = Vec::new();
    for job in read_jobs(path)? {
        let results = match run_job(&job, progress) {
            Ok((results, line)) => {
                lines.push(line);
                results
            }
            Err(error) => {
                lines.push(format!("{}: FAILED: {error}", job.name));
                let mut row = vec![job.name.clone(), String::new(), String::new(), "failed".into()];
                row.extend(std::iter::repeat_n(String::new(), SUMMARY_COLUMNS.len() - 5));
                row.push(error.to_string());
                rows.push(row);
                failed.push((job.name.clone(), error));
                continue;
            }
        };
        for r in &results {
            let b = &r.fit.beam;
            let c = r.comparison();
            rows.push(vec![
                job.name.clone(),
                r.feed.to_string(),
                r.pol.to_string(),
                r.fit.status.to_string(),
                fmt_f64(b.center.x),
                fmt_f64(b.center.y),
                fmt_f64(b.fwhm_major),
                fmt_f64(b.fwhm_minor),
                c.map_or_else(String::new, |c| fmt_f64(c.offset.x)),
                c.map_or_else(String::new, |c| fmt_f64(c.offset.y)),
                c.map_or_else(String::new, |c| fmt_f64(c.fwhm_major_ratio)),
                c.map_or_else(String::new, |c| fmt_f64(c.fwhm_minor_ratio)),
                String::new(),
            ]);
        }
        let converged = results.iter().filter(|r| r.fit.status == FitStatus::Converged).count();
        lines.push(format!("  {} maps, {converged} converged", results.len()));
    }
    let summary = base.join("batch_summary.csv");
    write_csv(&summary, &SUMMARY_COLUMNS, rows)?;
    lines.push(format!("wrote {}", summary.display()));
    Ok(BatchOutcome { text: lines.join("\n"), failed })
}

/// `batch_summary.csv`: one row per map of a job that ran, or per job that failed (status
/// `failed`, the reason in `error`).
const SUMMARY_COLUMNS: [&str; 13] = [
    "job",
    "feed",
    "pol",
    "status",
    "x0_m",
    "y0_m",
    "fwhm_major_m",
    "fwhm_minor_m",
    "dx_m",
    "dy_m",
    "fwhm_major_ratio",
    "fwhm_minor_ratio",
    "error",
];
