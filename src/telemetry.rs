//! The reference mapper executive's HDF5 telemetry (`hotspot_<local time>.hdf5`, written
//! with h5py: one group per source, one dataset per variable, one row per packet),
//! imported as a run directory so a fielded observation reduces like one of ours.
//!
//! Read: group `algorithm` — `Local Time (s)` (UNIX s), `Position Command (m)` (N × 2),
//! `Motor Angle Command (rad)` (N × 4, order sw, nw, se, ne), one row per ≤ 5 mm move
//! segment and one at homing; group `Hawkeye Cmd` — `Local Time (s)` and `Hawkeye Cmd
//! Byte`, one row per dwell, logged just before its flash train. The train itself is not
//! logged: it is reconstructed from the reference's schedule (1 ms settle, then 0.1 s
//! half-periods starting OFF: 21 edges over 2.0 s at 5 Hz), and the run says so. Logs in
//! the schema from before the 2022 driver change are refused rather than guessed at.

use std::path::{Path, PathBuf};

use hdf5_reader::Hdf5File;

use crate::error::{Error, Location, Result};
use crate::geometry::{Geometry, Point};
use crate::plan::io::read_plan;
use crate::plan::Plan;
use crate::rig::Rig;
use crate::rundir::{sha256_file, utc_string, ChopMeta, DwellRecord, HardwareMeta, RunDir, RunFiles, RunMeta};

/// The reference executive's flash schedule after a Hawkeye command.
pub const SETTLE_S: f64 = 0.001;
pub const CHOP_HZ: f64 = 5.0;
pub const FLASHES: u32 = 10;
/// Positions must agree with the profile to this (m).
const POSITION_TOLERANCE_M: f64 = 1e-6;
/// Encoder ticks per drum turn of the reference motors.
const TICKS_PER_TURN: f64 = 40_000.0;

/// One log file's rows.
#[derive(Debug, Clone, PartialEq)]
struct Log {
    path: PathBuf,
    /// (time, position command, motor angles sw, nw, se, ne)
    moves: Vec<(f64, Point, Option<[f64; 4]>)>,
    /// (time, emitter byte)
    hawkeye: Vec<(f64, u8)>,
}

fn h5_error(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::input(Location::file(path).at_column(what), format!("HDF5: {e}"))
}

/// A dataset as f64 values with its shape, whatever its numeric type. Every value must be
/// finite: a NaN command compares false with every tolerance (it slipped past the
/// position check and became encoder 0), so it is refused here, naming the dataset and row.
fn read_numbers(file: &Hdf5File, path: &Path, name: &str) -> Result<(Vec<f64>, Vec<u64>)> {
    let dataset = file.dataset(name).map_err(|e| h5_error(path, name, e))?;
    let shape = dataset.shape().to_vec();
    let values: Vec<f64> = match dataset.read_array::<f64>() {
        Ok(a) => a.iter().copied().collect(),
        Err(_) => dataset.read_array::<i64>().map_err(|e| h5_error(path, name, e))?.iter().map(|&v| v as f64).collect(),
    };
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        // Rows are the first dimension; a row holds the product of the others.
        let per_row = shape.iter().skip(1).product::<u64>().max(1) as usize;
        return Err(Error::input(
            Location::file(path).at_column(name),
            format!("row {}: {} is not a finite number", k / per_row, values[k]),
        ));
    }
    Ok((values, shape))
}

/// Names of the datasets of a group (empty when the group is missing).
fn members(file: &Hdf5File, group: &str) -> Vec<String> {
    file.group(group).and_then(|g| g.member_names()).map(|(_, datasets)| datasets).unwrap_or_default()
}

