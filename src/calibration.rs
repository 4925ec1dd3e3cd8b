//! Kinematic calibration: the robot's geometry (effective frame eyelets, each cable's
//! length at encoder zero, the drums' effective radius) solved by nonlinear least squares
//! from raft positions measured at commanded poses, through this crate's own kinematics;
//! its covariance, conditioning and the parameter combinations the poses cannot separate;
//! and pose sets chosen to make the parameters identifiable.
//!
//! The model of one pose: the drums turned to the encoder counts the nominal kinematics
//! asked for; cable j is then `homed_j + ℓ_k(ticks_j)` long (ℓ_k the helical drum's payout
//! with the minor diameter scaled by k), and the raft sits at the least-squares centre of
//! those lengths about the true eyelets — exactly how `hardware::sim::plant` places it.
//!
//! What the data cannot hold apart, and how it is handled:
//! - a raft attachment point and its frame eyelet: the raft does not rotate, so a cable
//!   only sees their difference. The attachments are held at the nominal ±w/2, ±h/2 and
//!   the fitted eyelets are *effective* ones (eyelet minus attachment error) — exactly
//!   what `geometry.csv` holds, so nothing is lost for positioning.
//! - combinations the chosen poses constrain weakly (e.g. all four length offsets
//!   together, nearly a common radial growth): every parameter carries a broad Gaussian
//!   prior about its nominal value ([`Prior`]), which leaves well-measured combinations
//!   untouched and keeps weak ones finite; the weakest directions of the data alone are
//!   reported with their singular values, so nothing is hidden.

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result};
use crate::geometry::{Geometry, Point};
use crate::kinematics::Kinematics;
use crate::rig::Rig;
use crate::setup::Setup;

/// Number of fitted parameters: 8 eyelet coordinates, 4 homed lengths, 1 drum scale.
pub const N_PARAMETERS: usize = 13;

/// Parameter names, in the order of every parameter vector here.
pub const PARAMETER_NAMES: [&str; N_PARAMETERS] = [
    "sw_x_m",
    "sw_y_m",
    "nw_x_m",
    "nw_y_m",
    "ne_x_m",
    "ne_y_m",
    "se_x_m",
    "se_y_m",
    "homed_sw_m",
    "homed_nw_m",
    "homed_ne_m",
    "homed_se_m",
    "drum_radius_scale",
];

/// Index of the drum scale in the parameter vector.
const SCALE: usize = 12;

/// A typical cable length (m): turns the dimensionless drum scale into metres of cable
/// when parameters are compared with one another (conditioning, weak directions).
const TYPICAL_LENGTH_M: f64 = 0.4;

/// One commanded pose: the encoder counts the drums were driven to and, when measured,
/// where the raft really was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationPose {
    pub point_id: u32,
    /// Where the raft was commanded to (the nominal kinematics' target).
    pub commanded: Point,
    /// Encoder counts per axis (sw, nw, ne, se).
    pub ticks: [f64; 4],
    pub measured: Option<Point>,
}

/// The prior each parameter is regularised with: σ about the nominal value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// σ of each eyelet coordinate about its surveyed position (m).
    pub eyelet_m: f64,
    /// σ of each cable's length at encoder zero about the rig's (m).
    pub homed_m: f64,
    /// σ of the drum radius scale about 1.
    pub drum_scale: f64,
}

impl Default for Prior {
    /// Broad: ten times what a survey, homing and a drum's tolerance leave (a few mm,
    /// half a per cent), so only combinations the poses hardly see feel it.
    fn default() -> Self {
        Prior { eyelet_m: 0.02, homed_m: 0.02, drum_scale: 0.02 }
    }
}

impl Prior {
    fn sigmas(&self) -> [f64; N_PARAMETERS] {
        std::array::from_fn(|k| match k {
            0..=7 => self.eyelet_m,
            8..=11 => self.homed_m,
            _ => self.drum_scale,
        })
    }
}

/// The nominal mechanism the robot was commanded with, and the mechanism a parameter
/// vector (departures from nominal) describes.
#[derive(Debug, Clone)]
pub struct Mechanism {
    pub geometry: Geometry,
    pub rig: Rig,
}

