//! The run directory (docs/formats.md): `run.toml`, `dwells.csv`, `chop_edges.csv`,
//! `events.log` and, for simulated runs, `sim_truth.csv`.
//!
//! Durability: every row is written with one `write` and fsync'd before the run moves
//! on. Per dwell the edges and the truth go first and the dwell row last: the dwell row
//! is the commit record. Resuming truncates any partial last line and drops edges and
//! truth rows of dwells that never committed, so a run killed at any moment resumes
//! without losing or duplicating a dwell.

use std::collections::BTreeSet;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::csvio::{fmt_f64, write_atomically};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

pub const DWELL_COLUMNS: [&str; 16] = [
    "point_id",
    "role",
    "row",
    "col",
    "x_m",
    "y_m",
    "sources",
    "t_start",
    "t_end",
    "chop_hz",
    "n_flashes",
    "duty",
    "enc_sw",
    "enc_nw",
    "enc_ne",
    "enc_se",
];
pub const EDGE_COLUMNS: [&str; 3] = ["point_id", "t", "state"];
pub const TRUTH_COLUMNS: [&str; 3] = ["point_id", "x_true_m", "y_true_m"];

/// Where each file of a run directory lives.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFiles {
    pub dir: PathBuf,
}

impl RunFiles {
    pub fn new(dir: &Path) -> RunFiles {
        RunFiles { dir: dir.to_path_buf() }
    }
    pub fn meta(&self) -> PathBuf {
        self.dir.join("run.toml")
    }
    pub fn dwells(&self) -> PathBuf {
        self.dir.join("dwells.csv")
    }
    pub fn edges(&self) -> PathBuf {
        self.dir.join("chop_edges.csv")
    }
    pub fn events(&self) -> PathBuf {
        self.dir.join("events.log")
    }
    /// Where a simulated raft really was.
    pub fn truth(&self) -> PathBuf {
        self.dir.join("sim_truth.csv")
    }
}

/// Metadata written to `run.toml` when a run starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    pub software_version: String,
    pub start_time_unix: f64,
    pub start_time_utc: String,
    pub plan_path: String,
    pub plan_sha256: String,
    pub plan_points: usize,
    pub geometry: String,
    /// `sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1,w,h` as in the geometry CSV.
    pub geometry_eyelets: Vec<f64>,
    pub hardware: HardwareMeta,
    pub chop: ChopMeta,
    pub spool_correction: bool,
    pub rig: crate::rig::Rig,
}

impl RunMeta {
    /// Reads `run.toml` of the run directory `dir`.
    pub fn read(dir: &Path) -> Result<RunMeta> {
        let path = RunFiles::new(dir).meta();
        let text = fs::read_to_string(&path).map_err(|e| Error::reading(&path, e))?;
        crate::csvio::parse_toml(&path, &text)
    }

    /// `geometry_eyelets` of a geometry: the geometry CSV's order.
    pub fn eyelets_of(g: &crate::geometry::Geometry) -> Vec<f64> {
        let [sw, nw, ne, se] = g.frame;
        vec![sw.x, sw.y, nw.x, nw.y, se.x, se.y, ne.x, ne.y, g.raft_width, g.raft_height]
    }

    /// What differs from `other` among the settings a resumed run must share
    /// ([`RESUME_MUST_MATCH`]), as `key: run.toml value vs this session's`, down to the
    /// innermost key that differs (`rig.timing.chop_hz: 5.0 vs 2.0`).
    pub fn differences(&self, other: &RunMeta) -> Result<Vec<String>> {
        let value = |meta: &RunMeta| {
            toml::Value::try_from(meta).map_err(|e| Error::Runtime(format!("serialising run.toml: {e}")))
        };
        let (logged, now) = (value(self)?, value(other)?);
        let mut found = Vec::new();
        for key in RESUME_MUST_MATCH {
            let pick = |v: &toml::Value| key.split('.').try_fold(v.clone(), |v, k| v.get(k).cloned());
            collect_differences(key, pick(&logged).as_ref(), pick(&now).as_ref(), &mut found);
        }
        Ok(found)
    }