fn read_log(path: &Path) -> Result<Log> {
    let file = Hdf5File::open(path)
        .map_err(|e| Error::input(Location::file(path), format!("not a readable HDF5 file: {e}")))?;
    let algorithm = members(&file, "algorithm");
    let hawkeye = members(&file, "Hawkeye Cmd");
    let old = [
        algorithm.iter().any(|m| m == "Time UTC (s)").then_some("`algorithm/Time UTC (s)`"),
        algorithm.iter().any(|m| m == "Motor Delta Angle Command (rad)").then_some("`Motor Delta Angle Command (rad)`"),
        file.group("LabJack Cmd").is_ok().then_some("a `LabJack Cmd` group"),
    ];
    let needed = [
        ("algorithm", "Local Time (s)"),
        ("algorithm", "Position Command (m)"),
        ("Hawkeye Cmd", "Local Time (s)"),
        ("Hawkeye Cmd", "Hawkeye Cmd Byte"),
    ];
    let missing: Vec<String> = needed
        .iter()
        .filter(|(g, d)| !(if *g == "algorithm" { &algorithm } else { &hawkeye }).iter().any(|m| m == d))
        .map(|(g, d)| format!("`{g}/{d}`"))
        .collect();
    if !missing.is_empty() {
        let found: Vec<&str> = old.iter().flatten().copied().collect();
        let message = if found.is_empty() {
            format!("not a hotspot telemetry log: missing {}", missing.join(", "))
        } else {
            format!(
                "a log from before the 2022 driver change (it has {}; it lacks {}): the flash schedule of that system is not known, so it is not imported",
                found.join(", "),
                missing.join(", ")
            )
        };
        return Err(Error::input(Location::file(path), message));
    }
    let (times, _) = read_numbers(&file, path, "algorithm/Local Time (s)")?;
    let (positions, shape) = read_numbers(&file, path, "algorithm/Position Command (m)")?;
    if shape.len() != 2 || shape[1] != 2 || shape[0] as usize != times.len() {
        return Err(Error::input(
            Location::file(path).at_column("algorithm/Position Command (m)"),
            format!("shape {shape:?}: expected ({}, 2), a position per time", times.len()),
        ));
    }
    let angles = if algorithm.iter().any(|m| m == "Motor Angle Command (rad)") {
        let (a, shape) = read_numbers(&file, path, "algorithm/Motor Angle Command (rad)")?;
        if shape.len() != 2 || shape[1] != 4 || shape[0] as usize != times.len() {
            return Err(Error::input(
                Location::file(path).at_column("algorithm/Motor Angle Command (rad)"),
                format!("shape {shape:?}: expected ({}, 4)", times.len()),
            ));
        }
        Some(a)
    } else {
        None
    };
    let moves = (0..times.len())
        .map(|k| {
            let angle = angles.as_ref().map(|a| [a[4 * k], a[4 * k + 1], a[4 * k + 2], a[4 * k + 3]]);
            (times[k], Point::new(positions[2 * k], positions[2 * k + 1]), angle)
        })
        .collect();
    let (t, _) = read_numbers(&file, path, "Hawkeye Cmd/Local Time (s)")?;
    let (bytes, _) = read_numbers(&file, path, "Hawkeye Cmd/Hawkeye Cmd Byte")?;
    if t.len() != bytes.len() {
        return Err(Error::input(
            Location::file(path).at_column("Hawkeye Cmd/Hawkeye Cmd Byte"),
            format!("{} bytes for {} times", bytes.len(), t.len()),
        ));
    }
    let mut hawkeye_rows = Vec::with_capacity(t.len());
    for (k, (&time, &byte)) in t.iter().zip(&bytes).enumerate() {
        if !(0.0..=7.0).contains(&byte) || byte.fract() != 0.0 {
            return Err(Error::input(
                Location::file(path).at_column("Hawkeye Cmd/Hawkeye Cmd Byte"),
                format!("row {k}: {byte} is not an emitter bitmask 0..7"),
            ));
        }
        hawkeye_rows.push((time, byte as u8));
    }
    for (name, values) in [("algorithm/Local Time (s)", &times), ("Hawkeye Cmd/Local Time (s)", &t)] {
        if let Some(k) = values.windows(2).position(|w| w[1] < w[0]) {
            return Err(Error::input(
                Location::file(path).at_column(name),
                format!("row {}: time {} after {}: times must not go back", k + 1, values[k + 1], values[k]),
            ));
        }
        if let Some(bad) = values.iter().find(|v| !crate::clock::UNIX_TIMES.contains(*v)) {
            return Err(Error::input(Location::file(path).at_column(name), format!("{bad} is not a UNIX time")));
        }
    }
    Ok(Log { path: path.to_path_buf(), moves, hawkeye: hawkeye_rows })
}

