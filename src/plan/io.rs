//! Reading and writing the plan CSV contract.
//!
//! Columns: hotspot's `flasher_cmds,pos_cmd_0s,pos_cmd_1s` first, then this planner's
//! `point_id,role,row,col`. A reference profile with only the first three loads too:
//! point ids follow line order, positions visited more than once become tie points (the
//! reference's tie-point profiles open with the tie and return to it between rows) except
//! the one visit the raster passes through when a grid point lies at the tie position,
//! and the grid points get row/col from the raster's regular pitch when they form a
//! complete grid (else -1).

use std::collections::HashSet;
use std::path::Path;

use crate::csvio::{fmt_f64, write_csv, CsvRow, CsvTable};
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::plan::lattice::Lattice;
use crate::plan::{Plan, PlanPoint, Role};

pub const PLAN_COLUMNS: [&str; 7] = ["flasher_cmds", "pos_cmd_0s", "pos_cmd_1s", "point_id", "role", "row", "col"];
pub const TARGET_COLUMNS: [&str; 2] = ["x_target_m", "y_target_m"];

/// Positions closer than this are the same position (m).
const SAME_POSITION_M: f64 = 1e-7;

/// Reads a plan (full contract or a reference three-column profile).
pub fn read_plan(path: &Path) -> Result<Plan> {
    let table = CsvTable::read(path)?;
    parse_plan(&table)
}

/// Parses a plan from an already-read table.
pub fn parse_plan(table: &CsvTable) -> Result<Plan> {
    let sources_col = table.column("flasher_cmds")?;
    let x_col = table.column("pos_cmd_0s")?;
    let y_col = table.column("pos_cmd_1s")?;
    table.require_rows("one row per dwell position")?;
    let id_col = table.optional_column("point_id");
    let role_col = table.optional_column("role");
    let row_col = table.optional_column("row");
    let col_col = table.optional_column("col");

    let target_cols = (table.optional_column(TARGET_COLUMNS[0]), table.optional_column(TARGET_COLUMNS[1]));
    let mut targets = Vec::new();
    let mut points = Vec::with_capacity(table.len());
    let mut seen_ids = HashSet::new();
    for row in table.rows() {
        let sources = parse_sources(&row, sources_col)?;
        let position = Point::new(row.f64(x_col)?, row.f64(y_col)?);
        for (value, column) in [(position.x, x_col), (position.y, y_col)] {
            if value.abs() > crate::geometry::LARGEST_M {
                return Err(Error::input(
                    row.location(column),
                    format!("position {value} m lies outside ±{} m of the frame origin", crate::geometry::LARGEST_M),
                ));
            }
        }
        let id = match id_col {
            Some(c) => row.parse::<u32>(c, "a non-negative integer point id")?,
            None => row.index() as u32,
        };
        if !seen_ids.insert(id) {
            return Err(Error::input(row.location(id_col.unwrap_or(0)), format!("duplicate point_id {id}")));
        }
        let role = match role_col {
            Some(c) => row.parse::<Role>(c, "'grid' or 'tie'")?,
            None => Role::Grid,
        };
        let index = |column: Option<usize>| {
            column.map(|c| row.parse::<i32>(c, "an integer grid index (-1 for none)")).transpose()
        };
        let (r, c) = (index(row_col)?.unwrap_or(-1), index(col_col)?.unwrap_or(-1));
        for (value, column) in [(r, row_col), (c, col_col)] {
            if !(-1..=super::MAX_GRID_INDEX).contains(&value) {
                return Err(Error::input(
                    row.location(column.unwrap_or(0)),
                    format!("grid index {value} lies outside -1 .. {}", super::MAX_GRID_INDEX),
                ));
            }
        }
        points.push(PlanPoint { id, sources, position, role, row: r, col: c });
        if let (Some(tx), Some(ty)) = target_cols {
            targets.push(Point::new(row.f64(tx)?, row.f64(ty)?));
        }
    }
    let targets = (target_cols.0.is_some() && target_cols.1.is_some()).then_some(targets);
    let mut plan = Plan { points, targets };
    if role_col.is_none() {
        mark_repeated_as_tie(&mut plan);
    }
    if row_col.is_none() || col_col.is_none() {
        infer_grid_indices(&mut plan, role_col.is_none());
    } else {
        refuse_shared_cells(table, &plan, row_col.unwrap_or(0))?;
    }
    Ok(plan)
}