    /// The frame eyelets (sw, nw, ne, se) as (x, y), from `geometry_eyelets`.
    pub fn frame_eyelets(&self) -> Option<[[f64; 2]; 4]> {
        let v = &self.geometry_eyelets;
        // sw_0,sw_1,nw_0,nw_1,se_0,se_1,ne_0,ne_1
        (v.len() >= 8).then(|| [[v[0], v[1]], [v[2], v[3]], [v[6], v[7]], [v[4], v[5]]])
    }
}

fn collect_differences(key: &str, a: Option<&toml::Value>, b: Option<&toml::Value>, found: &mut Vec<String>) {
    match (a, b) {
        (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
            let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                collect_differences(&format!("{key}.{k}"), a.get(k), b.get(k), found);
            }
        }
        (a, b) if a != b => {
            let show = |v: Option<&toml::Value>| v.map_or("(none)".to_string(), |v| v.to_string());
            found.push(format!("{key}: {} vs {}", show(a), show(b)));
        }
        _ => {}
    }
}

/// How the run reached its hardware.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum HardwareMeta {
    Simulator {
        seed: u64,
        faults: String,
        speedup: Option<f64>,
    },
    Serial {
        stepper_port: String,
        emitter_port: String,
        speedup: Option<f64>,
    },
    /// Imported from another executive's logs; what was reconstructed rather than logged.
    Imported {
        logs: Vec<String>,
        reconstructed: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChopMeta {
    pub hz: f64,
    pub n_flashes: u32,
    pub duty: f64,
}

/// One completed dwell.
#[derive(Debug, Clone, PartialEq)]
pub struct DwellRecord {
    pub point_id: u32,
    pub role: String,
    pub row: i32,
    pub col: i32,
    pub position: Point,
    pub sources: u8,
    pub t_start: f64,
    pub t_end: f64,
    pub chop: ChopMeta,
    pub encoders: [i64; 4],
}

impl DwellRecord {
    /// The record of a completed dwell at a plan point.
    pub fn at_point(
        point: &crate::plan::PlanPoint,
        sources: u8,
        (t_start, t_end): (f64, f64),
        chop: ChopMeta,
        encoders: [i64; 4],
    ) -> DwellRecord {
        DwellRecord {
            point_id: point.id,
            role: point.role.to_string(),
            row: point.row,
            col: point.col,
            position: point.position,
            sources,
            t_start,
            t_end,
            chop,
            encoders,
        }
    }

    fn csv_line(&self) -> String {
        let fields = [
            self.point_id.to_string(),
            self.role.clone(),
            self.row.to_string(),
            self.col.to_string(),
            fmt_f64(self.position.x),
            fmt_f64(self.position.y),
            self.sources.to_string(),
            fmt_f64(self.t_start),
            fmt_f64(self.t_end),
            fmt_f64(self.chop.hz),
            self.chop.n_flashes.to_string(),
            fmt_f64(self.chop.duty),
        ];
        let encoders = self.encoders.iter().map(ToString::to_string);
        let mut line = fields.into_iter().chain(encoders).collect::<Vec<_>>().join(",");
        line.push('\n');
        line
    }
}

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

/// What `run.toml` records that a resumed run must share with the run it continues: the
/// plan, the frame, the rig and chop settings, spool correction, and the kind of hardware.
/// (Simulator seeds, fault injection and pacing may change between sessions.)
const RESUME_MUST_MATCH: [&str; 6] =
    ["plan_sha256", "geometry_eyelets", "chop", "spool_correction", "rig", "hardware.mode"];

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::writing(path, e)
}

fn append(path: &Path) -> Result<File> {
    OpenOptions::new().create(true).append(true).open(path).map_err(io_error(path))
}

fn write_line(file: &mut File, path: &Path, line: &str) -> Result<()> {
    file.write_all(line.as_bytes()).and_then(|()| file.sync_data()).map_err(io_error(path))
}