/// The reconstructed edges of one flash train commanded at `t`: (time, emitter mask).
pub fn flash_train(t: f64, sources: u8) -> Vec<(f64, u8)> {
    let half = 0.5 / CHOP_HZ;
    (0..=2 * FLASHES).map(|j| (t + SETTLE_S + f64::from(j) * half, if j % 2 == 1 { sources } else { 0 })).collect()
}

/// What an import found.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    pub dwells: usize,
    pub logs: Vec<PathBuf>,
    pub run_dir: PathBuf,
}

/// Imports telemetry logs of one sequence and the profile it ran into a run directory.
pub fn import_hotspot_log(
    logs: &[PathBuf],
    profile: &Path,
    geometry: &Geometry,
    rig: &Rig,
    out: &Path,
) -> Result<Imported> {
    if logs.is_empty() {
        return Err(Error::Rejected("no telemetry log given".into()));
    }
    let mut read: Vec<Log> =
        logs.iter().map(|p| crate::error::guard_decoder(p, "HDF5", || read_log(p))).collect::<Result<_>>()?;
    // One sequence in several files: joined in time order.
    read.sort_by(|a, b| {
        let first = |l: &Log| l.moves.first().map_or(f64::INFINITY, |m| m.0);
        first(a).total_cmp(&first(b))
    });
    let moves: Vec<(f64, Point, Option<[f64; 4]>)> = read.iter().flat_map(|l| l.moves.iter().copied()).collect();
    let hawkeye: Vec<(f64, u8, &Path)> =
        read.iter().flat_map(|l| l.hawkeye.iter().map(move |h| (h.0, h.1, l.path.as_path()))).collect();
    if let Some(k) = moves.windows(2).position(|w| w[1].0 < w[0].0) {
        return Err(Error::input(
            Location::file(logs[0].as_path()),
            format!("the logs overlap in time at move row {}", k + 1),
        ));
    }
    let plan = read_plan(profile)?;
    check_against_profile(&plan, &moves, &hawkeye, profile)?;
    write_run(&plan, &moves, &hawkeye, profile, geometry, rig, out, &read)?;
    Ok(Imported { dwells: plan.len(), logs: read.iter().map(|l| l.path.clone()).collect(), run_dir: out.to_path_buf() })
}

/// The last move command logged at or before `t` (the moves are in time order).
fn last_move(moves: &[(f64, Point, Option<[f64; 4]>)], t: f64) -> Option<&(f64, Point, Option<[f64; 4]>)> {
    moves[..moves.partition_point(|m| m.0 <= t)].last()
}

/// Every dwell of the profile has its Hawkeye row, in order, with the robot at its point.
fn check_against_profile(
    plan: &Plan,
    moves: &[(f64, Point, Option<[f64; 4]>)],
    hawkeye: &[(f64, u8, &Path)],
    profile: &Path,
) -> Result<()> {
    if hawkeye.len() < plan.len() {
        return Err(Error::input(
            Location::file(profile),
            format!(
                "the logs hold {} dwells but the profile has {}: dwell {} (point {}) is missing",
                hawkeye.len(),
                plan.len(),
                hawkeye.len(),
                plan.points[hawkeye.len()].id
            ),
        ));
    }
    if hawkeye.len() > plan.len() {
        let (t, _, path) = hawkeye[plan.len()];
        return Err(Error::input(
            Location::file(path).at_column("Hawkeye Cmd"),
            format!("an extra dwell at {} beyond the profile's {} points", utc_string(t), plan.len()),
        ));
    }
    for (k, (point, &(t, _, path))) in plan.points.iter().zip(hawkeye).enumerate() {
        let Some(&(_, at, _)) = last_move(moves, t) else {
            return Err(Error::input(
                Location::file(path).at_column("algorithm"),
                format!("dwell {k} (point {}): no position command before it", point.id),
            ));
        };
        if (at - point.position).norm() > POSITION_TOLERANCE_M {
            return Err(Error::input(
                Location::file(path).at_column("algorithm/Position Command (m)"),
                format!(
                    "dwell {k} (point {}): the last position command ({:.6}, {:.6}) m is not the profile's ({:.6}, {:.6}) m",
                    point.id, at.x, at.y, point.position.x, point.position.y
                ),
            ));
        }
    }
    Ok(())
}