impl Mechanism {
    pub fn new(geometry: &Geometry, rig: &Rig) -> Mechanism {
        Mechanism { geometry: geometry.clone(), rig: rig.clone() }
    }

    /// Geometry and rig for departures `x` from nominal (eyelet shifts, homed-length
    /// changes, drum scale − 1).
    pub fn with(&self, x: &[f64]) -> (Geometry, Rig) {
        let mut geometry = self.geometry.clone();
        for j in 0..4 {
            geometry.frame[j] += Point::new(x[2 * j], x[2 * j + 1]);
        }
        let mut rig = self.rig.clone();
        for j in 0..4 {
            rig.drum.homed_length_m[j] += x[8 + j];
        }
        rig.drum.minor_diameter_m *= 1.0 + x[SCALE];
        (geometry, rig)
    }

    fn kinematics(&self, x: &[f64]) -> Kinematics {
        let (geometry, rig) = self.with(x);
        Kinematics::new(&geometry, &rig)
    }

    /// The encoder counts the nominal kinematics sends for a commanded centre.
    pub fn commanded_ticks(&self, center: Point) -> [f64; 4] {
        Kinematics::new(&self.geometry, &self.rig).inverse(center).ticks().map(|t| t as f64)
    }

    /// Where the raft lands for encoder counts `ticks` if the mechanism is `x`.
    pub fn landing(&self, x: &[f64], ticks: [f64; 4], start: Point) -> Point {
        landing_with(&self.kinematics(x), ticks, start)
    }
}

fn landing_with(kinematics: &Kinematics, ticks: [f64; 4], start: Point) -> Point {
    kinematics.fit_center(kinematics.lengths_for_ticks(ticks).map(Some), start).center
}

/// The fitted mechanism and everything that says how far to trust it.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// Departures from nominal, in [`PARAMETER_NAMES`] order.
    pub parameters: [f64; N_PARAMETERS],
    /// Their covariance (data and prior), at the measurement σ below.
    pub covariance: DMatrix<f64>,
    /// σ of one measured coordinate the covariance assumes (m): given, or estimated
    /// from the residuals.
    pub sigma_m: f64,
    pub sigma_estimated: bool,
    /// χ² of the position residuals at `sigma_m`, and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// In-plane RMS of the fitted poses' residuals (m).
    pub residual_rms_m: f64,
    /// Condition number of the data's Jacobian with the drum scale in metres of cable
    /// (columns as fitted, no prior).
    pub condition: f64,
    /// Singular values of that Jacobian at σ (1/σ-weighted), largest first.
    pub singular_values: Vec<f64>,
    /// The weakest directions of the data alone: singular value and the parameter
    /// combination (unit vector, in the same metres-of-cable units).
    pub weak_directions: Vec<(f64, [f64; N_PARAMETERS])>,
    pub iterations: usize,
    pub poses: usize,
}

impl Calibration {
    /// σ of each parameter.
    pub fn sigmas(&self) -> [f64; N_PARAMETERS] {
        std::array::from_fn(|k| self.covariance[(k, k)].max(0.0).sqrt())
    }

    /// The combinations with the prior's weight in them: how much of each direction's
    /// information the prior supplies (0 = data only, 1 = prior only).
    pub fn prior_share(&self, prior: &Prior) -> [f64; N_PARAMETERS] {
        let sigmas = prior.sigmas();
        std::array::from_fn(|k| (self.covariance[(k, k)] / (sigmas[k] * sigmas[k])).clamp(0.0, 1.0))
    }
}

/// Residuals (measured − model landing, x then y per pose) and their Jacobian.
fn residuals(mechanism: &Mechanism, x: &[f64], poses: &[(CalibrationPose, Point)]) -> DVector<f64> {
    let kinematics = mechanism.kinematics(x);
    let mut r = DVector::zeros(2 * poses.len());
    for (i, (pose, measured)) in poses.iter().enumerate() {
        let p = landing_with(&kinematics, pose.ticks, pose.commanded);
        r[2 * i] = measured.x - p.x;
        r[2 * i + 1] = measured.y - p.y;
    }
    r
}

