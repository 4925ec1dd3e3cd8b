//! Geometry calibration commands: `calibrate-geometry` (the mechanism fitted to measured
//! poses, cross-validated beside the thin-plate-spline error field, written as a geometry
//! CSV, a rig TOML and a summary) and `plan calibration` (identifiable pose sets).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::accuracy::field::{ErrorField, ErrorSamples};
use crate::accuracy::read_measured;
use crate::calibration::{
    calibrate, calibration_poses, describe_direction, Calibration, CalibrationPose, Mechanism, Prior, N_PARAMETERS,
    PARAMETER_NAMES,
};
use crate::csvio::write_atomically;
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::plan::io::{read_plan, write_plan};
use crate::plan::{Plan, Role};
use crate::rundir::read_run_log;
use crate::setup::Setup;

/// What `calibrate-geometry` reads.
#[derive(Debug, Clone)]
pub struct CalibrationInputs {
    pub plan: PathBuf,
    pub measured: PathBuf,
    /// A run directory whose recorded encoder counts replace the ones recomputed from the plan.
    pub run: Option<PathBuf>,
    /// σ of one measured coordinate (m); None estimates it from the residuals.
    pub sigma_m: Option<f64>,
    /// Folds of the cross-validation (every k-th pose held back in turn).
    pub folds: usize,
}

/// Files `calibrate-geometry` writes into its output directory.
pub const GEOMETRY_CSV: &str = "geometry.csv";
pub const RIG_TOML: &str = "rig.toml";
pub const CALIBRATION_JSON: &str = "calibration.json";
pub const CALIBRATION_MD: &str = "calibration.md";

/// One fitted parameter in `calibration.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParameterRecord {
    pub name: String,
    /// The nominal value and the fitted one (m, or the bare scale).
    pub nominal: f64,
    pub fitted: f64,
    pub sigma: f64,
    /// Fraction of the parameter's variance the prior supplies (0: the data alone).
    pub prior_share: f64,
}

/// The cross-validation in `calibration.json`: in-plane RMSE of the held-back poses (m).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrossValidation {
    pub folds: usize,
    pub poses: usize,
    pub uncorrected_rmse_m: f64,
    pub geometry_rmse_m: f64,
    pub thin_plate_spline_rmse_m: f64,
}

/// `calibration.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CalibrationRecord {
    pub software: String,
    pub version: String,
    pub plan: String,
    pub measured: String,
    pub poses: usize,
    pub parameters: Vec<ParameterRecord>,
    /// Correlation matrix of the parameters, row-major in `parameters` order.
    pub correlation: Vec<Vec<f64>>,
    pub sigma_m: f64,
    pub sigma_estimated: bool,
    pub chi2: f64,
    pub dof: usize,
    pub residual_rms_m: f64,
    pub uncorrected_rms_m: f64,
    pub condition_number: f64,
    pub weak_directions: Vec<WeakDirection>,
    /// What the fit holds fixed or regularises, in words.
    pub fixed: Vec<String>,
    pub cross_validation: Option<CrossValidation>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WeakDirection {
    pub singular_value: f64,
    pub combination: String,
}

/// The measured poses of a plan: commanded position, encoder counts (recorded in the run
/// when given, else what the nominal kinematics sends), measured position.
fn measured_poses(setup: &Setup, inputs: &CalibrationInputs) -> Result<(Plan, Vec<CalibrationPose>)> {
    let plan = read_plan(&inputs.plan)?;
    let measured = read_measured(&inputs.measured, [0.0; 3])?;
    let mut by_id: BTreeMap<u32, Point> = BTreeMap::new();
    for m in &measured {
        by_id.insert(m.point_id, Point::new(m.x, m.y));
    }
    let recorded: BTreeMap<u32, [i64; 4]> = match &inputs.run {
        Some(run) => read_run_log(run)?
            .dwells
            .into_iter()
            // A log without encoder columns reads 0 everywhere: no record, not a home pose.
            .filter(|d| d.encoders != [0; 4])
            .map(|d| (d.point_id, d.encoders))
            .collect(),
        None => BTreeMap::new(),
    };
    let mechanism = Mechanism::new(&setup.geometry, &setup.rig);
    let poses: Vec<CalibrationPose> = plan
        .points
        .iter()
        .map(|p| CalibrationPose {
            point_id: p.id,
            commanded: p.position,
            ticks: recorded.get(&p.id).map_or_else(|| mechanism.commanded_ticks(p.position), |t| t.map(|v| v as f64)),
            measured: by_id.get(&p.id).copied(),
        })
        .collect();
    if poses.iter().all(|p| p.measured.is_none()) {
        return Err(Error::input(
            crate::error::Location::file(&inputs.measured),
            format!("no point_id matches a point of the plan {}", inputs.plan.display()),
        ));
    }
    Ok((plan, poses))
}

