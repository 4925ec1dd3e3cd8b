//! Scan plans: the ordered list of raft positions (and emitter groups) a run visits.
//!
//! A plan point is a grid point (with row/col indices for mapping) or a tie point (a
//! repeated reference position, used for drift and repeatability). Grid indices follow
//! image conventions in the mapper frame: `col` grows with x, `row` grows with y, both
//! from 0; tie points and points that form no grid have -1.

pub mod check;
pub mod io;
pub mod lattice;
pub mod patterns;
pub mod request;
pub mod timing;

use std::fmt;
use std::str::FromStr;

use crate::geometry::Point;

/// Largest grid row or column index a plan or run log may carry (a 100 000-pixel side is
/// already a kilometre at 1 cm pixels).
pub const MAX_GRID_INDEX: i32 = 100_000;

/// The role a point plays in the reduction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Grid,
    Tie,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Grid => "grid",
            Role::Tie => "tie",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = ();

    fn from_str(s: &str) -> Result<Self, ()> {
        match s {
            "grid" => Ok(Role::Grid),
            "tie" => Ok(Role::Tie),
            _ => Err(()),
        }
    }
}

/// One dwell position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanPoint {
    pub id: u32,
    /// Emitter group bitmask (bit 0 centre, bit 1 inner ring, bit 2 outer ring).
    pub sources: u8,
    pub position: Point,
    pub role: Role,
    pub row: i32,
    pub col: i32,
}

/// An ordered scan plan.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plan {
    pub points: Vec<PlanPoint>,
    /// Where each point is meant to land, when the commanded positions were
    /// pre-distorted by an error-field correction (`x_target_m,y_target_m` columns).
    pub targets: Option<Vec<Point>>,
}

impl Plan {
    /// Builds a plan from positions in visiting order, numbering them from 0.
    pub fn from_points(points: impl IntoIterator<Item = (Point, Role, i32, i32)>, sources: u8) -> Plan {
        let points = points
            .into_iter()
            .enumerate()
            .map(|(i, (position, role, row, col))| PlanPoint { id: i as u32, sources, position, role, row, col })
            .collect();
        Plan { points, targets: None }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Where point `index` is meant to land: its target if corrected, else its position.
    pub fn target(&self, index: usize) -> Point {
        self.targets.as_ref().map_or(self.points[index].position, |t| t[index])
    }

    pub fn count(&self, role: Role) -> usize {
        self.points.iter().filter(|p| p.role == role).count()
    }

    /// Grid dimensions (rows, cols) if the grid points carry indices.
    pub fn grid_shape(&self) -> Option<(usize, usize)> {
        let grid: Vec<_> = self.points.iter().filter(|p| p.role == Role::Grid && p.row >= 0 && p.col >= 0).collect();
        if grid.is_empty() {
            return None;
        }
        let rows = grid.iter().map(|p| p.row).max()? as usize + 1;
        let cols = grid.iter().map(|p| p.col).max()? as usize + 1;
        Some((rows, cols))
    }
}
