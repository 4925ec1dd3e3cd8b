//! `provenance.json`: what a reduction read (with SHA-256 and paths that survive moving the
//! reduction with its inputs), every setting it used, and what it found.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::csvio::write_atomically;
use crate::error::{Error, Location, Result};

/// `provenance.json`: what was reduced, how, and what came out. Fields are in the
/// alphabetical order the file has always had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub inputs: Vec<InputFile>,
    pub parameters: Parameters,
    pub results: ResultsRecord,
    pub software: Software,
}

/// An input file. On disk `path` is relative to the reduction directory when the two
/// share a root, so a reduction moved together with its inputs still finds them, and
/// `absolute` is where it was when reduced; in memory (after [`Provenance::read`]) `path`
/// is wherever the file is found now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub absolute: Option<String>,
    pub sha256: String,
}

impl InputFile {
    /// An input at its absolute, symlink-free location (as given if that cannot be found).
    pub fn located(path: &Path, sha256: String) -> InputFile {
        let absolute = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()).display().to_string();
        InputFile { path: absolute.clone(), absolute: Some(absolute), sha256 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Software {
    pub name: String,
    pub version: String,
    /// The command that made the reduction (program arguments, as given).
    #[serde(default)]
    pub command: Vec<String>,
    /// When it was made (RFC 3339 UTC).
    #[serde(default)]
    pub created_utc: String,
}

/// `target` relative to the directory `base` (both made absolute and free of `..`), or
/// None when they share no root.
fn relative_to(base: &Path, target: &Path) -> Option<PathBuf> {
    let (base, target) = (std::fs::canonicalize(base).ok()?, std::fs::canonicalize(target).ok()?);
    let common = base.components().zip(target.components()).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return None;
    }
    let mut relative = PathBuf::new();
    for _ in base.components().skip(common) {
        relative.push("..");
    }
    relative.extend(target.components().skip(common));
    Some(relative)
}

/// Every setting of the reduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Parameters {
    /// The start time given for archive files without times of their own.
    #[serde(default)]
    pub archive_t0: Option<f64>,
    pub baseline_order: usize,
    /// "auto (±R s)" or "S s".
    pub clock_offset: String,
    pub combine_pols: bool,
    pub drift_correction: bool,
    pub max_masked_fraction: f64,
    pub memory_mb: f64,
    pub phase_snr_min: f64,
    pub pixel_m: Option<[f64; 2]>,
    pub pols: Option<Vec<u32>>,
    /// How spectral channels were grouped into bands mapped on their own (none: co-add only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec_bands: Option<String>,
    pub specs: Option<Vec<u32>>,
    pub spike_dilate_samples: usize,
    pub spike_threshold_sigma: f64,
}

/// A spectral band the reduction mapped: its index in `maps.parquet`/`fits.csv`, its
/// nominal centre frequency and the spectral channels it co-adds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandRecord {
    pub band: u32,
    pub freq_ghz: f64,
    pub specs: Vec<u32>,
}

/// The wide clock search as recorded: its reach and grid, the best offset on the grid, the
/// best competing offset outside its main lobe, and how many σ of power separate them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockSearchRecord {
    pub range_s: f64,
    pub step_s: f64,
    pub best_s: f64,
    pub runner_up_s: Option<f64>,
    pub significance_sigma: Option<f64>,
}

/// What the reduction found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsRecord {
    /// The spectral bands mapped beside the co-add; none in older records.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bands: Vec<BandRecord>,
    pub blocks: usize,
    pub channels_flagged: BTreeMap<String, usize>,
    pub channels_used: usize,
    pub clock_offset_interval_s: Option<[f64; 2]>,
    pub clock_offset_s: f64,
    /// Channels that see their beam away from their feed's; older records have none.
    #[serde(default)]
    pub misassigned_channels: Vec<crate::reduce::MisassignedChannel>,
    /// The wide clock search, where one ran; older records have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_search: Option<ClockSearchRecord>,
    pub dwells: usize,
    pub dwells_flagged: usize,
    pub maps: usize,
    pub tie_point_gain_scatter: Option<f64>,
    /// The tie-point drift test and what it applied; older records have none.
    #[serde(default)]
    pub drift: Option<crate::reduce::drift::DriftReport>,
    /// Gaps the timestream files record; older records have none.
    #[serde(default)]
    pub timestream_gaps: Vec<String>,
    /// Wall time of each stage of the reduction, in order (`stage`, `seconds`).
    #[serde(default)]
    pub stage_seconds: crate::progress::Timings,
}

impl Provenance {
    /// The inputs as a file in `folder` records them: each path relative to the folder
    /// when the two share a root (so the folder can move with its inputs), and absolute.
    pub fn inputs_from(&self, folder: &Path) -> Vec<InputFile> {
        let mut inputs = self.inputs.clone();
        for input in &mut inputs {
            let file = PathBuf::from(&input.path);
            if let Some(relative) = relative_to(folder, &file) {
                input.path = relative.display().to_string();
            }
        }
        inputs
    }

    /// Writes the record with input paths relative to the file's folder (and absolute).
    pub fn write(&self, path: &Path) -> Result<()> {
        let base = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let mut stored = self.clone();
        stored.inputs = self.inputs_from(base);
        let text = serde_json::to_string_pretty(&stored).map_err(|e| Error::Runtime(e.to_string()))?;
        write_atomically(path, |out| out.write_all(text.as_bytes()))
    }

    /// Reads the record; each input's `path` becomes where the file is now: the stored
    /// relative path from this folder if the file is there (the reduction moved with its
    /// inputs), else the absolute path it was reduced from.
    pub fn read(path: &Path) -> Result<Provenance> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::reading(path, e))?;
        let mut provenance: Provenance = serde_json::from_str(&text).map_err(|e| {
            Error::input(Location::file(path).at_line(e.line() as u64), format!("not a hotspot provenance record: {e}"))
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for input in &mut provenance.inputs {
            let stored = Path::new(&input.path);
            let here = if stored.is_absolute() { stored.to_path_buf() } else { base.join(stored) };
            // Where it is now, in order: beside the moved reduction, where it was reduced
            // from, or — records older than relative paths — relative to the working folder.
            let candidates =
                [Some(here.clone()), input.absolute.as_ref().map(PathBuf::from), Some(stored.to_path_buf())];
            let found = candidates.into_iter().flatten().find_map(|p| std::fs::canonicalize(p).ok()).unwrap_or(here);
            input.path = found.display().to_string();
        }
        Ok(provenance)
    }

    /// The run directory the reduction read (the folder of its `dwells.csv`).
    pub fn run_dir(&self) -> Option<PathBuf> {
        self.inputs
            .iter()
            .map(|i| Path::new(&i.path))
            .find(|p| p.ends_with("dwells.csv"))?
            .parent()
            .map(Path::to_path_buf)
    }

    /// The timestream files it read (Parquet or MCE flat files).
    pub fn timestreams(&self) -> Vec<PathBuf> {
        self.inputs
            .iter()
            .map(|i| PathBuf::from(&i.path))
            .filter(|p| p.extension().is_some_and(|e| e == "parquet" || e == "dat" || e == "nc"))
            .collect()
    }

    /// The channel map it used.
    pub fn channel_map(&self) -> Option<PathBuf> {
        self.inputs.iter().map(|i| PathBuf::from(&i.path)).find(|p| {
            p.extension().is_some_and(|e| e == "csv") && !p.ends_with("dwells.csv") && !p.ends_with("chop_edges.csv")
        })
    }
}