/// Formats a UNIX time as RFC 3339 UTC with milliseconds.
pub fn utc_string(t: f64) -> String {
    // RFC 3339 covers the years 0001-9999; the epoch's side of it is what a UNIX time in
    // seconds can name. Anything else (NaN, ±∞, 1e300, before 1970) is shown as the number
    // it is: formatting a time must never fail or panic.
    const LAST: f64 = 253_402_300_799.0; // 9999-12-31T23:59:59Z
    if !(0.0..=LAST).contains(&t) {
        return format!("{t} s (UNIX; not a date from 1970 to 9999)");
    }
    let time = std::time::UNIX_EPOCH + std::time::Duration::from_secs_f64(t);
    humantime::format_rfc3339_millis(time).to_string()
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

/// SHA-256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let hex = |digest: &[u8]| digest.iter().map(|b| format!("{b:02x}")).collect();
    let mut file = fs::File::open(path).map_err(|e| Error::reading(path, e))?;
    // Hashed where the page cache holds it: read() would first copy every byte into a buffer
    // (on a 4 GB archive that copy was a sixth of the hashing's CPU time).
    if file.metadata().is_ok_and(|m| m.is_file() && m.len() > 0) {
        // SAFETY: opened read-only; a file changed while it is hashed gives a hash of neither
        // version, as any reader would (one cut short under the mapping ends the process).
        if let Ok(map) = unsafe { memmap2::Mmap::map(&file) } {
            return Ok(hex(&Sha256::digest(&map[..])));
        }
    }
    // Where a mapping is refused (a pipe, a special file): streamed through one reused
    // buffer, not read whole (its size in fresh, zeroed pages for a hash that needs 64 bytes
    // at a time).
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 20];
    loop {
        match file.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) => hasher.update(&buffer[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(Error::reading(path, e)),
        }
    }
    Ok(hex(&hasher.finalize()))
}

/// SHA-256 of files computed one after another on a thread of its own, so that hashing an
/// input (~1 GB/s) overlaps with reading and reducing it instead of preceding it.
pub struct BackgroundHashes {
    paths: Vec<PathBuf>,
    running: std::sync::Mutex<Option<std::thread::JoinHandle<Result<Vec<String>>>>>,
    done: std::sync::OnceLock<Vec<String>>,
}

impl BackgroundHashes {
    pub fn start(paths: Vec<PathBuf>) -> BackgroundHashes {
        let list = paths.clone();
        let handle = std::thread::spawn(move || list.iter().map(|p| sha256_file(p)).collect());
        BackgroundHashes { paths, running: std::sync::Mutex::new(Some(handle)), done: std::sync::OnceLock::new() }
    }

    /// Each file with its SHA-256 (hex), in the order given; waits for the thread.
    pub fn wait(&self) -> Result<Vec<(PathBuf, String)>> {
        // The lock is held through the join: a second caller waits for the first's result.
        let mut running = self.running.lock().map_err(|_| Error::Runtime("hashing thread poisoned".into()))?;
        if self.done.get().is_none() {
            let hashes = match running.take() {
                Some(handle) => handle.join().map_err(|_| Error::Runtime("the hashing thread panicked".into()))??,
                None => return Err(Error::Runtime("hashing the inputs failed (reported earlier)".into())),
            };
            let _ = self.done.set(hashes);
        }
        drop(running);
        let hashes = self.done.get().expect("set above");
        Ok(self.paths.iter().cloned().zip(hashes.iter().cloned()).collect())
    }
}

/// What `reduce` and `synth` need from a run directory: the dwells and every emitter edge.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLog {
    pub dwells: Vec<DwellRecord>,
    /// (point_id, t, on) in file order.
    pub edges: Vec<(u32, f64, bool)>,
}

/// Longest dwell accepted.
const MAX_DWELL_S: f64 = 3600.0;

