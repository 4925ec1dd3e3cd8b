//! Regular lattices of scan positions: a raster's pitch and every point's (row, col),
//! inferred from the positions alone, for reference profiles and runs that carry no grid
//! indices (`col` grows with x, `row` with y, both from 0 at the smallest coordinate).

use crate::geometry::Point;

/// Values closer than this lie on one lattice line (m): profiles written with six decimals
/// round positions by up to 0.5 µm, and no raster is scanned at micrometre pitch.
const SAME_LINE_M: f64 = 1e-6;
/// A value may sit this fraction of the pitch off its lattice line (float noise of a
/// `linspace`, rounding of a written profile) and still be on the lattice.
const PITCH_FRACTION: f64 = 1e-3;
/// At most this many lattice cells per position: holes (a skipped dwell, a tie point's cell)
/// are fine, but a few scattered points must not become a huge, nearly empty map.
const MAX_CELLS_PER_POINT: usize = 4;

/// One axis of a lattice: `origin + index × pitch`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    pub origin: f64,
    /// Zero for an axis with a single line.
    pub pitch: f64,
    pub count: usize,
    tolerance: f64,
}

impl Axis {
    /// Infers the axis from values, or None when they are not on one regular pitch.
    fn infer(values: &[f64]) -> Option<Axis> {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let (min, max) = (*sorted.first()?, *sorted.last()?);
        if !min.is_finite() || !max.is_finite() {
            return None;
        }
        let gap = sorted.windows(2).map(|w| w[1] - w[0]).filter(|&d| d > SAME_LINE_M).fold(f64::INFINITY, f64::min);
        if !gap.is_finite() {
            // Every value on one line (within the tolerance of the extremes).
            return (max - min <= SAME_LINE_M).then_some(Axis {
                origin: min,
                pitch: 0.0,
                count: 1,
                tolerance: SAME_LINE_M,
            });
        }
        // The pitch from the whole extent, so the noise of one gap does not add up over
        // the lattice's length.
        let steps = ((max - min) / gap).round();
        if steps > (values.len() * MAX_CELLS_PER_POINT) as f64 {
            return None;
        }
        let pitch = (max - min) / steps;
        let axis = Axis {
            origin: min,
            pitch,
            count: steps as usize + 1,
            tolerance: (PITCH_FRACTION * pitch).max(SAME_LINE_M),
        };
        if axis.tolerance * 4.0 >= pitch {
            return None;
        }
        values.iter().all(|&v| axis.index(v).is_some()).then_some(axis)
    }

    /// The line a value lies on, if it lies on one.
    pub fn index(&self, value: f64) -> Option<i32> {
        if self.pitch == 0.0 {
            return ((value - self.origin).abs() <= self.tolerance).then_some(0);
        }
        let k = ((value - self.origin) / self.pitch).round();
        let on_line = (value - (self.origin + k * self.pitch)).abs() <= self.tolerance;
        (on_line && k >= 0.0 && k < self.count as f64).then_some(k as i32)
    }
}

/// A regular lattice and the cell of each position it was inferred from.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    /// Columns (along x).
    pub x: Axis,
    /// Rows (along y).
    pub y: Axis,
    /// (row, col) of each position, in the order given.
    pub cells: Vec<(i32, i32)>,
}

impl Lattice {
    /// The lattice the positions lie on, when they lie on one regular pitch per axis with
    /// at most one position per cell and not too many empty cells; else None.
    pub fn infer(positions: &[Point]) -> Option<Lattice> {
        if positions.is_empty() {
            return None;
        }
        let x = Axis::infer(&positions.iter().map(|p| p.x).collect::<Vec<_>>())?;
        let y = Axis::infer(&positions.iter().map(|p| p.y).collect::<Vec<_>>())?;
        if x.count.saturating_mul(y.count) > positions.len().saturating_mul(MAX_CELLS_PER_POINT) {
            return None;
        }
        let lattice = Lattice { x, y, cells: Vec::new() };
        let cells: Vec<(i32, i32)> = positions.iter().map(|&p| lattice.cell(p)).collect::<Option<_>>()?;
        let mut seen = std::collections::HashSet::with_capacity(cells.len());
        if !cells.iter().all(|c| seen.insert(*c)) {
            return None;
        }
        Some(Lattice { cells, ..lattice })
    }

    /// The (row, col) of a position that lies on the lattice.
    pub fn cell(&self, position: Point) -> Option<(i32, i32)> {
        Some((self.y.index(position.y)?, self.x.index(position.x)?))
    }

    /// Number of cells (rows × cols).
    pub fn len(&self) -> usize {
        self.x.count * self.y.count
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The pitch (m) along x and y.
    pub fn pitch(&self) -> Point {
        Point::new(self.x.pitch, self.y.pitch)
    }
}

/// Gives grid indices to points `(position, row, col)` from their lattice when some lack
/// them (row or col −1) and all lie on one regular lattice; returns whether it did. Points
/// that already carry indices are re-indexed too, so one lattice numbers them all.
pub fn index_by_pitch<'a>(points: impl IntoIterator<Item = (Point, &'a mut i32, &'a mut i32)>) -> bool {
    let mut points: Vec<(Point, &mut i32, &mut i32)> = points.into_iter().collect();
    if points.iter().all(|(_, r, c)| **r >= 0 && **c >= 0) {
        return false;
    }
    let Some(lattice) = Lattice::infer(&points.iter().map(|p| p.0).collect::<Vec<_>>()) else {
        return false;
    };
    for ((_, row, col), (r, c)) in points.iter_mut().zip(lattice.cells) {
        **row = r;
        **col = c;
    }
    true
}
