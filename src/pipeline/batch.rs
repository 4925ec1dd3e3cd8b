//! Reproducible batch jobs: a TOML file lists reductions (one per mirror or run); each is
//! skipped when a stamp of its inputs' SHA-256 and its parameters says it is up to date;
//! one summary table (`batch_summary.csv` beside the job file) covers them all.
//!
//! ```toml
//! [[job]]
//! name = "K1"
//! timestreams = ["K1/timestreams.parquet"]   # paths relative to the job file
//! channels = "K1/channels.csv"
//! run = "K1/run"
//! out = "reduced/K1"
//! predicted = "K1/predicted.csv"            # optional
//! specs = [0, 1, 2]                         # optional
//! pols = [0]                                # optional
//! spec_bins = 4                             # optional: bands mapped beside the co-add
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::beam::fit::FitStatus;
use crate::beam::results::read_coadd_fits;
use crate::csvio::{fmt_f64, parse_toml, write_atomically, write_csv};
use crate::error::{Error, Result};
use crate::pipeline::reduce_report_publish;
use crate::progress::Progress;
use crate::reduce::products::ReductionPaths;
use crate::reduce::{ReduceConfig, ReduceInputs};
use crate::rundir::{sha256_file, RunFiles};

/// One reduction of a job file, its paths resolved against the job file's folder.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    pub name: String,
    pub timestreams: Vec<PathBuf>,
    pub channels: PathBuf,
    pub run: PathBuf,
    pub out: PathBuf,
    pub predicted: Option<PathBuf>,
    pub specs: Option<Vec<u32>>,
    pub pols: Option<Vec<u32>>,
    /// Equal spectral bands mapped on their own beside the co-add.
    pub spec_bins: Option<usize>,
}

impl Job {
    /// The reduction settings the job asks for (the rest are the defaults).
    pub fn config(&self) -> ReduceConfig {
        ReduceConfig {
            specs: self.specs.clone(),
            pols: self.pols.clone(),
            spec_bands: self.spec_bins.map(crate::reduce::bands::SpecBinning::Equal),
            ..Default::default()
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobFile {
    job: Vec<Job>,
}

const STAMP: &str = "batch_stamp.txt";

/// The job's identity: every input file's SHA-256 and the parameters.
fn fingerprint(job: &Job) -> Result<String> {
    let mut text = format!("{:?}\n", job.config());
    let mut files: Vec<PathBuf> = job.timestreams.clone();
    let run_files = RunFiles::new(&job.run);
    files.extend([job.channels.clone(), run_files.dwells(), run_files.edges()]);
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
                crate::error::Location::file(path).at_column("job.name"),
                format!("two jobs are named {:?}: each job needs its own name", job.name),
            ));
        }
        job.timestreams = job.timestreams.iter().map(|p| resolve(p)).collect();
        job.channels = resolve(&job.channels);
        job.run = resolve(&job.run);
        job.out = resolve(&job.out);
        job.predicted = job.predicted.as_deref().map(resolve);
        if let Some(other) = jobs.iter().find(|j: &&Job| j.out == job.out) {
            return Err(Error::input(
                crate::error::Location::file(path).at_column("job.out"),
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

/// Runs every job of a job file; returns a summary.
pub fn run_batch(path: &Path, progress: &dyn Progress) -> Result<String> {
    let base = path.parent().unwrap_or(Path::new("."));
    let mut lines = Vec::new();
    let mut rows = Vec::new();
    for job in read_jobs(path)? {
        let stamp = fingerprint(&job)?;
        let stamp_path = job.out.join(STAMP);
        // Up to date: the same inputs, and a reduction that finished through its report.
        let finished = crate::reduce::output_set::is_complete(&job.out, crate::reduce::output_set::Stage::Report)?;
        let results = if finished && std::fs::read_to_string(&stamp_path).is_ok_and(|s| s == stamp) {
            lines.push(format!("{}: skipped (up to date)", job.name));
            read_coadd_fits(&ReductionPaths::new(&job.out).fits())?
        } else {
            let inputs = ReduceInputs {
                timestreams: job.timestreams.clone(),
                runfile: None,
                archive_t0: None,
                channels: job.channels.clone(),
                run: job.run.clone(),
                out: job.out.clone(),
            };
            let config = job.config();
            let outcome = reduce_report_publish(&inputs, &config, job.predicted.as_deref(), progress)?;
            write_atomically(&stamp_path, |w| w.write_all(stamp.as_bytes()))?;
            lines.push(format!("{}: reduced into {}", job.name, job.out.display()));
            outcome.fits.results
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
            ]);
        }
        let converged = results.iter().filter(|r| r.fit.status == FitStatus::Converged).count();
        lines.push(format!("  {} maps, {converged} converged", results.len()));
    }
    let summary = base.join("batch_summary.csv");
    let header = [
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
    ];
    write_csv(&summary, &header, rows)?;
    lines.push(format!("wrote {}", summary.display()));
    Ok(lines.join("\n"))
}
