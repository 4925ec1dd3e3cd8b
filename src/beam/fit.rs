//! Fitting an elliptical, rotated 2-D Gaussian plus offset to a map.
//!
//! Model: f(x, y) = A exp(−½ (u²/σa² + v²/σb²)) + C with u, v the offsets along and across
//! the axis at angle θ. Levenberg–Marquardt (`levenberg-marquardt`, on nalgebra) with an
//! analytic Jacobian, residuals weighted by the map σ, σ kept positive by fitting ln σ,
//! and a start from the image moments (a circular start is a saddle for rotated beams).
//!
//! Convention (docs/formats.md): `fwhm_major ≥ fwhm_minor`, `theta` = angle of the major axis
//! from +x toward +y in [0, π); a beam whose axes agree within their errors is round and
//! its theta is reported as undefined (NaN). Uncertainties: the covariance (JᵀWJ)⁻¹
//! scaled by χ²_red. Every fit has a status; no number is reported silently.

use std::fmt;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{Dyn, Matrix3, OMatrix, OVector, SVector, U7};

use crate::beam::{fwhm_per_sigma, GaussianBeam};
use crate::geometry::Point;

/// One map sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub position: Point,
    pub value: f64,
    pub sigma: f64,
}

/// How a fit ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitStatus {
    Converged,
    /// Peak SNR below the detection threshold: parameters are moment estimates at best.
    NoDetection,
    /// The solution sits at the edge of the map or is wider than it: not trustworthy.
    AtBound,
    Failed,
}

impl std::str::FromStr for FitStatus {
    type Err = String;

    fn from_str(text: &str) -> Result<FitStatus, String> {
        [FitStatus::Converged, FitStatus::NoDetection, FitStatus::AtBound, FitStatus::Failed]
            .into_iter()
            .find(|s| s.to_string() == text)
            .ok_or_else(|| format!("expected converged, no_detection, at_bound or failed, found {text:?}"))
    }
}

/// How many fits this process has made: the pipeline promises one per map, and a test
/// holds it to that.
static FITS_PERFORMED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Fits made so far by [`fit_map`] in this process.
pub fn fits_performed() -> usize {
    FITS_PERFORMED.load(std::sync::atomic::Ordering::Relaxed)
}

impl fmt::Display for FitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FitStatus::Converged => "converged",
            FitStatus::NoDetection => "no_detection",
            FitStatus::AtBound => "at_bound",
            FitStatus::Failed => "failed",
        })
    }
}

/// A fitted beam with 1σ uncertainties.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamFit {
    pub beam: GaussianBeam,
    pub peak: f64,
    pub offset: f64,
    pub x0_err: f64,
    pub y0_err: f64,
    pub fwhm_major_err: f64,
    pub fwhm_minor_err: f64,
    /// NaN when the beam is round within its errors.
    pub theta_err: f64,
    pub peak_err: f64,
    pub offset_err: f64,
    pub chi2_red: f64,
    pub status: FitStatus,
    /// Axes equal within 2σ: theta is undefined.
    pub round: bool,
}

impl BeamFit {
    /// The beam's size √(FWHM_major · FWHM_minor) (m) and its 1σ error: half the
    /// quadrature sum of the axes' relative errors (their correlation is small for a beam
    /// sampled across its width, and neglected).
    pub fn size_with_error(&self) -> (f64, f64) {
        let size = (self.beam.fwhm_major * self.beam.fwhm_minor).sqrt();
        let relative = (self.fwhm_major_err / self.beam.fwhm_major).hypot(self.fwhm_minor_err / self.beam.fwhm_minor);
        (size, size * relative / 2.0)
    }
}

/// Parameters: x0, y0, ln σa, ln σb, θ, A, C.
type Params = SVector<f64, 7>;

struct Problem<'a> {
    samples: &'a [Sample],
    p: Params,
}

