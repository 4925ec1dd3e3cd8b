//! Each dwell's chop window on the mapper clock, from the run log.

use crate::geometry::Point;
use crate::rundir::RunLog;

/// A dwell's chop window on the mapper clock.
#[derive(Debug, Clone, PartialEq)]
pub struct DwellWindow {
    pub point_id: u32,
    pub role: String,
    pub row: i32,
    pub col: i32,
    pub position: Point,
    /// First edge (the initial OFF) and last OFF edge: a whole number of chop periods.
    pub start: f64,
    pub end: f64,
    /// First ON edge: the phase reference.
    pub t_on: f64,
    pub omega: f64,
    pub duty: f64,
}

/// Chop windows of every dwell of a run log.
pub fn dwell_windows(log: &RunLog) -> Vec<DwellWindow> {
    log.dwells
        .iter()
        .filter_map(|d| {
            let edges: Vec<&(u32, f64, bool)> = log.edges.iter().filter(|e| e.0 == d.point_id).collect();
            let start = edges.first()?.1;
            let end = edges.last()?.1;
            Some(DwellWindow {
                point_id: d.point_id,
                role: d.role.clone(),
                row: d.row,
                col: d.col,
                position: d.position,
                start,
                end,
                t_on: d.t_start,
                omega: 2.0 * std::f64::consts::PI * d.chop.hz,
                duty: d.chop.duty,
            })
        })
        .collect()
}