/// Two grid points in one (row, col) cell would give a map two values for one pixel.
fn refuse_shared_cells(table: &CsvTable, plan: &Plan, row_column: usize) -> Result<()> {
    let mut cells = std::collections::HashMap::new();
    for (row, point) in table.rows().zip(&plan.points) {
        if point.role != Role::Grid || point.row < 0 || point.col < 0 {
            continue;
        }
        if let Some(other) = cells.insert((point.row, point.col), point.id) {
            return Err(Error::input(
                row.location(row_column),
                format!(
                    "point {} is in grid cell (row {}, col {}) already taken by point {other}: one cell, one grid point",
                    point.id, point.row, point.col
                ),
            ));
        }
    }
    Ok(())
}

/// `flasher_cmds`: an emitter-group bitmask 0..=7.
fn parse_sources(row: &CsvRow<'_>, column: usize) -> Result<u8> {
    let value: u8 = row.parse(column, "an emitter bitmask 0..7")?;
    if value > 7 {
        return Err(Error::input(row.location(column), format!("expected an emitter bitmask 0..7, found {value}")));
    }
    Ok(value)
}

fn same_position(a: Point, b: Point) -> bool {
    (a - b).norm() < SAME_POSITION_M
}

/// Positions visited more than once are tie points (the reference's tie-point profiles
/// return to one reference position between rows). Sorted by x so each point is compared
/// only with its near neighbours: plans run to a million points.
fn mark_repeated_as_tie(plan: &mut Plan) {
    let mut order: Vec<usize> = (0..plan.points.len()).collect();
    order.sort_by(|&a, &b| plan.points[a].position.x.total_cmp(&plan.points[b].position.x));
    let mut repeated = vec![false; plan.points.len()];
    for (k, &i) in order.iter().enumerate() {
        let p = plan.points[i].position;
        for &j in order[k + 1..].iter().take_while(|&&j| plan.points[j].position.x - p.x < SAME_POSITION_M) {
            if same_position(p, plan.points[j].position) {
                repeated[i] = true;
                repeated[j] = true;
            }
        }
    }
    for (point, repeated) in plan.points.iter_mut().zip(repeated) {
        if repeated {
            point.role = Role::Tie;
        }
    }
}

/// Gives grid points row/col when they form a complete regular nx × ny grid (nx, ny ≥ 2),
/// from the raster's pitch; everything else gets -1. With `roles_inferred` (a profile
/// without a `role` column) a position visited more than once is a tie point except for
/// one visit: when the grid lacks exactly the cell that position lies on, a grid point
/// happens to coincide with the tie position, and the visit the raster passes through is
/// that grid point (see [`grid_visit`]).
fn infer_grid_indices(plan: &mut Plan, roles_inferred: bool) {
    let grid_points =
        |plan: &Plan| -> Vec<usize> { (0..plan.points.len()).filter(|&i| plan.points[i].role == Role::Grid).collect() };
    let positions =
        |plan: &Plan, indices: &[usize]| -> Vec<Point> { indices.iter().map(|&i| plan.points[i].position).collect() };
    let mut grid = grid_points(plan);
    let mut lattice = Lattice::infer(&positions(plan, &grid));
    if let (true, Some(l)) = (roles_inferred, &lattice) {
        if l.len() == grid.len() + 1 {
            if let Some(visit) = grid_visit(plan, l, &grid) {
                plan.points[visit].role = Role::Grid;
                grid = grid_points(plan);
                lattice = Lattice::infer(&positions(plan, &grid));
            }
        }
    }
    let complete = lattice.filter(|l| l.x.count >= 2 && l.y.count >= 2 && l.len() == grid.len());
    for (k, &i) in grid.iter().enumerate() {
        let (r, c) = complete.as_ref().map_or((-1, -1), |l| l.cells[k]);
        plan.points[i].row = r;
        plan.points[i].col = c;
    }
    for point in plan.points.iter_mut().filter(|p| p.role == Role::Tie) {
        point.row = -1;
        point.col = -1;
    }
}