fn model_terms(p: &Params, s: &Sample) -> (f64, [f64; 7]) {
    let (x0, y0, la, lb, theta, amp, c) = (p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
    let (a2, b2) = ((2.0 * la).exp(), (2.0 * lb).exp());
    let (sn, cs) = theta.sin_cos();
    let (dx, dy) = (s.position.x - x0, s.position.y - y0);
    let (u, v) = (dx * cs + dy * sn, -dx * sn + dy * cs);
    let g = (-0.5 * (u * u / a2 + v * v / b2)).exp();
    let f = amp * g + c;
    let jac = [
        amp * g * (u * cs / a2 - v * sn / b2),
        amp * g * (u * sn / a2 + v * cs / b2),
        amp * g * u * u / a2,
        amp * g * v * v / b2,
        -amp * g * u * v * (1.0 / a2 - 1.0 / b2),
        g,
        1.0,
    ];
    (f, jac)
}

impl LeastSquaresProblem<f64, Dyn, U7> for Problem<'_> {
    type ResidualStorage = nalgebra::VecStorage<f64, Dyn, nalgebra::U1>;
    type JacobianStorage = nalgebra::VecStorage<f64, Dyn, U7>;
    type ParameterStorage = nalgebra::ArrayStorage<f64, 7, 1>;

    fn set_params(&mut self, x: &Params) {
        self.p = *x;
    }

    fn params(&self) -> Params {
        self.p
    }

    fn residuals(&self) -> Option<OVector<f64, Dyn>> {
        Some(OVector::<f64, Dyn>::from_iterator(
            self.samples.len(),
            self.samples.iter().map(|s| (model_terms(&self.p, s).0 - s.value) / s.sigma),
        ))
    }

    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U7>> {
        let mut j = OMatrix::<f64, Dyn, U7>::zeros(self.samples.len());
        for (row, s) in self.samples.iter().enumerate() {
            let (_, d) = model_terms(&self.p, s);
            for (col, value) in d.iter().enumerate() {
                j[(row, col)] = value / s.sigma;
            }
        }
        Some(j)
    }
}

/// Moment-based start: offset from the lowest decile, centroid and second moments of
/// the positive excess.
fn moments(samples: &[Sample]) -> Option<Params> {
    let mut values: Vec<f64> = samples.iter().map(|s| s.value).collect();
    values.sort_by(f64::total_cmp);
    let offset = values[values.len() / 10];
    let peak = values[values.len() - 1] - offset;
    let weights: Vec<f64> = samples.iter().map(|s| (s.value - offset).max(0.0)).collect();
    let total: f64 = weights.iter().sum();
    if !(total > 0.0 && peak > 0.0) {
        return None;
    }
    let mean = samples.iter().zip(&weights).fold(Point::zeros(), |m, (s, w)| m + s.position * *w) / total;
    let mut cov = Matrix3::<f64>::zeros();
    for (s, w) in samples.iter().zip(&weights) {
        let d = s.position - mean;
        cov[(0, 0)] += w * d.x * d.x;
        cov[(0, 1)] += w * d.x * d.y;
        cov[(1, 1)] += w * d.y * d.y;
    }
    let (sxx, sxy, syy) = (cov[(0, 0)] / total, cov[(0, 1)] / total, cov[(1, 1)] / total);
    let trace = sxx + syy;
    let det = sxx * syy - sxy * sxy;
    let disc = ((trace * trace / 4.0) - det).max(0.0).sqrt();
    let (major, minor) = (trace / 2.0 + disc, (trace / 2.0 - disc).max(trace * 1e-3));
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some(Params::from([mean.x, mean.y, 0.5 * major.max(1e-12).ln(), 0.5 * minor.max(1e-12).ln(), theta, peak, offset]))
}