fn rms(values: &[Point]) -> f64 {
    (values.iter().map(|v| v.norm_squared()).sum::<f64>() / values.len().max(1) as f64).sqrt()
}

/// Fits on all but every k-th measured pose and predicts those, for each of the k
/// offsets: the geometry model against the thin-plate spline (`accuracy::field`, as
/// `plan --correction` fits it) trained on the same poses.
fn cross_validate(
    mechanism: &Mechanism,
    poses: &[CalibrationPose],
    sigma_m: Option<f64>,
    prior: &Prior,
    folds: usize,
) -> Result<CrossValidation> {
    let measured: Vec<&CalibrationPose> = poses.iter().filter(|p| p.measured.is_some()).collect();
    let (mut uncorrected, mut geometry, mut spline) = (Vec::new(), Vec::new(), Vec::new());
    for fold in 0..folds {
        let (held, kept): (Vec<_>, Vec<_>) = measured.iter().enumerate().partition(|(i, _)| i % folds == fold);
        let training: Vec<CalibrationPose> = kept.iter().map(|(_, p)| ***p).collect();
        let fit = calibrate(mechanism, &training, sigma_m, prior)?;
        let samples = ErrorSamples {
            positions: training.iter().map(|p| p.commanded).collect(),
            errors: training.iter().map(|p| p.measured.expect("measured") - p.commanded).collect(),
        };
        let field = ErrorField::fit(&samples, 0.0)?;
        for (_, &pose) in held {
            let truth = pose.measured.expect("measured");
            uncorrected.push(truth - pose.commanded);
            geometry.push(truth - mechanism.landing(&fit.parameters, pose.ticks, pose.commanded));
            spline.push(truth - (pose.commanded + field.error_at(pose.commanded)));
        }
    }
    Ok(CrossValidation {
        folds,
        poses: uncorrected.len(),
        uncorrected_rmse_m: rms(&uncorrected),
        geometry_rmse_m: rms(&geometry),
        thin_plate_spline_rmse_m: rms(&spline),
    })
}

/// What the fit holds fixed or regularises, said in the summary.
fn fixed_statements(prior: &Prior) -> Vec<String> {
    vec![
        "raft attachment points: held at the nominal ±w/2, ±h/2; the raft does not rotate, so each cable sees only \
         its frame eyelet minus its attachment point, and the fitted eyelets are effective ones that absorb the \
         attachment errors (exact for positioning)"
            .to_string(),
        format!(
            "every parameter has a Gaussian prior about its nominal value (eyelets σ {:.0} mm, homed lengths σ {:.0} mm, \
             drum radius scale σ {:.1} %); prior_share says how much of each parameter's variance comes from it",
            prior.eyelet_m * 1e3,
            prior.homed_m * 1e3,
            prior.drum_scale * 1e2
        ),
        "the mapper frame's origin and orientation are those of the measurements (the origin target): a common \
         translation or rotation of the eyelets is therefore measured, not fixed"
            .to_string(),
    ]
}