/// ∂(model landing)/∂x by central differences (the landing is a converged Gauss–Newton
/// solve, smooth in the parameters; 1 µm and 1e-6 steps sit well above its 1e-13 m
/// convergence and well below any curvature).
fn jacobian(mechanism: &Mechanism, x: &[f64], poses: &[(CalibrationPose, Point)]) -> DMatrix<f64> {
    let mut jac = DMatrix::zeros(2 * poses.len(), N_PARAMETERS);
    for k in 0..N_PARAMETERS {
        let h = 1e-6;
        let (mut plus, mut minus) = (x.to_vec(), x.to_vec());
        plus[k] += h;
        minus[k] -= h;
        // Residuals are measured − model, so the model's derivative is minus theirs.
        let column = (residuals(mechanism, &minus, poses) - residuals(mechanism, &plus, poses)) / (2.0 * h);
        jac.set_column(k, &column);
    }
    jac
}

/// The fewest poses a calibration accepts: 13 parameters from 2 coordinates each, with
/// room for the residuals to estimate σ.
pub const MIN_POSES: usize = 10;

/// Fits the mechanism to the measured poses (those without a measurement are ignored).
/// `sigma_m`: σ of one measured coordinate; None estimates it from the residuals.
pub fn calibrate(
    mechanism: &Mechanism,
    poses: &[CalibrationPose],
    sigma_m: Option<f64>,
    prior: &Prior,
) -> Result<Calibration> {
    let measured: Vec<(CalibrationPose, Point)> = poses.iter().filter_map(|p| p.measured.map(|m| (*p, m))).collect();
    if measured.len() < MIN_POSES {
        return Err(Error::Rejected(format!(
            "{} measured poses: the geometry has {N_PARAMETERS} parameters and needs at least {MIN_POSES} poses \
             spread over the workspace (`hotspot plan calibration` makes such a set)",
            measured.len()
        )));
    }
    let prior_sigmas = prior.sigmas();
    let n = measured.len();
    // The prior is expressed at the measurement σ, so its weight stays right whatever σ is.
    let solve_at = |sigma: f64, start: DVector<f64>| -> Result<(DVector<f64>, usize)> {
        let mut x = start;
        let mut lambda = 1e-3;
        let mut iterations = 0;
        let cost = |x: &DVector<f64>| {
            let r = residuals(mechanism, x.as_slice(), &measured);
            let prior_cost: f64 = (0..N_PARAMETERS).map(|k| (x[k] / prior_sigmas[k]).powi(2)).sum();
            r.norm_squared() / (sigma * sigma) + prior_cost
        };
        let mut current = cost(&x);
        for iteration in 1..=50 {
            iterations = iteration;
            let r = residuals(mechanism, x.as_slice(), &measured) / sigma;
            let jac = jacobian(mechanism, x.as_slice(), &measured) / sigma;
            let mut normal = jac.transpose() * &jac;
            let mut gradient = jac.transpose() * &r;
            for k in 0..N_PARAMETERS {
                let w = 1.0 / (prior_sigmas[k] * prior_sigmas[k]);
                normal[(k, k)] += w;
                gradient[k] -= w * x[k];
            }
            // Levenberg–Marquardt: the model is nearly linear over millimetres, so λ falls
            // fast; the damping only guards the first step on a badly wrong nominal.
            let mut accepted = false;
            for _ in 0..20 {
                let mut damped = normal.clone();
                for k in 0..N_PARAMETERS {
                    damped[(k, k)] *= 1.0 + lambda;
                }
                let Some(step) = damped.cholesky().map(|c| c.solve(&gradient)) else {
                    lambda *= 10.0;
                    continue;
                };
                let trial = &x + &step;
                let trial_cost = cost(&trial);
                if trial_cost.is_finite() && trial_cost <= current {
                    // Converged once no parameter moves by a 1e-7th of its prior σ (2 nm).
                    let small = step.iter().zip(prior_sigmas).all(|(s, p)| s.abs() < 1e-7 * p);
                    x = trial;
                    current = trial_cost;
                    lambda = (lambda / 10.0).max(1e-12);
                    accepted = true;
                    if small {
                        return Ok((x, iterations));
                    }
                    break;
                }
                lambda *= 10.0;
            }
            if !accepted {
                // No step lowers the cost: at the minimum to rounding.
                return Ok((x, iterations));
            }
        }
        Ok((x, iterations))
    };
    let dof = (2 * n).saturating_sub(N_PARAMETERS).max(1);
    let (mut x, mut iterations) = solve_at(sigma_m.unwrap_or(1e-3), DVector::zeros(N_PARAMETERS))?;
    let mut sigma = sigma_m.unwrap_or(1e-3);
    if sigma_m.is_none() {
        // σ from the residuals, then the fit again from there so the prior's relative
        // weight is right (it barely moves: the prior is broad).
        let r = residuals(mechanism, x.as_slice(), &measured);
        sigma = (r.norm_squared() / dof as f64).sqrt().max(1e-9);
        (x, iterations) = solve_at(sigma, x)?;
    }
    let r = residuals(mechanism, x.as_slice(), &measured);
    let jac = jacobian(mechanism, x.as_slice(), &measured);
    let mut normal = jac.transpose() * &jac / (sigma * sigma);
    for k in 0..N_PARAMETERS {
        normal[(k, k)] += 1.0 / (prior_sigmas[k] * prior_sigmas[k]);
    }
    let covariance = normal
        .clone()
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| Error::Rejected("the calibration's normal matrix is singular".into()))?;
    // Conditioning of the data alone, the drum scale in metres of cable.
    let mut scaled = jac / sigma;
    scaled.column_mut(SCALE).scale_mut(1.0 / TYPICAL_LENGTH_M);
    let svd = scaled.svd(false, true);
    let mut order: Vec<usize> = (0..N_PARAMETERS).collect();
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let singular_values: Vec<f64> = order.iter().map(|&k| svd.singular_values[k]).collect();
    let v_t = svd.v_t.expect("asked for V");
    let weak_directions =
        order.iter().rev().take(3).map(|&k| (svd.singular_values[k], std::array::from_fn(|p| v_t[(k, p)]))).collect();
    let condition = singular_values[0] / singular_values[N_PARAMETERS - 1].max(f64::MIN_POSITIVE);
    let residual_rms_m = (r.norm_squared() / n as f64).sqrt();
    let mut parameters = [0.0; N_PARAMETERS];
    parameters.copy_from_slice(x.as_slice());
    Ok(Calibration {
        parameters,
        covariance,
        sigma_m: sigma,
        sigma_estimated: sigma_m.is_none(),
        chi2: r.norm_squared() / (sigma * sigma),
        dof,
        residual_rms_m,
        condition,
        singular_values,
        weak_directions,
        iterations,
        poses: n,
    })
}

