//! Error-field correction: a smooth displacement field fitted to measured − commanded
//! errors, and the pre-distortion that makes the robot land where intended.
//!
//! The field is a thin-plate spline per axis, f(p) = a₀ + a₁x + a₂y + Σ wᵢ φ(|p − pᵢ|)
//! with φ(r) = r² ln r, fitted through the measured errors at the commanded positions
//! (optionally smoothed: λ added to the kernel diagonal). A target p is reached by
//! commanding the c that solves c + f(c) = p, found by fixed-point iteration (the error
//! field's slope is far below 1, so it converges in a few steps).
//!
//! File (`error_field.csv`): `x_m,y_m,dx_m,dy_m` — commanded position and measured error.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use crate::csvio::{fmt_f64, write_csv, CsvTable};
use crate::error::{Error, Location, Result};
use crate::geometry::Point;
use crate::plan::Plan;

pub const FIELD_COLUMNS: [&str; 4] = ["x_m", "y_m", "dx_m", "dy_m"];

/// Largest error component a correction accepts (m). The robot's errors are millimetres
/// (the requirement is 10 mm); a tenth of a metre is a unit or column mistake, and a
/// field that large cannot be inverted over a mirror's few-centimetre sample spacing.
pub const LARGEST_ERROR_M: f64 = 0.1;

/// Largest change of the error per metre between two samples. The pre-distortion solves
/// c + f(c) = p by fixed-point iteration, which converges only where f changes by less
/// than the distance moved (slope < 1); half of that leaves room for the spline's
/// overshoot between samples. Measured sag fields change by well under 1 %.
const LARGEST_SLOPE: f64 = 0.5;

/// Measured errors at commanded positions.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorSamples {
    pub positions: Vec<Point>,
    pub errors: Vec<Point>,
}

impl ErrorSamples {
    /// The robot's error at each measured grid point, at its *commanded* position — what
    /// a correction must undo.
    pub fn of_run(plan: &Plan, measured: &[crate::accuracy::Measured]) -> ErrorSamples {
        let commanded: std::collections::BTreeMap<u32, Point> =
            plan.points.iter().filter(|p| p.role == crate::plan::Role::Grid).map(|p| (p.id, p.position)).collect();
        let mut samples = ErrorSamples { positions: Vec::new(), errors: Vec::new() };
        for m in measured {
            if let Some(c) = commanded.get(&m.point_id) {
                samples.positions.push(*c);
                samples.errors.push(Point::new(m.x, m.y) - c);
            }
        }
        samples
    }

    pub fn read(path: &Path) -> Result<ErrorSamples> {
        let table = CsvTable::read(path)?;
        let columns: Vec<usize> = FIELD_COLUMNS.iter().map(|c| table.column(c)).collect::<Result<_>>()?;
        table.require_rows("one measured error per row")?;
        let mut samples = ErrorSamples { positions: Vec::new(), errors: Vec::new() };
        let mut lines = Vec::with_capacity(table.len());
        for row in table.rows() {
            let v: Vec<f64> = columns.iter().map(|&c| row.f64(c)).collect::<Result<_>>()?;
            // Positions within the frame's reach, errors a robot can have: anything else
            // is a unit or column mistake, and would dominate the fitted field.
            for (k, (&value, &column)) in v.iter().zip(&columns).enumerate() {
                let limit = if k < 2 { crate::geometry::LARGEST_M } else { LARGEST_ERROR_M };
                if value.abs() > limit {
                    return Err(Error::input(row.location(column), format!("{value} m lies outside ±{limit} m")));
                }
            }
            let (position, error) = (Point::new(v[0], v[1]), Point::new(v[2], v[3]));
            // Against every earlier sample (the field is fitted through all of them anyway,
            // as an n × n system): a field steeper than this has no pre-distortion.
            for (j, (p, e)) in samples.positions.iter().zip(&samples.errors).enumerate() {
                let (apart, change) = ((position - p).norm(), (error - e).norm());
                if change > LARGEST_SLOPE * apart {
                    return Err(Error::input(
                        Location::file(path).at_line(row.line()),
                        format!(
                            "the error changes by {change:.4} m over {apart:.4} m from line {}'s: steeper than \
                             {LARGEST_SLOPE} m/m, no commanded position could undo it (a position or error mistyped?)",
                            lines[j]
                        ),
                    ));
                }
            }
            lines.push(row.line());
            samples.positions.push(position);
            samples.errors.push(error);
        }
        if samples.positions.len() < 3 {
            return Err(Error::input(Location::file(path), "an error field needs at least 3 samples"));
        }
        Ok(samples)
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let rows = self
            .positions
            .iter()
            .zip(&self.errors)
            .map(|(p, e)| vec![fmt_f64(p.x), fmt_f64(p.y), fmt_f64(e.x), fmt_f64(e.y)]);
        write_csv(path, &FIELD_COLUMNS, rows)
    }
}