/// `hotspot calibrate-geometry`.
pub fn calibrate_geometry(setup: &Setup, inputs: &CalibrationInputs, out: &Path) -> Result<String> {
    if inputs.folds == 1 || inputs.folds > 100 {
        return Err(Error::Rejected(format!("--folds must be 0 (none) or 2 .. 100, found {}", inputs.folds)));
    }
    if let Some(s) = inputs.sigma_m.filter(|s| !(s.is_finite() && (1e-7..=0.1).contains(s))) {
        return Err(Error::Rejected(format!("--sigma-mm must lie in 0.0001 .. 100 mm, found {} mm", s * 1e3)));
    }
    let (_, poses) = measured_poses(setup, inputs)?;
    let mechanism = Mechanism::new(&setup.geometry, &setup.rig);
    let prior = Prior::default();
    let fit = calibrate(&mechanism, &poses, inputs.sigma_m, &prior)?;
    let cross_validation = match inputs.folds {
        0 => None,
        k => Some(cross_validate(&mechanism, &poses, inputs.sigma_m, &prior, k)?),
    };
    let (mut geometry, mut rig) = mechanism.with(&fit.parameters);
    geometry.validate().map_err(|why| Error::Rejected(format!("the fitted eyelets make no frame: {why}")))?;
    // The calibrated rig is for the robot: a simulator truth it was read with does not belong in it.
    rig.sim.truth = None;
    if let Some(mirror) = geometry.mirror.as_mut() {
        mirror.name = format!("{} calibrated", mirror.name);
    }
    let record = record(setup, inputs, &poses, &fit, &prior, cross_validation);
    geometry.write_csv(&out.join(GEOMETRY_CSV))?;
    let rig_text = format!(
        "# The rig calibrated by hotspot calibrate-geometry from {} measured poses: [drum] minor_diameter_m\n\
         # (the drums' effective radius) and homed_length_m (cable length at encoder zero) are fitted;\n\
         # use with --geometry {GEOMETRY_CSV} --rig {RIG_TOML}.\n{}",
        fit.poses,
        rig.to_toml()
    );
    write_atomically(&out.join(RIG_TOML), |w| w.write_all(rig_text.as_bytes()))?;
    let json = serde_json::to_string_pretty(&record).expect("record serialises");
    write_atomically(&out.join(CALIBRATION_JSON), |w| w.write_all(json.as_bytes()))?;
    let markdown = markdown(&record);
    write_atomically(&out.join(CALIBRATION_MD), |w| w.write_all(markdown.as_bytes()))?;
    Ok(format!(
        "{markdown}\nwrote {}",
        [GEOMETRY_CSV, RIG_TOML, CALIBRATION_JSON, CALIBRATION_MD]
            .map(|f| out.join(f).display().to_string())
            .join(", ")
    ))
}

fn record(
    setup: &Setup,
    inputs: &CalibrationInputs,
    poses: &[CalibrationPose],
    fit: &Calibration,
    prior: &Prior,
    cross_validation: Option<CrossValidation>,
) -> CalibrationRecord {
    let g = &setup.geometry;
    let d = &setup.rig.drum;
    let nominal: [f64; N_PARAMETERS] = [
        g.frame[0].x,
        g.frame[0].y,
        g.frame[1].x,
        g.frame[1].y,
        g.frame[2].x,
        g.frame[2].y,
        g.frame[3].x,
        g.frame[3].y,
        d.homed_length_m[0],
        d.homed_length_m[1],
        d.homed_length_m[2],
        d.homed_length_m[3],
        1.0,
    ];
    let sigmas = fit.sigmas();
    let share = fit.prior_share(prior);
    let parameters = (0..N_PARAMETERS)
        .map(|k| ParameterRecord {
            name: PARAMETER_NAMES[k].to_string(),
            nominal: nominal[k],
            fitted: nominal[k] + fit.parameters[k],
            sigma: sigmas[k],
            prior_share: share[k],
        })
        .collect();
    let correlation = (0..N_PARAMETERS)
        .map(|a| (0..N_PARAMETERS).map(|b| fit.covariance[(a, b)] / (sigmas[a] * sigmas[b]).max(1e-300)).collect())
        .collect();
    let errors: Vec<Point> = poses.iter().filter_map(|p| p.measured.map(|m| m - p.commanded)).collect();
    CalibrationRecord {
        software: "hotspot".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        plan: inputs.plan.display().to_string(),
        measured: inputs.measured.display().to_string(),
        poses: fit.poses,
        parameters,
        correlation,
        sigma_m: fit.sigma_m,
        sigma_estimated: fit.sigma_estimated,
        chi2: fit.chi2,
        dof: fit.dof,
        residual_rms_m: fit.residual_rms_m,
        uncorrected_rms_m: rms(&errors),
        condition_number: fit.condition,
        weak_directions: fit
            .weak_directions
            .iter()
            .map(|(s, v)| WeakDirection { singular_value: *s, combination: describe_direction(v) })
            .collect(),
        fixed: fixed_statements(prior),
        cross_validation,
    }
}