/// Describes a parameter combination as its largest terms, e.g. "+0.71 homed_sw_m +0.70 homed_ne_m".
pub fn describe_direction(direction: &[f64; N_PARAMETERS]) -> String {
    let mut terms: Vec<(usize, f64)> = direction.iter().copied().enumerate().filter(|(_, w)| w.abs() >= 0.2).collect();
    terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    let sign = terms.first().map_or(1.0, |t| t.1.signum());
    terms.iter().map(|(k, w)| format!("{:+.2} {}", w * sign, PARAMETER_NAMES[*k])).collect::<Vec<_>>().join(" ")
}

/// The conditioning of a pose set for this mechanism at σ: (condition number, smallest
/// singular value) of the data's Jacobian, as [`calibrate`] reports it.
pub fn conditioning(mechanism: &Mechanism, centers: &[Point], sigma_m: f64) -> (f64, f64) {
    let poses: Vec<(CalibrationPose, Point)> = centers
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let pose = CalibrationPose {
                point_id: i as u32,
                commanded: c,
                ticks: mechanism.commanded_ticks(c),
                measured: None,
            };
            (pose, c)
        })
        .collect();
    let mut jac = jacobian(mechanism, &[0.0; N_PARAMETERS], &poses) / sigma_m;
    jac.column_mut(SCALE).scale_mut(1.0 / TYPICAL_LENGTH_M);
    let s = jac.singular_values();
    let (max, min) = s.iter().fold((0.0f64, f64::INFINITY), |(a, b), &v| (a.max(v), b.min(v)));
    (max / min.max(f64::MIN_POSITIVE), min)
}

