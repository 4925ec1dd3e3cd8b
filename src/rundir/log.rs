//! Reading a run directory back: the dwells and chop edges (`RunLog`), checked against
//! what any run can log, and a simulated run's truth.

use std::path::Path;

use super::{ChopMeta, DwellRecord, RunFiles};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;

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