/// A number read from a run file, checked against the range it must lie in.
fn in_range<T: PartialOrd + std::fmt::Display + Copy>(
    value: T,
    range: std::ops::RangeInclusive<T>,
    location: Location,
    what: &str,
) -> Result<T> {
    if range.contains(&value) {
        Ok(value)
    } else {
        Err(Error::input(location, format!("{what} {value} lies outside {} .. {}", range.start(), range.end())))
    }
}

/// Reads `dwells.csv` and `chop_edges.csv` of a run directory (extra columns ignored),
/// refusing values no run can have: times outside the UNIX range, chop frequencies and
/// duties that cannot chop, grid indices beyond any grid, two dwells in one grid cell, and
/// a dwell's edges out of time order.
pub fn read_run_log(dir: &Path) -> Result<RunLog> {
    use crate::csvio::CsvTable;
    let dwells_path = RunFiles::new(dir).dwells();
    let table = CsvTable::read(&dwells_path)?;
    let col = |name: &str| table.column(name);
    let (id, role, row_c, col_c, x, y, sources) =
        (col("point_id")?, col("role")?, col("row")?, col("col")?, col("x_m")?, col("y_m")?, col("sources")?);
    let (t_start, t_end, hz, n, duty) =
        (col("t_start")?, col("t_end")?, col("chop_hz")?, col("n_flashes")?, col("duty")?);
    let encoders = ["enc_sw", "enc_nw", "enc_ne", "enc_se"].map(|c| table.optional_column(c));
    table.require_rows("one row per completed dwell")?;
    let mut dwells = Vec::with_capacity(table.len());
    let mut cells: std::collections::BTreeMap<(i32, i32), u32> = std::collections::BTreeMap::new();
    for r in table.rows() {
        let grid = -1..=crate::plan::MAX_GRID_INDEX;
        let dwell = DwellRecord {
            point_id: r.parse(id, "a point id")?,
            role: r.raw(role).to_string(),
            row: in_range(r.parse(row_c, "a grid row")?, grid.clone(), r.location(row_c), "grid row")?,
            col: in_range(r.parse(col_c, "a grid column")?, grid, r.location(col_c), "grid column")?,
            position: Point::new(
                in_range(r.f64(x)?, -100.0..=100.0, r.location(x), "position (m)")?,
                in_range(r.f64(y)?, -100.0..=100.0, r.location(y), "position (m)")?,
            ),
            sources: in_range(r.parse(sources, "an emitter bitmask")?, 0..=7, r.location(sources), "emitter bitmask")?,
            t_start: in_range(r.f64(t_start)?, crate::clock::UNIX_TIMES, r.location(t_start), "time")?,
            t_end: in_range(r.f64(t_end)?, crate::clock::UNIX_TIMES, r.location(t_end), "time")?,
            chop: ChopMeta {
                hz: in_range(r.f64(hz)?, 0.01..=1000.0, r.location(hz), "chop frequency (Hz)")?,
                n_flashes: in_range(r.parse(n, "a flash count")?, 1..=100_000, r.location(n), "flash count")?,
                // Strictly inside (0, 1): a source always on or always off does not chop.
                duty: in_range(r.f64(duty)?, 1e-3..=0.999, r.location(duty), "duty cycle")?,
            },
            encoders: encoders.map(|c| c.and_then(|c| r.raw(c).parse().ok()).unwrap_or(0)),
        };
        let length = dwell.t_end - dwell.t_start;
        if !(0.0..=MAX_DWELL_S).contains(&length) {
            return Err(Error::input(
                r.location(t_end),
                format!("the dwell ends {length} s after it starts: expected 0 to {MAX_DWELL_S} s"),
            ));
        }
        if let Some(before) = dwells.last().filter(|b: &&DwellRecord| dwell.t_start < b.t_end) {
            return Err(Error::input(
                r.location(t_start),
                format!(
                    "dwell {} starts at {} before dwell {} ends at {}: dwells are logged in time order and never overlap",
                    dwell.point_id, dwell.t_start, before.point_id, before.t_end
                ),
            ));
        }
        if dwell.role != "tie" && dwell.row >= 0 && dwell.col >= 0 {
            if let Some(other) = cells.insert((dwell.row, dwell.col), dwell.point_id) {
                return Err(Error::input(
                    r.location(row_c),
                    format!(
                        "dwell {} is in grid cell (row {}, col {}) already taken by dwell {other}: one cell, one grid dwell",
                        dwell.point_id, dwell.row, dwell.col
                    ),
                ));
            }
        }
        dwells.push(dwell);
    }
    let edges_path = RunFiles::new(dir).edges();
    let table = CsvTable::read(&edges_path)?;
    let (id, t, state) = (table.column("point_id")?, table.column("t")?, table.column("state")?);
    let mut edges = Vec::with_capacity(table.len());
    let mut last: std::collections::BTreeMap<u32, f64> = std::collections::BTreeMap::new();
    for r in table.rows() {
        let on = match r.raw(state) {
            "1" => true,
            "0" => false,
            other => return Err(Error::input(r.location(state), format!("expected state 0 or 1, found {other:?}"))),
        };
        let (point, time) =
            (r.parse(id, "a point id")?, in_range(r.f64(t)?, crate::clock::UNIX_TIMES, r.location(t), "time")?);
        if let Some(previous) = last.insert(point, time).filter(|&p| time < p) {
            return Err(Error::input(
                r.location(t),
                format!("dwell {point}'s edge at {time} comes after one at {previous}: edges must be in time order"),
            ));
        }
        edges.push((point, time, on));
    }
    Ok(RunLog { dwells, edges })
}