/// An import goes into a new or empty folder, or over an earlier import of the same logs
/// and profile (the same `run.toml` but for the software version), whose run files it
/// removes to write them again: an import is a function of its inputs, so redoing it is
/// how an interrupted one is finished. Anything else in `out` — a run of the robot's, an
/// import of other logs, unrelated files — is refused, as `run` refuses a folder that
/// holds dwells, so two measurements never mix in one run directory.
fn clear_earlier_import(out: &Path, meta: &RunMeta) -> Result<()> {
    let Ok(mut entries) = std::fs::read_dir(out) else { return Ok(()) };
    if entries.next().is_none() {
        return Ok(());
    }
    let same = RunMeta::read(out).ok().is_some_and(|earlier| {
        matches!(earlier.hardware, HardwareMeta::Imported { .. })
            && RunMeta { software_version: meta.software_version.clone(), ..earlier } == *meta
    });
    if !same {
        return Err(Error::input(
            Location::file(out),
            "the output directory is not empty and holds no earlier import of these logs and this profile: \
             import into a new or empty directory",
        ));
    }
    let files = RunFiles::new(out);
    // The dwell file first: its absence marks the folder as not holding a started run.
    for file in [files.dwells(), files.edges(), files.events(), files.meta()] {
        match std::fs::remove_file(&file) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(Error::writing(&file, e)),
            _ => {}
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)] // one call site; the pieces are distinct
fn write_run(
    plan: &Plan,
    moves: &[(f64, Point, Option<[f64; 4]>)],
    hawkeye: &[(f64, u8, &Path)],
    profile: &Path,
    geometry: &Geometry,
    rig: &Rig,
    out: &Path,
    logs: &[Log],
) -> Result<()> {
    let start = hawkeye.first().map_or(0.0, |h| h.0);
    let log_names: Vec<String> = logs.iter().map(|l| l.path.display().to_string()).collect();
    let meta = RunMeta {
        software_version: env!("CARGO_PKG_VERSION").to_string(),
        start_time_unix: start,
        start_time_utc: utc_string(start),
        plan_path: profile.display().to_string(),
        plan_sha256: sha256_file(profile)?,
        plan_points: plan.len(),
        geometry: geometry.label(),
        geometry_eyelets: RunMeta::eyelets_of(geometry),
        hardware: HardwareMeta::Imported {
            logs: log_names.clone(),
            reconstructed: format!(
                "dwell windows and chop edges reconstructed from the reference schedule: {} ms settle after each Hawkeye command, {FLASHES} flashes at {CHOP_HZ} Hz starting OFF",
                SETTLE_S * 1e3
            ),
        },
        chop: ChopMeta { hz: CHOP_HZ, n_flashes: FLASHES, duty: 0.5 },
        spool_correction: rig.drum.spool_correction,
        rig: rig.clone(),
    };
    clear_earlier_import(out, &meta)?;
    let mut run = RunDir::create(out, &meta, false)?;
    run.log(start, &format!("imported from {}", log_names.join(", ")))?;
    run.log(start, "dwell windows and chop edges are reconstructed, not logged: the reference logs only each flash train's command")?;
    for (point, &(t, sources, _)) in plan.points.iter().zip(hawkeye) {
        let edges = flash_train(t, sources);
        // Encoders as the commanded drum angles in ticks, in the run's order sw, nw, ne, se
        // (the log's is sw, nw, se, ne); zero where the log has no angles.
        let angles = last_move(moves, t).and_then(|m| m.2);
        let ticks = |a: f64| (a / std::f64::consts::TAU * TICKS_PER_TURN).round() as i64;
        let encoders = angles.map_or([0; 4], |a| [ticks(a[0]), ticks(a[1]), ticks(a[3]), ticks(a[2])]);
        let sources = if sources == 0 { point.sources } else { sources };
        let window = (edges[1].0, edges[edges.len() - 1].0);
        let dwell = DwellRecord::at_point(point, sources, window, meta.chop, encoders);
        run.commit_dwell(&dwell, &edges, None)?;
    }
    run.log(hawkeye.last().map_or(start, |h| h.0), &format!("import complete: {} dwells", plan.len()))
}
