//! Reading and writing the plan CSV contract.
//!
//! Columns: hotspot's `flasher_cmds,pos_cmd_0s,pos_cmd_1s` first, then this planner's
//! `point_id,role,row,col`. A reference profile with only the first three loads too:
//! point ids follow line order, positions visited more than once become tie points, and
//! the rest get row/col when they form a complete rectangular grid (else -1).

use std::collections::HashSet;
use std::path::Path;

use crate::csvio::{fmt_f64, write_csv, CsvRow, CsvTable};
use crate::error::{Error, Result};
use crate::geometry::Point;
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
        infer_grid_indices(&mut plan);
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

/// Distinct values of a coordinate, sorted, merging values closer than the tolerance.
fn distinct(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values.dedup_by(|a, b| (*a - *b).abs() < SAME_POSITION_M);
    values
}

/// Gives grid points row/col when they form a complete nx × ny grid (nx, ny ≥ 2).
fn infer_grid_indices(plan: &mut Plan) {
    let grid: Vec<usize> = (0..plan.points.len()).filter(|&i| plan.points[i].role == Role::Grid).collect();
    let xs = distinct(grid.iter().map(|&i| plan.points[i].position.x).collect());
    let ys = distinct(grid.iter().map(|&i| plan.points[i].position.y).collect());
    let complete = xs.len() >= 2 && ys.len() >= 2 && xs.len() * ys.len() == grid.len();
    let find = |values: &[f64], v: f64| {
        let i = values.partition_point(|&u| u < v - SAME_POSITION_M);
        (i < values.len() && (values[i] - v).abs() < SAME_POSITION_M).then_some(i)
    };
    let mut cells = HashSet::new();
    let mut indices = Vec::with_capacity(grid.len());
    for &i in &grid {
        let p = plan.points[i].position;
        match (find(&ys, p.y), find(&xs, p.x)) {
            (Some(r), Some(c)) if complete && cells.insert((r, c)) => indices.push((r as i32, c as i32)),
            _ => {
                indices.clear();
                break;
            }
        }
    }
    let assign = complete && indices.len() == grid.len();
    for (k, &i) in grid.iter().enumerate() {
        let (r, c) = if assign { indices[k] } else { (-1, -1) };
        plan.points[i].row = r;
        plan.points[i].col = c;
    }
    for point in plan.points.iter_mut().filter(|p| p.role == Role::Tie) {
        point.row = -1;
        point.col = -1;
    }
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
