//! Positioning accuracy: measured raft positions (any metrology) against the plan.
//!
//! Grid points give the absolute accuracy (in-plane RMSE and worst error, per-axis
//! statistics, out-of-plane deviation from the best-fit plane); tie points, visited
//! again and again, give the repeatability (half the 16–84 % spread per axis, as in the
//! paper). The reference for each point is its *target*: the plan's `x_target_m,y_target_m`
//! columns when the plan was pre-distorted by an error-field correction, else the
//! commanded position.

pub mod field;
pub mod plots;
pub mod requirements;

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::csvio::{fmt_f64, CsvTable};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::plan::{Plan, Role};

/// One measured position (m), in the mapper frame after origin registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub point_id: u32,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Reads `point_id,x_m,y_m,z_m` (z optional, 0 when absent); a simulator's
/// `sim_truth.csv` (`x_true_m,y_true_m`) is accepted too. `origin` is the measured
/// position of the mapper-frame origin, subtracted from every point.
pub fn read_measured(path: &Path, origin: [f64; 3]) -> Result<Vec<Measured>> {
    let table = CsvTable::read(path)?;
    let id = table.column("point_id")?;
    let x = table.optional_column("x_m").map_or_else(|| table.column("x_true_m"), Ok)?;
    let y = table.optional_column("y_m").map_or_else(|| table.column("y_true_m"), Ok)?;
    let z = table.optional_column("z_m");
    table.require_rows("one measured position per row")?;
    table
        .rows()
        .map(|row| {
            let coordinate = |column: usize| {
                let value = row.f64(column)?;
                if value.abs() > crate::geometry::LARGEST_M {
                    return Err(Error::input(
                        row.location(column),
                        format!("{value} m lies outside ±{} m of the frame origin", crate::geometry::LARGEST_M),
                    ));
                }
                Ok(value)
            };
            Ok(Measured {
                point_id: row.parse(id, "a point id")?,
                x: coordinate(x)? - origin[0],
                y: coordinate(y)? - origin[1],
                z: z.map(coordinate).transpose()?.unwrap_or(0.0) - origin[2],
            })
        })
        .collect()
}

/// Writes measured positions as `read_measured` reads them (`point_id,x_m,y_m,z_m`), each
/// row followed by the caller's diagnostic columns (ignored when read back).
pub fn write_measured(path: &Path, diagnostics: &[&str], rows: &[(Measured, Vec<String>)]) -> Result<()> {
    let mut header = vec!["point_id", "x_m", "y_m", "z_m"];
    header.extend_from_slice(diagnostics);
    crate::csvio::write_csv(
        path,
        &header,
        rows.iter().map(|(m, extra)| {
            let mut row = vec![m.point_id.to_string(), fmt_f64(m.x), fmt_f64(m.y), fmt_f64(m.z)];
            row.extend(extra.iter().cloned());
            row
        }),
    )
}

/// Per-axis summary statistics (m).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct AxisStats {
    pub mean: f64,
    pub std: f64,
    pub rms: f64,
    pub min: f64,
    pub max: f64,
}

