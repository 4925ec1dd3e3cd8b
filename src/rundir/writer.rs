//! Writing a run directory as the run goes: created with its headers, or resumed after the
//! torn tails of a killed run are repaired, then one fsync'd row per dwell, edge and event.

use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{read_run_log, utc_string, DwellRecord, RunFiles, RunMeta, DWELL_COLUMNS, EDGE_COLUMNS, TRUTH_COLUMNS};
use crate::csvio::{fmt_f64, write_atomically};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

/// An open run directory.
pub struct RunDir {
    path: PathBuf,
    dwells: File,
    edges: File,
    truth: Option<File>,
    events: File,
    /// The latest time logged (dwell end or chop edge): nothing earlier may follow it.
    last_time: Option<f64>,
}

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::writing(path, e)
}

fn append(path: &Path) -> Result<File> {
    OpenOptions::new().create(true).append(true).open(path).map_err(io_error(path))
}

fn write_line(file: &mut File, path: &Path, line: &str) -> Result<()> {
    file.write_all(line.as_bytes()).and_then(|()| file.sync_data()).map_err(io_error(path))
}

impl RunDir {
    /// Starts a new run in `path` (created if needed); refuses a directory that already
    /// holds dwells (use resume for that).
    pub fn create(path: &Path, meta: &RunMeta, simulated: bool) -> Result<RunDir> {
        let dwells_path = RunFiles::new(path).dwells();
        if dwells_path.exists() {
            return Err(Error::input(
                Location::file(&dwells_path),
                "this run directory already holds dwells: resume the run to continue it, or choose another output directory",
            ));
        }
        fs::create_dir_all(path).map_err(io_error(path))?;
        let toml = toml::to_string(meta).map_err(|e| Error::Runtime(format!("serialising run.toml: {e}")))?;
        write_atomically(&RunFiles::new(path).meta(), |out| out.write_all(toml.as_bytes()))?;
        let header = |columns: &[&str]| format!("{}\n", columns.join(","));
        write_atomically(&RunFiles::new(path).edges(), |out| out.write_all(header(&EDGE_COLUMNS).as_bytes()))?;
        if simulated {
            write_atomically(&RunFiles::new(path).truth(), |out| out.write_all(header(&TRUTH_COLUMNS).as_bytes()))?;
        }
        // The dwell file appears last: its existence marks a started run.
        write_atomically(&dwells_path, |out| out.write_all(header(&DWELL_COLUMNS).as_bytes()))?;
        RunDir::open(path, simulated)
    }

    fn open(path: &Path, simulated: bool) -> Result<RunDir> {
        Ok(RunDir {
            path: path.to_path_buf(),
            dwells: append(&RunFiles::new(path).dwells())?,
            edges: append(&RunFiles::new(path).edges())?,
            truth: if simulated { Some(append(&RunFiles::new(path).truth())?) } else { None },
            events: append(&RunFiles::new(path).events())?,
            last_time: None,
        })
    }

    /// Reopens a run for `--resume`: checks that `expected` (what this session would write
    /// to `run.toml`) describes the same plan, frame, rig and settings, repairs torn tails,
    /// and returns the ids of the dwells already completed.
    pub fn resume(path: &Path, expected: &RunMeta, simulated: bool) -> Result<(RunDir, BTreeSet<u32>)> {
        let meta_path = RunFiles::new(path).meta();
        let logged = RunMeta::read(path)?;
        let differences = logged.differences(expected)?;
        if !differences.is_empty() {
            return Err(Error::input(
                Location::file(&meta_path),
                format!(
                    "refusing to resume a run made with other settings ({}): resume with the run's own plan, \
                     geometry and rig, or start a new run directory",
                    differences.join("; ")
                ),
            ));
        }
        let dwells_path = RunFiles::new(path).dwells();
        let completed = repair(&dwells_path, DWELL_COLUMNS.len(), None)?;
        repair(&RunFiles::new(path).edges(), EDGE_COLUMNS.len(), Some(&completed))?;
        let truth_path = RunFiles::new(path).truth();
        if simulated {
            if truth_path.exists() {
                repair(&truth_path, TRUTH_COLUMNS.len(), Some(&completed))?;
            } else {
                write_atomically(&truth_path, |out| writeln!(out, "{}", TRUTH_COLUMNS.join(",")))?;
            }
        }
        let mut dir = RunDir::open(path, simulated)?;
        if !completed.is_empty() {
            let log = read_run_log(path)?;
            let ends = log.dwells.iter().map(|d| d.t_end).chain(log.edges.iter().map(|e| e.1));
            dir.last_time = ends.reduce(f64::max);
        }
        Ok((dir, completed))
    }