/// Fits a map; `snr_min` is the peak SNR below which a map has no detection.
pub fn fit_map(samples: &[Sample], snr_min: f64) -> BeamFit {
    FITS_PERFORMED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let failed = |status| BeamFit {
        beam: GaussianBeam {
            center: Point::new(f64::NAN, f64::NAN),
            fwhm_major: f64::NAN,
            fwhm_minor: f64::NAN,
            theta: f64::NAN,
        },
        peak: f64::NAN,
        offset: f64::NAN,
        x0_err: f64::NAN,
        y0_err: f64::NAN,
        fwhm_major_err: f64::NAN,
        fwhm_minor_err: f64::NAN,
        theta_err: f64::NAN,
        peak_err: f64::NAN,
        offset_err: f64::NAN,
        chi2_red: f64::NAN,
        status,
        round: false,
    };
    let samples: Vec<Sample> = samples.iter().copied().filter(|s| s.value.is_finite() && s.sigma > 0.0).collect();
    if samples.len() < 8 {
        return failed(FitStatus::Failed);
    }
    let mut sigmas: Vec<f64> = samples.iter().map(|s| s.sigma).collect();
    sigmas.sort_by(f64::total_cmp);
    let typical_sigma = sigmas[sigmas.len() / 2];
    let Some(start) = moments(&samples) else { return failed(FitStatus::NoDetection) };
    if start[5] / typical_sigma < snr_min {
        return failed(FitStatus::NoDetection);
    }
    let (problem, report) =
        LevenbergMarquardt::new().with_patience(200).minimize(Problem { samples: &samples, p: start });
    let p = problem.p;
    let residuals = problem.residuals().unwrap_or_else(|| OVector::<f64, Dyn>::zeros(samples.len()));
    let dof = (samples.len() as f64 - 7.0).max(1.0);
    let chi2_red = residuals.norm_squared() / dof;
    let jac = problem.jacobian().unwrap_or_else(|| OMatrix::<f64, Dyn, U7>::zeros(samples.len()));
    let mut normal = jac.transpose() * &jac;
    // A beam that is exactly round (a noise-free model of an axisymmetric system) leaves
    // its axis angle without any effect on the residuals: that column of J is zero and JᵀJ
    // singular. The angle is then undefined, not the fit failed — pin it and carry on.
    let angle_free = normal[(4, 4)] <= 1e-12 * normal.diagonal().max();
    if angle_free {
        for k in 0..7 {
            normal[(4, k)] = 0.0;
            normal[(k, 4)] = 0.0;
        }
        normal[(4, 4)] = 1.0;
    }
    let Some(covariance) = normal.try_inverse() else { return failed(FitStatus::Failed) };
    let covariance = covariance * chi2_red.max(1e-300);
    let err = |k: usize| covariance[(k, k)].max(0.0).sqrt();
    let (mut sa, mut sb, mut theta) = (p[2].exp(), p[3].exp(), p[4]);
    let (mut sa_err, mut sb_err) = (sa * err(2), sb * err(3));
    if sb > sa {
        std::mem::swap(&mut sa, &mut sb);
        std::mem::swap(&mut sa_err, &mut sb_err);
        theta += std::f64::consts::FRAC_PI_2;
    }
    theta = theta.rem_euclid(std::f64::consts::PI);
    let k = fwhm_per_sigma();
    let round = angle_free || (sa - sb) < 2.0 * sa_err.hypot(sb_err);
    let beam = GaussianBeam {
        center: Point::new(p[0], p[1]),
        fwhm_major: k * sa,
        fwhm_minor: k * sb,
        theta: if round { f64::NAN } else { theta },
    };
    let (min, max) =
        samples.iter().fold((Point::repeat(f64::INFINITY), Point::repeat(f64::NEG_INFINITY)), |(lo, hi), s| {
            (lo.inf(&s.position), hi.sup(&s.position))
        });
    let inside = beam.center.x >= min.x && beam.center.x <= max.x && beam.center.y >= min.y && beam.center.y <= max.y;
    let extent = (max - min).norm();
    let status = if !report.termination.was_successful() || !p.iter().all(|v| v.is_finite()) {
        FitStatus::Failed
    } else if !inside || beam.fwhm_major > 2.0 * extent {
        FitStatus::AtBound
    } else if p[5] / typical_sigma < snr_min {
        FitStatus::NoDetection
    } else if ![err(0), err(1), sa_err, sb_err, err(5)].iter().all(|e| e.is_finite() && *e > 0.0) {
        // A parameter without an uncertainty was not measured: the fit is degenerate.
        FitStatus::Failed
    } else {
        FitStatus::Converged
    };
    BeamFit {
        beam,
        peak: p[5],
        offset: p[6],
        x0_err: err(0),
        y0_err: err(1),
        fwhm_major_err: k * sa_err,
        fwhm_minor_err: k * sb_err,
        theta_err: if round { f64::NAN } else { err(4) },
        peak_err: err(5),
        offset_err: err(6),
        chi2_red,
        status,
        round,
    }
}