fn markdown(r: &CalibrationRecord) -> String {
    let mut text = format!(
        "# Geometry calibration\n\n{} measured poses; in-plane RMS of measured − commanded {:.3} mm, of the fit's \
         residuals {:.3} mm (σ per coordinate {:.3} mm{}, χ² {:.1} for {} degrees of freedom). Condition number \
         {:.3e} (drum scale in metres of cable over 0.4 m).\n\n\
         | parameter | nominal | fitted | change | σ | prior share |\n|---|---|---|---|---|---|\n",
        r.poses,
        r.uncorrected_rms_m * 1e3,
        r.residual_rms_m * 1e3,
        r.sigma_m * 1e3,
        if r.sigma_estimated { ", estimated from the residuals" } else { ", given" },
        r.chi2,
        r.dof,
        r.condition_number
    );
    for p in &r.parameters {
        let (factor, unit) = if p.name == "drum_radius_scale" { (1e2, "%") } else { (1e3, "mm") };
        let (nominal, fitted) = if p.name == "drum_radius_scale" {
            (format!("{:.5}", p.nominal), format!("{:.5}", p.fitted))
        } else {
            (format!("{:.3} mm", p.nominal * 1e3), format!("{:.3} mm", p.fitted * 1e3))
        };
        text.push_str(&format!(
            "| {} | {nominal} | {fitted} | {:+.3} {unit} | {:.3} {unit} | {:.2} |\n",
            p.name,
            (p.fitted - p.nominal) * factor,
            p.sigma * factor,
            p.prior_share
        ));
    }
    text.push_str("\nWeakest combinations of the data alone (singular value at σ; metres of cable):\n\n");
    for w in &r.weak_directions {
        text.push_str(&format!("- {:.3e}: {}\n", w.singular_value, w.combination));
    }
    text.push_str("\nHeld fixed or regularised:\n\n");
    for f in &r.fixed {
        text.push_str(&format!("- {f}\n"));
    }
    if let Some(cv) = &r.cross_validation {
        text.push_str(&format!(
            "\nCross-validation ({} folds, {} held-back poses), in-plane RMSE of the held-back poses: uncorrected \
             {:.3} mm, geometry calibration {:.3} mm, thin-plate spline {:.3} mm.\n",
            cv.folds,
            cv.poses,
            cv.uncorrected_rmse_m * 1e3,
            cv.geometry_rmse_m * 1e3,
            cv.thin_plate_spline_rmse_m * 1e3
        ));
    }
    text
}

/// `hotspot plan calibration`: an identifiable pose set, written as a plan.
pub fn plan_calibration(setup: &Setup, n: usize, sources: Option<u8>, out: &Path) -> Result<String> {
    let (poses, (condition, smallest)) = calibration_poses(setup, n)?;
    let sources = sources.unwrap_or_else(|| setup.geometry.default_sources());
    // Not a regular grid: rows and columns are -1, and every pose is a measured ("grid") point.
    let plan = Plan::from_points(poses.iter().map(|&p| (p, Role::Grid, -1, -1)), sources);
    let report = crate::plan::check::check_plan(&plan, &setup.kinematics(), &setup.rig).into_result()?;
    write_plan(out, &plan)?;
    Ok(format!(
        "wrote {} ({} calibration poses, D-optimal over the workspace, in rows by y)\nconditioning at σ 0.3 mm: \
         condition number {condition:.3e}, smallest singular value {smallest:.3e}\n{report}",
        out.display(),
        poses.len()
    ))
}