    /// The latest time already logged (None for a run with no dwell yet): a resumed
    /// simulator starts its clock after it.
    pub fn last_time(&self) -> Option<f64> {
        self.last_time
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends a timestamped line to `events.log`.
    pub fn log(&mut self, t: f64, message: &str) -> Result<()> {
        let line = format!("{} {message}\n", utc_string(t));
        let path = RunFiles::new(&self.path).events();
        write_line(&mut self.events, &path, &line)
    }

    /// Commits one dwell: edges, truth, then the dwell row, each fsync'd.
    /// Refuses a dwell that starts before what is already logged ends, or whose edges go
    /// back in time: a log read later must be one ordered sequence.
    pub fn commit_dwell(&mut self, dwell: &DwellRecord, edges: &[(f64, u8)], truth: Option<Point>) -> Result<()> {
        let dwells_path = RunFiles::new(&self.path).dwells();
        let logged = self.last_time.unwrap_or(f64::NEG_INFINITY);
        let backwards = |t: f64, previous: f64| {
            Error::input(
                Location::file(&dwells_path),
                format!(
                    "dwell {} would be logged at {t}, before {previous} already logged: a run log only moves forward",
                    dwell.point_id
                ),
            )
        };
        if dwell.t_start < logged {
            return Err(backwards(dwell.t_start, logged));
        }
        let mut previous = logged;
        for &(t, _) in edges {
            if t < previous {
                return Err(backwards(t, previous));
            }
            previous = t;
        }
        let mut lines = String::new();
        for (t, state) in edges {
            lines.push_str(&format!("{},{},{}\n", dwell.point_id, fmt_f64(*t), u8::from(*state != 0)));
        }
        let path = RunFiles::new(&self.path).edges();
        write_line(&mut self.edges, &path, &lines)?;
        if let (Some(file), Some(p)) = (self.truth.as_mut(), truth) {
            let path = RunFiles::new(&self.path).truth();
            write_line(file, &path, &format!("{},{},{}\n", dwell.point_id, fmt_f64(p.x), fmt_f64(p.y)))?;
        }
        write_line(&mut self.dwells, &dwells_path, &dwell.csv_line())?;
        self.last_time = Some(previous.max(dwell.t_end));
        Ok(())
    }
}

/// Keeps the header and the complete rows of a CSV (right field count, newline-ended,
/// and — when `keep` is given — a point id in `keep`); rewrites the file if anything was
/// dropped. Returns the point ids of the rows kept.
fn repair(path: &Path, fields: usize, keep: Option<&BTreeSet<u32>>) -> Result<BTreeSet<u32>> {
    let text = fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
    let mut kept = String::new();
    let mut ids = BTreeSet::new();
    let mut changed = false;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let complete = line.ends_with('\n') && line.trim_end().split(',').count() == fields;
        if i == 0 {
            kept.push_str(line);
            continue;
        }
        let id = line.split(',').next().and_then(|v| v.parse::<u32>().ok());
        match id {
            Some(id) if complete && keep.is_none_or(|k| k.contains(&id)) => {
                ids.insert(id);
                kept.push_str(line);
            }
            _ => changed = true,
        }
    }
    if changed {
        write_atomically(path, |out| out.write_all(kept.as_bytes()))?;
    }
    Ok(ids)
}