/// A fitted thin-plate-spline displacement field.
#[derive(Debug, Clone)]
pub struct ErrorField {
    centers: Vec<Point>,
    /// Per axis: kernel weights then the affine part (a₀, a₁, a₂).
    coefficients: [DVector<f64>; 2],
}

fn kernel(r: f64) -> f64 {
    if r < 1e-15 {
        0.0
    } else {
        r * r * r.ln()
    }
}

impl ErrorField {
    /// Fits the field; `smoothing` ≥ 0 (m²-scale regulariser; 0 interpolates exactly).
    pub fn fit(samples: &ErrorSamples, smoothing: f64) -> Result<ErrorField> {
        let n = samples.positions.len();
        let mut system = DMatrix::zeros(n + 3, n + 3);
        for i in 0..n {
            for j in 0..n {
                system[(i, j)] = kernel((samples.positions[i] - samples.positions[j]).norm());
            }
            system[(i, i)] += smoothing;
            let p = samples.positions[i];
            for (k, value) in [1.0, p.x, p.y].into_iter().enumerate() {
                system[(i, n + k)] = value;
                system[(n + k, i)] = value;
            }
        }
        let lu = system.lu();
        let solve = |axis: usize| {
            let mut rhs = DVector::zeros(n + 3);
            for i in 0..n {
                rhs[i] = samples.errors[i][axis];
            }
            lu.solve(&rhs)
                .ok_or_else(|| Error::Rejected("the error-field samples are degenerate (all on one line?)".into()))
        };
        Ok(ErrorField { centers: samples.positions.clone(), coefficients: [solve(0)?, solve(1)?] })
    }

    /// The predicted error at a commanded position.
    pub fn error_at(&self, p: Point) -> Point {
        let n = self.centers.len();
        let value = |c: &DVector<f64>| {
            let radial: f64 = self.centers.iter().enumerate().map(|(i, q)| c[i] * kernel((p - q).norm())).sum();
            radial + c[n] + c[n + 1] * p.x + c[n + 2] * p.y
        };
        Point::new(value(&self.coefficients[0]), value(&self.coefficients[1]))
    }

    /// The commanded position that lands on `target`: solves c + f(c) = target. Refused
    /// when the iteration does not settle (a field too steep there, e.g. far outside its
    /// samples): a command it wandered off to could be anywhere.
    pub fn command_for(&self, target: Point) -> Result<Point> {
        let mut command = target;
        for _ in 0..50 {
            let next = target - self.error_at(command);
            let step = (next - command).norm();
            command = next;
            if step < 1e-10 {
                return Ok(command);
            }
            if !step.is_finite() || step > crate::geometry::LARGEST_M {
                break;
            }
        }
        Err(Error::Rejected(format!(
            "the error field has no correction for ({:.4}, {:.4}) m: the commanded position does not settle \
             (the field is too steep there; is the target inside the measured samples?)",
            target.x, target.y
        )))
    }

    /// Pre-distorts a plan: positions become commands, the originals become targets.
    pub fn correct(&self, plan: &Plan) -> Result<Plan> {
        let targets: Vec<Point> = (0..plan.len()).map(|i| plan.target(i)).collect();
        let mut corrected = plan.clone();
        for (point, target) in corrected.points.iter_mut().zip(&targets) {
            point.position = self.command_for(*target).map_err(|e| match e {
                Error::Rejected(m) => Error::Rejected(format!("point {}: {m}", point.id)),
                other => other,
            })?;
        }
        corrected.targets = Some(targets);
        Ok(corrected)
    }
}