impl AxisStats {
    pub fn of(values: &[f64]) -> AxisStats {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        AxisStats {
            mean,
            std: var.sqrt(),
            rms: (values.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Linear-interpolated percentile (p in [0, 100]) of unsorted values.
pub fn percentile(values: &[f64], p: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = p / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (rank.floor() as usize, rank.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

/// Error of one grid point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointError {
    pub point_id: u32,
    pub target: Point,
    /// Measured − target, in-plane (m).
    pub error: Point,
    /// Height above the best-fit plane through the measured grid points (m).
    pub z_dev: f64,
}

/// Repeatability from tie-point visits (m).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Repeatability {
    pub visits: usize,
    /// Half the 16–84 % spread per axis (x, y, z).
    pub half_spread: [f64; 3],
    /// Largest max − min spread over the axes.
    pub max_spread: f64,
}

/// The accuracy analysis of one measured run.
#[derive(Debug, Clone, PartialEq)]
pub struct AccuracyReport {
    pub points: Vec<PointError>,
    pub rmse_xy: f64,
    pub max_xy: f64,
    pub x: AxisStats,
    pub y: AxisStats,
    pub z_dev: AxisStats,
    pub repeatability: Option<Repeatability>,
    /// Plan points with no measurement.
    pub unmeasured: usize,
}

/// Least-squares plane z = a + b x + c y.
fn fit_plane(points: &[(f64, f64, f64)]) -> [f64; 3] {
    let mut normal = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for &(x, y, z) in points {
        let v = Vector3::new(1.0, x, y);
        normal += v * v.transpose();
        rhs += v * z;
    }
    normal.lu().solve(&rhs).map_or([0.0; 3], |s| [s[0], s[1], s[2]])
}

/// Compares measured positions with the plan's targets.
pub fn analyse(plan: &Plan, measured: &[Measured], source: &Path) -> Result<AccuracyReport> {
    let targets: BTreeMap<u32, Point> = (0..plan.len()).map(|i| (plan.points[i].id, plan.target(i))).collect();
    let by_id: BTreeMap<u32, &Measured> = measured.iter().map(|m| (m.point_id, m)).collect();
    let roles: BTreeMap<u32, Role> = plan.points.iter().map(|p| (p.id, p.role)).collect();
    for m in measured {
        if !roles.contains_key(&m.point_id) {
            return Err(Error::input(
                Location::file(source).at_column("point_id"),
                format!("point_id {} is not in the plan", m.point_id),
            ));
        }
    }
    let grid: Vec<(&Measured, Point)> = plan
        .points
        .iter()
        .filter(|p| p.role == Role::Grid)
        .filter_map(|p| by_id.get(&p.id).map(|m| (*m, targets[&p.id])))
        .collect();
    if grid.len() < 3 {
        return Err(Error::Rejected(format!(
            "need at least 3 measured grid points for an accuracy analysis, found {}",
            grid.len()
        )));
    }
    let plane = fit_plane(&grid.iter().map(|(m, _)| (m.x, m.y, m.z)).collect::<Vec<_>>());
    let points: Vec<PointError> = grid
        .iter()
        .map(|(m, target)| PointError {
            point_id: m.point_id,
            target: *target,
            error: Point::new(m.x, m.y) - target,
            z_dev: m.z - (plane[0] + plane[1] * m.x + plane[2] * m.y),
        })
        .collect();
    let norms: Vec<f64> = points.iter().map(|p| p.error.norm()).collect();
    let rmse_xy = (norms.iter().map(|n| n * n).sum::<f64>() / norms.len() as f64).sqrt();
    let ties: Vec<&Measured> = measured.iter().filter(|m| roles.get(&m.point_id) == Some(&Role::Tie)).collect();
    let repeatability = (ties.len() >= 2).then(|| {
        let axes: [Vec<f64>; 3] = [
            ties.iter().map(|m| m.x).collect(),
            ties.iter().map(|m| m.y).collect(),
            ties.iter().map(|m| m.z).collect(),
        ];
        let half_spread = axes.each_ref().map(|v| (percentile(v, 84.0) - percentile(v, 16.0)) / 2.0);
        let max_spread = axes.iter().map(|v| AxisStats::of(v)).map(|s| s.max - s.min).fold(0.0, f64::max);
        Repeatability { visits: ties.len(), half_spread, max_spread }
    });
    Ok(AccuracyReport {
        rmse_xy,
        max_xy: norms.iter().copied().fold(0.0, f64::max),
        x: AxisStats::of(&points.iter().map(|p| p.error.x).collect::<Vec<_>>()),
        y: AxisStats::of(&points.iter().map(|p| p.error.y).collect::<Vec<_>>()),
        z_dev: AxisStats::of(&points.iter().map(|p| p.z_dev).collect::<Vec<_>>()),
        repeatability,
        unmeasured: plan.len().saturating_sub(measured.len()),
        points,
    })
}

/// One row of the requirement table.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub metric: &'static str,
    pub value_m: f64,
    pub requirement_m: f64,
}

impl Check {
    pub fn pass(&self) -> bool {
        self.value_m.abs() <= self.requirement_m
    }
}

impl AccuracyReport {
    /// Pass/fail against the xy, z and repeatability requirements (m).
    pub fn checks(&self, xy: f64, z: f64, repeat: f64) -> Vec<Check> {
        let mut checks = vec![
            Check { metric: "in-plane RMSE", value_m: self.rmse_xy, requirement_m: xy },
            Check { metric: "worst in-plane error", value_m: self.max_xy, requirement_m: xy },
            Check {
                metric: "worst out-of-plane deviation",
                value_m: if self.z_dev.max.abs() > self.z_dev.min.abs() { self.z_dev.max } else { self.z_dev.min },
                requirement_m: z,
            },
        ];
        if let Some(r) = &self.repeatability {
            for (axis, value) in ["x", "y", "z"].iter().zip(r.half_spread) {
                let metric = match *axis {
                    "x" => "repeatability x (half 16-84 %)",
                    "y" => "repeatability y (half 16-84 %)",
                    _ => "repeatability z (half 16-84 %)",
                };
                checks.push(Check { metric, value_m: value, requirement_m: repeat });
            }
        }
        checks
    }

    /// Writes `accuracy_points.csv`: `point_id,x_target_m,y_target_m,dx_m,dy_m,z_dev_m`.
    pub fn write_points(&self, path: &Path) -> Result<()> {
        let header = ["point_id", "x_target_m", "y_target_m", "dx_m", "dy_m", "z_dev_m"];
        crate::csvio::write_csv(path, &header, self.point_rows())
    }

    /// Per-point CSV rows: `point_id,x_target_m,y_target_m,dx_m,dy_m,z_dev_m`.
    fn point_rows(&self) -> Vec<Vec<String>> {
        self.points
            .iter()
            .map(|p| {
                vec![
                    p.point_id.to_string(),
                    fmt_f64(p.target.x),
                    fmt_f64(p.target.y),
                    fmt_f64(p.error.x),
                    fmt_f64(p.error.y),
                    fmt_f64(p.z_dev),
                ]
            })
            .collect()
    }
}

impl fmt::Display for AccuracyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mm = |v: f64| v * 1e3;
        writeln!(f, "grid points measured: {} (unmeasured plan points: {})", self.points.len(), self.unmeasured)?;
        writeln!(f, "in-plane RMSE {:.2} mm, worst {:.2} mm", mm(self.rmse_xy), mm(self.max_xy))?;
        for (axis, s) in [("x", &self.x), ("y", &self.y)] {
            writeln!(
                f,
                "  {axis}: mean {:+.2} mm, std {:.2} mm, rms {:.2} mm, range {:+.2} .. {:+.2} mm",
                mm(s.mean),
                mm(s.std),
                mm(s.rms),
                mm(s.min),
                mm(s.max)
            )?;
        }
        writeln!(
            f,
            "out of plane (from the best-fit plane): rms {:.2} mm, largest excursions {:+.2} / {:+.2} mm",
            mm(self.z_dev.rms),
            mm(self.z_dev.max),
            mm(self.z_dev.min)
        )?;
        match &self.repeatability {
            Some(r) => write!(
                f,
                "repeatability over {} tie visits (half 16-84 % spread): x {:.2} mm, y {:.2} mm, z {:.2} mm; max spread {:.2} mm",
                r.visits,
                mm(r.half_spread[0]),
                mm(r.half_spread[1]),
                mm(r.half_spread[2]),
                mm(r.max_spread)
            ),
            None => write!(f, "repeatability: no tie points measured"),
        }
    }
}