/// Largest calibration pose set `plan calibration` makes.
pub const MAX_CALIBRATION_POSES: usize = 2000;

/// `n` reachable, statically feasible poses chosen to make the parameters identifiable:
/// greedy D-optimal selection from a grid of candidates over the workspace (each pick
/// adds the most information, det(I + J M⁻¹ Jᵀ), given the poses already chosen, so the
/// picks spread over edges and corners where eyelets and offsets separate), then ordered
/// in rows (by y, alternating in x) so a camera and the robot move little between poses.
/// Returns the poses and the conditioning at σ = 0.3 mm.
pub fn calibration_poses(setup: &Setup, n: usize) -> Result<(Vec<Point>, (f64, f64))> {
    if !(MIN_POSES..=MAX_CALIBRATION_POSES).contains(&n) {
        return Err(Error::Rejected(format!(
            "a calibration needs {MIN_POSES} .. {MAX_CALIBRATION_POSES} poses, asked for {n}"
        )));
    }
    let ring = setup.geometry.frame_ring();
    let (low, high) = ring
        .iter()
        .fold((Point::repeat(f64::INFINITY), Point::repeat(f64::NEG_INFINITY)), |(l, h), p| (l.inf(p), h.sup(p)));
    // About 60 × 60 candidates whatever the frame's size.
    let step = ((high - low).max() / 60.0).max(1e-4);
    let mut candidates = Vec::new();
    let (nx, ny) = (((high.x - low.x) / step) as usize, ((high.y - low.y) / step) as usize);
    for i in 0..=nx {
        for j in 0..=ny {
            let p = low + Point::new(i as f64 * step, j as f64 * step);
            if setup.ok_at(p) {
                candidates.push(p);
            }
        }
    }
    if candidates.len() < n {
        return Err(Error::Rejected(format!(
            "the workspace holds only {} candidate poses on a {:.1} mm grid, fewer than the {n} asked for",
            candidates.len(),
            step * 1e3
        )));
    }
    let mechanism = Mechanism::new(&setup.geometry, &setup.rig);
    let sigma = 3e-4;
    let rows: Vec<DMatrix<f64>> = candidates
        .iter()
        .map(|&c| {
            let pose =
                CalibrationPose { point_id: 0, commanded: c, ticks: mechanism.commanded_ticks(c), measured: None };
            let mut jac = jacobian(&mechanism, &[0.0; N_PARAMETERS], &[(pose, c)]) / sigma;
            jac.column_mut(SCALE).scale_mut(1.0 / TYPICAL_LENGTH_M);
            jac
        })
        .collect();
    // A small ridge (1 m of prior on every parameter) keeps M invertible before 7 picks.
    let mut information = DMatrix::<f64>::identity(N_PARAMETERS, N_PARAMETERS);
    let mut chosen = vec![false; candidates.len()];
    let mut picks = Vec::with_capacity(n);
    for _ in 0..n {
        let inverse = information.clone().cholesky().map(|c| c.inverse()).ok_or_else(|| {
            Error::Rejected("the calibration pose selection lost its information matrix's positivity".into())
        })?;
        let (best, _) = rows
            .iter()
            .enumerate()
            .filter(|(k, _)| !chosen[*k])
            .map(|(k, jac)| (k, (DMatrix::identity(2, 2) + jac * &inverse * jac.transpose()).determinant()))
            .fold((usize::MAX, f64::NEG_INFINITY), |best, c| if c.1 > best.1 { c } else { best });
        if best == usize::MAX {
            break;
        }
        chosen[best] = true;
        information += rows[best].transpose() * &rows[best];
        picks.push(candidates[best]);
    }
    // Photograph-friendly order: bands of rows by y, alternating direction in x.
    let band = (high.y - low.y) / ((n as f64).sqrt().ceil().max(1.0));
    picks.sort_by(|a, b| {
        let (ra, rb) = (((a.y - low.y) / band) as i64, ((b.y - low.y) / band) as i64);
        let x_order = if ra % 2 == 0 { a.x.total_cmp(&b.x) } else { b.x.total_cmp(&a.x) };
        ra.cmp(&rb).then(x_order)
    });
    let conditioning = conditioning(&mechanism, &picks, sigma);
    Ok((picks, conditioning))
}