/// The tie visit that is really the grid point of the one cell the grid lacks, if the
/// sequence says which: the raster passes through it, so its neighbours in visiting order
/// are that cell's neighbours along the scan direction (rows along x or along y, whichever
/// the grid's own consecutive steps follow). A tie visit sits at a row boundary instead,
/// between a row's end and the next row's start. Visits of one position in a row (the tie
/// visited just before or after its own grid point) count as one run; of such a run the
/// visit on the side the raster comes from or goes to is the grid point.
fn grid_visit(plan: &Plan, lattice: &Lattice, grid: &[usize]) -> Option<usize> {
    let mut cell_of = vec![None; plan.points.len()];
    for (k, &i) in grid.iter().enumerate() {
        cell_of[i] = Some(lattice.cells[k]);
    }
    let taken: HashSet<(i32, i32)> = lattice.cells.iter().copied().collect();
    let missing = (0..lattice.y.count as i32)
        .flat_map(|r| (0..lattice.x.count as i32).map(move |c| (r, c)))
        .find(|cell| !taken.contains(cell))?;
    let occurrences: Vec<usize> = (0..plan.points.len())
        .filter(|&i| plan.points[i].role == Role::Tie && lattice.cell(plan.points[i].position) == Some(missing))
        .collect();
    // The scan direction: along x when successive grid points (tie visits between them
    // skipped) step along rows more often than along columns.
    let (mut along_x, mut along_y) = (0, 0);
    for w in lattice.cells.windows(2) {
        along_x += usize::from(w[0].0 == w[1].0 && (w[0].1 - w[1].1).abs() == 1);
        along_y += usize::from(w[0].1 == w[1].1 && (w[0].0 - w[1].0).abs() == 1);
    }
    let scan_neighbour = |i: Option<usize>| {
        i.and_then(|i| cell_of.get(i).copied().flatten()).is_some_and(|(r, c)| {
            if along_x >= along_y {
                r == missing.0 && (c - missing.1).abs() == 1
            } else {
                c == missing.1 && (r - missing.0).abs() == 1
            }
        })
    };
    // Runs of consecutive visits, scored by how many of their two ends the raster meets.
    let mut runs: Vec<(usize, usize, bool, bool)> = Vec::new();
    for &i in &occurrences {
        match runs.last_mut() {
            Some(run) if run.1 + 1 == i => run.1 = i,
            _ => runs.push((i, i, false, false)),
        }
    }
    for run in &mut runs {
        run.2 = scan_neighbour(run.0.checked_sub(1));
        run.3 = scan_neighbour(Some(run.1 + 1));
    }
    let score = |run: &(usize, usize, bool, bool)| usize::from(run.2) + usize::from(run.3);
    let best = runs.iter().map(score).max().filter(|&s| s > 0)?;
    let mut best_runs = runs.iter().filter(|r| score(r) == best);
    let &(first, last, before, after) = best_runs.next()?;
    if best_runs.next().is_some() {
        // Two places the raster could pass through the cell: nothing says which.
        return None;
    }
    Some(match (before, after) {
        (true, false) => first,
        (false, true) => last,
        _ => first + (last - first) / 2,
    })
}

/// Writes the plan CSV contract (atomically), with the target columns when present.
pub fn write_plan(path: &Path, plan: &Plan) -> Result<()> {
    let rows = plan.points.iter().enumerate().map(|(i, p)| {
        let mut row = vec![
            p.sources.to_string(),
            fmt_f64(p.position.x),
            fmt_f64(p.position.y),
            p.id.to_string(),
            p.role.to_string(),
            p.row.to_string(),
            p.col.to_string(),
        ];
        if let Some(targets) = &plan.targets {
            row.extend([fmt_f64(targets[i].x), fmt_f64(targets[i].y)]);
        }
        row
    });
    let mut header = PLAN_COLUMNS.to_vec();
    if plan.targets.is_some() {
        header.extend(TARGET_COLUMNS);
    }
    write_csv(path, &header, rows)
}