/// Reads a simulated run's `sim_truth.csv`: (point id, where the raft really was).
pub fn read_truth(dir: &Path) -> Result<Vec<(u32, Point)>> {
    use crate::csvio::CsvTable;
    let table = CsvTable::read(&RunFiles::new(dir).truth())?;
    let (id, x, y) = (table.column("point_id")?, table.column("x_true_m")?, table.column("y_true_m")?);
    table.rows().map(|r| Ok((r.parse(id, "a point id")?, Point::new(r.f64(x)?, r.f64(y)?)))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_strings_are_total() {
        assert_eq!(utc_string(1_780_000_000.0), "2026-05-28T20:26:40.000Z");
        // Beyond RFC 3339's years, or no time at all: the number, never a panic.
        for t in [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, 1e12, -1.0] {
            assert!(utc_string(t).contains("not a date"), "{t}: {}", utc_string(t));
        }
        assert_eq!(utc_string(253_402_300_799.0), "9999-12-31T23:59:59.000Z");
    }

    #[test]
    fn file_hashes_match_the_nist_vectors_and_the_whole_buffer_digest_mapped_or_streamed() {
        use sha2::{Digest, Sha256};
        let dir = std::env::temp_dir().join(format!("hotspot-sha-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let abc = dir.join("abc");
        fs::write(&abc, b"abc").unwrap();
        assert_eq!(sha256_file(&abc).unwrap(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
        let million = dir.join("million");
        fs::write(&million, vec![b'a'; 1_000_000]).unwrap();
        assert_eq!(sha256_file(&million).unwrap(), "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
        // Longer than the read buffer, and not a multiple of it or of the 64-byte block.
        let bytes: Vec<u8> = (0..3_000_017u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8).collect();
        let long = dir.join("long");
        fs::write(&long, &bytes).unwrap();
        let whole: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(sha256_file(&long).unwrap(), whole);
        // An empty file and a special file are not mapped: they stream (the empty digest).
        let empty = dir.join("empty");
        fs::write(&empty, b"").unwrap();
        let nothing = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855";
        assert_eq!(sha256_file(&empty).unwrap(), nothing);
        if Path::new("/dev/null").exists() {
            assert_eq!(sha256_file(Path::new("/dev/null")).unwrap(), nothing);
        }
        assert!(matches!(sha256_file(&dir.join("absent")), Err(Error::Io { input: true, .. })));
        fs::remove_dir_all(&dir).unwrap();
    }
}
