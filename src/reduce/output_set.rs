//! A reduction directory as one set of outputs: an advisory lock so only one process writes
//! it at a time, and a completion record (`complete.json`) so readers can tell a whole set
//! from what an interrupted or failed run left.
//!
//! Each file is written atomically on its own, but a reduction is many files, and a kill
//! between two of them leaves new maps beside an old report. So each stage — `reduce`
//! (lock-in, maps, QA, phases, provenance), `report` (fits, FITS/PNG maps, report) and
//! `publish` (the recording) — first withdraws its own entry and those of the stages that
//! depend on it, then writes, then records the byte size of every file it wrote. A stage
//! whose entry is missing, or whose files no longer have the recorded sizes, did not finish.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::csvio::{remove_stale_partials, write_atomically};
use crate::error::{Error, Location, Result};

/// The stages of a reduction directory, in the order each depends on the one before.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Reduce,
    Report,
    Publish,
}

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Reduce => "reduce",
            Stage::Report => "report",
            Stage::Publish => "publish",
        }
    }
}

/// What `complete.json` records: per finished stage, its files (relative paths) and sizes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct Record {
    stages: BTreeMap<Stage, BTreeMap<String, u64>>,
}

/// The lock file and the completion record of a reduction directory.
const LOCK_FILE: &str = ".hotspot.lock";
const RECORD_FILE: &str = "complete.json";

/// A reduction directory held for writing: the lock lasts as long as this value. A
/// directory this value created is removed again unless a stage finished in it, so a
/// refused input leaves nothing behind.
pub struct OutputSet {
    dir: PathBuf,
    created: bool,
    finished_any: std::cell::Cell<bool>,
    _lock: File,
}

impl Drop for OutputSet {
    fn drop(&mut self) {
        if self.created && !self.finished_any.get() {
            // Everything in it is ours (we held the lock from its creation); best effort,
            // as the error that brought us here is the one to report.
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

impl OutputSet {
    /// Creates `dir` if needed and takes its lock, refusing when another process holds it
    /// (two reductions into one folder would interleave their files).
    pub fn lock(dir: &Path) -> Result<OutputSet> {
        let created = !dir.exists();
        std::fs::create_dir_all(dir).map_err(|e| Error::writing(dir, e))?;
        let path = dir.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::writing(&path, e))?;
        match file.try_lock() {
            Ok(()) => {
                // Holding the lock, no other hotspot process writes here: a temporary
                // another process staged is one a killed run left, never to be renamed.
                for folder in [dir.to_path_buf(), crate::reduce::products::ReductionPaths::new(dir).map_dir()] {
                    remove_stale_partials(&folder)?;
                }
                Ok(OutputSet {
                    dir: dir.to_path_buf(),
                    created,
                    finished_any: std::cell::Cell::new(false),
                    _lock: file,
                })
            }
            Err(std::fs::TryLockError::WouldBlock) => Err(Error::input(
                Location::file(dir),
                "another hotspot process is writing this reduction directory (it holds .hotspot.lock): \
                 wait for it to finish or choose another --out",
            )),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::writing(&path, e)),
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Withdraws `stage` and every later stage before the stage rewrites its files.
    pub fn begin(&self, stage: Stage) -> Result<()> {
        let mut record = read_record(&self.dir)?.unwrap_or_default();
        record.stages.retain(|&s, _| s < stage);
        write_record(&self.dir, &record)
    }

    /// Records `stage` as finished with `files` (paths inside the directory). For the
    /// report, map images of an earlier reduction that this one did not make are removed,
    /// so the folder never shows maps the report does not describe.
    pub fn finish(&self, stage: Stage, files: &[PathBuf]) -> Result<()> {
        let mut entry = BTreeMap::new();
        for file in files {
            let size = std::fs::metadata(file).map_err(|e| Error::reading(file, e))?.len();
            entry.insert(self.relative(file)?, size);
        }
        if stage == Stage::Report {
            remove_stale_map_files(&self.dir.join("maps"), &entry, &self.dir)?;
        }
        let mut record = read_record(&self.dir)?.unwrap_or_default();
        record.stages.insert(stage, entry);
        write_record(&self.dir, &record)?;
        self.finished_any.set(true);
        Ok(())
    }

    fn relative(&self, file: &Path) -> Result<String> {
        file.strip_prefix(&self.dir)
            .map(|p| p.to_string_lossy().into_owned())
            .map_err(|_| Error::Runtime(format!("{} is not inside {}", file.display(), self.dir.display())))
    }
}

/// Whether `stage` of the reduction in `dir` finished and its files are as it left them.
pub fn is_complete(dir: &Path, stage: Stage) -> Result<bool> {
    Ok(incomplete_reason(dir, stage)?.is_none())
}

/// Refuses a directory whose `stage` did not finish (or whose files changed since),
/// saying what to run again.
pub fn require_complete(dir: &Path, stage: Stage) -> Result<()> {
    match incomplete_reason(dir, stage)? {
        None => Ok(()),
        Some(reason) => {
            let again = match stage {
                Stage::Reduce => "run `hotspot reduce` into it again".to_string(),
                other => format!("run `hotspot {}` on it again", other.name()),
            };
            Err(Error::input(Location::file(dir), format!("this reduction directory is incomplete: {reason}; {again}")))
        }
    }
}

fn incomplete_reason(dir: &Path, stage: Stage) -> Result<Option<String>> {
    let Some(record) = read_record(dir)? else {
        return Ok(Some(format!("no {RECORD_FILE} (a reduction was interrupted, failed, or wrote nothing here)")));
    };
    let Some(files) = record.stages.get(&stage) else {
        return Ok(Some(format!("its {} stage did not finish", stage.name())));
    };
    for (name, &size) in files {
        match std::fs::metadata(dir.join(name)) {
            Ok(m) if m.len() == size => {}
            Ok(m) => return Ok(Some(format!("{name} has {} bytes, not the {size} its stage wrote", m.len()))),
            Err(_) => return Ok(Some(format!("{name} is missing"))),
        }
    }
    Ok(None)
}

fn read_record(dir: &Path) -> Result<Option<Record>> {
    let path = dir.join(RECORD_FILE);
    match std::fs::read(&path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| Error::input(Location::file(&path), format!("not a completion record: {e}"))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::reading(&path, e)),
    }
}

fn write_record(dir: &Path, record: &Record) -> Result<()> {
    let path = dir.join(RECORD_FILE);
    if record.stages.is_empty() {
        return match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::writing(&path, e)),
            _ => Ok(()),
        };
    }
    let text = serde_json::to_string_pretty(record).map_err(|e| Error::Runtime(e.to_string()))?;
    write_atomically(&path, |out| out.write_all(text.as_bytes()))
}

/// Removes `maps/feedNN_polP.{png,fits}` files the finished report did not write.
fn remove_stale_map_files(map_dir: &Path, written: &BTreeMap<String, u64>, dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(map_dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_map = name.starts_with("feed") && (name.ends_with(".png") || name.ends_with(".fits"));
        let relative = path.strip_prefix(dir).map(|p| p.to_string_lossy().into_owned()).unwrap_or_default();
        if is_map && !written.contains_key(&relative) {
            std::fs::remove_file(&path).map_err(|e| Error::writing(&path, e))?;
        }
    }
    Ok(())
}
